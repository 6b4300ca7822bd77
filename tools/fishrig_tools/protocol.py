"""A rig protocol (the paper's by default, section 5.2) through the real ROS graph, on any configuration.

  tools/protocol --config sim --out runs/protocol                 # the paper's protocol, simulated school
  tools/protocol --out /tmp/quick --steps-scale 0.1 --speedup 30  # a quick run
  tools/protocol --protocol my_protocol.yaml --out runs/mine      # your own phases (see config/protocol/)
  tools/protocol --namespace tank2 --out runs/tank2               # the whole graph under /tank2
  tools/protocol --config sim-image --console --out runs/watched  # + the rig console: prints its URL
  tools/protocol --policy runs/rl_study/ppo_policy.npz --out runs/ppo   # a PPO policy, not the table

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

Modules: this file is the CLI; protocol_run.py one run (folder, warm start, graph, phases, analysis);
protocol_graph.py its graph; run_leftovers.py the run's processes found by their environment;
protocol_plan.py, protocol_runner.py (the phase loop), protocol_driver.py, phase_bag.py, warm_start.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from fish_core.paper import TABLE4
from fish_node.stop import StopGuard, kill_children

from .cli import RunFailure, UsageError, run_tool
from .protocol_graph import GraphAdapter, start_graph  # noqa: F401  (the API: bench/bench_graph.py)
from .protocol_plan import DEFAULT_PROTOCOL
from .protocol_run import run
from .run_leftovers import kill_run_process, leftover_processes, stop_leftovers  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
CONDITIONS = ('learned', 'stay_at_edge', 'no_stimulus')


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
    p.add_argument('--policy', default=None, metavar='FILE',
                   help='evaluate a PPO policy (DIR/ppo_policy.npz of tools/rl_study) instead of the '
                        'warm-started table: q_agent runs policy:=ppo, the learned phase acts from it; the '
                        'train phase and the warm start are skipped (the policy is trained offline)')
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
    p.add_argument('--attach', action='store_true',
                   help='run on the graph that is already running (tools/graph CONFIG --console: the '
                        'console starts runs this way) instead of starting one: no warm start, seed, '
                        'speed-up or --set (the graph has its own), the domain is $ROS_DOMAIN_ID')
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
    if getattr(args, 'policy', None):
        check_policy_args(args)
    if getattr(args, 'attach', False):
        from .protocol_attach import check_attach
        check_attach(args)


def check_policy_args(args):
    """--policy: a policy file that loads (checked as the agent checks it), and no option of the
    table's training or of a running graph's agent."""
    from fish_core.policy_net import PolicyError, load_policy
    for flag, given in (('--warm-start', args.warm_start), ('--no-warm-start', args.no_warm_start),
                        ('--warm-start-steps', args.warm_start_steps is not None),
                        ('--warm-start-p', args.warm_start_p is not None),
                        ('--warm-start-switch-every', args.warm_start_switch_every is not None),
                        ('--train-steps', args.train_steps), ('--attach', getattr(args, 'attach', False))):
        if given:
            raise UsageError(f'--policy and {flag} exclude each other (a policy is trained offline; '
                             'the rig trains only the table)')
    try:
        load_policy(args.policy)
    except PolicyError as err:
        raise UsageError(f'--policy: {err}') from None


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


def print_done(args, meta, results):
    """The run's summary: timings per phase, the conditions against the paper's Table 4."""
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


def body(args):
    if args.resume:
        args = resume_args(args.resume)
    check_args(args)
    meta, results = run(args)
    print_done(args, meta, results)
    if results is not None and results.get('problems'):
        raise RunFailure('analysis problems: ' + '; '.join(results['problems']))


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 bad arguments (UsageError, a bad protocol file), 1 a run failure
    (ProtocolError: a node died, a stall, the analysis), 130 Ctrl-C (the run unwound: bags closed)."""
    return run_tool('protocol', build_parser(), body, argv, dds_policy=True,
                    interrupted='interrupted (Ctrl-C); graph stopped, partial bags closed')


def guarded_main(argv=None) -> int:
    """:func:`main` with Ctrl-C that always works (tools/protocol runs this).

    Ctrl-C / SIGTERM: the driver's next spin raises KeyboardInterrupt, which unwinds the run as before
    (open bags closed, graph stopped). Not at a random bytecode: one raised inside a callback from C
    (numba's, during the warm start) is swallowed ("Exception ignored") and the run went on. Outside
    the runner (preparing, warm start, analysis), or if the unwinding is not over 1.8 s after the
    signal (or at a second signal), the graph's processes are killed and the protocol exits 130. The
    protocol's own DDS participant and its graph's stay on loopback unless opted in (fish_node.dds,
    put in force by the harness: ``dds_policy``)."""
    guard = StopGuard('protocol', grace=1.8, exit_code=130, second_signal_exits=False).install()
    guard.on_force(kill_children)
    return main(argv)


if __name__ == '__main__':
    sys.exit(guarded_main())
