"""The individual-based school compiled (numba): the same kicks, draws and measurements as
``ibm_reference``, and the agent's training and evaluation loop on it (the counterpart of
``fast.FastSim`` for the centroid model).

The formulas are ``fish_core.ibm``'s own functions compiled here (one definition for both
schools); the loops below repeat the reference's order of operations. Uniforms come from
``fast.FastRNG`` (seeded xoshiro256+ or a prerecorded stream), as in the fast trainer.

Per-fish state F[i] = (x0, y0, phi, cos, sin of the swimming direction, v, tk, tau, cos phi,
sin phi, swimming direction): the start of its current kick (phi: the internal heading).
The virtual group V = (t0, x0, y0, tx, ty, inv_tau, heading, visible): its lag law since t0.
"""

from __future__ import annotations

import math
import types
from collections.abc import Sequence
from typing import Literal, overload

import numba as nb
import numpy as np

from . import ibm as _ibm
from .fast import (
    GIVEN_ACTION,
    FastRNG,
    _argmax,
    _cell_right,
    _nth_max,
    _q_update,
    _refill_at,
    policy_mode_and_q,
)
from .ibm import (
    C_BL,
    C_GEOM,
    C_H,
    C_K,
    C_P,
    C_PITCH,
    C_R,
    C_REDRAW,
    C_TAU0,
    C_VG,
    C_W,
    IBMParams,
    config_vector,
)
from .params import EVAL_STEPS, STEP_PERIOD, AgentParams, ParameterError, VirtualParams, check_int
from .policies import HEURISTIC_LEAD
from .virtual import LagMotion

_FORMULAS = ('wrap_angle', 'wall_term', 'glide_factor', 'social_turn', 'noise_turn', 'normal_from',
             'peak_speed_from', 'duration_from', 'kick_fits', 'room_ahead', 'fallback_kick',
             'silhouette_rows', 'silhouette_span', 'wall_turn', 'swim_direction', 'tank_reflect',
             'try_kick')


def _compile_formulas() -> dict:
    """fish_core.ibm's formulas compiled, each seeing the compiled versions of the others."""
    names = dict(vars(_ibm))
    for name in _FORMULAS:
        fn = getattr(_ibm, name)
        copy = types.FunctionType(fn.__code__, names, name, fn.__defaults__)
        names[name] = nb.njit(inline='always', error_model='numpy')(copy)
    return {name: names[name] for name in _FORMULAS}


_J = _compile_formulas()
wrap_angle = _J['wrap_angle']
glide_factor = _J['glide_factor']
social_turn = _J['social_turn']
noise_turn = _J['noise_turn']
normal_from = _J['normal_from']
peak_speed_from = _J['peak_speed_from']
duration_from = _J['duration_from']
kick_fits = _J['kick_fits']
fallback_kick = _J['fallback_kick']
silhouette_rows = _J['silhouette_rows']
silhouette_span = _J['silhouette_span']
wall_turn = _J['wall_turn']
swim_direction = _J['swim_direction']
try_kick = _J['try_kick']
tank_reflect = _J['tank_reflect']

_X0, _Y0, _PHI, _C, _S, _V, _TK, _TAU, _CI, _SI, _SW = range(11)
_F_SIZE = 11
# agent sim state: virtual centroid, its heading, measured school (x, y, var_x, var_y, cov), clock
_XV, _YV, _HV, _MX, _MY, _VXX, _VYY, _CXY, _T = range(9)
_SIM_SIZE = 9
Recorded = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # states, actions, rewards, measured


@nb.njit(inline='always', error_model='numpy')
def _draw(buf, ctl, st):
    j = ctl[0]
    if j >= buf.shape[0]:
        j = _refill_at(buf, ctl, st)
    ctl[0] = j + 1
    return buf[j]


@nb.njit(inline='always', error_model='numpy')
def _pos(F, j, t, tau0):
    g = F[j, _V] * glide_factor(t - F[j, _TK], tau0)
    return F[j, _X0] + g * F[j, _C], F[j, _Y0] + g * F[j, _S]


