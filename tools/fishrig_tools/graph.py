"""Start a fishrig node graph: every node its own `ros2 run` process, plus the recorder.

  tools/graph sim                                   # config/graph/sim.yaml, Ctrl-C stops it
  tools/graph sim --set fish_sim.speedup=50 --set q_agent.mode=train
  tools/graph sim --record bags/run1 --duration 120
  tools/graph sim --namespace tank1 & tools/graph sim --namespace tank2   # two tanks, one ROS domain
  tools/graph sim-image --console                   # + the rig console (fish_console; prints its URL)
  tools/graph path/to/my.yaml --print               # show the commands and parameters, run nothing
  tools/graph --list

A configuration (config/graph/<name>.yaml) lists the nodes with package, executable and parameters,
and a global use_sim_time given to every node. Each process's output is printed line by line with
its name in front. Ctrl-C (or SIGTERM) stops the graph: SIGINT to every node, wait, SIGINT to the
recorder, wait, SIGKILL to stragglers. A process that exits on its own is reported with its exit
code and last log lines and restarted as its supervision says (respawn, respawn_delay, max_restarts
in restart_window; its respawn_env joins its environment from the first restart on); a required
process down for good stops the others and the tool exits 1.

Python API (used by tools/protocol):

    from fishrig_tools.graph import start_graph
    with start_graph('sim', overrides={'q_agent.mode': 'train'}, record_dir='out/bag') as g:
        ...; g.check(raise_on_dead=True)      # GraphError naming the dead process
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import yaml

from fish_core.topics import normalize_namespace
from fish_node import dds
from fish_node.stop import PARENT_ENV

from .cli import UsageError, namespace_ros_args, parse_set
from .dds_cleanup import clean_quietly

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = ROOT / 'config' / 'graph'
RECORD_TOOL = ROOT / 'tools' / 'record'
RECORDER_NAME = 'record'
TAIL_LINES = 40


class GraphError(RuntimeError):
    """A configuration that cannot be started, or a graph process that died (message says which)."""


# --- supervision (as ros2 launch's respawn / required) ------------------------------------------
SUPERVISION_KEYS = ('respawn', 'respawn_delay', 'max_restarts', 'restart_window', 'required')
SUPERVISION_DEFAULTS = {'respawn': False, 'respawn_delay': 1.0, 'max_restarts': 5, 'restart_window': 300.0,
                        'required': True}


def supervision(entry, where):
    """The supervision settings of a node (or the recorder) entry, checked, defaults filled in:
    respawn (restart it when it exits unasked), respawn_delay (s before the restart), max_restarts
    within restart_window (s; more restarts give up on it), required (its loss, for good, ends the
    run; a node that is not required may stay down)."""
    out = dict(SUPERVISION_DEFAULTS)
    for key in SUPERVISION_KEYS:
        if key not in entry:
            continue
        value = entry[key]
        default = SUPERVISION_DEFAULTS[key]
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0
        if not ok:
            raise GraphError(f'{where}: {key} must be {type(default).__name__} >= 0, got {value!r}')
        out[key] = type(default)(value) if not isinstance(default, bool) else value
    return out


# --- configuration ---------------------------------------------------------------------------
def config_path(name_or_path):
    """A config name (`sim` -> config/graph/sim.yaml) or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or p.is_file():
        if not p.is_file():
            raise GraphError(f'graph configuration file {p} does not exist')
        return p
    p = CONFIG_DIR / f'{name_or_path}.yaml'
    if not p.is_file():
        raise GraphError(f'unknown graph configuration {name_or_path!r} (available: '
                         f'{", ".join(available_configs()) or "none"}; or give a path to a .yaml file)')
    return p


def available_configs():
    return sorted(p.stem for p in CONFIG_DIR.glob('*.yaml')) if CONFIG_DIR.is_dir() else []


