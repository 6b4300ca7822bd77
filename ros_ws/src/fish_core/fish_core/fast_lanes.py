"""Fast trainer, lanes stream: ``LANES`` independent trials in one compiled kernel, vectorised across
trials (AVX2: 4 doubles a vector), the same model as ``reference.py`` in distribution.

Why a second kernel: ``fast.py`` is one trial's serial chain with random branches (segment boundaries
at random times, reactions, exploration) and reproduces the reference's stream bit for bit. Here each
trial is a lane of a structure of arrays and the loop over lanes is the innermost loop, written
without branches (every branch is a select), so LLVM vectorises it:

- **Events, not steps.** One pass over the lanes advances each lane to its next event, whichever
  comes first: a segment boundary of the school (new duration and target) or the end of the agent's
  step (reward, Q update, next action). A step with k boundaries takes k + 1 passes (1.67 on
  average), and no lane idles while another handles several boundaries in one step.
- **Its own stream (``stream='lanes'``).** Each lane draws from its own xoshiro256+ (seeded from
  ``numpy.random.SeedSequence`` as ``fast.FastRNG.from_seed``), 4 uniforms per event (52-bit doubles
  in [0, 1) from the top bits: duration, reaction, dx, dy at a boundary; ε test, exploring action,
  tie-break at a step end), whether used or not. The model and the order of decisions are the
  reference's; only which uniform decides what differs, so a trial gives other numbers than the
  ``xoshiro`` stream of ``fast.py`` for the same seed, with the same statistics
  (tests/model/test_fast_lanes.py: two-sample tests over 100 seeds). Golden files use ``fast.py``.
- **exp in arithmetic.** ``_exp_neg`` (Cody-Waite reduction, degree-13 Taylor, 2^n from the exponent
  bits) vectorises where a libm call would not; within 2 ulp of ``math.exp`` (test). IEEE
  arithmetic only (no fastmath), so a lane's numbers do not depend on the vector width, on the
  other lanes or on the machine.
- The Q update's store is a second, scalar pass (an indexed store in the vectorised loop would
  stop LLVM vectorising it); the first pass computes it and already picks the next action from the
  updated row.

Q tables: one (S, A) slice per lane, flat, lane-major (``q[lane * S * A + s * A + a]``).
Supported: policies train, learned, heuristic, stay_at_edge, no_stimulus, random; both state
variants; one-way guiding only (no target switching: the study's task).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numba as nb
import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic

from .cells import cell_of
from .fast import trainer_config, xoshiro_next
from .params import STEP_PERIOD, AgentParams, ParameterError, SchoolParams, VirtualParams
from .policies import HEURISTIC_LEAD, check_policy

#: Trials per kernel call (a compile-time constant: 5 AVX2 vectors of doubles; the paper's grid has
#: 40 trials per N, two calls).
LANES = 20
MODE = {'train': 0, 'learned': 1, 'heuristic': 2, 'stay_at_edge': 3, 'no_stimulus': 4, 'random': 5}
PASSES_PER_CHECK = 32

# float state, field-major: st[F * LANES + lane]
(_XR, _YR, _TX, _TY, _REM, _T, _XV0, _YV0, _TVX, _TVY, _XB, _TOTAL, _S, _A, _I, _FRESH) = range(16)
# what the motion loop hands the Q loop in one pass
(_SNEW, _WR, _WV, _R, _END, _UACT, _UTIE, _EXPLORE) = range(16, 24)
_FIELDS = 24

_U12 = np.uint64(12)
_U52 = np.uint64(52)
_ONE_BITS = np.uint64(0x3FF0000000000000)
_BIAS = np.uint64(1023)
_LOG2E = 1.4426950408889634
_SHIFT = 6755399441055744.0          # 1.5 * 2**52: x + SHIFT rounds x to an integer in the low bits
_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2 (n * LN2_HI is exact for |n| < 2**21)
_LN2_LO = 1.90821492927058770002e-10


@intrinsic
def _f64_from_bits(typingctx, bits):
    """The double whose IEEE bits are the uint64 ``bits`` (an LLVM bitcast: vectorises)."""
    sig = types.float64(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return sig, codegen


@intrinsic
def _bits_of_f64(typingctx, x):
    """The IEEE bits of the double ``x`` as a uint64 (an LLVM bitcast)."""
    sig = types.uint64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.uint64))
    return sig, codegen


def _stack_buffer(dtype, count):
    """An intrinsic returning a pointer to ``count`` elements on the kernel's stack: memory that
    LLVM can tell apart from the Q table, so the lane loop's stores need no run-time alias check
    against the table's indexed loads (which it cannot bound) and the loop vectorises."""
    @intrinsic
    def buffer(typingctx):
        sig = types.CPointer(dtype)()

        def codegen(context, builder, signature, args):
            return cgutils.alloca_once(builder, context.get_value_type(dtype), size=count)
        return sig, codegen
    return buffer


