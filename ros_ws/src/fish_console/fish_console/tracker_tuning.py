"""Tracker tuning from the page (no rclpy): threshold, opening iterations and kernel size set on the
running tracker, and its debug image (the mask the page shows while it is tuned) switched on while a
page shows it."""

from __future__ import annotations

import math

from .router import ControlError

MASK_HOLD = 5.0          # s the tracker's debug image stays on after the last page stopped showing it
TRACKER_SETTINGS = {'threshold': float, 'opening_iterations': int, 'kernel_size': int}


class TrackerTuning:
    def __init__(self, bench):
        self.bench = bench
        self.state, self.port, self.p = bench.state, bench.port, bench.p
        self.wanted: set[str] = set()        # image channels some page shows (camera, mask, display)
        self._mask_seen = -math.inf
        self._debug_on = None                # what the console last set the tracker's debug to

    def tracker(self, data: dict) -> dict:
        values = {}
        for k, v in data.items():
            kind = TRACKER_SETTINGS.get(k)
            if kind is None:
                raise ControlError(f'unknown tracker setting {k!r} ({", ".join(TRACKER_SETTINGS)})')
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ControlError(f'{k} must be a number')
            if kind is int and float(v) != int(v):
                raise ControlError(f'{k} must be a whole number')
            values[k] = kind(v)
        if not values:
            raise ControlError('nothing to set')
        self.port.set_params('fish_tracker', values)
        self.port.tracker_params.update(values)
        self.state.set(tracker_params={**self.state.tracker_params, **values})
        return {'tracker': values}

    # --- the debug image -----------------------------------------------------------------------
    def housekeeping(self):
        """Switch the tracker's debug image on while a page shows the mask and off MASK_HOLD s after
        (only if the console turned it on)."""
        if not self.p.get('manage_tracker_debug', True):
            return
        now = self.bench.clock()
        if 'mask' in self.wanted:
            self._mask_seen = now
        want = now - self._mask_seen < MASK_HOLD
        if want != bool(self._debug_on) and (want or self._debug_on) and self.port.send_params(
                'fish_tracker', {'debug': want}):
            self._debug_on = want            # (no tracker, as in sim: asked again at the next round)

    def channels_changed(self, wanted):
        self.wanted = set(wanted)

    def forget_tank(self):
        """A new tank is watched: its tracker's debug state is unknown."""
        self._debug_on = None


POSTS = (('/api/tracker', 'tracker'),)
