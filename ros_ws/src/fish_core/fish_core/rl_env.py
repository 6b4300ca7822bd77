"""The agent's task for deep RL (issue 19): many simulated rigs stepped at once, observed as the rig
measures them (``rl_obs``), on either school model, plus a Gymnasium wrapper of one of them.

No second school model: every env is the compiled model the fast trainers run (``fast._run`` for the
centroid model, ``ibm_fast._run`` for the individual-based one), stepped one agent step at a time
with an action chosen outside (mode ``fast.GIVEN_ACTION`` + index, no draw), so the trajectories are
the reference's for the same draws (``tests/model/test_rl_env.py`` checks it against
``reference.ReferenceSim`` step by step). The centroid model's batch runs in one compiled loop over
the envs (:func:`_step_batch`).

- Each env has its own stream, ``FastRNG.from_seed([seed, env index])``: a run is the same for a
  seed whatever else runs.
- Every env starts fresh (school and virtual group at (0.5, 0.5) for the centroid model, the fish's
  places drawn for the individual-based one) and never ends (the task is continuing; the study's
  evaluations are runs of a fixed number of steps from a fresh start).
- ``switch_every`` K > 0: the target direction flips after every K-th step, as in the rig protocol
  (the world is mirrored, as the fast trainers do; the observation's absolute direction flips).
- Actions: index 0..|A|-1 (Δw = index - dw_max); -1 shows no virtual fish for that step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from . import fast
from .fast import GIVEN_ACTION, FastRNG, FastSim
from .params import AgentParams, ParameterError, SchoolParams, VirtualParams, check_int
from .rl_obs import ObservationBuilder, check_reward, obs_size, shaped_reward

NO_STIMULUS = -1
_NO_STIMULUS_MODE = fast.MODE['no_stimulus']


@nb.njit(cache=True, error_model='numpy')
def _step_batch(modes, n, switch_every, cfg, icfg, bounds, centres, q, sims, bufs, ctls, sts, rec_s,
                rec_a, rec_r, rewards):
    """One agent step of every centroid env (row i of sims / bufs / ctls / sts) with its mode."""
    for i in range(modes.shape[0]):
        rewards[i] = fast._run(modes[i], 1, n, 1, cfg, icfg, bounds, centres, q, sims[i], bufs[i],
                               ctls[i], sts[i], rec_s, rec_a, rec_r, switch_every)


def _modes(actions: np.ndarray, num_actions: int) -> np.ndarray:
    a = np.asarray(actions, dtype=np.int64)
    if a.ndim != 1 or np.any((a < NO_STIMULUS) | (a >= num_actions)):
        raise ParameterError(f'actions must be a 1-D array of indices -1..{num_actions - 1}')
    return np.where(a == NO_STIMULUS, _NO_STIMULUS_MODE, GIVEN_ACTION + a)


@dataclass(frozen=True)
class SchoolSpec:
    """Which school the envs simulate: ``model`` 'centroid' (``SchoolParams``) or 'ibm'
    (``ibm.IBMParams`` with ``n_fish``, ``k_neighbours``); ``p_ignore`` for either."""
    model: str = 'centroid'
    p_ignore: float = 0.6
    n_fish: int = 5
    k_neighbours: int = 2

    def __post_init__(self) -> None:
        if self.model not in ('centroid', 'ibm'):
            raise ParameterError(f'school model must be centroid or ibm, got {self.model!r}')
        SchoolParams(p_ignore=self.p_ignore)      # ParameterError names p_ignore


class _CentroidBatch:
    """n centroid envs in stacked arrays (one FastSim's configuration, one stream per row)."""

    def __init__(self, rngs: list[FastRNG], spec: SchoolSpec, agent: AgentParams,
                 virtual: VirtualParams) -> None:
        self.proto = FastSim(agent, SchoolParams(p_ignore=spec.p_ignore), virtual, rngs[0])
        if len({r.buf.shape[0] for r in rngs}) != 1:
            raise ParameterError('the envs\' uniform streams must have the same length')
        self.bufs = np.stack([r.buf for r in rngs])
        self.ctls = np.stack([r.ctl for r in rngs])
        self.sts = np.stack([r.state for r in rngs])
        self.sims = np.tile(self.proto.sim, (len(rngs), 1))
        self.q = np.zeros((1, agent.num_actions))
        self.rec = (np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))

    def step(self, modes: np.ndarray, n: int, switch_every: int) -> np.ndarray:
        r = np.empty(modes.shape[0])
        p = self.proto
        _step_batch(modes, n, switch_every, p.cfg, p.icfg, p.bounds, p.centres, self.q, self.sims,
                    self.bufs, self.ctls, self.sts, *self.rec, r)
        return r

    def measured(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centroid, spread, virtual) in the mirrored frame, (n, 2) each; the spread is 0."""
        s = self.sims
        return s[:, 0:2].copy(), np.zeros((s.shape[0], 2)), s[:, 2:4].copy()


class _IBMBatch:
    """n individual-based envs, one ``ibm_fast.FastIBM`` each (stepped in turn)."""

    def __init__(self, rngs: list[FastRNG], spec: SchoolSpec, agent: AgentParams,
                 virtual: VirtualParams) -> None:
        from .ibm import IBMParams
        from .ibm_fast import FastIBM
        ibm = IBMParams(n_fish=spec.n_fish, k_neighbours=spec.k_neighbours, p_ignore=spec.p_ignore)
        self.sims = [FastIBM(ibm, agent, virtual, r) for r in rngs]

    def step(self, modes: np.ndarray, n: int, switch_every: int) -> np.ndarray:
        from .ibm_fast import _run
        r = np.empty(len(self.sims))
        for i, s in enumerate(self.sims):
            g = s.rng
            rec = (np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0),
                   np.zeros((0, 5)))
            r[i] = _run(int(modes[i]), 1, n, 1, s.acfg, s.icfg, s.bounds, s.centres,
                        np.zeros((1, s.agent.num_actions)), s.sim, s.F, s.cfg, s.offs, s.frame, s.shape,
                        s.seen, int(s.counts[2]), s.turns, g.buf, g.ctl, g.state, s.counts, *rec,
                        switch_every)
        return r

    def measured(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = np.array([s.measured for s in self.sims])
        from .ibm_fast import _XV, _YV
        v = np.array([(s.sim[_XV], s.sim[_YV]) for s in self.sims])
        return m[:, 0:2], np.sqrt(np.maximum(m[:, 2:4], 0.0)), v


class VecSchoolEnv:
    """``n_envs`` simulated rigs stepped together: ``reset() -> obs``, ``step(actions) -> (obs,
    rewards, info)`` with (n_envs, OBS_SIZE) float32 observations (``rl_obs``) and the selected
    reward; ``info`` holds each env's absolute centroid x (``x_real``), the direction of the step
    just taken and the guidance reward r_n. ``rngs`` (one ``FastRNG`` each) replaces the seeded
    streams (the identity test's prerecorded ones)."""

    def __init__(self, n_envs: int, seed: int = 0, school: SchoolSpec = SchoolSpec(),
                 reward: str = 'guidance', switch_every: int = 0, agent: AgentParams = AgentParams(),
                 virtual: VirtualParams = VirtualParams(), rngs: list[FastRNG] | None = None) -> None:
        self.n_envs = check_int('n_envs', n_envs, 1)
        self.switch_every = check_int('switch_every', switch_every, 0)
        self.reward_name = check_reward(reward)
        if agent.state_variant != 'paper':
            raise ParameterError('the deep-RL envs use state_variant=paper parameters')
        self.agent, self.virtual, self.school, self.seed = agent, virtual, school, int(seed)
        self.num_actions = agent.num_actions
        self.obs_size = obs_size(self.num_actions)
        self._rngs = rngs
        self.obs = ObservationBuilder(self.n_envs, self.num_actions, self.switch_every)
        self.reset()

    def _streams(self) -> list[FastRNG]:
        if self._rngs is not None:
            if len(self._rngs) != self.n_envs:
                raise ParameterError(f'rngs must hold n_envs = {self.n_envs} streams')
            return self._rngs
        return [FastRNG.from_seed([self.seed, i]) for i in range(self.n_envs)]

    def reset(self) -> np.ndarray:
        """Fresh start of every env (new streams from the seed: a reset replays the same run)."""
        batch = _IBMBatch if self.school.model == 'ibm' else _CentroidBatch
        self.batch = batch(self._streams(), self.school, self.agent, self.virtual)
        self.n = 0
        centroid, spread, virtual = self.batch.measured()
        self.obs.reset(centroid, virtual, spread)
        return self.obs.observe()

    @property
    def direction(self) -> np.ndarray:
        return self.obs.direction.copy()

    def absolute(self, xy: np.ndarray) -> np.ndarray:
        """Mirrored-frame points (n, 2) -> absolute viewport points under each env's direction."""
        out = np.array(xy, dtype=np.float64)
        out[:, 0] = self.obs.mirrored_x(out[:, 0])      # the mirror is its own inverse
        return out

    def mirrored_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(w_real, w_virtual) of every env: the table's state (cells.cell_of in the mirrored frame)."""
        from .cells import cell_of
        centroid, _, virtual = self.batch.measured()
        W = self.agent.num_cells
        return (np.array([cell_of(x, 1, W) for x in centroid[:, 0]]),
                np.array([cell_of(x, 1, W) for x in virtual[:, 0]]))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, dtype=np.int64)
        modes = _modes(actions, self.num_actions)
        if modes.shape[0] != self.n_envs:
            raise ParameterError(f'actions must hold one index per env ({self.n_envs})')
        direction = self.obs.direction.copy()
        guidance = self.batch.step(modes, self.n, self.switch_every)
        self.n += 1
        K = self.switch_every
        self.obs.steps_since_switch[:] = self.n % K if K else self.n
        if K and self.n % K == 0:
            self.obs.direction[:] = -self.obs.direction
        centroid, spread, virtual = self.batch.measured()
        self.obs.push(self.absolute(centroid), spread, self.absolute(virtual), actions)
        # absolute x: at a switch the world and the frame flip together (x -> 1 - (1 - x))
        info = {'x_real': self.obs.centroids[:, 0, 0].copy(), 'direction': direction, 'guidance': guidance}
        return self.obs.observe(), shaped_reward(guidance, spread, self.reward_name), info


def warm_up() -> None:
    """Compile (or load from the numba cache) the batch step."""
    env = VecSchoolEnv(2, switch_every=2)
    for a in (0, 4, NO_STIMULUS):
        env.step(np.array([a, 2]))
