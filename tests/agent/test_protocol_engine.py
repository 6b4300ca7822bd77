"""The protocol as data and its engine, without ROS: plan files, the phase tracker, the runner driven
by a fake graph that plays the agent's role (milliseconds per test)."""

from types import SimpleNamespace

import pytest

from fishrig_tools.cli import UsageError, parse_set, parse_sets
from fishrig_tools.phase_tracker import COUNTED, IGNORED, LAST, PhaseTracker
from fishrig_tools.protocol_plan import (
    DEFAULT_PROTOCOL,
    PlannedPhase,
    ProtocolFileError,
    load_protocol,
    make_plan,
    override,
    parse_protocol,
    train_steps,
)
from fishrig_tools.protocol_runner import PhaseRouting, ProtocolError, ProtocolRunner

# --- plan ------------------------------------------------------------------------------------------


def test_the_paper_protocol_file_gives_the_papers_plan():
    proto = load_protocol()
    assert proto.path == str(DEFAULT_PROTOCOL) and proto.switch_every == 60
    assert proto.warm_start.p_ignore == 0.6 and proto.warm_start.steps == 1_000_000
    assert proto.warm_start.switch_every is None            # 'protocol': trained with the protocol's K
    plan, k = make_plan(proto)
    assert k == 60
    assert [(p.name, p.mode, p.steps, p.recorded) for p in plan] == [
        ('train', 'train', 1800, True),
        ('rest_before_learned', 'no_stimulus', 120, False), ('learned', 'learned', 900, True),
        ('rest_before_stay_at_edge', 'no_stimulus', 120, False), ('stay_at_edge', 'stay_at_edge', 900, True),
        ('rest_before_no_stimulus', 'no_stimulus', 120, False), ('no_stimulus', 'no_stimulus', 900, True)]
    assert {p.switch_every for p in plan} == {60} and {p.direction for p in plan} == {1}
    assert train_steps(plan) == 1800


def test_scaling_keeps_k_but_caps_it_at_half_the_shortest_evaluation():
    plan, k = make_plan(load_protocol(), steps_scale=0.05)
    assert [p.steps for p in plan] == [90, 6, 45, 6, 45, 6, 45]
    assert k == 22 and {p.switch_every for p in plan} == {22}
    plan, k = make_plan(override(load_protocol(), switch_every=10), steps_scale=0.05)
    assert k == 10


def test_command_line_shortcuts_override_the_file():
    proto = override(load_protocol(), train_steps=50, eval_steps=20, rest_steps=3, switch_every=0)
    plan, k = make_plan(proto)
    assert k == 0 and [p.steps for p in plan] == [50, 3, 20, 3, 20, 3, 20]


def test_a_user_protocol_with_own_phases_directions_and_k():
    proto = parse_protocol({'name': 'mine', 'switch_every': 0, 'phases': [
        {'name': 'long_train', 'mode': 'train', 'steps': 10, 'switch_every': 5},
        {'name': 'left_only', 'mode': 'learned', 'steps': 4, 'direction': -1, 'rest': 2},
        {'name': 'warmup', 'mode': 'random', 'steps': 3, 'recorded': False}]})
    assert proto.warm_start is None
    plan, _ = make_plan(proto)
    assert plan == [PlannedPhase('long_train', 'train', 10, True, 5, 1),
                    PlannedPhase('rest_before_left_only', 'no_stimulus', 2, False, 0, 1),
                    PlannedPhase('left_only', 'learned', 4, True, 0, -1),
                    PlannedPhase('warmup', 'random', 3, False, 0, 1)]


@pytest.mark.parametrize('phases,needle', [
    ([{'name': 'a', 'mode': 'dance', 'steps': 3}], "mode 'dance'"),
    ([{'name': 'a', 'mode': 'train'}], 'missing steps'),
    ([{'name': 'a', 'mode': 'train', 'steps': 0}], 'steps must be an integer >= 1'),
    ([{'name': 'a', 'mode': 'train', 'steps': 3, 'speed': 2}], 'unknown keys speed'),
    ([{'name': 'a/b', 'mode': 'train', 'steps': 3}], 'names a folder'),
    ([{'name': 'a', 'mode': 'train', 'steps': 3}, {'name': 'a', 'mode': 'learned', 'steps': 3}],
     'used twice'),
    ([{'name': 'a', 'mode': 'train', 'steps': 3, 'direction': 0}], 'direction must be 1'),
    ([], 'non-empty list'),
])
def test_bad_protocol_data_names_the_phase_and_field(phases, needle):
    with pytest.raises(ProtocolFileError, match=needle) as err:
        parse_protocol({'phases': phases}, 'protocol file x.yaml')
    assert 'x.yaml' in str(err.value)


