"""tools/graph: configuration handling (pure), and the real `sim` graph started, killed, stopped."""

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from fishrig_tools import graph

ROOT = Path(__file__).resolve().parents[2]
TOOL = str(ROOT / 'tools' / 'graph')
NODES = ('fish_sim', 'virtual_fish_display', 'q_agent')


def test_sim_config_and_overrides():
    cfg = graph.load_config('sim')
    assert [n['name'] for n in cfg['nodes']] == list(NODES) and cfg['use_sim_time'] is True
    sim = cfg['nodes'][0]['parameters']
    assert sim['publish_clock'] is True and sim['output'] == 'centroid'
    graph.apply_overrides(cfg, ['fish_sim.speedup=50', 'q_agent.mode=train', 'use_sim_time=false',
                                'virtual_fish_display.offsets=[0.1, 0.0, -0.1, 0.0]'])
    assert sim['speedup'] == 50.0 and isinstance(sim['speedup'], float)     # int -> float (ROS is strict)
    assert cfg['nodes'][2]['parameters']['mode'] == 'train' and cfg['use_sim_time'] is False
    assert cfg['nodes'][1]['parameters']['offsets'] == [0.1, 0.0, -0.1, 0.0]
    with pytest.raises(graph.GraphError, match='NODE one of fish_sim'):
        graph.apply_overrides(cfg, ['camera.fps=3'])
    with pytest.raises(graph.GraphError, match='NODE.PARAM=VALUE'):
        graph.apply_overrides(cfg, ['speedup'])
    with pytest.raises(graph.GraphError, match="unknown graph configuration 'nope'.*sim"):
        graph.load_config('nope')


def test_the_console_url_is_announced_once_the_console_accepts_connections():
    import socket

    lines = []
    probe = socket.socket()
    probe.bind(('127.0.0.1', 0))
    port = probe.getsockname()[1]
    probe.close()                                   # a port nobody listens on yet
    url = f'http://127.0.0.1:{port}/#token=abc'
    graph.announce_console(url, lines.append, '[graph] ', timeout=20.0)
    time.sleep(1.0)
    assert lines == []                              # not while the connection would be refused
    server = socket.create_server(('127.0.0.1', port))
    try:
        deadline = time.monotonic() + 10
        while not lines and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lines == [f'[graph] console: open {url}']
    finally:
        server.close()

    late = []
    graph.announce_console(url, late.append, 'protocol: ', timeout=0.5)
    deadline = time.monotonic() + 10
    while not late and time.monotonic() < deadline:
        time.sleep(0.05)
    assert late == [f'protocol: console: not answering on 127.0.0.1:{port} after 0.5 s (see its log lines)']


def test_respawn_env_is_the_sims_udp_profile_and_leaves_a_users_own_profile_alone(tmp_path):
    udp = str(graph.ROOT / 'config' / 'dds' / 'fastdds_udp.xml')
    assert graph.load_config('sim')['respawn_env'] == {'FASTRTPS_DEFAULT_PROFILES_FILE': udp}
    for name in ('sim-image', 'rig'):                              # camera frames need shared memory:
        cfg = graph.load_config(name)                               # only the agent and the recorder
        assert cfg['respawn_env'] == {}
        assert cfg['record']['respawn_env'] == {'FASTRTPS_DEFAULT_PROFILES_FILE': udp}
        assert [n['name'] for n in cfg['nodes'] if n['respawn_env']] == ['q_agent'], name
    wanted = {'FASTRTPS_DEFAULT_PROFILES_FILE': udp, 'OTHER': '1'}
    ours = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(graph.ROOT / 'config' / 'dds' / 'fastdds.xml')}
    assert graph.respawn_env_for(ours, wanted) == wanted
    assert graph.respawn_env_for({}, wanted) == wanted
    own = tmp_path / 'mine.xml'
    own.write_text('<profiles/>')
    assert graph.respawn_env_for({'FASTRTPS_DEFAULT_PROFILES_FILE': str(own)}, wanted) == {'OTHER': '1'}


def test_bad_config_files(tmp_path):
    bad = tmp_path / 'bad.yaml'
    for text, msg in [('nodes: []', 'non-empty list'), ('nodes: [{package: x}]', 'executable'),
                      ('nodes: [{package: a, executable: b}, {package: a, executable: c}]', 'used twice'),
                      ('nodez: 1', 'non-empty list'),
                      ('nodes: [{package: a, executable: b, param: 1}]', 'unknown keys'),
                      ('nodes: [{package: a, executable: b}]\nrespawn_env: [1]',
                       'respawn_env must be a mapping'),
                      ('nodes: [{package: a, executable: b, respawn_env: x}]', 'respawn_env of a must be')]:
        bad.write_text(text)
        with pytest.raises(graph.GraphError, match=msg):
            graph.load_config(bad)


