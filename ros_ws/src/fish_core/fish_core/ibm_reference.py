"""Reference (step-by-step, readable) individual-based school and its agent MDP.

``ReferenceIBM`` is the burst-and-coast school of ``fish_core.ibm`` in plain Python, one kick at a
time; ``IBMReferenceSim`` puts it under the paper's agent (the same interface as
``reference.ReferenceSim``, so ``reference.run_policy``, ``train`` and the Q-learner run on it
unchanged). The compiled school (``ibm_fast``) does exactly this; tests/model checks that the two
give the same trajectories from one stream of uniforms.

The agent's step on the individual-based school (direction +1, as the offline study):
  1. state (w_real, w_virtual) from the MEASURED centroid x (the centroid of the fish's pixels,
     ``measure``) and the virtual group's centroid;
  2. the policy's action -> virtual target point (cell centre x, the measured centroid's y), the
     paper's rule (``cells.target_point``); the group's heading is the sense of its x motion;
  3. the school advances one step: every kick inside the step sees the virtual fish (the drawn
     group: centroid + ``virtual_offsets``) at that very instant (the group's exact lag);
  4. the virtual group moves by its exact lag; the school is measured: reward from the centroid x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .cells import cell_of, reward, target_point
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
    duration_from,
    fallback_kick,
    glide_factor,
    normal_from,
    peak_speed_from,
    silhouette_rows,
    silhouette_span,
    social_turn,
    swim_direction,
    try_kick,
    wall_turn,
    wrap_angle,
)
from .params import STEP_PERIOD, AgentParams, ParameterError, UniformRNG, VirtualParams
from .virtual import LagMotion, VirtualFish


class VirtualView:
    """Where the school sees the virtual fish at time t: the group's centroid (viewport units) by its
    exact lag from ``t0``, the drawn offsets around it, in metres; heading +-1 along x."""

    def __init__(self, params: IBMParams, t0: float, x0: float, y0: float, tx: float, ty: float,
                 inv_tau: float, heading: float) -> None:
        self.frame = params.frame
        self.offsets = np.asarray(params.virtual_offsets, dtype=np.float64).reshape(-1, 2)
        self.t0, self.x0, self.y0, self.tx, self.ty = t0, x0, y0, tx, ty
        self.inv_tau = inv_tau
        self.heading = heading

    @classmethod
    def of_motion(cls, params: IBMParams, motion: LagMotion, heading: float) -> VirtualView:
        """The view of the display's law ``motion`` (``virtual.LagMotion``)."""
        return cls(params, motion.t0, motion.x0, motion.y0, motion.tx, motion.ty, motion.inv_tau, heading)

    def fish_at(self, t: float) -> list[tuple[float, float]]:
        f = math.exp(-self.inv_tau * (t - self.t0))
        cx = self.tx + (self.x0 - self.tx) * f
        cy = self.ty + (self.y0 - self.ty) * f
        fw, fh = self.frame
        return [((cx + ox) * fw, (cy + oy) * fh) for ox, oy in self.offsets]