def test_bad_protocol_files_name_the_file(tmp_path):
    with pytest.raises(ProtocolFileError, match='nope.yaml'):
        load_protocol(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('phases: [unclosed')
    with pytest.raises(ProtocolFileError, match='bad.yaml is not valid YAML'):
        load_protocol(bad)


def test_set_values_are_read_as_yaml_by_graph_and_protocol_alike():
    assert parse_set('q_agent.offsets=[0.1, 0.2]') == ('q_agent.offsets', [0.1, 0.2])
    assert parse_set('fish_sim.speedup=50') == ('fish_sim.speedup', 50)
    assert parse_set('q_agent.q_table=') == ('q_agent.q_table', '')
    assert parse_sets(['a.x=true', 'a.y=text', 'b.z=1.5']) == {'a': {'x': True, 'y': 'text'}, 'b': {'z': 1.5}}
    with pytest.raises(UsageError, match='NODE.PARAM=VALUE'):
        parse_sets(['speedup=3'])


# --- phase tracker ---------------------------------------------------------------------------------


def test_phase_starts_at_episode_step_0_of_its_mode_after_the_switch_was_sent():
    tr = PhaseTracker('learned', 'learned', 3, after_step=10)
    assert tr.on_step(10, 0, 'learned', 10.0) == IGNORED        # not after the switch was sent
    assert tr.on_step(11, 5, 'no_stimulus', 11.0) == IGNORED    # the old phase still runs
    assert tr.on_step(12, 1, 'learned', 12.0) == IGNORED        # not the first step of the new phase
    assert tr.on_step(13, 0, 'learned', 13.0) == COUNTED
    assert tr.on_step(14, 1, 'learned', 14.0) == COUNTED
    assert tr.on_step(17, 2, 'learned', 17.0) == LAST           # two boundaries skipped on the way
    assert tr.on_step(18, 3, 'learned', 18.0) == IGNORED        # belongs to the next phase
    rec = tr.record()
    assert rec['steps'] == 3 and rec['first_step'] == 13 and rec['last_step'] == 17
    assert rec['missed_boundaries'] == 2 and rec['foreign_mode_steps'] == 0
    assert (rec['t_start'], rec['t_end']) == (13.0, 17.0)


def test_foreign_mode_steps_inside_a_phase_are_counted():
    tr = PhaseTracker('train', 'train', 3, after_step=-1, step_period=0.5)
    tr.on_step(0, 0, 'train', 0.0)
    tr.on_step(1, 0, 'random', 0.5)
    tr.on_step(2, 1, 'random', 1.0)
    assert tr.done and tr.foreign == 2 and tr.missed == 0


# --- runner with a fake graph ----------------------------------------------------------------------


class FakeAgent:
    """Plays the agent and the graph behind the driver API: one step per spin, mode switches applied
    from the next step, optionally a refusal, a lost answer or a stall."""

    def __init__(self, refuse=None, lose_answers=(), stall_after=None, die_after=None):
        self.routing = PhaseRouting()
        self.steps_seen = self.last_step = 0
        self.last_step_wall = 0.0
        self.mode, self.episode_step, self.pending = 'no_stimulus', 0, None
        self.requests, self.status = [], []
        self.refuse, self.lose_answers = refuse, set(lose_answers)
        self.stall_after, self.die_after = stall_after, die_after
        self.now = 0.0

    # driver API
    def clock_running(self):
        return True

    def send_mode(self, mode, direction, switch_every, timeout):
        self.requests.append((mode, direction, switch_every))
        ok = mode != self.refuse
        if ok:
            self.pending = mode
        answer = SimpleNamespace(success=ok, message='refused' if not ok else 'ok')
        lost = len(self.requests) in self.lose_answers
        return SimpleNamespace(done=lambda: not lost, result=lambda: answer)

    def forget(self, future):
        self.forgotten = getattr(self, 'forgotten', 0) + 1

    def publish_status(self, status):
        self.status.append(status)

    def spin(self, seconds):
        self.now += seconds
        if self.stall_after is not None and self.steps_seen >= self.stall_after:
            return
        if self.pending is not None:
            self.mode, self.episode_step, self.pending = self.pending, 0, None
        self.last_step += 1
        self.steps_seen += 1
        self.last_step_wall = self.now
        stamp = SimpleNamespace(sec=self.last_step, nanosec=0)
        msg = SimpleNamespace(step=self.last_step, episode_step=self.episode_step, mode=self.mode,
                              header=SimpleNamespace(stamp=stamp))
        self.episode_step += 1
        self.routing.on_step(msg, f'step{self.last_step}'.encode(), self.last_step * 10**9)
        self.routing.on_other('/school/centroid', b'c', self.last_step * 10**9 + 1)

    def dead(self):
        if self.die_after is not None and self.steps_seen >= self.die_after:
            return ['process q_agent died: killed by SIGKILL']
        return []


class FakeBag:
    def __init__(self, phase):
        self.path = f'bags/{phase.name}'
        self.steps, self.other, self.started, self.closed = [], [], None, None

    def start(self, ns):
        self.started = ns

    def write_step(self, data, ns):
        self.steps.append(data)

    def write(self, topic, ns, data):
        self.other.append(topic)

    def close(self, extra=None):
        self.closed = extra
        return {'/agent/step': len(self.steps)}


def make_runner(agent, plan, bags):
    def make_bag(phase):
        bags[phase.name] = FakeBag(phase)
        return bags[phase.name]
    return ProtocolRunner(plan, agent, agent.dead, make_bag, stall_timeout=5.0, answer_timeout=3.0,
                          log=lambda *_: None, clock=lambda: agent.now, status_period=0.0)


def test_runner_runs_every_phase_with_exact_bags_and_status():
    plan, _ = make_plan(load_protocol(), steps_scale=0.01)
    agent, bags = FakeAgent(), {}
    runner = make_runner(agent, plan, bags)
    records = runner.run()
    assert [r['phase'] for r in records] == [p.name for p in plan]
    assert [r['steps'] for r in records] == [p.steps for p in plan]
    assert agent.requests == [(p.mode, p.direction, p.switch_every) for p in plan]
    assert set(bags) == {'train', 'learned', 'stay_at_edge', 'no_stimulus'}      # rests are not recorded
    for rec in records:
        if rec['recorded']:
            bag = bags[rec['phase']]
            assert len(bag.steps) == rec['steps'] and bag.closed['phase_record'] is rec
            assert len(bag.other) == rec['steps'] - 1     # loop topics between the first and last step
    assert runner.mode_answers_missing == 0 and runner.open_bags == []
    assert agent.status[-1]['state'] == 'done'
    assert agent.status[-1]['steps_done'] == agent.status[-1]['steps_total'] == sum(p.steps for p in plan)
    running = [s for s in agent.status if s['state'] == 'running']
    assert {s['phase'] for s in running} == {p.name for p in plan}
    assert all(0 <= s['step'] <= s['steps'] for s in running)


def test_runner_counts_answers_that_never_come_and_carries_on():
    plan = [PlannedPhase('a', 'learned', 3, True, 0), PlannedPhase('b', 'random', 3, True, 0)]
    agent, bags = FakeAgent(lose_answers={1}), {}
    runner = make_runner(agent, plan, bags)
    runner.run()
    assert runner.mode_answers_missing == 1 and agent.forgotten == 1


def test_runner_stops_on_refusal_stall_and_death_and_closes_the_open_bag():
    plan = [PlannedPhase('a', 'learned', 3, True, 0), PlannedPhase('b', 'random', 3, True, 0)]
    with pytest.raises(ProtocolError, match="refused mode 'random'"):
        make_runner(FakeAgent(refuse='random'), plan, {}).run()
    bags = {}
    runner = make_runner(FakeAgent(stall_after=7), plan, bags)   # 2 to start, 3 of a, 2 of b
    with pytest.raises(ProtocolError, match='no agent/step for 5 s'):
        runner.run()
    runner.close_open_bags()
    assert bags['a'].closed['phase_record']['steps'] == 3 and bags['b'].closed == {'interrupted': True}
    with pytest.raises(ProtocolError, match='q_agent died'):
        make_runner(FakeAgent(die_after=3), plan, {}).run()


class ForgetfulAgent(FakeAgent):
    """Takes the request for ``mode`` and then dies before its first step in it (the request lost with
    it); ``restart_event``: the supervisor reports the restart, as tools/graph does."""

    def __init__(self, mode, events, restart_event=True):
        super().__init__()
        self.forget_mode, self.events, self.restart_event = mode, events, restart_event

    def send_mode(self, mode, direction, switch_every, timeout):
        answer = super().send_mode(mode, direction, switch_every, timeout)
        if mode == self.forget_mode:
            self.forget_mode = None if self.restart_event else mode
            self.pending = None                      # gone with the killed process
            if self.restart_event:
                self.events += [{'kind': 'died', 'process': 'q_agent', 'exit': 'killed by SIGKILL',
                                 't_wall': self.now},
                                {'kind': 'restarted', 'process': 'q_agent', 't_wall': self.now + 0.5}]
        return answer


def test_a_request_lost_with_a_restarted_agent_is_sent_again_before_the_phase_begins():
    plan = [PlannedPhase('a', 'learned', 3, True, 0), PlannedPhase('b', 'random', 3, True, 0)]
    events, logs = [], []
    agent = ForgetfulAgent('random', events)
    runner = ProtocolRunner(plan, agent, agent.dead, lambda phase: None, stall_timeout=5.0,
                            answer_timeout=3.0, log=logs.append, clock=lambda: agent.now, status_period=0.0,
                            events=events)
    records = runner.run()
    assert [r['steps'] for r in records] == [3, 3]
    assert [m for m, _, _ in agent.requests] == ['learned', 'random', 'random']
    assert any("restarted before phase b began: mode 'random' sent again" in line for line in logs)


def test_a_phase_that_never_begins_while_steps_come_is_an_error_not_a_wait():
    plan = [PlannedPhase('a', 'learned', 3, True, 0), PlannedPhase('b', 'random', 3, True, 0)]
    agent = ForgetfulAgent('random', [], restart_event=False)
    with pytest.raises(ProtocolError, match="phase b: no step in mode 'random' within 5 s of the switch "
                                            "\\(the agent steps in mode 'learned'\\)"):
        make_runner(agent, plan, {}).run()
