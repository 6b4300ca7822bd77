"""q_agent node: thin ROS wiring around q_agent.agent_core.AgentCore.

Subscribes school/centroid and virtual/centroid (geometry_msgs/PointStamped) and, with policy:=ppo,
school/spread (geometry_msgs/Vector3Stamped, for the policy's observation); takes one step per
step_period of its ROS clock in the school/centroid callback (see agent_core for the rule) and
publishes agent/action (std_msgs/Int8, absolute cells, + = right; nothing in no_stimulus),
agent/reward (std_msgs/Float32) and agent/step (fish_msgs/msg/AgentStep); with policy:=ppo, on
each learned step, agent/policy (std_msgs/Float32MultiArray: the policy's probabilities of dw =
-dw_max..dw_max). Mode and direction are
switched by the service ~/set_mode (fish_msgs/srv/SetMode) or the parameters `mode` and `direction`,
from the next step. Topic names are relative (a namespace moves the whole node). See the package
README for parameters and choices.
"""

import fish_node.early  # noqa: F401 - first: a Ctrl-C during the imports below is a quiet stop

# isort: split

import dataclasses
import os
import sys
import time

import numpy as np
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32, Float32MultiArray, Int8, MultiArrayDimension

from fish_core import agent_step, topics
from fish_core.atomic import write_state
from fish_core.learner import QTableError
from fish_core.params import ParameterError
from fish_core.policies import POLICIES
from fish_core.policy_net import PolicyError, load_policy
from fish_core.qos import OUTPUT_DEPTH
from fish_core.timing import stamp_to_seconds
from fish_msgs.msg import AgentStep
from fish_msgs.srv import SetMode
from fish_node import (
    InputGuard,
    Param,
    StartupError,
    create_draining_subscription,
    declare_table,
    run,
    sampled_clock,
)
from fish_node.killpoint import kill_point
from q_agent.agent_core import (
    POLICY_KINDS,
    STATE_SOURCES,
    AgentConfig,
    AgentCore,
    check_policy_mode,
    load_table,
    resume_count,
    write_checkpoint,
)

SILENCE_WARN_WALL = 2.0     # s of wall time without any school/centroid before the node says so
BIG = 10 ** 9

PARAMETERS = (
    Param('mode', 'train', 'policy in force (effective from the next step)', choices=POLICIES,
          read_only=False),
    Param('direction', 1, 'target direction: +1 guide right, -1 guide left (from the next step)',
          choices=(1, -1), read_only=False),
    Param('train_steps', 1800, 'N of the epsilon schedule eps_n = 1 - n/(N-1) (train-mode steps)',
          'steps', lo=1, hi=BIG),
    Param('switch_every', 0, 'flip the target direction every K steps taken (0 = hold)', 'steps',
          lo=0, hi=BIG, read_only=False),
    Param('step_period', 1.0, 'ROS-clock time per agent step (paper: 1 s = 10 frames)', 's',
          lo=0.001, hi=3600.0),
    Param('stale_timeout', 0.5, 'time after a step boundary within which a centroid still counts for '
          'it; also the max age of a centroid on arrival', 's', lo=0.0001, hi=3600.0),
    Param('virtual_timeout', 1.0, 'max age of virtual/centroid used as measured state', 's',
          lo=0.0001, hi=3600.0),
    Param('virtual_state_source', 'measured', 'w_virtual from the measured virtual/centroid or from the '
          'previous commanded target (paper rig shortcut)', choices=STATE_SOURCES),
    Param('gamma', 0.9, 'discount factor gamma (Table 3)', lo=0.0, hi=1.0),
    Param('alpha', 0.1, 'step size alpha (Table 3)', lo=0.0, hi=1.0),
    Param('num_cells', 10, 'number of cells W (Table 3)', lo=2, hi=1000),
    Param('dw_max', 2, 'max cell displacement per step (Table 3)', 'cells', lo=1, hi=100),
    Param('heuristic_lead', 3, 'heuristic policy targets w_real + lead', 'cells', lo=0, hi=1000),
    Param('state_variant', 'paper', 'Q-table state: paper = (w_real, w_virtual); heading adds the '
          'school heading', choices=('paper', 'heading')),
    Param('q_table', '', 'Q table (.npz from save_q / the offline trainer) to warm-start from; '
          "'' = zeros"),
    Param('checkpoint', '', "path the Q table is checkpointed to (atomic); '' = no checkpoints"),
    Param('resume', True, 'when checkpoint holds a checkpoint of this schedule (train_steps), continue '
          'its run (Q, epsilon schedule, mode, direction, phase, counters) instead of starting from q_table'),
    Param('checkpoint_every', 100, 'checkpoint every this many steps taken (0 = only on shutdown)',
          'steps', lo=0, hi=BIG, read_only=False),
    Param('seed', -1, 'seed of the agent RNG (exploration, tie-breaking); -1 = from the OS',
          lo=-1, hi=2 ** 62),
    Param('log_every', 100, 'log a one-line summary every this many steps (0 = never)', 'steps',
          lo=0, hi=BIG, read_only=False),
    Param('policy', 'table', 'what the learned mode acts from: table = the Q table (greedy), ppo = the PPO '
          'policy of policy_file (greedy; mode train is refused: the rig trains only the table)',
          choices=POLICY_KINDS),
    Param('policy_file', '', "policy:=ppo: the policy (.npz from tools/rl_study or fish_core.policy_net."
          "save_policy); checked on load, '' = none"),
    Param('strict_lockstep', False, "with fish_sim strict_lockstep: w_virtual from the display's "
          'virtual/motion law at the boundary itself, a step waits for that law, and a boundary without '
          'a school is answered on lockstep/done'),
)


