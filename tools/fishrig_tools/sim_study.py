"""tools/sim_study: the paper's simulation study (section 4.2) on the fast trainer.

For every ignore probability p and number of training steps N: train Q from zero for N steps
(epsilon_n = 1 - n/(N-1)), then follow the greedy policy for M steps and take the mean reward R;
repeat for T trials. The benchmark R_hat is the mean over T_hat trials of the heuristic policy
pi-hat (w_real + 3, clipped). ratio = mean R / R_hat.

Presets: --quick (default; N = 1e2..1e5, 3 trials each) and --paper (N = 1e2..1e7, 10 trials,
10 heuristic trials, M = 9000). Grid options override the preset. Results are reproducible:
the same --seed gives the same numbers whatever the engine and its number of workers: every trial
is a task of fishrig_tools.sweep (--cluster local:N, the default local:2; --scheduler
tcp://HOST:PORT, an existing dask cluster; --jobs N, the forked pool of before, 1: in this process).
--stream picks the random stream and kernel: xoshiro (default, fast.py, the golden files' stream) or
lanes (fast_lanes: 20 trials per vectorised kernel call, the same statistics, other numbers);
results.json's params.stream says which made the numbers.

Writes to --out DIR: results.csv (every trial), results.json (params, rows, seed, software
versions, git revision), fig_reward_vs_N.png/.svg, fig_ratio_vs_N.png/.svg, report.md, and the
trial-0 Q table of every (p, N) in DIR/q_tables/ (q_p{p}_N{N}.npz, loadable with
fish_core.load_q; the rig warm-starts from q_p0.6_N1000000.npz).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import platform
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fish_core import AgentParams, ParameterError, SchoolParams, VirtualParams, save_q
from fish_core.atomic import atomic_write
from fish_core.params import STATE_VARIANTS
from fish_core.study import (  # noqa: F401
    GRID_N,
    GRID_P,
    HEURISTIC_TRIALS,
    STREAMS,
    TRIALS,
    ensure_warm_start_q,
    group_tasks,
    make_task,
    q_table_name,
    run_trial,
    run_trial_group,
    school_fields,
    school_metadata,
    warm_start_metadata,
)

from . import sweep
from .cli import OneLineParser, RunFailure, UsageError, run_tool

PROG = 'sim_study'
ROOT = Path(__file__).resolve().parents[2]
PRESETS = {
    'quick': dict(N_max=10 ** 5, trials=3, heuristic_trials=3),
    'paper': dict(N_max=10 ** 7, trials=TRIALS, heuristic_trials=HEURISTIC_TRIALS),
}


def _float_list(text):
    try:
        return [float(v) for v in text.split(',') if v.strip() != '']
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}') from None


def _count(text):
    """Integer count that also accepts 1e6-style input."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(v) or v != int(v):
        raise argparse.ArgumentTypeError(f'expected a whole number, got {text!r}')
    return int(v)