@nb.njit(inline='always', error_model='numpy')
def _social(F, i, t, xi, yi, cfg, V, offs, frame, seen_virtual, turns):
    """The k largest (in |.|) social turns of fish i, summed (as ReferenceIBM.social)."""
    n = F.shape[0]
    ci = F[i, _CI]
    si = F[i, _SI]
    m = 0
    for j in range(n):
        if j != i:
            xj, yj = _pos(F, j, t, cfg[C_TAU0])
            turns[m] = social_turn(xj - xi, yj - yi, ci, si, F[j, _CI], F[j, _SI], cfg)
            m += 1
    if seen_virtual:
        f = math.exp(-V[5] * (t - V[0]))
        cx = V[3] + (V[1] - V[3]) * f
        cy = V[4] + (V[2] - V[4]) * f
        for k in range(offs.shape[0]):
            vx = (cx + offs[k, 0]) * frame[0]
            vy = (cy + offs[k, 1]) * frame[1]
            turns[m] = cfg[C_VG] * social_turn(vx - xi, vy - yi, ci, si, V[6], 0.0, cfg)
            m += 1
    # the k largest |turn| in turn (first index on ties); a taken turn is marked by NaN
    total = 0.0
    for _ in range(min(int(cfg[C_K]), m)):
        best = -1
        for q in range(m):
            if turns[q] == turns[q] and (best < 0 or abs(turns[q]) > abs(turns[best])):
                best = q
        total += turns[best]
        turns[best] = math.nan
    return total


@nb.njit(inline='always', error_model='numpy')
def _set_heading(F, i, phi, swim, c, s, ci, si):
    F[i, _PHI] = phi
    F[i, _SW] = swim
    F[i, _C] = c
    F[i, _S] = s
    F[i, _CI] = ci
    F[i, _SI] = si


@nb.njit(inline='always', error_model='numpy')
def _kick(F, i, t, cfg, V, offs, frame, turns, buf, ctl, st, counts):
    """Fish i ends its kick at t (as ReferenceIBM.kick)."""
    xi, yi = _pos(F, i, t, cfg[C_TAU0])
    phi_i = F[i, _PHI]
    seen = V[7] != 0.0
    if seen and _draw(buf, ctl, st) < cfg[C_P]:
        seen = False
    wall, r_w = wall_turn(xi, yi, F[i, _CI], F[i, _SI], cfg)
    turn = wall + _social(F, i, t, xi, yi, cfg, V, offs, frame, seen, turns)
    attempts = 0
    while True:
        u1 = _draw(buf, ctl, st)
        g = normal_from(u1, _draw(buf, ctl, st))
        v = peak_speed_from(_draw(buf, ctl, st), cfg)
        u1 = _draw(buf, ctl, st)
        tau = duration_from(u1, _draw(buf, ctl, st), cfg)
        fits, phi, swim, c, s, ci, si = try_kick(xi, yi, phi_i, turn, r_w, g, v, tau, cfg)
        if fits:
            break
        attempts += 1
        if attempts >= cfg[C_REDRAW]:
            phi, v = fallback_kick(xi, yi, v, tau, cfg)
            swim, c, s, ci, si = swim_direction(phi, cfg)
            counts[1] += 1
            break
    _set_heading(F, i, phi, swim, c, s, ci, si)
    F[i, _X0] = xi
    F[i, _Y0] = yi
    F[i, _V] = v
    F[i, _TK] = t
    F[i, _TAU] = tau
    counts[0] += 1


@nb.njit(cache=True, error_model='numpy')
def _advance_to(F, t_end, cfg, V, offs, frame, turns, buf, ctl, st, counts):
    """Every kick up to t_end (inclusive), in time order, lowest index first on ties."""
    n = F.shape[0]
    while True:
        i = 0
        best = F[0, _TK] + F[0, _TAU]
        for j in range(1, n):
            e = F[j, _TK] + F[j, _TAU]
            if e < best:
                best = e
                i = j
        if best > t_end:
            return
        _kick(F, i, best, cfg, V, offs, frame, turns, buf, ctl, st, counts)


