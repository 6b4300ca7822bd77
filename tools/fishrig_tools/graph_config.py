"""A graph configuration (config/graph/NAME.yaml): read and checked, overrides applied, strict lockstep
resolved, the console added; the per-node command and parameter file. No processes here (supervise.py
runs them, graph.py starts a graph and is the CLI)."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from .cli import RunFailure, UsageError, check_namespace, namespace_ros_args, parse_set

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = ROOT / 'config' / 'graph'
RECORDER_NAME = 'record'


class GraphError(Exception):
    """What the graph API raises: a GraphConfigError (the graph cannot be started as asked) or a
    GraphDied (a required process is down for good)."""


class GraphConfigError(GraphError, UsageError):
    """A configuration (file, override, option) that cannot be started; the message names it (exit 2)."""


class GraphDied(GraphError, RunFailure):
    """A required graph process is down for good; the message is its report (exit 1)."""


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
            raise GraphConfigError(f'{where}: {key} must be {type(default).__name__} >= 0, got {value!r}')
        out[key] = type(default)(value) if not isinstance(default, bool) else value
    return out

# --- configuration ---------------------------------------------------------------------------
def config_path(name_or_path):
    """A config name (`sim` -> config/graph/sim.yaml) or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or p.is_file():
        if not p.is_file():
            raise GraphConfigError(f'graph configuration file {p} does not exist')
        return p
    p = CONFIG_DIR / f'{name_or_path}.yaml'
    if not p.is_file():
        raise GraphConfigError(f'unknown graph configuration {name_or_path!r} (available: '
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
        raise GraphConfigError(f'cannot read graph configuration {path}: {err}') from None
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or not data['nodes']:
        raise GraphConfigError(f'graph configuration {path} must be a mapping with a non-empty list `nodes`')
    unknown = set(data) - {'description', 'use_sim_time', 'nodes', 'record', 'env', 'respawn_env'}
    if unknown:
        raise GraphConfigError(f'graph configuration {path}: unknown keys {", ".join(sorted(unknown))}')
    nodes, names = [], set()
    for i, node in enumerate(data['nodes']):
        if not isinstance(node, dict) or not node.get('package') or not node.get('executable'):
            raise GraphConfigError(f'graph configuration {path}: node #{i + 1} needs `package` and '
                                   '`executable`')
        bad = set(node) - {'name', 'package', 'executable', 'parameters', 'args', 'respawn_env',
                           *SUPERVISION_KEYS}
        if bad:
            raise GraphConfigError(f'graph configuration {path}: node #{i + 1} has unknown keys '
                                   f'{", ".join(sorted(bad))}')
        name = str(node.get('name') or node['package'])
        if name in names or name == RECORDER_NAME:
            raise GraphConfigError(f'graph configuration {path}: node name {name!r} is used twice '
                                   '(or reserved)')
        names.add(name)
        params = node.get('parameters') or {}
        if not isinstance(params, dict):
            raise GraphConfigError(f'graph configuration {path}: parameters of {name} must be a mapping')
        args = node.get('args') or []
        if not isinstance(args, list):
            raise GraphConfigError(f'graph configuration {path}: args of {name} must be a list')
        nodes.append(dict(name=name, package=str(node['package']), executable=str(node['executable']),
                          parameters=dict(params), args=[str(a) for a in args],
                          supervision=supervision(node, f'graph configuration {path}: node {name}'),
                          respawn_env=env_mapping(node.get('respawn_env'),
                                                  f'graph configuration {path}: respawn_env of {name}')))
    record = data.get('record') or {}
    if not isinstance(record, dict) or set(record) - {'args', 'respawn_env', *SUPERVISION_KEYS} \
            or not isinstance(record.get('args') or [], list):
        raise GraphConfigError(f'graph configuration {path}: record must be a mapping of a list `args`, '
                               f'respawn_env and {", ".join(SUPERVISION_KEYS)}')
    if not isinstance(data.get('use_sim_time', False), bool):
        raise GraphConfigError(f'graph configuration {path}: use_sim_time must be true or false')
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
        raise GraphConfigError(f'{what} must be a mapping NAME: value')
    return {str(k): os.path.expandvars(str(v).replace('$FISHRIG_ROOT', str(ROOT))) for k, v in value.items()}


def apply_overrides(config, overrides):
    """Overrides {'node.param': value} or ['node.param=value', ...] (+ 'use_sim_time'). An integer
    given for a parameter the configuration holds as a float becomes a float (ROS is strict)."""
    if not overrides:
        return config
    try:
        items = overrides.items() if isinstance(overrides, dict) else [parse_set(o) for o in overrides]
    except UsageError as err:
        raise GraphConfigError(str(err)) from None
    by_name = {n['name']: n for n in config['nodes']}
    for key, value in items:
        if key == 'use_sim_time':
            config['use_sim_time'] = bool(value)
            continue
        node_name, _, param = key.partition('.')
        if not param or node_name not in by_name:
            raise GraphConfigError(f'--set {key}: expected NODE.PARAM with NODE one of {", ".join(by_name)}')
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
            raise GraphConfigError('speedup max (strict lockstep) is a fish_sim parameter')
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
    params = _tracker_files(config)
    params.update(parameters or {})
    config['nodes'].append(dict(name=CONSOLE_NAME, package='fish_console', executable='console_node',
                                parameters=params, args=[], supervision=dict(CONSOLE_SUPERVISION),
                                respawn_env={}))
    return config


TRACKER_FILES = ('calibration_file', 'background_file', 'lut_file')


def _tracker_files(config):
    """The set-up files the configuration's tracker names ({} without a tracker)."""
    tracker = next((n for n in config['nodes'] if n['package'] == 'fish_tracker'), None)
    params = tracker['parameters'] if tracker is not None else {}
    return {key: params[key] for key in TRACKER_FILES if params.get(key)}


def _console_follows_tracker(config, before):
    """--set fish_tracker.background_file=X (etc.): the console writes X too, unless the console's own
    path was set (the console's copy is still the configuration's, ``before``)."""
    console = next((n for n in config['nodes'] if n['name'] == CONSOLE_NAME), None)
    if console is None:
        return
    for key, path in _tracker_files(config).items():
        if console['parameters'].get(key) == before.get(key):
            console['parameters'][key] = path


def check_graph_namespace(namespace):
    """--namespace value -> '' or '/name' (GraphConfigError on a name ROS would refuse)."""
    try:
        return check_namespace(namespace)
    except UsageError as err:
        raise GraphConfigError(str(err)) from None


def prepare_config(config_name_or_path, overrides=None, console=False, respawn=True,
                   supervision_overrides=None):
    """The configuration as it will run: loaded, the console added (``console``: True or a dict of its
    parameters), ``overrides`` applied, strict lockstep resolved; ``respawn=False``: every process
    required and never restarted; ``supervision_overrides`` put over every process's own settings."""
    config = load_config(config_name_or_path)
    if console:
        # protocol_config: protocols started from the page drive this graph (tools/protocol --attach)
        add_console(config, {'protocol_config': str(config_name_or_path),
                             **(console if isinstance(console, dict) else {})})
    before = _tracker_files(config)
    config = resolve_strict(apply_overrides(config, overrides))
    _console_follows_tracker(config, before)
    if not respawn:
        for entry in [*config['nodes'], config['record']]:
            entry['supervision'].update(respawn=False, required=True)
    elif supervision_overrides:
        # e.g. tools/soak's fault campaign, whose planned kills must not make the supervisor give up
        checked = supervision(supervision_overrides, 'supervision_overrides')
        for entry in [*config['nodes'], config['record']]:
            entry['supervision'].update({k: checked[k] for k in supervision_overrides})
    return config