class AgentNode(Node):
    def __init__(self):
        super().__init__('q_agent')
        values = declare_table(self, PARAMETERS)
        try:
            # every field of the core's config is a parameter of the same name (the others are the
            # node's own: files, seed, logging)
            self.config = AgentConfig(**{f.name: values[f.name] for f in dataclasses.fields(AgentConfig)})
        except ParameterError as exc:
            raise StartupError(f'bad parameter {exc}') from None
        rng = np.random.default_rng(None if values['seed'] < 0 else values['seed'])
        self.checkpoint_path = values['checkpoint']
        self.state_path = self.checkpoint_path + '.state.json' if self.checkpoint_path else ''
        q, done, source, resumed = self._initial_table(values)
        self.core = AgentCore(self.config, rng, q, train_steps_done=done, policy_net=self._policy_net(values))
        if resumed is not None:
            self.core.restore(resumed)
            done = self.core.train_steps_done
        self.checkpoint_every = values['checkpoint_every']
        self.log_every = values['log_every']
        if resumed is None and self.checkpoint_path:
            # a new run has its checkpoint and run state from the start: an agent killed before its first
            # periodic checkpoint (a mode request taken, no step yet) comes back with that request
            self.save_checkpoint('start')
            self._save_state()

        # strict lockstep on sim time: the agent reads the clock only when a centroid or the display's
        # answer comes, so it samples the newest /clock then (fish_node.sampled_clock) instead of taking
        # every tick's in a callback (rclpy's time source); its timer runs on wall time
        self._sim_clock = None
        strict_sim_time = self.config.strict_lockstep and self.get_parameter('use_sim_time').value
        if strict_sim_time and sampled_clock.wanted():
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
            self._sim_clock = sampled_clock.SampledClock(self)
        self.add_on_set_parameters_callback(self._check_params)
        self.add_post_set_parameters_callback(self._apply_params)
        self._create_interfaces(values['strict_lockstep'])
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_watchdog, clock=self._wall)
        self._last_centroid_wall = time.monotonic()
        self._started_wall = time.monotonic()
        self._paused = False
        self._missed_run = 0
        self._since_ckpt = 0
        self._reported_restart = False
        self.get_logger().info(
            f'q_agent ready: mode={self.core.mode} direction={self.core.direction:+d} '
            f'train_steps={self.config.train_steps} (done {done}) switch_every={self.config.switch_every} '
            f'step_period={self.config.step_period} s state={self.config.virtual_state_source} '
            f'{"policy ppo from " + values["policy_file"] + " " if self.core.actor else ""}'
            f'Q from {source} checkpoint={self.checkpoint_path or "-"} '
            f'{"resumed: run " + str(self.core.restarts) + " of this checkpoint, " if resumed else ""}'
            f'use_sim_time={self._sim_clock is not None or self.get_parameter("use_sim_time").value}')

    def _policy_net(self, values):
        """The checked PPO policy of policy_file with policy:=ppo (None with the table)."""
        if values['policy'] != 'ppo':
            return None
        if not values['policy_file']:
            raise StartupError('bad parameter policy_file: policy:=ppo needs a policy file '
                               '(policy_file:=PATH)')
        try:
            net = load_policy(values['policy_file'])
        except PolicyError as exc:
            raise StartupError(f'bad parameter policy_file: {exc}') from None
        if net.meta['num_actions'] != self.config.agent_params().num_actions:
            raise StartupError(f'bad parameter policy_file: {values["policy_file"]} has '
                               f'{net.meta["num_actions"]} actions, dw_max {self.config.dw_max} needs '
                               f'{self.config.agent_params().num_actions}')
        return net

    def _initial_table(self, values):
        """(Q or None for zeros, train steps done, where Q came from, run state to resume or None): the
        checkpoint's run when resume is on and it is one of this schedule, else the q_table file."""
        q, done, source, resumed = None, 0, 'zeros', None
        if values['resume'] and self.checkpoint_path and os.path.exists(self.checkpoint_path):
            q, resumed = self._load_resume(values['train_steps'])
            if resumed is not None:
                source = f'{self.checkpoint_path} (resumed)'
        if resumed is None and values['q_table']:
            try:
                q, meta = load_table(values['q_table'], self.config.agent_params())
            except QTableError as exc:
                raise StartupError(f'bad parameter q_table: {exc} (file left untouched)') from None
            done = resume_count(meta, self.config.train_steps)
            source = values['q_table']
        if not values['resume'] and self.checkpoint_path and os.path.exists(self.checkpoint_path):
            # a checkpoint this agent cannot read is never replaced by its own tables (resume checked it)
            try:
                load_table(values['checkpoint'], self.config.agent_params())
            except QTableError as exc:
                raise StartupError(f'bad parameter checkpoint: {exc} (file left untouched)') from None
        return q, done, source, resumed

    def _create_interfaces(self, strict_lockstep):
        """Publishers, subscriptions, the set_mode service and the step timer."""
        self.guard = InputGuard(self.get_logger())     # throttled warnings about malformed input
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # a reliable keep-last writer drops what a reader has not acknowledged once its history is full:
        # the agent's outputs are kept for OUTPUT_DEPTH samples (fish_core.qos) so a recorder lagging on
        # a loaded machine still gets them. In strict lockstep the steps are also kept for late joiners:
        # a restarted display or recorder answers the boundary the clock holds at, and a restarted
        # recorder takes the steps its killed predecessor had not written to disk yet
        output = QoSProfile(depth=OUTPUT_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_action = self.create_publisher(Int8, topics.AGENT_ACTION, output)
        self.pub_reward = self.create_publisher(Float32, topics.AGENT_REWARD, output)
        step_qos = output if not strict_lockstep else QoSProfile(
            depth=OUTPUT_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_step = self.create_publisher(AgentStep, topics.AGENT_STEP, step_qos)
        self.pub_policy = (self.create_publisher(Float32MultiArray, topics.AGENT_POLICY, output)
                           if self.core.actor is not None else None)
        create_draining_subscription(self, PointStamped, topics.SCHOOL_CENTROID, self._on_centroid, reliable)
        self._deferred = []         # strict lockstep: centroids waiting for the display's law, in order
        if self.core.actor is not None:     # policy ppo: the spread goes into its observation
            self.create_subscription(Vector3Stamped, topics.SCHOOL_SPREAD, self._on_spread, reliable)
        if self.config.strict_lockstep:
            self._setup_strict()
        else:
            self.create_subscription(PointStamped, topics.VIRTUAL_CENTROID, self._on_virtual, reliable)
        self.create_service(SetMode, '~/set_mode', self._on_set_mode)
        self.create_timer(self.config.step_period / 4.0, self._on_tick)      # ROS clock (sim time aware)

    # -- time ---------------------------------------------------------------------------------------
    def _now(self):
        if self._sim_clock is not None:
            return self._sim_clock.seconds()
        return self.get_clock().now().nanoseconds * 1e-9

    # -- callbacks ----------------------------------------------------------------------------------
    def _on_virtual(self, msg):
        t = stamp_to_seconds(msg.header.stamp) or self._now()
        self.core.on_virtual(msg.point.x, msg.point.y, t, self._now())
        self._check_input(topics.VIRTUAL_CENTROID)

    def _check_input(self, topic):
        """Malformed input the core did not use: a throttled warning saying why."""
        if self.core.rejection is not None:
            self.guard.reject(topic, self.core.rejection)

    def _setup_strict(self):
        from fish_core.virtual import LagMotion
        from fish_msgs.msg import LockstepDone, VirtualMotion

        handshake = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._LagMotion, self._Done = LagMotion, LockstepDone
        self.create_subscription(VirtualMotion, topics.VIRTUAL_MOTION, self._on_motion, handshake)
        self.pub_done = self.create_publisher(LockstepDone, topics.LOCKSTEP_DONE, handshake)

    def _on_motion(self, msg):
        t0 = stamp_to_seconds(msg.header.stamp)
        self.core.on_motion(self._LagMotion(t0, msg.x0, msg.y0, msg.x_target, msg.y_target, msg.inv_tau,
                                            msg.visible), self._now())
        kill_point('q_agent', 'answered', t0)      # the display answered this agent's step
        self._check_input(topics.VIRTUAL_MOTION)
        self._release_deferred()

    def _on_spread(self, msg):
        self.core.on_spread(msg.vector.x, msg.vector.y, stamp_to_seconds(msg.header.stamp), self._now())
        self._check_input(topics.SCHOOL_SPREAD)
        if self.config.strict_lockstep:
            self._release_deferred()

    def _on_centroid(self, msg):
        if self.config.strict_lockstep:
            self._deferred.append(msg)    # the display's law for the last boundary may still be on its way
            self._release_deferred()
            return
        self._take_centroid(msg)

    def _release_deferred(self):
        """Strict lockstep: the waiting centroids in order, while the display has answered the last
        boundary and (policy ppo) the first one's school/spread has come, when something publishes
        one; a later centroid behind it means none will (a frame without fish has no spread)."""
        while self._deferred and self.core.strict_ready() and not self._spread_pending(self._deferred[0]):
            self._take_centroid(self._deferred.pop(0))

    def _spread_pending(self, msg):
        core = self.core
        if core.actor is None:            # the table ignores the spread
            return False
        if not core.spread_source and self.count_publishers(topics.SCHOOL_SPREAD) > 0:
            core.spread_source = True     # the IBM fish_sim or the tracker (the centroid model: none)
        t = stamp_to_seconds(msg.header.stamp)
        if any(stamp_to_seconds(m.header.stamp) > t for m in self._deferred):
            return False
        return core.spread_pending(msg.point.x, msg.point.y, t)

    def _take_centroid(self, msg):
        self._last_centroid_wall = time.monotonic()
        resets = self.core.clock_resets
        rec, missed = self.core.on_centroid(msg.point.x, msg.point.y, stamp_to_seconds(msg.header.stamp),
                                            self._now())
        self._check_input(topics.SCHOOL_CENTROID)
        if self.core.clock_resets != resets:
            self.get_logger().warning('the clock went back (sim restarted?): step timing restarted, '
                                      'no learning across the jump')
        if missed:
            self._report_missed(missed)
            if self.config.strict_lockstep:
                for m in missed:
                    done = self._Done(participant='agent')
                    done.header.stamp = msg.header.stamp
                    self.pub_done.publish(done)
        if rec is None:
            return
        # the state first: killed between the two, the agent comes back knowing the step was taken
        # (its number is never used twice); the boundary it did not announce is stepped again
        kill_point('q_agent', 'saving', rec.stamp)
        self._save_state()
        kill_point('q_agent', 'saved', rec.stamp)
        if rec.publish_action:
            self.pub_action.publish(Int8(data=int(rec.action_absolute)))
        self.pub_reward.publish(Float32(data=float(rec.reward)))
        self.pub_step.publish(agent_step.to_message(rec, AgentStep(), msg.header.stamp))
        if self.pub_policy is not None and self.core.actor.probabilities is not None:
            self.pub_policy.publish(self._probabilities_message(rec.step))
        kill_point('q_agent', 'published', rec.stamp)
        if self._paused:
            self._paused = False
            self.get_logger().info(f'/school/centroid fresh again: resuming at step {rec.step} '
                                   f'(t={rec.stamp:.2f} s) after {self._missed_run} missed step(s)')
            self._missed_run = 0
        self._after_step(rec)

    def _load_resume(self, train_steps):
        """(Q, run state) of the checkpoint if it is one of this schedule, else (None, None). A corrupt
        checkpoint ends the node (it is never overwritten: a person must look at it)."""
        import json
        try:
            q, meta = load_table(self.checkpoint_path, self.config.agent_params())
        except QTableError as exc:
            raise StartupError(f'bad parameter checkpoint: {exc} (file left untouched; move it away or '
                               'give resume:=false and another checkpoint path)') from None
        if (meta.get('source') != 'q_agent' or meta.get('train_steps') != train_steps
                or 'run_state' not in meta):
            return None, None
        state = meta['run_state']
        try:                          # the state of every step, newer than the table's (see _save_state)
            with open(self.state_path) as fh:
                newer = json.load(fh)
            if int(newer.get('step_count', -1)) >= int(state.get('step_count', 0)):
                state = newer
        except (OSError, ValueError):
            pass                      # none (or half of one, never: it is renamed into place)
        return q, state

    def _save_state(self):
        """The run state after every step (small JSON, atomic rename, no fsync: a killed process loses
        nothing; the Q table itself follows every checkpoint_every steps)."""
        if not self.state_path:
            return
        if (err := write_state(self.state_path, self.core.run_state())):
            self.get_logger().error(f'run state {err}', throttle_duration_sec=10.0)

    def _probabilities_message(self, step):
        """agent/policy: the probabilities of dw = -dw_max..dw_max (mirrored frame, like AgentStep's
        action); the dimension's label names the step they chose."""
        probs = self.core.actor.probabilities
        dim = MultiArrayDimension(label=f'step {step}', size=len(probs), stride=len(probs))
        msg = Float32MultiArray(data=[float(p) for p in probs])
        msg.layout.dim = [dim]
        return msg

    def _after_step(self, rec):
        core = self.core
        if core.lost_to_restart and not self._reported_restart:
            self._reported_restart = True
            self.get_logger().warning(f'resumed after a restart: {core.lost_to_restart} step boundary(ies) '
                                      'lost to the gap (counted as missed); no learning across it')
        if self.log_every and core.step_count % self.log_every == 0:
            n = self.log_every
            self.get_logger().info(
                f'mode={rec.mode} dir={rec.direction:+d} steps={core.step_count} '
                f'train_done={core.train_steps_done} eps={rec.epsilon:.3f} '
                f'mean_reward(last {n})={core.mean_reward(n):+.3f} updates={core.updates} '
                f'missed={core.missed_total}')
        self._since_ckpt += 1
        if self.checkpoint_path and self.checkpoint_every and self._since_ckpt >= self.checkpoint_every:
            self.save_checkpoint()      # also when Q did not change: the run state in it did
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
    def _check_params(self, params):
        """Refuses mode train with policy ppo (the rig trains only the table)."""
        for p in params:
            if p.name == 'mode':
                try:
                    check_policy_mode(self.config.policy, p.value)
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
        if any(p.name in ('mode', 'direction', 'switch_every') for p in params):
            self._save_state()          # a request not applied yet survives a restart too

    def _on_set_mode(self, request, response):
        params = []
        if request.mode:
            params.append(Parameter('mode', value=request.mode))
        if request.direction != 0:
            params.append(Parameter('direction', value=int(request.direction)))
        if request.switch_every >= 0:
            params.append(Parameter('switch_every', value=int(request.switch_every)))
        if params:
            result = self.set_parameters_atomically(params)
            if not result.successful:
                response.success = False
                response.message = result.reason
                return response
        pending_mode = request.mode or self.core.mode
        pending_dir = request.direction or self.core.direction
        response.success = True
        response.message = (f'from the next step: mode={pending_mode} direction={pending_dir:+d} '
                            f'switch_every={self.core.switch_every}')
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


    def close(self):
        """On shutdown: write the checkpoint if the table or the run state changed (or none exists)."""
        if self.checkpoint_path and (self.core.dirty or self._since_ckpt
                                     or not os.path.exists(self.checkpoint_path)):
            if self.save_checkpoint('shutdown'):
                print(f'q_agent: checkpoint written on shutdown: {self.checkpoint_path} '
                      f'({self.core.step_count} steps, {self.core.updates} updates)', flush=True)

    def destroy_node(self):
        if getattr(self, '_sim_clock', None) is not None:      # also when __init__ failed half-way
            self._sim_clock.destroy()
        super().destroy_node()


def main(args=None):
    return run(AgentNode, 'q_agent')


if __name__ == '__main__':
    sys.exit(main())
