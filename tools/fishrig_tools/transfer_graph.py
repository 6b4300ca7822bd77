"""tools/transfer --graph-check: the 5-fish row once through the real ROS graph (tools/protocol, strict
lockstep, fish_sim school_model:=ibm), its statistics beside the fast path's for the same seed.

The graph cannot take the fast path's steps one for one: its agent and its school draw from two
generators (q_agent's numpy one, fish_sim's FastRNG), the fast path from one. So the check is of the
statistics: per condition the graph's difference must lie within TOLERANCE of the fast path's for
that seed, or within 3 seed standard deviations of the fast path's cell if that is wider; beside it,
the 1-Wasserstein distance of the two runs' x_real distributions, and between two of the fast
path's seeds (what one seed against another gives) as its yardstick.
"""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

import numpy as np
from scipy.stats import wasserstein_distance

from .cli import RunFailure

TOLERANCE = 0.03        # of the difference right - left; seeds of the fast path spread 0.004-0.014
CONDITIONS = {'centroid_trained': 'learned', 'stay_at_edge': 'stay_at_edge', 'no_stimulus': 'no_stimulus'}


def protocol_command(cfg: dict, seed: int, n_fish: int, out: Path) -> list[str]:
    root = Path(__file__).resolve().parents[2]
    cmd = [str(root / 'tools' / 'protocol'), '--config', 'sim', '--speedup', 'max', '--seed', str(seed),
           '--out', str(out), '--force', '--cache-dir', str(cfg['cache_dir']),
           '--p-ignore', str(cfg['p_ignore']), '--warm-start-steps', str(cfg['warm_steps']), '--no-progress',
           '--set', 'fish_sim.school_model=ibm', '--set', f'fish_sim.n_fish={n_fish}',
           '--set', f'fish_sim.k_neighbours={cfg["k_neighbours"]}']
    if cfg['protocol_path']:
        cmd += ['--protocol', cfg['protocol_path']]
    if cfg['quick']:
        cmd += ['--steps-scale', str(cfg['steps_scale'])]
    return cmd


def read_samples(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """tools/analyze's samples.csv -> condition -> x_real, direction, reward (steps of a known direction)."""
    cols: dict[str, dict[str, list]] = {}
    with open(path, newline='') as fh:
        for row in csv.DictReader(fh):
            if row['direction'] in ('1', '-1') and row['x_real']:
                c = cols.setdefault(row['condition'], {'x_real': [], 'direction': [], 'reward': []})
                c['x_real'].append(float(row['x_real']))
                c['direction'].append(int(row['direction']))
                c['reward'].append(float(row['reward']) if row['reward'] else np.nan)
    return {name: {k: np.array(v) for k, v in c.items()} for name, c in cols.items()}


TABLE_KEYS = ('mean_left', 'mean_right', 'difference', 'welch_p', 'bhattacharyya')


def _fast_x(runs, phase, n_fish) -> dict[int, np.ndarray]:
    """seed -> the fast path's x_real of a phase, from the paper's run (centroid-trained table)."""
    return {run['seed']: run['phases'][phase]['x_real'] for run in runs
            if run['warm'] == 'centroid' and run['school'] == 'ibm' and run['n_fish'] == n_fish}


def compare(rows: list[dict], runs: list[dict], graph: dict, seed: int, n_fish: int,
            cell_stats) -> list[dict]:
    """Per condition: the graph's and the fast path's Table 4/5 quantities, W1 and the verdict."""
    out = []
    for policy, phase in CONDITIONS.items():
        cells = {r['seed']: r for r in rows
                 if r['policy'] == policy and r['school_model'] == 'ibm' and r['n_fish'] == n_fish}
        fast = cells[seed]
        spread = [r['difference'] for r in cells.values()]
        tol = max(TOLERANCE, 3 * float(np.std(spread, ddof=1)) if len(spread) > 1 else 0.0)
        xs = _fast_x(runs, phase, n_fish)
        others = [xs[s] for s in sorted(xs)]
        g = cell_stats(graph[phase], seed) if phase in graph else None
        out.append({
            'policy': policy, 'phase': phase, 'fast': {k: fast[k] for k in TABLE_KEYS},
            'graph': None if g is None else {k: g[k] for k in TABLE_KEYS}, 'tolerance': tol,
            'w1_x_real_graph_fast': (None if g is None
                                     else float(wasserstein_distance(graph[phase]['x_real'], xs[seed]))),
            'w1_x_real_between_fast_seeds': (float(wasserstein_distance(others[0], others[1]))
                                             if len(others) > 1 else None),
            'agrees': g is not None and abs(g['difference'] - fast['difference']) <= tol})
    return out


def run_graph_check(cfg: dict, rows: list[dict], runs: list[dict], cell_stats, log=print) -> dict:
    """Run the protocol through the graph for (first seed, 5 fish or the largest asked) and compare."""
    seed = cfg['seeds'][0]
    n_fish = 5 if 5 in cfg['n_fish'] else cfg['n_fish'][-1]
    out = cfg['out'] / f'graph_ibm{n_fish}_seed{seed}'
    cmd = protocol_command(cfg, seed, n_fish, out)
    log(f'transfer: graph check: {" ".join(cmd)}')
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
        raise RunFailure(f'graph check: tools/protocol exited {proc.returncode}: ' + ' | '.join(tail))
    graph = read_samples(out / 'analysis' / 'samples.csv')
    conditions = compare(rows, runs, graph, seed, n_fish, cell_stats)
    return {'seed': seed, 'n_fish': n_fish, 'folder': out.name, 'command': cmd[1:],
            'tolerance_floor': TOLERANCE, 'conditions': conditions,
            'agrees': all(c['agrees'] for c in conditions)}


def _num(v) -> str:
    return '-' if v is None else f'{v:.3f}'


def report_lines(check: dict | None) -> list[str]:
    if check is None:
        return ['## Through the ROS graph', '', 'Not run (`--graph-check` runs the 5-fish row of the first '
                'seed through the real graph and compares).', '']
    verdict = 'Agrees' if check['agrees'] else 'Disagrees'
    L = ['## Through the ROS graph', '',
         f'The {check["n_fish"]}-fish row of seed {check["seed"]} through the real graph (`tools/protocol '
         f'--config sim --speedup max`, strict lockstep, `fish_sim.school_model=ibm`), in '
         f'`{check["folder"]}/`. The graph\'s agent and school draw from two generators, the fast path '
         'from one, so the steps differ and the statistics are compared: agreement = the differences '
         f'within max({check["tolerance_floor"]}, 3 seed sd). **{verdict}.**',
         '', '| condition | graph: left / right / difference | fast path: left / right / difference | '
         'tolerance | W1 x_real graph-fast | W1 x_real between 2 fast seeds | agrees |',
         '|---|---|---|---|---|---|---|']
    for c in check['conditions']:
        g, f = c['graph'], c['fast']
        gs = '-' if g is None else f'{g["mean_left"]:.3f} / {g["mean_right"]:.3f} / {g["difference"]:.3f}'
        w_gf, w_seeds = c['w1_x_real_graph_fast'], c['w1_x_real_between_fast_seeds']
        L.append(f'| {c["phase"]} | {gs} | {f["mean_left"]:.3f} / {f["mean_right"]:.3f} / '
                 f'{f["difference"]:.3f} | {c["tolerance"]:.3f} | {_num(w_gf)} | {_num(w_seeds)} | '
                 f'{"yes" if c["agrees"] else "no"} |')
    return L + ['']
