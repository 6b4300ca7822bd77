"""One tools/protocol run, from its arguments to its analysis: the plan and the output folder (new, or a
--resume of a killed run), the warm start, the graph and the protocol driver, the phases through the
engine (protocol_runner.py), protocol.json after every phase, then tools/analyze. protocol.py is the
CLI around it."""

from __future__ import annotations

import datetime as dt
import json
import shutil
import sys
import time
from pathlib import Path

from fish_core.provenance import git_revision

from .cli import UsageError, check_namespace, choose_domain, parse_sets
from .protocol_attach import WARM_START as ATTACHED_WARM_START
from .protocol_attach import AttachedGraph, attach_domain
from .protocol_graph import node_overrides, start_graph
from .protocol_plan import load_protocol, make_plan, override, train_steps, without_training
from .protocol_runner import ProtocolError, ProtocolRunner
from .run_leftovers import stop_leftovers
from .warm_start import ensure_warm_start, warm_start_path


def save_meta(out, meta, log=print):
    """protocol.json, atomically: --resume reads it after a crash at any moment. A failure (a full
    disk) is said and leaves the previous version."""
    from fish_core.atomic import atomic_write
    text = json.dumps(meta, indent=2, default=str)
    try:
        atomic_write(Path(out) / 'protocol.json', lambda fh: fh.write(text), binary=False)
    except OSError as err:
        log(f'protocol: could not write {Path(out) / "protocol.json"}: {err} (the previous version is kept)')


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
    if getattr(args, 'policy', None):
        return None, {'how': f'none (policy {args.policy}: trained offline, no train phase)',
                      'p_ignore': None, 'N': None, 'switch_every': None}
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


def set_aside_partial(out, phase):
    """A resumed run's interrupted phase runs again from its start: its partial bag is kept aside."""
    partial = out / phase.name
    if partial.exists():
        aside = out / 'interrupted'
        aside.mkdir(exist_ok=True)
        k = 1 + sum(1 for q in aside.iterdir() if q.name.startswith(phase.name + '-'))
        shutil.move(str(partial), str(aside / f'{phase.name}-{k}'))


