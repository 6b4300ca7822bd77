"""The graph in strict lockstep against the readable reference simulation, step for step.

The graph's agent and simulated school draw from two generators, numpy default_rng(seed) each; the
reference simulation is given the same two (its school's and its learner's), and the same Q table.
Guiding one way (the paper's study: no target switches), the 1000 training steps of the graph are
then the reference's: the same actions, the same positions to 1e-9 (the sim integrates the school
tick by tick, the reference a whole step at once, so the last bits of floating point differ)."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.graph, pytest.mark.timeout(300)]
N, SEED = 1000, 11


def test_strict_graph_takes_the_reference_simulations_steps(tmp_path):
    from fish_core.learner import QLearner
    from fish_core.params import AgentParams, SchoolParams, VirtualParams
    from fish_core.reference import ReferenceSim
    from fishrig_tools import bagio

    proto = tmp_path / 'one_way.yaml'
    proto.write_text('name: one_way\nswitch_every: 0\nphases:\n'
                     f'  - {{name: train, mode: train, steps: {N}}}\n')
    out = tmp_path / 'run'
    proc = subprocess.run([str(ROOT / 'tools' / 'protocol'), '--protocol', str(proto), '--speedup', 'max',
                           '--seed', str(SEED), '--out', str(out), '--no-analysis', '--no-progress'],
                          capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    steps = [m for _, m in bagio.read_bag(out / 'train').deserialize('/agent/step')]
    assert len(steps) == N

    agent, school, virtual = AgentParams(), SchoolParams(p_ignore=0.6), VirtualParams(inv_tau_virtual=3.0)
    sim = ReferenceSim(agent, school, virtual, np.random.default_rng(SEED))     # fish_sim's generator
    learner = QLearner(agent, np.random.default_rng(SEED))                       # q_agent's generator
    s = sim.state()
    worst = 0.0
    for n, m in enumerate(steps):
        (xr, yr), (xv, yv) = sim.school.position, sim.virtual.position
        assert (m.w_real, m.w_virtual) == s, f'step {n}: state {(m.w_real, m.w_virtual)} != reference {s}'
        worst = max(worst, abs(m.x_real - xr), abs(m.y_real - yr), abs(m.x_virtual - xv),
                    abs(m.y_virtual - yv))
        assert worst < 1e-9, f'step {n}: positions differ by {worst:g}'
        a = learner.select(s, learner.epsilon(n, N))
        assert m.action == a - agent.dw_max, f'step {n}: action {m.action} != reference {a - agent.dw_max}'
        r, s2 = sim.step(a)
        learner.update(s, a, r, s2)
        s = s2
    print(f'\n{N} steps: same states and actions, largest position difference {worst:.2e}')
