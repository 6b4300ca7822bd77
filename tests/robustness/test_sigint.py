"""Ctrl-C always works (issue 11, item 7): every node and every long-running tool ends within 2 s of
SIGINT, with exit code 0 (tools/protocol: 130, "interrupted") and no traceback, in every state:
starting (signal during the imports or the node's construction), idle, busy (callbacks running: a
tracker fed camera frames, an agent stepping on the sim's clock, a Foxglove client subscribed, the
console), and with its peers gone (killed with SIGKILL); and tools/graph itself killed: its nodes
stop. Each state is tried several times; the signal goes to the process group, as a terminal's
Ctrl-C and tools/graph do.

Also the cause found for the hang of issue 11 (a tracker that ignored SIGINT for more than 5 s): a
Fast DDS port mutex left locked by a process killed while it held it (``/dev/shm/sem.fastrtps_port*``)
makes each port opened or removed wait 2 s; the node's stop guard bounds the exit anyway
(``test_a_port_mutex_left_locked_by_a_killed_process``).
"""

from __future__ import annotations

import ctypes
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.graph import NodeProcess, child_pids, pid_alive
from helpers.ports import free_port

from fish_node.stop import FORCED_TEXT
from fishrig_tools import bagio
from fishrig_tools.cli import namespace_ros_args

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[2]
LIMIT = 2.0                 # s from SIGINT to exit
REPEAT = 3
BAD = ('Traceback', 'Exception ignored', 'KeyboardInterrupt')
rng = random.Random(11)

VISION = ('camera', 'tracker')
READY = {'camera': 'camera ready', 'tracker': 'tracker ready', 'sim': 'fish_sim ready',
         'display': 'virtual_fish_display ready', 'agent': 'q_agent ready',
         'foxglove': 'foxglove: serving ws://', 'console': 'console ready'}


@pytest.fixture(scope='module')
def images(tmp_path_factory):
    """A background and a folder of camera frames (a dark fish on it) of the same size."""
    folder = tmp_path_factory.mktemp('sigint')
    bg = np.full((120, 160, 3), 200, np.uint8)
    cv2.imwrite(str(folder / 'background.png'), bg)
    frames = folder / 'frames'
    frames.mkdir()
    for i in range(4):
        f = bg.copy()
        cv2.circle(f, (30 + 25 * i, 60), 8, (20, 20, 20), -1)
        cv2.imwrite(str(frames / f'f{i}.png'), f)
    return folder


def node_specs(images):
    """label -> (package, executable, parameters): the seven node executables, wired as a small graph."""
    return {
        'camera': ('fish_camera', 'camera_node', {'source': str(images / 'frames'), 'loop': True,
                                                  'fps': 30.0}),
        'tracker': ('fish_tracker', 'tracker_node', {'background_file': str(images / 'background.png'),
                                                     'diagnostics_period': 0.3}),
        'sim': ('fish_sim', 'sim_node', {'output': 'centroid', 'publish_clock': True, 'speedup': 10.0}),
        'display': ('virtual_fish_display', 'display_node', {'output': 'none', 'use_sim_time': True}),
        'agent': ('q_agent', 'agent_node', {'use_sim_time': True, 'mode': 'train', 'log_every': 5}),
        'foxglove': ('fish_foxglove', 'foxglove_node', {'port': 0, 'discovery_period': 0.3}),
        'console': ('fish_console', 'console_node', {'port': free_port()}),
    }


def start_node(label, spec, namespace, env=None):
    package, executable, params = spec
    cmd = ['ros2', 'run', package, executable, '--ros-args', *namespace_ros_args(namespace)]
    cmd += [w for k, v in params.items() for w in ('-p', f'{k}:={v}')]
    return NodeProcess(cmd, env=env, name=f'{label} ({namespace})')


def interrupt(procs, sig=signal.SIGINT):
    """Signal every process (its process group) at once; -> {name: (seconds to exit, exit code)}."""
    sent = {}
    for p in procs:
        if p.proc.poll() is None:
            os.killpg(p.proc.pid, sig)
        sent[p.name] = time.monotonic()
    out = {}
    for p in procs:
        try:
            code = p.proc.wait(max(0.0, sent[p.name] + 3 * LIMIT - time.monotonic()))
            out[p.name] = (time.monotonic() - sent[p.name], code)
        except subprocess.TimeoutExpired:
            out[p.name] = (None, None)
            p.send_signal(signal.SIGKILL)
            p.proc.wait(5)
        p._reader.join(2)
    return out


