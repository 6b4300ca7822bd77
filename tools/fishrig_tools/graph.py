"""Start a fishrig node graph: every node its own `ros2 run` process, plus the recorder.

  tools/graph sim                                   # config/graph/sim.yaml, Ctrl-C stops it
  tools/graph sim --set fish_sim.speedup=50 --set q_agent.mode=train
  tools/graph sim --record bags/run1 --duration 120
  tools/graph sim --namespace tank1 & tools/graph sim --namespace tank2   # two tanks, one ROS domain
  tools/graph sim-image --console                   # + the rig console (fish_console; prints its URL)
  tools/graph path/to/my.yaml --print               # show the commands and parameters, run nothing
  tools/graph --list

A configuration (config/graph/<name>.yaml) lists the nodes with package, executable and parameters, and
a global use_sim_time given to every node. Each process's output is printed line by line with its name
in front. Ctrl-C (or SIGTERM) stops the graph: SIGINT to every node, wait until each has published its
last message, SIGINT to the recorder, wait, SIGKILL to stragglers. A process that exits on its own is
reported with its exit code and last log lines and restarted as its supervision says (respawn,
respawn_delay, max_restarts in restart_window; its respawn_env joins its environment from the first
restart on), except one that exits with code 2, a configuration error (a bad parameter or file), which
is reported with its error line and not restarted; a required process down for good stops the others and
the tool exits 1.

Python API (used by tools/protocol):

    from fishrig_tools.graph import start_graph
    with start_graph('sim', overrides={'q_agent.mode': 'train'}, record_dir='out/bag') as g:
        ...; g.check(raise_on_dead=True)      # GraphDied naming the dead process

Modules: graph_config.py (the configuration: checks, overrides, strict lockstep, the console),
supervise.py (the processes and their supervision), this file (start a graph; the CLI).
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import yaml

from fish_node import dds
from fish_node.stop import exit_now

from .cli import RunFailure, UsageError, run_tool
from .dds_cleanup import clean_quietly

# the configuration and the supervision, re-exported: `graph` is the API's one module
from .graph_config import (  # noqa: F401
    CONFIG_DIR,
    CONSOLE_NAME,
    CONSOLE_SUPERVISION,
    CONSOLE_TOKEN_ENV,
    RECORDER_NAME,
    ROOT,
    STATE_PARAMS,
    STRICT,
    STRICT_PARAMS,
    SUPERVISION_DEFAULTS,
    SUPERVISION_KEYS,
    GraphConfigError,
    GraphDied,
    GraphError,
    add_console,
    add_participant,
    apply_overrides,
    available_configs,
    check_graph_namespace,
    config_path,
    env_mapping,
    fill_state_paths,
    load_config,
    node_command,
    prepare_config,
    resolve_strict,
    supervision,
    write_params_file,
)
from .supervise import CONFIG_ERROR, TAIL_LINES, GraphHandle, GraphProcess, respawn_env_for  # noqa: F401

RECORD_TOOL = ROOT / 'tools' / 'record'


def _event_publisher(namespace):
    """A callable that publishes each supervision event on fishrig/events (std_msgs/String, JSON;
    transient local, so a recorder started later still gets them), or None without ROS."""
    try:
        from .events import EventPublisher
        return EventPublisher(namespace)
    except ImportError:
        return None


def _default_log(line, _lock=threading.Lock()):
    with _lock:
        sys.stdout.write(line + '\n')
        sys.stdout.flush()

def console_url(params, token):
    """The URL the console serves (its host and port parameters), with the access token."""
    host = str(params.get('host', '127.0.0.1'))
    host = '127.0.0.1' if host in ('0.0.0.0', '::') else host
    if ':' in host and not host.startswith('['):
        host = f'[{host}]'
    return f"http://{host}:{params.get('port', 8080)}/#token={token}"


def announce_console(url, log, prefix='', timeout=120.0):
    """Log ``console: open URL`` once the console accepts connections (a thread; returns at once).

    The URL is printed only when it works: a browser opened on it right away must not meet a refused
    connection while the console (nice 10, web stack to import) is still starting. A console that
    does not answer within ``timeout`` s is reported with its address instead."""
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    host, port = parts.hostname, parts.port

    def wait():
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with socket.create_connection((host, port), timeout=1.0):
                    log(f'{prefix}console: open {url}')
                    return
            except OSError:
                time.sleep(0.2)
        log(f'{prefix}console: not answering on {host}:{port} after {timeout:g} s (see its log lines)')

    threading.Thread(target=wait, name='console-announce', daemon=True).start()


def start_graph(config_name_or_path, overrides=None, record_dir=None, log=_default_log, exclude=(),
                record_args=(), env=None, namespace='', state_dir=None, respawn=True, console=False,
                supervision_overrides=None, on_event=None):
    """Start a configuration; returns a GraphHandle (raises GraphConfigError on a bad configuration).

    overrides: {'node.param': value} or ['node.param=value']; record_dir: start tools/record
    --out record_dir first (must not exist); log: called with each prefixed output line (None:
    keep only the per-process tail); exclude: node names not to start; env: extra environment;
    namespace: run every node (and the recorder, and the sim clock) under it; state_dir: where nodes
    that respawn keep their state (default: the graph's temporary folder); respawn=False turns
    supervision off (every process is required and never restarted); supervision_overrides: settings
    (respawn_delay, max_restarts, ...) put over every process's own; console: True (or a dict of its
    parameters) adds the rig console under the graph's namespace, with an access token made here
    ($FISHRIG_CONSOLE_TOKEN if set) and given to it in its environment, never as a parameter (the
    recorder stores every node's parameters), so a respawned console keeps the same URL:
    ``handle.console_url``; on_event: called with every supervision event from the first process's
    start on (``handle.on_event``; tools/graph publishes them on fishrig/events)."""
    namespace = check_graph_namespace(namespace)
    config = prepare_config(config_name_or_path, overrides, console, respawn, supervision_overrides)
    unknown = set(exclude) - {n['name'] for n in config['nodes']}
    if unknown:
        raise GraphConfigError(f'cannot exclude unknown node(s) {", ".join(sorted(unknown))}')
    nodes = [n for n in config['nodes'] if n['name'] not in set(exclude)]
    if record_dir is not None and Path(record_dir).exists():
        raise GraphConfigError(f'record folder {record_dir} already exists (the recorder never overwrites '
                               'a bag)')
    env = {**config['env'], **(env or {})}
    # stale Fast DDS shared memory of killed processes stalls start-up and Ctrl-C (dds_cleanup)
    clean_quietly(log=log)
    handle = GraphHandle(config, log)
    handle.namespace = namespace
    handle.on_event = on_event
    console_env = _console_access(handle, nodes, env)
    width = max([len(n['name']) for n in nodes] + [len(RECORDER_NAME)])
    try:
        if record_dir is not None:
            handle.processes[RECORDER_NAME] = _start_recorder(config, record_dir, record_args, namespace,
                                                              env, log, width)
        for node in nodes:
            fill_state_paths(node, state_dir or handle._tmp.name)
            params_file = write_params_file(handle._tmp.name, node, config['use_sim_time'])
            node_env = {**env, **console_env} if node['name'] == CONSOLE_NAME else env
            handle.processes[node['name']] = GraphProcess(node['name'],
                                                          node_command(node, params_file, namespace),
                                                          log, width, node_env, node['supervision'],
                                                          {**config.get('respawn_env', {}),
                                                           **node.get('respawn_env', {})})
    except BaseException:
        handle.stop(timeout=5.0)
        raise
    handle.start_supervisor()
    return handle


def _console_access(handle, nodes, env):
    """The console's environment (its access token) and ``handle.console_url``; {} without a console."""
    handle.console_url = None
    console = next((n for n in nodes if n['name'] == CONSOLE_NAME), None)
    if console is None:
        return {}
    token = os.environ.get(CONSOLE_TOKEN_ENV) or env.get(CONSOLE_TOKEN_ENV) or secrets.token_urlsafe(24)
    handle.console_url = console_url(console['parameters'], token)
    return {CONSOLE_TOKEN_ENV: token}


def _start_recorder(config, record_dir, record_args, namespace, env, log, width):
    """tools/record as a supervised process of the graph (in strict lockstep, one of its participants)."""
    # --append: a recorder the supervisor restarts continues the same bag in a new file
    cmd = [str(RECORD_TOOL), '--out', str(record_dir), '--append']
    if config['use_sim_time']:
        cmd.append('--use-sim-time')
    if namespace:
        cmd += ['--namespace', namespace]
    if config['strict']:
        # the recorder is in the handshake: the clock never runs ahead of it (nothing lost to a
        # slow recorder, to its start, or while it restarts)
        cmd.append('--lockstep')
        add_participant(config, 'record')
    cmd += config['record']['args'] + list(record_args)
    rec_respawn_env = {**config.get('respawn_env', {}), **config['record'].get('respawn_env', {})}
    if '--images' in cmd and dds.ENV_PROFILE in rec_respawn_env:
        # camera frames need shared memory: a recorder of images restarts on the profile it had
        del rec_respawn_env[dds.ENV_PROFILE]
        if log is not None:
            log('[graph] the recorder records images: a restart keeps its Fast DDS profile '
                '(respawn_env without FASTRTPS_DEFAULT_PROFILES_FILE)')
    return GraphProcess(RECORDER_NAME, cmd, log, width, env, config['record']['supervision'], rec_respawn_env)


# --- command line ----------------------------------------------------------------------------
def build_parser():
    parser = argparse.ArgumentParser(prog='tools/graph', description=__doc__.split('Python API')[0].strip(),
                                     epilog='Configurations: ' + (', '.join(available_configs()) or 'none'),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('config', nargs='?', help='configuration name (config/graph/NAME.yaml) or YAML path')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='override a node parameter (repeatable; VALUE read as YAML); use_sim_time=BOOL')
    parser.add_argument('--record', metavar='DIR', help='also run tools/record --out DIR')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='run the whole graph under NS (topics /NS/agent/step ..., its own /NS/clock), '
                             'so several tanks share one ROS domain')
    parser.add_argument('--foxglove', type=int, nargs='?', const=8765, default=None, metavar='PORT',
                        help='also run fish_foxglove foxglove_node on ws://127.0.0.1:PORT (default 8765)')
    parser.add_argument('--console', action='store_true',
                        help='also run the rig console (fish_console) under the graph\'s namespace, '
                             'supervised; it prints its URL with the access token '
                             '(http://127.0.0.1:8080/#token=...; --set fish_console.port=N etc.)')
    parser.add_argument('--without', action='append', default=[], metavar='NODE', help='do not start NODE')
    parser.add_argument('--no-respawn', action='store_true',
                        help='supervision off: the first process to die ends the graph (as without respawn)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many wall seconds (0 = Ctrl-C)')
    parser.add_argument('--stop-timeout', type=float, default=10.0,
                        help='seconds to wait after SIGINT before SIGKILL (default 10)')
    parser.add_argument('--print', dest='dry_run', action='store_true',
                        help='print commands and parameters, run nothing')
    parser.add_argument('--list', action='store_true', help='list the configurations')
    return parser


