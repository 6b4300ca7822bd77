"""Stepping the simulated school on a fixed tick (no rclpy): the part of fish_sim that every output
mode shares. Outputs (``outputs.py``: centroid now, image later) only read the state it exposes.

The school is ``q_agent.model.school.SchoolModel`` (paper section 4.1, one shared definition). One
tick = ``1/rate`` seconds of sim time; the virtual group's position is the latest /virtual/centroid
if it is at most ``virtual_timeout`` seconds old (sim time), else absent (the school never reacts,
as in no_stimulus, where the display publishes nothing).
"""

from __future__ import annotations

import math

import numpy as np
from q_agent.model.params import ParameterError, SchoolParams, check_positive, check_real
from q_agent.model.school import SchoolModel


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