_stack_state = _stack_buffer(types.float64, _FIELDS * LANES)
_stack_rng = _stack_buffer(types.uint64, 4 * LANES)
_stack_index = _stack_buffer(types.int64, LANES)


@nb.njit(cache=True, inline='always', error_model='numpy')
def _exp_neg(x):
    """exp(x) for x <= 0 in plain arithmetic (x below -708 gives exp(-708), never reached by the model
    within a few segments); within 2 ulp of math.exp."""
    x = max(x, -708.0)
    t = x * _LOG2E + _SHIFT
    n = t - _SHIFT
    r = (x - n * _LN2_HI) - n * _LN2_LO
    # exp(r) = sum r^k / k!, k <= 13, by Estrin's scheme (a short dependency chain: the lane loop
    # is bound by latency more than by throughput)
    r2 = r * r
    r4 = r2 * r2
    r8 = r4 * r4
    q0 = (1.0 + r) + (0.5 + r * (1.0 / 6.0)) * r2
    q1 = (1.0 / 24.0 + r * (1.0 / 120.0)) + (1.0 / 720.0 + r * (1.0 / 5040.0)) * r2
    q2 = (1.0 / 40320.0 + r * (1.0 / 362880.0)) + (1.0 / 3628800.0 + r * (1.0 / 39916800.0)) * r2
    q3 = 1.0 / 479001600.0 + r * (1.0 / 6227020800.0)
    p = (q0 + q1 * r4) + (q2 + q3 * r4) * r8
    scale = _f64_from_bits((_bits_of_f64(t) + _BIAS) << _U52)
    return p * scale


@nb.njit(cache=True, inline='always', error_model='numpy')
def _cell(x, Wf):
    """cells.cell_of(x, +1, W) as a float (boundaries k / W as doubles, as fast._cell_right)."""
    x = min(max(x, 0.0), 1.0)
    k = min(max(np.floor(x * Wf), 0.0), Wf - 1.0)
    k = k - 1.0 if (k > 0.0 and x < k / Wf) else k
    k = k + 1.0 if (k < Wf - 1.0 and x >= (k + 1.0) / Wf) else k
    return k


@nb.njit(cache=True, inline='always', error_model='numpy')
def _xoshiro(s0, s1, s2, s3):
    """One uniform in [0, 1) (the top 52 bits of xoshiro256+) and the generator's next state."""
    result, s0, s1, s2, s3 = xoshiro_next(s0, s1, s2, s3)
    return _f64_from_bits((result >> _U12) | _ONE_BITS) - 1.0, s0, s1, s2, s3


@nb.njit(cache=True, inline='always', error_model='numpy')
def _epsilon(n, denom):
    """QLearner.epsilon: 1 - n / (N - 1) clipped to [0, 1]; N <= 1 -> 0 (denom = N - 1)."""
    return min(max(1.0 - n / denom, 0.0), 1.0) if denom > 0 else 0.0


@nb.njit(cache=True, inline='always', error_model='numpy')
def _state_in(st_out):
    st = nb.carray(_stack_state(), (_FIELDS * LANES,))
    st[:] = st_out
    return st


@nb.njit(cache=True, inline='always', error_model='numpy')
def _rng_in(rs_out):
    rs = nb.carray(_stack_rng(), (4 * LANES,))
    rs[:] = rs_out
    return rs