def list_configs():
    for name in available_configs():
        desc = ''
        try:
            desc = load_config(name)['description'].strip().splitlines()[0]
        except (GraphError, IndexError):
            pass
        print(f'{name:12s} {desc}')


def print_config(args):
    """--print: each node's command and parameter file, as they would run."""
    config = prepare_config(args.config, args.overrides, args.console)
    namespace = check_graph_namespace(args.namespace)
    print(f"# {config['path']} (use_sim_time: {str(config['use_sim_time']).lower()})")
    for node in config['nodes']:
        if node['name'] in args.without:
            continue
        print(' '.join(node_command(node, f"<{node['name']}.params.yaml>", namespace)))
        print(yaml.safe_dump({'/**': {'ros__parameters': {**node['parameters'],
                                                          'use_sim_time': config['use_sim_time']}}},
                             sort_keys=False).rstrip())


def add_foxglove(handle, port):
    """Foxglove live next to the graph (fish_foxglove README), not supervised."""
    fox = {'name': 'foxglove', 'package': 'fish_foxglove', 'executable': 'foxglove_node', 'args': [],
           'parameters': {'port': port}}
    cmd = node_command(fox, write_params_file(handle._tmp.name, fox, handle.config['use_sim_time']),
                       handle.namespace)
    handle.processes['foxglove'] = GraphProcess('foxglove', cmd, _default_log, 20, handle.config['env'])


