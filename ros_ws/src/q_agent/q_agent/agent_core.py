"""Decision logic of the q_agent node, free of rclpy (tested without ROS).

The node feeds observations in (``on_virtual``, ``on_centroid``, ``tick``) and publishes what comes
out (a :class:`StepRecord` per step taken, :class:`Missed` notices for step boundaries without a fresh
centroid). Everything the paper defines (cells, reward, target rule, Q-learning, policies) comes from
:mod:`fish_core`; this module adds the rig's timing and bookkeeping:

Step-boundary rule
    Boundaries are at t_k = k * step_period on the agent's ROS clock (sim or wall time). A step is
    taken on the FIRST /school/centroid whose observation time (its header stamp: the camera frame's
    capture time; the node's clock when the stamp is zero) lies in [t_k, t_k + stale_timeout]; that is
    the paper's 10n-th frame at 10 fps. Centroids later than t_k + stale_timeout do not start a step
    for boundary k (stale); boundary k is then *missed*. Messages whose stamp is older than
    ``stale_timeout`` relative to the node clock on arrival (delayed data) are ignored as well.
Missed boundaries
    No action, no learning, the node logs a throttled warning; the next step taken is marked as
    following a gap, so no Q update spans it (likewise after the clock jumps back by more than a
    step, e.g. a restarted sim: the step timing restarts) (the transition (s_n, a_n, r_{n+1}, s_{n+1}) needs
    consecutive boundaries k and k+1). Recovery is automatic.
Q-learning
    On a train-mode step n+1 whose predecessor n was a train-mode step at the previous boundary, with
    the same target direction, and whose both states are valid: Q(s_n, a_n) += alpha (r_{n+1} +
    gamma max_a Q(s_{n+1}, a) - Q(s_n, a_n)). No update across a direction switch: the mirrored
    frame flips between s_n and s_{n+1}, so (s_n, a_n) -> s_{n+1} is not a transition of the MDP
    (the school did not move to s_{n+1}; the frame did) and r_{n+1} is measured against the new
    target. The first transition after a switch is simply not learned (1 in K steps).
epsilon
    eps_n = 1 - n/(N-1) with n = number of train-mode steps taken so far (N = ``train_steps``); n is
    kept in checkpoints so a restarted training run continues its schedule.
State
    w_real = cell of the school's x. w_virtual from ``virtual_state_source``: ``measured`` = cell of
    the latest /virtual/centroid (not older than ``virtual_timeout``); ``commanded`` = the target cell
    commanded at the previous step (the paper's rig shortcut, section 5.1), recomputed in the current
    mirrored frame from its absolute x. When the chosen source has no value (start-up, after
    no_stimulus, display silent) the other one is used if available, else the viewport centre; such a
    step acts but its state is marked invalid (no Q update into or out of it).
Malformed input
    Observations the core cannot use are ignored and ``rejection`` says why (``fish_core.validate``):
    infinite or far-out-of-viewport points, negative stamps, stamps more than ``FUTURE_STEPS`` step
    periods ahead of or behind a running clock; NaN centroids are the tracker's "no school" (strict
    lockstep: the boundary is answered as missed). The node warns about each, throttled.
Mode / direction changes
    Requested changes (service or parameter) are applied at the start of the next step. A mode
    request starts a new phase (episode_step = 0) even if the mode is unchanged. Every
    ``switch_every`` steps taken (0 = hold) the direction flips automatically; the counter restarts on
    any mode or direction request, so each phase starts a fresh block.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fish_core import cells, validate
from fish_core.learner import QLearner, QTableError, load_q, save_q
from fish_core.params import AgentParams, ParameterError
from fish_core.policies import POLICIES, action_index, displacement, heuristic_action, stay_at_edge_action
from fish_core.timing import boundaries_skipped, boundary_index

STATE_SOURCES = ('measured', 'commanded')
POLICY_KINDS = ('table', 'ppo')      # what the learned mode acts from: the Q table or a PPO policy file
NAN = float('nan')
FUTURE_STEPS = 100     # a stamp more than this many step periods ahead of the clock is refused
MAX_GAP = 100_000      # boundaries: a larger jump ahead restarts the step timing (as a jump back does)
SPREAD_HISTORY = 32    # policy ppo: school/spread messages kept by stamp (a few steps' frames)


@dataclass(frozen=True)
class AgentConfig:
    """Everything the core needs; validated on construction (ParameterError names the parameter)."""

    mode: str = 'train'
    direction: int = 1
    train_steps: int = 1800
    switch_every: int = 0
    step_period: float = 1.0
    stale_timeout: float = 0.5
    virtual_timeout: float = 1.0
    virtual_state_source: str = 'measured'
    gamma: float = 0.9
    alpha: float = 0.1
    num_cells: int = 10
    dw_max: int = 2
    heuristic_lead: int = 3
    state_variant: str = 'paper'
    strict_lockstep: bool = False
    policy: str = 'table'

    def __post_init__(self):
        check_mode(self.mode)
        if self.policy not in POLICY_KINDS:
            raise ParameterError(f'policy must be one of {", ".join(POLICY_KINDS)}, got {self.policy!r}')
        check_policy_mode(self.policy, self.mode)
        check_direction_param(self.direction)
        if not isinstance(self.train_steps, int) or self.train_steps < 1:
            raise ParameterError(f'train_steps (N) must be an integer >= 1, got {self.train_steps!r}')
        if not isinstance(self.switch_every, int) or self.switch_every < 0:
            raise ParameterError(f'switch_every (K) must be an integer >= 0 (0 = hold), '
                                 f'got {self.switch_every!r}')
        for name in ('step_period', 'stale_timeout', 'virtual_timeout'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f'{name} must be a finite number of seconds > 0, got {v!r}')
        if self.stale_timeout >= self.step_period:
            raise ParameterError(f'stale_timeout ({self.stale_timeout} s) must be shorter than '
                                 f'step_period ({self.step_period} s)')
        if self.virtual_state_source not in STATE_SOURCES:
            raise ParameterError(f'virtual_state_source must be one of {", ".join(STATE_SOURCES)}, '
                                 f'got {self.virtual_state_source!r}')
        if not isinstance(self.heuristic_lead, int) or self.heuristic_lead < 0:
            raise ParameterError(f'heuristic_lead must be an integer >= 0, got {self.heuristic_lead!r}')
        self.agent_params()   # gamma, alpha, W, dw_max, state_variant

    def agent_params(self) -> AgentParams:
        return AgentParams(gamma=self.gamma, alpha=self.alpha, num_cells=self.num_cells,
                           dw_max=self.dw_max, state_variant=self.state_variant)


def check_mode(mode):
    if mode not in POLICIES:
        raise ParameterError(f'mode must be one of {", ".join(POLICIES)}, got {mode!r}')
    return mode


def check_policy_mode(policy, mode):
    """A PPO policy is trained offline (tools/rl_study): the rig trains only the table."""
    if policy == 'ppo' and mode == 'train':
        raise ParameterError('mode train needs policy table (the rig trains the Q table; a PPO policy is '
                             'trained offline with tools/rl_study): use mode learned with policy ppo')
    return mode


def check_direction_param(direction):
    if isinstance(direction, bool) or direction not in (1, -1):
        raise ParameterError(f'direction must be +1 (guide right) or -1 (guide left), got {direction!r}')
    return int(direction)


@dataclass
class StepRecord:
    """One step as published on /agent/step (fields as in fish_msgs/msg/AgentStep)."""

    stamp: float
    step: int
    episode_step: int
    mode: str
    direction: int
    num_cells: int
    w_real: int
    w_virtual: int
    action: int
    action_absolute: int
    w_target: int
    x_target: float
    y_target: float
    reward: float
    epsilon: float
    learned: bool
    x_real: float
    y_real: float
    x_virtual: float
    y_virtual: float
    q_max: float
    boundary: int = 0
    publish_action: bool = True      # False in no_stimulus: nothing goes on /agent/action
    after_gap: bool = False          # the previous boundary was missed (or this is the first step)
    direction_switched: bool = False
    state_valid: bool = True


@dataclass
class Missed:
    """Step boundary k passed with no fresh centroid."""

    boundary: int
    time: float
    reason: str


@dataclass
class _Prev:
    boundary: int
    mode: str
    direction: int
    state: tuple
    action_index: int | None
    state_valid: bool
    x_real: float


class AgentCore:
    def __init__(self, config: AgentConfig, rng=None, q=None, train_steps_done=0, policy_net=None):
        """``policy_net`` (a ``fish_core.policy_net.PolicyNet``, needed with ``config.policy`` ppo):
        the learned mode acts from it instead of the table (:mod:`q_agent.ppo_actor`)."""
        self.config = config
        self.params = config.agent_params()
        self.rng = rng if rng is not None else np.random.default_rng()
        self.learner = QLearner(self.params, self.rng, q)
        self.actor = None
        if config.policy == 'ppo':
            from .ppo_actor import PPOActor
            if policy_net is None:
                raise ParameterError('policy ppo needs a policy file (policy_file)')
            self.actor = PPOActor(policy_net, self.params.num_actions)
        self.mode = config.mode
        self.direction = int(config.direction)
        self.switch_every = int(config.switch_every)
        self.train_steps_done = int(train_steps_done)
        self._pending_mode = None
        self._pending_direction = None
        self.step_count = 0
        self.episode_step = 0
        self.steps_since_switch = 0
        self.updates = 0
        self.missed_total = 0
        self.clock_resets = 0
        self._last_boundary = None        # boundary index of the last step taken
        self._checked_boundary = None     # highest boundary already judged (taken or missed)
        self._prev: _Prev | None = None
        self._virtual = None              # (x, y, t) latest measured virtual centroid
        self._laws = {}                   # strict lockstep: t0 -> LagMotion of the display
        self._spreads = {}                # policy ppo: stamp -> the school's (std x, std y)
        self.spread_source = False        # policy ppo: something publishes school/spread (the node says)
        self._judged_stamp = None         # strict lockstep: stamp of the last boundary judged
        self._virtual_absent = False      # the display reports no virtual fish
        self._commanded_x = None          # absolute x of the last commanded target
        self.recent_rewards = deque(maxlen=1000)
        self.dirty = False                # Q changed since the last checkpoint
        self._last_stamp = None           # stamp (s) of the last step taken
        self._resume_stamp = None         # after restore(): the last step of the previous incarnation
        self.restarts = 0                 # incarnations before this one (restore() counts)
        self.lost_to_restart = 0          # boundaries lost between the previous incarnation and this one
        self.rejection = None             # why the last input was not used (validate.Invalid), or None
        self.rejected = 0                 # inputs not used because they were malformed
        # a stamp further ahead of the agent's clock than this cannot be a measurement
        self.future_limit = FUTURE_STEPS * config.step_period

    # -- requests -----------------------------------------------------------------------------------
    def request_mode(self, mode):
        self._pending_mode = check_policy_mode(self.config.policy, check_mode(mode))

    def request_direction(self, direction):
        self._pending_direction = check_direction_param(direction)

    def set_switch_every(self, k):
        if not isinstance(k, int) or k < 0:
            raise ParameterError(f'switch_every (K) must be an integer >= 0 (0 = hold), got {k!r}')
        self.switch_every = k

    # -- inputs -------------------------------------------------------------------------------------
    def _reject(self, problem):
        self.rejection = problem
        self.rejected += 1
        return problem

    def _stamp_problem(self, t, now, what):
        """Stamps more than ``future_limit`` ahead of or behind a running clock are refused (``now`` <= 0:
        sim time not started); merely late ones (``stale_timeout``) are ignored without a warning."""
        limit = self.future_limit if now > 0.0 else math.inf
        return validate.stamp_problem(t, now, what, future=limit, past=limit)

    def on_virtual(self, x, y, t, now=None):
        """Measured centroid of the virtual group at time t (NaN x, y: no virtual fish shown). An
        infinite or far-out-of-viewport point, or a stamp far ahead of ``now`` (the clock, if
        given), is not used (``rejection`` says why) and the previous measurement is kept."""
        self.rejection = None
        if x is None or y is None or (math.isnan(x) and math.isnan(y)):
            self._virtual = None
            return
        bad = validate.point_problem(x, y, 'virtual/centroid')
        if bad is None and now is not None:
            bad = self._stamp_problem(t, now, 'virtual/centroid')
        if bad is not None:
            self._reject(bad)
            return
        self._virtual = (float(x), float(y), float(t))

    def on_motion(self, law, now=None):
        """Strict lockstep: the display's virtual/motion law (it answers each step with one). A law
        that cannot be evaluated (NaN, inf, out of the viewport, 1/tau <= 0) or stamped far ahead of
        ``now`` is not used (``rejection`` says why)."""
        self.rejection = None
        bad = validate.motion_problem(law)
        if bad is None and now is not None:
            bad = self._stamp_problem(law.t0, now, 'virtual/motion')
        if bad is not None:
            self._reject(bad)
            return
        self._laws[round(law.t0, 9)] = law

    def on_spread(self, var_x, var_y, t, now=None):
        """The school's spread beside the centroid stamped t (school/spread's var_x, var_y in the
        viewport; policy ppo), kept by stamp for that step. A NaN, infinite or larger than 1 variance
        (no school fits that in the viewport), or a stamp far from ``now``, is not used (``rejection``
        says why)."""
        self.rejection = None
        if t <= 0.0 and now is not None:
            t = now                       # an unstamped spread: its arrival, as for the centroid
        bad = validate.number_problem(var_x, 'school/spread var_x') or validate.number_problem(
            var_y, 'school/spread var_y')
        if bad is None and max(abs(var_x), abs(var_y)) > 1.0:
            bad = validate.Invalid('outside', f'school/spread ({var_x:.6g}, {var_y:.6g}) is not a variance '
                                              'of points in the viewport')
        if bad is None and now is not None:
            bad = self._stamp_problem(t, now, 'school/spread')
        if bad is not None:
            self._reject(bad)
            return
        from .ppo_actor import spread_std
        self.spread_source = True
        self._spreads[round(t, 9)] = spread_std(var_x, var_y)
        while len(self._spreads) > SPREAD_HISTORY:
            del self._spreads[min(self._spreads)]

    def spread_pending(self, x, y, stamp):
        """Strict lockstep, policy ppo, something publishing school/spread: whether the centroid (x, y)
        stamped ``stamp`` starts a step (a boundary's own tick, not judged yet, a school seen) whose
        spread, stamped alike, has not come yet; the step waits for it so that it is the same in every
        run. The table ignores the spread and never waits."""
        if self.actor is None or not self.spread_source or not self.config.strict_lockstep:
            return False
        if stamp <= 0.0 or not (math.isfinite(x) and math.isfinite(y)):
            return False
        k = self.boundary_of(stamp)
        if stamp - k * self.config.step_period > 1e-6:
            return False
        if self._checked_boundary is not None and 0 <= self._checked_boundary - k <= 1:
            return False                  # judged already (or a clock jump: it restarts the timing)
        return round(stamp, 9) not in self._spreads

    def _spread_at(self, t):
        """The spread of the step at t: the one stamped t if it has come, else the latest one stamped no
        more than stale_timeout before t, else (0, 0) (nothing publishes one, or nothing came yet)."""
        t9 = round(t, 9)
        keys = [k for k in self._spreads if t9 - self.config.stale_timeout <= k <= t9]
        return self._spreads[max(keys)] if keys else (0.0, 0.0)

    def strict_ready(self):
        """Strict lockstep: whether the display's answer to the last boundary judged (or, before the
        first step, its start law) has arrived, so the group's position at the next boundary is known."""
        if self._judged_stamp is None:
            return bool(self._laws)
        return round(self._judged_stamp, 9) in self._laws

    def _law_at(self, t):
        keys = [k for k in self._laws if k <= round(t, 9)]
        if not keys:
            return None
        newest = max(keys)
        for k in [k for k in self._laws if k < newest]:
            del self._laws[k]           # older laws are never needed again
        return self._laws[newest]

    def boundary_of(self, t):
        return boundary_index(t, self.config.step_period)

    def tick(self, now):
        """Judge boundaries whose freshness window has closed by ``now``; returns new Missed notices."""
        out = []
        if self._checked_boundary is None:
            return out            # nothing seen yet: not started (the node warns about silence itself)
        last_closed = self.boundary_of(now - self.config.stale_timeout)
        # boundaries after the last judged one whose window [t_k, t_k + stale] ended before now
        k = self._checked_boundary + 1
        while k <= last_closed and now - k * self.config.step_period > self.config.stale_timeout:
            out.append(Missed(k, k * self.config.step_period, 'no fresh /school/centroid'))
            self._checked_boundary = k
            self.missed_total += 1
            k += 1
            if len(out) > 10000:    # clock jumped far ahead: summarise, do not loop forever
                self._checked_boundary = last_closed
                break
        return out

    def on_centroid(self, x, y, stamp, now):
        """A /school/centroid observation (stamp = frame time, now = node clock on arrival).

        Returns (StepRecord or None, [Missed, ...]). A centroid that cannot be used is ignored and
        ``rejection`` says why: a negative stamp or one far ahead of the clock, infinite coordinates or
        a point far outside the viewport (``fish_core.validate``), NaN (the tracker's "no school in
        this frame", ``publish_empty``) outside strict lockstep. In strict lockstep, NaN is that
        signal and any unusable point on a new boundary answers the boundary as missed, so the clock
        moves on.
        """
        self.rejection = None
        t = stamp if stamp > 0.0 else now
        bad = self._stamp_problem(t if stamp >= 0.0 else stamp, now, 'school/centroid')   # NaN, < 0
        if bad is not None:
            self._reject(bad)
            return None, []
        if x is None or y is None:
            x = y = NAN
        if not self._point_usable(x, y):
            if self.config.strict_lockstep and stamp > 0.0:
                return None, self._strict_blind(stamp)
            return None, []
        if now - t > self.config.stale_timeout:
            return None, []                       # delayed message: stale for any boundary
        k = self.boundary_of(t)
        if not self._new_boundary(k, t):
            return None, []
        missed = []
        started = self._checked_boundary is not None
        if started:
            for j in range(self._checked_boundary + 1, k):
                missed.append(Missed(j, j * self.config.step_period, 'no fresh /school/centroid'))
            self.missed_total += len(missed)
        self._checked_boundary = k
        if t - k * self.config.step_period > self.config.stale_timeout:
            if started:       # before the first step a late frame is just "not started yet"
                missed.append(Missed(k, k * self.config.step_period,
                                     'first centroid after the boundary came too late'))
                self.missed_total += 1
            return None, missed
        return self._step(k, float(x), float(y), t), missed

    def _point_usable(self, x, y):
        """Whether the centroid is a school's position; if not, ``rejection`` says why (but not for
        NaN in strict lockstep: the tracker saw no school, a signal, not a fault)."""
        blind = math.isnan(x) and math.isnan(y) and self.config.strict_lockstep
        bad = None if blind else validate.point_problem(x, y, 'school/centroid')
        if bad is not None and bad.kind == 'nan' and math.isnan(x) and math.isnan(y):
            bad = validate.Invalid('nan', 'school/centroid is NaN (no school seen: the tracker\'s '
                                          'publish_empty) outside strict lockstep')
        if bad is not None:
            self._reject(bad)
        return not (blind or bad is not None)

    def _new_boundary(self, k, t):
        """Whether a centroid at t may start the step of boundary k (not judged yet); restarts the
        step timing after a jump of the clock back or far ahead."""
        if self._checked_boundary is not None and k < self._checked_boundary - 1:
            # the clock went back (sim restarted, bag replay): restart the step timing; the next
            # step follows a gap, so nothing is learned across the jump
            self.clock_resets += 1
            self._checked_boundary = None
            self._prev = None
        if self._checked_boundary is not None and k <= self._checked_boundary:
            return False                          # this boundary already has its step (or was missed)
        if self.config.strict_lockstep and t - k * self.config.step_period > 1e-6:
            # strict lockstep steps on a boundary's own tick, which always comes first: a restarted agent
            # that sees the ticks after a boundary the display has answered already must not step on
            # that boundary a second time (the display would move the group again in mid-step)
            return False
        if self._checked_boundary is not None and k - self._checked_boundary > MAX_GAP:
            # a jump ahead no run makes (a clock that was not running yet, then a stamp from far away):
            # restart the step timing rather than list every boundary in between
            self.clock_resets += 1
            self._checked_boundary = None
            self._prev = None
        return True

    def _strict_blind(self, t):
        """Strict lockstep: a frame without a school (the tracker saw no real fish). On a new
        boundary that boundary is missed, and said so (the node answers lockstep/done for it, so the
        display and the clock move on); between boundaries it means nothing."""
        k = self.boundary_of(t)
        if self._checked_boundary is not None and k <= self._checked_boundary:
            return []
        self._checked_boundary = k
        self._judged_stamp = t
        if self._prev is None and self.step_count == 0:
            return [Missed(k, t, 'no real fish seen before the first step')]
        self.missed_total += 1
        return [Missed(k, t, 'no real fish seen at the boundary')]

    # -- the step -----------------------------------------------------------------------------------
    def _virtual_state(self, t):
        """(w_virtual, x_virtual, y_virtual, valid) in the current frame; x/y = measured or NaN."""
        W, d = self.params.num_cells, self.direction
        meas = None
        if self.config.strict_lockstep:
            law = self._law_at(t)
            if law is not None and law.visible:
                meas = law.position_at(t)       # the display's exact position at the boundary
        elif self._virtual is not None and t - self._virtual[2] <= self.config.virtual_timeout:
            meas = self._virtual
        xv, yv = (meas[0], meas[1]) if meas is not None else (NAN, NAN)
        if self.config.virtual_state_source == 'measured':
            if meas is not None:
                return cells.cell_of(meas[0], d, W), xv, yv, True
            if self._commanded_x is not None:
                return cells.cell_of(self._commanded_x, d, W), xv, yv, False
        else:
            if self._commanded_x is not None:
                return cells.cell_of(self._commanded_x, d, W), xv, yv, True
            if meas is not None:
                return cells.cell_of(meas[0], d, W), xv, yv, False
        return cells.cell_of(0.5, d, W), xv, yv, False

    def _step(self, k, x, y, t):
        """The step at boundary k on the centroid (x, y) observed at t: requests applied, state, learning
        of the previous transition, the policy's action and its target; returns the StepRecord."""
        self._count_restart_gap(t)
        switched = self._apply_requests()
        mode, d, W = self.mode, self.direction, self.params.num_cells

        w_real = cells.cell_of(x, d, W)
        r = cells.reward(x, d)
        prev = self._prev
        after_gap = prev is None or prev.boundary != k - 1
        if mode == 'no_stimulus':
            w_virtual, xv, yv, state_valid = -1, NAN, NAN, False
            self._virtual = None
        else:
            w_virtual, xv, yv, state_valid = self._virtual_state(t)
        state = self._state(w_real, w_virtual, x, prev, after_gap)
        learned = self._learn(prev, after_gap, state_valid, r, state)
        obs = None if self.actor is None else self.actor.observe(
            x, y, xv, yv, d, self.steps_since_switch, self.switch_every, after_gap, self._spread_at(t))
        ai, eps = self._choose(state, w_real, w_virtual, obs)
        if self.actor is not None:
            self.actor.taken(ai)
        dw, dw_abs, w_t, x_t, y_t, q_max = self._target(ai, w_virtual, y, state)

        rec = StepRecord(
            stamp=t, step=self.step_count, episode_step=self.episode_step, mode=mode, direction=d,
            num_cells=W, w_real=w_real, w_virtual=w_virtual, action=dw, action_absolute=dw_abs,
            w_target=w_t, x_target=x_t, y_target=y_t, reward=r, epsilon=eps, learned=learned,
            x_real=x, y_real=y, x_virtual=xv, y_virtual=yv, q_max=q_max, boundary=k,
            publish_action=ai is not None, after_gap=after_gap, direction_switched=switched,
            state_valid=state_valid)
        self._prev = _Prev(k, mode, d, state, ai, state_valid, x)
        self._last_boundary = k
        self._judged_stamp = t
        self._last_stamp = t
        self.step_count += 1
        self.episode_step += 1
        self.steps_since_switch += 1
        self.recent_rewards.append(r)
        return rec

    def _count_restart_gap(self, t):
        """The first step after restore(): the boundaries since the previous incarnation's last step
        count as missed (``lost_to_restart``)."""
        if self._resume_stamp is not None:
            period = self.config.step_period
            lost = boundaries_skipped(self._resume_stamp, t, period) if t > self._resume_stamp else 0
            self.lost_to_restart += lost
            self.missed_total += lost
            self._resume_stamp = None

    def _apply_requests(self):
        """Pending mode and direction requests, then the automatic switch every ``switch_every``
        steps; returns whether the direction changed."""
        switched = False
        if self._pending_mode is not None:
            # a mode request starts a new phase even when the mode is unchanged (e.g. a no_stimulus
            # evaluation after a no_stimulus rest): episode_step and the switching block restart
            self.mode = self._pending_mode
            self.episode_step = 0
            self.steps_since_switch = 0
            self._pending_mode = None
        if self._pending_direction is not None:
            if self._pending_direction != self.direction:
                self.direction = self._pending_direction
                switched = True
            self.steps_since_switch = 0
            self._pending_direction = None
        if self.switch_every > 0 and self.steps_since_switch >= self.switch_every:
            self.direction = -self.direction
            self.steps_since_switch = 0
            switched = True
        return switched

    def _learn(self, prev, after_gap, state_valid, r, state):
        """The Q update of the transition from the previous step into this one, when it is one of the
        MDP (see the module docstring); returns whether it was made."""
        if not (self.mode == 'train' and prev is not None and not after_gap and prev.mode == 'train'
                and prev.direction == self.direction and prev.state_valid and state_valid
                and prev.action_index is not None):
            return False
        self.learner.update(prev.state, prev.action_index, r, state)
        self.updates += 1
        self.dirty = True
        return True

    def _choose(self, state, w_real, w_virtual, obs=None):
        """(action index or None when the mode shows nothing, epsilon) of the mode's policy (learned:
        the table's greedy action, or the PPO policy's on ``obs`` with policy ppo)."""
        cfg, p, mode = self.config, self.params, self.mode
        eps = 0.0
        ai = None
        if mode == 'train':
            eps = self.learner.epsilon(self.train_steps_done, cfg.train_steps)
            ai = self.learner.select(state, eps)
            self.train_steps_done += 1
        elif mode == 'learned' and self.actor is not None:
            ai = self.actor.act(obs)
        elif mode == 'learned':
            ai = self.learner.greedy(state)
        elif mode == 'stay_at_edge':
            ai = action_index(stay_at_edge_action(p), p)
        elif mode == 'heuristic':
            ai = action_index(heuristic_action(w_real, w_virtual, p, cfg.heuristic_lead), p)
        elif mode == 'random':
            ai = int(self.rng.random() * p.num_actions)
        return ai, eps

    def _target(self, ai, w_virtual, y, state):
        """(dw, dw absolute, w_target, x_target, y_target, q_max) of action index ``ai`` (None: no
        target, NaN point); remembers the commanded x for the ``commanded`` state source."""
        p, d = self.params, self.direction
        if ai is None:
            self._commanded_x = None
            return 0, 0, -1, NAN, NAN, 0.0
        dw = displacement(ai, p)
        dw_abs = cells.absolute_action(dw, d)
        # the target's y is the school's, kept on the display (a centroid may lie a little outside)
        x_t, y_t, w_t = cells.target_point(w_virtual, dw, min(max(y, 0.0), 1.0), d, p.num_cells)
        self._commanded_x = x_t
        uses_q = self.mode in ('train', 'learned') and self.actor is None
        q_max = float(self.learner.q[tuple(state)].max()) if uses_q else 0.0
        return dw, dw_abs, w_t, x_t, y_t, q_max

    def _state(self, w_real, w_virtual, x, prev, after_gap):
        if self.params.state_variant == 'heading':
            dx = 0.0 if (prev is None or after_gap) else x - prev.x_real
            return (w_real, max(w_virtual, 0), cells.heading_of(dx, self.direction))
        return (w_real, max(w_virtual, 0))

    # -- summaries ----------------------------------------------------------------------------------
    def mean_reward(self, last=None):
        if not self.recent_rewards:
            return NAN
        vals = list(self.recent_rewards)[-last:] if last else list(self.recent_rewards)
        return float(np.mean(vals))

    def metadata(self):
        c = self.config
        return {'source': 'q_agent', 'train_steps_done': self.train_steps_done,
                'train_steps': c.train_steps, 'updates': self.updates, 'steps': self.step_count,
                'gamma': c.gamma, 'alpha': c.alpha, 'num_cells': c.num_cells, 'dw_max': c.dw_max,
                'state_variant': c.state_variant, 'virtual_state_source': c.virtual_state_source,
                'run_state': self.run_state()}

    # -- coming back after a restart ----------------------------------------------------------------
    RUN_STATE_KEYS = ('mode', 'direction', 'switch_every', 'train_steps_done', 'step_count', 'episode_step',
                      'steps_since_switch', 'updates', 'missed_total', 'last_stamp', 'pending_mode',
                      'pending_direction', 'restarts')

    def run_state(self):
        """Where the agent is (JSON-able): what a restarted agent needs to continue its run -- the
        mode, direction and phase it was in (episode step, switching block), the epsilon schedule's
        count, its counters, the stamp of its last step, and requests not applied yet."""
        return {'mode': self.mode, 'direction': self.direction, 'switch_every': self.switch_every,
                'train_steps_done': self.train_steps_done, 'step_count': self.step_count,
                'episode_step': self.episode_step, 'steps_since_switch': self.steps_since_switch,
                'updates': self.updates, 'missed_total': self.missed_total,
                'last_stamp': self._last_stamp,
                'pending_mode': self._pending_mode, 'pending_direction': self._pending_direction,
                'restarts': self.restarts}

    def restore(self, state):
        """Continue from ``run_state()`` saved by a previous incarnation (after a crash or a kill):
        the next step follows a gap (no Q update spans it) and the boundaries between the last step
        saved and the next one taken are counted as missed (``lost_to_restart``)."""
        check_mode(state['mode'])
        check_direction_param(state['direction'])
        self.mode, self.direction = state['mode'], int(state['direction'])
        self.switch_every = int(state['switch_every'])
        for key in ('train_steps_done', 'step_count', 'episode_step', 'steps_since_switch', 'updates',
                    'missed_total'):
            setattr(self, key, int(state[key]))
        self._pending_mode = state.get('pending_mode')
        self._pending_direction = state.get('pending_direction')
        self._resume_stamp = state.get('last_stamp')
        self.restarts = int(state.get('restarts', 0)) + 1


