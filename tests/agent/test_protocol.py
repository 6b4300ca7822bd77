"""tools/protocol end to end, scaled down: the real graph (fish_sim, display, q_agent) at high speed-up,
phase-exact bags and the analysis report."""

import json
import subprocess
import time
from pathlib import Path

import pytest
from helpers.graph import quick_protocol_cmd

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.timeout(240)]


def test_protocol_quick_run_leaves_bags_and_analysis(tmp_path):
    out = tmp_path / 'run'
    cmd = quick_protocol_cmd(out, tmp_path / 'cache', '--steps-scale', '0.05', '--speedup', '30',
                             '--switch-every', '10', '--seed', '3')
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=220)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    from fishrig_tools import bagio
    plan = {'train': ('train', 90), 'learned': ('learned', 45), 'stay_at_edge': ('stay_at_edge', 45),
            'no_stimulus': ('no_stimulus', 45)}
    for phase, (mode, n) in plan.items():
        bag = bagio.read_bag(out / phase)
        steps = bag.deserialize('/agent/step')
        assert len(steps) == n, phase
        # bag log time is sim time throughout (it starts at 0 here): a wall-time stamp (~1.8e18 ns)
        # would sort those messages after the rest of the phase
        stamps = [ns for msgs in bag.messages.values() for ns, _ in msgs]
        assert max(stamps) < 10**15, f'{phase}: a bag stamp is not sim time'
        msgs = [m for _, m in steps]
        assert {m.mode for m in msgs} == {mode}, phase
        assert [m.episode_step for m in msgs] == list(range(n)), phase      # exactly the phase, in order
        assert {m.direction for m in msgs} == {1, -1}, phase                # K = 10: both directions
        actions = bag.deserialize('/agent/action') if '/agent/action' in bag.topics() else []
        if mode == 'no_stimulus':
            assert actions == [] and all(m.w_virtual == -1 for m in msgs)
            # no virtual fish exist: the display publishes no /virtual/centroid during the phase
            virt = bag.deserialize('/virtual/centroid') if '/virtual/centroid' in bag.topics() else []
            assert len(virt) <= 2, f'{len(virt)} /virtual/centroid messages during no_stimulus'
        else:
            # paced 30x, the recorder is no lockstep participant: under load an action of the phase's
            # first or last boundaries can land in the neighbouring bag
            assert abs(len(actions) - n) <= 4
        assert bag.run_info().get('phase') == phase
    assert not (out / 'rest_before_learned').exists()

    res = json.loads((out / 'analysis' / 'results.json').read_text())
    for cond in ('learned', 'stay_at_edge', 'no_stimulus'):
        c = res['conditions'][cond]
        assert c['n_left'] + c['n_right'] == 45 and c['n_left'] > 0 and c['n_right'] > 0
    assert 'train' in res['training']
    meta = json.loads((out / 'protocol.json').read_text())
    assert meta['warm_start']['switch_every'] == 10      # trained offline on the protocol's own task
    assert [p['phase'] for p in meta['phases']] == ['train', 'rest_before_learned', 'learned',
                                                    'rest_before_stay_at_edge', 'stay_at_edge',
                                                    'rest_before_no_stimulus', 'no_stimulus']
    assert 'Welch' in proc.stdout and 'learned' in proc.stdout
    assert (out / 'q_checkpoint.npz').exists()
    # missed step boundaries are counted per phase (0 on a quiet machine; a loaded one may miss a few)
    assert all(isinstance(p['missed_boundaries'], int) and 0 <= p['missed_boundaries'] < p['steps']
               for p in meta['phases'])
    # the graph's throughput over all phases, as printed on the "done" line
    rate = sum(p['steps'] for p in meta['phases']) / sum(p['wall_s'] for p in meta['phases'])
    assert meta['steps_per_wall_s'] == pytest.approx(rate, abs=0.06)
    assert f"{meta['steps_per_wall_s']} steps per wall second" in proc.stdout


