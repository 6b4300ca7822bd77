"""Stepping the simulated school on a fixed tick (no rclpy): the part of fish_sim that every output
mode shares. Outputs (``outputs.py``: centroid; ``image_output.py``: the camera's view) only read the
state it exposes.

The school is one of ``schools.py``'s: the paper's centroid model (``fish_core.school.SchoolModel``,
section 4.1, one shared definition) or the individual-based school (``fish_core.ibm_fast``). One
tick = ``1/rate`` seconds of sim time; the virtual group's position is the latest virtual/centroid
if it is at most ``virtual_timeout`` seconds old (sim time), else absent (the school never reacts,
as in no_stimulus, where the display publishes nothing).
"""

from __future__ import annotations

import math

import numpy as np

from fish_core import validate
from fish_core.ibm import IBMParams
from fish_core.params import ParameterError, SchoolParams, check_positive, check_real
from fish_core.timing import boundary_index

from .schools import make_school


class VirtualInput:
    """Latest virtual-group position with its receipt time; stale or missing -> None."""

    def __init__(self, timeout):
        self.timeout = check_real('virtual_timeout (s)', timeout, 0.0)
        self.xy = None
        self.t = -math.inf

    def update(self, x, y, t):
        """A new position received at time t; returns None, or why it was not used (validate.Invalid:
        NaN, inf or far outside the viewport; the display publishes nothing while no fish are shown)."""
        bad = validate.point_problem(x, y, 'virtual/centroid')
        if bad is not None:
            return bad
        self.xy = (float(x), float(y))
        self.t = t
        return None

    def get(self, t):
        if self.xy is None or t - self.t > self.timeout:
            return None
        return self.xy


class SimCore:
    """School model + fixed-step sim clock. ``tick(virtual_xy)`` advances 1/rate s and returns the
    new sim time (seconds); tick k is at time k / rate (k = 1, 2, ...; time 0 is the start state).
    ``school_model`` 'centroid' (params, x0) or 'ibm' (``ibm``: its parameters; default IBMParams
    with the params' p); ``model`` is the school (``schools.py``'s interface)."""

    def __init__(self, params: SchoolParams, rate=10.0, seed=0, x0=(0.5, 0.5), school_model='centroid',
                 ibm: IBMParams | None = None):
        self.rate = check_positive('rate (Hz)', rate)
        self.dt = 1.0 / self.rate
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ParameterError(f'seed must be an integer >= 0, got {seed!r}')
        for name, v in (('initial_x', x0[0]), ('initial_y', x0[1])):
            check_real(name, v, 0.0, 1.0)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.model = make_school(school_model, params, self.rng, x0, ibm, self.seed)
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

    # -- coming back after a restart ----------------------------------------------------------------
    def state(self):
        """Everything the school's future depends on (JSON-able): the tick count (sim time) and the
        school's own state (centroid model: position, target, segment and the random generator's
        exact state; individual-based school: every fish and its uniform source)."""
        return {'seed': self.seed, 'rate': self.rate, 'ticks': self.ticks, **self.model.state()}

    def restore(self, state):
        """Continue from ``state()`` of a previous incarnation: the same school, the same draws to
        come, sim time going on from where it was. ParameterError if it is another sim's state."""
        if state.get('seed') != self.seed or state.get('rate') != self.rate:
            raise ParameterError(f"the saved sim state has seed {state.get('seed')} "
                                 f"at {state.get('rate')} Hz, "
                                 f'this sim seed {self.seed} at {self.rate:g} Hz')
        saved = state.get('school_model', 'centroid')
        if saved != self.model.school_model:
            raise ParameterError(f'the saved sim state is of the {saved} school, this sim runs '
                                 f'school_model {self.model.school_model}')
        self.ticks = int(state['ticks'])
        self.model.restore(state)


class TickMotion:
    """The virtual group during one tick of strict lockstep: called with s, its exact position s
    seconds into the tick (what the centroid model reads); ``law`` (the display's LagMotion, absolute
    times) and ``t_start`` (the tick's start) for the individual-based school, which evaluates the
    law at each kick itself."""

    __slots__ = ('law', 't_start')

    def __init__(self, law, t_start):
        self.law = law
        self.t_start = t_start

    def __call__(self, s):
        return self.law.position_at(self.t_start + s)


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


