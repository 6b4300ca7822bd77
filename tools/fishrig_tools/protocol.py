"""A rig protocol (the paper's by default, section 5.2) through the real ROS graph, on any configuration.

  tools/protocol --config sim --out runs/protocol                 # the paper's protocol, simulated school
  tools/protocol --out /tmp/quick --steps-scale 0.1 --speedup 30  # a quick run
  tools/protocol --protocol my_protocol.yaml --out runs/mine      # your own phases (see config/protocol/)
  tools/protocol --namespace tank2 --out runs/tank2               # the whole graph under /tank2
  tools/protocol --config sim-image --console --out runs/watched  # + the rig console: prints its URL

Steps: (1) the protocol file (config/protocol/paper.yaml) gives the phases; (2) warm-start Q from the
offline trainer (paper: p = 0.6, N = 1e6; trained on demand and cached); (3) start the graph (fish_sim
or camera + tracker, virtual_fish_display, q_agent) with the agent in no_stimulus; (4) run the phases
through q_agent/set_mode, each counted in agent/step messages (paper: train 1800, rest, learned 900,
rest, stay_at_edge 900, rest, no_stimulus 900; rests = no_stimulus, nothing shown, not recorded); every
phase starts guiding right and the target flips every K steps; (5) one rosbag2 bag per recorded phase,
DIR/<phase>/, holding exactly that phase's agent/step messages (and the other loop topics meanwhile);
(6) tools/analyze into DIR/analysis/ and a summary table. DIR/protocol.json keeps the parameters,
phase step ranges and timings; DIR/logs/ the nodes' output. The run's progress is published on
protocol/status (the console shows it; --console starts one with the graph and prints its URL). \
Ctrl-C or a dying node stops everything cleanly (the report
names the process). Exit codes: 0 done, 1 a run failure (node died, stall, analysis problem), 2 bad
arguments, 130 Ctrl-C.

Choices where the paper is silent: the target flips every K = 60 steps (1 min at the rig; with
--steps-scale K is capped at half the shortest evaluation phase so both directions occur); every phase
starts guiding right; rests are 120 steps of no_stimulus (the paper: >= 10 min) and are not recorded;
a bag starts at its phase's first agent/step (episode_step 0 in the phase's mode) and ends at its N-th,
so the analysis sees exactly the phase; the warm start is trained with the protocol's own K
(fish_core.study.ensure_warm_start_q, cached in runs/cache/); the graph's own configuration decides
the rest (config/graph/sim.yaml: 1/tau_virtual = 3 1/s, the simulation study's value; the rig's Table
3 value is --set virtual_fish_display.inv_tau_virtual=1.0); each run gets its own ROS_DOMAIN_ID
(--domain-id) so concurrent graphs on one machine never mix, and --namespace puts the whole graph,
its clock and its bags under one namespace so several tanks can share a domain.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import shutil
import sys
import threading
import time
from pathlib import Path

from fish_core.paper import TABLE4
from fish_core.provenance import git_revision
from fish_node.dds import DdsConfigError, apply_policy
from fish_node.stop import StopGuard, kill_children

from .cli import UsageError, check_namespace, choose_domain, parse_sets
from .protocol_plan import DEFAULT_PROTOCOL, load_protocol, make_plan, override, train_steps
from .protocol_runner import ProtocolError, ProtocolRunner
from .warm_start import ensure_warm_start, warm_start_path

ROOT = Path(__file__).resolve().parents[2]
CONDITIONS = ('learned', 'stay_at_edge', 'no_stimulus')
RUN_ENV = 'FISHRIG_RUN'         # every graph process of a run carries its folder (to find leftovers)


def leftover_processes(run_dir):
    """PIDs of processes still running from an earlier incarnation of the run in ``run_dir`` (their
    environment names it): after the protocol process itself was killed, its graph went on."""
    want = f'{RUN_ENV}={Path(run_dir).resolve()}'.encode()
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if want in (entry / 'environ').read_bytes().split(b'\0'):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


def kill_run_process(run_dir, executable):
    """SIGKILL to the run's process(es) whose command line names ``executable`` (not the ``ros2 run``
    wrapper), for fault injection (tests, bench/faults_protocol.py); returns how many."""
    import signal
    killed = 0
    for pid in leftover_processes(run_dir):
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace')
            if executable in cmd and 'ros2' not in cmd.split('\0')[0]:
                os.kill(pid, signal.SIGKILL)
                killed += 1
        except OSError:               # gone meanwhile
            pass
    return killed


def stop_leftovers(run_dir, log=print, timeout=10.0):
    """SIGINT, then SIGKILL, to the leftover graph of a run (nothing else is touched)."""
    import signal
    pids = leftover_processes(run_dir)
    if not pids:
        return 0
    log(f'protocol: stopping {len(pids)} process(es) left running by the previous incarnation')
    for sig in (signal.SIGINT, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + timeout
        while time.monotonic() < end and leftover_processes(run_dir):
            time.sleep(0.1)
        pids = leftover_processes(run_dir)
        if not pids:
            break
    return len(pids)


def save_meta(out, meta, log=print):
    """protocol.json, atomically: --resume reads it after a crash at any moment. A failure (a full
    disk) is said and leaves the previous version."""
    from fish_core.atomic import atomic_write
    text = json.dumps(meta, indent=2, default=str)
    try:
        atomic_write(Path(out) / 'protocol.json', lambda fh: fh.write(text), binary=False)
    except OSError as err:
        log(f'protocol: could not write {Path(out) / "protocol.json"}: {err} (the previous version is kept)')


# ------------------------------------------------------------------------------------------------
# graph
# ------------------------------------------------------------------------------------------------

def start_graph(config, overrides, log_dir, namespace='', run_dir=None, console=False):
    """Start ``config`` with fishrig_tools.graph (each node a `ros2 run` process; ``console``: the rig
    console too); nested ``overrides`` {node: {param: value}}; every process's output goes to
    log_dir/graph.log (with the process name in front), not to the terminal. Returns a GraphAdapter."""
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
            except (ValueError, OSError):   # closed, or a full disk: the run's own checks say so
                pass
    try:
        handle = graph_mod.start_graph(config, overrides=flat, log=log, namespace=namespace,
                                       state_dir=None if run_dir is None else Path(run_dir) / 'state',
                                       env=None if run_dir is None
                                       else {RUN_ENV: str(Path(run_dir).resolve())},
                                       console=console)
    except graph_mod.GraphError as err:
        logfile.close()
        raise UsageError(f'--config {config}: {err}') from None
    return GraphAdapter(handle, logfile)


class GraphAdapter:
    """.dead() -> [report text of each required process down for good], .events (the supervision
    events, a growing list), .stop() -> {name: (code, killed)}."""

    def __init__(self, handle, logfile=None):
        self.h = handle
        self.logfile = logfile
        self.events = handle.events

    def dead(self):
        return [p.report() for p in self.h.check()]

    def stop(self):
        try:
            return self.h.stop()
        finally:
            if self.logfile is not None:
                self.logfile.close()
                self.logfile = None


# ------------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------------

def build_parser():
    p = argparse.ArgumentParser(prog='tools/protocol', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--config', default='sim',
                   help='graph configuration (default sim; sim-image, rig with tools/graph)')
    p.add_argument('--protocol', default=str(DEFAULT_PROTOCOL), metavar='FILE',
                   help='protocol file: phases, K, warm start (default config/protocol/paper.yaml)')
    p.add_argument('--out', default='runs/protocol', help='output folder (default runs/protocol)')
    p.add_argument('--resume', metavar='DIR', default=None,
                   help='continue the run in DIR whose protocol process died (Ctrl-C, kill, power cut): '
                        'its finished phases are kept, the interrupted one is run again (its partial '
                        'bag goes to DIR/interrupted/), with the Q table, sim and display state the '
                        'graph saved; every other option is the original run\'s')
    p.add_argument('--force', action='store_true',
                   help='replace the phase bags/analysis of an existing --out')
    p.add_argument('--seed', type=int, default=0,
                   help='seed of the sim, the agent and the warm start (default 0)')
    p.add_argument('--speedup', type=_speedup, default=None,
                   help="sim /clock speed-up over wall time, or 'max': strict lockstep, as fast as the graph "
                        "can go and the same run for the same seed (default: the configuration's; "
                        "sim: max)")
    p.add_argument('--steps-scale', type=float, default=1.0,
                   help='scale every phase length (e.g. 0.1 for a quick run)')
    p.add_argument('--p-ignore', type=float, default=0.6, help='p of the simulated school (default 0.6)')
    p.add_argument('--train-steps', type=int, default=None,
                   help="steps of each train phase (default: the file's; paper 1800)")
    p.add_argument('--eval-steps', type=int, default=None,
                   help="steps of each recorded evaluation phase (default: the file's; paper 900)")
    p.add_argument('--rest-steps', type=int, default=None,
                   help="no-stimulus rest before each phase that has one "
                        "(default: the file's; paper file 120)")
    p.add_argument('--switch-every', type=int, default=None,
                   help="flip the target direction every K steps (default: the file's, 60; 0 = hold)")
    p.add_argument('--virtual-state-source', choices=('measured', 'commanded'), default='measured',
                   help="q_agent's w_virtual source (default measured)")
    p.add_argument('--warm-start', default=None, metavar='PATH',
                   help='Q table to warm-start from '
                        '(default: offline-trained as the protocol file says, cached)')
    p.add_argument('--no-warm-start', action='store_true', help='start the rig training from Q = 0')
    p.add_argument('--warm-start-steps', type=float, default=None,
                   help="N of the offline warm start (file: 1e6)")
    p.add_argument('--warm-start-p', type=float, default=None,
                   help="p of the offline warm start (file: 0.6)")
    p.add_argument('--warm-start-switch-every', type=int, default=None, metavar='K',
                   help='the offline warm start switches the target every K steps (default: the '
                        'protocol\'s own K); 0 = guide one way only, the table of the paper\'s '
                        'simulation study')
    p.add_argument('--cache-dir', default=str(ROOT / 'runs' / 'cache'),
                   help='where warm-start tables are cached')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='extra node parameter (repeatable; VALUE read as YAML), e.g. --set '
                        'virtual_fish_display.inv_tau_virtual=3.0')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                   help='bag storage (default mcap)')
    p.add_argument('--stall-timeout', type=float, default=30.0,
                   help='wall seconds without an agent/step before the run is declared stalled (default 30)')
    p.add_argument('--startup-timeout', type=float, default=60.0,
                   help='wall seconds to wait for the first step')
    p.add_argument('--domain-id', default='auto',
                   help='ROS_DOMAIN_ID of the run: auto (default) = $ROS_DOMAIN_ID if set, else a random '
                        'private id in 101..199 with localhost-only discovery, '
                        'so concurrent runs never mix')
    p.add_argument('--namespace', default='',
                   help='run the whole graph (and its clock) under this namespace')
    p.add_argument('--console', action='store_true',
                   help='also run the rig console (fish_console) with the graph and print its URL with '
                        'the access token: the page shows the phase, step k of N and the time left from '
                        'protocol/status '
                        '(--set fish_console.port=N to change its port)')
    p.add_argument('--no-analysis', action='store_true', help='skip tools/analyze')
    p.add_argument('--no-progress', action='store_true', help='no progress bars')
    return p


def _speedup(text):
    if text == 'max':
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'max', got {text!r}") from None


def check_args(args):
    if isinstance(args.speedup, float) and (args.speedup <= 0 or not math.isfinite(args.speedup)):
        raise UsageError('--speedup must be > 0 (or max)')
    if not 0.0 <= args.p_ignore <= 1.0:
        raise UsageError('--p-ignore must be in [0, 1]')
    if args.warm_start_p is not None and not 0.0 <= args.warm_start_p <= 1.0:
        raise UsageError('--warm-start-p must be in [0, 1]')
    for name in ('train_steps', 'eval_steps'):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise UsageError(f'--{name.replace("_", "-")} must be >= 1')
    for name in ('rest_steps', 'switch_every', 'warm_start_switch_every'):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise UsageError(f'--{name.replace("_", "-")} must be >= 0')
    if args.warm_start_steps is not None and args.warm_start_steps < 1:
        raise UsageError('--warm-start-steps must be >= 1')
    if args.warm_start and args.no_warm_start:
        raise UsageError('--warm-start and --no-warm-start exclude each other')


def prepare_out(out, force, names):
    out = Path(out)
    leftovers = [out / n for n in (*names, 'analysis', 'protocol.json')] if out.exists() else []
    leftovers = [p for p in leftovers if p.exists()]
    if leftovers and not force:
        raise UsageError(f'{out} already holds a protocol run ({leftovers[0].name}); '
                         'use --force or another --out')
    for p in leftovers:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def resolve_warm_start(args, protocol, k_used, log):
    """(path or None, {'how', 'p_ignore', 'N', 'switch_every'}) of the run's warm start."""
    if args.no_warm_start or (protocol.warm_start is None and not args.warm_start
                              and args.warm_start_steps is None):
        return None, {'how': 'none (Q = 0)', 'p_ignore': None, 'N': None, 'switch_every': None}
    if args.warm_start:
        from fish_core.learner import QTableError, load_q
        from fish_core.params import AgentParams
        try:
            load_q(args.warm_start, AgentParams().q_shape)
        except QTableError as err:
            raise UsageError(f'--warm-start: {err}') from None
        return Path(args.warm_start), {'how': 'given', 'p_ignore': None, 'N': None, 'switch_every': None}
    ws = protocol.warm_start
    p = args.warm_start_p if args.warm_start_p is not None else (ws.p_ignore if ws else 0.6)
    n = int(args.warm_start_steps if args.warm_start_steps is not None else (ws.steps if ws else 1_000_000))
    k = args.warm_start_switch_every
    if k is None:
        k = k_used if ws is None or ws.switch_every is None else ws.switch_every
    cache = warm_start_path(args.cache_dir, p, n, args.seed, k)
    path, how = ensure_warm_start(cache, p, n, args.seed, log, switch_every=k)
    return path, {'how': how, 'p_ignore': p, 'N': n, 'switch_every': k}