@pytest.mark.graph
def test_api_reports_a_node_that_dies_at_start(tmp_path):
    cfg = tmp_path / 'g.yaml'
    cfg.write_text('use_sim_time: false\nnodes:\n'
                   '  - {name: sim, package: fish_sim, executable: sim_node, parameters: {p_ignore: 2.0}}\n')
    lines = []
    with graph.start_graph(cfg, log=lines.append) as g:
        assert set(g.processes) == {'sim'}
        dead = g.wait(timeout=30)
        assert [p.name for p in dead] == ['sim']
        with pytest.raises(graph.GraphError,
                           match=r'(?s)process sim died: exit code 2.*bad parameter p_ignore'):
            g.check(raise_on_dead=True)
    assert any(line.startswith('[sim]') and 'p_ignore' in line for line in lines)


def _supervised(name, script, **sup):
    """A real process of the shell under the graph's supervision (fast: no ROS to start)."""
    settings = {**graph.SUPERVISION_DEFAULTS, 'respawn': True, 'respawn_delay': 0.1, **sup}
    return graph.GraphProcess(name, ['sh', '-c', script], None, 10, sup=settings)


def _supervise_until(handle, done, timeout=10.0):
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        handle.supervise()
        time.sleep(0.05)
    assert done(), handle.events


def test_a_configuration_error_is_not_respawned_a_crash_is():
    handle = graph.GraphHandle({'path': 'test'}, log=None)
    sent = []
    handle.on_event = sent.append                      # what tools/graph publishes on fishrig/events
    line = 'echo starting; echo "[ERROR] [1797860930.962] [bad]: bad parameter x: must be > 0"; exit 2'
    handle.processes = {'bad': _supervised('bad', line, required=False),
                        'worse': _supervised('worse', line),
                        'crash': _supervised('crash', 'exit 1', max_restarts=2)}
    try:
        _supervise_until(handle, lambda: all(p.given_up for p in handle.processes.values()))
        time.sleep(0.3)
        handle.supervise()
        for name in ('bad', 'worse'):
            p = handle.processes[name]
            assert p.starts == 1                                   # never restarted
            evs = [e for e in handle.events if e['process'] == name]
            assert [e['kind'] for e in evs] == ['died', 'gave_up']
            assert evs[0]['code'] == 2 and evs[0]['exit'] == 'exit code 2: a configuration error'
            assert evs[1]['error'] == '[bad]: bad parameter x: must be > 0'
            assert evs[1]['why'].startswith('configuration error (exit code 2): [bad]: bad parameter x')
        assert 'not required: the graph runs on' in [e for e in handle.events
                                                     if e['process'] == 'bad'][1]['why']
        assert [p.name for p in handle.check()] == ['worse', 'crash']   # the required ones end the run
        crash = [e['kind'] for e in handle.events if e['process'] == 'crash']
        assert crash == ['died', 'respawning', 'restarted'] * 2 + ['died', 'gave_up']   # exit 1: respawned
        assert handle.processes['crash'].starts == 3
        assert sent == handle.events
    finally:
        handle.stop(timeout=2.0)