def build_parser():
    ap = OneLineParser(prog='tools/sim_study', description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    preset = ap.add_mutually_exclusive_group()
    preset.add_argument('--quick', action='store_true', help='N = 1e2..1e5, 3 trials (default)')
    preset.add_argument('--paper', action='store_true', help='full grid: N = 1e2..1e7, 10 trials')
    ap.add_argument('--out', default=None,
                    help='output folder (default runs/sim_study, or runs/sim_study_paper)')
    sweep.add_arguments(ap, jobs=True)
    ap.add_argument('--seed', type=int, default=0, help='study seed (default 0)')
    ap.add_argument('--p', type=_float_list, default=list(GRID_P), metavar='P,P,..',
                    help='ignore probabilities (default 0,0.3,0.6,0.9)')
    ap.add_argument('--N-max', type=_count, default=None, help='largest N of the grid 1e2, 1e3, ...')
    ap.add_argument('--N-min', type=_count, default=100, help='smallest N (default 1e2)')
    ap.add_argument('--trials', type=_count, default=None, help='learning trials per (p, N)')
    ap.add_argument('--heuristic-trials', type=_count, default=None, help='heuristic trials per p')
    ap.add_argument('--M', type=_count, default=9000, help='evaluation steps (default 9000)')
    ap.add_argument('--variants', default='paper',
                    help='state variants, comma-separated: paper, heading (default paper)')
    ap.add_argument('--no-q-tables', action='store_true', help='do not write q_tables/')
    ap.add_argument('--school', choices=('centroid', 'ibm'), default='centroid',
                    help='simulated school: the paper\'s centroid model (default) or the '
                         'individual-based one (fish_core.ibm)')
    ap.add_argument('--n-fish', type=int, default=5, help='--school ibm: number of fish (default 5)')
    ap.add_argument('--k-neighbours', type=int, default=2,
                    help='--school ibm: neighbours each fish reacts to (default 2)')
    ap.add_argument('--stream', choices=STREAMS, default='xoshiro',
                    help='random stream and kernel: xoshiro (default; fast.py, one trial at a time, '
                         'the golden files\' stream) or lanes (fast_lanes: 20 trials per vectorised '
                         'call, ~1.2x, the same statistics, other numbers; centroid school only)')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def resolve_config(args):
    preset = 'paper' if args.paper else 'quick'
    cfg = dict(PRESETS[preset])
    if args.N_max is not None:
        cfg['N_max'] = args.N_max
    if args.trials is not None:
        cfg['trials'] = args.trials
    if args.heuristic_trials is not None:
        cfg['heuristic_trials'] = args.heuristic_trials
    engine = sweep.resolve(args)
    if cfg['trials'] < 1 or cfg['heuristic_trials'] < 1:
        raise UsageError('--trials and --heuristic-trials must be >= 1')
    if args.M < 1:
        raise UsageError(f'--M must be >= 1, got {args.M}')
    if args.N_min < 1 or cfg['N_max'] < args.N_min:
        raise UsageError(f'need 1 <= --N-min <= --N-max, got {args.N_min} and {cfg["N_max"]}')
    Ns = [N for N in (10 ** k for k in range(0, 10)) if args.N_min <= N <= cfg['N_max']]
    if not Ns:
        raise UsageError('no power of ten between --N-min and --N-max')
    if not args.p:
        raise UsageError('--p is empty')
    for p in args.p:
        SchoolParams(p_ignore=p)   # ParameterError names p_ignore
    variants = [v.strip() for v in args.variants.split(',') if v.strip()]
    for v in variants:
        if v not in STATE_VARIANTS:
            raise UsageError(f'--variants: unknown state variant {v!r} '
                             f'(choose from {", ".join(STATE_VARIANTS)})')
    if len(set(variants)) != len(variants) or not variants:
        raise UsageError('--variants must list distinct variants')
    out = (Path(args.out) if args.out
           else ROOT / ('runs/sim_study_paper' if preset == 'paper' else 'runs/sim_study'))
    school = school_fields(args.school, args.n_fish, args.k_neighbours)   # ParameterError names it
    if school and variants != ['paper']:
        raise UsageError('--school ibm supports --variants paper only')
    if school and args.stream != 'xoshiro':
        raise UsageError('--stream lanes runs the centroid school only (not --school ibm)')
    return dict(preset=preset, Ns=Ns, ps=[float(p) for p in args.p], trials=cfg['trials'],
                heuristic_trials=cfg['heuristic_trials'], M=args.M, variants=variants, out=out,
                seed=args.seed, engine=engine, q_tables=not args.no_q_tables, school=school,
                stream=args.stream)


def make_tasks(cfg, agent_base=AgentParams(), school=SchoolParams(), virtual=VirtualParams()):
    tasks = []
    for variant in cfg['variants']:
        agent = AgentParams(**{**asdict(agent_base), 'state_variant': variant})
        for p in cfg['ps']:
            for N in cfg['Ns']:
                for trial in range(cfg['trials']):
                    tasks.append(make_task('learned', p, N, trial, cfg['seed'], cfg['M'], agent, school,
                                           virtual, return_q=(trial == 0)))
    for p in cfg['ps']:      # the heuristic ignores the state variant: one baseline per p
        for trial in range(cfg['heuristic_trials']):
            tasks.append(make_task('heuristic', p, 0, trial, cfg['seed'], cfg['M'], agent_base, school,
                                   virtual))
    return [dict(task, **cfg.get('school', {})) for task in tasks]


def _cost(task):
    return task['N'] + task['M']


def _warm_up(tasks, stream='xoshiro'):
    """Compile / load the numba caches once, here, before the pool forks: its workers inherit them."""
    from fish_core import fast
    fast.warm_up()
    if stream == 'lanes':
        from fish_core import fast_lanes
        fast_lanes.warm_up()
    if any(task.get('school_model') == 'ibm' for task in tasks):
        from fish_core import ibm_fast
        ibm_fast.warm_up()


def _label(task):
    return f'{task["kind"]} variant={task["variant"]} p={task["p"]:g} N={task["N"]} trial={task["trial"]}'


def run_tasks(tasks, engine, progress=True, stream='xoshiro'):
    """Every trial through the sweep engine (largest first): (results, its record); ``lanes``: the
    trials in groups of one kernel call each (study.group_tasks), results in group order."""
    if stream == 'lanes':
        units = group_tasks(tasks)
        swept = sweep.run(run_trial_group, units, engine, desc=PROG, progress=progress,
                          cost=lambda u: sum(_cost(t) for t in u['group']), unit='step',
                          label=lambda u: f'{_label(u["group"][0])} (+{len(u["group"]) - 1} lanes)',
                          warm_up=lambda: _warm_up(tasks, stream))
        return [r for group in swept.results for r in group], swept.record
    swept = sweep.run(run_trial, tasks, engine, desc=PROG, progress=progress, cost=_cost, unit='step',
                      label=_label, warm_up=lambda: _warm_up(tasks))
    return swept.results, swept.record


def summarise(cfg, results):
    heur = {}
    for r in results:
        if r['kind'] == 'heuristic':
            heur.setdefault(r['p'], []).append(r['R'])
    rows_by_variant = {}
    for variant in cfg['variants']:
        rows = []
        for p in cfg['ps']:
            h = heur[p]
            R_hat = float(np.mean(h))
            for N in cfg['Ns']:
                Rs = [r['R'] for r in sorted(results, key=lambda r: r['trial'])
                      if r['kind'] == 'learned' and r['variant'] == variant and r['p'] == p and r['N'] == N]
                R_mean = float(np.mean(Rs))
                rows.append({
                    'p': p, 'N': N, 'trials': len(Rs), 'R_mean': R_mean,
                    'R_std': float(np.std(Rs, ddof=1)) if len(Rs) > 1 else 0.0,
                    'R_hat': R_hat, 'R_hat_std': float(np.std(h, ddof=1)) if len(h) > 1 else 0.0,
                    'R_hat_trials': [float(v) for v in h],
                    'ratio': R_mean / R_hat if R_hat != 0 else float('nan'),
                    'R_trials': [float(v) for v in Rs], 'state_variant': variant,
                    'q_table': f'q_tables/{q_table_name(p, N, variant)}' if cfg['q_tables'] else None,
                })
        rows_by_variant[variant] = rows
    return rows_by_variant


def git_revision():
    try:
        rev = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', 'HEAD'], capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain', '--untracked-files=no'],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return rev + ('+dirty' if dirty else '') if rev else None
    except (OSError, subprocess.SubprocessError):
        return None


