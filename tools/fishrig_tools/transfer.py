"""tools/transfer: what a policy learned on one simulated school is worth on another (issue 18, item 8).

Policies: the Q table trained offline on the paper's centroid model (p = 0.6, N = 1e6, the target
switched every K steps: the warm start tools/protocol uses, from the same cache), the same training
on the individual-based school (fish_core.ibm, --train-fish fish), and the baselines stay_at_edge and
no_stimulus. Each learned table goes through the paper's protocol (config/protocol/paper.yaml: train
1800 steps from the table, then 900 steps each of learned, stay_at_edge and no_stimulus, each after
a rest of 120 no_stimulus steps; every phase starts guiding right, the target flips every K = 60
steps) on the fast path, on the centroid model and on individual-based schools of --n-fish fish,
for --seeds seeds. The baselines are the stay_at_edge and no_stimulus phases of the run from the
centroid-trained table (the paper's protocol as tools/protocol runs it).

Per cell (policy, school model, number of fish, seed): the paper's Table 4/5 quantities (mean x_real
guiding left and right, difference = right - left, Welch's p on steps, Bhattacharyya distance of the
two histograms; fishrig_tools.stats as tools/analyze computes them) and, for the individual-based
school, the sim-to-sim gap to the centroid model's run of the same policy and seed measured as
RoboFish does (Hocke et al. 2026): 1-Wasserstein distances between the two models' distributions of
x_real, of the reward and of the per-step displacement of the measured centroid.

Writes DIR/transfer.json (one row per cell), DIR/report.md (tables, the comparison with the lab's
5-versus-8-fish finding), DIR/fig_difference_vs_fish.png, DIR/fig_gap_vs_fish.png and the
individual-based tables in DIR/q_tables/. Reproducible: every run's stream is keyed by (seed,
role, school, number of fish) only, so the engine never changes a number: the tables and then the
protocol runs are two sweeps of fishrig_tools.sweep (--cluster local:N, the default local:2;
--scheduler tcp://HOST:PORT; --jobs N, the forked pool of before, 1: in this process).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.stats import wasserstein_distance

from fish_core.atomic import atomic_write
from fish_core.params import ParameterError

from . import stats, sweep
from .analyze import jsonable
from .cli import RunFailure, UsageError, run_tool
from .protocol_plan import load_protocol, make_plan, train_steps
from .warm_start import warm_start_path

PROG = 'transfer'
ROOT = Path(__file__).resolve().parents[2]
POLICIES = ('centroid_trained', 'ibm_trained', 'stay_at_edge', 'no_stimulus')
#: policy -> (warm start whose protocol run it is read from, phase)
POLICY_SOURCE = {'centroid_trained': ('centroid', 'learned'), 'ibm_trained': ('ibm', 'learned'),
                 'stay_at_edge': ('centroid', 'stay_at_edge'), 'no_stimulus': ('centroid', 'no_stimulus')}
GAP_QUANTITIES = ('x_real', 'reward', 'displacement')
BINS = 20
PERMUTATIONS = 2000
QUICK = {'steps_scale': 0.1, 'warm_steps': 20_000}
LAB_FINDING = ('the lab\'s PPO guidance of live rummy-nose tetras worked with 5 fish and degraded '
               'markedly with 8')


def _fish_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise UsageError(f'--n-fish: expected comma-separated whole numbers >= 1, got {text!r}') from None
    if not values or min(values) < 1 or len(set(values)) != len(values):
        raise UsageError(f'--n-fish: expected distinct whole numbers >= 1, got {text!r}')
    return sorted(values)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='tools/transfer', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=str(ROOT / 'runs' / 'transfer'), help='output folder')
    ap.add_argument('--n-fish', default='1,3,5,8', help='fish of the individual-based schools (1,3,5,8)')
    ap.add_argument('--seeds', type=int, default=3, help='seeds 0..S-1 per cell (default 3)')
    ap.add_argument('--first-seed', type=int, default=0, help='the first seed (default 0)')
    ap.add_argument('--train-fish', type=int, default=5,
                    help='fish of the school the ibm_trained table learns on (default 5)')
    ap.add_argument('--k-neighbours', type=int, default=2, help='top-k neighbours of every fish (2)')
    ap.add_argument('--warm-steps', type=float, default=None,
                    help="offline training steps N of both tables (default: the protocol's, 1e6)")
    ap.add_argument('--protocol', default=None, help='protocol file (default config/protocol/paper.yaml)')
    ap.add_argument('--quick', action='store_true',
                    help='protocol steps x 0.1 and N = 2e4: seconds, for the suite (not a result)')
    sweep.add_arguments(ap, jobs=True)
    ap.add_argument('--cache-dir', default=str(ROOT / 'runs' / 'cache'),
                    help="centroid warm starts' cache, shared with tools/protocol (default runs/cache)")
    ap.add_argument('--graph-check', action='store_true',
                    help='also run the 5-fish row of the first seed through the real ROS graph '
                         '(tools/protocol, strict lockstep, fish_sim school_model:=ibm) and compare')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def resolve_config(args) -> dict:
    n_fish = _fish_list(args.n_fish)
    if args.seeds < 1:
        raise UsageError(f'--seeds must be >= 1, got {args.seeds}')
    engine = sweep.resolve(args)
    if args.train_fish < 1 or args.k_neighbours < 1:
        raise UsageError('--train-fish and --k-neighbours must be >= 1')
    protocol = load_protocol(args.protocol)           # ProtocolFileError is a UsageError
    if protocol.warm_start is None:
        raise UsageError(f'--protocol {protocol.path}: the transfer study needs a warm_start block')
    scale = QUICK['steps_scale'] if args.quick else 1.0
    plan, k = make_plan(protocol, scale)
    phases = {p.name for p in plan if p.recorded}
    missing = {'learned', 'stay_at_edge', 'no_stimulus'} - phases
    if missing:
        raise UsageError(f'--protocol {protocol.path}: no recorded phase {", ".join(sorted(missing))}')
    ws = protocol.warm_start
    steps = args.warm_steps if args.warm_steps is not None else (QUICK['warm_steps'] if args.quick
                                                                else ws.steps)
    if not (math.isfinite(steps) and steps >= 1 and steps == int(steps)):
        raise UsageError(f'--warm-steps must be a whole number >= 1, got {args.warm_steps}')
    return {'n_fish': n_fish, 'seeds': list(range(args.first_seed, args.first_seed + args.seeds)),
            'plan': plan, 'switch_every': k, 'n_train': train_steps(plan), 'protocol': protocol.name,
            'p_ignore': ws.p_ignore, 'warm_steps': int(steps),
            'warm_switch_every': k if ws.switch_every is None else ws.switch_every,
            'train_fish': args.train_fish, 'k_neighbours': args.k_neighbours, 'quick': args.quick,
            'engine': engine, 'out': Path(args.out), 'cache_dir': Path(args.cache_dir),
            'steps_scale': scale, 'protocol_path': args.protocol, 'graph_check': args.graph_check}


# -- the schools on the fast path -----------------------------------------------------------------

def _ibm_params(cfg: dict, n_fish: int):
    from fish_core.ibm import IBMParams
    return IBMParams(n_fish=n_fish, k_neighbours=cfg['k_neighbours'], p_ignore=cfg['p_ignore'])


def make_school(cfg: dict, school: str, n_fish: int, key: list[int]):
    """The fast path's school (FastSim: the centroid model; FastIBM) with its own stream."""
    from fish_core.fast import FastRNG, FastSim
    from fish_core.params import SchoolParams
    rng = FastRNG.from_seed(key)
    if school == 'centroid':
        return FastSim(school=SchoolParams(p_ignore=cfg['p_ignore']), rng=rng)
    from fish_core.ibm_fast import FastIBM
    return FastIBM(_ibm_params(cfg, n_fish), rng=rng)