@nb.njit(cache=True, error_model='numpy')
def _reset(F, cfg, V, offs, frame, turns, buf, ctl, st, counts):
    """Place the fish and let every fish kick at t = 0 (as ReferenceIBM.reset)."""
    bl = cfg[C_BL]
    for i in range(F.shape[0]):
        if cfg[C_GEOM] == 1.0:
            r = (cfg[C_R] - bl) * math.sqrt(_draw(buf, ctl, st))
            a = 2.0 * math.pi * _draw(buf, ctl, st)
            F[i, _X0] = cfg[C_R] + r * math.cos(a)
            F[i, _Y0] = cfg[C_R] + r * math.sin(a)
            F[i, _PHI] = 2.0 * math.pi * _draw(buf, ctl, st) - math.pi
        else:
            F[i, _X0] = bl + (cfg[C_W] - 2.0 * bl) * _draw(buf, ctl, st)
            F[i, _Y0] = bl + (cfg[C_H] - 2.0 * bl) * _draw(buf, ctl, st)
            forward = _draw(buf, ctl, st) < 0.5
            elev = cfg[C_PITCH] * (2.0 * _draw(buf, ctl, st) - 1.0)
            F[i, _PHI] = elev if forward else wrap_angle(math.pi - elev)
        swim, c, s, ci, si = swim_direction(F[i, _PHI], cfg)
        _set_heading(F, i, F[i, _PHI], swim, c, s, ci, si)
        F[i, _V] = 0.0
        F[i, _TK] = 0.0
        F[i, _TAU] = 0.0
    for i in range(F.shape[0]):
        _kick(F, i, 0.0, cfg, V, offs, frame, turns, buf, ctl, st, counts)


@nb.njit(cache=True, error_model='numpy')
def _measure(F, t, cfg, shape, seen, stamp, out):
    """(x, y, var_x, var_y, cov_xy) of the fish's pixels (as ibm_reference.measure_silhouettes);
    ``seen`` holds the last stamp that marked each pixel (no clearing between measurements)."""
    nx = shape[0]
    ny = shape[1]
    pw = shape[2]
    ph = shape[3]
    n = 0.0
    sx = 0.0
    sy = 0.0
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    for k in range(F.shape[0]):
        x, y = _pos(F, k, t, cfg[C_TAU0])
        c = F[k, _C]
        s = F[k, _S]
        j0, j1 = silhouette_rows(y, c, s, cfg, ph, int(ny))
        for j in range(j0, j1):
            i0, i1 = silhouette_span((j + 0.5) * ph, x, y, c, s, cfg, pw, int(nx))
            for i in range(i0, i1):
                if seen[j, i] != stamp:
                    seen[j, i] = stamp
                    u = (i + 0.5) / nx
                    w = (j + 0.5) / ny
                    n += 1.0
                    sx += u
                    sy += w
                    sxx += u * u
                    syy += w * w
                    sxy += u * w
    if n == 0.0:
        for m in range(5):
            out[m] = math.nan
        return
    mx = sx / n
    my = sy / n
    out[0] = mx
    out[1] = my
    out[2] = sxx / n - mx * mx
    out[3] = syy / n - my * my
    out[4] = sxy / n - mx * my


@nb.njit(inline='always', error_model='numpy')
def _policy_action(mode, q, s, A, dw_max, eps, wr, wv, lead, buf, ctl, st):
    """The policy's action index (draws as fast._run and reference.run_policy); -1: no stimulus."""
    greedy = mode == 1
    a = -1
    if mode == 0:
        if _draw(buf, ctl, st) < eps:
            a = int(_draw(buf, ctl, st) * A)
        else:
            greedy = True
    elif mode == 2:
        a = min(max(wr + lead - wv, -dw_max), dw_max) + dw_max
    elif mode == 3:
        a = A - 1
    elif mode == 5:
        a = int(_draw(buf, ctl, st) * A)
    elif mode >= GIVEN_ACTION:
        a = mode - GIVEN_ACTION
    if greedy:
        a, best, k = _argmax(q, s, A)
        if k > 1:
            a = _nth_max(q, s, A, best, int(_draw(buf, ctl, st) * k))
    return a