def load_config(name_or_path):
    """Read and check a configuration -> dict with `nodes` (list of dicts with name, package,
    executable, parameters, args), `use_sim_time`, `record` ({'args': [...]}), `description`."""
    path = config_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError, UnicodeDecodeError, RecursionError) as err:
        raise GraphError(f'cannot read graph configuration {path}: {err}') from None
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or not data['nodes']:
        raise GraphError(f'graph configuration {path} must be a mapping with a non-empty list `nodes`')
    unknown = set(data) - {'description', 'use_sim_time', 'nodes', 'record', 'env', 'respawn_env'}
    if unknown:
        raise GraphError(f'graph configuration {path}: unknown keys {", ".join(sorted(unknown))}')
    nodes, names = [], set()
    for i, node in enumerate(data['nodes']):
        if not isinstance(node, dict) or not node.get('package') or not node.get('executable'):
            raise GraphError(f'graph configuration {path}: node #{i + 1} needs `package` and `executable`')
        bad = set(node) - {'name', 'package', 'executable', 'parameters', 'args', 'respawn_env',
                           *SUPERVISION_KEYS}
        if bad:
            raise GraphError(f'graph configuration {path}: node #{i + 1} has unknown keys '
                             f'{", ".join(sorted(bad))}')
        name = str(node.get('name') or node['package'])
        if name in names or name == RECORDER_NAME:
            raise GraphError(f'graph configuration {path}: node name {name!r} is used twice (or reserved)')
        names.add(name)
        params = node.get('parameters') or {}
        if not isinstance(params, dict):
            raise GraphError(f'graph configuration {path}: parameters of {name} must be a mapping')
        args = node.get('args') or []
        if not isinstance(args, list):
            raise GraphError(f'graph configuration {path}: args of {name} must be a list')
        nodes.append(dict(name=name, package=str(node['package']), executable=str(node['executable']),
                          parameters=dict(params), args=[str(a) for a in args],
                          supervision=supervision(node, f'graph configuration {path}: node {name}'),
                          respawn_env=env_mapping(node.get('respawn_env'),
                                                  f'graph configuration {path}: respawn_env of {name}')))
    record = data.get('record') or {}
    if not isinstance(record, dict) or set(record) - {'args', 'respawn_env', *SUPERVISION_KEYS} \
            or not isinstance(record.get('args') or [], list):
        raise GraphError(f'graph configuration {path}: record must be a mapping of a list `args`, '
                         f'respawn_env and {", ".join(SUPERVISION_KEYS)}')
    if not isinstance(data.get('use_sim_time', False), bool):
        raise GraphError(f'graph configuration {path}: use_sim_time must be true or false')
    envs = {key: env_mapping(data.get(key), f'graph configuration {path}: {key}')
            for key in ('env', 'respawn_env')}
    return dict(path=str(path), description=data.get('description', ''),
                use_sim_time=bool(data.get('use_sim_time', False)), nodes=nodes,
                record=dict(args=[str(a) for a in (record.get('args') or [])],
                            supervision=supervision(record, f'graph configuration {path}: record'),
                            respawn_env=env_mapping(record.get('respawn_env'),
                                                    f'graph configuration {path}: respawn_env of record')),
                env=envs['env'], respawn_env=envs['respawn_env'])


def env_mapping(value, what):
    """An `env` / `respawn_env` entry: NAME: value, with $FISHRIG_ROOT (and other variables) expanded,
    so configurations can name files of the checkout."""
    value = value or {}
    if not isinstance(value, dict):
        raise GraphError(f'{what} must be a mapping NAME: value')
    return {str(k): os.path.expandvars(str(v).replace('$FISHRIG_ROOT', str(ROOT))) for k, v in value.items()}


