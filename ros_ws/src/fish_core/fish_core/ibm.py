"""The individual-based school: the burst-and-coast model of *Hemigrammus rhodostomus*
(Calovi et al. 2018, PLoS Comput Biol 14:e1005933), its parameters and its formulas.

Each fish swims in asynchronous kicks. At the end of its kick (the fish whose t_i + tau_i is the
smallest kicks next; every other fish glides on to that instant) a fish changes heading by

    delta phi = noise + wall avoidance + the social turns of its top-k neighbours

then draws a new peak speed v and duration tau and glides straight with speed v exp(-t / tau0):
its position after t seconds of kick is p + v tau0 (1 - exp(-t / tau0)) e(phi). A kick whose end
point plus one body length would leave the arena is drawn again (new noise, v and tau); in the tank
it is first turned away from the glass, surface or bottom it would reach (``tank_reflect``).

Two geometries: ``circle`` (the published arena seen from above, as in the lab's code) and ``tank``
(the rig's tank seen from the front: a vertical plane with four walls, fish swimming near
horizontal, ``swim_direction``; the adaptation is described in fish_core's README). Lengths in
metres, times in seconds, angles in radians. The formulas below are plain Python on floats: the
reference simulation (``ibm_reference``) calls them as they are and the compiled school
(``ibm_fast``) compiles these very functions with numba, so both evaluate every expression in the
same order.

Order of random draws (shared by reference and compiled school), all uniforms u in [0, 1):
  start (``reset``), per fish in index order: position (tank: x, y; circle: radius, angle), heading
  (tank: horizontal sign, elevation; circle: angle); then every fish kicks at t = 0, in index order;
  per kick: one u for the virtual fish (ignored for this kick iff u < p; only when virtual fish are
  shown), then per attempt: two u's for the normal noise (Box-Muller, cosine branch), one for the
  peak speed (Rayleigh), two for the duration (tau_min + a Gamma(2) as a sum of two exponentials).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ParameterError, check_int, check_positive, check_real

GEOMETRIES = ('tank', 'circle')
GEOMETRY_CODE = {'tank': 0, 'circle': 1}

#: The display's virtual group (fish_vision.renderer.DEFAULT_OFFSETS, viewport units around the
#: group's centroid); a test checks the two stay equal (the core cannot import fish_vision).
VIRTUAL_OFFSETS = (0.075, 0.005, 0.005, -0.075, -0.005, 0.07, -0.07, 0.0)

#: Normalisations of the angular functions (unit RMS over [-pi, pi], from the lab's code).
_O_W, _O_ATT, _E_ATT, _O_ALI, _E_ALI = 1.9157, 1.395, 0.93263, 1.6385, 0.9012
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class IBMParams:
    """The individual-based school. ``None`` for gamma_r / gamma_w: the lab's value for the number
    of fish (0.35 / 0.12 rad for one fish, 0.45 / 0.15 rad for more). Sources in the README."""

    n_fish: int = 5                  # 1..8 in the issue; any >= 1 runs
    k_neighbours: int = 2            # top-k most influential neighbours (1 or 2 in the lab's later work)
    geometry: str = 'tank'           # 'tank' (front view, 4 walls) or 'circle' (the published arena)
    width: float = 0.304             # m, tank's swimming area (paper's tank)
    height: float = 0.125            # m
    radius: float = 0.25             # m, circle geometry
    body_length: float = 0.03        # m, BL
    body_height: float = 0.006       # m, the silhouette's height seen from the side (0.2 BL)
    tau0: float = 0.8                # s, glide decay
    v_mean: float = 0.14             # m/s, mean peak speed (Rayleigh)
    tau_min: float = 0.2             # s, shortest kick ([C]: 0.2 s + Gamma(2))
    tau_scale: float = 0.16          # s, scale of the Gamma(2) part (mean kick 0.52 s)
    gamma_r: float | None = None     # rad, noise amplitude
    alpha_r: float = 2.0 / 3.0       # noise reduction at the wall
    gamma_w: float | None = None     # rad, wall avoidance
    l_w: float = 0.06                # m, wall range (2 BL)
    att_gain: float = 4.0            # F_Att = att_gain (d - att_d0) / (1 + (d / att_l)^2)
    att_d0: float = 0.03
    att_l: float = 0.20
    ali_gain: float = 1.5            # F_Ali = ali_gain (d + ali_d0) exp(-(d / ali_l)^2)
    ali_d0: float = 0.03
    ali_l: float = 0.20
    pitch_max: float = 0.35          # rad, tank: largest elevation of a heading (about 20 degrees)
    p_ignore: float = 0.6            # the paper's p: a kick ignores every virtual fish with prob. p
    virtual_gain: float = 1.0        # a virtual fish's social turn = gain x a real fish's
    virtual_offsets: tuple = VIRTUAL_OFFSETS   # the drawn virtual group, viewport units
    pixel: float = 0.0025            # m, raster of the measured centroid (0.25 cm: 122 x 50 px tank)
    max_redraws: int = 100           # kicks drawn again at most this often, then aimed at the centre

    def __post_init__(self) -> None:
        check_int('n_fish (number of fish)', self.n_fish, 1)
        check_int('k_neighbours (top-k)', self.k_neighbours, 1)
        if self.geometry not in GEOMETRIES:
            raise ParameterError(f'geometry must be one of {", ".join(GEOMETRIES)}, got {self.geometry!r}')
        for name in ('width', 'height', 'radius', 'body_length', 'body_height', 'tau0', 'v_mean',
                     'tau_scale', 'l_w', 'att_l', 'ali_l', 'pixel'):
            check_positive(name, getattr(self, name))
        for name in ('tau_min', 'att_gain', 'att_d0', 'ali_gain', 'ali_d0', 'virtual_gain'):
            check_real(name, getattr(self, name), 0.0)
        for name in ('gamma_r', 'gamma_w'):
            if getattr(self, name) is not None:
                check_real(name, getattr(self, name), 0.0)
        check_real('alpha_r', self.alpha_r, 0.0, 1.0)
        check_real('pitch_max', self.pitch_max, 0.0, math.pi / 2)
        check_real('p_ignore (p, ignore probability)', self.p_ignore, 0.0, 1.0)
        check_int('max_redraws', self.max_redraws, 1)
        off = self.virtual_offsets
        if len(off) % 2 or not all(math.isfinite(float(v)) for v in off):
            raise ParameterError(f'virtual_offsets must be a flat list x0, y0, x1, y1, ..., got {off!r}')
        small = 2 * self.body_length
        if self.geometry == 'tank' and (self.width <= small or self.height <= small):
            raise ParameterError(f'width and height must exceed 2 body lengths ({small:g} m)')
        if self.geometry == 'circle' and self.radius <= small:
            raise ParameterError(f'radius must exceed 2 body lengths ({small:g} m)')

    @property
    def noise(self) -> float:
        if self.gamma_r is not None:
            return float(self.gamma_r)
        return 0.35 if self.n_fish == 1 else 0.45

    @property
    def wall(self) -> float:
        if self.gamma_w is not None:
            return float(self.gamma_w)
        return 0.12 if self.n_fish == 1 else 0.15

    @property
    def n_virtual(self) -> int:
        return len(self.virtual_offsets) // 2

    @property
    def frame(self) -> tuple[float, float]:
        """Size (m) of the measured frame: the tank's front, or the circle's bounding square."""
        if self.geometry == 'tank':
            return self.width, self.height
        return 2.0 * self.radius, 2.0 * self.radius

    @property
    def raster(self) -> tuple[int, int]:
        w, h = self.frame
        return max(1, int(round(w / self.pixel))), max(1, int(round(h / self.pixel)))


# config vector shared by reference and compiled school (index names)
(C_GEOM, C_W, C_H, C_R, C_BL, C_BH, C_TAU0, C_VSIG, C_TMIN, C_TSC, C_GR, C_AR, C_GW, C_LW,
 C_AG, C_AD, C_AL, C_LG, C_LD, C_LL, C_PITCH, C_P, C_VG, C_PX, C_REDRAW, C_K, C_SPITCH, C_CPITCH) = range(28)
CFG_SIZE = 28


def config_vector(p: IBMParams) -> np.ndarray:
    """The parameters as one float64 vector (the compiled kernels' argument)."""
    v_sigma = p.v_mean / math.sqrt(math.pi / 2.0)     # Rayleigh scale of that mean
    values = [GEOMETRY_CODE[p.geometry], p.width, p.height, p.radius, p.body_length, p.body_height,
              p.tau0, v_sigma, p.tau_min, p.tau_scale, p.noise, p.alpha_r, p.wall, p.l_w,
              p.att_gain, p.att_d0, p.att_l, p.ali_gain, p.ali_d0, p.ali_l, p.pitch_max, p.p_ignore,
              p.virtual_gain, p.pixel, p.max_redraws, p.k_neighbours, math.sin(p.pitch_max),
              math.cos(p.pitch_max)]
    return np.array(values, dtype=np.float64)


# --- the published functions (plain Python; ibm_fast compiles these same functions) ---------------

def glide_factor(t: float, tau0: float) -> float:
    """Distance covered after t seconds of a kick of peak speed 1: tau0 (1 - exp(-t / tau0))."""
    return tau0 * (1.0 - math.exp(-t / tau0))


def social_turn(dx: float, dy: float, ci: float, si: float, cj: float, sj: float, cfg: np.ndarray
                ) -> float:
    """delta phi_Att + delta phi_Ali of fish i (heading (ci, si)) for a neighbour at (dx, dy) from
    it with heading (cj, sj). psi: the neighbour's bearing from i's heading; dphi = phi_j - phi_i."""
    d = math.sqrt(dx * dx + dy * dy)
    if d <= 0.0:
        return 0.0
    cpsi = (dx * ci + dy * si) / d
    spsi = (dy * ci - dx * si) / d
    cdp = ci * cj + si * sj
    sdp = ci * sj - si * cj
    c2psi = 2.0 * cpsi * cpsi - 1.0
    c2dp = 2.0 * cdp * cdp - 1.0
    q = d / cfg[C_AL]
    f_att = cfg[C_AG] * (d - cfg[C_AD]) / (1.0 + q * q)
    att = f_att * (_O_ATT * spsi * (1.0 - 0.33 * cpsi)) * (_E_ATT * (1.0 - 0.48 * cdp - 0.31 * c2dp))
    q = d / cfg[C_LL]
    f_ali = cfg[C_LG] * (d + cfg[C_LD]) * math.exp(-q * q)
    ali = f_ali * (_O_ALI * sdp * (1.0 + 0.3 * c2dp)) * (_E_ALI * (1.0 + 0.6 * cpsi - 0.32 * c2psi))
    return att + ali


def wall_term(r_w: float, sin_t: float, cos_t: float, cfg: np.ndarray) -> float:
    """gamma_w exp(-(r_w / l_w)^2) O_w(theta_w) for one wall (theta_w: heading - the wall's normal)."""
    q = r_w / cfg[C_LW]
    c2 = 2.0 * cos_t * cos_t - 1.0
    return cfg[C_GW] * math.exp(-q * q) * (_O_W * sin_t * (1.0 + 0.7 * c2))


def wall_turn(x: float, y: float, c: float, s: float, cfg: np.ndarray) -> tuple[float, float]:
    """(wall avoidance turn, distance to the nearest wall). Circle (centre at (R, R)): the published
    law. Tank: the same law for each of the four walls, summed (outward normals -x, +x, -y, +y)."""
    if cfg[C_GEOM] == 1.0:
        R = cfg[C_R]
        px = x - R
        py = y - R
        rho = math.sqrt(px * px + py * py)
        if rho > 0.0:
            nx = px / rho
            ny = py / rho
        else:
            nx = 1.0
            ny = 0.0
        r_w = R - rho
        return wall_term(r_w, s * nx - c * ny, c * nx + s * ny, cfg), r_w
    W = cfg[C_W]
    H = cfg[C_H]
    turn = wall_term(x, -s, -c, cfg)             # left end (normal -x)
    turn += wall_term(W - x, s, c, cfg)          # right end (normal +x)
    turn += wall_term(y, c, -s, cfg)             # y = 0 side (normal -y)
    turn += wall_term(H - y, -c, s, cfg)         # y = H side (normal +y)
    return turn, min(min(x, W - x), min(y, H - y))


def noise_turn(r_w: float, g: float, cfg: np.ndarray) -> float:
    """gamma_R (1 - alpha exp(-(r_w / l_w)^2)) g: less noise near the wall."""
    q = r_w / cfg[C_LW]
    return cfg[C_GR] * (1.0 - cfg[C_AR] * math.exp(-q * q)) * g


def normal_from(u1: float, u2: float) -> float:
    """Box-Muller, cosine branch: N(0, 1) from two uniforms in [0, 1)."""
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(TWO_PI * u2)


def peak_speed_from(u: float, cfg: np.ndarray) -> float:
    """Rayleigh peak speed of mean v_mean from one uniform."""
    return cfg[C_VSIG] * math.sqrt(-2.0 * math.log(1.0 - u))


def duration_from(u1: float, u2: float, cfg: np.ndarray) -> float:
    """tau_min + Gamma(2, tau_scale) from two uniforms."""
    return cfg[C_TMIN] - cfg[C_TSC] * (math.log(1.0 - u1) + math.log(1.0 - u2))


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    while a > math.pi:
        a -= TWO_PI
    while a <= -math.pi:
        a += TWO_PI
    return a


def swim_direction(phi: float, cfg: np.ndarray) -> tuple[float, float, float, float, float]:
    """(swim, cos swim, sin swim, cos phi, sin phi): the direction a fish of (internal) heading phi
    swims in. Tank: phi's elevation clipped to +-pitch_max, its horizontal sense kept. The internal
    heading turns as the published model says (so turns towards a neighbour behind build up over
    kicks as they do in the arena); when it passes the vertical, the fish's horizontal sense flips:
    the U-turn it makes across the tank's depth, unseen from the front. Circle: phi itself."""
    cp = math.cos(phi)
    sp = math.sin(phi)
    if cfg[C_GEOM] != 0.0 or abs(sp) <= cfg[C_SPITCH]:
        return phi, cp, sp, cp, sp
    up = sp > 0.0
    e = cfg[C_PITCH] if up else -cfg[C_PITCH]
    se = cfg[C_SPITCH] if up else -cfg[C_SPITCH]
    if cp >= 0.0:
        return e, cfg[C_CPITCH], se, cp, sp
    return wrap_angle(math.pi - e), -cfg[C_CPITCH], se, cp, sp


def try_kick(x: float, y: float, phi_i: float, turn: float, r_w: float, g: float, v: float, tau: float,
             cfg: np.ndarray) -> tuple[bool, float, float, float, float, float, float]:
    """One attempt at a kick from (x, y) of a fish of heading phi_i, with the turn of the walls and
    the neighbours, normal noise g, peak speed v and duration tau: (fits, phi, swim, cos swim,
    sin swim, cos phi, sin phi), the tank's reflections (``tank_reflect``) applied."""
    phi = wrap_angle(phi_i + noise_turn(r_w, g, cfg) + turn)
    length = v * glide_factor(tau, cfg[C_TAU0])
    swim, c, s, cp, sp = swim_direction(phi, cfg)
    turned = tank_reflect(x, y, c, s, length, phi, cfg)
    if turned != phi:
        phi = turned
        swim, c, s, cp, sp = swim_direction(phi, cfg)
    return kick_fits(x, y, c, s, length, cfg), phi, swim, c, s, cp, sp


def kick_fits(x: float, y: float, c: float, s: float, length: float, cfg: np.ndarray) -> bool:
    """Whether the kick's end point plus one body length ahead stays inside the arena."""
    reach = length + cfg[C_BL]
    ex = x + reach * c
    ey = y + reach * s
    if cfg[C_GEOM] == 1.0:
        R = cfg[C_R]
        return (ex - R) * (ex - R) + (ey - R) * (ey - R) < R * R
    return 0.0 < ex < cfg[C_W] and 0.0 < ey < cfg[C_H]


def tank_reflect(x: float, y: float, c: float, s: float, length: float, phi: float, cfg: np.ndarray
                 ) -> float:
    """Tank: a kick (swimming along (c, s)) that would end within one body length of an end glass
    is turned round, phi -> pi - phi (the U-turn across the depth, which the front view shows as a
    reversal); one that would end within one body length of the surface or the bottom levels off
    the other way, phi -> -phi. Other geometries, or kicks that fit: phi unchanged."""
    if cfg[C_GEOM] != 0.0:
        return phi
    reach = length + cfg[C_BL]
    ex = x + reach * c
    ey = y + reach * s
    if (c > 0.0 and ex >= cfg[C_W]) or (c < 0.0 and ex <= 0.0):
        phi = wrap_angle(math.pi - phi)
    if (s > 0.0 and ey >= cfg[C_H]) or (s < 0.0 and ey <= 0.0):
        phi = wrap_angle(-phi)
    return phi


def room_ahead(x: float, y: float, c: float, s: float, cfg: np.ndarray) -> float:
    """Distance along (c, s) from (x, y) to the arena's wall, less one body length (>= 0)."""
    if cfg[C_GEOM] == 1.0:
        R = cfg[C_R]
        dx = x - R
        dy = y - R
        b = dx * c + dy * s
        reach = -b + math.sqrt(max(b * b - (dx * dx + dy * dy - R * R), 0.0))
    else:
        reach = math.inf
        if c > 0.0:
            reach = (cfg[C_W] - x) / c
        elif c < 0.0:
            reach = -x / c
        if s > 0.0:
            reach = min(reach, (cfg[C_H] - y) / s)
        elif s < 0.0:
            reach = min(reach, -y / s)
    return max(reach - cfg[C_BL], 0.0)


def fallback_kick(x: float, y: float, v: float, tau: float, cfg: np.ndarray) -> tuple[float, float]:
    """After max_redraws rejected kicks: (heading, peak speed) of a kick towards the arena's centre
    (tank: near horizontal), slowed down if need be so that it ends one body length from the wall."""
    if cfg[C_GEOM] == 1.0:
        phi = math.atan2(cfg[C_R] - y, cfg[C_R] - x)
    else:
        phi = swim_direction(math.atan2(0.5 * cfg[C_H] - y, 0.5 * cfg[C_W] - x), cfg)[0]
    room = room_ahead(x, y, math.cos(phi), math.sin(phi), cfg)
    return phi, min(v, room / glide_factor(tau, cfg[C_TAU0]))


def silhouette_rows(y: float, c: float, s: float, cfg: np.ndarray, ph: float, ny: int) -> tuple[int, int]:
    """Raster rows [j0, j1) (pixels ph m high) that can hold the silhouette of a fish at height y
    swimming along (c, s), clipped to the frame's ny rows."""
    ey = 0.5 * cfg[C_BL] * abs(s) + 0.5 * cfg[C_BH] * abs(c)
    return max(int(math.floor((y - ey) / ph)), 0), min(int(math.floor((y + ey) / ph)) + 1, ny)


def silhouette_span(py: float, x: float, y: float, c: float, s: float, cfg: np.ndarray, pw: float,
                    nx: int) -> tuple[int, int]:
    """Columns [i0, i1) of the raster row at height py whose pixel centres ((i + 0.5) pw) lie in the
    fish's silhouette: the ellipse of body length x body height centred at (x, y) along (c, s),
    ((dx c + dy s) / a)^2 + ((dy c - dx s) / b)^2 <= 1, solved for dx (empty: (0, 0))."""
    ia = 4.0 / (cfg[C_BL] * cfg[C_BL])
    ib = 4.0 / (cfg[C_BH] * cfg[C_BH])
    dy = py - y
    qa = c * c * ia + s * s * ib
    qb = 2.0 * dy * c * s * (ia - ib)
    qc = dy * dy * (s * s * ia + c * c * ib) - 1.0
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        return 0, 0
    r = math.sqrt(disc)
    lo = x + (-qb - r) / (2.0 * qa)
    hi = x + (-qb + r) / (2.0 * qa)
    i0 = max(int(math.ceil(lo / pw - 0.5)), 0)
    i1 = min(int(math.floor(hi / pw - 0.5)) + 1, nx)
    return i0, max(i1, i0)