def run(args, log=print):
    check_args(args)
    from fishrig_tools.graph import GraphError, load_config
    try:
        config_nodes = {n['name']: n for n in load_config(args.config)['nodes']}
    except GraphError as err:
        raise UsageError(f'--config {args.config}: {err}') from None
    namespace = check_namespace(args.namespace)
    protocol = override(load_protocol(args.protocol), args.train_steps, args.eval_steps, args.rest_steps,
                        args.switch_every)
    plan, k_used = make_plan(protocol, args.steps_scale)
    sim_params = config_nodes.get('fish_sim', {}).get('parameters', {})
    # the speed-up in force: --speedup, else the configuration's own (image mode runs slower)
    speedup = args.speedup if args.speedup is not None else sim_params.get('speedup', 1.0)
    strict = speedup == 'max'
    if strict and 'fish_sim' not in config_nodes:
        raise UsageError(f"--speedup max: configuration {args.config} has no simulated school (fish_sim)")
    resume = getattr(args, 'resume_meta', None)
    domain = choose_domain(str(resume['ros_domain_id']) if resume else args.domain_id)
    overrides_extra = parse_sets(args.set)
    t_run = time.monotonic()
    if resume:
        out = Path(args.out)
        done_phases = {rec['phase'] for rec in resume['phases']}
        todo = [p for p in plan if p.name not in done_phases]
        if not todo:
            raise UsageError(f'--resume {out}: every phase is done already')
        stop_leftovers(out, log)
        interrupted = todo[0]
        partial = out / interrupted.name
        if partial.exists():            # run again from its start: the partial bag is kept aside
            aside = out / 'interrupted'
            aside.mkdir(exist_ok=True)
            k = 1 + sum(1 for q in aside.iterdir() if q.name.startswith(interrupted.name + '-'))
            shutil.move(str(partial), str(aside / f'{interrupted.name}-{k}'))
        log(f'protocol: resuming {out}: {len(done_phases)} phase(s) done, '
            f'phase {interrupted.name} runs again')
    else:
        out = prepare_out(args.out, args.force, [p.name for p in plan if p.recorded])
        todo = plan

    q_path, warm = (Path(resume['warm_start']['path']) if resume and resume['warm_start']['path'] else None,
                    {k: v for k, v in resume['warm_start'].items() if k != 'path'}) if resume else \
        resolve_warm_start(args, protocol, k_used, log)
    log(f'protocol: {protocol.name} ({protocol.path}); warm start: {q_path or "-"} ({warm["how"]})')

    overrides = {
        'fish_sim': {**({} if args.speedup is None else {'speedup': args.speedup}),
                     'seed': args.seed, 'p_ignore': args.p_ignore, 'publish_clock': True,
                     **({'lockstep_participants': 'protocol'} if strict else {})},
        'virtual_fish_display': {'use_sim_time': True},
        'q_agent': {'use_sim_time': True, 'mode': 'no_stimulus', 'direction': 1,
                    'train_steps': train_steps(plan), 'switch_every': k_used, 'seed': args.seed,
                    'checkpoint': str(out / 'q_checkpoint.npz'),
                    'virtual_state_source': args.virtual_state_source, 'log_every': 300},
    }
    step_period = float(overrides_extra.get('q_agent', {}).get(
        'step_period', config_nodes.get('q_agent', {}).get('parameters', {}).get('step_period', 1.0)))
    if sim_params.get('lockstep') or strict:
        overrides['fish_sim']['lockstep_step_period'] = step_period
    if q_path:
        overrides['q_agent']['q_table'] = str(Path(q_path).resolve())
    for node in list(overrides):
        if node not in config_nodes:
            overrides.pop(node)         # e.g. the rig has no fish_sim: no seed/p/speed-up to set
    for node, params in overrides_extra.items():
        overrides.setdefault(node, {}).update(params)

    meta = resume or {'tool': 'fishrig protocol', 'created': dt.datetime.now(dt.timezone.utc).isoformat(),
            'command': ['tools/protocol'] + list(args._argv), 'argv': list(args._argv), 'git': git_revision(),
            'config': args.config, 'protocol': {'name': protocol.name, 'file': protocol.path,
                                                'description': protocol.description},
            'namespace': namespace, 'ros_domain_id': domain, 'seed': args.seed, 'speedup': speedup,
            'steps_scale': args.steps_scale, 'p_ignore': args.p_ignore, 'switch_every': k_used,
            'switch_every_requested': protocol.switch_every,
            'virtual_state_source': args.virtual_state_source,
            'warm_start': {'path': str(q_path) if q_path else None, **warm},
            'plan': [p.as_dict() for p in plan], 'overrides': overrides,
            'phases': [], 'events': [], 'gaps': []}
    if resume:
        meta.setdefault('resumed', []).append({'at': dt.datetime.now(dt.timezone.utc).isoformat(),
                                               'phases_done': sorted(done_phases), 'git': git_revision()})
        meta.setdefault('gaps', []).append({'phase': interrupted.name,
                                            'cause': 'the protocol process stopped; '
                                            'resumed with --resume, the phase ran again from its start',
                                            'restarted_after_s': None, 'steps_lost': 0})
    run_context = {k: meta[k] for k in ('config', 'seed', 'speedup', 'p_ignore', 'switch_every',
                                        'virtual_state_source', 'warm_start', 'namespace')}
    run_context['protocol'] = protocol.name

    def make_bag(phase):
        from .phase_bag import PhaseBag
        info = {'tool': 'fishrig protocol', 'phase': phase.name, 'mode': phase.mode, 'steps': phase.steps,
                'label': f'protocol {args.config} phase {phase.name}', 'git': meta['git'],
                'start_time': dt.datetime.now(dt.timezone.utc).isoformat(), 'command': meta['command'],
                'protocol': run_context}
        return PhaseBag(out / phase.name, args.storage, info, namespace)

    def progress(phase):
        if args.no_progress:
            return None
        from tqdm import tqdm
        # a log file (CI, nohup) gets a line every 15 s, not one per redraw
        return tqdm(total=phase.steps, desc=f'{phase.name:<24}', unit='step', file=sys.stderr, leave=True,
                    dynamic_ncols=True, mininterval=0.1 if sys.stderr.isatty() else 15.0)

    def phase_done(rec):
        meta['phases'].append(rec)
        meta['events'] = prior_events + runner.events
        meta['gaps'] = prior_gaps + runner.gaps
        save_meta(out, meta)            # a later --resume starts after this phase
        if args.no_progress:
            log(f'protocol: phase {rec["phase"]}: {rec["steps"]} steps in {rec["wall_s"]:.1f} s, '
                f'{rec["missed_boundaries"]} boundaries missed')

    from . import protocol_driver

    prior_events, prior_gaps = list(meta.get('events', [])), list(meta.get('gaps', []))
    graph = driver = runner = None
    try:
        log(f'protocol: starting graph {args.config!r} (speed-up '
            f'{"max: strict lockstep" if strict else f"{speedup:g}x"}, seed {args.seed}, '
            f'ROS_DOMAIN_ID={domain}{", namespace " + namespace if namespace else ""})')
        graph = start_graph(args.config, overrides, out / 'logs', namespace, run_dir=out,
                            console=getattr(args, 'console', False))
        if graph.h.console_url:
            # the token is printed here only (not in protocol.json, not in the logs' parameters)
            from .graph import announce_console

            def announce(line):       # from the announcing thread, at once (stdout may be a pipe)
                log(line)
                sys.stdout.flush()
            announce_console(graph.h.console_url, announce, 'protocol: ')
        save_meta(out, meta)
        driver = protocol_driver.start(namespace, strict=strict)
        graph.h.on_event = driver.publish_event
        runner = ProtocolRunner(todo, driver, graph.dead, make_bag, step_period=step_period,
                                stall_timeout=args.stall_timeout, startup_timeout=args.startup_timeout,
                                progress=progress, log=log,
                                context={'config': args.config, 'run_dir': str(out), 'namespace': namespace},
                                events=graph.events, resuming=bool(resume))
        runner.run(on_phase_done=phase_done)
        meta['mode_answers_missing'] = runner.mode_answers_missing
        if runner.mode_answers_missing:
            log(f'protocol: {runner.mode_answers_missing} mode switch answer(s) never arrived '
                '(a busy machine delays or drops service responses); '
                'each phase\'s own steps show its mode was applied')
        driver.request_rest()       # back to rest while we shut down
    finally:
        if runner is not None:
            runner.close_open_bags()
        protocol_driver.stop(driver)
        if graph is not None:
            codes = graph.stop()
            meta['exit_codes'] = codes if isinstance(codes, dict) else None
        meta['wall_s'] = round(time.monotonic() - t_run, 1) + (resume.get('wall_s', 0) if resume else 0)
        phase_wall = sum(ph['wall_s'] for ph in meta['phases'])
        # the graph's throughput: every phase's steps over the phases' wall time (start-up, the
        # warm start and shut-down excluded)
        meta['steps_per_wall_s'] = (round(sum(ph['steps'] for ph in meta['phases']) / phase_wall, 1)
                                    if phase_wall else None)
        if runner is not None:
            meta['events'] = prior_events + runner.events
            meta['gaps'] = prior_gaps + runner.gaps
        save_meta(out, meta)

    results = None
    if not args.no_analysis:
        from fishrig_tools.analyze import AnalyzeError, analyze_paths
        log('protocol: analysing the bags ...')
        try:
            results = analyze_paths([str(out)], str(out / 'analysis'), progress=not args.no_progress)
        except AnalyzeError as err:
            raise ProtocolError(f'analysis failed: {err}') from None
        meta['analysis'] = str(out / 'analysis')
        save_meta(out, meta)
    return meta, results