class ReferenceIBM:
    """The school: per fish the start of its current kick (x0, y0), its internal heading phi and the
    direction it swims in, ``swim`` (``ibm.swim_direction``), peak speed v, kick start time tk and
    duration tau; ``t`` is the school's clock."""

    def __init__(self, params: IBMParams, rng: UniformRNG) -> None:
        self.params = params
        self.cfg = config_vector(params)
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        """Place the fish (draws as documented in fish_core.ibm), then every fish kicks at t = 0."""
        p, cfg, rng = self.params, self.cfg, self.rng
        n = p.n_fish
        self.x0, self.y0, self.phi, self.swim = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.c, self.s, self.ci, self.si = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.v, self.tk, self.tau = np.zeros(n), np.zeros(n), np.zeros(n)
        bl = cfg[C_BL]
        for i in range(n):
            if cfg[C_GEOM] == 1.0:
                r = (cfg[C_R] - bl) * math.sqrt(rng.random())
                a = 2.0 * math.pi * rng.random()
                self.x0[i] = cfg[C_R] + r * math.cos(a)
                self.y0[i] = cfg[C_R] + r * math.sin(a)
                self.phi[i] = 2.0 * math.pi * rng.random() - math.pi
            else:
                self.x0[i] = bl + (cfg[C_W] - 2.0 * bl) * rng.random()
                self.y0[i] = bl + (cfg[C_H] - 2.0 * bl) * rng.random()
                forward = rng.random() < 0.5
                elev = cfg[C_PITCH] * (2.0 * rng.random() - 1.0)
                self.phi[i] = elev if forward else wrap_angle(math.pi - elev)
            self._set_heading(i, self.phi[i], *swim_direction(self.phi[i], cfg))
        self.t = 0.0
        self.kicks = 0
        self.fallbacks = 0
        for i in range(n):
            self.kick(i, 0.0, None)

    def position(self, j: int, t: float) -> tuple[float, float]:
        g = self.v[j] * glide_factor(t - self.tk[j], self.cfg[C_TAU0])
        return self.x0[j] + g * self.c[j], self.y0[j] + g * self.s[j]

    def _set_heading(self, i: int, phi: float, swim: float, c: float, s: float, ci: float, si: float
                     ) -> None:
        self.phi[i], self.swim[i], self.c[i], self.s[i], self.ci[i], self.si[i] = phi, swim, c, s, ci, si

    def positions(self, t: float) -> np.ndarray:
        return np.array([self.position(j, t) for j in range(self.params.n_fish)])

    def social(self, i: int, t: float, xi: float, yi: float, virtual: VirtualView | None) -> float:
        """Sum of the k largest (in |.|) social turns among the other fish and the seen virtual fish."""
        cfg = self.cfg
        ci, si = self.ci[i], self.si[i]
        turns = []
        for j in range(self.params.n_fish):
            if j != i:
                xj, yj = self.position(j, t)
                turns.append(social_turn(xj - xi, yj - yi, ci, si, self.ci[j], self.si[j], cfg))
        if virtual is not None:
            for vx, vy in virtual.fish_at(t):
                turns.append(cfg[C_VG] * social_turn(vx - xi, vy - yi, ci, si, virtual.heading, 0.0, cfg))
        total = 0.0
        taken = [False] * len(turns)
        for _ in range(min(int(cfg[C_K]), len(turns))):
            best = -1
            for m, d in enumerate(turns):
                if not taken[m] and (best < 0 or abs(d) > abs(turns[best])):
                    best = m
            taken[best] = True
            total += turns[best]
        return total

    def kick(self, i: int, t: float, virtual: VirtualView | None) -> None:
        """Fish i ends its kick at t: new heading, speed and duration (redrawn while it would leave)."""
        cfg, rng = self.cfg, self.rng
        xi, yi = self.position(i, t)
        phi_i = self.phi[i]
        if virtual is not None and rng.random() < cfg[C_P]:
            virtual = None                     # this kick ignores the virtual fish
        wall, r_w = wall_turn(xi, yi, self.ci[i], self.si[i], cfg)
        turn = wall + self.social(i, t, xi, yi, virtual)
        attempts = 0
        while True:
            g = normal_from(rng.random(), rng.random())
            v = peak_speed_from(rng.random(), cfg)
            tau = duration_from(rng.random(), rng.random(), cfg)
            fits, *heading = try_kick(xi, yi, phi_i, turn, r_w, g, v, tau, cfg)
            if fits:
                break
            attempts += 1
            if attempts >= cfg[C_REDRAW]:
                phi, v = fallback_kick(xi, yi, v, tau, cfg)
                heading = [phi, *swim_direction(phi, cfg)]
                self.fallbacks += 1
                break
        self._set_heading(i, *heading)
        self.x0[i], self.y0[i] = xi, yi
        self.v[i], self.tk[i], self.tau[i] = v, t, tau
        self.kicks += 1

    def mirror(self) -> None:
        """x -> width - x for every fish and its heading phi -> pi - phi (tank)."""
        for i in range(self.params.n_fish):
            self.x0[i] = self.cfg[C_W] - self.x0[i]
            phi = wrap_angle(math.pi - self.phi[i])
            self._set_heading(i, phi, *swim_direction(phi, self.cfg))

    def advance_to(self, t_end: float, virtual: VirtualView | None = None) -> None:
        """Every kick up to t_end (inclusive), in time order (ties: the lowest index first)."""
        while True:
            ends = self.tk + self.tau
            i = int(np.argmin(ends))
            if ends[i] > t_end:
                break
            self.kick(i, float(ends[i]), virtual)
        self.t = t_end

    def measure(self) -> tuple[float, float, float, float, float]:
        """The school as the rig measures it at ``t``: (x, y, var_x, var_y, cov_xy) of the pixels of
        the fish's silhouettes (ellipses), overlaps counted once, clipped to the frame, in viewport
        units (x of the frame's width, y of its height)."""
        return measure_silhouettes(self.positions(self.t), self.c, self.s, self.params, self.cfg)