def apply_overrides(config, overrides):
    """Overrides {'node.param': value} or ['node.param=value', ...] (+ 'use_sim_time'). An integer
    given for a parameter the configuration holds as a float becomes a float (ROS is strict)."""
    if not overrides:
        return config
    try:
        items = overrides.items() if isinstance(overrides, dict) else [parse_set(o) for o in overrides]
    except UsageError as err:
        raise GraphError(str(err)) from None
    by_name = {n['name']: n for n in config['nodes']}
    for key, value in items:
        if key == 'use_sim_time':
            config['use_sim_time'] = bool(value)
            continue
        node_name, _, param = key.partition('.')
        if not param or node_name not in by_name:
            raise GraphError(f'--set {key}: expected NODE.PARAM with NODE one of {", ".join(by_name)}')
        params = by_name[node_name]['parameters']
        old = params.get(param)
        if ((isinstance(old, float) or old == STRICT) and isinstance(value, int)
                and not isinstance(value, bool)):
            value = float(value)        # (a speed-up given as 50 over the configuration's max: 50.0)
        params[param] = value
    return config


STRICT = 'max'
#: node package -> the parameters that put it into strict lockstep (see fish_sim's README)
STRICT_PARAMS = {
    'fish_sim': {'publish_clock': True, 'strict_lockstep': True, 'lockstep': False},
    'virtual_fish_display': {'strict_lockstep': True},
    'q_agent': {'strict_lockstep': True},
    'fish_tracker': {'publish_empty': True},
}


def resolve_strict(config):
    """A configuration whose fish_sim has ``speedup: max`` (in the file, or `--set fish_sim.speedup=max`)
    runs in strict lockstep: no wall-clock pacing, the sim clock moves when the loop has answered, the
    same seed gives the same run. Sets every node's strict parameters (STRICT_PARAMS); fish_sim keeps
    the `lockstep_participants` it was given (tools/protocol adds itself)."""
    nodes = {n['package']: n for n in config['nodes']}
    sim = nodes.get('fish_sim')
    config['strict'] = sim is not None and sim['parameters'].get('speedup') == STRICT
    if not config['strict']:
        if any(n['parameters'].get('speedup') == STRICT for n in config['nodes']):
            raise GraphError('speedup max (strict lockstep) is a fish_sim parameter')
        return config
    del sim['parameters']['speedup']
    step_period = nodes.get('q_agent', {}).get('parameters', {}).get('step_period', 1.0)
    for pkg, params in STRICT_PARAMS.items():
        if pkg in nodes:
            nodes[pkg]['parameters'].update(params)
    sim['parameters']['lockstep_step_period'] = float(step_period)
    sim['parameters'].setdefault('lockstep_participants', '')
    return config


def add_participant(config, name):
    """Strict lockstep: fish_sim waits for ``name``'s lockstep/done at every boundary too."""
    sim = next(n for n in config['nodes'] if n['package'] == 'fish_sim')
    have = [p.strip() for p in str(sim['parameters'].get('lockstep_participants', '')).split(',')
            if p.strip()]
    sim['parameters']['lockstep_participants'] = ','.join(have + ([name] if name not in have else []))


def node_command(node, params_file, namespace=''):
    """`ros2 run PKG EXE ARGS --ros-args --params-file FILE` (+ the namespace and its clock)."""
    return ['ros2', 'run', node['package'], node['executable'], *node['args'],
            '--ros-args', '--params-file', str(params_file), *namespace_ros_args(namespace)]


def write_params_file(folder, node, use_sim_time):
    params = dict(node['parameters'])
    params['use_sim_time'] = use_sim_time
    path = Path(folder) / f"{node['name']}.params.yaml"
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=False))
    return path


# --- processes -------------------------------------------------------------------------------
def respawn_env_for(env, respawn_env):
    """What of its ``respawn_env`` a restarted process gets: all of it, except a Fast DDS
    profile when the one in force is the user's own (no fishrig marker), which is left alone."""
    out = dict(respawn_env)
    current = env.get(dds.ENV_PROFILE)
    if dds.ENV_PROFILE in out and current and not dds.is_fishrig_profile(current):
        del out[dds.ENV_PROFILE]
    return out


