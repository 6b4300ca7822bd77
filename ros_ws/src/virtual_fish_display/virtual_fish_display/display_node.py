"""virtual_fish_display node: /agent/action -> virtual-group motion (first-order lag) -> display.

Thin ROS wiring of ``group`` (motion) and ``renderer`` / ``window`` (pixels); see README.md.
"""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import json
import math
import os
import sys

from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Int8, String

from fish_core import topics, validate
from fish_core.atomic import write_state
from fish_core.calibration import CalibrationError, load_calibration
from fish_core.paths import default_calibration_path
from fish_core.qos import OUTPUT_DEPTH
from fish_core.timing import fill_stamp, stamp_to_seconds
from fish_core.virtual import LagMotion
from fish_msgs.msg import AgentStep
from fish_node import InputGuard, Param, StartupError, create_draining_subscription, declare_table, run
from fish_node.killpoint import kill_point
from fish_node.parameters import first_refusal
from fish_vision.markers import DICTIONARY, PATTERNS, marker_layout, render_pattern
from fish_vision.renderer import DEFAULT_OFFSETS, STIMULI, Renderer, RenderError, load_sprite
from fish_vision.sprite import default_sprite_path

from .group import LockstepMotion, VirtualGroup

OUTPUTS = ('window', 'headless', 'none')
CLOCK_RESTART = 5.0     # s: a step this far before the law's start means the sim clock started again
NO_STIMULUS = 'no_stimulus'
#: strict lockstep: an agent/step or lockstep/done stamped further ahead of the last /clock than this
#: (s) is refused; taken as the newest step it would make every real step look answered already
FUTURE_LIMIT = 100.0

PARAMETERS = (
    Param('output', 'window', 'window: full screen (pygame); headless: publish display/image; none: no '
          'pixels, virtual/centroid only', choices=OUTPUTS),
    Param('frame_rate', 30.0, 'frames per second on the ROS clock', 'Hz', lo=0.1, hi=1000.0),
    Param('monitor', 0, 'monitor index for output window', lo=0, hi=63),
    Param('fullscreen', True, 'output window: full screen (else a window)'),
    Param('inv_tau_virtual', 1.0, '1/tau_virtual, inverse time constant of the virtual group (rig Table 3: '
          '1, sim Table 1: 3)', '1/s', lo=1e-3, hi=1e3),
    Param('num_cells', 10, 'W, number of cells across the viewport', lo=2, hi=1000),
    Param('offsets', list(DEFAULT_OFFSETS), 'fish positions relative to the group centroid, flat '
          '[x0, y0, x1, y1, ...] (facing right)', 'viewport units'),
    Param('initial_x', 0.5, 'start position x', 'viewport', lo=0.0, hi=1.0),
    Param('initial_y', 0.5, 'start position y', 'viewport', lo=0.0, hi=1.0),
    Param('follow_school_y', False, 'target y follows every school/centroid (true) or is taken when the '
          'action arrives (false, paper)'),
    Param('stimulus', 'fish', 'what is drawn per fish', choices=STIMULI),
    Param('sprite', '', "PNG with alpha facing right ('' = the packaged tetra)"),
    Param('fish_length', 0.12, 'drawn fish length', 'viewport widths', lo=0.005, hi=1.0),
    Param('dot_radius', 0.015, 'dots stimulus radius', 'viewport widths', lo=0.001, hi=0.5),
    Param('stripe_period', 0.03, 'stripes stimulus bar period', 'viewport widths', lo=0.002, hi=1.0),
    Param('background_color', [220, 230, 240], 'uniform background, R G B', '0..255', lo=0, hi=255),
    Param('stimulus_color', [40, 40, 40], 'colour of silhouette/dots/stripes, R G B', '0..255', lo=0, hi=255),
    Param('calibration', '', "calibration file with e, f, g, h ('' = $FISHRIG_ROOT/config/calibration.yaml)"),
    Param('state_file', '', "where the display saves the virtual group's motion (position, target, stamp) "
          "whenever it changes, and resumes from when it restarts ('' = none)"),
    Param('strict_lockstep', False, "with fish_sim strict_lockstep: one frame per /clock tick, each "
          "agent/step applied at its own stamp (the commanded target point) and answered on virtual/motion"),
    # set at run time by the console (a background capture pauses the display; the automatic calibration
    # shows the markers); their changes are checked by _check_runtime and applied by _apply_runtime
    Param('paused', False, 'show the background only: no virtual fish drawn and no virtual/centroid, as in '
          'no_stimulus (the group keeps moving unseen)', read_only=False),
    Param('calibration_pattern', 'none', 'aruco: ArUco markers at known display pixels instead of the fish '
          '(layout on display/calibration_pattern), for the automatic calibration; not with output none',
          choices=PATTERNS, read_only=False),
)
RUNTIME = {p.name: p for p in PARAMETERS if not p.read_only}


