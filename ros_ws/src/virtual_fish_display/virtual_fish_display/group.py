"""The virtual group's motion (paper section 3.1, Step 2), no rclpy.

The group is a rigid arrangement of fish around its centroid (paper Fig. 2: a loose school of 4)
that moves as one unit: the centroid follows the first-order lag
    dx/dt = (x_target - x) / tau_virtual
integrated exactly (``fish_core.lag``) from the instant of the last update to the instant asked
for, so the result does not depend on the frame rate. An action (absolute cell displacement, + =
right, as published on /agent/action) sets the target cell with the shared rule
``clip(cell_of(x, +1) + dw, 0, W-1)`` (``fish_core.cells``) where x is the centroid AT the
instant the action arrives; target x is that cell's centre, target y the school's latest y.
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.cells import cell_centre_x, cell_of, target_cell
from fish_core.lag import lag_factor
from fish_core.params import ParameterError, check_int, check_positive
from fish_core.virtual import LagMotion
from fish_vision.renderer import DEFAULT_OFFSETS


def parse_offsets(flat):
    """Flat [x0, y0, x1, y1, ...] -> (n, 2) float array with zero mean (the group centroid is the
    reference point, so the published /virtual/centroid is the centroid of the drawn fish)."""
    values = [float(v) for v in flat]
    if len(values) < 2 or len(values) % 2 or not all(math.isfinite(v) for v in values):
        raise ParameterError('offsets must be a non-empty flat list [x0, y0, x1, y1, ...] of finite '
                             f'numbers (viewport units), got {list(flat)!r}')
    arr = np.array(values, dtype=float).reshape(-1, 2)
    if np.abs(arr).max() > 0.5:
        raise ParameterError('offsets must each lie within +-0.5 viewport units of the centroid, '
                             f'got max |offset| = {np.abs(arr).max():g}')
    return arr - arr.mean(axis=0)


class VirtualGroup:
    """Centroid of the virtual group with exact lag motion and the action -> target rule.

    Times are seconds on the caller's clock (ROS time, sim time when use_sim_time). The first call
    to ``advance_to`` (or ``apply_action``) only sets the clock; later calls integrate from there.
    A clock that jumps backwards (a restarted sim) restarts the integration without moving.
    """

    def __init__(self, inv_tau_virtual=1.0, num_cells=10, offsets=DEFAULT_OFFSETS, x0=(0.5, 0.5)):
        self.inv_tau = check_positive('inv_tau_virtual (1/tau_virtual, 1/s)', inv_tau_virtual)
        self.num_cells = check_int('num_cells (W)', num_cells, 2)
        self.offsets = parse_offsets(offsets)
        self.x, self.y = float(x0[0]), float(x0[1])
        self.tx, self.ty = self.x, self.y
        self.w_target = None          # absolute target cell of the last action (None before any)
        self.heading = 1              # +1 facing right, -1 facing left (direction of the last motion)
        self.t = None

    @property
    def position(self):
        return self.x, self.y

    @property
    def target(self):
        return self.tx, self.ty

    def advance_to(self, t):
        """Move the centroid forward to time ``t`` (seconds); returns the position."""
        if self.t is None or t < self.t:
            self.t = t
            return self.x, self.y
        dt = t - self.t
        if dt > 0.0:
            f = lag_factor(self.inv_tau, dt)
            self.x = self.tx + (self.x - self.tx) * f
            self.y = self.ty + (self.y - self.ty) * f
            self.t = t
        return self.x, self.y

    def set_target(self, tx, ty):
        dx = tx - self.x
        if abs(dx) > 1e-9:
            self.heading = 1 if dx > 0 else -1
        self.tx, self.ty = float(tx), float(ty)

    def apply_action(self, dw_abs, t, y_target=None):
        """Action at time t: target cell = clip(cell_of(x(t), +1) + dw, 0, W-1) (absolute cells);
        target point = (its centre x, ``y_target`` or the current target y). Returns the cell."""
        self.advance_to(t)
        w = target_cell(cell_of(self.x, 1, self.num_cells), int(dw_abs), self.num_cells)
        self.w_target = w
        self.set_target(cell_centre_x(w, 1, self.num_cells), self.ty if y_target is None else y_target)
        return w

    def set_target_y(self, y):
        """Follow the school's y between actions (used when the display tracks y continuously)."""
        self.ty = float(y)

    def fish_positions(self, out=None):
        """(n, 2) viewport positions of the individual fish (arrangement mirrored when heading left,
        so the leader stays in front)."""
        if out is None:
            out = np.empty_like(self.offsets)
        np.copyto(out, self.offsets)
        if self.heading < 0:
            out[:, 0] *= -1.0
        out[:, 0] += self.x
        out[:, 1] += self.y
        return out


class LockstepMotion:
    """The display's side of strict lockstep (no rclpy): the virtual group's motion as a
    :class:`fish_core.virtual.LagMotion` law that changes only at the agent's steps.

    Each step (stamp t, mode, and the target point the agent commanded) re-bases the law at t: the
    group continues from its exact closed-form position at t towards the new target (no_stimulus:
    hidden, the target unchanged); a boundary without a step re-bases it unchanged. The returned law
    is what the display publishes on virtual/motion, and ``position(t)`` is where the group is drawn
    at any tick: the sim, the agent and the display evaluate the same closed form."""

    def __init__(self, group: VirtualGroup):
        self.group = group
        self.law = LagMotion(0.0, group.x, group.y, group.x, group.y, group.inv_tau, True)

    def on_step(self, t, shown, x_target=float('nan'), y_target=float('nan')):
        target = ((x_target, y_target) if shown and math.isfinite(x_target) and math.isfinite(y_target)
                  else None)
        self.position(t)
        self.law = self.law.rebased(t, target, shown)
        if target is not None:
            self.group.set_target(*target)           # heading of the drawn fish
            self.group.w_target = cell_of(target[0], 1, self.group.num_cells)
        return self.law

    def on_missed(self, t):
        self.law = self.law.rebased(t)
        return self.law

    def position(self, t):
        """(x, y) at sim time t (the group object is kept in step, for drawing)."""
        g = self.group
        g.x, g.y = self.law.position_at(t)
        g.t = t
        return g.x, g.y

    @property
    def visible(self):
        return self.law.visible