class StrictLockstep:
    """Strict lockstep: sim time moves only when everything in the loop has answered, never by the
    wall clock, so the graph runs as fast as its slowest process and the same seed gives the same run.

    The handshake, per step boundary b (t = k * step_period on the sim clock, the first at
    ``step_period``: the start state is the first step's observation, as in the offline trainer):

    1. the sim publishes /clock = b and its output for b (school/centroid, or the camera frame);
    2. the agent steps on it (agent/step, or lockstep/done from 'agent' when it cannot step);
    3. the display answers that step with virtual/motion stamped b: the virtual group's lag law from b;
    4. every extra participant (``participants``, e.g. 'protocol') answers lockstep/done stamped b;
    5. only then the sim advances the school tick by tick to the next boundary, each tick seeing the
       virtual group's exact position from the law of step 3 (or none if it is hidden), and publishes
       the ticks in between without waiting.

    Before the first boundary it waits for the display's first virtual/motion (any stamp) and for
    every participant's lockstep/done stamped 0 (ready). ``next_ticks()`` returns the ticks to
    publish now ([] while an answer is missing); before each tick that advances the school the node
    asks ``tick_motion()`` for the virtual position the school sees during it.
    """

    def __init__(self, core: SimCore, step_period: float, participants=()):
        self.core = core
        self.period = check_positive('lockstep_step_period (s)', step_period)
        ticks = core.rate * self.period
        self.ticks_per_step = int(round(ticks))
        if self.ticks_per_step < 1 or abs(ticks - self.ticks_per_step) > 1e-9:
            raise ParameterError(f'strict lockstep needs a whole number of ticks per step: rate '
                                 f'{core.rate:g} Hz x step period {self.period:g} s = {ticks:g}')
        self.participants = tuple(participants)
        self.motions: dict[float, object] = {}       # stamp -> LagMotion (the display's answers)
        self.done: dict[str, set] = {p: set() for p in self.participants}
        self.boundary = None        # the boundary (sim s) whose answers are awaited; None: not started
        self.law = None             # the motion law in force since the boundary
        self.steps = 0              # boundaries passed
        self.resume_ticks = None    # set by resume(): the first boundary is where a previous run stopped

    # -- inputs ------------------------------------------------------------------------------------
    def on_motion(self, motion) -> validate.Invalid | None:
        """The display's answer; returns why it was not used (a law that cannot be evaluated, or an
        answer to a boundary not published yet), else None."""
        bad = validate.motion_problem(motion)
        if bad is None and self.boundary is not None and motion.t0 > self.boundary + 1e-6:
            bad = validate.Invalid('future', f'virtual/motion stamped {motion.t0:.9g} s answers a boundary '
                                             f'not published yet (the clock holds at {self.boundary:.9g} s)')
        if bad is not None:
            return bad
        self.motions[round(motion.t0, 9)] = motion
        return None

    def on_done(self, participant: str, stamp: float) -> validate.Invalid | None:
        """A participant's lockstep/done; returns why it was not used (an unknown participant, a
        stamp that is no boundary published so far), else None."""
        if participant == 'agent' and participant not in self.done:
            return None         # the agent's "no step at this boundary" is the display's to answer
        if participant not in self.done:
            known = ', '.join(self.participants) or 'none configured'
            return validate.Invalid('participant', f'lockstep/done from unknown participant {participant!r} '
                                                   f'(lockstep_participants: {known})')
        if self.boundary is not None:
            limit = self.boundary
        elif self.resume_ticks is not None:
            # a restarted sim gets the answers its predecessor had for the boundary it stopped at from
            # the topic's history, maybe before it publishes that boundary again: they count (the
            # agent does not step twice on a boundary, so no participant would answer it again)
            limit = self.resume_ticks / self.core.rate
        else:
            limit = 0.0
        if not math.isfinite(stamp) or stamp < 0.0 or stamp > limit + 1e-6:
            return validate.Invalid('stamp', f'lockstep/done from {participant} stamped {stamp:.9g} s, not a '
                                             f'boundary published so far (the clock holds at {limit:.9g} s)')
        self.done[participant].add(round(stamp, 9))
        return None

    # -- what is missing -----------------------------------------------------------------------------
    def resume(self, ticks: int) -> None:
        """A restarted sim: start at the boundary of tick ``ticks`` (restored school state) instead of
        the first one, and wait there for the answers as for any boundary (the display's and the
        participants' answers to it may already be waiting in their topics' history)."""
        if ticks % self.ticks_per_step:
            raise ParameterError(f'saved sim state at tick {ticks} is not on a step boundary')
        self.resume_ticks = int(ticks)

    def waiting_for(self) -> list[str]:
        """The answers still missing for the current boundary (empty: the clock may move)."""
        missing = []
        if self.boundary is None and self.resume_ticks is not None:
            return missing              # a resumed sim publishes its boundary again straight away
        if self.boundary is None:
            if not self.motions:
                missing.append('virtual/motion (is virtual_fish_display running with strict_lockstep?)')
            missing += [f'lockstep/done from {p} (ready)' for p in self.participants
                        if 0.0 not in self.done[p]]
            return missing
        key = round(self.boundary, 9)
        if key not in self.motions:
            missing.append(f'virtual/motion stamped {self.boundary:g} s (the agent\'s step and the '
                           'display\'s answer)')
        missing += [f'lockstep/done from {p} stamped {self.boundary:g} s' for p in self.participants
                    if key not in self.done[p]]
        return missing

    def next_ticks(self) -> list[tuple[float, bool]]:
        """(tick time, advance the school first?) to publish now: the first boundary at start (the
        initial state, no advance), then each tick up to the next boundary; [] while waiting."""
        if self.waiting_for():
            return []
        core = self.core
        if self.boundary is None:
            # the start state is observed at the first boundary (or a restarted sim publishes again
            # the boundary it stopped at, from the state it saved there)
            core.ticks = self.ticks_per_step if self.resume_ticks is None else self.resume_ticks
            self.boundary = core.time
            return [(self.boundary, False)]
        key = round(self.boundary, 9)
        self.law = self.motions.pop(key)
        # every answer held is to this boundary or an older one (on_done takes none newer): spent.
        # A restarted recorder answers the agent's whole step history again, which stayed here for good
        for p in self.participants:
            self.done[p].clear()
        for stale in [k for k in self.motions if k < key]:
            del self.motions[stale]
        first = core.ticks + 1
        last = core.ticks + self.ticks_per_step
        self.boundary = last / core.rate
        self.steps += 1
        return [(k / core.rate, True) for k in range(first, last + 1)]

    def tick_motion(self):
        """What the school sees during the next tick (from the core's current time): a TickMotion
        (s -> (x, y), the virtual group's exact position s seconds into the tick), or None when it is
        hidden."""
        law = self.law
        if law is None or not law.visible:
            return None
        return TickMotion(law, self.core.time)


class StepTimeline:
    """Where strict lockstep's wall time goes in the sim, per step (``FISHRIG_SIM_TIMELINE=FILE``;
    bench/bench_strict.py prints it): ``answers`` from the boundary's output out to its last answer
    in (the tracker, agent, display and participants: everything downstream), ``frame_wait`` from a
    tick's /clock out to the display's frame of that tick in (image mode; its deserialization
    included; with the ``/clock`` sent a tick ahead it overlaps the tick before's ``output``), ``output``
    the sim's own rendering and publishing of the ticks. Seconds of wall, summed; ``summary()`` gives
    ms per step."""

    def __init__(self):
        self.sums = {'answers': 0.0, 'frame_wait': 0.0, 'output': 0.0}
        self.steps = 0
        self.ticks = 0

    def add(self, part: str, seconds: float) -> None:
        self.sums[part] += seconds

    def summary(self) -> dict:
        n = max(1, self.steps)
        return {'steps': self.steps, 'ticks': self.ticks,
                **{f'{k}_ms_per_step': v * 1e3 / n for k, v in self.sums.items()}}
