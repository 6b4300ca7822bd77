"""The engine that runs a protocol's plan on a graph (as Stytra's ``ProtocolRunner``), through a small
blocking task API over ROS (as nav2_simple_commander's ``BasicNavigator``): the runner never touches
rclpy, so it is tested with a fake driver in milliseconds.

What the runner needs from the graph (``protocol_driver.RosDriver`` implements it)::

    driver.steps_seen, driver.last_step, driver.last_step_wall   # agent/step bookkeeping
    driver.clock_running() -> bool          # this process follows the graph's (sim) clock
    driver.routing                          # a PhaseRouting the driver feeds every message to
    driver.send_mode(mode, direction, switch_every, timeout) -> future | None   (never resent)
    driver.forget(future)                   # an answer that never came
    driver.spin(seconds)                    # process messages for that long
    driver.publish_status(dict)             # protocol/status for the console

A mode switch is sent without waiting for its answer: the phase's first agent/step in the new mode
(episode_step 0) is the proof it was applied. Under load Fast DDS can deliver a service response
seconds late or drop it (ros2/ros2#1253), and a mode request is not idempotent (each one restarts the
phase), so it is never resent; the answer is only checked for a refusal, and one that never comes is
counted (``mode_answers_missing``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from fish_core.timing import stamp_to_seconds

from .cli import RunFailure
from .phase_tracker import IGNORED, LAST, PhaseTracker


class ProtocolError(RunFailure):
    """A failure of the run (a node died, the graph stalled, the agent refused); one line for the user."""


class PhaseRouting:
    """Routes the loop's messages into the running phase's bag: from the phase's first step to its
    last, every loop topic goes into the bag; agent/step messages are judged by the phase tracker."""

    def __init__(self):
        self.tracker: PhaseTracker | None = None
        self.phase_bag = None           # the bag of the running phase (None: not recorded)
        self.bag = None                 # the bag being written right now (between first and last step)
        self.on_phase_step: Callable | None = None

    def begin(self, tracker, bag, on_phase_step=None):
        self.tracker, self.phase_bag, self.bag, self.on_phase_step = tracker, bag, None, on_phase_step

    def end(self):
        self.tracker = self.phase_bag = self.bag = self.on_phase_step = None

    def on_step(self, msg, data, stamp_ns: int) -> str:
        """One agent/step (deserialised ``msg`` and its raw CDR ``data``), stamped ``stamp_ns``;
        returns the phase tracker's verdict (IGNORED without a running phase)."""
        tracker = self.tracker
        if tracker is None:
            return IGNORED
        verdict = tracker.on_step(int(msg.step), int(msg.episode_step), msg.mode,
                                  stamp_to_seconds(msg.header.stamp))
        if verdict == IGNORED:
            return verdict
        if tracker.count == 1 and self.phase_bag is not None:
            self.bag = self.phase_bag
            self.bag.start(stamp_ns)
        if self.bag is not None:
            self.bag.write_step(data, stamp_ns)
        if self.on_phase_step is not None:
            self.on_phase_step(msg)
        if verdict == LAST:
            self.bag = None             # nothing after the phase's last step goes into its bag
        return verdict

    def on_other(self, topic: str, data, stamp_ns: int) -> None:
        if self.bag is not None:
            self.bag.write(topic, stamp_ns, data)

    def on_event(self, ev: dict) -> None:
        """A supervision event (a process died or came back) goes into the running phase's bag."""
        bag = self.bag or self.phase_bag
        if bag is not None:
            bag.write_event(ev)