@nb.njit(cache=True, inline='always', error_model='numpy')
def _lanes(W, dw_max, A, H, mode, n_end, n_total, cfg, lead, p_react, q, st_out, rs_out):
    """Every lane runs one policy from its state until it has made n_end steps since its reset
    (st[_I]; see the module docstring); ε_n = 1 - n / (n_total - 1) with n = st[_I]; each lane's
    reward sum accumulates in st[_TOTAL]. Returns the number of passes made. One pass: the motion
    loop (vectorised: no branch, no Q access, no integer conversion), then the Q loop (per lane,
    without branches: the update and the next action where the pass ended a step)."""
    gamma, alpha, dt_max, theta2, _, dx_max, dy_max, kr, kv, h, e_r, e_v = cfg   # fast.trainer_config
    Wf = float(W)
    Hf = float(H)
    SA = W * W * H * A
    denom = float(n_total - 1)
    stim = mode != 4
    learn = mode == 0
    heading = H == 2
    st = _state_in(st_out)
    rs = _rng_in(rs_out)
    ended = nb.carray(_stack_index(), (LANES,))
    passes = 0
    running = False
    for lane in range(LANES):
        running = running or st[_I * LANES + lane] < n_end
    while running:
        for _ in range(PASSES_PER_CHECK):
            for lane in range(LANES):          # motion: vectorised, every choice a select
                i = st[_I * LANES + lane]
                active = i < n_end
                fresh = st[_FRESH * LANES + lane] != 0.0   # just reset, or a new policy: choose an action
                xr = st[_XR * LANES + lane]
                yr = st[_YR * LANES + lane]
                tx = st[_TX * LANES + lane]
                ty = st[_TY * LANES + lane]
                rem = st[_REM * LANES + lane]
                t = st[_T * LANES + lane]
                xv0 = st[_XV0 * LANES + lane]
                yv0 = st[_YV0 * LANES + lane]
                tvx = st[_TVX * LANES + lane]
                tvy = st[_TVY * LANES + lane]
                r0, r1, r2, r3 = rs[lane], rs[LANES + lane], rs[2 * LANES + lane], rs[3 * LANES + lane]
                u0, s0, s1, s2, s3 = _xoshiro(r0, r1, r2, r3)
                u1, s0, s1, s2, s3 = _xoshiro(s0, s1, s2, s3)
                u2, s0, s1, s2, s3 = _xoshiro(s0, s1, s2, s3)
                u3, s0, s1, s2, s3 = _xoshiro(s0, s1, s2, s3)
                # the school up to the next event: a segment boundary (rem <= left) or the step's end
                left = h - t
                bnd = rem <= left and not fresh
                dt = rem if bnd else left
                f = e_r if dt == h else _exp_neg(-kr * dt)
                xr1 = xr if fresh else tx + (xr - tx) * f
                yr1 = yr if fresh else ty + (yr - ty) * f
                # at a boundary: duration, then target (reaction to the virtual group there)
                tb = t + rem
                fv = e_v if tb == h else _exp_neg(-kv * tb)
                vx = tvx + (xv0 - tvx) * fv
                vy = tvy + (yv0 - tvy) * fv
                ddx = vx - xr1
                ddy = vy - yr1
                react = stim and ddx * ddx + ddy * ddy <= theta2 and u1 < p_react[lane]
                nx = vx if react else xr1 + dx_max * (2.0 * u2 - 1.0)
                ny = vy if react else yr1 + dy_max * (2.0 * u3 - 1.0)
                # at the step's end: the virtual group's lag, reward, next state
                xv1 = xv0 if fresh else tvx + (xv0 - tvx) * e_v
                yv1 = yv0 if fresh else tvy + (yv0 - tvy) * e_v
                head = 1.0 if (heading and xr1 - st[_XB * LANES + lane] > 0.0) else 0.0
                r = 2.0 * (min(max(xr1, 0.0), 1.0) - 0.5)
                wr = _cell(xr1, Wf)
                wv = _cell(xv1, Wf)
                end = active and not bnd               # a step's end (or a fresh lane's start)
                stepped = end and not fresh
                st[_SNEW * LANES + lane] = st[_S * LANES + lane] if fresh else (wr * Wf + wv) * Hf + head
                st[_WR * LANES + lane] = wr
                st[_WV * LANES + lane] = wv
                st[_R * LANES + lane] = r
                st[_END * LANES + lane] = (2.0 if stepped else 1.0) if end else 0.0
                st[_UACT * LANES + lane] = u1
                st[_UTIE * LANES + lane] = u2
                eps = _epsilon(i if fresh else i + 1.0, denom)
                st[_EXPLORE * LANES + lane] = 1.0 if (learn and u0 < eps) else 0.0
                st[_XR * LANES + lane] = xr1 if active else xr
                st[_YR * LANES + lane] = yr1 if active else yr
                st[_TX * LANES + lane] = (min(max(nx, 0.0), 1.0) if bnd else tx) if active else tx
                st[_TY * LANES + lane] = (min(max(ny, 0.0), 1.0) if bnd else ty) if active else ty
                st[_REM * LANES + lane] = (dt_max * (1.0 - u0) if bnd else (rem if fresh else rem - left)) \
                    if active else rem
                st[_T * LANES + lane] = (tb if bnd else 0.0) if active else t
                st[_XV0 * LANES + lane] = xv1 if end else xv0
                st[_YV0 * LANES + lane] = yv1 if end else yv0
                st[_TVY * LANES + lane] = (yr1 if stim else yv1) if end else tvy
                st[_XB * LANES + lane] = xr1 if end else st[_XB * LANES + lane]
                st[_TOTAL * LANES + lane] += r if stepped else 0.0
                st[_I * LANES + lane] = i + 1.0 if stepped else i
                st[_FRESH * LANES + lane] = 0.0 if active else st[_FRESH * LANES + lane]
                rs[lane] = s0 if active else r0
                rs[LANES + lane] = s1 if active else r1
                rs[2 * LANES + lane] = s2 if active else r2
                rs[3 * LANES + lane] = s3 if active else r3
            n_ended = 0                     # the lanes whose pass ended a step (no branch)
            for lane in range(LANES):
                ended[n_ended] = lane
                n_ended += 1 if st[_END * LANES + lane] != 0.0 else 0
            for e in range(n_ended):        # Q: update, then the next action from the updated row
                # (no branch: masks are 0/1 factors; indices unsigned, so no negative-index fix-up)
                lane = ended[e]
                s_old = int(st[_S * LANES + lane])
                a_old = max(int(st[_A * LANES + lane]), 0)
                row = lane * SA + int(st[_SNEW * LANES + lane]) * A
                m = q[np.uint64(row)]
                for b in range(1, A):
                    m = max(m, q[np.uint64(row + b)])
                i_sa = np.uint64(lane * SA + s_old * A + a_old)
                q_sa = q[i_sa]
                update = 1.0 if (learn and st[_END * LANES + lane] == 2.0) else 0.0
                q[i_sa] = q_sa + (update * alpha) * (st[_R * LANES + lane] + gamma * m - q_sa)
                # greedy: the max of the row as updated, ties by the floor(u k)-th in index order
                best = q[np.uint64(row)]
                for b in range(1, A):
                    best = max(best, q[np.uint64(row + b)])
                k = 0
                for b in range(A):
                    k += int(q[np.uint64(row + b)] == best)
                j = int(st[_UTIE * LANES + lane] * k)
                a_greedy = 0
                c = 0
                for b in range(A):
                    hit = int(q[np.uint64(row + b)] == best)
                    a_greedy += b * hit * int(c == j)
                    c += hit
                a_random = int(st[_UACT * LANES + lane] * A)
                wr = int(st[_WR * LANES + lane])
                wv = int(st[_WV * LANES + lane])
                e = int(st[_EXPLORE * LANES + lane])
                a = e * a_random + (1 - e) * a_greedy
                if mode == 2:
                    a = min(max(wr + lead - wv, -dw_max), dw_max) + dw_max
                elif mode == 3:
                    a = A - 1
                elif mode == 4:
                    a = -1
                elif mode == 5:
                    a = a_random
                wt = min(max(wv + a - dw_max, 0), W - 1)
                st[_S * LANES + lane] = st[_SNEW * LANES + lane]
                st[_A * LANES + lane] = float(a)
                st[_TVX * LANES + lane] = (wt + 0.5) / Wf if stim else st[_XV0 * LANES + lane]
        passes += PASSES_PER_CHECK
        running = False
        for lane in range(LANES):
            running = running or st[_I * LANES + lane] < n_end
    st_out[:] = st
    rs_out[:] = rs
    return passes