class GraphProcess:
    """One process of the graph; its output lines go to `log` with the name in front. ``sup`` holds
    its supervision settings (see ``supervision``); ``restart()`` starts the same command again."""

    def __init__(self, name, cmd, log, width, env=None, sup=None, respawn_env=None):
        self.name = name
        self.cmd = list(cmd)
        self.tail = deque(maxlen=TAIL_LINES)
        self.stopping = False
        self.sup = dict(sup or SUPERVISION_DEFAULTS)
        self.restarts = deque()          # wall times of the restarts inside the window
        self.respawn_at = None           # when a scheduled restart is due (monotonic s)
        self.exit_seen = False           # its last exit has been handled by the supervisor
        self.given_up = False            # down for good (no respawn, or too many restarts)
        self.starts = 0
        self._log = log
        # the node stops itself if this process is killed (fish_node.stop.watch_parent)
        self._env = {**os.environ, **(env or {}), PARENT_ENV: str(os.getpid())}
        self._respawn_env = respawn_env_for(self._env, respawn_env or {})
        self._prefix = f'[{name}]'.ljust(width + 2) + ' '
        self._spawn()

    def _spawn(self):
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, bufsize=1, errors='replace',
                                     env=self._env, start_new_session=True)
        self.pid = self.proc.pid
        self.starts += 1
        self.exit_seen = False
        self._reader = threading.Thread(target=self._read, name=f'graph-{self.name}', daemon=True)
        self._reader.start()

    def restart(self):
        self._reader.join(1.0)
        self.respawn_at = None
        self._env.update(self._respawn_env)     # its respawn_env (configuration, node), from now on
        self._spawn()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip('\n')
            self.tail.append(line)
            if self._log is not None:
                self._log(self._prefix + line)

    @property
    def returncode(self):
        return self.proc.poll()

    @property
    def alive(self):
        return self.proc.poll() is None

    def send(self, sig):
        if self.proc.poll() is None:
            try:
                os.killpg(self.pid, sig)       # its own session: the node and anything it spawned
            except ProcessLookupError:
                pass

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def describe_exit(self):
        code = self.proc.poll()
        if code is None:
            return 'still running'
        if code < 0:
            try:
                sig = signal.Signals(-code).name
            except ValueError:
                sig = f'signal {-code}'
            return f'killed by {sig} (exit code {code})'
        return f'exit code {code}'

    def report(self, lines=15):
        self._reader.join(1.0)
        tail = list(self.tail)[-lines:]
        text = f'process {self.name} died: {self.describe_exit()}'
        if tail:
            text += f'; last {len(tail)} log line(s):\n' + '\n'.join('    ' + t for t in tail)
        else:
            text += ' (it printed nothing)'
        return text