@nb.njit(inline='always', error_model='numpy')
def _mirror(F, cfg):
    """x -> width - x for every fish and its heading phi -> pi - phi (as ReferenceIBM.mirror)."""
    for i in range(F.shape[0]):
        F[i, _X0] = cfg[C_W] - F[i, _X0]
        phi = wrap_angle(math.pi - F[i, _PHI])
        swim, c, s, ci, si = swim_direction(phi, cfg)
        _set_heading(F, i, phi, swim, c, s, ci, si)


@nb.njit(cache=True, error_model='numpy')
def _run(mode, n_steps, n_start, n_total, acfg, icfg, bounds, centres, q, sim, F, cfg, offs, frame,
         shape, seen, stamp, turns, buf, ctl, st, counts, rec_s, rec_a, rec_r, rec_m, switch_every):
    """n_steps agent steps on the school (as IBMReferenceSim.step + reference.run_policy); returns
    the sum of rewards. Records (state, action, reward, measurement) if rec_r.size >= n_steps.
    switch_every K > 0: the world mirrored after steps n + 1 = K, 2K, ... (IBMReferenceSim.mirror)."""
    gamma = acfg[0]
    alpha = acfg[1]
    kv = acfg[2]
    h = acfg[3]
    e_v = acfg[4]
    W = icfg[0]
    dw_max = icfg[1]
    A = icfg[2]
    lead = icfg[3]
    record = rec_r.shape[0] >= n_steps and n_steps > 0
    V = np.zeros(8)
    V[5] = kv
    m = np.empty(5)
    m[:] = sim[_MX:_MX + 5]
    t = sim[_T]
    xv = sim[_XV]
    yv = sim[_YV]
    hv = sim[_HV]
    wr = _cell_right(m[0], W, bounds)
    wv = _cell_right(xv, W, bounds)
    s = wr * W + wv
    total = 0.0
    for i in range(n_steps):
        eps = 0.0
        if mode == 0 and n_total > 1:
            eps = min(max(1.0 - (n_start + i) / (n_total - 1), 0.0), 1.0)
        a = _policy_action(mode, q, s, A, dw_max, eps, wr, wv, lead, buf, ctl, st)
        V[7] = 0.0
        if mode != 4:
            tvx = centres[min(max(wv + a - dw_max, 0), W - 1)]
            tvy = m[1]
            if tvx > xv:
                hv = 1.0
            elif tvx < xv:
                hv = -1.0
            V[0] = t
            V[1] = xv
            V[2] = yv
            V[3] = tvx
            V[4] = tvy
            V[6] = hv
            V[7] = 1.0
        _advance_to(F, t + h, cfg, V, offs, frame, turns, buf, ctl, st, counts)
        t = t + h
        if mode != 4:
            xv = tvx + (xv - tvx) * e_v
            yv = tvy + (yv - tvy) * e_v
        stamp += 1
        _measure(F, t, cfg, shape, seen, stamp, m)
        r = 2.0 * (min(max(m[0], 0.0), 1.0) - 0.5)
        wr = _cell_right(m[0], W, bounds)
        wv = _cell_right(xv, W, bounds)
        s2 = wr * W + wv
        if mode == 0:
            _q_update(q, s, a, r, s2, A, alpha, gamma)
        if record:
            rec_s[i, 0] = s // W
            rec_s[i, 1] = s % W
            rec_a[i] = a
            rec_r[i] = r
            rec_m[i, :] = m
        total += r
        s = s2
        if switch_every > 0 and (n_start + i + 1) % switch_every == 0:
            _mirror(F, cfg)
            xv = 1.0 - xv
            hv = -hv
            stamp += 1
            _measure(F, t, cfg, shape, seen, stamp, m)
            wr = _cell_right(m[0], W, bounds)
            wv = _cell_right(xv, W, bounds)
            s = wr * W + wv
    sim[_XV] = xv
    sim[_YV] = yv
    sim[_HV] = hv
    sim[_MX:_MX + 5] = m
    sim[_T] = t
    counts[2] = stamp
    return total