def test_the_recorder_stops_once_the_nodes_have_published_their_last_message(tmp_path):
    # 'slow' closes its release pipe on SIGINT and then lingers 1.5 s (a DDS teardown that hangs until
    # the node's deadline); 'plain' never touches the pipe and exits 0.2 s after its SIGINT. The
    # recorder must be signalled once both are done publishing: after plain's exit, before slow's
    stamps = tmp_path / 'stamps'
    (tmp_path / 'slow.py').write_text(f"""import os, signal, sys, time
def note(what):
    with open({str(stamps)!r}, 'a') as fh:
        fh.write(f'{{what}} {{time.time()}}\\n')
def stop(*_):
    os.close(int(os.environ['FISHRIG_RELEASE_FD']))
    note('released')
    time.sleep(1.5)
    note('slow_exit')
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
note('ready')
while True:
    time.sleep(0.05)
""")
    note = f'echo "$0 $(date +%s.%N)" >> {stamps}'
    loop = 'INT; ' + note.replace('$0', 'ready') + '; while :; do sleep 0.05; done'
    plain = "trap 'sleep 0.2; " + note.replace('$0', 'plain_exit') + "; exit 0' " + loop
    rec = "trap '" + note.replace('$0', 'recorder_sigint') + "; exit 0' " + loop
    handle = graph.GraphHandle({'path': 'test'}, log=None)
    handle.processes = {'slow': _supervised('slow', f'exec python3 {tmp_path / "slow.py"}'),
                        'plain': _supervised('plain', plain),
                        graph.RECORDER_NAME: _supervised(graph.RECORDER_NAME, rec)}
    end = time.monotonic() + 20
    while time.monotonic() < end and (not stamps.exists() or stamps.read_text().count('ready') < 3):
        time.sleep(0.05)
    result = handle.stop(timeout=5.0)
    assert result == {'plain': (0, False), 'slow': (0, False), graph.RECORDER_NAME: (0, False)}
    t = {name: float(at) for name, at in (line.split() for line in stamps.read_text().splitlines())}
    assert t['released'] < t['recorder_sigint'] < t['slow_exit'] - 1.0, t
    assert t['plain_exit'] <= t['recorder_sigint'], t


@pytest.mark.graph
def test_cli_ends_the_run_on_a_required_nodes_configuration_error_without_respawning_it(processes, tmp_path):
    cfg = tmp_path / 'g.yaml'
    cfg.write_text('use_sim_time: false\nnodes:\n'
                   '  - {name: sim, package: fish_sim, executable: sim_node, parameters: {p_ignore: 2.0},'
                   ' respawn: true, respawn_delay: 0.1}\n')
    proc = processes.start([TOOL, str(cfg)], name='tools/graph')
    assert proc.proc.wait(60) == 1, proc.output
    out = proc.output
    assert 'sim gave_up: configuration error (exit code 2): [fish_sim]: bad parameter p_ignore' in out, out
    assert 'sim respawning' not in out and 'sim restarted' not in out
    assert re.search(r'tools/graph: sim died \(exit code 2: a configuration error\): '
                     r'\[fish_sim\]: bad parameter p_ignore', out), out


def _pids(output):
    return {name: int(pid) for name, pid in re.findall(r'(\w+) \(pid (\d+)\)', output)}


def _dds_profile(pid):
    env = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    return next(e.split(b'=', 1)[1].decode() for e in env if e.startswith(b'FASTRTPS_DEFAULT_PROFILES_FILE='))