def run_graph(args):
    """Start the graph, run it until a required process is down for good, Ctrl-C/SIGTERM or --duration,
    stop it; RunFailure when a process died or had to be killed."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    # the events publisher first: a process that dies at once (a configuration error) is on the topic too
    events = _event_publisher(check_graph_namespace(args.namespace))
    try:
        handle = start_graph(args.config, args.overrides, args.record, exclude=args.without,
                             namespace=args.namespace, respawn=not args.no_respawn, console=args.console,
                             on_event=events)
    except BaseException:
        if events is not None:
            events.close()
        raise
    if args.foxglove is not None:
        add_foxglove(handle, args.foxglove)
    names = ', '.join(f'{n} (pid {p.pid})' for n, p in handle.processes.items())
    _default_log(f"[graph] {Path(handle.config['path']).stem}: started {names}; Ctrl-C stops")
    if handle.console_url:
        announce_console(handle.console_url, _default_log, '[graph] ')
    t0 = time.monotonic()
    dead = handle.wait(timeout=args.duration or None, stop_event=stop)
    for p in dead:
        _default_log('[graph] ' + p.report())
    reason = 'a process died' if dead else ('Ctrl-C' if stop.is_set() else f'--duration {args.duration:g} s')
    _default_log(f'[graph] stopping ({reason})')
    result = handle.stop(timeout=args.stop_timeout)
    if handle.on_event is not None:
        handle.on_event.close()
    killed = [n for n, (_, k) in result.items() if k]
    codes = ', '.join(f'{n}={c}' for n, (c, _) in result.items())
    _default_log(f'[graph] stopped after {time.monotonic() - t0:.1f} s: exit codes {codes}'
                 + (f'; killed: {", ".join(killed)}' if killed else ''))
    if dead:
        raise RunFailure(f'{", ".join(p.name for p in dead)} died ({dead[0].describe_exit()})'
                         + (f': {dead[0].error_line()}' if dead[0].returncode == CONFIG_ERROR else ''))
    if killed:
        raise RunFailure(f'{", ".join(killed)} had to be killed')


def body(args):
    if args.list:
        return list_configs()
    if not args.config:
        build_parser().print_usage(sys.stderr)
        raise UsageError('give a configuration name (see --list)')
    return print_config(args) if args.dry_run else run_graph(args)


def main(argv=None):
    return run_tool('tools/graph', build_parser(), body, argv)


if __name__ == '__main__':
    exit_now(main())     # the run's files are closed: skip Fast DDS's teardown at exit
