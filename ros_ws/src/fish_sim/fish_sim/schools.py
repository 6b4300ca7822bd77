"""The simulated school behind one interface (no rclpy): the paper's centroid model or the
individual-based school, so that ``core.SimCore`` and the outputs never ask which one runs.

A school has
- ``position``: the school's centroid as the rig measures it (viewport units);
- ``advance(dt, virtual)``: dt seconds on, seeing the virtual group ``virtual``: None (no virtual
  fish), an (x, y) point held over dt (the latest virtual/centroid) or a ``core.TickMotion`` (strict
  lockstep: the display's exact law during the tick, callable s -> (x, y));
- ``spread()``: the school's (var_x, var_y, cov_xy) as the tracker measures it (school/spread), or
  None (the centroid model is a point: it has none);
- ``fish()``: None (the centroid model has no fish of its own: the image output draws some around
  its centroid), or every fish as a viewport ellipse (centre, half axes) for the camera view;
- ``state()`` / ``restore(state)``: everything its future depends on, JSON-able (the sim's state
  file), ``school_model`` naming the model.
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.fast import FastRNG
from fish_core.ibm import IBMParams
from fish_core.ibm_fast import FastIBM
from fish_core.params import ParameterError, SchoolParams
from fish_core.school import SchoolModel
from fish_core.virtual import LagMotion

SCHOOL_MODELS = ('centroid', 'ibm')

#: uniforms the individual-based school keeps buffered: the same xoshiro stream as the trainer's
#: 512, but a state (its unused draws included) that fits one page with 8 fish, so the state file
#: keeps its one-write update (fish_core.atomic.rewrite_small)
IBM_RNG_BUFFER = 16


class CentroidSchool(SchoolModel):
    """The paper's centroid model (``fish_core.school.SchoolModel``, the trainers' own code)."""

    school_model = 'centroid'

    def fish(self):
        return None

    def spread(self):
        return None

    def state(self) -> dict:
        return {'position': list(self.position), 'target': list(self.target),
                'segment_remaining': self.segment_remaining, 'reacting': self.reacting,
                'boundaries': self.boundaries, 'rng': self.rng.bit_generator.state}

    def restore(self, state: dict) -> None:
        self.position = (float(state['position'][0]), float(state['position'][1]))
        self.target = (float(state['target'][0]), float(state['target'][1]))
        self.segment_remaining = float(state['segment_remaining'])
        self.reacting = bool(state['reacting'])
        self.boundaries = int(state['boundaries'])
        self.rng.bit_generator.state = state['rng']


class IBMSchool:
    """The individual-based school (``fish_core.ibm_fast.FastIBM``, the trainer's compiled kicks).

    Its clock starts at 0 with the fish's first kicks; a strict sim observes that start state at its
    first boundary, so each tick maps the display's law (absolute sim times) onto the school's clock
    by the offset between the two at the tick's start. Fed only points (paced modes), it holds each
    one over the tick and faces the group the way it last moved along x. The position is the
    measured centroid of the fish's silhouettes (``FastIBM.measured``); should none be in the frame,
    the last one is kept."""

    school_model = 'ibm'

    def __init__(self, params: IBMParams, seed: int) -> None:
        self.params = params
        seeded = FastRNG.from_seed(int(seed))
        rng = FastRNG(np.empty(IBM_RNG_BUFFER), np.array([IBM_RNG_BUFFER, 0], dtype=np.int64), seeded.state)
        self.sim = FastIBM(params, rng=rng)
        # numba loads a compiled loop from its cache at its first call: a throw-away school's first
        # tick does it now, at start, not in the first step of the loop
        FastIBM(params, rng=FastRNG.from_seed(0)).advance(0.1)
        self.position = self._finite(self.sim.measured[:2], (0.5, 0.5))
        self.virtual_x = None            # the last virtual point's x (paced: the group's heading)
        self.heading = 1.0

    @staticmethod
    def _finite(xy, last):
        return (float(xy[0]), float(xy[1])) if math.isfinite(xy[0]) and math.isfinite(xy[1]) else last

    def _law(self, virtual, clock):
        """(the virtual group's law on the school's clock or None, its heading or None)."""
        if virtual is None:
            return None, None
        law = getattr(virtual, 'law', None)
        if law is not None:
            shift = virtual.t_start - clock
            return LagMotion(law.t0 - shift, law.x0, law.y0, law.tx, law.ty, law.inv_tau, law.visible), None
        x, y = float(virtual[0]), float(virtual[1])
        if self.virtual_x is not None and x != self.virtual_x:
            self.heading = 1.0 if x > self.virtual_x else -1.0
        self.virtual_x = x
        return LagMotion(clock, x, y, x, y, 1.0, True), self.heading

    def advance(self, dt: float, virtual) -> tuple[float, float]:
        clock = self.sim.clock
        law, heading = self._law(virtual, clock)
        measured = self.sim.advance(clock + dt, law, heading=heading)
        self.position = self._finite(measured, self.position)
        return self.position

    def spread(self) -> tuple[float, float, float] | None:
        """The silhouettes' second-order moments at the last tick (``FastIBM.measured``; None: no fish
        in the frame)."""
        m = self.sim.measured[2:5]
        return m if all(math.isfinite(v) for v in m) else None

    def fish(self) -> np.ndarray:
        """(n, 6): each fish's silhouette (body length x body height along its swimming direction,
        what ``measured`` counts) as a viewport ellipse: centre x, y, the half axis along the body,
        the half axis across it."""
        p = self.params
        w, h = p.frame
        pos = self.sim.positions()
        c, s = np.cos(pos[:, 2]), np.sin(pos[:, 2])
        a, b = 0.5 * p.body_length, 0.5 * p.body_height
        return np.column_stack([pos[:, 0] / w, pos[:, 1] / h, a * c / w, a * s / h, -b * s / w, b * c / h])

    def state(self) -> dict:
        st = self.sim.get_state()
        return {'school_model': self.school_model, 'n_fish': self.params.n_fish,
                'k_neighbours': self.params.k_neighbours, 'position': list(self.position),
                'virtual_x': self.virtual_x, 'heading': self.heading,
                **{k: v.tolist() for k, v in st.items()}}

    def restore(self, state: dict) -> None:
        for key in ('n_fish', 'k_neighbours'):
            if state.get(key) != getattr(self.params, key):
                raise ParameterError(f'the saved sim state has {key} {state.get(key)}, this sim '
                                     f'{getattr(self.params, key)}')
        try:
            arrays = {k: np.array(state[k], dtype=t) for k, t in _STATE_ARRAYS.items()}
            position = (float(state['position'][0]), float(state['position'][1]))
            virtual_x = None if state['virtual_x'] is None else float(state['virtual_x'])
            heading = float(state['heading'])
        except (TypeError, ValueError, OverflowError, IndexError) as err:
            raise ParameterError(f'not a state of the individual-based school ({err})') from None
        _check_state_arrays(arrays)
        self.sim.set_state(arrays)
        self.position, self.virtual_x, self.heading = position, virtual_x, heading


_STATE_ARRAYS = {'fish': np.float64, 'sim': np.float64, 'counts': np.int64, 'rng_buf': np.float64,
                 'rng_ctl': np.int64, 'rng_state': np.uint64}


def _check_state_arrays(arrays):
    """What FastIBM.set_state does not check and a compiled loop must not meet: the uniform source's
    shape and buffer index, and non-finite numbers (ParameterError naming the field)."""
    shapes = {'rng_buf': (IBM_RNG_BUFFER,), 'rng_ctl': (2,), 'rng_state': (4,)}
    for key, shape in shapes.items():
        if arrays[key].shape != shape:
            raise ParameterError(f'state[{key!r}] must have shape {shape}, got {arrays[key].shape}')
    if not (0 <= arrays['rng_ctl'][0] <= IBM_RNG_BUFFER and arrays['rng_ctl'][1] == 0):
        raise ParameterError(f"state['rng_ctl'] must be [0..{IBM_RNG_BUFFER}, 0], "
                             f"got {arrays['rng_ctl'].tolist()}")
    for key in ('fish', 'sim', 'rng_buf'):
        if not np.isfinite(arrays[key]).all():
            raise ParameterError(f'state[{key!r}] holds a number that is not finite')


def make_school(school_model: str, params: SchoolParams, rng, x0, ibm: IBMParams | None, seed: int):
    """The school a sim runs: ``centroid`` (params, rng, start x0) or ``ibm`` (ibm, seed)."""
    if school_model == 'centroid':
        return CentroidSchool(params, rng, x0=x0)
    if school_model == 'ibm':
        return IBMSchool(ibm if ibm is not None else IBMParams(p_ignore=params.p_ignore), seed)
    raise ParameterError(f'school_model must be one of {", ".join(SCHOOL_MODELS)}, got {school_model!r}')