def software_versions():
    import matplotlib
    import numba
    import scipy
    return {'python': platform.python_version(), 'numpy': np.__version__, 'numba': numba.__version__,
            'scipy': scipy.__version__, 'matplotlib': matplotlib.__version__, 'platform': platform.platform()}


def _atomic_write_text(path, text):
    atomic_write(path, lambda f: f.write(text), binary=False)


def write_outputs(cfg, results, rows_by_variant, wall, argv, record, agent=AgentParams(),
                  school=SchoolParams(), virtual=VirtualParams()):
    out = cfg['out']
    out.mkdir(parents=True, exist_ok=True)
    files = []
    # every trial
    lines = [['state_variant', 'policy', 'p', 'N', 'trial', 'M', 'R']]
    for r in sorted(results, key=lambda r: (r['kind'] != 'learned', r['variant'], r['p'], r['N'],
                                            r['trial'])):
        lines.append([r['variant'] if r['kind'] == 'learned' else '', r['kind'], f"{r['p']:g}", r['N'],
                      r['trial'], r['M'], repr(r['R'])])
    atomic_write(out / 'results.csv', lambda f: csv.writer(f).writerows(lines), binary=False)
    files.append('results.csv')
    # Q tables (trial 0)
    if cfg['q_tables']:
        for r in results:
            if r['kind'] == 'learned' and r['trial'] == 0:
                a = AgentParams(**r['agent'])
                meta = warm_start_metadata(r['p'], r['N'], cfg['seed'], r['R'], a,
                                           SchoolParams(**r['school']),
                                           VirtualParams(**r['virtual']), r['M'])
                meta.update(school_metadata(r))
                save_q(out / 'q_tables' / q_table_name(r['p'], r['N'], r['variant']), r['q'], meta)
        files.append('q_tables/')
    primary = cfg['variants'][0]
    params = {
        'preset': cfg['preset'], 'p': cfg['ps'], 'N': cfg['Ns'], 'trials': cfg['trials'],
        'heuristic_trials': cfg['heuristic_trials'], 'M': cfg['M'], 'state_variants': cfg['variants'],
        'agent': asdict(agent), 'school': {k: v for k, v in asdict(school).items() if k != 'p_ignore'},
        'virtual': asdict(virtual), 'step_period_s': 1.0, 'direction': +1,
        'initial_positions': {'real': [0.5, 0.5], 'virtual': [0.5, 0.5]},
        'heuristic_lead': 3, 'epsilon': '1 - n/(N-1)', 'stream': cfg.get('stream', 'xoshiro'),
        'evaluation': 'greedy on Q, fresh start, mean of M rewards',
        **(school_metadata(cfg['school']) if cfg.get('school') else {}),
    }
    doc = {
        'params': params, 'rows': rows_by_variant[primary], 'state_variant': primary,
        'rows_by_variant': rows_by_variant, 'seed': cfg['seed'], 'jobs': cfg['engine']['workers'],
        'engine': sweep.describe(cfg['engine']), 'sweep': record,
        'software': software_versions(), 'git_revision': git_revision(),
        'command': ['tools/sim_study'] + list(argv),
        'wall_time_s': wall,
    }
    _atomic_write_text(out / 'results.json', json.dumps(doc, indent=1, sort_keys=False) + '\n')
    files.append('results.json')
    files += plot_figures(cfg, rows_by_variant, out)
    _atomic_write_text(out / 'report.md', report_markdown(cfg, rows_by_variant, doc))
    files.append('report.md')
    return files