def check(procs, results, expected_code=0):
    """Exit within LIMIT, the expected code, no traceback; returns how many were forced out at the
    deadline (a normal stop slower than 1.5 s: DDS waiting on a dead process's lock, or a machine so
    loaded that the teardown itself takes that long; counted and printed, not a failure)."""
    forced = 0
    for p in procs:
        dt, code = results[p.name]
        out = p.output
        assert dt is not None, f'{p.name} still running {3 * LIMIT:g} s after SIGINT:\n{out[-3000:]}'
        assert dt <= LIMIT, f'{p.name} took {dt:.2f} s to exit after SIGINT:\n{out[-3000:]}'
        assert code == expected_code, f'{p.name}: exit code {code} after SIGINT:\n{out[-3000:]}'
        bad = [b for b in BAD if b in out]
        assert not bad, f'{p.name}: {bad} in its output after SIGINT:\n{out[-3000:]}'
        if FORCED_TEXT in out:
            forced += 1
    return forced


def wait_for(p, pattern, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if re.search(pattern, p.output):
            return
        if p.proc.poll() is not None:
            raise AssertionError(f'{p.name} exited ({p.proc.returncode}) before {pattern!r}:\n'
                                 f'{p.output[-3000:]}')
        time.sleep(0.05)
    raise AssertionError(f'{p.name}: no {pattern!r} within {timeout:g} s:\n{p.output[-3000:]}')


def stop_graph(g):
    """Ctrl-C to a tools/graph still running (it stops its nodes), SIGKILL if it hangs."""
    if g.proc.poll() is None:
        os.killpg(g.proc.pid, signal.SIGINT)
        try:
            g.proc.wait(10)
        except subprocess.TimeoutExpired:
            pass
    kill_all([g])


def kill_all(procs):
    for p in procs:
        if p.proc.poll() is None:
            p.send_signal(signal.SIGKILL)
            p.proc.wait(5)


# --- nodes ---------------------------------------------------------------------------------------
def test_nodes_starting(images):
    # the signal lands at a random moment of the start: the interpreter loading numpy/OpenCV/rclpy
    # (pending until fish_node.early takes it), rclpy.init, the participant's creation, the
    # constructor, the first spins
    specs = node_specs(images)
    forced = before_ready = 0
    for rep in range(REPEAT):
        procs = {label: start_node(label, spec, f'/sigint_start{rep}') for label, spec in specs.items()}
        try:
            time.sleep(0.15)
            for label, p in procs.items():
                time.sleep(rng.uniform(0.0, 0.25))
                results = interrupt([p])
                forced += check([p], results)
                before_ready += READY[label] not in p.output
        finally:
            kill_all(procs.values())
    print(f'starting: {before_ready} of {REPEAT * len(specs)} signalled before ready, {forced} forced out at '
          'the deadline')
    assert before_ready >= REPEAT, 'hardly any signal landed during the start-up: the test tests nothing'


def test_nodes_idle(images):
    # each node alone in its namespace: up, nobody to talk to
    specs = node_specs(images)
    forced = 0
    for rep in range(REPEAT):
        procs = {label: start_node(label, spec, f'/sigint_idle{rep}_{label}')
                 for label, spec in specs.items()}
        try:
            for label, p in procs.items():
                wait_for(p, re.escape(READY[label]))
            time.sleep(rng.uniform(0.0, 0.5))
            forced += check(list(procs.values()), interrupt(list(procs.values())))
        finally:
            kill_all(procs.values())
    print(f'idle: {forced} of {REPEAT * len(specs)} forced out at the deadline')


def _busy_graph(specs, namespace):
    from helpers.foxglove_client import FoxgloveClient
    # camera -> tracker in a namespace of their own: the tracker's school/centroid (camera time) must
    # not reach the agent, which steps on the sim's school/centroid and clock
    procs = {label: start_node(label, spec, namespace + ('_vision' if label in VISION else ''))
             for label, spec in specs.items()}
    for label, p in procs.items():
        wait_for(p, re.escape(READY[label]))
    url = re.search(r'foxglove: serving (ws://[0-9.]+:\d+)', procs['foxglove'].output).group(1)
    client = FoxgloveClient(url)
    step = f'{namespace}/agent/step'
    assert client.wait_for(lambda: step in client.by_topic, timeout=30), list(client.by_topic)
    client.subscribe(step)
    assert client.wait_for(lambda: len(client.messages.get(step, [])) >= 3, timeout=30), \
        f'no {step} through Foxglove:\n' + '\n'.join(p.output[-1000:] for p in procs.values())
    wait_for(procs['tracker'], r'[1-9]\d* frames, ')             # frames are being processed
    wait_for(procs['agent'], r'steps=\d+ ')                      # steps on the sim's clock
    return procs, client


def test_nodes_busy(images):
    # the whole small graph running: camera -> tracker at 30 fps, sim -> agent -> display stepping,
    # a Foxglove client subscribed to agent/step; every node gets SIGINT at the same moment
    specs = node_specs(images)
    forced = 0
    for rep in range(REPEAT):
        procs, client = _busy_graph(specs, f'/sigint_busy{rep}')
        try:
            time.sleep(rng.uniform(0.0, 0.5))
            forced += check(list(procs.values()), interrupt(list(procs.values())))
        finally:
            client.close()
            kill_all(procs.values())
    print(f'busy: {forced} of {REPEAT * len(specs)} forced out at the deadline')


def test_nodes_with_their_peers_gone(images):
    # the producers (camera, sim, display) are killed with SIGKILL, then the rest gets SIGINT; the
    # next round the other way round. Their shared-memory ports stay behind (Fast DDS may wait on
    # them), the stop guard bounds the exit anyway.
    specs = node_specs(images)
    forced = 0
    for rep in range(REPEAT):
        procs, client = _busy_graph(specs, f'/sigint_gone{rep}')
        victims = ['camera', 'sim', 'display'] if rep % 2 == 0 else ['tracker', 'agent', 'foxglove']
        try:
            for label in victims:
                procs[label].send_signal(signal.SIGKILL)
            for label in victims:
                procs[label].proc.wait(5)
            time.sleep(rng.uniform(0.1, 1.0))
            rest = [p for label, p in procs.items() if label not in victims]
            forced += check(rest, interrupt(rest))
        finally:
            client.close()
            kill_all(procs.values())
    print(f'peers gone: {forced} of {REPEAT * (len(specs) - 3)} forced out at the deadline')


# --- the cause of the hang -----------------------------------------------------------------------
def _lock_named_mutex(port):
    """Leave Fast DDS's named mutex of shared-memory port N locked, as a process SIGKILLed while it
    held it does (a POSIX semaphore at 0 that nobody will post)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.sem_open.restype = ctypes.c_void_p
    libc.sem_open.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_uint, ctypes.c_uint]
    libc.sem_trywait.argtypes = [ctypes.c_void_p]
    libc.sem_close.argtypes = [ctypes.c_void_p]
    sem = libc.sem_open(f'/fastrtps_port{port}_mutex'.encode(), os.O_CREAT, 0o644, 1)
    assert sem not in (None, ctypes.c_void_p(-1).value), f'sem_open failed: {os.strerror(ctypes.get_errno())}'
    libc.sem_trywait(ctypes.c_void_p(sem))
    libc.sem_close(ctypes.c_void_p(sem))


def _ports(pid):
    with open(f'/proc/{pid}/maps') as fh:
        return sorted({int(m) for m in re.findall(r'/dev/shm/fastrtps_port(\d+)', fh.read())})


def test_a_port_mutex_left_locked_by_a_killed_process(images):
    # what the hang of issue 11 was: with its own port's mutex left locked, Fast DDS's port
    # destructor waits 2 s for it before giving up (measured without the guard: SIGINT -> exit 3.3 s,
    # nothing printed after "tracker ready"); several such ports add up. The guard ends it in time.
    from fishrig_tools.dds_cleanup import clean
    spec = node_specs(images)['tracker']
    for rep in range(2):
        # the ports of the processes killed by the tests above go first: a port that a dead process
        # still counts as open is not removed at exit, so its mutex would never be waited for
        clean(min_age=0.0)
        p = start_node('tracker', spec, f'/sigint_mutex{rep}')
        ports = []
        try:
            wait_for(p, re.escape(READY['tracker']))
            ports = _ports(p.proc.pid)
            assert ports, 'the tracker has no shared-memory port mapped'
            for port in ports:
                _lock_named_mutex(port)
            results = interrupt([p])
            check([p], results)
            dt = results[p.name][0]
            assert FORCED_TEXT in p.output and dt >= 1.0, \
                f'exit after {dt:.2f} s (ports {ports}): no stall on the locked mutex?\n' + p.output
        finally:
            kill_all([p])
            for port in ports:      # else the next opener of the port waits 2 s on it
                _unlink_named_mutex(port)


def _unlink_named_mutex(port):
    try:
        os.unlink(f'/dev/shm/sem.fastrtps_port{port}_mutex')
    except FileNotFoundError:
        pass


# --- tools ---------------------------------------------------------------------------------------
def tool(name, *args, env=None):
    return NodeProcess([str(ROOT / 'tools' / name), *args], env=env,
                       name=f'tools/{name} {" ".join(args[:2])}')


def _blocked_signals(status):
    mask = int(re.search(r'^SigBlk:\s*([0-9a-f]+)$', status, re.M).group(1), 16)
    return {sig for sig in (signal.SIGINT, signal.SIGTERM) if mask & (1 << (sig - 1))}


def test_a_tool_starts_its_interpreter_with_the_stop_signals_blocked():
    # the tools' wrappers (FISHRIG_STOP_EARLY) go through scripts/with-env, which execs the tool with
    # SIGINT and SIGTERM blocked: a Ctrl-C during the interpreter's start-up (site, .pth files, the
    # first imports) stays pending until fish_node.early takes it (CI once got a KeyboardInterrupt
    # traceback from importlib when it was not); the python here stands for the tool's
    probe = [sys.executable, '-S', '-c', "print(open('/proc/self/status').read())"]
    out = subprocess.run([str(ROOT / 'scripts' / 'with-env'), *probe], capture_output=True, text=True,
                         timeout=60, env={**os.environ, 'FISHRIG_STOP_EARLY': '0'})
    assert out.returncode == 0, out.stderr
    assert _blocked_signals(out.stdout) == {signal.SIGINT, signal.SIGTERM}
    env = {k: v for k, v in os.environ.items() if k != 'FISHRIG_STOP_EARLY'}
    out = subprocess.run([str(ROOT / 'scripts' / 'with-env'), *probe], capture_output=True, text=True,
                         timeout=60, env=env)
    assert _blocked_signals(out.stdout) == set()                 # any other command: as usual
    bad = subprocess.run([str(ROOT / 'scripts' / 'with-env'), 'no-such-command-x'], capture_output=True,
                         text=True, timeout=60, env={**os.environ, 'FISHRIG_STOP_EARLY': '0'})
    assert bad.returncode == 127 and 'cannot run no-such-command-x' in bad.stderr
    assert 'Traceback' not in bad.stderr


def test_tools_starting(tmp_path):
    # the signal lands while the tool's interpreter loads its modules or it sets itself up
    bag = tmp_path / 'bag'
    rec = tool('record', '--out', str(bag), '--namespace', '/sigint_tstart', '--duration', '1')
    rec.proc.wait(60)
    assert rec.proc.returncode == 0, rec.output[-2000:]
    cases = [(['graph', 'sim', '--namespace', '/sigint_tstart'], 0),
             (['record', '--out', str(tmp_path / 'r{}'), '--namespace', '/sigint_tstart'], 0),
             (['play', str(bag), '--no-progress', '--namespace', '/sigint_tstart'], 0),
             (['protocol', '--out', str(tmp_path / 'p{}'), '--no-analysis', '--no-progress',
               '--cache-dir', str(tmp_path / 'cache'), '--namespace', '/sigint_tstart'], 130)]
    for rep in range(REPEAT):
        for args, code in cases:
            p = tool(args[0], *[a.format(rep) for a in args[1:]])
            try:
                time.sleep(rng.uniform(0.15, 0.6))
                check([p], interrupt([p]), expected_code=code)
            finally:
                kill_all([p])


def test_graph_tool(tmp_path):
    # starting (nodes still coming up), running; the recorder included (it closes its bag)
    for rep in range(REPEAT):
        g = tool('graph', 'sim', '--namespace', f'/sigint_graph{rep}',
                 '--record', str(tmp_path / f'bag{rep}'))
        try:
            if rep == 0:
                wait_for(g, r'\[graph\] sim: started')
                time.sleep(0.3)                                     # nodes importing / constructing
            else:
                wait_for(g, r'steps=\d+ |q_agent ready')
                time.sleep(rng.uniform(0.5, 2.0))
            check([g], interrupt([g]))
            assert 'killed' not in g.output.split('[graph] stopping')[-1], g.output[-3000:]
        finally:
            stop_graph(g)


def test_record_and_play(tmp_path):
    bag = tmp_path / 'bag'
    # record: idle (no topic yet), then busy (a graph publishing), then with the graph killed
    rec = tool('record', '--out', str(tmp_path / 'idle'), '--namespace', '/sigint_rec0')
    try:
        wait_for(rec, 'record: recording to')
        time.sleep(0.5)
        check([rec], interrupt([rec]))
    finally:
        kill_all([rec])
    g = tool('graph', 'sim', '--namespace', '/sigint_rec1')
    rec = tool('record', '--out', str(bag), '--namespace', '/sigint_rec1', '--use-sim-time',
               '--status-period', '0.5')
    try:
        wait_for(g, r'steps=\d+ ')
        wait_for(rec, r'record: [1-9]\d* messages on')
        check([rec], interrupt([rec]))
        rec2 = tool('record', '--out', str(tmp_path / 'gone'), '--namespace', '/sigint_rec1',
                    '--status-period', '0.5')
        wait_for(rec2, r'record: [1-9]\d* messages on')
        kill_children_of(g)
        time.sleep(0.5)
        check([rec2], interrupt([rec2]))
    finally:
        # the graph respawned the nodes killed above: stopped with Ctrl-C, so they stop with it
        stop_graph(g)
        kill_all([rec])
    # play: holding (--delay), busy (publishing), subscribers gone does not apply (it publishes)
    for args in (('--delay', '30'), ('--rate', '1', '--loop')):
        pl = tool('play', str(bag), '--no-progress', *args, '--namespace', '/sigint_play')
        try:
            wait_for(pl, 'play: playing')
            time.sleep(rng.uniform(0.3, 1.0))
            check([pl], interrupt([pl]))
            assert 'play: stopped (Ctrl-C)' in pl.output, pl.output
        finally:
            kill_all([pl])




def kill_children_of(graph_proc):
    """SIGKILL the node processes of a tools/graph run (not the tool itself)."""
    for pid in child_pids(graph_proc.proc.pid):
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass




def test_nodes_stop_when_the_graph_is_killed(tmp_path):
    # tools/graph SIGKILLed (nothing of it runs to stop its nodes, each in a session of its own):
    # every node and the recorder notice their parent is gone and stop, closing the bag
    g = tool('graph', 'sim', '--namespace', '/sigint_orphan', '--record', str(tmp_path / 'bag'))
    try:
        wait_for(g, r'steps=\d+ ')
        wait_for(g, r'record: strict lockstep participant')
        time.sleep(1.5)                 # some steps recorded
        children = child_pids(g.proc.pid)
        assert len(children) >= 4, children
        os.kill(g.proc.pid, signal.SIGKILL)
        g.proc.wait(5)
        deadline = time.monotonic() + 3 * LIMIT + 1.0
        while any(pid_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [pid for pid in children if pid_alive(pid)], \
            'nodes left running after tools/graph was killed'
    finally:
        for pid in child_pids(g.proc.pid):
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    bag = bagio.read_bag(tmp_path / 'bag')
    # the recorder stopped normally: metadata written, nothing to salvage, steps in it
    assert not bag.truncated and (tmp_path / 'bag' / 'metadata.yaml').exists(), bag.note
    assert bag.message_count > 0


def test_protocol(tmp_path):
    # starting (warm start, graph coming up) and running a phase; an interrupted run exits 130
    for rep, when in enumerate(('starting', 'running')):
        out = tmp_path / f'run{rep}'
        cmd = [str(ROOT / 'tools' / 'protocol'), '--out', str(out), '--steps-scale', '0.02',
               '--warm-start-steps', '2000', '--cache-dir', str(tmp_path / 'cache'), '--no-analysis',
               '--no-progress', '--namespace', f'/sigint_protocol{rep}']
        p = NodeProcess(cmd, name=f'tools/protocol ({when})')
        children = []
        try:
            wait_for(p, 'protocol: starting graph' if when == 'starting' else r'protocol: graph running')
            time.sleep(0.2 if when == 'starting' else rng.uniform(0.5, 1.5))
            children = child_pids(p.proc.pid)
            check([p], interrupt([p]), expected_code=130)
            # its summary line, or the stop guard's forced exit at its deadline (a loaded machine:
            # the graph's nodes still in their imports), which check() allows and counts
            assert 'protocol: interrupted' in p.output or FORCED_TEXT in p.output, p.output[-2000:]
        finally:
            kill_all([p])
        left = [c for c in children if pid_alive(c)]
        assert not left, f'processes of the protocol run left behind: {left}'






if __name__ == '__main__':
    sys.exit(pytest.main([__file__, '-v', '-s']))


def test_the_early_import_loads_nothing_heavy():
    # what runs before the early handler is in place must be quick: fish_node/__init__ is lazy
    code = ('import sys, fish_node.early; '
            'print([m for m in ("rclpy", "numpy", "cv2", "fish_node.main") if m in sys.modules])')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '[]', out
