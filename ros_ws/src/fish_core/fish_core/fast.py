"""Fast trainer: the reference model + learner (``reference.py``) as one numba-compiled loop.

It implements exactly the same step as the reference (see reference.py and school.py for the order
of operations and of random draws) and draws its uniforms from a small array-backed generator:

- ``FastRNG.from_seed(seed)``: a buffer of uniforms refilled from xoshiro256+ (53-bit doubles in
  [0, 1)) whenever it runs out (production runs);
- ``FastRNG.from_stream(values)``: the buffer IS a prerecorded stream (exhaustion is an error), the
  same stream the identity test feeds to the reference through ``reference.UniformStream``.
Both modes run the very same compiled code; only the (rare) refill differs.

The offline study guides towards the right (direction = +1): by the paper's symmetry assumption
the mirrored-frame policy applies to both directions. Floating point: no fastmath, every
expression written as in the reference, exp factors of a whole step precomputed
(exp(-inv_tau * step_period)) and used only where the reference computes that same value.

Q is stored as a 2-D view (S, A) of the reference's (W, W[, 2], A) table (C order), state index
s = (w_real * W + w_virtual) * H + heading with H = 1 ('paper') or 2 ('heading').
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, overload

import numba as nb
import numpy as np
import numpy.typing as npt

from .lag import lag_factor
from .params import (
    EVAL_STEPS,
    STEP_PERIOD,
    AgentParams,
    ParameterError,
    SchoolParams,
    VirtualParams,
    check_int,
)
from .policies import HEURISTIC_LEAD, check_policy

MODE = {'train': 0, 'learned': 1, 'heuristic': 2, 'stay_at_edge': 3, 'no_stimulus': 4, 'random': 5}
# mode GIVEN_ACTION + a: the action index a chosen outside the loop, no draw (fish_core.rl_env's
# policies, e.g. a network, step the same compiled school)
GIVEN_ACTION = 100
RNG_BUFFER = 512

# sim state layout
_XR, _YR, _XV, _YV, _TX, _TY, _REM, _HEAD = range(8)
_SIM_SIZE = 8

_U11 = np.uint64(11)
_U17 = np.uint64(17)
_U45 = np.uint64(45)
_U19 = np.uint64(19)
_INV53 = 1.0 / 9007199254740992.0   # 2**-53


@nb.njit(cache=True, inline='always', error_model='numpy')
def xoshiro_next(s0, s1, s2, s3):
    """One xoshiro256+ step: (output, next state). Its top bits make the uniforms (53 here, 52 in
    ``fast_lanes``)."""
    result = s0 + s3
    t = s1 << _U17
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << _U45) | (s3 >> _U19)
    return result, s0, s1, s2, s3


@nb.njit(cache=True)
def _refill(buf, st):
    """xoshiro256+ -> buf (doubles in [0, 1) from the top 53 bits)."""
    s0 = st[0]
    s1 = st[1]
    s2 = st[2]
    s3 = st[3]
    for i in range(buf.shape[0]):
        result, s0, s1, s2, s3 = xoshiro_next(s0, s1, s2, s3)
        buf[i] = np.float64(result >> _U11) * _INV53
    st[0] = s0
    st[1] = s1
    st[2] = s2
    st[3] = s3


@nb.njit(cache=True)
def _refill_at(buf, ctl, st):
    """Buffer exhausted: refill from xoshiro (seeded mode) or fail (stream mode); returns index 0."""
    if ctl[1] != 0:
        raise IndexError('uniform stream exhausted')
    _refill(buf, st)
    return 0


@nb.njit(cache=True, inline='always', error_model='numpy')
def _next_index(ctl, n):
    """Index of the next uniform in the buffer, or -1 when it must be refilled first.
    (Kept free of nested calls: numba then compiles the draw to a few instructions; a helper that
    itself calls a function with array arguments costs ~40 ns per draw in reference counting.)"""
    i = ctl[0]
    if i >= n:
        return -1
    ctl[0] = i + 1
    return i


@nb.njit(cache=True)
def _uniform(buf, ctl, st):
    j = _next_index(ctl, buf.shape[0])
    if j < 0:
        j = _refill_at(buf, ctl, st)
        ctl[0] = 1
    return buf[j]


@nb.njit(cache=True, inline='always', error_model='numpy')
def _cell_right(x, W, bounds):
    """Same as cells.cell_of(x, +1, W) (bounds[k] = k / W)."""
    x = min(max(x, 0.0), 1.0)
    k = int(math.floor(x * W))
    k = min(max(k, 0), W - 1)
    if k > 0 and x < bounds[k]:
        k -= 1
    elif k < W - 1 and x >= bounds[k + 1]:
        k += 1
    return k


@nb.njit(cache=True, inline='always', error_model='numpy')
def _argmax(q, s, A):
    """(first maximal index, max, number of ties) of row s."""
    best = q[s, 0]
    k = 1
    arg = 0
    for a in range(1, A):
        v = q[s, a]
        if v > best:
            best = v
            k = 1
            arg = a
        elif v == best:
            k += 1
    return arg, best, k


@nb.njit(cache=True, inline='always', error_model='numpy')
def _nth_max(q, s, A, best, j):
    """Index of the j-th (0-based, index order) action of row s whose value equals best."""
    for a in range(A):
        if q[s, a] == best:
            if j == 0:
                return a
            j -= 1
    return A - 1   # unreachable


@nb.njit(cache=True, inline='always', error_model='numpy')
def _q_update(q, s, a, r, s2, A, alpha, gamma):
    """Q(s, a) += alpha (r + gamma max_b Q(s2, b) - Q(s, a)) (learner.QLearner.update)."""
    m = q[s2, 0]
    for b in range(1, A):
        if q[s2, b] > m:
            m = q[s2, b]
    q_sa = q[s, a]
    q[s, a] = q_sa + alpha * (r + gamma * m - q_sa)


@nb.njit(cache=True, error_model='numpy')
def _run(mode, n_steps, n_start, n_total, cfg, icfg, bounds, centres, q, sim, buf, ctl, st,
         rec_s, rec_a, rec_r, switch_every):
    """n_steps steps of one policy; returns the sum of rewards. Records if rec_r.size >= n_steps.
    switch_every K > 0: mirror the world (a target switch) after steps n + 1 = K, 2K, ...
    The paper's shape (W = 10, dw_max = 2) runs with W, dw_max and |A| as constants: the compiler then
    unrolls the loops over actions (bench_trainer measures the gain against :func:`_run_generic`);
    any other shape runs the same loop with them read at run time. (Each constant shape is one more
    copy of the loop to compile, ~8 CPU-s once, cached.)"""
    W = icfg[0]
    dw_max = icfg[1]
    A = icfg[2]
    H = icfg[3]
    if W == 10 and dw_max == 2 and A == 5:
        return _steps(10, 2, 5, H, mode, n_steps, n_start, n_total, cfg, icfg, bounds, centres, q, sim,
                      buf, ctl, st, rec_s, rec_a, rec_r, switch_every)
    return _steps(W, dw_max, A, H, mode, n_steps, n_start, n_total, cfg, icfg, bounds, centres, q, sim,
                  buf, ctl, st, rec_s, rec_a, rec_r, switch_every)


@nb.njit(cache=True, error_model='numpy')
def _run_generic(mode, n_steps, n_start, n_total, cfg, icfg, bounds, centres, q, sim, buf, ctl, st,
                 rec_s, rec_a, rec_r, switch_every):
    """:func:`_run` with every shape read at run time (the kernel before the constant shape; the
    baseline of bench_trainer's ratio)."""
    return _steps(icfg[0], icfg[1], icfg[2], icfg[3], mode, n_steps, n_start, n_total, cfg, icfg, bounds,
                  centres, q, sim, buf, ctl, st, rec_s, rec_a, rec_r, switch_every)


@nb.njit(cache=True, inline='always', error_model='numpy')
def _steps(W, dw_max, A, H, mode, n_steps, n_start, n_total, cfg, icfg, bounds, centres, q, sim, buf, ctl,
           st, rec_s, rec_a, rec_r, switch_every):
    """The step loop of :func:`_run` (inlined into it, so constant shapes reach the compiler)."""
    gamma = cfg[0]
    alpha = cfg[1]
    dt_max = cfg[2]
    theta2 = cfg[3]
    p_react = cfg[4]
    dx_max = cfg[5]
    dy_max = cfg[6]
    kr = cfg[7]
    kv = cfg[8]
    h = cfg[9]
    e_r = cfg[10]
    e_v = cfg[11]
    lead = icfg[4]
    record = rec_r.shape[0] >= n_steps and n_steps > 0
    heading_state = H == 2
    stim = mode != 4

    xr = sim[_XR]
    yr = sim[_YR]
    xv = sim[_XV]
    yv = sim[_YV]
    tx = sim[_TX]
    ty = sim[_TY]
    rem = sim[_REM]
    head = int(sim[_HEAD])
    denom = n_total - 1
    # random draws: u = buf[j], j += 1, refilling (or failing, in stream mode) at the end of buf
    nbuf = buf.shape[0]
    j = ctl[0]

    wr = _cell_right(xr, W, bounds)
    wv = _cell_right(xv, W, bounds)
    s = (wr * W + wv) * H + (head if heading_state else 0)
    total = 0.0
    for i in range(n_steps):
        # --- action -------------------------------------------------------------------------
        greedy = mode == 1
        if mode == 0:
            if n_total <= 1:
                eps = 0.0
            else:
                eps = 1.0 - (n_start + i) / denom
                eps = min(max(eps, 0.0), 1.0)
            if j >= nbuf:
                j = _refill_at(buf, ctl, st)
            u = buf[j]
            j += 1
            if u < eps:
                if j >= nbuf:
                    j = _refill_at(buf, ctl, st)
                a = int(buf[j] * A)
                j += 1
            else:
                greedy = True
        elif mode == 2:
            d = wr + lead - wv
            a = min(max(d, -dw_max), dw_max) + dw_max
        elif mode == 3:
            a = A - 1
        elif mode == 5:
            if j >= nbuf:
                j = _refill_at(buf, ctl, st)
            a = int(buf[j] * A)
            j += 1
        elif mode >= GIVEN_ACTION:
            a = mode - GIVEN_ACTION
        elif mode != 1:
            a = -1
        if greedy:          # train (not exploring) and learned: the max, ties broken by one draw
            a, best, k = _argmax(q, s, A)
            if k > 1:
                if j >= nbuf:
                    j = _refill_at(buf, ctl, st)
                a = _nth_max(q, s, A, best, int(buf[j] * k))
                j += 1
        # --- virtual target point (cell centre x, y_real now) --------------------------------
        x_before = xr
        if stim:
            wt = min(max(wv + a - dw_max, 0), W - 1)
            tvx = centres[wt]
            tvy = yr
        else:
            tvx = xv
            tvy = yv
        # --- one step of exact motion: school (piecewise to each segment boundary) -----------
        t = 0.0
        while True:
            left = h - t
            if rem > left:
                f = e_r if left == h else math.exp(-kr * left)
                xr = tx + (xr - tx) * f
                yr = ty + (yr - ty) * f
                rem -= left
                break
            piece = rem
            f = e_r if piece == h else math.exp(-kr * piece)
            xr = tx + (xr - tx) * f
            yr = ty + (yr - ty) * f
            t += piece
            # segment boundary at time t: duration, then target
            if j >= nbuf:
                j = _refill_at(buf, ctl, st)
            rem = dt_max * (1.0 - buf[j])
            j += 1
            react = False
            if stim:
                fv = e_v if t == h else math.exp(-kv * t)
                vx = tvx + (xv - tvx) * fv
                vy = tvy + (yv - tvy) * fv
                ddx = vx - xr
                ddy = vy - yr
                if ddx * ddx + ddy * ddy <= theta2:
                    if j >= nbuf:
                        j = _refill_at(buf, ctl, st)
                    react = buf[j] < p_react
                    j += 1
            if react:
                nx = vx
                ny = vy
            else:
                if j >= nbuf:
                    j = _refill_at(buf, ctl, st)
                nx = xr + dx_max * (2.0 * buf[j] - 1.0)
                j += 1
                if j >= nbuf:
                    j = _refill_at(buf, ctl, st)
                ny = yr + dy_max * (2.0 * buf[j] - 1.0)
                j += 1
            tx = min(max(nx, 0.0), 1.0)
            ty = min(max(ny, 0.0), 1.0)
        # --- virtual fish: closed-form lag over the whole step -------------------------------
        if stim:
            xv = tvx + (xv - tvx) * e_v
            yv = tvy + (yv - tvy) * e_v
        # --- reward, next state, learning ----------------------------------------------------
        head = 1 if xr - x_before > 0.0 else 0
        r = 2.0 * (min(max(xr, 0.0), 1.0) - 0.5)
        wr = _cell_right(xr, W, bounds)
        wv = _cell_right(xv, W, bounds)
        s2 = (wr * W + wv) * H + (head if heading_state else 0)
        if mode == 0:
            _q_update(q, s, a, r, s2, A, alpha, gamma)
        if record:
            rec_s[i, 0] = s // H // W
            rec_s[i, 1] = (s // H) % W
            rec_s[i, 2] = s % H if heading_state else 0
            rec_a[i] = a
            rec_r[i] = r
        total += r
        s = s2
        if switch_every > 0 and (n_start + i + 1) % switch_every == 0:
            # target switch = mirror image of the world in this frame (ReferenceSim.mirror)
            head = 1 if x_before - xr > 0.0 else 0
            xr = 1.0 - xr
            tx = 1.0 - tx
            xv = 1.0 - xv
            wr = _cell_right(xr, W, bounds)
            wv = _cell_right(xv, W, bounds)
            s = (wr * W + wv) * H + (head if heading_state else 0)
    sim[_XR] = xr
    sim[_YR] = yr
    sim[_XV] = xv
    sim[_YV] = yv
    sim[_TX] = tx
    sim[_TY] = ty
    sim[_REM] = rem
    sim[_HEAD] = head
    ctl[0] = j
    return total


class FastRNG:
    """Array-backed uniform source shared by every compiled loop (see module docstring)."""

    def __init__(self, buf: np.ndarray, ctl: np.ndarray, state: np.ndarray) -> None:
        self.buf, self.ctl, self.state = buf, ctl, state

    @classmethod
    def from_seed(cls, seed: int | Sequence[int] | np.random.SeedSequence | None) -> FastRNG:
        """xoshiro256+ seeded from ``numpy.random.SeedSequence(seed)`` (int, sequence or SeedSequence)."""
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        state = ss.generate_state(4, np.uint64)
        if not state.any():
            state[0] = 1
        buf = np.empty(RNG_BUFFER, dtype=np.float64)
        ctl = np.array([RNG_BUFFER, 0], dtype=np.int64)   # empty buffer: refill on first draw
        return cls(buf, ctl, state)

    @classmethod
    def from_stream(cls, values: npt.ArrayLike) -> FastRNG:
        buf = np.ascontiguousarray(values, dtype=np.float64)
        return cls(buf, np.array([0, 1], dtype=np.int64), np.zeros(4, dtype=np.uint64))

    @property
    def consumed(self) -> int:
        """Draws taken so far (stream mode)."""
        return int(self.ctl[0])

    def random(self) -> float:
        """One uniform from the same source (Python side; rarely needed)."""
        return float(_uniform_py(self.buf, self.ctl, self.state))


@nb.njit(cache=True)
def _uniform_py(buf, ctl, st):
    return _uniform(buf, ctl, st)


def policy_mode_and_q(policy: str, q: np.ndarray | None, agent: AgentParams) -> tuple[int, np.ndarray]:
    """A compiled run's policy code (``MODE``) and its Q table, checked (C-contiguous float64 of the
    agent's shape); a fresh zero table for the policies that read none."""
    check_policy(policy)
    mode = MODE[policy]
    if q is None:
        if mode in (0, 1):
            raise ParameterError(f'policy {policy!r} needs a Q table')
        q = np.zeros(agent.q_shape, dtype=np.float64)
    if q.shape != agent.q_shape or q.dtype != np.float64 or not q.flags.c_contiguous:
        raise ParameterError(f'q must be a C-contiguous float64 array of shape {agent.q_shape}')
    return mode, q


def trainer_config(agent: AgentParams, school: SchoolParams, virtual: VirtualParams, h: float) -> np.ndarray:
    """The compiled loops' float parameters (``fast._steps``, ``fast_lanes._lanes`` read them by index)."""
    return np.array([
        agent.gamma, agent.alpha, school.dt_max, school.theta * school.theta, 1.0 - school.p_ignore,
        school.dx_max, school.dy_max, school.inv_tau_real, virtual.inv_tau_virtual, h,
        lag_factor(school.inv_tau_real, h), lag_factor(virtual.inv_tau_virtual, h)], dtype=np.float64)


class FastSim:
    """Compiled counterpart of ``reference.ReferenceSim`` + ``run_policy`` (direction +1)."""

    def __init__(self, agent: AgentParams = AgentParams(), school: SchoolParams = SchoolParams(),
                 virtual: VirtualParams = VirtualParams(), rng: FastRNG | None = None,
                 step_period: float = STEP_PERIOD, x_real0: Sequence[float] = (0.5, 0.5),
                 x_virtual0: Sequence[float] = (0.5, 0.5), lead: int = HEURISTIC_LEAD) -> None:
        self.agent, self.school, self.virtual = agent, school, virtual
        self.rng = rng if rng is not None else FastRNG.from_seed(None)
        h = float(step_period)
        if not h > 0:
            raise ParameterError(f'step_period must be > 0, got {step_period!r}')
        W = agent.num_cells
        self.cfg = trainer_config(agent, school, virtual, h)
        H = 2 if agent.state_variant == 'heading' else 1
        self.icfg = np.array([W, agent.dw_max, agent.num_actions, H, int(lead)], dtype=np.int64)
        self.bounds = np.array([k / W for k in range(W + 1)], dtype=np.float64)
        self.centres = np.array([(k + 0.5) / W for k in range(W)], dtype=np.float64)
        self.x_real0 = tuple(float(v) for v in x_real0)
        self.x_virtual0 = tuple(float(v) for v in x_virtual0)
        self.sim = np.zeros(_SIM_SIZE, dtype=np.float64)
        self.kernel = _run          # bench_trainer swaps in _run_generic for its baseline
        self.reset()

    def reset(self) -> None:
        """Fresh start (no draw), as ReferenceSim.reset."""
        s = self.sim
        s[_XR], s[_YR] = self.x_real0
        s[_XV], s[_YV] = self.x_virtual0
        s[_TX], s[_TY] = self.x_real0
        s[_REM] = 0.0
        s[_HEAD] = 0.0

    def new_q(self) -> np.ndarray:
        return np.zeros(self.agent.q_shape, dtype=np.float64)

    @overload
    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, record: Literal[False] = False, switch_every: int = 0) -> float:
        ...

    @overload
    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, *, record: Literal[True],
            switch_every: int = 0) -> tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        ...

    @overload
    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, record: bool = False,
            switch_every: int = 0) -> float | tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        ...

    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, record: bool = False,
            switch_every: int = 0) -> float | tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Run one policy; returns mean reward, or (mean, (states, actions, rewards)) if record.
        ``switch_every`` as in ``reference.run_policy``."""
        n_steps = check_int('n_steps', n_steps, 0)
        switch_every = check_int('switch_every', switch_every, 0)
        mode, q = policy_mode_and_q(policy, q, self.agent)
        q2 = q.reshape(-1, self.agent.num_actions)       # a view: updates land in q
        n_total = n_steps if n_total is None else int(n_total)
        if record:
            rec_s = np.zeros((n_steps, 3), dtype=np.int64)
            rec_a = np.zeros(n_steps, dtype=np.int64)
            rec_r = np.zeros(n_steps, dtype=np.float64)
        else:
            rec_s = np.zeros((0, 3), dtype=np.int64)
            rec_a = np.zeros(0, dtype=np.int64)
            rec_r = np.zeros(0, dtype=np.float64)
        r = self.rng
        total = self.kernel(mode, n_steps, int(n_start), n_total, self.cfg, self.icfg, self.bounds,
                            self.centres, q2, self.sim, r.buf, r.ctl, r.state, rec_s, rec_a, rec_r,
                            switch_every)
        mean = total / n_steps if n_steps else 0.0
        if record:
            if self.agent.state_variant == 'paper':
                rec_s = rec_s[:, :2]
            return mean, (rec_s, rec_a, rec_r)
        return mean

    @property
    def positions(self) -> tuple[tuple[float, float], tuple[float, float]]:
        s = self.sim
        return (s[_XR], s[_YR]), (s[_XV], s[_YV])


def train_fast(n_train: int, agent: AgentParams = AgentParams(), school: SchoolParams = SchoolParams(),
               virtual: VirtualParams = VirtualParams(), rng: FastRNG | None = None,
               q: npt.ArrayLike | None = None, switch_every: int = 0) -> np.ndarray:
    """Q-learning for N steps from a fresh sim -> Q (as reference.train)."""
    sim = FastSim(agent, school, virtual, rng)
    q = sim.new_q() if q is None else np.array(q, dtype=np.float64)
    sim.run('train', n_train, q, n_total=n_train, switch_every=switch_every)
    return q


def evaluate_fast(policy: str, m_eval: int = EVAL_STEPS, agent: AgentParams = AgentParams(),
                  school: SchoolParams = SchoolParams(), virtual: VirtualParams = VirtualParams(),
                  rng: FastRNG | None = None, q: np.ndarray | None = None) -> float:
    """Mean reward R over m_eval steps of ``policy`` from a fresh sim (as reference.evaluate)."""
    sim = FastSim(agent, school, virtual, rng)
    return sim.run(policy, m_eval, q)


def train_and_evaluate_fast(n_train: int, m_eval: int = EVAL_STEPS, agent: AgentParams = AgentParams(),
                            school: SchoolParams = SchoolParams(), virtual: VirtualParams = VirtualParams(),
                            rng: FastRNG | None = None, switch_every: int = 0) -> tuple[float, np.ndarray]:
    """One study trial (as reference.train_and_evaluate) -> (R, q)."""
    rng = rng if rng is not None else FastRNG.from_seed(None)
    sim = FastSim(agent, school, virtual, rng)
    q = sim.new_q()
    sim.run('train', n_train, q, n_total=n_train, switch_every=switch_every)
    sim.reset()
    R = sim.run('learned', m_eval, q)
    return R, q


def warm_up() -> None:
    """Compile (or load from the numba cache) every loop once, e.g. before forking workers."""
    for variant in ('paper', 'heading'):
        train_and_evaluate_fast(10, 10, AgentParams(state_variant=variant), rng=FastRNG.from_seed(0))
    FastRNG.from_seed(0).random()