def plot_figures(cfg, rows_by_variant, out):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plt.rcParams.update({'font.size': 9, 'svg.fonttype': 'none'})
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    styles = {'paper': ('-', 'o'), 'heading': (':', 's')}
    files = []
    for name, key in (('fig_reward_vs_N', 'R_mean'), ('fig_ratio_vs_N', 'ratio')):
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for ip, p in enumerate(cfg['ps']):
            c = colours[ip % len(colours)]
            for variant, rows in rows_by_variant.items():
                rs = [r for r in rows if r['p'] == p]
                Ns = [r['N'] for r in rs]
                ls, mk = styles.get(variant, ('--', '^'))
                label = f'p = {p:g}' + ('' if len(rows_by_variant) == 1 else f' ({variant})')
                if key == 'R_mean':
                    ax.errorbar(Ns, [r['R_mean'] for r in rs], yerr=[r['R_std'] for r in rs], color=c, ls=ls,
                                marker=mk, ms=4, capsize=2, label=label)
                else:
                    R_hat = rs[0]['R_hat']
                    err = [r['R_std'] / abs(R_hat) if R_hat else 0.0 for r in rs]
                    ax.errorbar(Ns, [r['ratio'] for r in rs], yerr=err, color=c, ls=ls, marker=mk, ms=4,
                                capsize=2, label=label)
            if key == 'R_mean':
                R_hat = [r for r in rows_by_variant[cfg['variants'][0]] if r['p'] == p][0]['R_hat']
                ax.axhline(R_hat, color=c, ls='--', lw=1, label=f'baseline p = {p:g}')
        ax.set_xscale('log')
        ax.set_xlabel('number of training steps N')
        if key == 'R_mean':
            ax.set_ylabel('average reward R')
            ax.set_title('Average reward R (dashed: heuristic baseline R_hat)')
        else:
            ax.axhline(1.0, color='grey', lw=0.8)
            ax.set_ylabel('R / R_hat')
            ax.set_title('Ratio of learned to baseline reward')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        for fmt in ('png', 'svg'):
            fig.savefig(out / f'{name}.{fmt}', dpi=150 if fmt == 'png' else None,
                        metadata={'Date': None} if fmt == 'svg' else None)
            files.append(f'{name}.{fmt}')
        plt.close(fig)
    return files