class ProtocolRun:
    """``ProtocolRun(args, log).run()`` -> (meta, analysis results or None); args as tools/protocol
    parses them (``args.resume_meta``: the protocol.json of a run to continue)."""

    def __init__(self, args, log=print):
        self.args, self.log = args, log
        self.resume = getattr(args, 'resume_meta', None)
        self.runner = None

    def run(self):
        self.configure()
        self.t_run = time.monotonic()
        self.prepare_folder()
        self.q_path, self.warm = self.warm_start()
        self.log(f'protocol: {self.protocol.name} ({self.protocol.path}); warm start: '
                 f'{self.q_path or "-"} ({self.warm["how"]})')
        self.overrides, self.step_period = node_overrides(
            self.args, self.config_nodes, train_steps(self.plan), self.k_used, self.out, self.strict,
            self.q_path, self.extra)
        if not self.use_sim_time:       # a graph on the wall clock: its nodes stay on it
            for params in self.overrides.values():
                params.pop('use_sim_time', None)
        self.meta = self.make_meta()
        self.prior_events = list(self.meta.get('events', []))
        self.prior_gaps = list(self.meta.get('gaps', []))
        self.run_phases()
        return self.meta, self.analyse()

    def configure(self):
        """The arguments (checked by protocol.check_args) against the configuration and the protocol
        file: the plan, K, the speed-up in force, the ROS domain."""
        from fishrig_tools.graph import GraphError, load_config
        args = self.args
        try:
            config = load_config(args.config)
        except GraphError as err:
            raise UsageError(f'--config {args.config}: {err}') from None
        self.config_nodes = {n['name']: n for n in config['nodes']}
        self.use_sim_time = bool(config['use_sim_time'])     # the rig: the wall clock, no /clock
        self.namespace = check_namespace(args.namespace)
        self.protocol = override(load_protocol(args.protocol), args.train_steps, args.eval_steps,
                                 args.rest_steps, args.switch_every)
        if getattr(args, 'policy', None):
            self.protocol = without_training(self.protocol)
        self.plan, self.k_used = make_plan(self.protocol, args.steps_scale)
        sim_params = self.config_nodes.get('fish_sim', {}).get('parameters', {})
        # the speed-up in force: --speedup, else the configuration's own (image mode runs slower)
        self.speedup = args.speedup if args.speedup is not None else sim_params.get('speedup', 1.0)
        self.strict = self.speedup == 'max'
        if self.strict and 'fish_sim' not in self.config_nodes:
            raise UsageError(f"--speedup max: configuration {args.config} has no simulated school (fish_sim)")
        self.attach = bool(getattr(args, 'attach', False))
        self.domain = attach_domain() if self.attach else \
            choose_domain(str(self.resume['ros_domain_id']) if self.resume else args.domain_id)
        self.extra = parse_sets(args.set)

    def prepare_folder(self):
        """A new run's folder (refused if it holds a run, unless --force); a resumed run's leftovers
        stopped and its interrupted phase set aside. Sets out and todo (the phases to run)."""
        if not self.resume:
            self.out = prepare_out(self.args.out, self.args.force, [p.name for p in self.plan if p.recorded])
            self.todo = self.plan
            return
        self.out = Path(self.args.out)
        self.done_phases = {rec['phase'] for rec in self.resume['phases']}
        self.todo = [p for p in self.plan if p.name not in self.done_phases]
        if not self.todo:
            raise UsageError(f'--resume {self.out}: every phase is done already')
        stop_leftovers(self.out, self.log)
        set_aside_partial(self.out, self.todo[0])
        self.log(f'protocol: resuming {self.out}: {len(self.done_phases)} phase(s) done, '
                 f'phase {self.todo[0].name} runs again')

    def warm_start(self):
        if self.attach:                 # the running agent keeps the table it started from
            return None, dict(ATTACHED_WARM_START)
        if not self.resume:
            return resolve_warm_start(self.args, self.protocol, self.k_used, self.log)
        ws = self.resume['warm_start']
        return (Path(ws['path']) if ws['path'] else None), {k: v for k, v in ws.items() if k != 'path'}

    def make_meta(self):
        """protocol.json's content: a new run's, or the resumed run's with this resumption added."""
        args, resume = self.args, self.resume
        if resume:
            resume.setdefault('resumed', []).append({'at': dt.datetime.now(dt.timezone.utc).isoformat(),
                                                     'phases_done': sorted(self.done_phases),
                                                     'git': git_revision()})
            resume.setdefault('gaps', []).append({'phase': self.todo[0].name,
                                                  'cause': 'the protocol process stopped; resumed with '
                                                  '--resume, the phase ran again from its start',
                                                  'restarted_after_s': None, 'steps_lost': 0})
            return resume
        return {'tool': 'fishrig protocol', 'created': dt.datetime.now(dt.timezone.utc).isoformat(),
                'command': ['tools/protocol'] + list(args._argv), 'argv': list(args._argv),
                'git': git_revision(), 'config': args.config,
                'protocol': {'name': self.protocol.name, 'file': self.protocol.path,
                             'description': self.protocol.description},
                'namespace': self.namespace, 'ros_domain_id': self.domain, 'seed': args.seed,
                'speedup': self.speedup, 'steps_scale': args.steps_scale, 'p_ignore': args.p_ignore,
                'switch_every': self.k_used, 'switch_every_requested': self.protocol.switch_every,
                'virtual_state_source': args.virtual_state_source,
                'warm_start': {'path': str(self.q_path) if self.q_path else None, **self.warm},
                'policy': {'kind': 'ppo', 'file': str(Path(args.policy).resolve())} if getattr(
                    args, 'policy', None) else {'kind': 'table'},
                'plan': [p.as_dict() for p in self.plan], 'attached': self.attach,
                'overrides': {} if self.attach else self.overrides,
                'phases': [], 'events': [], 'gaps': []}

    def make_bag(self, phase):
        from .phase_bag import PhaseBag
        meta = self.meta
        context = {k: meta[k] for k in ('config', 'seed', 'speedup', 'p_ignore', 'switch_every',
                                        'virtual_state_source', 'warm_start', 'namespace')}
        context['protocol'] = self.protocol.name
        info = {'tool': 'fishrig protocol', 'phase': phase.name, 'mode': phase.mode, 'steps': phase.steps,
                'label': f'protocol {self.args.config} phase {phase.name}', 'git': meta['git'],
                'start_time': dt.datetime.now(dt.timezone.utc).isoformat(), 'command': meta['command'],
                'protocol': context}
        return PhaseBag(self.out / phase.name, self.args.storage, info, self.namespace)

    def progress(self, phase):
        if self.args.no_progress:
            return None
        from tqdm import tqdm
        # a log file (CI, nohup) gets a line every 15 s, not one per redraw
        return tqdm(total=phase.steps, desc=f'{phase.name:<24}', unit='step', file=sys.stderr, leave=True,
                    dynamic_ncols=True, mininterval=0.1 if sys.stderr.isatty() else 15.0)

    def phase_done(self, rec):
        self.meta['phases'].append(rec)
        self.keep_events()
        save_meta(self.out, self.meta)            # a later --resume starts after this phase
        if self.args.no_progress:
            self.log(f'protocol: phase {rec["phase"]}: {rec["steps"]} steps in {rec["wall_s"]:.1f} s, '
                     f'{rec["missed_boundaries"]} boundaries missed')

    def keep_events(self):
        self.meta['events'] = self.prior_events + self.runner.events
        self.meta['gaps'] = self.prior_gaps + self.runner.gaps

    def run_phases(self):
        """The graph and the driver started, the phases run; whatever happens, open bags closed, the
        graph stopped and protocol.json written with the timings and events."""
        from . import protocol_driver

        graph = driver = None
        try:
            graph = self.attach_or_start_graph()
            self.announce_console(graph)
            save_meta(self.out, self.meta)
            driver = protocol_driver.start(self.namespace, strict=self.strict, use_sim_time=self.use_sim_time)
            graph.h.on_event = driver.publish_event
            self.drive(driver, graph)
            driver.request_rest()       # back to rest while we shut down
        finally:
            if self.runner is not None:
                self.runner.close_open_bags()
            protocol_driver.stop(driver)
            if graph is not None:
                codes = graph.stop()
                self.meta['exit_codes'] = codes if isinstance(codes, dict) else None
            self.finish_meta()

    def attach_or_start_graph(self):
        where = f'ROS_DOMAIN_ID={self.domain}{", namespace " + self.namespace if self.namespace else ""}'
        if self.attach:
            self.log(f'protocol: on the running graph {self.args.config!r} ({where})')
            return AttachedGraph()
        self.log(f'protocol: starting graph {self.args.config!r} (speed-up '
                 f'{"max: strict lockstep" if self.strict else f"{self.speedup:g}x"}, seed {self.args.seed}, '
                 f'{where})')
        return start_graph(self.args.config, self.overrides, self.out / 'logs', self.namespace,
                           run_dir=self.out, console=getattr(self.args, 'console', False))

    def announce_console(self, graph):
        if not graph.h.console_url:
            return
        # the token is printed here only (not in protocol.json, not in the logs' parameters)
        from .graph import announce_console

        def announce(line):       # from the announcing thread, at once (stdout may be a pipe)
            self.log(line)
            sys.stdout.flush()
        announce_console(graph.h.console_url, announce, 'protocol: ')

    def drive(self, driver, graph):
        args = self.args
        self.runner = ProtocolRunner(self.todo, driver, graph.dead, self.make_bag,
                                     step_period=self.step_period, stall_timeout=args.stall_timeout,
                                     startup_timeout=args.startup_timeout,
                                     progress=self.progress, log=self.log,
                                     context={'config': args.config, 'run_dir': str(self.out),
                                              'namespace': self.namespace},
                                     events=graph.events, resuming=bool(self.resume))
        self.runner.run(on_phase_done=self.phase_done)
        self.meta['mode_answers_missing'] = self.runner.mode_answers_missing
        if self.runner.mode_answers_missing:
            self.log(f'protocol: {self.runner.mode_answers_missing} mode switch answer(s) never arrived '
                     '(a busy machine delays or drops service responses); '
                     'each phase\'s own steps show its mode was applied')

    def finish_meta(self):
        meta = self.meta
        meta['wall_s'] = round(time.monotonic() - self.t_run, 1) + (self.resume.get('wall_s', 0)
                                                                   if self.resume else 0)
        phase_wall = sum(ph['wall_s'] for ph in meta['phases'])
        # the graph's throughput: every phase's steps over the phases' wall time (start-up, the
        # warm start and shut-down excluded)
        meta['steps_per_wall_s'] = (round(sum(ph['steps'] for ph in meta['phases']) / phase_wall, 1)
                                    if phase_wall else None)
        if self.runner is not None:
            self.keep_events()
        save_meta(self.out, meta)

    def analyse(self):
        if self.args.no_analysis:
            return None
        from fishrig_tools.analyze import AnalyzeError, analyze_paths
        self.log('protocol: analysing the bags ...')
        try:
            results = analyze_paths([str(self.out)], str(self.out / 'analysis'),
                                    progress=not self.args.no_progress)
        except AnalyzeError as err:
            raise ProtocolError(f'analysis failed: {err}') from None
        self.meta['analysis'] = str(self.out / 'analysis')
        save_meta(self.out, self.meta)
        return results


def run(args, log=print):
    """One run (see ProtocolRun) -> (meta, analysis results or None)."""
    return ProtocolRun(args, log).run()
