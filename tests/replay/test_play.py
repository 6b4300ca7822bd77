"""tools/play against live recorders (real DDS, separate processes): what was recorded comes out again,
in order, with the recorded QoS, under the asked names; cut bags; Ctrl-C; bad options."""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from helpers import testpub
from helpers.graph import wait_recorded
from helpers.testpub import expected_agent_step
from test_bagio import as_dict, assert_same, build

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]
PUB = testpub.COMMAND
STEP = 'fish_msgs/msg/AgentStep'
S = 1_000_000_000


def offer(rel, dur, depth=10):
    return [{'history': 'keep_last', 'depth': depth, 'reliability': rel, 'durability': dur}]


def make_bag(path, storage='mcap', n=120):
    store = bagio.project_typestore()
    Int32 = store.types['std_msgs/msg/Int32']
    msgs = [('/latched', 'std_msgs/msg/Int32', 1 * S, Int32(data=7))]
    for i in range(n):
        t = 2 * S + i * 25_000_000                      # 40 Hz for 3 s of bag time
        msgs.append(('/agent/step', STEP, t, build(store, expected_agent_step(i))))
        msgs.append(('/school/centroid_raw', 'std_msgs/msg/Int32', t + 1, Int32(data=i)))
    offers = {'/agent/step': offer('reliable', 'volatile', 100),
              '/school/centroid_raw': offer('best_effort', 'volatile', 5),
              '/latched': offer('reliable', 'transient_local', 1)}
    return bagio.write_synthetic_bag(path, msgs, storage=storage, offers=offers)


def start_recorder(processes, out, *extra):
    rec = processes.start([str(ROOT / 'tools' / 'record'), '--out', str(out), '--status-period', '0',
                           '--discovery-period', '0.3', '--no-params', *extra], name='record')
    rec.wait_for_output('record: recording to', timeout=30)
    return rec




def play(processes, bag, *extra):
    return processes.start([str(ROOT / 'tools' / 'play'), str(bag), '--no-progress', *extra], name='play')


def finish(proc, timeout=90):
    proc.proc.wait(timeout)
    proc._reader.join(2)
    return proc.proc.returncode


def test_played_bag_is_recorded_again_intact_with_its_qos_and_names(processes, tmp_path):
    src = make_bag(tmp_path / 'src')
    rec = start_recorder(processes, tmp_path / 'again', '--exclude', '^/(rosout|parameter_events)$',
                         '--status-period', '0.2')
    p = play(processes, src, '--rate', '4', '--namespace', 'tank1', '--remap', '/school/centroid_raw:=/raw/n',
             '--wait-for-subscribers', '60')
    assert finish(p) == 0, p.output
    out = p.output
    assert 'play: done: 241 messages' in out and 'Traceback' not in out
    assert ('[best_effort/volatile/5] -> /raw/n' in out
            and '[reliable/transient_local/1] -> /tank1/latched' in out)
    rec.wait_for_output('subscribed /raw/n')
    wait_recorded(rec, 241 + 1)                                 # every message played + its own run info
    assert rec.stop(signal.SIGINT) == 0, rec.output

    got = bagio.read_bag(tmp_path / 'again')
    topics = got.topics()
    assert topics['/tank1/agent/step'] == STEP and topics['/raw/n'] == 'std_msgs/msg/Int32'
    assert '/agent/step' not in topics                          # all under the namespace
    steps = got.deserialize('/tank1/agent/step')
    assert len(steps) == 120                                    # reliable: every one, in order
    for i, (_, m) in enumerate(steps):
        assert_same(as_dict(m), expected_agent_step(i))
    raw = [m.data for _, m in got.deserialize('/raw/n')]
    assert raw == sorted(raw) and len(raw) >= 100               # best effort may drop, never reorder
    assert [m.data for _, m in got.deserialize('/tank1/latched')] == [7]
    qos = {c.topic: c.offered_qos[0] for c in got.connections if c.offered_qos}
    assert qos['/raw/n'].reliability.name == 'BEST_EFFORT'
    assert qos['/tank1/latched'].durability.name == 'TRANSIENT_LOCAL'
    assert qos['/tank1/agent/step'].reliability.name == 'RELIABLE'   # (DDS discovery carries no depth)
    assert 'fish_msgs/msg/AgentStep  [reliable/volatile/1000] -> /tank1/agent/step' in out
    assert 'play: done: 241 messages' in out
    # the recorder's receive stamps keep the bag's order between topics
    stamps = [ns for ns, _ in steps]
    assert stamps == sorted(stamps)