class QuitRequested(Exception):
    """The user closed the window (Esc / q)."""


class DisplayNode(Node):
    def __init__(self):
        super().__init__('virtual_fish_display')
        p = declare_table(self, PARAMETERS)
        self.params = p

        try:
            self.group = VirtualGroup(p['inv_tau_virtual'], p['num_cells'], p['offsets'],
                                      (p['initial_x'], p['initial_y']))
        except ValueError as err:
            raise StartupError(f'bad parameter: {err}') from None
        self._fish_xy = None
        self.lockstep = None         # strict lockstep: the motion law of the last step (LockstepMotion)
        self.visible = True
        self._step_stamp = None      # sim/ROS time of the newest /agent/step: it decides visibility
        self.school_y = None
        self.output = p['output']
        self.renderer = None
        self.window = None
        self._image_pub = None
        if self.output != 'none':
            self._setup_rendering(p)

        self.guard = InputGuard(self.get_logger())     # throttled warnings about malformed input
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pattern_pub = self.create_publisher(String, topics.DISPLAY_CALIBRATION_PATTERN, latched)
        self._pattern = None         # the marker frame while calibration_pattern is aruco
        if p['calibration_pattern'] != 'none' and self.renderer is None:
            raise StartupError('bad parameter calibration_pattern: output none draws nothing, so no '
                               'calibration pattern can be shown')
        self._set_pattern(p['calibration_pattern'])
        self.add_on_set_parameters_callback(self._check_runtime)
        self.add_post_set_parameters_callback(self._apply_runtime)
        self._clock_t = None         # strict lockstep: the newest /clock (s)
        self._msg = PointStamped()
        self._msg.header.frame_id = 'viewport'
        self.pub = self.create_publisher(PointStamped, topics.VIRTUAL_CENTROID, OUTPUT_DEPTH)
        self.frames = 0
        if p['strict_lockstep']:
            self._setup_strict()
        else:
            self.create_subscription(Int8, topics.AGENT_ACTION, self._on_action, 10)
            self.create_subscription(PointStamped, topics.SCHOOL_CENTROID, self._on_school, 10)
            self.create_subscription(AgentStep, topics.AGENT_STEP, self._on_step, 10)
            self.timer = self.create_timer(1.0 / p['frame_rate'], self._on_frame)
        self.get_logger().info(
            f"virtual_fish_display ready: output={self.output} frame_rate={p['frame_rate']:g} Hz "
            f"inv_tau_virtual={p['inv_tau_virtual']:g} 1/s W={p['num_cells']} fish={len(self.group.offsets)} "
            f"stimulus={p['stimulus']} use_sim_time={self.get_parameter('use_sim_time').value}")

    def _setup_rendering(self, p):
        path = p['calibration'] or default_calibration_path()
        try:
            cal = load_calibration(path)
        except CalibrationError as err:
            raise StartupError(f'bad parameter calibration: {err}') from None
        try:
            sprite = None
            if p['stimulus'] in ('fish', 'silhouette'):
                sprite = load_sprite(p['sprite'] or default_sprite_path())
            self.renderer = Renderer(cal, p['stimulus'], sprite, p['background_color'], p['stimulus_color'],
                                     p['fish_length'], p['dot_radius'], p['stripe_period'])
        except RenderError as err:
            raise StartupError(f'bad parameter {err}') from None
        width, height = self.renderer.size
        if self.output == 'headless':
            self._image_pub = self.create_publisher(Image, topics.DISPLAY_IMAGE, qos_profile_sensor_data)
            self._img = Image()
            self._img.header.frame_id = 'display'
            self._img.height, self._img.width = height, width
            self._img.encoding = 'bgr8'
            self._img.step = 3 * width
        else:
            from .window import Window, WindowError
            try:
                self.window = Window((width, height), p['monitor'], p['fullscreen'])
            except WindowError as err:
                raise StartupError(str(err)) from None
            except Exception as err:  # SDL without a display raises its own error types
                raise StartupError(f'output window: cannot open a window ({err}); use output:=headless '
                                   'or set SDL_VIDEODRIVER') from None
            if self.window.desktop_size != (width, height):
                self.get_logger().warning(
                    f'monitor {p["monitor"]} is {self.window.desktop_size[0]}x{self.window.desktop_size[1]}, '
                    f'the calibration expects {width}x{height}; frames are drawn at the calibration size')

    # --- runtime parameters (the console): paused, calibration_pattern --------------------------
    def _check_runtime(self, params):
        """Refuse (with a warning naming the parameter, never a traceback) a change that cannot be
        applied; nothing is changed then."""
        refused = first_refusal(RUNTIME, params, self._pattern_refusal)
        if refused is None:
            return SetParametersResult(successful=True)
        name, reason = refused
        self.guard.reject('set_parameters', validate.Invalid(name, reason), 'change refused')
        return SetParametersResult(successful=False, reason=reason)

    def _pattern_refusal(self, prm):
        if prm.name != 'calibration_pattern' or prm.value == 'none' or self.renderer is not None:
            return None
        return 'bad parameter calibration_pattern: output none draws nothing, no pattern to show'

    def _apply_runtime(self, params):
        for prm in params:
            if prm.name == 'paused':
                self.params['paused'] = bool(prm.value)
                self.get_logger().info('display paused: background only' if prm.value else 'display resumed')
            elif prm.name == 'calibration_pattern':
                self._set_pattern(prm.value)

    def _set_pattern(self, name):
        """Show (aruco) or hide (none) the calibration pattern; its layout goes out latched on
        display/calibration_pattern ({"shown": false} without it)."""
        self.params['calibration_pattern'] = name
        info = {'shown': False}
        if name == 'aruco':
            size = self.renderer.size
            layout = marker_layout(size)
            self._pattern = render_pattern(size, layout)
            info = {'shown': True, 'pattern': 'aruco', 'dictionary': DICTIONARY, 'display_size': list(size),
                    'markers': layout, 'stamp': self._now()}
            self.get_logger().info(f'showing the ArUco calibration pattern ({len(layout)} markers)')
        elif self._pattern is not None:
            self._pattern = None
            self.get_logger().info('calibration pattern off')
        self._pattern_pub.publish(String(data=json.dumps(info)))

    # --- callbacks (lean: they run hundreds of times per wall second in the fast sim) -----------
    def _now(self):
        if self.lockstep is not None:
            return self._clock_t or 0.0      # strict lockstep: the newest /clock (see _setup_strict)
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_action(self, msg):
        bad = validate.action_problem(msg.data, self.group.num_cells)
        if bad is not None:
            self.guard.reject(topics.AGENT_ACTION, bad)
            return
        self.group.apply_action(msg.data, self._now(), self.school_y)
        if self._step_stamp is None:     # no /agent/step seen (an agent without them): an action shows
            self.visible = True

    def _on_school(self, msg):
        bad = validate.point_problem(msg.point.x, msg.point.y, 'school/centroid')
        if bad is not None:       # (NaN: a frame without fish; the group keeps its y)
            self.guard.reject(topics.SCHOOL_CENTROID, bad)
            return
        self.school_y = msg.point.y
        if self.params['follow_school_y']:
            self.group.advance_to(self._now())
            self.group.set_target_y(msg.point.y)

    def _on_step(self, msg):
        # Visibility follows the newest step by stamp, never arrival order: after a stall, queued
        # /agent/action messages of the previous phase must not show the group in no_stimulus.
        # A stamp far in the past is a restarted clock, and is taken as the new newest.
        bad = validate.agent_step_problem(msg)
        if bad is not None:
            self.guard.reject(topics.AGENT_STEP, bad)
            return
        t = stamp_to_seconds(msg.header.stamp)
        if self._step_stamp is None or t >= self._step_stamp or self._step_stamp - t > 10.0:
            self._step_stamp = t
            self.visible = msg.mode != NO_STIMULUS

    # --- state, for coming back after a restart -------------------------------------------------
    def _load_state(self):
        import json
        path = self.params['state_file']
        if not path or not os.path.exists(path):
            return None
        try:
            with open(path) as fh:
                d = json.load(fh)
            return LagMotion(float(d['t0']), float(d['x0']), float(d['y0']), float(d['tx']), float(d['ty']),
                             float(d['inv_tau']), bool(d['visible']))
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise StartupError(f'bad parameter state_file: {path} is unreadable or not a display state '
                               f'({err}); file left untouched') from None

    def _save_state(self, law):
        path = self.params['state_file']
        if not path:
            return
        state = {'t0': law.t0, 'x0': law.x0, 'y0': law.y0, 'tx': law.tx, 'ty': law.ty,
                 'inv_tau': law.inv_tau, 'visible': law.visible}
        if (err := write_state(path, state)):
            self.get_logger().error(f'display state {err}', throttle_duration_sec=10.0)

    # --- strict lockstep -----------------------------------------------------------------------
    def _setup_strict(self):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        from fish_msgs.msg import LockstepDone, VirtualMotion

        self.lockstep = LockstepMotion(self.group)
        if self.get_parameter('use_sim_time').value:
            # every frame is drawn on its own /clock message (the subscription below, reliable, every
            # tick); rclpy's time source would be a second subscriber to each tick, for nothing
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        saved = self._load_state()
        if saved is not None:
            self.lockstep.law = saved
            self.visible = saved.visible
        self._motion_msg = VirtualMotion()
        self._motion_msg.header.frame_id = 'viewport'
        handshake = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.motion_pub = self.create_publisher(VirtualMotion, topics.VIRTUAL_MOTION, handshake)
        self.create_subscription(AgentStep, topics.AGENT_STEP, self._on_strict_step, handshake)
        self.create_subscription(LockstepDone, topics.LOCKSTEP_DONE, self._on_strict_done, handshake)
        create_draining_subscription(self, Clock, topics.CLOCK, self._on_clock, 100)
        self._publish_motion(self.lockstep.law)          # the start: where the group is, shown

    def _publish_motion(self, law):
        kill_point('virtual_fish_display', 'saving', law.t0)
        self._save_state(law)           # first: a display killed before publishing still answers b
        kill_point('virtual_fish_display', 'saved', law.t0)
        m = self._motion_msg
        fill_stamp(m.header.stamp, law.t0)
        m.visible = law.visible
        m.x0, m.y0, m.x_target, m.y_target, m.inv_tau = law.x0, law.y0, law.tx, law.ty, law.inv_tau
        self.motion_pub.publish(m)
        kill_point('virtual_fish_display', 'published', law.t0)

    def _strict_stamp(self, msg, topic):
        """The stamp of a strict-lockstep message (s), or None (warned) if it is negative or far
        ahead of the last /clock."""
        t = stamp_to_seconds(msg.header.stamp)
        now = self._clock_t if self._clock_t is not None else t
        bad = validate.stamp_problem(t, now, topic, future=FUTURE_LIMIT)
        if bad is not None:
            self.guard.reject(topic, bad)
            return None
        return t

    def _on_strict_step(self, msg):
        bad = validate.agent_step_problem(msg)
        if bad is not None:
            self.guard.reject(topics.AGENT_STEP, bad)
            return
        t = self._strict_stamp(msg, topics.AGENT_STEP)
        if t is None:
            return
        law = self.lockstep.law
        if 0.0 < t < law.t0 - CLOCK_RESTART:
            # the sim clock started again (a sim restarted without its state): the group stays where it
            # is, its law now counted from the new time
            self.lockstep.law = LagMotion(t, law.x0, law.y0, law.tx, law.ty, law.inv_tau, law.visible)
        elif 0.0 < t <= law.t0:
            # a step answered already (the agent's history for late joiners, or sent again): the one of
            # the boundary the clock may hold at is answered again, unchanged; older ones need nothing
            if abs(t - law.t0) < 1e-6:
                self._publish_motion(self.lockstep.law)
            return
        shown = msg.mode != NO_STIMULUS
        law = self.lockstep.on_step(t, shown, msg.x_target, msg.y_target)
        self.visible = law.visible
        self._publish_motion(law)

    def _on_strict_done(self, msg):
        if msg.participant != 'agent':
            return                        # other participants answer the sim, not the display
        t = self._strict_stamp(msg, topics.LOCKSTEP_DONE)
        if t is not None and t > self.lockstep.law.t0:   # a boundary the agent could not step on
            self._publish_motion(self.lockstep.on_missed(t))

    def _on_clock(self, msg):
        t = stamp_to_seconds(msg.clock)
        if t < 0.0:
            self.guard.reject(topics.CLOCK, validate.Invalid('stamp', f'/clock is negative ({t} s)'))
            return
        self._clock_t = t
        if t > self.lockstep.law.t0:     # the sim moved on: the display's answer was taken
            kill_point('virtual_fish_display', 'answered', self.lockstep.law.t0)
        self._draw(self.lockstep.position(t), msg.clock)

    # --- frames -----------------------------------------------------------------------------
    def _on_frame(self):
        now = self.get_clock().now()
        self._draw(self.group.advance_to(now.nanoseconds * 1e-9), now.to_msg())

    def _draw(self, xy, stamp):
        x, y = xy
        if not (math.isfinite(x) and math.isfinite(y)):     # never reached by checked inputs
            self.guard.reject('display', validate.Invalid('position', f'group position ({x}, {y}) is not '
                                                                      'finite: frame not drawn'))
            return
        shown = self.visible and not self.params['paused'] and self._pattern is None
        if shown:
            m = self._msg
            m.header.stamp = stamp
            m.point.x = x
            m.point.y = y
            self.pub.publish(m)
        self.frames += 1
        if self.renderer is None:
            return
        if self._pattern is not None:
            frame = self._pattern
        elif shown:
            self._fish_xy = self.group.fish_positions(self._fish_xy)
            frame = self.renderer.render(self._fish_xy, self.group.heading)
        else:
            frame = self.renderer.render(None)
        if self._image_pub is not None:
            img = self._img
            img.header.stamp = stamp
            img.data = frame.tobytes()
            self._image_pub.publish(img)
        elif not self.window.show(frame):
            raise QuitRequested('window closed by the user')

    def close(self):
        if self.window is not None:
            self.window.close()
            self.window = None


def main(args=None):
    return run(DisplayNode, 'virtual_fish_display', quiet_exceptions=(QuitRequested,))


if __name__ == '__main__':
    sys.exit(main())