class GraphHandle:
    """A running graph: `.processes` (name -> GraphProcess, recorder under 'record'), `.check()`,
    `.wait()`, `.stop()`; a context manager that stops the graph on exit."""

    def __init__(self, config, log=print):
        self.config = config
        self.log = log
        self.processes = {}
        self._tmp = tempfile.TemporaryDirectory(prefix='fishrig-graph-')
        self.stopped = False
        self.events = []                 # every death, restart and give-up: dicts (see _event)
        self.stopped_asked = False
        self.on_event = None             # callable(event dict), e.g. a ROS publisher of fishrig/events
        self._lock = threading.RLock()
        self._supervisor = None

    def start_supervisor(self, period=0.1):
        """Supervise in a thread of its own, so restarts happen whatever the caller is busy with."""
        def loop():
            while not self.stopped_asked:
                try:
                    self.supervise()
                except Exception as err:     # a supervisor that dies silently would be worse
                    if self.log is not None:
                        self.log(f'[graph] supervisor error: {err}')
                time.sleep(period)
        self._supervisor = threading.Thread(target=loop, name='graph-supervisor', daemon=True)
        self._supervisor.start()

    @property
    def nodes(self):
        return {k: p for k, p in self.processes.items() if k != RECORDER_NAME}

    def _event(self, kind, p, **extra):
        ev = {'t_wall': time.time(), 'kind': kind, 'process': p.name, 'pid': p.pid, 'start': p.starts,
              **extra}
        self.events.append(ev)
        if self.log is not None:
            text = f"[graph] {time.strftime('%H:%M:%S')} {p.name} {kind}"
            if kind == 'died':
                text += f" ({ev['exit']}); last lines:\n" + '\n'.join('    ' + t for t in ev['tail'])
            elif kind == 'respawning':
                text += f" in {ev['delay']:g} s (restart {ev['restart']} " \
                        f"of at most {p.sup['max_restarts']} " \
                        f"in {p.sup['restart_window']:g} s)"
            elif kind == 'gave_up':
                text += f": {ev['why']}"
            elif kind == 'restarted' and p._respawn_env:
                text += f" (with its respawn_env: {', '.join(sorted(p._respawn_env))})"
            self.log(text)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception as err:    # an event sink must never stop the supervision
                if self.log is not None:
                    self.log(f'[graph] could not publish event: {err}')
        return ev

    def supervise(self, now=None):
        """Handle exits and due restarts (call often; check() and wait() do): a process that exited
        unasked is reported with its exit code and last lines, then restarted after respawn_delay
        if it may respawn and has restarted fewer than max_restarts times in restart_window s, else
        it is given up (down for good)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            for p in list(self.processes.values()):
                if p.stopping or p.given_up:
                    continue
                if p.respawn_at is not None:
                    if now >= p.respawn_at and not self.stopped and not self.stopped_asked:
                        p.restart()
                        self._event('restarted', p)
                    continue
                if p.alive or p.exit_seen:
                    continue
                p.exit_seen = True
                p._reader.join(1.0)
                self._event('died', p, exit=p.describe_exit(), code=p.returncode, tail=list(p.tail)[-10:])
                while p.restarts and now - p.restarts[0] > p.sup['restart_window']:
                    p.restarts.popleft()
                if p.sup['respawn'] and len(p.restarts) < p.sup['max_restarts']:
                    p.restarts.append(now)
                    p.respawn_at = now + p.sup['respawn_delay']
                    self._event('respawning', p, delay=p.sup['respawn_delay'], restart=len(p.restarts))
                else:
                    p.given_up = True
                    why = (f"{len(p.restarts)} restarts within {p.sup['restart_window']:g} s"
                           if p.sup['respawn'] else 'it does not respawn')
                    self._event('gave_up', p, why=why + ('; it is required: the run ends' if p.sup['required']
                                                         else '; not required: the graph runs on without it'))

    def down(self):
        """Processes that are down for good (given up), required or not."""
        return [p for p in self.processes.values() if p.given_up]

    def check(self, raise_on_dead=False):
        """Required processes that are down for good (empty list: the run can go on)."""
        self.supervise()
        dead = [p for p in self.down() if p.sup['required']]
        if dead and raise_on_dead:
            raise GraphError('\n'.join(p.report() for p in dead))
        return dead

    def wait(self, timeout=None, poll=0.2, stop_event=None):
        """Block until a process dies, `stop_event` is set or `timeout` s pass; returns check()."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            dead = self.check()
            if dead or (stop_event is not None and stop_event.is_set()):
                return dead
            if end is not None and time.monotonic() >= end:
                return dead
            time.sleep(poll if end is None else max(0.0, min(poll, end - time.monotonic())))

    def stop(self, timeout=10.0):
        """SIGINT to every node (reverse start order), wait up to `timeout` s; then the same for
        the recorder (so it records to the end); SIGKILL to any straggler. Returns
        {name: (exit code, killed)}; idempotent."""
        result = {}
        with self._lock:                 # no restart may start while the graph stops
            self.stopped_asked = True
            for p in self.processes.values():
                p.stopping = True
        nodes = [p for p in reversed(list(self.processes.values())) if p.name != RECORDER_NAME]
        recorder = self.processes.get(RECORDER_NAME)
        for group in (nodes, [recorder] if recorder else []):
            for p in group:
                p.stopping = True
                p.send(signal.SIGINT)
            end = time.monotonic() + timeout
            for p in group:
                code = p.wait(max(0.0, end - time.monotonic()))
                killed = False
                if code is None:
                    p.send(signal.SIGKILL)
                    code = p.wait(5.0)
                    killed = True
                    if self.log is not None:
                        self.log(f'[graph] {p.name} did not stop within {timeout:g} s after SIGINT: killed')
                result[p.name] = (code, killed)
        for p in self.processes.values():
            p._reader.join(1.0)
        if self._supervisor is not None:
            self._supervisor.join(2.0)
        if not self.stopped:
            self._tmp.cleanup()
        self.stopped = True
        return result

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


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


