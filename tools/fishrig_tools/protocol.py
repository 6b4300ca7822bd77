"""The paper's rig protocol (section 5.2) through the real ROS graph, on any graph configuration.

  tools/protocol --config sim --out runs/protocol                 # full protocol, simulated school
  tools/protocol --out /tmp/quick --steps-scale 0.1 --speedup 30  # a quick run

Steps: (1) warm-start Q from the offline trainer (p = 0.6, N = 1e6; trained on demand and cached);
(2) start the graph (fish_sim/camera+tracker, virtual_fish_display, q_agent) with the agent in
no_stimulus; (3) phases driven through /q_agent/set_mode, each counted in /agent/step messages:
train 1800, rest, learned 900, rest, stay_at_edge 900, rest, no_stimulus 900 (rests = no_stimulus,
nothing shown, not recorded); every phase starts guiding right and the target direction flips every
--switch-every steps; (4) one rosbag2 bag per recorded phase, DIR/<phase>/, holding exactly that
phase's /agent/step messages (and the other loop topics meanwhile); (5) tools/analyze into
DIR/analysis/ (conditions learned, stay_at_edge, no_stimulus; train as the learning curve) and a
summary table. DIR/protocol.json keeps the parameters, phase step ranges and timings; DIR/logs/ the
nodes' output. Ctrl-C or a dying node stops everything cleanly (the report names the process).
Exit codes: 0 done, 1 a run failure (node died, stall, analysis problem), 2 bad arguments, 130 Ctrl-C.

Choices where the paper is silent: the target flips every K = 60 steps (1 min at the rig; --switch-
every; with --steps-scale K is capped at half an evaluation phase so both directions occur); every
phase starts guiding right; rests are 120 steps of no_stimulus (the paper: >= 10 min; --rest-steps)
and are not recorded; a bag starts at its phase's first /agent/step (episode_step 0 in the phase's
mode) and ends at its N-th, so the analysis sees exactly the phase; the warm start is the study's
trial 0 for (p = 0.6, N = 1e6, --seed) from fish_core.study.ensure_warm_start_q (cached in
runs/cache/); the graph's own configuration decides the rest (config/graph/sim.yaml: 1/tau_virtual =
3 1/s, the simulation study's value; the rig's Table 3 value is --set virtual_fish_display.
inv_tau_virtual=1.0); each run gets its own ROS_DOMAIN_ID (--domain-id) so concurrent graphs on one
machine never mix.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PHASE_ORDER = ('train', 'learned', 'stay_at_edge', 'no_stimulus')
CONDITIONS = ('learned', 'stay_at_edge', 'no_stimulus')
RECORD_TOPICS = {
    '/agent/step': 'fish_msgs/msg/AgentStep',
    '/agent/action': 'std_msgs/msg/Int8',
    '/agent/reward': 'std_msgs/msg/Float32',
    '/school/centroid': 'geometry_msgs/msg/PointStamped',
    '/virtual/centroid': 'geometry_msgs/msg/PointStamped',
}
PAPER_TABLE4 = {'learned': (0.358, 0.525, 0.166, 1.46e-51),
                'stay_at_edge': (0.461, 0.562, 0.101, 8.48e-15),
                'no_stimulus': (0.501, 0.495, -0.006, 5.80e-1)}


class ProtocolError(Exception):
    """A failure of the run; one line for the user."""


class UsageError(Exception):
    """Bad arguments; one line for the user."""


# ------------------------------------------------------------------------------------------------
# plan
# ------------------------------------------------------------------------------------------------

def scaled(n, scale):
    return max(1, int(round(n * scale)))


def make_plan(train_steps=1800, eval_steps=900, rest_steps=120, switch_every=60, steps_scale=1.0):
    """[(phase name, agent mode, steps, recorded)] and the switching period actually used.

    --steps-scale scales every phase length; K is kept (the school needs K steps to follow a switch)
    but capped at half an evaluation phase so each condition sees both target directions.
    """
    if steps_scale <= 0:
        raise UsageError('--steps-scale must be > 0')
    n_train, n_eval = scaled(train_steps, steps_scale), scaled(eval_steps, steps_scale)
    n_rest = 0 if rest_steps == 0 else scaled(rest_steps, steps_scale)
    k = switch_every
    if k > 0 and n_eval >= 2:
        k = min(k, n_eval // 2)
    plan = [('train', 'train', n_train, True)]
    for cond in CONDITIONS:
        if n_rest:
            plan.append((f'rest_before_{cond}', 'no_stimulus', n_rest, False))
        plan.append((cond, cond, n_eval, True))
    return plan, k


# ------------------------------------------------------------------------------------------------
# warm start
# ------------------------------------------------------------------------------------------------

def warm_start_path(cache_dir, p_ignore, n_train, seed, switch_every=0):
    k = f'_K{switch_every:d}' if switch_every else ''
    return Path(cache_dir) / f'warm_start_q_p{p_ignore:g}_N{n_train:d}_seed{seed}{k}.npz'


def ensure_warm_start(path, p_ignore=0.6, n_train=1_000_000, seed=0, log=print, switch_every=0):
    """The offline-trained warm-start Q table at ``path`` -> (path, how).

    The science core's ``fish_core.study.ensure_warm_start_q`` does the work: it reuses the file
    when its metadata matches (p, N, seed, switch_every), else trains trial 0 of the study's (p, N)
    cell with the fast trainer (paper Table 1 sim parameters, 1/tau_virtual = 3 1/s) and saves it
    atomically. switch_every = 0 guides right only: the table `tools/sim_study --seed SEED` saves.
    K > 0 (the protocol's default, its own K) switches the target every K steps during training, so
    the table has also learned the states right after a switch (school at the far end), which a
    one-way training rarely visits; see tools/README.md for the measured difference.
    """
    from fish_core.learner import QTableError, load_q
    from fish_core.study import ensure_warm_start_q

    path = Path(path)
    before = None
    if path.exists():
        try:
            before = load_q(path)[1]
        except QTableError:
            before = None
    t0 = time.monotonic()
    log(f'protocol: warm start (p = {p_ignore:g}, N = {n_train:g}, seed {seed}, target switched every '
        f'{switch_every or "- (never)"} steps): {path}')
    _, meta = ensure_warm_start_q(path, p=p_ignore, N=int(n_train), seed=seed, switch_every=switch_every)
    how = 'cached' if before == meta else f'trained offline in {time.monotonic() - t0:.1f} s'
    return path, how


# ------------------------------------------------------------------------------------------------
# graph
# ------------------------------------------------------------------------------------------------

def start_graph(config, overrides, log_dir, exclude=()):
    """Start ``config`` with fishrig_tools.graph (each node a `ros2 run` process); nested
    ``overrides`` {node: {param: value}}; every process's output goes to log_dir/graph.log (with the
    process name in front), not to the terminal. Returns a GraphAdapter."""
    from fishrig_tools import graph as graph_mod

    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    flat = {f'{node}.{k}': v for node, params in overrides.items() for k, v in params.items()}
    logfile = open(log_dir / 'graph.log', 'a', buffering=1)
    lock = threading.Lock()

    def log(line):
        with lock:
            try:
                logfile.write(line + '\n')
            except ValueError:
                pass
    try:
        handle = graph_mod.start_graph(config, overrides=flat, log=log, exclude=exclude)
    except graph_mod.GraphError as err:
        logfile.close()
        raise UsageError(f'--config {config}: {err}') from None
    return GraphAdapter(handle, logfile)


class GraphAdapter:
    """.dead() -> [(name, exit description, report text)], .stop() -> {name: (code, killed)}."""

    def __init__(self, handle, logfile=None):
        self.h = handle
        self.logfile = logfile

    def dead(self):
        return [(p.name, p.describe_exit(), p.report()) for p in self.h.check()]

    def stop(self):
        try:
            return self.h.stop()
        finally:
            if self.logfile is not None:
                self.logfile.close()
                self.logfile = None


# ------------------------------------------------------------------------------------------------
# ROS side: phase driver + per-phase bags
# ------------------------------------------------------------------------------------------------

class PhaseBag:
    def __init__(self, path, storage, run_info):
        from fishrig_tools import bagio
        self.bagio = bagio
        self.writer = bagio.BagWriter(path, storage=storage, flush_period=1.0)
        for topic, msgtype in RECORD_TOPICS.items():
            self.writer.add_topic(topic, msgtype, offers=[{'history': 'keep_last', 'depth': 10,
                                                          'reliability': 'reliable', 'durability': 'volatile'}])
        self.writer.add_topic(bagio.RUN_INFO_TOPIC, 'std_msgs/msg/String',
                              offers=[{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                                       'durability': 'transient_local'}])
        self.run_info = run_info

    def start(self, stamp_ns):
        String = self.bagio.project_typestore().types['std_msgs/msg/String']
        self.writer.write_message(self.bagio.RUN_INFO_TOPIC, stamp_ns, String(data=json.dumps(self.run_info)),
                                  'std_msgs/msg/String')

    def write(self, topic, stamp_ns, data):
        self.writer.write(topic, stamp_ns, data)

    def close(self, extra=None):
        if extra:
            self.run_info.update(extra)
        self.writer.set_custom_data(self.bagio.RUN_INFO_KEY, json.dumps(self.run_info))
        return self.writer.close()


def make_driver(use_sim_time=True):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    from fish_msgs.msg import AgentStep
    from fish_msgs.srv import SetMode

    class Driver(Node):
        def __init__(self):
            super().__init__('fishrig_protocol')
            if use_sim_time:
                self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
            self.client = self.create_client(SetMode, '/q_agent/set_mode')
            self.bag = None
            self.phase = None               # dict: mode, n, after_step, started, count
            self.last_step = -1
            self.last_step_wall = None
            self.steps_seen = 0
            self.on_phase_step = None
            self.last_ns = 0
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            for topic, msgtype in RECORD_TOPICS.items():
                pkg, kind, name = msgtype.split('/')
                cls = getattr(__import__(f'{pkg}.{kind}', fromlist=[name]), name)
                if topic == '/agent/step':
                    self.create_subscription(cls, topic, self._on_step_raw, qos, raw=True)
                else:
                    self.create_subscription(cls, topic, lambda d, t=topic: self._on_raw(t, d), qos, raw=True)
            self._AgentStep = AgentStep
            self._deserialize = deserialize_message

        def clock_running(self):
            return not use_sim_time or self.get_clock().now().nanoseconds > 0

        def stamp_ns(self):
            # Bag log time is sim time. The run waits for /clock (clock_running) before the first
            # phase, so 0 cannot occur there; wall time must never be mixed in: it would sort ahead
            # of every sim-time stamp of the same bag.
            ns = self.get_clock().now().nanoseconds
            if ns > 0:
                self.last_ns = max(ns, self.last_ns)
                return ns
            return self.last_ns or time.time_ns()

        def _on_raw(self, topic, data):
            if self.bag is not None:
                self.bag.write(topic, self.stamp_ns(), data)

        def _on_step_raw(self, data):
            m = self._deserialize(data, self._AgentStep)
            self.last_step = int(m.step)
            self.last_step_wall = time.monotonic()
            self.steps_seen += 1
            ph = self.phase
            if ph is None or ph['done']:
                return
            if not ph['started']:
                if m.mode == ph['mode'] and m.episode_step == 0 and m.step > ph['after_step']:
                    ph['started'] = True
                    ph['first_step'] = int(m.step)
                    ph['t_start'] = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                    if ph['bag'] is not None:
                        self.bag = ph['bag']
                        self.bag.start(self.stamp_ns())
                else:
                    return
            if m.mode != ph['mode']:
                ph['foreign'] += 1          # should not happen: someone else switched the agent
            t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            if ph.get('t_prev') is not None:
                # boundaries between two consecutive steps that got no step (no fresh centroid in
                # time: fish hidden, frames dropped, or the machine too slow for the speed-up)
                ph['missed'] += max(0, int(round((t - ph['t_prev']) / ph['period'])) - 1)
            ph['t_prev'] = t
            ph['count'] += 1
            if self.bag is not None:
                self.bag.write('/agent/step', self.stamp_ns(), data)
            if self.on_phase_step:
                self.on_phase_step(m)
            if ph['count'] >= ph['n']:
                ph['done'] = True
                ph['last_step'] = int(m.step)
                ph['t_end'] = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                self.bag = None             # nothing after the phase's last step goes into its bag

        def send_mode(self, mode, direction, timeout, spin):
            """Send SetMode (after waiting for the service) and return its future without waiting.

            The phase's first /agent/step in the new mode is the proof that it was applied; the
            answer is only checked for a refusal. Under load Fast DDS can deliver a service response
            seconds late (a lost first transmission is repaired on the writer's next heartbeat), or
            drop it (ros2/ros2#1253), and a mode request is not idempotent (each one restarts the
            phase), so it is never resent and never waited for."""
            deadline = time.monotonic() + timeout
            while not self.client.service_is_ready():
                if time.monotonic() > deadline:
                    raise ProtocolError('/q_agent/set_mode is not available (is q_agent running?)')
                spin(0.05)
            return self.client.call_async(SetMode.Request(mode=mode, direction=direction))

        def request(self, mode, direction, timeout, spin):
            """SetMode and wait for the answer (only where nothing else can confirm it)."""
            deadline = time.monotonic() + timeout
            fut = self.send_mode(mode, direction, timeout, spin)
            while not fut.done():
                if time.monotonic() > deadline:
                    raise ProtocolError(f'/q_agent/set_mode did not answer within {timeout:g} s')
                spin(0.02)
            res = fut.result()
            if not res.success:
                raise ProtocolError(f'q_agent refused mode {mode!r}: {res.message}')
            return res

    return Driver()


# ------------------------------------------------------------------------------------------------
# the run
# ------------------------------------------------------------------------------------------------

def git_revision():
    try:
        rev = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', 'HEAD'], capture_output=True, text=True,
                             timeout=5).stdout.strip()
        dirty = bool(subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain', '--untracked-files=no'],
                                    capture_output=True, text=True, timeout=5).stdout.strip())
        return {'revision': rev, 'dirty': dirty} if rev else None
    except (OSError, subprocess.SubprocessError):
        return None


def parse_sets(items):
    out = {}
    for item in items:
        if '=' not in item or '.' not in item.split('=', 1)[0]:
            raise UsageError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        key, value = item.split('=', 1)
        node, param = key.split('.', 1)
        out.setdefault(node, {})[param] = _auto(value)
    return out


def _auto(v):
    low = v.lower()
    if low in ('true', 'false'):
        return low == 'true'
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return v


def build_parser():
    p = argparse.ArgumentParser(prog='tools/protocol', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--config', default='sim', help='graph configuration (default sim; sim-image, rig with tools/graph)')
    p.add_argument('--out', default='runs/protocol', help='output folder (default runs/protocol)')
    p.add_argument('--force', action='store_true', help='replace the phase bags/analysis of an existing --out')
    p.add_argument('--seed', type=int, default=0, help='seed of the sim, the agent and the warm start (default 0)')
    p.add_argument('--speedup', type=float, default=None,
                   help="sim /clock speed-up over wall time (default: the configuration's, sim 25x, sim-image 5x)")
    p.add_argument('--steps-scale', type=float, default=1.0, help='scale every phase length (e.g. 0.1 for a quick run)')
    p.add_argument('--p-ignore', type=float, default=0.6, help='p of the simulated school (default 0.6)')
    p.add_argument('--train-steps', type=int, default=1800, help='training phase steps (paper 1800)')
    p.add_argument('--eval-steps', type=int, default=900, help='steps of each evaluated condition (paper 900)')
    p.add_argument('--rest-steps', type=int, default=120,
                   help='no-stimulus rest before each condition, in steps (default 120; paper >= 10 min)')
    p.add_argument('--switch-every', type=int, default=60,
                   help='flip the target direction every K steps (default 60; 0 = hold)')
    p.add_argument('--virtual-state-source', choices=('measured', 'commanded'), default='measured',
                   help="q_agent's w_virtual source (default measured)")
    p.add_argument('--warm-start', default=None, metavar='PATH',
                   help='Q table to warm-start from (default: offline-trained, cached in runs/cache/)')
    p.add_argument('--no-warm-start', action='store_true', help='start the rig training from Q = 0')
    p.add_argument('--warm-start-steps', type=float, default=1e6, help='N of the offline warm start (default 1e6)')
    p.add_argument('--warm-start-p', type=float, default=0.6, help='p of the offline warm start (default 0.6)')
    p.add_argument('--warm-start-switch-every', type=int, default=None, metavar='K',
                   help='the offline warm start switches the target every K steps, as this protocol does '
                        '(default: the protocol\'s own K); 0 = guide one way only, the table of the '
                        'paper\'s simulation study (tools/sim_study)')
    p.add_argument('--cache-dir', default=str(ROOT / 'runs' / 'cache'), help='where warm-start tables are cached')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='extra node parameter (repeatable), e.g. --set virtual_fish_display.inv_tau_virtual=3.0')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap', help='bag storage (default mcap)')
    p.add_argument('--stall-timeout', type=float, default=30.0,
                   help='wall seconds without an /agent/step before the run is declared stalled (default 30)')
    p.add_argument('--startup-timeout', type=float, default=60.0, help='wall seconds to wait for the first step')
    p.add_argument('--domain-id', default='auto',
                   help='ROS_DOMAIN_ID of the run: auto (default) = $ROS_DOMAIN_ID if set, else a random '
                        'private id in 101..199 with localhost-only discovery, so concurrent runs never mix')
    p.add_argument('--no-analysis', action='store_true', help='skip tools/analyze')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    return p


def check_args(args):
    if args.speedup is not None and (args.speedup <= 0 or not math.isfinite(args.speedup)):
        raise UsageError('--speedup must be > 0')
    if not 0.0 <= args.p_ignore <= 1.0:
        raise UsageError('--p-ignore must be in [0, 1]')
    if not 0.0 <= args.warm_start_p <= 1.0:
        raise UsageError('--warm-start-p must be in [0, 1]')
    for name in ('train_steps', 'eval_steps'):
        if getattr(args, name) < 1:
            raise UsageError(f'--{name.replace("_", "-")} must be >= 1')
    if args.rest_steps < 0 or args.switch_every < 0:
        raise UsageError('--rest-steps and --switch-every must be >= 0')
    if args.warm_start_steps < 1:
        raise UsageError('--warm-start-steps must be >= 1')
    if args.warm_start_switch_every is not None and args.warm_start_switch_every < 0:
        raise UsageError('--warm-start-switch-every must be >= 0')
    if args.warm_start and args.no_warm_start:
        raise UsageError('--warm-start and --no-warm-start exclude each other')


def prepare_out(out, force):
    out = Path(out)
    leftovers = [out / n for n in (*PHASE_ORDER, 'analysis', 'protocol.json')] if out.exists() else []
    leftovers = [p for p in leftovers if p.exists()]
    if leftovers and not force:
        raise UsageError(f'{out} already holds a protocol run ({leftovers[0].name}); use --force or another --out')
    for p in leftovers:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def choose_domain(spec, environ=os.environ):
    """The ROS domain of the run (sets ROS_DOMAIN_ID / discovery range in ``environ``)."""
    if spec == 'auto':
        if environ.get('ROS_DOMAIN_ID'):
            return int(environ['ROS_DOMAIN_ID'])
        import random
        dom = random.SystemRandom().randrange(101, 200)
        environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    else:
        try:
            dom = int(spec)
        except ValueError:
            raise UsageError(f'--domain-id {spec!r}: expected auto or an integer 0..232') from None
        if not 0 <= dom <= 232:
            raise UsageError(f'--domain-id {dom}: expected 0..232')
    environ['ROS_DOMAIN_ID'] = str(dom)
    return dom


def run(args, log=print):
    check_args(args)
    try:
        from fishrig_tools.graph import GraphError, load_config
        config_nodes = {n['name']: n for n in load_config(args.config)['nodes']}
    except GraphError as err:
        raise UsageError(f'--config {args.config}: {err}') from None
    node_names = set(config_nodes)
    # the speed-up in force: --speedup, else the configuration's own (image mode runs slower)
    speedup = args.speedup if args.speedup is not None else \
        config_nodes.get('fish_sim', {}).get('parameters', {}).get('speedup', 1.0)
    domain = choose_domain(args.domain_id)
    plan, k_used = make_plan(args.train_steps, args.eval_steps, args.rest_steps, args.switch_every,
                             args.steps_scale)
    overrides_extra = parse_sets(args.set)
    out = prepare_out(args.out, args.force)
    t_run = time.monotonic()

    # 1. warm start
    k_ws = None
    if args.no_warm_start:
        q_path, q_how = None, 'none (Q = 0)'
    elif args.warm_start:
        from fish_core.learner import QTableError, load_q
        from fish_core.params import AgentParams
        try:
            load_q(args.warm_start, AgentParams().q_shape)
        except QTableError as err:
            raise UsageError(f'--warm-start: {err}') from None
        q_path, q_how = Path(args.warm_start), 'given'
    else:
        k_ws = k_used if args.warm_start_switch_every is None else args.warm_start_switch_every
        cache = warm_start_path(args.cache_dir, args.warm_start_p, int(args.warm_start_steps), args.seed, k_ws)
        q_path, q_how = ensure_warm_start(cache, args.warm_start_p, int(args.warm_start_steps), args.seed, log,
                                          switch_every=k_ws)
    log(f'protocol: warm start: {q_path or "-"} ({q_how})')

    n_train = plan[0][2]
    overrides = {
        'fish_sim': {'seed': args.seed, 'p_ignore': args.p_ignore, 'publish_clock': True,
                     **({} if args.speedup is None else {'speedup': args.speedup})},
        'virtual_fish_display': {'use_sim_time': True},
        'q_agent': {'use_sim_time': True, 'mode': 'no_stimulus', 'direction': 1, 'train_steps': n_train,
                    'switch_every': k_used, 'seed': args.seed, 'checkpoint': str(out / 'q_checkpoint.npz'),
                    'virtual_state_source': args.virtual_state_source, 'log_every': 300},
    }
    step_period = float(overrides_extra.get('q_agent', {}).get(
        'step_period', config_nodes.get('q_agent', {}).get('parameters', {}).get('step_period', 1.0)))
    if config_nodes.get('fish_sim', {}).get('parameters', {}).get('lockstep'):
        overrides['fish_sim']['lockstep_step_period'] = step_period
    if q_path:
        overrides['q_agent']['q_table'] = str(Path(q_path).resolve())
    for node in list(overrides):
        if node not in node_names:
            overrides.pop(node)         # e.g. the rig has no fish_sim: no seed/p/speed-up to set
    for node, params in overrides_extra.items():
        overrides.setdefault(node, {}).update(params)

    meta = {'tool': 'fishrig protocol', 'created': dt.datetime.now(dt.timezone.utc).isoformat(),
            'command': ['tools/protocol'] + list(args._argv), 'git': git_revision(),
            'config': args.config, 'ros_domain_id': domain, 'seed': args.seed, 'speedup': speedup, 'steps_scale': args.steps_scale,
            'p_ignore': args.p_ignore, 'switch_every': k_used, 'switch_every_requested': args.switch_every,
            'virtual_state_source': args.virtual_state_source,
            'warm_start': {'path': str(q_path) if q_path else None, 'how': q_how,
                           'p_ignore': args.warm_start_p, 'N': int(args.warm_start_steps),
                           'switch_every': None if q_how in ('given', 'none (Q = 0)') else k_ws},
            'plan': [{'phase': n, 'mode': m, 'steps': s, 'recorded': r} for n, m, s, r in plan],
            'overrides': overrides, 'phases': []}

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    graph = None
    bags = []
    rclpy.init(args=['fishrig_protocol'])
    driver = None
    try:
        log(f'protocol: starting graph {args.config!r} (speed-up {speedup:g}x, seed {args.seed}, '
            f'ROS_DOMAIN_ID={domain})')
        graph = start_graph(args.config, overrides, out / 'logs')
        driver = make_driver(use_sim_time=True)
        executor = SingleThreadedExecutor()
        executor.add_node(driver)

        def spin(seconds):
            end = time.monotonic() + seconds
            while True:
                executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))
                if time.monotonic() >= end:
                    return

        def check_health():
            dead = graph.dead()
            if dead:
                raise ProtocolError(dead[0][2])

        # wait for the loop to run (the agent steps in no_stimulus until the first phase), and for
        # this process's own clock to follow /clock: bags are stamped in sim time
        deadline = time.monotonic() + args.startup_timeout
        while driver.steps_seen < 2 or not driver.clock_running():
            check_health()
            if time.monotonic() > deadline:
                what = '/agent/step' if driver.steps_seen < 2 else '/clock (the protocol\'s sim clock)'
                raise ProtocolError(f'no {what} within {args.startup_timeout:g} s of starting the graph')
            spin(0.05)
        log(f'protocol: graph running (agent at step {driver.last_step})')

        progress = not args.no_progress
        late_answers = 0            # mode switches whose service answer never arrived (see send_mode)
        for name, mode, n, recorded in plan:
            bag = None
            if recorded:
                info = {'tool': 'fishrig protocol', 'phase': name, 'mode': mode, 'steps': n,
                        'label': f'protocol {args.config} phase {name}', 'git': meta['git'],
                        'start_time': dt.datetime.now(dt.timezone.utc).isoformat(),
                        'command': meta['command'], 'protocol': {k: meta[k] for k in (
                            'config', 'seed', 'speedup', 'p_ignore', 'switch_every', 'virtual_state_source',
                            'warm_start')}}
                bag = PhaseBag(out / name, args.storage, info)
                bags.append(bag)
            ph = {'name': name, 'mode': mode, 'n': n, 'bag': bag, 'started': False, 'done': False, 'count': 0,
                  'foreign': 0, 'after_step': driver.last_step, 'period': step_period, 'missed': 0}
            bar = None
            if progress:
                from tqdm import tqdm
                # a log file (CI, nohup) gets a line every 15 s, not one per redraw
                bar = tqdm(total=n, desc=f'{name:<24}', unit='step', file=sys.stderr, leave=True,
                           dynamic_ncols=True, mininterval=0.1 if sys.stderr.isatty() else 15.0)
                driver.on_phase_step = lambda m, b=bar: b.update(1)
            driver.phase = ph
            t0 = time.monotonic()
            answer = driver.send_mode(mode, 1, 15.0, spin)
            t_sent = driver.last_step_wall = time.monotonic()
            while not ph['done']:
                check_health()
                if answer is not None and answer.done():
                    res, answer = answer.result(), None
                    if not res.success:
                        raise ProtocolError(f'q_agent refused mode {mode!r}: {res.message}')
                if not ph['started'] and answer is not None and time.monotonic() - t_sent > 15.0:
                    raise ProtocolError(f'phase {name}: /q_agent/set_mode {mode!r} got no answer and no '
                                        'step in that mode within 15 s')
                if time.monotonic() - driver.last_step_wall > args.stall_timeout:
                    raise ProtocolError(f'phase {name}: no /agent/step for {args.stall_timeout:g} s '
                                        f'({ph["count"]}/{n} steps done)')
                spin(0.05)
            if answer is not None:      # applied (its steps are in), the answer never came
                driver.client.remove_pending_request(answer)
                late_answers += 1
            if bar is not None:
                bar.close()
            driver.on_phase_step = None
            wall = time.monotonic() - t0
            rec = {'phase': name, 'mode': mode, 'steps': ph['count'], 'first_step': ph.get('first_step'),
                   'last_step': ph.get('last_step'), 't_start': ph.get('t_start'), 't_end': ph.get('t_end'),
                   'wall_s': round(wall, 2), 'steps_per_wall_s': round(ph['count'] / wall, 1) if wall else None,
                   'recorded': recorded, 'foreign_mode_steps': ph['foreign'],
                   'missed_boundaries': ph['missed']}
            meta['phases'].append(rec)
            if bag is not None:
                counts = bag.close({'end_time': dt.datetime.now(dt.timezone.utc).isoformat(), 'phase_record': rec})
                rec['bag'] = str(out / name)
                rec['messages'] = counts
                bags.remove(bag)
            if args.no_progress:
                log(f'protocol: phase {name}: {ph["count"]} steps in {wall:.1f} s, '
                    f'{ph["missed"]} boundaries missed')
            if ph['foreign']:
                raise ProtocolError(f'phase {name}: {ph["foreign"]} steps in another mode (someone else '
                                    'switched the agent?)')
        meta['mode_answers_missing'] = late_answers
        if late_answers:
            log(f'protocol: {late_answers} mode switch answer(s) never arrived (a busy machine delays or '
                'drops service responses); each phase\'s own steps show its mode was applied')
        # back to rest while we shut down
        try:
            driver.request('no_stimulus', 0, 5.0, spin)
        except ProtocolError:
            pass
    finally:
        for bag in bags:
            try:
                bag.close({'interrupted': True})
            except Exception:   # noqa: BLE001
                pass
        if driver is not None:
            driver.destroy_node()
        rclpy.try_shutdown()
        if graph is not None:
            codes = graph.stop()
            meta['exit_codes'] = codes if isinstance(codes, dict) else None
        meta['wall_s'] = round(time.monotonic() - t_run, 1)
        (out / 'protocol.json').write_text(json.dumps(meta, indent=2, default=str))

    # analysis
    results = None
    if not args.no_analysis:
        from fishrig_tools.analyze import AnalyzeError, analyze_paths
        log('protocol: analysing the bags ...')
        try:
            results = analyze_paths([str(out)], str(out / 'analysis'), progress=not args.no_progress)
        except AnalyzeError as err:
            raise ProtocolError(f'analysis failed: {err}') from None
        meta['analysis'] = str(out / 'analysis')
        (out / 'protocol.json').write_text(json.dumps(meta, indent=2, default=str))
    return meta, results


def summary_table(results):
    rows = ['condition       n_left n_right  mean_left mean_right  difference     Welch p  Bhattacharyya'
            '   | paper: left  right   diff   Welch p']
    for name in CONDITIONS:
        r = (results or {}).get('conditions', {}).get(name)
        if r is None:
            rows.append(f'{name:<15} (missing)')
            continue
        pl, pr, pd, pp = PAPER_TABLE4[name]

        def f(v, fmt):
            return format(v, fmt) if isinstance(v, (int, float)) and v is not None and math.isfinite(v) else str(v)
        rows.append(f'{name:<15} {r.get("n_left", 0):>6} {r.get("n_right", 0):>7}  {f(r.get("mean_left"), ".3f"):>9} '
                    f'{f(r.get("mean_right"), ".3f"):>10}  {f(r.get("difference"), "+.3f"):>10}  '
                    f'{f(r.get("welch_p"), ".2e"):>10}  {f(r.get("bhattacharyya"), ".4f"):>13}'
                    f'   |        {pl:.3f}  {pr:.3f} {pd:+.3f}  {pp:.2e}')
    return '\n'.join(rows)


def _external_shutdown():
    try:
        from rclpy.executors import ExternalShutdownException
        return ExternalShutdownException
    except ImportError:
        return KeyboardInterrupt


def main(argv=None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(raw)
    args._argv = raw
    try:
        meta, results = run(args)
    except UsageError as err:
        print(f'protocol: {err}', file=sys.stderr)
        return 2
    except ProtocolError as err:
        print(f'protocol: failed: {err}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, _external_shutdown()):
        print('protocol: interrupted (Ctrl-C); graph stopped, partial bags closed', file=sys.stderr)
        return 130
    print(f'protocol: done in {meta["wall_s"]:.0f} s wall -> {args.out}')
    for ph in meta['phases']:
        print(f'  {ph["phase"]:<26} {ph["steps"]:>5} steps  {ph["wall_s"]:>7.1f} s wall  '
              f'({ph["steps_per_wall_s"]} steps/s, {ph["missed_boundaries"]} missed)'
              f'{"  -> " + ph["bag"] if ph.get("bag") else ""}')
    if results is not None:
        print(summary_table(results))
        print(f'report: {Path(args.out) / "analysis" / "report.md"}')
        if results.get('problems'):
            print('protocol: analysis problems: ' + '; '.join(results['problems']), file=sys.stderr)
            return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