def _position(sim) -> tuple[float, float]:
    """The measured centroid (viewport units) in the sim's frame, now."""
    if hasattr(sim, 'measured'):
        return sim.measured[0], sim.measured[1]
    return sim.positions[0]


def _step(sim, mode: str, q, n_start: int, n_total: int, mirror: bool) -> tuple[float, float]:
    """One agent step; the measured centroid after it, in the frame the step guided in (before the
    world is mirrored when ``mirror``: the target switches at the next step)."""
    _, rec = sim.run(mode, 1, q, n_start=n_start, n_total=n_total, record=True,
                     switch_every=1 if mirror else 0)
    if len(rec) == 4:                     # FastIBM: (states, actions, rewards, measurements)
        return float(rec[3][0, 0]), float(rec[3][0, 1])
    # FastSim: x from the reward (2 (x - 1/2), the centroid stays in [0, 1]); the mirror keeps y
    return float(rec[2][0]) / 2.0 + 0.5, float(sim.positions[0][1])


def step_schedule(plan) -> tuple[list[str], np.ndarray]:
    """(mode, target direction) of every agent step of the plan, in order: each phase starts in its
    own direction and flips every K steps, as q_agent does."""
    modes, directions = [], []
    for phase in plan:
        for n in range(phase.steps):
            flips = n // phase.switch_every if phase.switch_every > 0 else 0
            modes.append(phase.mode)
            directions.append(phase.direction * (-1) ** flips)
    return modes, np.array(directions, dtype=np.int64)


