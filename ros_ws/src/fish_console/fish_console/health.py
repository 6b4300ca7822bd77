"""Health figures of a running graph (no rclpy): topic rates, stalls, agent step latency, missed step
boundaries, tracker ms/frame, node liveness. Times are wall seconds (time.monotonic) unless named
``stamp`` (the messages' own ROS-clock stamps, sim time in the sim graphs)."""

from __future__ import annotations

import math
import re
from collections import deque

import numpy as np

from fish_core.timing import boundaries_skipped


class RateMeter:
    """Messages per wall second over the last ``window`` seconds, the age of the newest, and a stall
    test: a topic that has been seen and then got nothing for longer than ``factor`` typical gaps of
    its usual rate (at least ``min_stall`` s) is stalled -- the alarm the page shows in red."""

    def __init__(self, window: float = 3.0, min_stall: float = 2.0, factor: float = 5.0):
        self.window = float(window)
        self.min_stall, self.factor = float(min_stall), float(factor)
        self.times = deque()
        self.count = 0
        self.last = None
        self.usual = 0.0  # the highest recent rate (decays slowly): what "usual" means

    def tick(self, now: float):
        self.times.append(now)
        self.count += 1
        self.last = now
        self._trim(now)

    def _trim(self, now):
        while self.times and self.times[0] < now - self.window:
            self.times.popleft()

    def rate(self, now: float) -> float:
        self._trim(now)
        n = len(self.times)
        r = 0.0
        if n >= 2:
            span = max(now - self.times[0], self.times[-1] - self.times[0])
            r = (n - 1) / span if span > 0 else 0.0
        self.usual = max(self.usual * 0.995, r)
        return r

    def age(self, now: float):
        return None if self.last is None else now - self.last

    def stall_limit(self) -> float:
        return max(self.min_stall, self.factor / self.usual) if self.usual > 0 else self.min_stall

    def stalled(self, now: float) -> bool:
        """Only a topic that has had a rate (two messages within the window) can stall."""
        age = self.age(now)
        return self.usual > 0 and age is not None and age > self.stall_limit()


def percentile(values, q):
    if not values:
        return None
    return float(np.percentile(np.asarray(values, float), q))


class StepHealth:
    """Per-step figures from /agent/step and /school/centroid.

    - missed boundaries: consecutive steps whose stamps are more than one step period apart
      (``fish_core.timing.boundaries_skipped``: round(gap / period) - 1), the rule tools/protocol uses;
    - agent step latency: wall time from the arrival of the /school/centroid a step was taken on
      (same stamp) to the arrival of that step (the agent's work plus two DDS hops)."""

    def __init__(self, period: float = 1.0, keep: int = 500):
        self.period = float(period)
        self.missed = 0
        self.steps = 0
        self.prev_stamp = None
        self.prev_mode = None
        self.centroid_arrivals = {}  # stamp key -> wall arrival
        self._order = deque()
        self.latencies = deque(maxlen=keep)

    @staticmethod
    def key(stamp: float) -> int:
        return int(round(stamp * 1e6))

    def on_centroid(self, stamp: float, now: float):
        k = self.key(stamp)
        if k not in self.centroid_arrivals:
            self.centroid_arrivals[k] = now
            self._order.append(k)
            while len(self._order) > 256:
                self.centroid_arrivals.pop(self._order.popleft(), None)

    def on_step(self, stamp: float, now: float, mode: str | None = None):
        self.steps += 1
        if self.prev_stamp is not None:
            gap = stamp - self.prev_stamp
            if gap < -self.period:  # a restarted clock: start again
                self.prev_stamp = None
            else:
                self.missed += boundaries_skipped(self.prev_stamp, stamp, self.period)
        self.prev_stamp = stamp
        self.prev_mode = mode
        t = self.centroid_arrivals.get(self.key(stamp))
        if t is not None:
            self.latencies.append(now - t)
            return now - t
        return None

    def latency_ms(self):
        vals = list(self.latencies)
        return {
            'p50': None if not vals else 1e3 * percentile(vals, 50),
            'p99': None if not vals else 1e3 * percentile(vals, 99),
            'n': len(vals),
        }


_TRACKER_RE = re.compile(
    r'(\d+) frames, (\d+) centroids, (\d+) without real fish, (\d+) skipped; '
    r'([\d.]+) ms per frame'
)


def parse_tracker_report(text: str):
    """The tracker's diagnostic log line -> {frames, centroids, no_fish, skipped, ms_per_frame} or None."""
    m = _TRACKER_RE.search(text)
    if not m:
        return None
    frames, cents, no_fish, skipped = (int(m.group(i)) for i in range(1, 5))
    return {
        'frames': frames,
        'centroids': cents,
        'no_fish': no_fish,
        'skipped': skipped,
        'ms_per_frame': float(m.group(5)),
    }


def moving_average(values, window):
    """Trailing mean over ``window`` values (shorter at the start); NaNs skipped."""
    out, acc = [], deque()
    for v in values:
        acc.append(v)
        if len(acc) > window:
            acc.popleft()
        finite = [x for x in acc if x is not None and math.isfinite(x)]
        out.append(sum(finite) / len(finite) if finite else None)
    return out