#: the parameter where a node that respawns keeps what it needs to come back where it was
STATE_PARAMS = {'q_agent': ('checkpoint', 'q_checkpoint.npz'),
                'fish_sim': ('state_file', 'fish_sim.state.json'),
                'virtual_fish_display': ('state_file', 'display.state.json')}


def fill_state_paths(node, folder):
    """A node that respawns without a state file of its own gets one in ``folder``, so a restart
    continues the run (the agent's checkpoint, the sim's and the display's state)."""
    param, name = STATE_PARAMS.get(node['package'], (None, None))
    if param and node['supervision']['respawn'] and not node['parameters'].get(param):
        node['parameters'][param] = str(Path(folder) / f"{node['name']}.{name}"
                                        if node['name'] != node['package'] else Path(folder) / name)


CONSOLE_NAME = 'fish_console'
CONSOLE_TOKEN_ENV = 'FISHRIG_CONSOLE_TOKEN'
#: the console is supervised like the loop's nodes, but its loss never ends a run
CONSOLE_SUPERVISION = {**SUPERVISION_DEFAULTS, 'respawn': True, 'respawn_delay': 1.0, 'required': False}


def add_console(config, parameters=None):
    """Add the rig console (fish_console console_node) to a loaded configuration: it may write the
    calibration, background and classifier files the tracker reads (the tracker's parameters);
    ``parameters`` (or --set fish_console.PARAM=VALUE) change the rest (host, port, ...). It respawns
    and is not required (a console that dies is restarted; the run goes on meanwhile)."""
    if any(n['name'] == CONSOLE_NAME for n in config['nodes']):
        return config
    params = {}
    tracker = next((n for n in config['nodes'] if n['package'] == 'fish_tracker'), None)
    if tracker is not None:
        for key in ('calibration_file', 'background_file', 'lut_file'):
            if tracker['parameters'].get(key):
                params[key] = tracker['parameters'][key]
    params.update(parameters or {})
    config['nodes'].append(dict(name=CONSOLE_NAME, package='fish_console', executable='console_node',
                                parameters=params, args=[], supervision=dict(CONSOLE_SUPERVISION),
                                respawn_env={}))
    return config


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
                supervision_overrides=None):
    """Start a configuration; returns a GraphHandle (raises GraphError on a bad configuration).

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
    ``handle.console_url``."""
    try:
        namespace = normalize_namespace(namespace)
    except ValueError as err:
        raise GraphError(f'--namespace: {err}') from None
    config = load_config(config_name_or_path)
    if console:
        add_console(config, console if isinstance(console, dict) else None)
    config = resolve_strict(apply_overrides(config, overrides))
    if not respawn:
        for entry in [*config['nodes'], config['record']]:
            entry['supervision'].update(respawn=False, required=True)
    elif supervision_overrides:
        # e.g. tools/soak's fault campaign, whose planned kills must not make the supervisor give up
        checked = supervision(supervision_overrides, 'supervision_overrides')
        for entry in [*config['nodes'], config['record']]:
            entry['supervision'].update({k: checked[k] for k in supervision_overrides})
    unknown = set(exclude) - {n['name'] for n in config['nodes']}
    if unknown:
        raise GraphError(f'cannot exclude unknown node(s) {", ".join(sorted(unknown))}')
    nodes = [n for n in config['nodes'] if n['name'] not in set(exclude)]
    if record_dir is not None and Path(record_dir).exists():
        raise GraphError(f'record folder {record_dir} already exists (the recorder never overwrites a bag)')
    env = {**config['env'], **(env or {})}
    # stale Fast DDS shared memory of killed processes stalls start-up and Ctrl-C (dds_cleanup)
    clean_quietly(log=log)
    handle = GraphHandle(config, log)
    handle.namespace = namespace
    handle.console_url = None
    console_env = {}
    if any(n['name'] == CONSOLE_NAME for n in nodes):
        token = os.environ.get(CONSOLE_TOKEN_ENV) or env.get(CONSOLE_TOKEN_ENV) or secrets.token_urlsafe(24)
        console_env = {CONSOLE_TOKEN_ENV: token}
        handle.console_url = console_url(next(n for n in nodes if n['name'] == CONSOLE_NAME)['parameters'],
                                         token)
    width = max([len(n['name']) for n in nodes] + [len(RECORDER_NAME)])
    try:
        if record_dir is not None:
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
            handle.processes[RECORDER_NAME] = GraphProcess(RECORDER_NAME, cmd, log, width, env,
                                                           config['record']['supervision'],
                                                           rec_respawn_env)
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