def run_protocol(cfg: dict, sim, q: np.ndarray) -> dict:
    """The plan on the fast path from Q table ``q`` (trained on in train phases, as the agent does):
    per recorded phase, x_real, y_real and direction at each step boundary (what agent/step holds),
    the reward and the displacement of the step, all in the world's frame."""
    modes, d = step_schedule(cfg['plan'])
    pos = np.empty((len(modes) + 1, 2))
    x, y = _position(sim)
    pos[0] = (x, y) if d[0] > 0 else (1.0 - x, y)
    trained = 0
    for i, mode in enumerate(modes):
        mirror = i + 1 < len(modes) and d[i + 1] != d[i]
        x, y = _step(sim, mode, q, trained, cfg['n_train'], mirror)
        pos[i + 1] = (x, y) if d[i] > 0 else (1.0 - x, y)
        trained += mode == 'train'
    out, g = {}, 0
    for phase in cfg['plan']:
        sl = slice(g, g + phase.steps)
        if phase.recorded:
            xr = pos[sl, 0]
            out[phase.name] = {
                'x_real': xr, 'direction': d[sl],
                'reward': d[sl] * (2.0 * np.clip(xr, 0.0, 1.0) - 1.0),
                'displacement': np.hypot(*(pos[g + 1:g + phase.steps + 1] - pos[sl]).T)}
        g += phase.steps
    return out


# -- tasks (worker processes) ---------------------------------------------------------------------

def train_warm_start(task: dict) -> dict:
    """One policy's offline table: the centroid one from tools/protocol's cache (trained there if
    absent), the individual-based one trained here (~10 s per 1e6 steps with 5 fish)."""
    cfg, seed = task['cfg'], task['seed']
    t0 = time.monotonic()
    if task['warm'] == 'centroid':
        from fish_core.study import ensure_warm_start_q
        path = warm_start_path(cfg['cache_dir'], cfg['p_ignore'], cfg['warm_steps'], seed,
                               cfg['warm_switch_every'])
        q, meta = ensure_warm_start_q(path, p=cfg['p_ignore'], N=cfg['warm_steps'], seed=seed,
                                      switch_every=cfg['warm_switch_every'])
        source = str(path)
    else:
        from fish_core.fast import FastRNG
        from fish_core.ibm_fast import train_ibm
        ibm = _ibm_params(cfg, cfg['train_fish'])
        q = train_ibm(cfg['warm_steps'], ibm, rng=FastRNG.from_seed([seed, 7, ibm.n_fish, ibm.k_neighbours]),
                      switch_every=cfg['warm_switch_every'])
        meta = {'source': 'tools/transfer (fish_core.ibm_fast.train_ibm)', 'school_model': 'ibm',
                'p': cfg['p_ignore'], 'N': cfg['warm_steps'], 'seed': seed, 'trial': 0,
                'switch_every': cfg['warm_switch_every'], 'state_variant': 'paper',
                'ibm': {k: v for k, v in asdict(ibm).items() if k != 'virtual_offsets'}}
        source = f'q_tables/q_ibm_n{ibm.n_fish}_seed{seed}.npz'
    return dict(task, q=q, meta=meta, source=source, seconds=time.monotonic() - t0)


def protocol_task(task: dict) -> dict:
    """One protocol run: a table through the plan on one school, its stream keyed by
    (seed, warm start, school, number of fish)."""
    cfg = task['cfg']
    key = [task['seed'], 1 + ('centroid', 'ibm').index(task['warm']),
           ('centroid', 'ibm').index(task['school']), task['n_fish'] or 0]
    sim = make_school(cfg, task['school'], task['n_fish'], key)
    return dict(task, phases=run_protocol(cfg, sim, np.array(task['q'], dtype=np.float64)))