def measure_silhouettes(xy: np.ndarray, cos_swim: np.ndarray, sin_swim: np.ndarray, params: IBMParams,
                        cfg: np.ndarray) -> tuple[float, float, float, float, float]:
    """Centroid and second-order moments of the union of the fish's silhouettes on the raster."""
    nx, ny = params.raster
    fw, fh = params.frame
    pw, ph = fw / nx, fh / ny
    seen = np.zeros((ny, nx), dtype=bool)
    n = sx = sy = sxx = syy = sxy = 0.0
    for k in range(xy.shape[0]):
        x, y = float(xy[k, 0]), float(xy[k, 1])
        c, s = float(cos_swim[k]), float(sin_swim[k])
        j0, j1 = silhouette_rows(y, c, s, cfg, ph, ny)
        for j in range(j0, j1):
            i0, i1 = silhouette_span((j + 0.5) * ph, x, y, c, s, cfg, pw, nx)
            for i in range(i0, i1):
                if not seen[j, i]:
                    seen[j, i] = True
                    u = (i + 0.5) / nx
                    w = (j + 0.5) / ny
                    n += 1.0
                    sx += u
                    sy += w
                    sxx += u * u
                    syy += w * w
                    sxy += u * w
    if n == 0.0:
        return math.nan, math.nan, math.nan, math.nan, math.nan
    mx, my = sx / n, sy / n
    return mx, my, sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my


class IBMReferenceSim:
    """The paper's MDP with the individual-based school (direction +1): the interface of
    ``reference.ReferenceSim`` (``state``, ``step``, ``reset``, ``rng``, ``agent``)."""

    def __init__(self, agent: AgentParams = AgentParams(), ibm: IBMParams = IBMParams(),
                 virtual: VirtualParams = VirtualParams(), rng: UniformRNG | None = None,
                 step_period: float = STEP_PERIOD, x_virtual0: Sequence[float] = (0.5, 0.5)) -> None:
        if ibm.geometry != 'tank':
            raise ParameterError(f'the agent needs the tank geometry, got geometry={ibm.geometry!r}')
        self.agent, self.ibm, self.virtual_params = agent, ibm, virtual
        self.rng: UniformRNG = rng if rng is not None else np.random.default_rng()
        self.step_period = float(step_period)
        self.x_virtual0 = tuple(float(v) for v in x_virtual0)
        self.direction = 1
        self.reset()

    def reset(self) -> tuple[int, ...]:
        self.school = ReferenceIBM(self.ibm, self.rng)
        self.virtual = VirtualFish(self.virtual_params, self.x_virtual0)
        self.v_heading = 1.0
        self.measured = self.school.measure()
        self.n = 0
        return self.state()

    def mirror(self) -> tuple[int, ...]:
        """Switch the target direction: the mirror image of the world, as ReferenceSim.mirror (each
        fish's x and heading, the virtual group's x and heading), then the school measured again."""
        self.school.mirror()
        (xv, yv), (tvx, tvy) = self.virtual.position, self.virtual.target
        self.virtual.position, self.virtual.target = (1.0 - xv, yv), (1.0 - tvx, tvy)
        self.v_heading = -self.v_heading
        self.measured = self.school.measure()
        return self.state()

    def state(self) -> tuple[int, ...]:
        if self.agent.state_variant != 'paper':
            raise ParameterError('the individual-based school supports state_variant=paper only')
        W = self.agent.num_cells
        return cell_of(self.measured[0], 1, W), cell_of(self.virtual.position[0], 1, W)

    def step(self, action_idx: int | None) -> tuple[float, tuple[int, ...]]:
        h = self.step_period
        t0 = self.school.t
        view = None
        if action_idx is not None:
            W = self.agent.num_cells
            xv, yv = self.virtual.position
            tx, ty, _ = target_point(cell_of(xv, 1, W), int(action_idx) - self.agent.dw_max,
                                     self.measured[1], 1, W)
            self.virtual.set_target((tx, ty))
            if tx > xv:
                self.v_heading = 1.0
            elif tx < xv:
                self.v_heading = -1.0
            view = VirtualView(self.ibm, t0, xv, yv, tx, ty, self.virtual_params.inv_tau_virtual,
                               self.v_heading)
        self.school.advance_to(t0 + h, view)
        if action_idx is not None:
            self.virtual.advance(h)
        self.measured = self.school.measure()
        self.n += 1
        return reward(self.measured[0], 1), self.state()