class ProtocolRunner:
    """Runs ``plan`` (a list of protocol_plan.PlannedPhase) on ``driver``.

    ``dead()`` lists reports of graph processes that died (a non-empty list ends the run);
    ``make_bag(phase)`` returns the phase's bag writer (or None when it is not recorded);
    ``progress(phase)`` returns a progress bar with update()/close() (or None)."""

    def __init__(self, plan, driver, dead, make_bag, *, step_period=1.0, stall_timeout=30.0,
                 answer_timeout=15.0, startup_timeout=60.0, progress=None, log=print,
                 clock=time.monotonic, status_period=0.5, context=None, events=None, resuming=False):
        self.plan = list(plan)
        self.driver = driver
        self.dead = dead
        self.make_bag = make_bag
        self.step_period = step_period
        self.stall_timeout = stall_timeout
        self.answer_timeout = answer_timeout
        self.startup_timeout = startup_timeout
        self.progress = progress
        self.log = log
        self.clock = clock
        self.status_period = status_period
        self.context = dict(context or {})
        self.records: list[dict] = []
        self.events_source = events if events is not None else []   # the graph's supervision events (a list)
        self._events_seen = 0
        self.events: list[dict] = []
        self.gaps: list[dict] = []       # every outage of a graph process: phase, cause, steps lost
        self._open_gaps: dict[str, dict] = {}
        self.resuming = resuming
        self.open_bags: list = []
        self.mode_answers_missing = 0
        self._agent_restarts = 0        # restarts of q_agent seen on the supervision events
        self._t0 = None
        self._last_status = -1e9
        self._phase_index = 0
        self._tracker = None

    # -- helpers -----------------------------------------------------------------------------------
    def _check_health(self):
        dead = self.dead()
        self._poll_events()
        if dead:
            raise ProtocolError(dead[0])
        bag = self.driver.routing.phase_bag
        if bag is not None and getattr(bag, 'error', None) is not None:
            raise ProtocolError(f'recording {bag.path} failed: {bag.error} (disk full?); the run stops, the '
                                'bags written so far are kept')

    def _poll_events(self):
        """Supervision events since the last look: into the events list, the running bag and the gaps."""
        new = self.events_source[self._events_seen:]
        self._events_seen += len(new)
        tr = self._tracker
        phase = self.plan[self._phase_index].name if self._phase_index < len(self.plan) else None
        for ev in new:
            ev = {**ev, 'phase': phase}
            self.events.append(ev)
            self.driver.routing.on_event(ev)
            if ev['kind'] == 'died':
                self._open_gaps[ev['process']] = {
                    'phase': phase, 'process': ev['process'],
                    'cause': f"{ev['process']} {ev.get('exit', 'died')}",
                    't_died': ev['t_wall'], 't_died_mono': self.clock(),
                    'missed_before': tr.missed if tr is not None else 0,
                    'restarted_after_s': None, 'steps_lost': None}
            elif ev['kind'] == 'restarted' and ev['process'] in self._open_gaps:
                gap = self._open_gaps[ev['process']]
                gap['restarted_after_s'] = round(ev['t_wall'] - gap['t_died'], 2)
            if ev['kind'] == 'restarted' and ev['process'] == 'q_agent':
                self._agent_restarts += 1

    def _close_gaps(self, phase_done=False):
        """A gap is over at the first step after its process came back (or at the end of its phase):
        the boundaries the phase tracker counted as missed meanwhile are its steps lost."""
        tr = self._tracker
        for name, gap in list(self._open_gaps.items()):
            if gap['restarted_after_s'] is None and not phase_done:
                continue
            gap['steps_lost'] = (tr.missed if tr is not None else 0) - gap.pop('missed_before')
            gap.pop('t_died_mono', None)
            self.gaps.append(gap)
            self.log(f"protocol: gap in phase {gap['phase']}: {gap['cause']}, back after "
                     f"{gap['restarted_after_s']} s, {gap['steps_lost']} step(s) lost")
            del self._open_gaps[name]

    def _status(self, state='running', force=False):
        now = self.clock()
        if not force and now - self._last_status < self.status_period:
            return
        self._last_status = now
        tr = self._tracker
        phase = self.plan[self._phase_index] if self._phase_index < len(self.plan) else None
        done_before = sum(p.steps for p in self.plan[:self._phase_index])
        total = sum(p.steps for p in self.plan)
        done = done_before + (tr.count if tr is not None else 0)
        elapsed = now - self._t0 if self._t0 is not None else 0.0
        rate = done / elapsed if elapsed > 0 and done else None
        self.driver.publish_status({
            **self.context, 'state': state, 'phase': phase.name if phase else None,
            'mode': phase.mode if phase else None, 'index': self._phase_index, 'phases': len(self.plan),
            'step': tr.count if tr is not None else 0, 'steps': phase.steps if phase else 0,
            'steps_done': done, 'steps_total': total, 'elapsed_s': round(elapsed, 1),
            'eta_s': round((total - done) / rate, 1) if rate else None,
            'plan': [p.name for p in self.plan]})

    # -- the run -----------------------------------------------------------------------------------
    def wait_for_graph(self):
        """Until the agent steps (in no_stimulus before the first phase) and this process follows
        the graph's clock: bags are stamped in sim time."""
        d = self.driver
        deadline = self.clock() + self.startup_timeout
        if getattr(d, 'strict', False):
            # the clock starts only once the first phase's mode is in (run_phase); a resumed run's sim
            # publishes again the boundary it saved, and the answer must be for that one
            while self.resuming and not d.clock_running():
                self._check_health()
                if self.clock() > deadline:
                    raise ProtocolError('the resumed sim published no clock within '
                                        f'{self.startup_timeout:g} s')
                d.spin(0.05)
            return
        while d.steps_seen < 2 or not d.clock_running():
            self._check_health()
            if self.clock() > deadline:
                what = 'agent/step' if d.steps_seen < 2 else "the clock (the protocol's sim clock)"
                raise ProtocolError(f'no {what} within {self.startup_timeout:g} s of starting the graph')
            d.spin(0.05)

    def run_phase(self, phase) -> dict:
        d = self.driver
        bag = self.make_bag(phase) if phase.recorded else None
        if bag is not None:
            self.open_bags.append(bag)
        tracker = PhaseTracker(phase.name, phase.mode, phase.steps, d.last_step, self.step_period)
        self._tracker = tracker
        bar = self.progress(phase) if self.progress else None
        d.routing.begin(tracker, bag, (lambda m, b=bar: b.update(1)) if bar is not None else None)
        t0 = self.clock()
        answer = d.send_mode(phase.mode, phase.direction, phase.switch_every, self.answer_timeout)
        if getattr(d, 'strict', False):
            answer = self._strict_switch(phase, answer)
        t_sent = d.last_step_wall = self.clock()
        restarts_seen = self._agent_restarts
        try:
            while not tracker.done:
                self._check_health()
                if not tracker.started and self._agent_restarts > restarts_seen:
                    restarts_seen = self._agent_restarts
                    answer, t_sent = self._send_again(phase, answer)
                answer = self._check_phase(phase, tracker, answer, t_sent)
                self._status()
                d.spin(0.05)
                if self._open_gaps and d.last_step_wall is not None and any(
                        g['restarted_after_s'] is not None and d.last_step_wall > g['t_died_mono']
                        for g in self._open_gaps.values()):
                    self._close_gaps()
        finally:
            d.routing.end()
            if bar is not None:
                bar.close()
        return self._phase_done(phase, tracker, bag, answer, t0)

    def _send_again(self, phase, answer):
        """The agent came back before the phase began: its request may have died with it (a request in
        flight, or taken and not saved); before the phase's first step a second request changes nothing
        else, so it is sent again. -> (the new answer, when it was sent)."""
        d = self.driver
        self.log(f'protocol: q_agent restarted before phase {phase.name} began: mode '
                 f'{phase.mode!r} sent again')
        if answer is not None:
            d.forget(answer)
        answer = d.send_mode(phase.mode, phase.direction, phase.switch_every, self.answer_timeout)
        return answer, self.clock()

    def _check_phase(self, phase, tracker, answer, t_sent):
        """ProtocolError when the agent refused the mode, never answered nor stepped in it, steps in
        another mode for too long, or stopped stepping; returns the answer still awaited (or None)."""
        if answer is not None and answer.done():
            res, answer = answer.result(), None
            if not res.success:
                raise ProtocolError(f'q_agent refused mode {phase.mode!r}: {res.message}')
        if not tracker.started and answer is not None and self.clock() - t_sent > self.answer_timeout:
            raise ProtocolError(f'phase {phase.name}: set_mode {phase.mode!r} got no answer and no '
                                f'step in that mode within {self.answer_timeout:g} s')
        if not tracker.started and self.clock() - t_sent > self.stall_timeout:
            # steps keep coming, none in the phase's mode: without this the run would wait for ever
            raise ProtocolError(f'phase {phase.name}: no step in mode {phase.mode!r} within '
                                f'{self.stall_timeout:g} s of the switch (the agent steps in mode '
                                f'{tracker.last_mode!r})')
        if self.clock() - self.driver.last_step_wall > self.stall_timeout:
            raise ProtocolError(f'phase {phase.name}: no agent/step for {self.stall_timeout:g} s '
                                f'({tracker.count}/{phase.steps} steps done)')
        return answer

    def _phase_done(self, phase, tracker, bag, answer, t0):
        """The phase's record (steps, timings, gaps; its bag closed with it in the metadata)."""
        if answer is not None:          # applied (its steps are in), the answer never came
            self.driver.forget(answer)
            self.mode_answers_missing += 1
        wall = self.clock() - t0
        rec = tracker.record()
        self._poll_events()
        self._close_gaps(phase_done=True)
        rec.update(wall_s=round(wall, 2), steps_per_wall_s=round(tracker.count / wall, 1) if wall else None,
                   recorded=phase.recorded, switch_every=phase.switch_every,
                   gaps=[g for g in self.gaps if g['phase'] == phase.name])
        if bag is not None:
            rec['messages'] = bag.close({'phase_record': rec})
            rec['bag'] = str(bag.path)
            self.open_bags.remove(bag)
        if tracker.foreign:
            raise ProtocolError(f'phase {phase.name}: {tracker.foreign} steps in another mode (someone '
                                'else switched the agent?)')
        return rec

    def _strict_switch(self, phase, answer):
        """Strict lockstep: the clock is held at the previous phase's last boundary (the driver keeps
        its lockstep/done back), so wait for the agent's answer, resending the request if it was lost:
        no step can happen in between, so a second request changes nothing. Then release the clock."""
        d = self.driver
        sent = self.clock()
        deadline = sent + self.answer_timeout
        while not answer.done():
            self._check_health()
            if self.clock() > deadline:
                raise ProtocolError(f'phase {phase.name}: set_mode {phase.mode!r} got no answer within '
                                    f'{self.answer_timeout:g} s')
            if self.clock() - sent > 3.0:
                d.forget(answer)
                self.mode_answers_missing += 1
                answer = d.send_mode(phase.mode, phase.direction, phase.switch_every, self.answer_timeout)
                sent = self.clock()
            d.spin(0.01)
        res = answer.result()
        if not res.success:
            raise ProtocolError(f'q_agent refused mode {phase.mode!r}: {res.message}')
        d.release_boundary()
        return None

    def run(self, on_phase_done: Callable | None = None) -> list[dict]:
        self._t0 = self.clock()
        self.wait_for_graph()
        self.log(f'protocol: graph running (agent at step {self.driver.last_step})')
        for i, phase in enumerate(self.plan):
            self._phase_index = i
            self._tracker = None
            self._status(force=True)
            rec = self.run_phase(phase)
            self.records.append(rec)
            if on_phase_done is not None:
                on_phase_done(rec)
        self._phase_index = len(self.plan)
        self._tracker = None
        self._status('done', force=True)
        return self.records

    def close_open_bags(self):
        """After a failure or Ctrl-C: close the running phase's bag (readable, marked interrupted)."""
        for bag in self.open_bags:
            try:
                bag.close({'interrupted': True})
            except Exception as err:   # a bag that cannot close must not hide the run's own error
                print(f'protocol: could not close {bag.path}: {err}', file=sys.stderr)
        self.open_bags = []