def test_play_waits_for_a_stalled_subscriber_to_acknowledge_the_last_messages(processes, tmp_path):
    # a recorder frozen (SIGSTOP) while the bag plays, as one starved on a loaded machine: play does
    # not exit with the reliable tail unsent; once the recorder runs again it gets every message
    src = make_bag(tmp_path / 'src', n=900)
    rec = start_recorder(processes, tmp_path / 'again', '--topics', '/agent/step', '--status-period', '0.2')
    p = play(processes, src, '--rate', '10', '--topics', '/agent/step', '--wait-for-subscribers', '60',
             '--wait-for-all-acked', '60')
    wait_recorded(rec, 2)                                         # its run info + a first step
    os.killpg(rec.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(4.0)                                           # > the 2.25 s the bag plays for
    finally:
        os.killpg(rec.proc.pid, signal.SIGCONT)
    assert finish(p) == 0, p.output
    assert 'play: done: 900 messages' in p.output and 'not acknowledged' not in p.output
    wait_recorded(rec, 900 + 1)
    assert rec.stop(signal.SIGINT) == 0, rec.output
    steps = bagio.read_bag(tmp_path / 'again').deserialize('/agent/step')
    assert [m.step for _, m in steps] == list(range(900))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_cut_by_sigkill_plays_up_to_its_last_readable_message(processes, tmp_path, storage):
    rec = start_recorder(processes, tmp_path / 'cut', '--topics', '/agent/step', '--storage', storage,
                         '--flush-period', '0.5')
    pub = processes.start(PUB + ['--topic', '/agent/step', '--forever', '--rate', '100',
                                 '--wait-subscribers', '1'],
                          name='testpub')
    pub.wait_for_output('publishing', timeout=30)
    time.sleep(2.0)
    os.killpg(rec.proc.pid, signal.SIGKILL)
    rec.proc.wait(10)
    pub.stop()
    salvaged = bagio.read_bag(tmp_path / 'cut')
    assert salvaged.truncated
    n = len(salvaged.deserialize('/agent/step'))
    assert n > 10

    rec2 = start_recorder(processes, tmp_path / 'again', '--topics', '/agent/step', '--status-period', '0.2')
    p = play(processes, tmp_path / 'cut', '--rate', '5', '--wait-for-subscribers', '60')
    assert finish(p) == 0, p.output
    assert 'bag truncated: read' in p.output
    assert f'play: done: {salvaged.message_count} messages' in p.output     # steps + the run info
    wait_recorded(rec2, n + 1)                                    # the steps + its own run info
    assert rec2.stop(signal.SIGINT) == 0, rec2.output
    again = bagio.read_bag(tmp_path / 'again').deserialize('/agent/step')
    assert len(again) == n
    for i, (_, m) in enumerate(again):
        assert_same(as_dict(m), expected_agent_step(i))


def test_clock_follows_the_bag_and_loop_stops_cleanly_on_ctrl_c(processes, tmp_path):
    src = make_bag(tmp_path / 'src', storage='sqlite3')
    rec = start_recorder(processes, tmp_path / 'again', '--topics', '/agent/step', '--use-sim-time',
                         '--status-period', '0.2')
    p = play(processes, src, '--rate', '3', '--loop', '--clock', '50', '--topics', '/agent/step',
             '--wait-for-subscribers', '60')
    p.wait_for_output('play: playing', timeout=30)
    rec.wait_for_output('subscribed /agent/step')
    wait_recorded(rec, 121 + 1)                                  # more than one pass (120 steps) + run info
    p.send_signal(signal.SIGINT)
    assert finish(p, 20) == 0, p.output
    assert 'play: stopped (Ctrl-C)' in p.output and 'Traceback' not in p.output
    assert rec.stop(signal.SIGINT) == 0, rec.output
    steps = bagio.read_bag(tmp_path / 'again').deserialize('/agent/step')
    assert len(steps) > 120                                      # looped: more than one pass
    # stamped with the bag's clock: within the bag's span (2 s .. 5 s), never wall time
    assert all(1 * S <= ns <= 6 * S for ns, _ in steps)
    # (the clock jumps back to the start on each pass, so passes interleave in a stamp-ordered bag)
    assert {m.step for _, m in steps} == set(range(120))


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    def run(*args):
        return subprocess.run([str(ROOT / 'tools' / 'play'), *args], capture_output=True, text=True,
                              timeout=60)
    src = make_bag(tmp_path / 'src', n=5)
    for args, text in [((str(tmp_path / 'missing'),), 'no such file'),
                       ((str(src), '--rate', '0'), '--rate'),
                       ((str(src), '--start-offset', '99'), 'past the end'),
                       ((str(src), '--topics', '/nope'), 'not in the bag'),
                       ((str(src), '--remap', 'x'), '--remap')]:
        proc = run(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert text in proc.stderr and 'Traceback' not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    proc = run('--help')
    assert proc.returncode == 0 and '--clock' in proc.stdout and '--loop' in proc.stdout
