"""Malformed input: one throttled warning per (topic, kind of problem), with counts.

A node that receives a message it cannot use (``fish_core.validate`` says why, or a
``fish_core.image.FrameError``) ignores it, keeps working, and says so: the first message of each
kind on each topic is reported at once, further ones at most once per ``period`` seconds of wall
time (steady clock: a sim running 25x faster than real time does not make the warnings 25x more
frequent), each line with the count so far. No rclpy here: ``logger`` is anything with a
``warning(str)`` method (an rclpy node's logger).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any


class InputGuard:
    def __init__(self, logger: Any, period: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.period = float(period)
        self.clock = clock
        self.counts: Counter = Counter()      # (topic, kind) -> messages ignored
        self._last: dict = {}                 # (topic, kind) -> clock() of the last warning

    def reject(self, topic: str, problem: Any, what: str = 'malformed message ignored') -> None:
        """Count a message that was not used; warn unless this (topic, kind) warned within the period.
        ``problem``: a ``fish_core.validate.Invalid``, an exception (its ``kind`` attribute if any), or
        a string."""
        kind = getattr(problem, 'kind', None) or type(problem).__name__
        key = (topic, kind)
        self.counts[key] += 1
        now = self.clock()
        last = self._last.get(key)
        if last is None or now - last >= self.period:
            self._last[key] = now
            n = self.counts[key]
            self.logger.warning(f'{topic}: {what}: {problem} ({n} such message{"s" if n > 1 else ""} so far)')

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        """'camera/image_raw 12 (encoding 4, short 8); ...' ('' if nothing was ignored)."""
        topics: dict = {}
        for (topic, kind), n in sorted(self.counts.items()):
            topics.setdefault(topic, []).append(f'{kind} {n}')
        return '; '.join(f'{t} {sum(int(k.rsplit(" ", 1)[1]) for k in ks)} ({", ".join(ks)})'
                         for t, ks in topics.items())