def test_protocol_refuses_bad_arguments(tmp_path):
    proc = subprocess.run([str(ROOT / 'tools' / 'protocol'), '--out', str(tmp_path / 'x'), '--speedup', '0'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'speedup' in proc.stderr and 'Traceback' not in proc.stderr


def test_a_user_written_protocol_file_under_a_namespace(tmp_path):
    # a protocol of the user's own: no warm start, a random warm-up that is not recorded, two
    # recorded conditions with their own K and start direction; the whole graph under /tank7
    proto = tmp_path / 'mine.yaml'
    proto.write_text(
        'name: mine\n'
        'switch_every: 8\n'
        'phases:\n'
        '  - {name: warmup, mode: random, steps: 12, recorded: false}\n'
        '  - {name: edge_left_first, mode: stay_at_edge, steps: 24, direction: -1}\n'
        '  - {name: heuristic_k6, mode: heuristic, steps: 24, switch_every: 6, rest: 5}\n')
    out = tmp_path / 'run'
    cmd = [str(ROOT / 'tools' / 'protocol'), '--protocol', str(proto), '--out', str(out), '--speedup', '30',
           '--namespace', 'tank7', '--no-progress', '--seed', '5']
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=220)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    from fishrig_tools import bagio
    meta = json.loads((out / 'protocol.json').read_text())
    assert meta['protocol']['name'] == 'mine' and meta['namespace'] == '/tank7'
    assert meta['warm_start']['how'] == 'none (Q = 0)'
    assert [p['phase'] for p in meta['phases']] == ['warmup', 'edge_left_first', 'rest_before_heuristic_k6',
                                                    'heuristic_k6']
    assert not (out / 'warmup').exists() and not (out / 'rest_before_heuristic_k6').exists()
    for phase, mode, k, first_dir in (('edge_left_first', 'stay_at_edge', 8, -1),
                                      ('heuristic_k6', 'heuristic', 6, 1)):
        bag = bagio.read_bag(out / phase)
        assert all(t.startswith('/tank7/') for t in bag.topics()), bag.topics()
        msgs = [m for _, m in bag.deserialize('/tank7/agent/step')]
        assert len(msgs) == 24 and {m.mode for m in msgs} == {mode}
        dirs = [m.direction for m in msgs]
        # the phase starts in its own direction and flips every K steps
        assert dirs == [first_dir * (-1) ** (i // k) for i in range(24)], (phase, dirs)
    res = json.loads((out / 'analysis' / 'results.json').read_text())
    assert set(res['conditions']) == {'edge_left_first', 'heuristic_k6'}


def test_protocol_survives_a_kill_9_of_each_node_and_lists_the_gaps(tmp_path):
    from fishrig_tools.protocol import kill_run_process
    # strict lockstep: the clock waits while a node is down, so its restart loses no step
    out = tmp_path / 'run'
    cmd = quick_protocol_cmd(out, tmp_path / 'cache', '--speedup', 'max', '--steps-scale', '0.15',
                             '--seed', '4')
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    victims = ['lib/q_agent/agent_node', 'lib/virtual_fish_display/display_node', 'lib/fish_sim/sim_node']
    for line in proc.stdout:
        lines.append(line)
        if victims and ('phase train' in line or 'phase learned' in line or 'phase rest' in line
                        or 'graph running' in line):
            time.sleep(0.5)
            assert kill_run_process(out, victims.pop(0)) >= 1, ''.join(lines)
    assert proc.wait(60) == 0, ''.join(lines)
    meta = json.loads((out / 'protocol.json').read_text())
    gaps = meta['gaps']
    assert {g['process'] for g in gaps} == {'q_agent', 'virtual_fish_display', 'fish_sim'}, gaps
    assert all(g['steps_lost'] == 0 and g['restarted_after_s'] is not None for g in gaps), gaps
    assert [p['steps'] for p in meta['phases']] == [p['steps'] for p in meta['plan']]
    report = (out / 'analysis' / 'report.md').read_text()
    assert '## Gaps' in report and 'q_agent killed by SIGKILL' in report
    res = json.loads((out / 'analysis' / 'results.json').read_text())
    assert set(res['conditions']) == {'learned', 'stay_at_edge', 'no_stimulus'}


def test_protocol_resume_after_the_protocol_process_itself_is_killed(tmp_path):
    import signal
    out = tmp_path / 'run'
    cmd = quick_protocol_cmd(out, tmp_path / 'cache', '--speedup', 'max', '--steps-scale', '0.1',
                             '--seed', '6')
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if 'phase learned:' in line:            # learned is done, the next phase is running
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(30)
    resumed = subprocess.run([str(ROOT / 'tools' / 'protocol'), '--resume', str(out)], capture_output=True,
                             text=True, timeout=240)
    assert resumed.returncode == 0, ''.join(lines) + resumed.stdout + resumed.stderr
    # the killed protocol's graph stops by itself (its nodes watch their parent) or, if still there
    # when --resume looks, is stopped by it; either way nothing of it is left
    assert 'Traceback' not in resumed.stdout + resumed.stderr
    from fishrig_tools.protocol import leftover_processes
    assert leftover_processes(out) == [], resumed.stdout
    meta = json.loads((out / 'protocol.json').read_text())
    assert [p['phase'] for p in meta['phases']] == [p['phase'] for p in meta['plan']]
    assert meta['resumed'] and any('resumed with --resume' in g['cause'] for g in meta['gaps'])
    res = json.loads((out / 'analysis' / 'results.json').read_text())
    assert set(res['conditions']) == {'learned', 'stay_at_edge', 'no_stimulus'} and 'train' in res['training']
    for cond in res['conditions'].values():
        assert cond['n_left'] + cond['n_right'] == 90