def _warm_up():
    from fish_core import fast, ibm_fast
    fast.warm_up()
    ibm_fast.warm_up()       # compiled once before the pool forks: its workers inherit it


def _label(task) -> str:
    school = f' on {task["school"]} {task["n_fish"] or ""}'.rstrip() if 'school' in task else ''
    return f'{task["warm"]} table seed={task["seed"]}{school}'


def run_study(cfg: dict, progress: bool = True) -> tuple[list[dict], list[dict], dict]:
    """(warm starts, protocol runs, the sweeps' record) of every seed, school and number of fish."""
    # cost: progress units, about 0.2 s each (an individual-based table: 1e6 steps ~ 10 s)
    ibm_cost = max(1, cfg['warm_steps'] // 20_000)
    warm_tasks = [{'cfg': cfg, 'warm': w, 'seed': s, 'cost': 1 if w == 'centroid' else ibm_cost}
                  for s in cfg['seeds'] for w in ('centroid', 'ibm')]
    schools = [('centroid', None)] + [('ibm', n) for n in cfg['n_fish']]
    runs = [{'cfg': cfg, 'warm': w, 'seed': s, 'school': school, 'n_fish': n,
             'cost': 1 if school == 'centroid' else 3}
            for s in cfg['seeds'] for w in ('centroid', 'ibm') for school, n in schools]
    common = dict(progress=progress, cost=lambda t: t['cost'], unit='', label=_label, warm_up=_warm_up)
    first = sweep.run(train_warm_start, warm_tasks, cfg['engine'], desc=f'{PROG} tables', **common)
    warms = first.results
    q_of = {(w['warm'], w['seed']): w['q'] for w in warms}
    for run in runs:
        run['q'] = q_of[(run['warm'], run['seed'])]
    second = sweep.run(protocol_task, runs, cfg['engine'], desc=f'{PROG} runs', **common)
    record = dict(second.record, tasks=first.record['tasks'] + second.record['tasks'],
                  retried=first.record['retried'] + second.record['retried'])
    return warms, second.results, record


# -- rows -----------------------------------------------------------------------------------------

def cell_stats(phase: dict, seed: int) -> dict:
    """The paper's Table 4/5 quantities of one phase (fishrig_tools.stats, as tools/analyze)."""
    st = stats.direction_stats(phase['x_real'], phase['direction'], stats.bin_edges(BINS), PERMUTATIONS,
                               seed)
    aware = st['autocorrelation_aware']
    return {'n_left': st['n_left'], 'n_right': st['n_right'], 'mean_left': st['mean_left'],
            'mean_right': st['mean_right'], 'difference': st['difference'], 'welch_t': st['welch_t'],
            'welch_p': st['welch_p'], 'bhattacharyya': st['bhattacharyya'],
            'phase_permutation_p': aware['phase_permutation']['p'],
            'welch_effective_n_p': aware['welch_effective_n']['p'],
            'mean_reward': float(np.mean(phase['reward']))}


def gap(phase: dict, reference: dict) -> dict:
    """RoboFish's sim-to-sim gap (Hocke et al. 2026): 1-Wasserstein distance per quantity."""
    return {f'w1_{name}': float(wasserstein_distance(phase[name], reference[name]))
            for name in GAP_QUANTITIES}


def build_rows(runs: list[dict]) -> list[dict]:
    """One row per policy, school model, number of fish and seed (the centroid model: n_fish None),
    the individual-based rows with their gap to the centroid model's run of the same policy and seed."""
    by = {(r['warm'], r['school'], r['n_fish'], r['seed']): r for r in runs}
    rows = []
    for policy in POLICIES:
        warm, phase = POLICY_SOURCE[policy]
        for (w, school, n, seed), run in sorted(by.items(), key=lambda kv: (kv[0][3], kv[0][2] or 0)):
            if w != warm:
                continue
            data = run['phases'][phase]
            row = {'policy': policy, 'school_model': school, 'n_fish': n, 'seed': seed,
                   'warm_start': warm, 'phase': phase, **cell_stats(data, seed)}
            if phase == 'learned' and 'train' in run['phases']:
                row['train_difference'] = cell_stats(run['phases']['train'], seed)['difference']
            row['gap'] = (None if school == 'centroid'
                          else gap(data, by[(warm, 'centroid', None, seed)]['phases'][phase]))
            rows.append(row)
    return rows


def document(cfg: dict, warms: list[dict], rows: list[dict], wall: float, argv, graph_check=None,
             record=None) -> dict:
    from fish_core.provenance import describe_revision, git_revision, software_versions
    params = {k: cfg[k] for k in ('n_fish', 'seeds', 'protocol', 'switch_every', 'n_train', 'p_ignore',
                                  'warm_steps', 'warm_switch_every', 'train_fish', 'k_neighbours',
                                  'quick')}
    params['plan'] = [p.as_dict() for p in cfg['plan']]
    params['ibm'] = {k: v for k, v in asdict(_ibm_params(cfg, cfg['train_fish'])).items()
                     if k not in ('n_fish', 'virtual_offsets')}
    params.update(bins=BINS, permutations=PERMUTATIONS, gap_quantities=list(GAP_QUANTITIES),
                  displacement='|centroid(step end) - centroid(step start)|, viewport units (x, y)')
    return jsonable({
        'params': params, 'policies': list(POLICIES), 'rows': rows,
        'warm_starts': [{'policy': f'{w["warm"]}_trained', 'seed': w['seed'], 'source': w['source'],
                         'seconds': w['seconds'], 'R': w['meta'].get('R')} for w in warms],
        'software': software_versions('numpy', 'numba', 'scipy', 'matplotlib'),
        'git_revision': describe_revision(git_revision()), 'command': ['tools/transfer'] + list(argv),
        'wall_time_s': wall, 'jobs': cfg['engine']['workers'], 'engine': sweep.describe(cfg['engine']),
        'sweep': record, 'graph_check': graph_check})


# -- outputs --------------------------------------------------------------------------------------

def write_outputs(cfg: dict, warms: list[dict], doc: dict) -> list[str]:
    from fish_core.learner import save_q

    from .transfer_report import plot_figures, report_markdown
    out = cfg['out']
    out.mkdir(parents=True, exist_ok=True)
    for w in warms:
        if w['warm'] == 'ibm':
            save_q(out / w['source'], w['q'], w['meta'])
    atomic_write(out / 'transfer.json', lambda f: f.write(json.dumps(doc, indent=1) + '\n'), binary=False)
    figures = plot_figures(doc, out)
    atomic_write(out / 'report.md', lambda f: f.write(report_markdown(doc, figures)), binary=False)
    return ['transfer.json', 'report.md', *figures, 'q_tables/']


def body(args) -> None:
    from .transfer_report import difference_table
    try:
        cfg = resolve_config(args)
        t0 = time.monotonic()
        warms, runs, record = run_study(cfg, progress=not args.no_progress)
        rows = build_rows(runs)
        check = None
        if cfg['graph_check']:
            from .transfer_graph import run_graph_check
            check = run_graph_check(cfg, rows, runs, cell_stats)
        doc = document(cfg, warms, rows, time.monotonic() - t0, args._argv, check, record)
        files = write_outputs(cfg, warms, doc)
    except ParameterError as err:        # a model parameter out of range; it names it
        raise UsageError(str(err)) from None
    except OSError as err:               # an output that cannot be written
        raise RunFailure(str(err)) from None
    print(f'{PROG}: {len(doc["rows"])} cells ({len(cfg["seeds"])} seed(s), fish {cfg["n_fish"]}) in '
          f'{doc["wall_time_s"]:.1f} s on {doc["engine"]}; guidance (difference right - left):')
    for line in difference_table(doc):
        print('  ' + line)
    print(f'{PROG}: wrote {cfg["out"]}/ ({", ".join(files)})')
    if check is not None:
        verdict = 'agrees with' if check['agrees'] else 'DISAGREES with (report.md)'
        print(f'{PROG}: graph check ({check["n_fish"]} fish, seed {check["seed"]}): {verdict} the fast path')
        if not check['agrees']:
            raise RunFailure('graph check: the graph\'s statistics disagree with the fast path\'s')


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 bad options, 1 the outputs could not be written, 130 Ctrl-C."""
    return run_tool(PROG, build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())
