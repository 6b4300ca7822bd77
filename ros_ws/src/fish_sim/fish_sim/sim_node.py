"""fish_sim node: the paper's simulated school (section 4.1) in place of camera + tracker.

Thin ROS wiring of ``core`` (school stepping, clock pacing) and ``outputs`` (what is published per
tick); see README.md. With publish_clock:=true this node IS the graph's clock: it advances sim time
by 1/rate per tick at rate x speedup ticks per wall second and publishes /clock before each tick's
outputs, so every node started with use_sim_time:=true runs speedup x faster than real time.
"""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import os
import sys
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from fish_core import topics, validate
from fish_core.ibm import IBMParams
from fish_core.params import ParameterError, SchoolParams
from fish_core.qos import OUTPUT_DEPTH
from fish_core.timing import fill_stamp, stamp_to_seconds
from fish_node import InputGuard, Param, StartupError, declare_table, run
from fish_node.killpoint import kill_point

from .core import SimCore, StepGate, StepTimeline, StrictLockstep, TickPacer, VirtualInput
from .outputs import OUTPUTS, create_output
from .schools import SCHOOL_MODELS

PARAMETERS = (
    Param('output', 'centroid', 'what the sim publishes per tick', choices=tuple(OUTPUTS)),
    Param('school_model', 'centroid', "the simulated school: 'centroid' (the paper's centroid model) or "
          "'ibm' (individual fish, the burst-and-coast model of fish_core.ibm)", choices=SCHOOL_MODELS),
    Param('n_fish', 5, "number of real fish: the ibm school's, or the ones output:=image draws around the "
          "centroid model's centroid", lo=1, hi=8),
    Param('k_neighbours', 2, 'ibm: the neighbours (real or virtual) each fish reacts to, the top k by '
          'influence', choices=(1, 2)),
    Param('rate', 10.0, 'ticks per sim second = camera frame rate', 'Hz', lo=0.1, hi=1000.0),
    Param('publish_clock', False, 'publish /clock (this node is the clock)'),
    Param('speedup', 1.0, 'sim seconds per wall second when publish_clock', lo=0.01, hi=10000.0),
    Param('seed', 0, 'random seed of the school model (-1: from OS entropy)', lo=-1),
    Param('virtual_timeout', 0.5, 'a virtual/centroid older than this counts as absent: no virtual '
          'fish, the school never reacts', 's (sim)', lo=0.0, hi=1e6),
    Param('lockstep', False, 'with publish_clock: after each step boundary hold sim time until the '
          'agent/step for it arrives (a slow agent slows the graph instead of missing steps)'),
    Param('lockstep_step_period', 1.0, "the agent's step_period that lockstep waits on", 's (sim)',
          lo=1e-3, hi=1e4),
    Param('lockstep_timeout', 0.5, 'longest wait for one step; after 3 timeouts in a row lockstep '
          'pauses until a step arrives', 's (wall)', lo=1e-3, hi=60.0),
    Param('lockstep_slack', 0.2, 'sim time the clock may run past a boundary before it holds for the '
          'step (keep below the agent stale_timeout)', 's (sim)', lo=0.0, hi=1e4),
    Param('strict_lockstep', False, 'with publish_clock: no wall-clock pacing at all; sim time moves to the '
          'next step boundary only when the display has answered the agent\'s step (virtual/motion) and '
          'every lockstep_participants has (lockstep/done): as fast as the slowest process, and '
          'deterministic for a seed'),
    Param('lockstep_participants', '', 'strict lockstep: comma-separated extra participants whose '
          "lockstep/done each boundary waits for (e.g. 'protocol')"),
    Param('state_file', '', "where the sim saves its state (school, random generator, sim time) every step "
          "boundary, and resumes from when it restarts ('' = none): a respawned sim goes on where it was"),
    Param('publish_truth', False, 'also publish sim/school_truth'),
    Param('initial_x', 0.5, 'school start x', 'viewport', lo=0.0, hi=1.0),
    Param('initial_y', 0.5, 'school start y', 'viewport', lo=0.0, hi=1.0),
    # paper Table 2 (Table 1 of the simulation study)
    Param('dt_max', 3.0, 'Delta t_max, max segment duration', 's', lo=1e-3, hi=1e4),
    Param('theta', 0.3, 'theta, max reaction distance', 'viewport widths', lo=1e-6, hi=10.0),
    Param('p_ignore', 0.6, 'p, probability of ignoring close virtual fish', lo=0.0, hi=1.0),
    Param('dx_max', 0.2, 'delta x_max, max random x displacement', 'viewport widths', lo=1e-6, hi=1.0),
    Param('dy_max', 0.2, 'delta y_max, max random y displacement', 'viewport heights', lo=1e-6, hi=1.0),
    Param('inv_tau_real', 1.0, '1/tau_real, school lag inverse time constant', '1/s', lo=1e-3, hi=1e3),
)