# -- Q-table files ----------------------------------------------------------------------------------
def load_table(path, params: AgentParams):
    """(q, metadata) from ``path``; QTableError (naming the file) if missing/corrupt/wrong shape, or
    if it is a q_agent checkpoint whose step counts are not integers >= 0."""
    q, meta = load_q(path, expected_shape=params.q_shape)
    if meta.get('source') == 'q_agent':
        for key in ('train_steps_done', 'train_steps', 'updates', 'steps'):
            value = meta.get(key, 0)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise QTableError(f'Q table file {path}: checkpoint metadata {key} must be an integer >= 0, '
                                  f'got {value!r}')
    return q, meta


def resume_count(metadata, train_steps):
    """train-mode steps already done, when the table is a q_agent checkpoint of the same schedule."""
    if metadata.get('source') == 'q_agent' and metadata.get('train_steps') == train_steps:
        return int(metadata.get('train_steps_done', 0))
    return 0


def write_checkpoint(path, q, metadata):
    """Atomically replace ``path`` with ``q`` -- only after the new file has been written, read back
    and verified (shape, finite, equal to ``q``). A failure leaves the previous file untouched and
    raises QTableError."""
    path = Path(path)
    q = np.asarray(q, dtype=np.float64)
    if not np.all(np.isfinite(q)):
        raise QTableError(f'refusing to write checkpoint {path}: the Q table contains non-finite values')

    def verify(new_file):
        try:
            q2, _ = load_q(new_file, expected_shape=q.shape)
        except QTableError as err:
            raise QTableError(f'checkpoint {path}: the new file failed its read-back ({err}); '
                              'previous checkpoint kept') from None
        if not np.array_equal(q2, q):
            raise QTableError(f'checkpoint {path}: read-back differs from the table in memory; '
                              'previous checkpoint kept')
    return save_q(path, q, metadata, check=verify)
