"""Which agent/step messages belong to a protocol phase: a plain state machine, no ROS.

A phase starts at the first step in its mode with ``episode_step == 0`` whose step index is past the
last step seen when the phase's mode switch was sent (the agent restarts episode_step on every mode
request, so that step is the proof the switch was applied). It then counts steps until it has ``n``;
steps after the last one belong to the next phase. While it runs it counts:

- ``foreign``: steps in another mode (someone else switched the agent);
- ``missed``: step boundaries between two consecutive counted steps that got no step (no fresh
  centroid in time: fish hidden, frames dropped, or the machine too slow for the speed-up), with the
  one boundary rule of :mod:`fish_core.timing`.
"""

from __future__ import annotations

from dataclasses import dataclass

from fish_core.timing import boundaries_skipped

IGNORED, COUNTED, LAST = 'ignored', 'counted', 'last'


@dataclass
class PhaseTracker:
    name: str
    mode: str
    n: int
    after_step: int
    step_period: float = 1.0
    started: bool = False
    done: bool = False
    count: int = 0
    foreign: int = 0
    missed: int = 0
    first_step: int | None = None
    last_step: int | None = None
    t_start: float | None = None
    t_end: float | None = None
    last_mode: str | None = None        # the mode of the newest step fed, counted or not
    _t_prev: float | None = None

    def on_step(self, step: int, episode_step: int, mode: str, t: float) -> str:
        """Feed one agent/step (index, episode step, mode, stamp in seconds) -> IGNORED (not part of
        this phase), COUNTED or LAST (the phase's n-th step: it is done)."""
        if self.done:
            return IGNORED
        self.last_mode = mode
        if not self.started:
            if mode != self.mode or episode_step != 0 or step <= self.after_step:
                return IGNORED
            self.started = True
            self.first_step = int(step)
            self.t_start = t
        if mode != self.mode:
            self.foreign += 1
        if self._t_prev is not None:
            self.missed += boundaries_skipped(self._t_prev, t, self.step_period)
        self._t_prev = t
        self.count += 1
        if self.count >= self.n:
            self.done = True
            self.last_step = int(step)
            self.t_end = t
            return LAST
        return COUNTED

    def record(self) -> dict:
        """The phase's entry in protocol.json (wall time and bag fields are added by the runner)."""
        return {'phase': self.name, 'mode': self.mode, 'steps': self.count, 'first_step': self.first_step,
                'last_step': self.last_step, 't_start': self.t_start, 't_end': self.t_end,
                'foreign_mode_steps': self.foreign, 'missed_boundaries': self.missed}