@nb.njit(cache=True, error_model='numpy', nogil=True)
def _run_paper(mode, n_end, n_total, cfg, icfg, p_react, q, st, rs):
    """:func:`_lanes` with the paper's shape (W = 10, dw_max = 2, |A| = 5, the paper's state) as
    constants: the loops over actions unroll, so the loop over lanes is the innermost and vectorises."""
    return _lanes(10, 2, 5, 1, mode, n_end, n_total, cfg, icfg[4], p_react, q, st, rs)


@nb.njit(cache=True, error_model='numpy', nogil=True)
def _run_heading(mode, n_end, n_total, cfg, icfg, p_react, q, st, rs):
    """:func:`_run_paper` with the heading state (H = 2)."""
    return _lanes(10, 2, 5, 2, mode, n_end, n_total, cfg, icfg[4], p_react, q, st, rs)


@nb.njit(cache=True, error_model='numpy', nogil=True)
def _run_any(mode, n_end, n_total, cfg, icfg, p_react, q, st, rs):
    """:func:`_lanes` with every shape read at run time (the same results; LLVM vectorises less).
    Three functions, not one that branches on the shape: each compiles only when first used."""
    return _lanes(icfg[0], icfg[1], icfg[2], icfg[3], mode, n_end, n_total, cfg, icfg[4], p_react, q, st, rs)


