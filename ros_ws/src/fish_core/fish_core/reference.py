"""Reference (step-by-step, readable) simulation of the paper's MDP and the study's loops.

One agent step (duration ``step_period``, 1 s in the paper):
  1. state s = (w_real, w_virtual[, heading]) in the mirrored frame from the current positions;
  2. the policy picks an action index (draws from ``rng`` as documented in learner/policies);
  3. target cell clip(w_virtual + dw, 0, W-1) -> virtual target point (cell centre x, y_real now);
  4. one step of exact motion of both: the virtual fish by their closed-form lag, the school by
     ``SchoolModel.advance`` which sees the virtual position at every segment boundary inside the step;
  5. reward r = 2(x_real - 0.5) (guiding right; mirrored for left) at the end of the step, and s'.
In training, Q(s, a) is updated with (r, s') after each step.

The offline study guides towards the right edge only (direction = +1): by the paper's left-right
symmetry assumption the learned policy, expressed in the mirrored frame, applies to both directions.

The fast trainer (``fast.py``) implements exactly this, drawing its random numbers in the same
order; ``tests/model`` checks that the two give identical trajectories from one stream.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .cells import cell_of, heading_of, reward, target_point
from .learner import QLearner
from .params import (
    EVAL_STEPS,
    STEP_PERIOD,
    AgentParams,
    ParameterError,
    SchoolParams,
    UniformRNG,
    VirtualParams,
    check_direction,
    check_int,
    check_positive,
)
from .policies import check_policy, choose_action_index
from .school import SchoolModel
from .virtual import VirtualFish


class UniformStream:
    """A prerecorded stream of uniforms in [0, 1) with ``.random()`` (drop-in for a Generator's
    scalar ``random()``): lets the reference and the fast trainer consume the very same numbers."""

    def __init__(self, values: npt.ArrayLike) -> None:
        self.values = np.asarray(values, dtype=np.float64)
        self.pos = 0

    def random(self) -> float:
        if self.pos >= self.values.shape[0]:
            raise IndexError(f'uniform stream exhausted after {self.pos} draws')
        u = float(self.values[self.pos])
        self.pos += 1
        return u


class ReferenceSim:
    """The MDP of section 3.1 with the simulated school of section 4.1."""

    def __init__(self, agent: AgentParams = AgentParams(), school: SchoolParams = SchoolParams(),
                 virtual: VirtualParams = VirtualParams(), rng: UniformRNG | None = None, direction: int = 1,
                 step_period: float = STEP_PERIOD, x_real0: Sequence[float] = (0.5, 0.5),
                 x_virtual0: Sequence[float] = (0.5, 0.5)) -> None:
        self.agent = agent
        self.school_params = school
        self.virtual_params = virtual
        self.rng: UniformRNG = rng if rng is not None else np.random.default_rng()
        self.direction = check_direction(direction)
        self.step_period = check_positive('step_period (s)', step_period)
        self.x_real0 = tuple(float(v) for v in x_real0)
        self.x_virtual0 = tuple(float(v) for v in x_virtual0)
        self.reset()

    def reset(self) -> tuple[int, ...]:
        """Start positions; no random draw (the school's first segment starts at the first step)."""
        self.school = SchoolModel(self.school_params, self.rng, self.x_real0)
        self.virtual = VirtualFish(self.virtual_params, self.x_virtual0)
        self.heading = 0
        self._last_dx = 0.0
        self.n = 0
        return self.state()

    def mirror(self) -> tuple[int, ...]:
        """Switch the target direction. In the mirrored cell frame a switch IS the mirror image of
        the world, x -> 1 - x for the school, its segment target and the virtual group (y, the
        segment's remaining time and the random stream are untouched), so it is done that way:
        states and rewards are then computed exactly as before the switch."""
        (x, y), (tx, ty) = self.school.position, self.school.target
        self.school.position, self.school.target = (1.0 - x, y), (1.0 - tx, ty)
        (xv, yv), (tvx, tvy) = self.virtual.position, self.virtual.target
        self.virtual.position, self.virtual.target = (1.0 - xv, yv), (1.0 - tvx, tvy)
        self._last_dx = -self._last_dx
        self.heading = heading_of(self._last_dx, self.direction)
        return self.state()

    def state(self) -> tuple[int, ...]:
        W = self.agent.num_cells
        s: tuple[int, ...] = (cell_of(self.school.position[0], self.direction, W),
                              cell_of(self.virtual.position[0], self.direction, W))
        if self.agent.state_variant == 'heading':
            s = s + (self.heading,)
        return s

    def step(self, action_idx: int | None) -> tuple[float, tuple[int, ...]]:
        """Apply an action index (None: no virtual fish shown) for one step -> (reward, next state)."""
        W = self.agent.num_cells
        h = self.step_period
        x_before, y_real = self.school.position
        if action_idx is None:
            self.school.advance(h, None)          # nothing displayed: the virtual group stays put, unseen
        else:
            w_virtual = cell_of(self.virtual.position[0], self.direction, W)
            dw = int(action_idx) - self.agent.dw_max
            tx, ty, _ = target_point(w_virtual, dw, y_real, self.direction, W)
            self.virtual.set_target((tx, ty))
            self.school.advance(h, self.virtual.position_at)
            self.virtual.advance(h)
        x_after = self.school.position[0]
        self._last_dx = x_after - x_before
        self.heading = heading_of(self._last_dx, self.direction)
        self.n += 1
        return reward(x_after, self.direction), self.state()


@dataclass
class Trajectory:
    states: list[tuple[int, ...]] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)    # action index, -1 for no_stimulus
    rewards: list[float] = field(default_factory=list)

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(states (n, state length), actions (n,), rewards (n,)); an empty trajectory gives n = 0
        (and states of shape (0, 0))."""
        width = len(self.states[0]) if self.states else 0
        return (np.array(self.states, dtype=np.int64).reshape(len(self.states), width),
                np.array(self.actions, dtype=np.int64), np.array(self.rewards, dtype=np.float64))


def run_policy(sim: ReferenceSim, policy: str, n_steps: int, learner: QLearner | None = None,
               n_total: int | None = None, n_start: int = 0, record: Trajectory | None = None,
               switch_every: int = 0) -> float:
    """Run ``n_steps`` steps of ``policy`` on ``sim``; returns the mean reward.

    ``train``: epsilon-greedy with eps_n = 1 - n/(N-1) (n = n_start + i, N = n_total, default
    n_steps) and Q update after every step. ``learned``: greedy on ``learner.q``.
    ``switch_every`` K > 0: the target direction switches after every K-th step (n + 1 = K, 2K,
    ...; :meth:`ReferenceSim.mirror`), as in the rig protocol; no update spans a switch. The paper's
    simulation study guides one way only (K = 0).
    """
    switch_every = check_int('switch_every', switch_every, 0)
    check_policy(policy)
    n_steps = check_int('n_steps', n_steps, 0)
    if policy in ('train', 'learned') and learner is None:
        raise ParameterError(f'policy {policy!r} needs a learner')
    if n_total is None:
        n_total = n_steps
    rng = sim.rng
    params = sim.agent
    s = sim.state()
    total = 0.0
    for i in range(n_steps):
        eps = QLearner.epsilon(n_start + i, n_total) if policy == 'train' else 0.0
        a = choose_action_index(policy, s, params, rng=rng, learner=learner, epsilon=eps)
        r, s2 = sim.step(a)
        if policy == 'train':
            if learner is None:                 # (refused above; this narrows the type)
                raise ParameterError(f'policy {policy!r} needs a learner')
            assert a is not None                # 'train' always picks an action
            learner.update(s, a, r, s2)
        if record is not None:
            record.states.append(s)
            record.actions.append(-1 if a is None else a)
            record.rewards.append(r)
        total += r
        s = s2
        if switch_every and (n_start + i + 1) % switch_every == 0:
            s = sim.mirror()
    return total / n_steps if n_steps else 0.0


def train(n_train: int, agent: AgentParams = AgentParams(), school: SchoolParams = SchoolParams(),
          virtual: VirtualParams = VirtualParams(), rng: UniformRNG | None = None,
          record: Trajectory | None = None, q: npt.ArrayLike | None = None,
          switch_every: int = 0) -> QLearner:
    """Q-learning for N = n_train steps from a fresh sim (Q = 0 unless given) -> QLearner."""
    rng = rng if rng is not None else np.random.default_rng()
    learner = QLearner(agent, rng, q=q)
    sim = ReferenceSim(agent, school, virtual, rng)
    run_policy(sim, 'train', n_train, learner, n_total=n_train, record=record, switch_every=switch_every)
    return learner


def evaluate(policy: str, m_eval: int = EVAL_STEPS, agent: AgentParams = AgentParams(),
             school: SchoolParams = SchoolParams(), virtual: VirtualParams = VirtualParams(),
             rng: UniformRNG | None = None, learner: QLearner | None = None,
             record: Trajectory | None = None) -> float:
    """Mean reward R over ``m_eval`` steps of ``policy`` from a fresh sim."""
    rng = rng if rng is not None else np.random.default_rng()
    if learner is not None:
        learner.rng = rng
    sim = ReferenceSim(agent, school, virtual, rng)
    return run_policy(sim, policy, m_eval, learner, record=record)


def train_and_evaluate(n_train: int, m_eval: int = EVAL_STEPS, agent: AgentParams = AgentParams(),
                       school: SchoolParams = SchoolParams(), virtual: VirtualParams = VirtualParams(),
                       rng: UniformRNG | None = None, record: Trajectory | None = None,
                       switch_every: int = 0) -> tuple[float, np.ndarray]:
    """One trial of the study: train N steps (switching target every ``switch_every`` steps if > 0),
    then R of the greedy policy over M fresh steps guiding one way (the study's R).
    Returns (R, q). Both phases draw from the same ``rng`` (in this order)."""
    rng = rng if rng is not None else np.random.default_rng()
    learner = train(n_train, agent, school, virtual, rng, record=record, switch_every=switch_every)
    R = evaluate('learned', m_eval, agent, school, virtual, rng, learner, record=record)
    return R, learner.q
