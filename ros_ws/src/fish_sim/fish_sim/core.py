"""Stepping the simulated school on a fixed tick (no rclpy): the part of fish_sim that every output
mode shares. Outputs (``outputs.py``: centroid; ``image_output.py``: the camera's view) only read the
state it exposes.

The school is ``fish_core.school.SchoolModel`` (paper section 4.1, one shared definition). One
tick = ``1/rate`` seconds of sim time; the virtual group's position is the latest virtual/centroid
if it is at most ``virtual_timeout`` seconds old (sim time), else absent (the school never reacts,
as in no_stimulus, where the display publishes nothing).
"""

from __future__ import annotations

import math

import numpy as np

from fish_core.params import ParameterError, SchoolParams, check_positive, check_real
from fish_core.school import SchoolModel
from fish_core.timing import boundary_index


class VirtualInput:
    """Latest virtual-group position with its receipt time; stale or missing -> None."""

    def __init__(self, timeout):
        self.timeout = check_real('virtual_timeout (s)', timeout, 0.0)
        self.xy = None
        self.t = -math.inf

    def update(self, x, y, t):
        if math.isfinite(x) and math.isfinite(y):
            self.xy = (float(x), float(y))
            self.t = t

    def get(self, t):
        if self.xy is None or t - self.t > self.timeout:
            return None
        return self.xy


class SimCore:
    """School model + fixed-step sim clock. ``tick(virtual_xy)`` advances 1/rate s and returns the
    new sim time (seconds); tick k is at time k / rate (k = 1, 2, ...; time 0 is the start state)."""

    def __init__(self, params: SchoolParams, rate=10.0, seed=0, x0=(0.5, 0.5)):
        self.rate = check_positive('rate (Hz)', rate)
        self.dt = 1.0 / self.rate
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ParameterError(f'seed must be an integer >= 0, got {seed!r}')
        for name, v in (('initial_x', x0[0]), ('initial_y', x0[1])):
            check_real(name, v, 0.0, 1.0)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.model = SchoolModel(params, self.rng, x0=x0)
        self.ticks = 0

    @property
    def time(self):
        return self.ticks / self.rate

    @property
    def position(self):
        return self.model.position

    def tick(self, virtual_xy):
        self.model.advance(self.dt, virtual_xy)
        self.ticks += 1
        return self.ticks / self.rate

    def advance(self, dt, virtual_xy):
        """Variable step (when another node owns the clock); returns the position."""
        return self.model.advance(dt, virtual_xy)


class TickPacer:
    """How many ticks are due at wall time ``now`` so that sim time runs at ``speedup`` x wall time.

    Catches up a small delay with a burst of at most ``max_burst`` ticks (default 2: consumers see
    /clock jump by at most 0.2 s at 10 Hz, well inside the agent's freshness window); a larger debt
    (the process was descheduled, the machine cannot keep up) is dropped, so sim time slows down
    instead of flooding the graph with stale-on-arrival messages. ``behind`` counts dropped ticks.
    """

    def __init__(self, rate, speedup, start, max_burst=2):
        self.tick_rate = check_positive('rate (Hz)', rate) * check_positive('speedup', speedup)
        self.start = start
        self.done = 0
        self.max_burst = max(1, int(max_burst))
        self.behind = 0

    def hold(self, now):
        """Sim time was held (lockstep) until ``now``: resume from here, not as a debt to drop."""
        self.start = now - self.done / self.tick_rate

    def due(self, now):
        target = int((now - self.start) * self.tick_rate)
        n = target - self.done
        if n > self.max_burst:
            self.behind += n - self.max_burst
            self.start += (n - self.max_burst) / self.tick_rate
            n = self.max_burst
        n = max(n, 0)
        self.done += n
        return n


class StepGate:
    """Back-pressure of the agent on the sim clock (``lockstep``): sim time waits for each step.

    The agent steps on the first frame at or after each boundary k*P. Once sim time has gone
    ``slack`` seconds past k*P, the sim holds it until an /agent/step stamped at or after k*P has
    arrived, or until ``timeout`` wall seconds have passed. The slack (less than the agent's
    stale_timeout) lets the graph pipeline a frame or two while the step is on its way, so a quick
    agent costs no speed. A slow or descheduled agent (or tracker, in image mode) then makes the
    graph run slower instead of missing steps. After ``give_up`` timeouts in a row the gate assumes
    no agent is running and stops waiting until the next step arrives.
    """

    def __init__(self, step_period, timeout=0.5, slack=0.0, give_up=3):
        self.period = check_positive('lockstep_step_period (s)', step_period)
        self.timeout = check_positive('lockstep_timeout (s)', timeout)
        self.slack = check_real('lockstep_slack (s)', slack, 0.0, self.period)
        self.give_up = max(1, int(give_up))
        self.latest_step = -math.inf     # sim stamp of the newest /agent/step seen
        self.boundary = None             # index of the last boundary a frame was published for
        self.waiting_for = None          # sim time k*P whose step we wait for, or None
        self.since = None                # wall time the current hold began
        self.active = True
        self.timeouts = 0                # holds that ended by timeout (agent slow, or absent)
        self.in_row = 0
        self.waited = 0.0                # wall seconds spent holding the clock

    def frame_published(self, t):
        k = boundary_index(t, self.period)
        if k != self.boundary:
            self.boundary = k
            if self.active:
                self.waiting_for, self.since = k * self.period, None

    def step_seen(self, stamp):
        self.latest_step = max(self.latest_step, stamp)
        if not self.active:
            self.active, self.in_row = True, 0

    def blocked(self, now, t):
        """True while sim time must not advance past ``t`` (the last frame's sim time; ``now``: wall
        seconds, monotonic)."""
        if self.waiting_for is None:
            return False
        if self.latest_step >= self.waiting_for - 1e-6:
            self._done(now)
            self.in_row = 0
            return False
        if t < self.waiting_for + self.slack - 1e-9:
            return False                 # inside the slack: the step may still be on its way
        if self.since is None:
            self.since = now
            return True
        if now - self.since > self.timeout:
            self._done(now)
            self.timeouts += 1
            self.in_row += 1
            if self.in_row >= self.give_up:
                self.active = False
            return False
        return True

    def _done(self, now):
        if self.since is not None:
            self.waited += now - self.since
        self.waiting_for = self.since = None