# --- command line ----------------------------------------------------------------------------
def main(argv=None):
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
    args = parser.parse_args(argv)

    if args.list:
        for name in available_configs():
            desc = ''
            try:
                desc = load_config(name)['description'].strip().splitlines()[0]
            except (GraphError, IndexError):
                pass
            print(f'{name:12s} {desc}')
        return 0
    if not args.config:
        parser.print_usage(sys.stderr)
        print('tools/graph: error: give a configuration name (see --list)', file=sys.stderr)
        return 2
    try:
        if args.dry_run:
            config = load_config(args.config)
            if args.console:
                add_console(config)
            config = resolve_strict(apply_overrides(config, args.overrides))
            try:
                namespace = normalize_namespace(args.namespace)
            except ValueError as err:
                raise GraphError(f'--namespace: {err}') from None
            print(f"# {config['path']} (use_sim_time: {str(config['use_sim_time']).lower()})")
            for node in config['nodes']:
                if node['name'] in args.without:
                    continue
                print(' '.join(node_command(node, f"<{node['name']}.params.yaml>", namespace)))
                print(yaml.safe_dump({'/**': {'ros__parameters': {**node['parameters'],
                                                                  'use_sim_time': config['use_sim_time']}}},
                                     sort_keys=False).rstrip())
            return 0
        stop = threading.Event()
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        handle = start_graph(args.config, args.overrides, args.record, exclude=args.without,
                             namespace=args.namespace, respawn=not args.no_respawn, console=args.console)
        events = _event_publisher(handle.namespace)
        if events is not None:
            handle.on_event = events
        if args.foxglove is not None:   # Foxglove live next to the graph (fish_foxglove README)
            fox = {'name': 'foxglove', 'package': 'fish_foxglove', 'executable': 'foxglove_node', 'args': [],
                   'parameters': {'port': args.foxglove}}
            cmd = node_command(fox, write_params_file(handle._tmp.name, fox, handle.config['use_sim_time']),
                               handle.namespace)
            handle.processes['foxglove'] = GraphProcess('foxglove', cmd, _default_log, 20,
                                                        handle.config['env'])
    except GraphError as err:
        print(f'tools/graph: {err}', file=sys.stderr)
        return 1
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
        print(f'tools/graph: {", ".join(p.name for p in dead)} died ({dead[0].describe_exit()})',
              file=sys.stderr)
        return 1
    if killed:
        print(f'tools/graph: {", ".join(killed)} had to be killed', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
