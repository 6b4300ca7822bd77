"""tools/protocol's graph: fishrig_tools.graph started with the run's overrides, its output in the run's
log folder, its processes marked with the run's folder (run_leftovers.RUN_ENV)."""

from __future__ import annotations

import threading
from pathlib import Path

from .cli import UsageError
from .run_leftovers import RUN_ENV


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


def node_overrides(args, config_nodes, plan_steps, k_used, out, strict, q_path, extra):
    """The run's node parameters over the configuration's: the sim's seed, p and speed-up, the agent's
    protocol settings and checkpoint, then ``extra`` (--set); only for nodes the configuration has (the
    rig has no fish_sim). Returns (overrides {node: {param: value}}, the agent's step period)."""
    overrides = {
        'fish_sim': {**({} if args.speedup is None else {'speedup': args.speedup}),
                     'seed': args.seed, 'p_ignore': args.p_ignore, 'publish_clock': True,
                     **({'lockstep_participants': 'protocol'} if strict else {})},
        'virtual_fish_display': {'use_sim_time': True},
        'q_agent': {'use_sim_time': True, 'mode': 'no_stimulus', 'direction': 1,
                    'train_steps': plan_steps, 'switch_every': k_used, 'seed': args.seed,
                    'checkpoint': str(out / 'q_checkpoint.npz'),
                    'virtual_state_source': args.virtual_state_source, 'log_every': 300},
    }
    step_period = float(extra.get('q_agent', {}).get(
        'step_period', config_nodes.get('q_agent', {}).get('parameters', {}).get('step_period', 1.0)))
    if config_nodes.get('fish_sim', {}).get('parameters', {}).get('lockstep') or strict:
        overrides['fish_sim']['lockstep_step_period'] = step_period
    if q_path:
        overrides['q_agent']['q_table'] = str(Path(q_path).resolve())
    if getattr(args, 'policy', None):      # the learned phase acts from the PPO policy (q_agent policy:=ppo)
        overrides['q_agent'].update(policy='ppo', policy_file=str(Path(args.policy).resolve()))
    for node in list(overrides):
        if node not in config_nodes:
            overrides.pop(node)         # e.g. the rig has no fish_sim: no seed/p/speed-up to set
    for node, params in extra.items():
        overrides.setdefault(node, {}).update(params)
    return overrides, step_period