def _make_core(d, seed):
    """The SimCore of the parameters ``d``: its school the centroid model or the individual-based one."""
    params = SchoolParams(dt_max=d['dt_max'], theta=d['theta'], p_ignore=d['p_ignore'],
                          dx_max=d['dx_max'], dy_max=d['dy_max'], inv_tau_real=d['inv_tau_real'])
    ibm = None
    if d['school_model'] == 'ibm':
        ibm = IBMParams(n_fish=d['n_fish'], k_neighbours=d['k_neighbours'], p_ignore=d['p_ignore'])
    return SimCore(params, d['rate'], seed, (d['initial_x'], d['initial_y']), d['school_model'], ibm)


class SimNode(Node):
    def __init__(self):
        super().__init__('fish_sim')
        d = declare_table(self, PARAMETERS)
        self.cfg = d
        if d['publish_clock'] and self.get_parameter('use_sim_time').value:
            # the clock's owner never listens to the /clock it makes (its timers run on steady time,
            # its stamps on the model's time): one subscriber less for every tick it publishes
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        seed = d['seed']
        if seed < 0:
            import secrets
            seed = secrets.randbelow(2 ** 31)
        try:
            self.core = _make_core(d, seed)
            self.virtual = VirtualInput(d['virtual_timeout'])
        except ParameterError as err:
            raise StartupError(f'bad parameter {err}') from None

        self.state_file = d['state_file']
        self.resumed = self._load_state()
        self.guard = InputGuard(self.get_logger())     # throttled warnings about malformed input
        self.output = create_output(d['output'], self)
        self._truth_pub = None
        if d['publish_truth']:
            self._truth_pub = self.create_publisher(PointStamped, topics.SIM_SCHOOL_TRUTH, OUTPUT_DEPTH)
            self._truth = PointStamped()
            self._truth.header.frame_id = 'viewport'
        if d['strict_lockstep']:
            self._setup_strict(d)
        elif d['publish_clock']:
            self.create_subscription(PointStamped, topics.VIRTUAL_CENTROID, self._on_virtual, 10)
            self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, 10)
            self._clock_msg = ClockMsg()
            self.pacer = TickPacer(d['rate'], d['speedup'], time.monotonic())
            # the clock's own pacing timer runs on wall (steady) time, never on the sim time it makes
            self.timer = self.create_timer(1.0 / (d['rate'] * d['speedup']), self._on_wall_tick,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._last_behind_log = 0.0
            self.gate = None
            if d['lockstep']:
                from rclpy.qos import QoSProfile, ReliabilityPolicy

                from fish_msgs.msg import AgentStep
                try:
                    self.gate = StepGate(d['lockstep_step_period'], d['lockstep_timeout'],
                                         d['lockstep_slack'])
                except ParameterError as err:
                    raise StartupError(f'bad parameter {err}') from None
                self._gate_active = True
                self.create_subscription(AgentStep, topics.AGENT_STEP, self._on_step,
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        else:
            if d['lockstep']:
                raise StartupError('bad parameter lockstep: needs publish_clock:=true (only the node '
                                   'that owns the clock can hold it)')
            self.create_subscription(PointStamped, topics.VIRTUAL_CENTROID, self._on_virtual, 10)
            self._last = None
            self.timer = self.create_timer(1.0 / d['rate'], self._on_ros_tick)
        self.get_logger().info(
            f"fish_sim ready: output={d['output']} rate={d['rate']:g} Hz seed={seed} "
            + ('publish_clock strict lockstep' if d['strict_lockstep'] else
               f"publish_clock speedup={d['speedup']:g}{' lockstep' if d['lockstep'] else ''}"
               if d['publish_clock'] else
               f"clock=node (use_sim_time={self.get_parameter('use_sim_time').value})")
            + (f" school_model=ibm n_fish={d['n_fish']} k_neighbours={d['k_neighbours']}"
               f" p_ignore={d['p_ignore']:g}" if d['school_model'] == 'ibm' else
               f" p_ignore={d['p_ignore']:g} theta={d['theta']:g} dt_max={d['dt_max']:g}")
            + (f'; resumed at sim time {self.core.time:g} s from {self.state_file}' if self.resumed else ''))

    # --- state, for coming back after a restart ----------------------------------------------
    def _load_state(self):
        import json
        if not self.state_file or not os.path.exists(self.state_file):
            return None
        try:
            with open(self.state_file) as fh:
                state = json.load(fh)
            self.core.restore(state)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise StartupError(f'bad parameter state_file: {self.state_file} is unreadable or not a fish_sim '
                               f'state ({err}); file left untouched') from None
        except ParameterError as err:
            raise StartupError(f'bad parameter state_file: {self.state_file}: {err}; '
                               'file left untouched') from None
        return state

    def _save_state(self):
        if not self.state_file:
            return
        from fish_core.atomic import write_state
        if (err := write_state(self.state_file, self.core.state())):
            self.get_logger().error(f'sim state {err}', throttle_duration_sec=10.0)

    # --- strict lockstep ---------------------------------------------------------------------
    def _setup_strict(self, d):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from fish_core.virtual import LagMotion
        from fish_msgs.msg import LockstepDone, VirtualMotion

        if not d['publish_clock']:
            raise StartupError('bad parameter strict_lockstep: needs publish_clock:=true (only the node '
                               'that owns the clock can hold it)')
        participants = [p.strip() for p in d['lockstep_participants'].split(',') if p.strip()]
        try:
            self.strict = StrictLockstep(self.core, d['lockstep_step_period'], participants)
            if self.resumed is not None:
                self.strict.resume(self.core.ticks)
        except ParameterError as err:
            raise StartupError(f'bad parameter {err}') from None
        self._LagMotion = LagMotion
        self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, 10)
        self._clock_msg = ClockMsg()
        handshake = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(VirtualMotion, topics.VIRTUAL_MOTION, self._on_motion, handshake)
        if participants:
            self.create_subscription(LockstepDone, topics.LOCKSTEP_DONE, self._on_done, handshake)
        self._queue = []              # ticks of the current stretch still to publish: (t, advance)
        self._head_stamp = None       # the first queued tick once its /clock is out
        self._ahead = None            # (stamp, wall time) of the next tick's /clock sent ahead of it
        self._pipelined = bool(getattr(self.output, 'pipelined', False))
        self._head_since = 0.0
        self.output.on_ready = self._pump
        self._waiting_since = time.monotonic()
        self._last_wait_log = 0.0
        self._last_sent = None        # (clock msg) of the boundary tick last published, for resending
        self._resent = 0
        self._timeline_path = os.environ.get('FISHRIG_SIM_TIMELINE', '')
        self._timeline = StepTimeline() if self._timeline_path else None
        self.create_timer(0.25, self._on_strict_watchdog, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_motion(self, msg):
        bad = self.strict.on_motion(self._LagMotion(stamp_to_seconds(msg.header.stamp), msg.x0, msg.y0,
                                                    msg.x_target, msg.y_target, msg.inv_tau, msg.visible))
        if bad is not None:
            self.guard.reject(topics.VIRTUAL_MOTION, bad)
            return
        self._pump()

    def _on_done(self, msg):
        bad = self.strict.on_done(msg.participant, stamp_to_seconds(msg.header.stamp))
        if bad is not None:
            self.guard.reject(topics.LOCKSTEP_DONE, bad)
            return
        self._pump()

    def _pump(self):
        """Publish every tick the handshake allows now (a whole step's worth in one go; in image mode
        each camera frame waits for the display's frame of the same tick)."""
        while True:
            if not self._queue:
                answered = self.strict.boundary
                self._queue = self.strict.next_ticks()
                if not self._queue:
                    return
                if answered is not None:
                    kill_point('fish_sim', 'answered', answered)
                self._waiting_since = time.monotonic()
                if self._timeline is not None and answered is not None:
                    self._timeline.add('answers', self._waiting_since - self._last_sent)
            t, advance = self._queue[0]
            if self._head_stamp is None:
                if advance:
                    self.core.tick(self.strict.tick_motion())
                if len(self._queue) == 1:
                    # a boundary is saved before anyone can see it: a restarted sim never stands behind
                    # a boundary the others have answered already (their answers would be thrown away)
                    kill_point('fish_sim', 'saving', t)
                    self._save_state()
                    kill_point('fish_sim', 'saved', t)
                if self._ahead is not None:         # its /clock went out during the tick before
                    self._head_stamp, self._head_since = self._ahead
                    self._ahead = None
                else:
                    self._head_stamp = fill_stamp(Time(), t)
                    self._clock_msg.clock = self._head_stamp
                    self._clock_pub.publish(self._clock_msg)
                    self._head_since = time.monotonic()
            if not self.output.ready(t, time.monotonic() - self._head_since):
                return                  # woken again by the display's frame (or the watchdog)
            emit_start = time.monotonic()
            if self._pipelined and len(self._queue) > 2:
                self._clock_ahead(self._queue[1][0])
            self._emit(self._head_stamp)
            self._queue.pop(0)
            self._head_stamp = None
            self._last_sent = time.monotonic()
            if self._timeline is not None:
                self._time_tick(emit_start, not self._queue)
            if not self._queue:
                kill_point('fish_sim', 'published', t)

    def _clock_ahead(self, t_next):
        """Image mode: the next in-between tick's /clock goes out before this tick's camera frame is
        rendered, so the display draws its frame while the sim renders (two processes, two cores,
        instead of one after the other). The school still moves to it only after this frame is out,
        and a boundary tick never goes ahead: it is saved before its /clock (see the README)."""
        stamp = fill_stamp(Time(), t_next)
        self._clock_msg.clock = stamp
        self._clock_pub.publish(self._clock_msg)
        self._ahead = (stamp, time.monotonic())

    def _time_tick(self, emit_start, boundary):
        """FISHRIG_SIM_TIMELINE: the tick's wait for its display frame and its output's own time;
        the summary written every 20 steps (and at close)."""
        tl = self._timeline
        tl.add('frame_wait', emit_start - self._head_since)
        tl.add('output', self._last_sent - emit_start)
        tl.ticks += 1
        if boundary:
            tl.steps += 1
            if tl.steps % 20 == 0:
                self._write_timeline()

    def _write_timeline(self):
        import json
        summary = self._timeline.summary()
        summary['backgrounds_reused'] = getattr(self.output, 'backgrounds_reused', None)
        with open(self._timeline_path, 'w') as fh:
            json.dump(summary, fh)

    def _on_strict_watchdog(self):
        if self._head_stamp is not None:
            self._pump()                # an output frame waited too long: publish with what there is
        waiting = self.strict.waiting_for()
        if not waiting:
            return
        if self.strict.boundary is not None and self._last_sent is not None \
                and time.monotonic() - self._last_sent > 0.5:
            # nobody answered the boundary tick: its messages may have gone out before the agent (or
            # the tracker) was there to receive them. Send the very same messages again; a second
            # copy of a boundary changes nothing (the agent takes one step per boundary).
            self._clock_pub.publish(self._clock_msg)
            self.output.republish()
            self._last_sent = time.monotonic()
            self._resent += 1
        silent = time.monotonic() - self._waiting_since
        if silent > 5.0 and time.monotonic() - self._last_wait_log > 10.0:
            self._last_wait_log = time.monotonic()
            self.get_logger().warning(f'strict lockstep: sim time {self.core.time:g} s '
                                      f'held for {silent:.0f} s '
                                      f'(wall), waiting for ' + '; '.join(waiting))

    # --- callbacks ---------------------------------------------------------------------------
    def _now(self):
        if self.cfg['publish_clock']:
            return self.core.time
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_virtual(self, msg):
        bad = self.virtual.update(msg.point.x, msg.point.y, self._now())
        if bad is not None:
            self.guard.reject(topics.VIRTUAL_CENTROID, bad)

    def _emit(self, stamp):
        self.output.publish(stamp, self.core)
        if self._truth_pub is not None:
            # image output: the truth is the centroid of the real-fish pixels it drew (None: none visible)
            xy = self.output.truth if hasattr(self.output, 'truth') else self.core.model.position
            if xy is None:
                return
            m = self._truth
            m.header.stamp = stamp
            m.point.x, m.point.y = xy
            self._truth_pub.publish(m)

    def _on_step(self, msg):
        t = stamp_to_seconds(msg.header.stamp)
        # a step is stamped with a frame this sim published: one from the future would open the gate for good
        bad = validate.stamp_problem(t, self.core.time, topics.AGENT_STEP, future=self.gate.period)
        if bad is not None:
            self.guard.reject(topics.AGENT_STEP, bad)
            return
        self.gate.step_seen(t)

    def _on_wall_tick(self):
        core, gate = self.core, self.gate
        now = time.monotonic()
        if gate is not None and gate.blocked(now, core.time):
            self.pacer.hold(now)
            return
        due = self.pacer.due(now)
        for i in range(due):
            t_prev = core.time
            t = core.tick(self.virtual.get(t_prev))
            if core.ticks % max(1, int(round(core.rate))) == 0:
                self._save_state()      # once per sim second
            stamp = fill_stamp(Time(), t)
            self._clock_msg.clock = stamp
            self._clock_pub.publish(self._clock_msg)
            self._emit(stamp)
            if gate is not None:
                gate.frame_published(t)
                if gate.blocked(now, t):    # past the boundary's slack without its step: wait
                    self.pacer.done -= due - i - 1
                    self.pacer.hold(now)
                    break
        if gate is not None and gate.active != self._gate_active:
            self._gate_active = gate.active
            if gate.active:
                self.get_logger().info('lockstep: /agent/step is back; holding the clock for each step again')
            else:
                self.get_logger().warning(
                    f'lockstep: no /agent/step for {gate.give_up} boundaries in a row (is q_agent running?); '
                    'the clock runs free until a step arrives')
        if self.pacer.behind:
            now = time.monotonic()
            if now - self._last_behind_log > 10.0:
                self._last_behind_log = now
                self.get_logger().warning(
                    f'cannot keep up with speedup {self.cfg["speedup"]:g}: {self.pacer.behind} ticks '
                    'dropped so far (sim time runs slower than asked)')

    def _on_ros_tick(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        if self._last is not None and t > self._last:
            self.core.advance(min(t - self._last, 10.0), self.virtual.get(self._last))
        self._last = t
        self._emit(now.to_msg())

    def close(self):
        if getattr(self, '_timeline', None) is not None:
            self._write_timeline()
        self.output.close()


def main(args=None):
    return run(SimNode, 'fish_sim')


if __name__ == '__main__':
    sys.exit(main())