def summary_table(results, conditions=CONDITIONS):
    rows = ['condition       n_left n_right  mean_left mean_right  difference     Welch p  Bhattacharyya'
            '   | paper: left  right   diff   Welch p']

    def f(v, fmt):
        return format(v, fmt) if isinstance(v, (int, float)) and math.isfinite(v) else str(v)
    for name in conditions:
        r = (results or {}).get('conditions', {}).get(name)
        if r is None:
            rows.append(f'{name:<15} (missing)')
            continue
        paper = TABLE4.get(name)
        ref = (f'   |        {paper.mean_left:.3f}  {paper.mean_right:.3f} {paper.difference:+.3f}  '
               f'{paper.welch_p:.2e}') if paper else ''
        rows.append(f'{name:<15} {r.get("n_left", 0):>6} {r.get("n_right", 0):>7}  '
                    f'{f(r.get("mean_left"), ".3f"):>9} '
                    f'{f(r.get("mean_right"), ".3f"):>10}  {f(r.get("difference"), "+.3f"):>10}  '
                    f'{f(r.get("welch_p"), ".2e"):>10}  {f(r.get("bhattacharyya"), ".4f"):>13}{ref}')
    return '\n'.join(rows)


def resume_args(run_dir):
    """The original run's arguments, from its protocol.json, set up to continue it."""
    path = Path(run_dir) / 'protocol.json'
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f'--resume {run_dir}: cannot read {path} ({err}); '
                         'is it a tools/protocol run?') from None
    if 'argv' not in meta:
        raise UsageError(f'--resume {run_dir}: {path} has no recorded command line '
                         '(made by an older fishrig?)')
    args = build_parser().parse_args(meta['argv'])
    args._argv = meta['argv']
    args.out, args.force, args.resume, args.resume_meta = str(run_dir), False, str(run_dir), meta
    return args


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
        if args.resume:
            args = resume_args(args.resume)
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
    rate = meta['steps_per_wall_s']
    in_phases = f', {rate} steps per wall second in the phases' if rate else ''
    print(f'protocol: done in {meta["wall_s"]:.0f} s wall{in_phases} -> {args.out}')
    for ph in meta['phases']:
        print(f'  {ph["phase"]:<26} {ph["steps"]:>5} steps  {ph["wall_s"]:>7.1f} s wall  '
              f'({ph["steps_per_wall_s"]} steps/s, {ph["missed_boundaries"]} missed)'
              f'{"  -> " + ph["bag"] if ph.get("bag") else ""}')
    if results is not None:
        conditions = [p['phase'] for p in meta['plan'] if p['recorded'] and p['mode'] != 'train']
        print(summary_table(results, conditions))
        print(f'report: {Path(args.out) / "analysis" / "report.md"}')
        if results.get('problems'):
            print('protocol: analysis problems: ' + '; '.join(results['problems']), file=sys.stderr)
            return 1
    return 0


def guarded_main(argv=None) -> int:
    """:func:`main` with Ctrl-C that always works and the DDS policy in force (tools/protocol runs this).

    Ctrl-C / SIGTERM: the driver's next spin raises KeyboardInterrupt, which unwinds the run as before
    (open bags closed, graph stopped). Not at a random bytecode: one raised inside a callback from C
    (numba's, during the warm start) is swallowed ("Exception ignored") and the run went on. Outside
    the runner (preparing, warm start, analysis), or if the unwinding is not over 1.8 s after the
    signal (or at a second signal), the graph's processes are killed and the protocol exits 130. The
    protocol's own DDS participant and its graph's stay on loopback unless opted in (fish_node.dds)."""
    guard = StopGuard('protocol', grace=1.8, exit_code=130, second_signal_exits=False).install()
    guard.on_force(kill_children)
    try:
        apply_policy()
    except DdsConfigError as err:
        print(f'protocol: {err}', file=sys.stderr)
        return 2
    return main(argv)


if __name__ == '__main__':
    sys.exit(guarded_main())
