"""q_agent node: thin ROS wiring around q_agent.agent_core.AgentCore.

Subscribes /school/centroid and /virtual/centroid (geometry_msgs/PointStamped); takes one step per
step_period of its ROS clock in the /school/centroid callback (see agent_core for the rule) and
publishes /agent/action (std_msgs/Int8, absolute cells, + = right; nothing in no_stimulus),
/agent/reward (std_msgs/Float32) and /agent/step (fish_msgs/msg/AgentStep). Mode and direction are
switched by the service /q_agent/set_mode (fish_msgs/srv/SetMode) or the parameters `mode` and
`direction`, from the next step. See the package README for parameters and choices.
"""

import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from std_msgs.msg import Float32, Int8

from fish_msgs.msg import AgentStep
from fish_msgs.srv import SetMode

from q_agent.agent_core import (STATE_SOURCES, AgentConfig, AgentCore, check_direction_param,
                                check_mode, load_table, resume_count, write_checkpoint)
from q_agent.model.learner import QTableError
from q_agent.model.params import ParameterError
from q_agent.model.policies import POLICIES

SILENCE_WARN_WALL = 2.0     # s of wall time without any /school/centroid before the node says so


class StartupError(Exception):
    """Bad configuration at start-up; the message names the parameter or file."""


def _float(desc, lo, hi, read_only=True):
    return ParameterDescriptor(description=desc, read_only=read_only, floating_point_range=[
        FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


def _int(desc, lo, hi, read_only=True):
    return ParameterDescriptor(description=desc, read_only=read_only, integer_range=[
        IntegerRange(from_value=lo, to_value=hi, step=1)])


def _str(desc, read_only=True, constraints=''):
    return ParameterDescriptor(description=desc, read_only=read_only, additional_constraints=constraints)


PARAMETERS = [
    # name, default, descriptor
    ('mode', 'train', _str('policy in force (effective from the next step)', False,
                           'one of ' + ', '.join(POLICIES))),
    ('direction', 1, _int('target direction: +1 guide right, -1 guide left (from the next step)', -1, 1, False)),
    ('train_steps', 1800, _int('N of the epsilon schedule eps_n = 1 - n/(N-1) (train-mode steps)', 1, 10**9)),
    ('switch_every', 0, _int('flip the target direction every K steps taken (0 = hold)', 0, 10**9, False)),
    ('step_period', 1.0, _float('seconds of ROS clock per agent step (paper: 1 s = 10 frames)', 0.001, 3600.0)),
    ('stale_timeout', 0.5, _float('s after a step boundary within which a centroid still counts for it; '
                                  'also the max age of a centroid on arrival', 0.0001, 3600.0)),
    ('virtual_timeout', 1.0, _float('max age (s) of /virtual/centroid used as measured state', 0.0001, 3600.0)),
    ('virtual_state_source', 'measured', _str('w_virtual from the measured /virtual/centroid or from the '
                                              'previous commanded target (paper rig shortcut)', True,
                                              'one of ' + ', '.join(STATE_SOURCES))),
    ('gamma', 0.9, _float('discount factor gamma (Table 3)', 0.0, 1.0)),
    ('alpha', 0.1, _float('step size alpha (Table 3)', 0.0, 1.0)),
    ('num_cells', 10, _int('number of cells W (Table 3)', 2, 1000)),
    ('dw_max', 2, _int('max cell displacement per step (Table 3)', 1, 100)),
    ('heuristic_lead', 3, _int('heuristic policy targets w_real + lead', 0, 1000)),
    ('state_variant', 'paper', _str('Q-table state: paper = (w_real, w_virtual); heading adds the school heading',
                                    True, 'paper or heading')),
    ('q_table', '', _str('Q table (.npz from save_q / the offline trainer) to warm-start from; empty = zeros')),
    ('checkpoint', '', _str('path the Q table is checkpointed to (atomic); empty = no checkpoints')),
    ('checkpoint_every', 100, _int('checkpoint every this many steps taken (0 = only on shutdown)', 0, 10**9, False)),
    ('seed', -1, _int('seed of the agent RNG (exploration, tie-breaking); -1 = from the OS', -1, 2**62)),
    ('log_every', 100, _int('log a one-line summary every this many steps (0 = never)', 0, 10**9, False)),
]


class AgentNode(Node):
    def __init__(self):
        super().__init__('q_agent')
        values = {}
        for name, default, desc in PARAMETERS:
            try:
                values[name] = self.declare_parameter(name, default, desc).value
            except ParameterException as exc:
                raise StartupError(f"parameter '{name}': {exc}") from None
        self._values = values
        try:
            self.config = AgentConfig(
                mode=values['mode'], direction=values['direction'], train_steps=values['train_steps'],
                switch_every=values['switch_every'], step_period=values['step_period'],
                stale_timeout=values['stale_timeout'], virtual_timeout=values['virtual_timeout'],
                virtual_state_source=values['virtual_state_source'], gamma=values['gamma'],
                alpha=values['alpha'], num_cells=values['num_cells'], dw_max=values['dw_max'],
                heuristic_lead=values['heuristic_lead'], state_variant=values['state_variant'])
        except ParameterError as exc:
            raise StartupError(f'bad parameter: {exc}') from None
        import numpy as np
        rng = np.random.default_rng(None if values['seed'] < 0 else values['seed'])
        q, done, source = None, 0, 'zeros'
        if values['q_table']:
            try:
                q, meta = load_table(values['q_table'], self.config.agent_params())
            except QTableError as exc:
                raise StartupError(f"parameter 'q_table': {exc} (file left untouched)") from None
            done = resume_count(meta, self.config.train_steps)
            source = values['q_table']
        self.core = AgentCore(self.config, rng, q, train_steps_done=done)
        self.checkpoint_path = values['checkpoint']
        self.checkpoint_every = values['checkpoint_every']
        self.log_every = values['log_every']

        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._apply_params)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_action = self.create_publisher(Int8, '/agent/action', reliable)
        self.pub_reward = self.create_publisher(Float32, '/agent/reward', reliable)
        self.pub_step = self.create_publisher(AgentStep, '/agent/step', reliable)
        self.create_subscription(PointStamped, '/school/centroid', self._on_centroid, reliable)
        self.create_subscription(PointStamped, '/virtual/centroid', self._on_virtual, reliable)
        self.create_service(SetMode, '~/set_mode', self._on_set_mode)
        self.create_timer(self.config.step_period / 4.0, self._on_tick)      # ROS clock (sim time aware)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_watchdog, clock=self._wall)
        self._last_centroid_wall = time.monotonic()
        self._started_wall = time.monotonic()
        self._paused = False
        self._missed_run = 0
        self._since_ckpt = 0
        self.get_logger().info(
            f'q_agent ready: mode={self.core.mode} direction={self.core.direction:+d} '
            f'train_steps={self.config.train_steps} (done {done}) switch_every={self.config.switch_every} '
            f'step_period={self.config.step_period} s state={self.config.virtual_state_source} '
            f'Q from {source} checkpoint={self.checkpoint_path or "-"} '
            f'use_sim_time={self.get_parameter("use_sim_time").value}')

    # -- time ---------------------------------------------------------------------------------------
    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    @staticmethod
    def _stamp(msg):
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    # -- callbacks ----------------------------------------------------------------------------------
    def _on_virtual(self, msg):
        t = self._stamp(msg) or self._now()
        self.core.on_virtual(msg.point.x, msg.point.y, t)

    def _on_centroid(self, msg):
        self._last_centroid_wall = time.monotonic()
        resets = self.core.clock_resets
        rec, missed = self.core.on_centroid(msg.point.x, msg.point.y, self._stamp(msg), self._now())
        if self.core.clock_resets != resets:
            self.get_logger().warning('the clock went back (sim restarted?): step timing restarted, '
                                      'no learning across the jump')
        if missed:
            self._report_missed(missed)
        if rec is None:
            return
        if rec.publish_action:
            self.pub_action.publish(Int8(data=int(rec.action_absolute)))
        self.pub_reward.publish(Float32(data=float(rec.reward)))
        self.pub_step.publish(self._step_msg(rec, msg.header.stamp))
        if self._paused:
            self._paused = False
            self.get_logger().info(f'/school/centroid fresh again: resuming at step {rec.step} '
                                   f'(t={rec.stamp:.2f} s) after {self._missed_run} missed step(s)')
            self._missed_run = 0
        self._after_step(rec)

    def _step_msg(self, rec, stamp):
        m = AgentStep()
        if stamp.sec == 0 and stamp.nanosec == 0:
            stamp = Time(nanoseconds=int(rec.stamp * 1e9)).to_msg()
        m.header.stamp = stamp
        m.header.frame_id = 'viewport'
        m.step = rec.step
        m.episode_step = rec.episode_step
        m.mode = rec.mode
        m.direction = rec.direction
        m.num_cells = rec.num_cells
        m.w_real = rec.w_real
        m.w_virtual = rec.w_virtual
        m.action = rec.action
        m.action_absolute = rec.action_absolute
        m.w_target = rec.w_target
        m.x_target = float(rec.x_target)
        m.y_target = float(rec.y_target)
        m.reward = float(rec.reward)
        m.epsilon = float(rec.epsilon)
        m.learned = bool(rec.learned)
        m.x_real = float(rec.x_real)
        m.y_real = float(rec.y_real)
        m.x_virtual = float(rec.x_virtual)
        m.y_virtual = float(rec.y_virtual)
        m.q_max = float(rec.q_max)
        return m

    def _after_step(self, rec):
        core = self.core
        if self.log_every and core.step_count % self.log_every == 0:
            n = self.log_every
            self.get_logger().info(
                f'mode={rec.mode} dir={rec.direction:+d} steps={core.step_count} '
                f'train_done={core.train_steps_done} eps={rec.epsilon:.3f} '
                f'mean_reward(last {n})={core.mean_reward(n):+.3f} updates={core.updates} '
                f'missed={core.missed_total}')
        self._since_ckpt += 1
        if self.checkpoint_path and self.checkpoint_every and self._since_ckpt >= self.checkpoint_every:
            if core.dirty:
                self.save_checkpoint()
            self._since_ckpt = 0

    def _on_tick(self):
        missed = self.core.tick(self._now())
        if missed:
            self._report_missed(missed)

    def _report_missed(self, missed):
        self._paused = True
        self._missed_run += len(missed)
        last = missed[-1]
        self.get_logger().warning(
            f'no fresh /school/centroid for step boundary t={last.time:.2f} s ({last.reason}): '
            f'no action, no learning; {self.core.missed_total} boundary(ies) missed so far',
            throttle_duration_sec=5.0)

    def _on_watchdog(self):
        silent = time.monotonic() - self._last_centroid_wall
        if silent > SILENCE_WARN_WALL:
            if self.core.step_count == 0 and not self._paused:
                what = 'waiting for the first /school/centroid'
            else:
                what = 'paused: no actions, no learning until it returns'
            self._paused = self._paused or self.core.step_count > 0
            self.get_logger().warning(f'no /school/centroid for {silent:.1f} s (wall time); {what}',
                                      throttle_duration_sec=5.0)

    # -- mode / direction ---------------------------------------------------------------------------
    def _validate_params(self, params):
        try:
            for p in params:
                if p.name == 'mode':
                    check_mode(p.value)
                elif p.name == 'direction':
                    check_direction_param(p.value)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_params(self, params):
        for p in params:
            if p.name == 'mode':
                self.core.request_mode(p.value)
                self.get_logger().info(f'mode -> {p.value} (from the next step)')
            elif p.name == 'direction':
                self.core.request_direction(p.value)
                self.get_logger().info(f'direction -> {p.value:+d} (from the next step)')
            elif p.name == 'switch_every':
                self.core.set_switch_every(p.value)
            elif p.name == 'checkpoint_every':
                self.checkpoint_every = p.value
            elif p.name == 'log_every':
                self.log_every = p.value

    def _on_set_mode(self, request, response):
        params = []
        if request.mode:
            params.append(Parameter('mode', value=request.mode))
        if request.direction != 0:
            params.append(Parameter('direction', value=int(request.direction)))
        if params:
            result = self.set_parameters_atomically(params)
            if not result.successful:
                response.success = False
                response.message = result.reason
                return response
        pending_mode = request.mode or self.core.mode
        pending_dir = request.direction or self.core.direction
        response.success = True
        response.message = f'from the next step: mode={pending_mode} direction={pending_dir:+d}'
        return response

    # -- checkpoints --------------------------------------------------------------------------------
    def save_checkpoint(self, reason='periodic'):
        if not self.checkpoint_path:
            return False
        try:
            write_checkpoint(self.checkpoint_path, self.core.learner.q, self.core.metadata())
        except Exception as exc:   # never crash the loop over a checkpoint; the old file is intact
            self.get_logger().error(f'checkpoint {self.checkpoint_path} not written ({reason}): {exc}; '
                                    f'previous file kept')
            return False
        self.core.dirty = False
        self.get_logger().debug(f'checkpoint written: {self.checkpoint_path}')
        return True


def main(args=None):
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = AgentNode()
        rclpy.spin(node)
    except StartupError as exc:
        rclpy.logging.get_logger('q_agent').error(str(exc))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if node.checkpoint_path and (node.core.dirty or not _exists(node.checkpoint_path)):
                if node.save_checkpoint('shutdown'):
                    print(f'q_agent: checkpoint written on shutdown: {node.checkpoint_path} '
                          f'({node.core.step_count} steps, {node.core.updates} updates)', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _exists(path):
    import os
    return os.path.exists(path)


if __name__ == '__main__':
    sys.exit(main())
