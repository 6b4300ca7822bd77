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


def test_the_memory_slope_ignores_a_one_time_step_and_sees_a_steady_growth():
    ts = [36.0 * i for i in range(101)]                     # 1 sim hour, a sample every 36 sim s
    mb = 1024.0
    step = [(t, int(70 * mb if t < 1800 else 75 * mb)) for t in ts]       # 70 -> 75 MB once, then flat
    leak = [(t, int(70 * mb + 2.0 * mb * t / 3600.0)) for t in ts]       # 2 MB per sim hour
    late = [(t, int(70 * mb if t < 3000 else 80 * mb)) for t in ts]       # a step late in life
    short = [(t / 10.0, int(70 * mb + 50 * mb * t / 3600.0)) for t in ts]  # 0.1 sim h: not measured
    slopes = soak.rss_slopes({'step#1': step, 'leak#1': leak, 'late#1': late, 'short#1': short})
    assert set(slopes) == {'step#1', 'leak#1', 'late#1'}
    assert slopes['step#1'] == 0.0 and slopes['late#1'] == 0.0
    assert slopes['leak#1'] == pytest.approx(2.0, rel=0.01)
    assert soak.theil_sen_slope([0, 1, 2, 3], [0, 1, 2, 300]) == pytest.approx(1.0)


def test_the_memory_slope_takes_out_one_allocation_on_top_of_small_rises_but_not_a_staircase():
    # seed 7's fish_sim#46 (issue 23), in shape: flat, four small rises after peer restarts, then one
    # +1.9 MB allocation of which 0.9 MB is given back: Theil-Sen alone called it 2.96 MB per sim hour
    ts = [36.0 * i for i in range(101)]
    mb = 1024.0

    def kib(t):
        level = 150.0 * mb + sum(130 for at in (1400, 1550, 1650, 1800) if t >= at)
        return int(level + (1880 if t >= 2250 else 0) - (940 if t >= 2320 else 0))

    one_step = [(t, kib(t)) for t in ts]
    staircase = [(t, int(70 * mb + 0.25 * mb * (t // 360))) for t in ts]    # 0.25 MB every 0.1 sim h
    raw = soak.rss_slopes({'one#1': one_step, 'stairs#1': staircase}, raw=True)
    slopes = soak.rss_slopes({'one#1': one_step, 'stairs#1': staircase})
    assert raw['one#1'] > soak.RSS_SLOPE_LIMIT > slopes['one#1']
    assert slopes['stairs#1'] == pytest.approx(2.5, rel=0.15) and slopes['stairs#1'] > soak.RSS_SLOPE_LIMIT
    assert list(soak.without_largest_rise([1, 1, 5, 5, 6])) == [1, 1, 1, 1, 2]


def test_a_fault_counts_as_recovered_only_once_the_loop_moved_on_past_it():
    # issue 23: a kill of fish_sim right after it published boundary b was 'recovered after 0 s' (the
    # agent's step on b came after the kill) although the loop stalled at b for good
    steps = soak.deque([(4994.0, 10.0), (4995.0, 10.2)])
    node = type('Node', (), {'step_walls': steps, 'wall_of_step': soak.SoakNode.wall_of_step})()
    assert node.wall_of_step(4994.0 + 2.0) is None
    steps.append((4996.0, 40.0))
    assert node.wall_of_step(4996.0) == 40.0


@pytest.mark.graph
@pytest.mark.timeout(600)
def test_short_soak_of_the_simulated_graph(tmp_path):
    out = tmp_path / 'soak'
    proc = subprocess.run([str(ROOT / 'tools' / 'soak'), '--config', 'sim', '--sim-hours', '0.1',
                           '--fault-every', '12', '--seed', '0', '--out', str(out), '--no-progress'],
                          capture_output=True, text=True, timeout=580)
    res = json.loads((out / 'soak.json').read_text())
    assert proc.returncode == 0, proc.stdout + proc.stderr + json.dumps(res, indent=1)[:3000]
    assert res['passed'] and res['unaccounted'] == 0 and res['q_regressions'] == 0 and res['zombies'] == 0
    assert res['sim_hours'] >= 0.1 and res['unrecovered_faults'] == 0 and res['stalled'] is None
    assert {f['kind'] for f in res['faults']} >= {'kill', 'stop', 'clock'}
    # seed 0: 10 kills in 6 sim minutes, every process at least twice (the recorder too), the others are
    # frozen or the clock stalls in between
    kills = [f['target'] for f in res['faults'] if f['kind'] == 'kill']
    assert {k: kills.count(k) >= 2 for k in set(kills)} == {
        'fish_sim': True, 'virtual_fish_display': True, 'q_agent': True, 'record': True}
    assert all(f['recovered_after_s'] is not None for f in res['faults'])
    assert res['steps_recorded'] + res['steps_marked_missing'] == res['steps_expected'] > 330
    assert (out / 'soak.png').stat().st_size > 10_000