def _pids_of_command(*words):
    """Live processes with all these words in their command line."""
    out = []
    for d in Path('/proc').iterdir():
        try:
            cmd = (d / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if d.name.isdigit() and all(w.encode() in cmd for w in words):
            out.append(int(d.name))
    return out


def _wait_ready(proc):
    for name in NODES:
        proc.wait_for_output(f'[{name}]', timeout=30)
        proc.wait_for_output(f'{name} ready', timeout=30)


def _gone(pid, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_cli_starts_sim_prefixes_logs_records_and_stops_cleanly_on_sigint(processes, tmp_path):
    bag = tmp_path / 'bag'
    proc = processes.start([TOOL, 'sim', '--set', 'q_agent.log_every=20', '--set', 'fish_sim.speedup=10',
                            '--record', str(bag)], name='tools/graph')
    _wait_ready(proc)
    proc.wait_for_output('steps=20', timeout=30)         # the agent steps on the sim's clock
    assert re.search(r'^\[q_agent\]\s+\[INFO\].*steps=20', proc.output, re.M)
    pids = _pids(proc.output.split('Ctrl-C stops')[0])
    assert set(pids) == {*NODES, 'record'}
    proc.send_signal(signal.SIGINT)                           # what Ctrl-C in the terminal does
    assert proc.proc.wait(40) == 0, proc.output
    assert re.search(r'exit codes (\w+=0, ){3}record=0', proc.output), proc.output
    assert all(_gone(pid) for pid in pids.values())
    assert (bag / 'metadata.yaml').is_file()


def test_cli_reports_a_killed_process_with_its_exit_code(processes):
    proc = processes.start([TOOL, 'sim', '--set', 'fish_sim.speedup=5', '--no-respawn'], name='tools/graph')
    _wait_ready(proc)
    pids = _pids(proc.output.split('Ctrl-C stops')[0])
    os.kill(pids['virtual_fish_display'], signal.SIGKILL)
    assert proc.proc.wait(40) == 1
    out = proc.output
    assert 'process virtual_fish_display died: killed by SIGKILL (exit code -9)' in out
    assert 'last' in out and 'virtual_fish_display ready' in out.split('died:')[1]   # its last log lines
    assert 'tools/graph: virtual_fish_display died' in out
    assert all(_gone(pids[n]) for n in ('fish_sim', 'q_agent'))


def test_strict_lockstep_recorder_misses_no_step_at_its_start_or_while_it_restarts(processes, tmp_path):
    # strict lockstep: tools/graph makes the recorder a participant, so the clock waits for it
    bag = tmp_path / 'bag'
    proc = processes.start([TOOL, 'sim', '--record', str(bag), '--set', 'q_agent.mode=train',
                            '--set', 'q_agent.log_every=20'], name='tools/graph')
    _wait_ready(proc)
    proc.wait_for_output("participant 'record'", timeout=30)
    pids = _pids(proc.output.split('Ctrl-C stops')[0])
    time.sleep(2.0)
    assert _dds_profile(pids['record']).endswith('config/dds/fastdds.xml')    # first start: shared memory
    os.kill(pids['record'], signal.SIGKILL)
    proc.wait_for_output('record restarted', timeout=30)
    proc.wait_for_output('continuing', timeout=30)
    # the restart runs on the sim configuration's respawn_env: UDP only (a stale shared-memory port of
    # the killed one cannot leave it deaf); it still hears and answers the others, as the bag shows
    assert 'record restarted (with its respawn_env: FASTRTPS_DEFAULT_PROFILES_FILE)' in proc.output
    again = [pid for pid in _pids_of_command('fishrig_tools.record', str(bag)) if pid != pids['record']]
    assert len(again) == 1 and _dds_profile(again[0]).endswith('config/dds/fastdds_udp.xml')
    proc.wait_for_output(' steps=60 ', timeout=60)          # well past the restart (not a wall time:
    proc.send_signal(signal.SIGINT)                         # a loaded machine steps slower)
    assert proc.proc.wait(40) == 0, proc.output

    from fishrig_tools import bagio
    b = bagio.read_bag(bag)
    assert not b.truncated, f'{b.note}\n{proc.output[-3000:]}'  # the restarted recorder joined its part
    steps = [m for _, m in b.deserialize('/agent/step')]
    t = [m.header.stamp.sec for m in steps]
    assert len(t) > 50 and t == list(range(1, 1 + len(t))), t     # from the first boundary, each once
    assert [m.step for m in steps] == list(range(len(steps)))   # the agent ran on: nothing lost, none twice


def test_supervision_restarts_a_killed_node_which_comes_back_where_it_was(processes, tmp_path):
    # strict lockstep (the sim default): the clock waits while the agent is down, so no boundary is lost
    bag = tmp_path / 'bag'
    proc = processes.start([TOOL, 'sim', '--record', str(bag), '--set', 'q_agent.mode=train',
                            '--set', 'q_agent.checkpoint_every=10'], name='tools/graph')
    _wait_ready(proc)
    pids = _pids(proc.output.split('Ctrl-C stops')[0])
    # killed once it has trained (and so checkpointed, every 10 updates): a loaded machine may take
    # seconds to the first step
    proc.wait_for_output('train_done=100 ', timeout=90)
    os.kill(pids['q_agent'], signal.SIGKILL)
    proc.wait_for_output('q_agent died (killed by SIGKILL (exit code -9))', timeout=30)
    proc.wait_for_output('q_agent restarted', timeout=30)
    proc.wait_for_output('resumed: run 1 of this checkpoint', timeout=30)
    time.sleep(3.0)
    assert proc.proc.poll() is None, proc.output                 # the graph runs on
    proc.send_signal(signal.SIGINT)
    assert proc.proc.wait(40) == 0, proc.output

    from fishrig_tools import bagio
    b = bagio.read_bag(bag)
    events = [json.loads(m.data) for _, m in b.deserialize('/fishrig/events')]
    assert [e['kind'] for e in events if e['process'] == 'q_agent'][:3] == ['died', 'respawning', 'restarted']
    steps = [m for _, m in b.deserialize('/agent/step')]
    t = [m.header.stamp.sec for m in steps]
    # the recorder is in the handshake: the bag has every boundary from the first, once
    assert t == list(range(1, 1 + len(t))), t
    idx = [m.step for m in steps]
    gaps = [b - a for a, b in zip(idx, idx[1:])]
    # step numbers never repeat; at most one is skipped: the agent saves its state before it announces
    # a step, so one killed in between steps again on that boundary under the next number
    assert all(g >= 1 for g in gaps) and sum(g - 1 for g in gaps) <= 1, idx
    assert sum(1 for m in steps if not m.learned) <= 2           # the first step, and the one after the gap


def test_console_flag_adds_a_supervised_console_with_the_trackers_files(capsys):
    cfg = graph.add_console(graph.load_config('sim-image'))
    con = cfg['nodes'][-1]
    assert (con['name'], con['package'], con['executable']) == \
        ('fish_console', 'fish_console', 'console_node')
    assert con['parameters'] == {'calibration_file': 'config/calibration.yaml',
                                 'background_file': 'config/sim/background.png',
                                 'lut_file': 'config/sim/classifier_lut.npz'}
    assert con['supervision']['respawn'] is True and con['supervision']['required'] is False
    graph.apply_overrides(cfg, ['fish_console.port=8099'])
    assert con['parameters']['port'] == 8099
    assert graph.add_console(cfg) is cfg and sum(n['name'] == 'fish_console' for n in cfg['nodes']) == 1
    assert graph.add_console(graph.load_config('sim'))['nodes'][-1]['parameters'] == {}   # no tracker
    assert graph.console_url({'port': 8099, 'host': '0.0.0.0'}, 'tok') == 'http://127.0.0.1:8099/#token=tok'
    assert graph.main(['sim-image', '--console', '--namespace', 'tank3', '--print']) == 0
    out = capsys.readouterr().out
    assert 'ros2 run fish_console console_node' in out and '__ns:=/tank3' in out
    assert 'token' not in out.split('fish_console console_node')[1]       # never a parameter
    assert graph.main(['sim', '--print']) == 0 and 'fish_console' not in capsys.readouterr().out


def _http(url, data=None, token=None):
    import urllib.error
    import urllib.request
    headers = {'Content-Type': 'application/json', **({'X-Fishrig-Token': token} if token else {})}
    req = urllib.request.Request(url, data=None if data is None else json.dumps(data).encode(),
                                 headers=headers, method='GET' if data is None else 'POST')
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b'{}')
    except OSError:
        return None, {}


def _wait_state(base, pred, timeout=60):
    deadline = time.monotonic() + timeout
    state = None
    while time.monotonic() < deadline:
        code, state = _http(base + '/api/state')
        if code == 200 and pred(state):
            return state
        time.sleep(0.3)
    raise AssertionError(f'console state never matched: {json.dumps(state)[:600]}')


def test_cli_console_under_a_namespace_prints_its_url_and_respawns_with_it(processes):
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    proc = processes.start([TOOL, 'sim', '--namespace', 'tank7', '--console',
                            '--set', f'fish_console.port={port}', '--set', 'fish_sim.speedup=10'],
                           name='tools/graph')
    _wait_ready(proc)
    proc.wait_for_output('[graph] console: open', timeout=60)       # printed once the console answers
    m = re.search(r'\[graph\] console: open (http://127\.0\.0\.1:(\d+)/#token=(\S+))', proc.output)
    assert m and int(m.group(2)) == port, proc.output
    base, token = f'http://127.0.0.1:{port}', m.group(3)
    # the tank list comes from the console's periodic graph discovery, maybe after the first step
    _wait_state(base, lambda s: s['step'] is not None and s['namespace'] == '/tank7'
                and '/tank7' in s['tanks'])
    assert token not in proc.output.split('[graph] console: open')[0]    # nobody else printed it
    # the console dies: the supervisor restarts it; the same URL (port, token) works again, the graph runs on
    pids = _pids(proc.output.split('Ctrl-C stops')[0])
    os.kill(pids['fish_console'], signal.SIGKILL)
    proc.wait_for_output('fish_console restarted', timeout=30)
    # the console runs at nice 10: on a loaded machine the restarted one is slow to see a step
    state = _wait_state(base, lambda s: s['step'] is not None, timeout=150)
    n0 = state['step']['step']
    assert _http(base + '/api/mode', {'mode': 'stay_at_edge'})[0] == 403          # read-only without it
    code, body = _http(base + '/api/mode', {'mode': 'stay_at_edge'}, token)
    assert code == 200, body
    _wait_state(base, lambda s: s['step']['step'] > n0 and s['step']['mode'] == 'stay_at_edge')
    assert proc.proc.poll() is None, proc.output
    proc.send_signal(signal.SIGINT)
    assert proc.proc.wait(40) == 0, proc.output