def _ratio_table(cfg, rows):
    head = '| p | R_hat | ' + ' | '.join(f'N = 1e{int(round(math.log10(N)))}' for N in cfg['Ns']) + ' |'
    sep = '|---|---|' + '---|' * len(cfg['Ns'])
    lines = [head, sep]
    for p in cfg['ps']:
        rs = [r for r in rows if r['p'] == p]
        lines.append(f'| {p:g} | {rs[0]["R_hat"]:.3f} | ' + ' | '.join(f'{r["ratio"]:.2f}' for r in rs)
                     + ' |')
    return lines


def report_markdown(cfg, rows_by_variant, doc):
    primary = cfg['variants'][0]
    L = ['# Simulation study (Nishii & Kawashima, section 4.2)', '',
         f'Preset `{cfg["preset"]}`, seed {cfg["seed"]}, {cfg["trials"]} trials per (p, N), '
         f'R_hat from {cfg["heuristic_trials"]} heuristic trials, M = {cfg["M"]} evaluation steps; '
         f'git {doc["git_revision"]}; wall time {doc["wall_time_s"]:.1f} s on {doc["engine"]}.', '',
         f'## Ratio R / R_hat (state variant `{primary}`)', ''] + _ratio_table(cfg, rows_by_variant[primary])
    L += ['', 'Paper (section 4.2.2): the ratio reaches about 1.0 for p = 0, 0.3, 0.6 for large N and about '
          '0.7 for p = 0.9 at N = 1e7.', '', '## Mean reward R (± std over trials)', '',
          '| p | ' + ' | '.join(f'N = 1e{int(round(math.log10(N)))}' for N in cfg['Ns']) + ' |',
          '|---|' + '---|' * len(cfg['Ns'])]
    for p in cfg['ps']:
        rs = [r for r in rows_by_variant[primary] if r['p'] == p]
        L.append(f'| {p:g} | ' + ' | '.join(f'{r["R_mean"]:.3f} ± {r["R_std"]:.3f}' for r in rs) + ' |')
    if len(rows_by_variant) > 1:
        L += ['', '## State variants side by side (ratio R / R_hat)', '']
        head = '| p | N | ' + ' | '.join(rows_by_variant) + ' |'
        L += [head, '|---|---|' + '---|' * len(rows_by_variant)]
        for p in cfg['ps']:
            for N in cfg['Ns']:
                cells = []
                for v, rows in rows_by_variant.items():
                    r = [r for r in rows if r['p'] == p and r['N'] == N][0]
                    cells.append(f'{r["ratio"]:.2f} ({r["R_mean"]:.3f} ± {r["R_std"]:.3f})')
                L.append(f'| {p:g} | {N:.0e} | ' + ' | '.join(cells) + ' |')
        L += ['', '`heading`: the state also holds whether the school moved towards the target end over the '
              'last step (see ros_ws/src/q_agent/README.md).']
    L += ['', 'Figures: `fig_reward_vs_N.png`, `fig_ratio_vs_N.png`. Every trial: `results.csv`. '
          'Q tables (trial 0): `q_tables/`.', '', '## The sweep', '', *sweep.report_lines(doc['sweep']), '']
    return '\n'.join(L)


def print_summary(cfg, rows_by_variant, wall, files):
    print(f'{PROG}: {cfg["preset"]} grid, {len(cfg["ps"])} p x {len(cfg["Ns"])} N x {cfg["trials"]} trials '
          f'x {len(cfg["variants"])} variant(s) in {wall:.1f} s on {sweep.describe(cfg["engine"])}')
    for variant, rows in rows_by_variant.items():
        print(f'ratio R/R_hat ({variant}):')
        for line in _ratio_table(cfg, rows):
            print('  ' + line)
    print(f'{PROG}: wrote {cfg["out"]}/ ({", ".join(files)})')


def body(args):
    try:
        cfg = resolve_config(args)
        t0 = time.monotonic()
        tasks = make_tasks(cfg)
        results, record = run_tasks(tasks, cfg['engine'], progress=not args.no_progress, stream=cfg['stream'])
        wall = time.monotonic() - t0
        rows_by_variant = summarise(cfg, results)
        files = write_outputs(cfg, results, rows_by_variant, wall, args._argv, record)
    except ParameterError as err:       # a model parameter out of its range; it names it
        raise UsageError(str(err)) from None
    except OSError as err:              # an output that cannot be written
        raise RunFailure(str(err)) from None
    print_summary(cfg, rows_by_variant, wall, files)


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 bad options, 1 the outputs could not be written, 130 Ctrl-C."""
    return run_tool(PROG, build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())