def kernel_for(agent: AgentParams) -> Callable[..., int]:
    """The compiled kernel for an agent's shape."""
    if (agent.num_cells, agent.dw_max) == (10, 2):
        return _run_heading if agent.state_variant == 'heading' else _run_paper
    return _run_any


def _seed_state(seed: int | Sequence[int] | np.random.SeedSequence) -> np.ndarray:
    """xoshiro256+ state of one lane, as ``fast.FastRNG.from_seed``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    state = ss.generate_state(4, np.uint64)
    if not state.any():
        state[0] = 1
    return state


class LaneSim:
    """Up to ``LANES`` trials of one agent, school and virtual fish that differ only in p (and their
    seeds), run in one kernel call (direction +1, fresh starts as ``reference.ReferenceSim``).
    Lanes past the trials given run a copy of trial 0 (their results are not returned)."""

    def __init__(self, agent: AgentParams, schools: Sequence[SchoolParams], virtual: VirtualParams,
                 seeds: Sequence[int | Sequence[int] | np.random.SeedSequence],
                 step_period: float = STEP_PERIOD, x_real0: Sequence[float] = (0.5, 0.5),
                 x_virtual0: Sequence[float] = (0.5, 0.5), lead: int = HEURISTIC_LEAD) -> None:
        n = len(schools)
        if not 1 <= n <= LANES or len(seeds) != n:
            raise ParameterError(f'schools and seeds must be 1..{LANES} of each, got {n} and {len(seeds)}')
        s0 = schools[0]
        if any(replace_p(s, s0.p_ignore) != s0 for s in schools):
            raise ParameterError('schools of one LaneSim may differ only in p_ignore')
        h = float(step_period)
        if not h > 0:
            raise ParameterError(f'step_period must be > 0, got {step_period!r}')
        self.agent, self.n = agent, n
        self.cfg = trainer_config(agent, s0, virtual, h)     # its p is unused: p_react per lane
        H = 2 if agent.state_variant == 'heading' else 1
        self.icfg = np.array([agent.num_cells, agent.dw_max, agent.num_actions, H, int(lead)], dtype=np.int64)
        lane = [k if k < n else 0 for k in range(LANES)]
        self.p_react = np.array([1.0 - schools[k].p_ignore for k in lane], dtype=np.float64)
        states = [_seed_state(seeds[k]) for k in range(n)]
        self.rs = np.ascontiguousarray(np.stack([states[k] for k in lane], axis=1).reshape(-1))
        self.size = int(np.prod(agent.q_shape))
        self.q = np.zeros(LANES * self.size, dtype=np.float64)
        self.st = np.zeros(_FIELDS * LANES, dtype=np.float64)
        W = agent.num_cells
        self.s0 = float((cell_of(x_real0[0], 1, W) * W + cell_of(x_virtual0[0], 1, W)) * H)
        self.x_real0 = tuple(float(v) for v in x_real0)
        self.x_virtual0 = tuple(float(v) for v in x_virtual0)
        self.kernel = kernel_for(agent)
        self.mode = -1
        self.reset()

    def _field(self, f: int) -> np.ndarray:
        return self.st[f * LANES:(f + 1) * LANES]

    def reset(self) -> None:
        """Fresh start of every lane (no draw), as ReferenceSim.reset; Q tables are kept."""
        self.st[:] = 0.0
        for f, v in ((_XR, self.x_real0[0]), (_YR, self.x_real0[1]), (_TX, self.x_real0[0]),
                     (_TY, self.x_real0[1]), (_XV0, self.x_virtual0[0]), (_YV0, self.x_virtual0[1]),
                     (_S, self.s0), (_FRESH, 1.0)):
            self._field(f)[:] = v

    def run(self, policy: str, n_steps: int, n_total: int | None = None) -> np.ndarray:
        """n_steps more steps of ``policy`` in every lane -> each trial's mean reward over them.
        ``train``: ε_n = 1 - n / (n_total - 1), n counted from the last reset (n_total default n_steps)."""
        check_policy(policy)
        mode = MODE[policy]
        n_steps = int(n_steps)
        if n_steps < 0:
            raise ParameterError(f'n_steps must be an integer >= 0, got {n_steps}')
        if mode != self.mode:
            self._field(_FRESH)[:] = 1.0     # the next action is chosen under the new policy
            self.mode = mode
        n_total = n_steps if n_total is None else int(n_total)
        total0 = self._field(_TOTAL).copy()
        n_end = float(self._field(_I)[0] + n_steps)
        if n_steps:
            self.kernel(mode, n_end, n_total, self.cfg, self.icfg, self.p_react, self.q, self.st, self.rs)
        mean = (self._field(_TOTAL) - total0) / n_steps if n_steps else np.zeros(LANES)
        return mean[:self.n].copy()

    def q_table(self, k: int) -> np.ndarray:
        """Trial k's Q table (a copy, of the agent's q_shape)."""
        return self.q[k * self.size:(k + 1) * self.size].reshape(self.agent.q_shape).copy()


def replace_p(school: SchoolParams, p: float) -> SchoolParams:
    from dataclasses import replace
    return replace(school, p_ignore=p)


def _groups(n: int) -> list[range]:
    return [range(k, min(k + LANES, n)) for k in range(0, n, LANES)]


def train_and_evaluate_lanes(n_train: int, m_eval: int, agent: AgentParams, schools: Sequence[SchoolParams],
                             virtual: VirtualParams, seeds: Sequence) -> list[tuple[float, np.ndarray]]:
    """Study trials (as fast.train_and_evaluate_fast, one-way): each trial trains N steps from a fresh
    start, then R of the greedy policy over M steps from a new one; any number of trials, LANES per
    kernel call -> [(R, q)] in the order given."""
    out: list[tuple[float, np.ndarray]] = []
    for g in _groups(len(schools)):
        sim = LaneSim(agent, [schools[k] for k in g], virtual, [seeds[k] for k in g])
        sim.run('train', n_train, n_total=n_train)
        sim.reset()
        R = sim.run('learned', m_eval)
        out.extend((float(R[k]), sim.q_table(k)) for k in range(len(g)))
    return out


def evaluate_lanes(policy: str, m_eval: int, agent: AgentParams, schools: Sequence[SchoolParams],
                   virtual: VirtualParams, seeds: Sequence, q: np.ndarray | None = None) -> list[float]:
    """R of a policy that learns nothing (heuristic, stay_at_edge, no_stimulus, random; learned with
    ``q``, one table for every trial) over M steps from a fresh start, per trial."""
    out: list[float] = []
    for g in _groups(len(schools)):
        sim = LaneSim(agent, [schools[k] for k in g], virtual, [seeds[k] for k in g])
        if q is not None:
            sim.q[:] = np.tile(np.asarray(q, dtype=np.float64).reshape(-1), LANES)
        out.extend(float(v) for v in sim.run(policy, m_eval))
    return out


def warm_up() -> None:
    """Compile (or load from the numba cache) the kernel for both state variants."""
    for variant in ('paper', 'heading'):
        train_and_evaluate_lanes(10, 10, AgentParams(state_variant=variant), [SchoolParams()],
                                 VirtualParams(), [0])
