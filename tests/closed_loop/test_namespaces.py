"""Two simulated tanks in one ROS domain at once, each graph under its own namespace with its own sim
clock and recorder: each bag holds only its own tank's topics and steps."""

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]


def test_two_namespaced_tanks_share_a_domain_and_their_bags_do_not_mix(tmp_path):
    from fishrig_tools import bagio
    from fishrig_tools.analyze import analyze_paths

    tanks = {'tank1': ('random', 1), 'tank2': ('stay_at_edge', 2)}
    procs = {}
    for ns, (mode, seed) in tanks.items():
        cmd = [str(ROOT / 'tools' / 'graph'), 'sim', '--namespace', ns, '--record', str(tmp_path / ns),
               '--duration', '14', '--set', f'q_agent.mode={mode}', '--set', f'fish_sim.seed={seed}',
               '--set', 'fish_sim.speedup=10']
        procs[ns] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    outputs = {ns: p.communicate(timeout=120)[0] for ns, p in procs.items()}
    for ns, p in procs.items():
        assert p.returncode == 0, outputs[ns]

    for ns, (mode, _) in tanks.items():
        other = next(n for n in tanks if n != ns)
        bag = bagio.read_bag(tmp_path / ns)
        names = set(bag.topics())
        assert f'/{ns}/agent/step' in names and f'/{ns}/clock' in names, names
        assert all(t.startswith(f'/{ns}/') for t in names), names          # nothing of the other tank
        assert not any(t.startswith(f'/{other}/') or t in ('/clock', '/agent/step') for t in names)
        steps = [m for _, m in bag.deserialize(f'/{ns}/agent/step')]
        assert len(steps) > 20, f'{ns}: only {len(steps)} steps:\n{outputs[ns]}'
        assert {m.mode for m in steps} == {mode}                            # only this tank's agent
        # one agent on one clock: step indices and stamps increase without a jump back
        assert [m.step for m in steps] == sorted(m.step for m in steps)
        t = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in steps]
        assert t == sorted(t) and len(set(m.step for m in steps)) == len(steps)
        info = bag.run_info()
        assert info.get('namespace') == f'/{ns}'
        assert all(node.startswith(f'/{ns}/') for node in info.get('parameters', {})), info.get('parameters')

    # the analysis follows the namespace (the steps carry the direction)
    res = analyze_paths([str(tmp_path / 'tank2')], str(tmp_path / 'analysis'), formats=('png',))
    cond = res['conditions']['tank2']
    assert cond['n_left'] + cond['n_right'] > 20