@nb.njit(cache=True, error_model='numpy')
def _sample(F, times, cfg, V, offs, frame, turns, buf, ctl, st, counts, out):
    """Positions (and headings) of every fish at each of ``times`` (increasing), no virtual fish."""
    for k in range(times.shape[0]):
        _advance_to(F, times[k], cfg, V, offs, frame, turns, buf, ctl, st, counts)
        for j in range(F.shape[0]):
            x, y = _pos(F, j, times[k], cfg[C_TAU0])
            out[k, j, 0] = x
            out[k, j, 1] = y
            out[k, j, 2] = F[j, _SW]


class FastIBM:
    """The compiled individual-based school, alone (``sample``) or under the agent (``run``):
    the counterpart of ``ibm_reference.ReferenceIBM`` / ``IBMReferenceSim``."""

    def __init__(self, ibm: IBMParams = IBMParams(), agent: AgentParams = AgentParams(),
                 virtual: VirtualParams = VirtualParams(), rng: FastRNG | None = None,
                 step_period: float = STEP_PERIOD, x_virtual0: Sequence[float] = (0.5, 0.5),
                 lead: int = HEURISTIC_LEAD) -> None:
        if agent.state_variant != 'paper':
            raise ParameterError('the individual-based school supports state_variant=paper only')
        self.ibm, self.agent, self.virtual = ibm, agent, virtual
        self.rng = rng if rng is not None else FastRNG.from_seed(None)
        h = float(step_period)
        if not h > 0:
            raise ParameterError(f'step_period must be > 0, got {step_period!r}')
        self.cfg = config_vector(ibm)
        kv = virtual.inv_tau_virtual
        self.acfg = np.array([agent.gamma, agent.alpha, kv, h, math.exp(-kv * h)], dtype=np.float64)
        W = agent.num_cells
        self.icfg = np.array([W, agent.dw_max, agent.num_actions, int(lead)], dtype=np.int64)
        self.bounds = np.array([k / W for k in range(W + 1)], dtype=np.float64)
        self.centres = np.array([(k + 0.5) / W for k in range(W)], dtype=np.float64)
        self.offs = np.asarray(ibm.virtual_offsets, dtype=np.float64).reshape(-1, 2)
        self.frame = np.array(ibm.frame, dtype=np.float64)
        nx, ny = ibm.raster
        self.shape = np.array([nx, ny, ibm.frame[0] / nx, ibm.frame[1] / ny], dtype=np.float64)
        self.seen = np.zeros((ny, nx), dtype=np.int64)
        self.turns = np.zeros(ibm.n_fish + self.offs.shape[0], dtype=np.float64)
        self.counts = np.zeros(3, dtype=np.int64)     # kicks, fallbacks, measurement stamp
        self.F = np.zeros((ibm.n_fish, _F_SIZE), dtype=np.float64)
        self.sim = np.zeros(_SIM_SIZE, dtype=np.float64)
        self.x_virtual0 = (float(x_virtual0[0]), float(x_virtual0[1]))
        self.reset()

    def reset(self) -> None:
        """Fresh start: the fish placed by draws (fish_core.ibm), the virtual group at x_virtual0."""
        r = self.rng
        V = np.zeros(8)
        _reset(self.F, self.cfg, V, self.offs, self.frame, self.turns, r.buf, r.ctl, r.state, self.counts)
        s = self.sim
        s[:] = 0.0
        s[_XV], s[_YV] = self.x_virtual0
        s[_HV] = 1.0
        self.counts[2] += 1
        m = np.empty(5)
        _measure(self.F, 0.0, self.cfg, self.shape, self.seen, self.counts[2], m)
        s[_MX:_MX + 5] = m

    @property
    def measured(self) -> tuple[float, ...]:
        """(x, y, var_x, var_y, cov_xy) of the school's pixels at the last step, viewport units."""
        return tuple(float(v) for v in self.sim[_MX:_MX + 5])

    @property
    def clock(self) -> float:
        """The school's time (s): 0 at its start, t_end after ``advance`` / ``sample``."""
        return float(self.sim[_T])

    @property
    def kicks(self) -> int:
        return int(self.counts[0])

    @property
    def fallbacks(self) -> int:
        return int(self.counts[1])

    def positions(self) -> np.ndarray:
        """(n, 3): x, y (m) and swimming direction of each fish at the school's clock."""
        t = self.sim[_T]
        out = np.empty((self.ibm.n_fish, 3))
        for j in range(self.ibm.n_fish):
            out[j, :2] = _pos(self.F, j, t, self.cfg[C_TAU0])
            out[j, 2] = self.F[j, _SW]
        return out

    def sample(self, times: Sequence[float]) -> np.ndarray:
        """(len(times), n, 3) positions (m) and swimming directions at the given increasing times
        (s), the school alone (no virtual fish, no agent), from where it is now."""
        ts = np.ascontiguousarray(times, dtype=np.float64)
        if ts.size and (np.any(np.diff(ts) < 0) or ts[0] < self.sim[_T]):
            raise ParameterError('sample times must increase from the school\'s clock')
        out = np.zeros((ts.shape[0], self.ibm.n_fish, 3))
        r = self.rng
        _sample(self.F, ts, self.cfg, np.zeros(8), self.offs, self.frame, self.turns, r.buf, r.ctl,
                r.state, self.counts, out)
        if ts.size:
            self.sim[_T] = ts[-1]
        return out

    def advance(self, t_end: float, motion: LagMotion | None = None,
                heading: float | None = None) -> tuple[float, ...]:
        """The school alone (no agent) to the absolute time ``t_end`` (>= its clock), every kick
        seeing the virtual group of the display's law ``motion`` (``virtual.LagMotion``, absolute
        times; None or not visible: no virtual fish; the group faces the sense of its x motion,
        tx - x0, or ``heading`` (+1 / -1) when given: a node that only sees the group's latest
        position holds it with tx = x0); returns ``measured`` at t_end. What a simulated-school node
        needs per tick."""
        t_end = float(t_end)
        if not t_end >= self.sim[_T]:
            raise ParameterError(f't_end must be a time >= the school\'s clock {self.sim[_T]}, got {t_end!r}')
        V = np.zeros(8)
        if motion is not None and motion.visible:
            if heading is not None:
                self.sim[_HV] = 1.0 if heading >= 0.0 else -1.0
            elif motion.tx != motion.x0:
                self.sim[_HV] = 1.0 if motion.tx > motion.x0 else -1.0
            V[:] = (motion.t0, motion.x0, motion.y0, motion.tx, motion.ty, motion.inv_tau,
                    self.sim[_HV], 1.0)
        r = self.rng
        _advance_to(self.F, t_end, self.cfg, V, self.offs, self.frame, self.turns, r.buf, r.ctl, r.state,
                    self.counts)
        self.sim[_T] = t_end
        self.counts[2] += 1
        m = np.empty(5)
        _measure(self.F, t_end, self.cfg, self.shape, self.seen, self.counts[2], m)
        self.sim[_MX:_MX + 5] = m
        return self.measured

    def get_state(self) -> dict[str, np.ndarray]:
        """Everything the school's future depends on (fish, clock, virtual group, uniform source),
        as copies: ``set_state`` of it continues exactly where this one is (a respawn)."""
        r = self.rng
        return {'fish': self.F.copy(), 'sim': self.sim.copy(), 'counts': self.counts.copy(),
                'rng_buf': r.buf.copy(), 'rng_ctl': r.ctl.copy(), 'rng_state': r.state.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Continue from ``get_state``'s record (ParameterError if it is not of this school's shape)."""
        shapes = {'fish': self.F.shape, 'sim': self.sim.shape, 'counts': self.counts.shape}
        for key, shape in shapes.items():
            got = np.shape(state[key]) if key in state else None
            if got != shape:
                raise ParameterError(f'state[{key!r}] must have shape {shape}, got {got}')
        self.F[:] = state['fish']
        self.sim[:] = state['sim']
        self.counts[:] = state['counts']
        self.rng = FastRNG(np.array(state['rng_buf'], dtype=np.float64),
                           np.array(state['rng_ctl'], dtype=np.int64),
                           np.array(state['rng_state'], dtype=np.uint64))

    def new_q(self) -> np.ndarray:
        return np.zeros(self.agent.q_shape, dtype=np.float64)

    @overload
    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, record: Literal[False] = False, switch_every: int = 0) -> float:
        ...

    @overload
    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, *, record: Literal[True],
            switch_every: int = 0) -> tuple[float, Recorded]:
        ...

    def run(self, policy: str, n_steps: int, q: np.ndarray | None = None, n_start: int = 0,
            n_total: int | None = None, record: bool = False,
            switch_every: int = 0) -> float | tuple[float, Recorded]:
        """Run one policy for n_steps; mean reward, or (mean, (states, actions, rewards,
        measurements)) if record (measurements: (n, 5) as ``measured``). ``switch_every`` as in
        ``reference.run_policy`` (the target switched after every K-th step)."""
        switch_every = check_int('switch_every', switch_every, 0)
        n_steps = check_int('n_steps', n_steps, 0)
        mode, q = policy_mode_and_q(policy, q, self.agent)
        n_rec = n_steps if record else 0
        rec = (np.zeros((n_rec, 2), dtype=np.int64), np.zeros(n_rec, dtype=np.int64),
               np.zeros(n_rec), np.zeros((n_rec, 5)))
        n_total = n_steps if n_total is None else int(n_total)
        r = self.rng
        total = _run(mode, n_steps, int(n_start), n_total, self.acfg, self.icfg, self.bounds, self.centres,
                     q.reshape(-1, self.agent.num_actions), self.sim, self.F, self.cfg, self.offs,
                     self.frame, self.shape, self.seen, int(self.counts[2]), self.turns, r.buf, r.ctl,
                     r.state, self.counts, *rec, switch_every)
        mean = total / n_steps if n_steps else 0.0
        return (mean, rec) if record else mean


def train_ibm(n_train: int, ibm: IBMParams = IBMParams(), agent: AgentParams = AgentParams(),
              virtual: VirtualParams = VirtualParams(), rng: FastRNG | None = None,
              switch_every: int = 0) -> np.ndarray:
    """Q-learning for N steps on a fresh individual-based school -> Q (as fast.train_fast)."""
    sim = FastIBM(ibm, agent, virtual, rng)
    q = sim.new_q()
    sim.run('train', n_train, q, n_total=n_train, switch_every=switch_every)
    return q


def evaluate_ibm(policy: str, m_eval: int = EVAL_STEPS, ibm: IBMParams = IBMParams(),
                 agent: AgentParams = AgentParams(), virtual: VirtualParams = VirtualParams(),
                 rng: FastRNG | None = None, q: np.ndarray | None = None) -> float:
    """Mean reward R over m_eval steps of ``policy`` from a fresh school (as fast.evaluate_fast)."""
    return FastIBM(ibm, agent, virtual, rng).run(policy, m_eval, q)


def train_and_evaluate_ibm(n_train: int, m_eval: int = EVAL_STEPS, ibm: IBMParams = IBMParams(),
                           agent: AgentParams = AgentParams(), virtual: VirtualParams = VirtualParams(),
                           rng: FastRNG | None = None,
                           switch_every: int = 0) -> tuple[float, np.ndarray]:
    """One study trial on the individual-based school: train N steps (switching every K if > 0),
    reset (new draws of the fish), R of the greedy policy over M steps guiding one way -> (R, q)."""
    rng = rng if rng is not None else FastRNG.from_seed(None)
    sim = FastIBM(ibm, agent, virtual, rng)
    q = sim.new_q()
    sim.run('train', n_train, q, n_total=n_train, switch_every=switch_every)
    sim.reset()
    return sim.run('learned', m_eval, q), q


def warm_up() -> None:
    """Compile (or load from the numba cache) every loop once."""
    sim = FastIBM(IBMParams(n_fish=2), rng=FastRNG.from_seed(0))
    sim.run('train', 3, sim.new_q())
    FastIBM(IBMParams(n_fish=2, geometry='circle'), rng=FastRNG.from_seed(0)).sample([0.5, 1.0])
