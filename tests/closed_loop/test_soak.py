"""tools/soak: the fault campaign's pure parts (plan, accounting, memory growth), and a short soak of
the simulated graph: a quarter of an hour of sim time with faults every 45 sim s on average."""

import json
import random
import subprocess
from pathlib import Path

import pytest

from fishrig_tools import soak

ROOT = Path(__file__).resolve().parents[2]


def test_the_plan_follows_the_seed_and_kills_every_process():
    procs = ['fish_sim', 'virtual_fish_display', 'q_agent', 'record']
    a = soak.plan_faults(random.Random(5), 3600, 60, ('kill', 'stop', 'clock'), procs)
    b = soak.plan_faults(random.Random(5), 3600, 60, ('kill', 'stop', 'clock'), procs)
    assert [f.as_dict() for f in a] == [f.as_dict() for f in b]
    assert 30 < len(a) < 100 and all(0 < f.t < 3600 for f in a)
    assert {f.target for f in a if f.kind == 'kill'} == set(procs)
    assert all(f.target == 'fish_sim' for f in a if f.kind == 'clock')
    assert all(f.target != 'record' for f in a if f.kind == 'stop')


def test_accounting_explains_every_boundary_or_says_it_cannot():
    seen = set(range(1, 101)) - {50}
    in_bag = set(range(1, 101)) - set(range(40, 46)) - {50, 77}
    acc = soak.account(1, 100, seen, in_bag, recorder_down=[(40, 45)], agent_lost={50})
    assert (acc.steps_expected, acc.steps_recorded, acc.steps_marked_missing) == (100, 92, 7)
    assert acc.unaccounted == 1 and acc.missing_boundaries == [77]


def test_rss_growth_ignores_start_up_and_single_bursts():
    flat = [100] * 5 + [200] * 95 + [400] + [200] * 4
    grows = [100 + i for i in range(100)]
    g, who = soak.rss_growth({'a#1': flat, 'b#1': grows, 'short#1': [1, 1000] * 5})
    assert who == 'b#1' and g == pytest.approx((197 - 120) / 120, rel=0.02)


@pytest.mark.graph
@pytest.mark.timeout(600)
def test_short_soak_of_the_simulated_graph(tmp_path):
    out = tmp_path / 'soak'
    proc = subprocess.run([str(ROOT / 'tools' / 'soak'), '--config', 'sim', '--sim-hours', '0.25',
                           '--fault-every', '45', '--seed', '0', '--out', str(out), '--no-progress'],
                          capture_output=True, text=True, timeout=580)
    res = json.loads((out / 'soak.json').read_text())
    assert proc.returncode == 0, proc.stdout + proc.stderr + json.dumps(res, indent=1)[:3000]
    assert res['passed'] and res['unaccounted'] == 0 and res['q_regressions'] == 0 and res['zombies'] == 0
    assert res['rss_growth'] < 0.05 and res['sim_hours'] >= 0.25
    assert {f['kind'] for f in res['faults']} >= {'kill', 'stop', 'clock'}
    # seed 0: every process is killed once (the recorder too), and some are frozen or the clock stalls
    assert {f['target'] for f in res['faults'] if f['kind'] == 'kill'} == {'fish_sim', 'virtual_fish_display',
                                                                            'q_agent', 'record'}
    assert all(f['recovered_after_s'] is not None for f in res['faults'])
    assert res['steps_recorded'] + res['steps_marked_missing'] == res['steps_expected'] > 800
    assert (out / 'soak.png').stat().st_size > 10_000
