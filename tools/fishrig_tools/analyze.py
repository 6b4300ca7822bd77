"""Analyse rosbag2 bags of fishrig runs: paper section 5.2's figures and statistics, and more.

  tools/analyze RUN_DIR --out RUN_DIR/analysis          # protocol folder: one bag per condition
  tools/analyze bags/learned bags/no_stimulus --out out  # bags; condition = bag folder name
  tools/analyze --condition learned=bags/a --condition no_stimulus=bags/b --out out

Writes into --out: report.md, results.json, samples.csv, timeseries.{png,svg} (Fig. 8),
hist_<condition>.{png,svg} (Figs. 9-11), bhattacharyya.{png,svg} (Fig. 12),
learning_curve_<condition>.{png,svg} (training bags). Exit 0: complete; 1: written, but something is
missing (the report says what); 2: bad input, nothing written. Python API: analyze_paths().
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import math
import sys
from pathlib import Path

import numpy as np

from fish_core import topics
from fish_core.paper import TABLE4 as PAPER_TABLE4

from . import bagio, stats
from . import samples as smp
from .cli import RunFailure, UsageError, run_tool

STEP_TYPE = 'fish_msgs/msg/AgentStep'
ORDER = ('learned', 'stay_at_edge', 'no_stimulus', 'heuristic', 'random')
JSON_ENCODING = ('non-finite numbers: NaN (undefined, e.g. a test with too few samples) is null; '
                 '+/-infinity (a Bhattacharyya distance of disjoint histograms) is the string "inf"/"-inf"')


class AnalyzeError(UsageError):
    """Bad input: nothing can be analysed. The message is one line for the user (exit code 2)."""


# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------

def resolve_inputs(paths=(), named=None) -> list[tuple[str, Path]]:
    """[(condition name, bag path)] from bag paths, protocol folders and NAME=PATH pairs."""
    out = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise AnalyzeError(f'{path}: no such file or directory')
        if bagio.is_bag_dir(path):
            out.append((path.name, path))
        elif path.is_file() and path.suffix in ('.mcap', '.db3'):
            out.append((path.parent.name if path.parent.name else path.stem, path))
        elif path.is_dir():
            subs = sorted(p for p in path.iterdir() if bagio.is_bag_dir(p))
            if not subs:
                raise AnalyzeError(f'{path}: not a rosbag2 bag and no bag subfolders in it '
                                   '(expected a bag folder, .mcap/.db3, or a protocol run folder)')
            out += [(p.name, p) for p in subs]
        else:
            raise AnalyzeError(f'{path}: not a rosbag2 bag (expected a bag folder, .mcap or .db3)')
    for name, raw in (named or {}).items():
        path = Path(raw)
        if not (bagio.is_bag_dir(path) or (path.is_file() and path.suffix in ('.mcap', '.db3'))):
            raise AnalyzeError(f'--condition {name}={raw}: not a rosbag2 bag')
        out.append((name, path))
    if not out:
        raise AnalyzeError('no input: give bags, a protocol folder, or --condition NAME=PATH')
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise AnalyzeError(f'two inputs have the condition name {dup[0]!r}; '
                           'name them with --condition NAME=PATH')
    return out


def _order(names):
    def key(n):
        return (2 if n == 'train' else 0 if n in ORDER else 1, ORDER.index(n) if n in ORDER else 0, n)
    return sorted(names, key=key)


def _read_condition_bag(path, info, step_topic, centroid_topic, virtual_topic):
    """The bag's loop topics -> (bag, step, centroid and virtual topics): those asked for, or, when the
    step topic is absent and one namespace holds AgentSteps, that namespace's (``info['namespace']``)."""
    wanted = {step_topic, centroid_topic, virtual_topic, bagio.RUN_INFO_TOPIC}
    bag = bagio.read_bag(path, topics=wanted)
    other = [t for t in bag.topic_of_type(STEP_TYPE) if t != step_topic]
    if step_topic not in bag.topics() and other:
        namespaces = {topics.split_namespace(t, topics.AGENT_STEP) for t in other} - {None}
        if len(namespaces) > 1:
            raise AnalyzeError(f'{path}: the bag holds the steps of several namespaces '
                               f'({", ".join(sorted(namespaces))}); give --step-topic')
        step_topic = other[0]
        if namespaces:
            ns = info['namespace'] = namespaces.pop()
            if centroid_topic == topics.resolve(topics.SCHOOL_CENTROID):    # the default: follow
                centroid_topic = topics.resolve(topics.SCHOOL_CENTROID, ns)
            if virtual_topic == topics.resolve(topics.VIRTUAL_CENTROID):
                virtual_topic = topics.resolve(topics.VIRTUAL_CENTROID, ns)
        bag = bagio.read_bag(path,
                             topics=wanted | {step_topic, centroid_topic, virtual_topic,
                                              topics.resolve(topics.RUN_INFO, info.get('namespace'))})
    return bag, step_topic, centroid_topic, virtual_topic


def load_condition(name, path, step_topic='/agent/step', centroid_topic='/school/centroid',
                   virtual_topic='/virtual/centroid', step_period=1.0, direction=None):
    """Read one bag -> (Samples, info dict with source, problems, warnings, bag facts).

    A bag recorded under a namespace (``/tank1/agent/step``) is found by its AgentStep topic: when
    the step topic asked for is absent and exactly one namespace holds one, the centroid, virtual and
    run-info topics are taken from that namespace too."""
    info = {'bag': str(path), 'source': None, 'problems': [], 'warnings': [], 'truncated': False}
    try:
        bag, step_topic, centroid_topic, virtual_topic = _read_condition_bag(
            path, info, step_topic, centroid_topic, virtual_topic)
    except bagio.BagError as err:
        raise AnalyzeError(str(err)) from None
    info.update(truncated=bag.truncated, storage=bag.storage, message_count=bag.message_count,
                topics={t: {'type': ty,
                            'messages': next((c.count for c in bag.connections if c.topic == t), None)}
                        for t, ty in bag.topics().items()})
    if bag.truncated:
        info['warnings'].append(bag.note)
        info['truncation'] = bag.note
    run_info = bag.run_info()
    info['run_info'] = {k: run_info.get(k) for k in ('label', 'git', 'start_time', 'command')
                        if k in run_info}
    steps = bag.deserialize(step_topic) if step_topic in bag.topics() else []
    if steps:
        s = smp.from_agent_steps(steps, step_topic)
        info['source'] = s.source
    else:
        why = (f'{step_topic} has no messages' if step_topic in bag.topics()
               else f'no {step_topic} topic ({STEP_TYPE})')
        cen = bag.deserialize(centroid_topic) if centroid_topic in bag.topics() else []
        if not cen:
            if bag.message_count == 0:
                info['problems'].append(f'empty bag: no messages at all ({why}, no {centroid_topic})')
            else:
                info['problems'].append(f'nothing to analyse: {why} and no {centroid_topic} messages '
                                        f'(topics present: {", ".join(sorted(bag.topics())) or "none"})')
            s = smp._finish({k: [] for k in smp.FIELDS if k != 't'}, [], '')
            return s, info
        virt = bag.deserialize(virtual_topic) if virtual_topic in bag.topics() else []
        s = smp.from_centroid(cen, virt, step_period, direction, centroid_topic)
        info['source'] = s.source
        info['warnings'].append(f'{why}: steps resampled from {centroid_topic}')
        if direction is None:
            info['problems'].append(f'target direction unknown ({why}; give --direction): '
                                    'cannot split x_real by target direction')
    if s.dropped:
        info['warnings'].append(f'{s.dropped} steps without a finite x_real were left out')
    if bag.note and bag.note not in info['warnings']:
        info['warnings'].append(bag.note)
    return s, info


# --------------------------------------------------------------------------------------------
# analysis
# --------------------------------------------------------------------------------------------

def is_training(name, s):
    modes = s.modes()
    return name == 'train' or (bool(modes) and set(modes) == {'train'})


def condition_result(name, s, info, edges, n_permutations, seed):
    res = {'bag': info['bag'], 'source': info['source'], 'n_steps': len(s), 'modes': s.modes(),
           'truncated': info['truncated'], 'problems': list(info['problems']),
           'warnings': list(info['warnings']), 'run_info': info.get('run_info', {}),
           'reward_mean': float(np.mean(s.reward[np.isfinite(s.reward)])) if np.isfinite(s.reward).any()
           else math.nan}
    if 'truncation' in info:
        res['truncation'] = info['truncation']
    if len(s) == 0 and not res['problems']:
        res['problems'].append('no steps')
    d = s.direction
    st = stats.direction_stats(s.x_real, d, edges, n_permutations, seed)
    res.update(st)
    res['n_unknown_direction'] = int(np.sum(d == 0))
    if len(s) and not any('direction unknown' in p for p in res['problems']):
        if st['n_left'] == 0 or st['n_right'] == 0:
            have = 'right' if st['n_right'] else 'left' if st['n_left'] else 'no'
            res['problems'].append(f'only one target direction in the data ({have} only: n_left = '
                                   f'{st["n_left"]}, n_right = {st["n_right"]}): difference, Welch test '
                                   'and Bhattacharyya distance are undefined')
        elif st['n_left'] < 2 or st['n_right'] < 2:
            res['problems'].append('fewer than 2 steps for a target direction: Welch test undefined')
    if name in PAPER_TABLE4:
        ml, mr, diff, p = PAPER_TABLE4[name]
        res['paper'] = {'mean_left': ml, 'mean_right': mr, 'difference': diff, 'welch_p': p}
    return res


def training_result(name, s, info, window):
    r = s.reward
    ma = stats.moving_average(r, window)
    q = max(1, len(r) // 10)
    return {'bag': info['bag'], 'source': info['source'], 'n_steps': len(s), 'modes': s.modes(),
            'truncated': info['truncated'], 'problems': list(info['problems']),
            'warnings': list(info['warnings']), 'window': int(window),
            'reward_mean': float(np.nanmean(r)) if len(r) and np.isfinite(r).any() else math.nan,
            'reward_first_tenth': (float(np.nanmean(r[:q])) if len(r) and np.isfinite(r[:q]).any()
                                   else math.nan),
            'reward_last_tenth': (float(np.nanmean(r[-q:])) if len(r) and np.isfinite(r[-q:]).any()
                                  else math.nan),
            'moving_average_final': float(ma[-1]) if len(ma) else math.nan}


def jsonable(obj):
    """NaN -> None, +/-inf -> 'inf'/'-inf', numpy scalars/arrays -> Python (see JSON_ENCODING)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return 'inf' if v > 0 else '-inf'
        return v
    return obj


def analyze_paths(paths=(), out_dir='analysis', *, conditions=None, bins=20, step_period=1.0,
                  direction=None, split_modes=False, n_permutations=10000, seed=0, window=50,
                  step_topic='/agent/step', centroid_topic='/school/centroid',
                  virtual_topic='/virtual/centroid', formats=('png', 'svg'), progress=False) -> dict:
    """Analyse bags / protocol folders into out_dir; returns the results dict (also results.json).

    Raises AnalyzeError on bad input (nothing written). Problems of single conditions (missing
    topics, one direction only, ...) are reported in results['problems'] and the report instead.
    """
    if int(bins) < 1:
        raise AnalyzeError('--bins must be >= 1')
    if step_period <= 0:
        raise AnalyzeError('--step-period must be > 0')
    try:
        dir_spec = smp.parse_direction(direction)
    except ValueError as err:
        raise AnalyzeError(str(err)) from None
    inputs = resolve_inputs(paths, conditions)
    edges = stats.bin_edges(bins)
    loaded = load_inputs(inputs, progress, split_modes, step_topic, centroid_topic, virtual_topic,
                         step_period, dir_spec)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AnalyzeError(f'cannot create output folder {out}: {err.strerror}') from None

    results = {'tool': 'fishrig analyze', 'created': dt.datetime.now(dt.timezone.utc).isoformat(),
               'json_encoding': JSON_ENCODING,
               'options': {'bins': int(bins), 'step_period_s': step_period, 'direction': direction,
                           'split_modes': split_modes, 'n_permutations': n_permutations, 'seed': seed,
                           'moving_average_window': window, 'step_topic': step_topic,
                           'centroid_topic': centroid_topic, 'virtual_topic': virtual_topic},
               'bins': {'count': int(bins), 'edges': edges.tolist(), 'range': [0.0, 1.0]},
               'conditions': {}, 'training': {}, 'figures': {}, 'problems': [], 'warnings': []}
    evals, trains = {}, {}
    for name in _order(loaded):
        s, info = loaded[name]
        if is_training(name, s):
            trains[name] = s
            results['training'][name] = training_result(name, s, info, window)
        else:
            evals[name] = s
            results['conditions'][name] = condition_result(name, s, info, edges, n_permutations, seed)
    for group in ('conditions', 'training'):
        for name, res in results[group].items():
            results['problems'] += [f'{name}: {p}' for p in res['problems']]
            results['warnings'] += [f'{name}: {w}' for w in res['warnings']]

    results['gaps'] = protocol_gaps(paths)
    draw_figures(results, evals, trains, edges, window, out, formats)
    write_csv(out / 'samples.csv', loaded)
    results['files'] = {'report': 'report.md', 'results': 'results.json', 'samples': 'samples.csv'}
    write_json(out / 'results.json', results)
    (out / 'report.md').write_text(render_report(results))
    return results


def load_inputs(inputs, progress, split_modes, step_topic, centroid_topic, virtual_topic, step_period,
                dir_spec):
    """[(name, path), ...] -> {condition: (Samples, info)}; with ``split_modes`` a bag holding several
    agent modes becomes one condition per mode."""
    loaded = {}
    iterator = inputs
    if progress:
        from tqdm import tqdm
        iterator = tqdm(inputs, desc='reading bags', unit='bag', file=sys.stderr, leave=False)
    for name, path in iterator:
        s, info = load_condition(name, path, step_topic, centroid_topic, virtual_topic, step_period, dir_spec)
        if split_modes and len(set(s.mode) - {''}) > 1:
            for mode in sorted(set(s.mode)):
                key = mode if mode not in loaded else f'{name}/{mode}'
                loaded[key] = (s.select([m == mode for m in s.mode]), dict(info, split_from=name))
        else:
            loaded[name] = (s, info)
    return loaded


def draw_figures(results, evals, trains, edges, window, out, formats):
    """The time series, histograms, Bhattacharyya bars and learning curves (results['figures'])."""
    from . import plots
    figs = results['figures']
    figs['timeseries'] = plots.timeseries({n: evals[n] for n in evals} or trains, out, formats)
    for name, res in results['conditions'].items():
        if res['n_left'] or res['n_right']:
            figs[f'hist_{name}'] = plots.histograms(name, res, edges, out, formats)
    bvals = {n: r['bhattacharyya'] for n, r in results['conditions'].items()}
    if bvals:
        sizes = {n: (r['n_left'], r['n_right']) for n, r in results['conditions'].items()}
        figs['bhattacharyya'] = plots.bhattacharyya_bars(bvals, out, formats, sizes)
    for name, s in trains.items():
        if len(s):
            figs[f'learning_curve_{name}'] = plots.learning_curve(name, s, window, out, formats)


def write_csv(path, loaded):
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['condition', 'step', 't', 'direction', 'x_real', 'y_real', 'x_virtual', 'reward', 'mode',
                    'stamp_ns'])
        for name, (s, _) in loaded.items():
            for i in range(len(s)):
                w.writerow([name, int(s.step[i]), f'{s.t[i]:.6f}', int(s.direction[i]), _num(s.x_real[i]),
                            _num(s.y_real[i]), _num(s.x_virtual[i]), _num(s.reward[i]),
                            s.mode[i] if i < len(s.mode) else '', int(s.stamp_ns[i])])


def _num(v):
    return '' if not np.isfinite(v) else repr(float(v))


def write_json(path, results):
    tmp = Path(str(path) + '.tmp')
    tmp.write_text(json.dumps(jsonable(results), indent=2, allow_nan=False) + '\n')
    tmp.replace(path)


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------

def _f(v, fmt='.3f'):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return 'n/a'
    if isinstance(v, float) and math.isinf(v):
        return 'inf' if v > 0 else '-inf'
    return format(v, fmt)


def _p(v):
    return _f(v, '.3g') if not (isinstance(v, float) and math.isfinite(v) and v < 1e-3) else f'{v:.2e}'


def protocol_gaps(paths) -> list[dict]:
    """The gaps (a process down and back, a protocol resumed) that tools/protocol listed in the
    protocol.json of each protocol folder among ``paths``."""
    gaps = []
    for raw in paths:
        meta_path = Path(raw) / 'protocol.json'
        if not meta_path.is_file():
            continue
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            continue
        gaps += [g for g in meta.get('gaps', []) if isinstance(g, dict)]
    return gaps


def render_report(results) -> str:
    """report.md: what is missing, the inputs, the paper's tables and tests, the figures, training."""
    conds, trains = results['conditions'], results['training']
    L = ['# fishrig analysis report', '',
         f'Created {results["created"]} by `tools/analyze`. Bins: {results["bins"]["count"]} equal bins over '
         f'[0, 1] (same for every condition). Difference = mean(target right) - mean(target left).', '']
    if results['problems']:
        L += ['## What is missing', ''] + [f'- {p}' for p in results['problems']] + ['']
    if results['warnings']:
        L += ['## Warnings', ''] + [f'- {w}' for w in results['warnings']] + ['']
    if results.get('gaps'):
        L += ['## Gaps (a process died and came back, or the run was resumed)', '',
              '| phase | cause | back after (s) | steps lost |', '|---|---|---|---|']
        L += [f"| {g.get('phase')} | {g.get('cause')} | {g.get('restarted_after_s', '-')} | "
              f"{g.get('steps_lost', '-')} |" for g in results['gaps']] + ['']
    L += _report_inputs(conds, trains)
    if conds:
        L += _report_means(conds) + _report_autocorrelation(conds) + _report_bhattacharyya(conds)
    L += _report_figures(results['figures'], conds)
    if trains:
        L += _report_training(trains, results['figures'])
    L += ['## Files', '', '- `results.json`: every number of this report. ' + JSON_ENCODING + '.',
          '- `samples.csv`: per-step samples (condition, step, t, direction, x_real, y_real, x_virtual, '
          'reward, mode, stamp_ns); direction +1 right, -1 left, 0 unknown; empty cell = NaN.',
          '- figures as PNG and SVG.', '']
    return '\n'.join(L)


def _report_inputs(conds, trains):
    """The conditions' and training bags, their source of steps and modes."""
    L = []
    L += ['## Inputs and data source', '',
          '| condition | bag | source of the steps | steps | modes | truncated |',
          '|---|---|---|---|---|---|']
    for group in (conds, trains):
        for name, r in group.items():
            modes = ', '.join(f'{m or "?"}: {c}' for m, c in r['modes'].items()) or '-'
            L.append(f'| {name} | `{r["bag"]}` | {r["source"] or "none"} | {r["n_steps"]} | {modes} | '
                     f'{"yes" if r["truncated"] else "no"} |')
    L.append('')
    return L


def _report_means(conds):
    """Mean x_real per direction (Table 4) and the Welch test on steps (Table 5)."""
    L = []
    L += ['## Mean x_real per target direction (paper Table 4)', '',
          '| condition | target left | target right | difference (right - left) | n left | n right | '
          'paper left / right / diff |', '|---|---|---|---|---|---|---|']
    for name, r in conds.items():
        pp = r.get('paper')
        ptxt = f'{pp["mean_left"]:.3f} / {pp["mean_right"]:.3f} / {pp["difference"]:.3f}' if pp else '-'
        L.append(f'| {name} | {_f(r["mean_left"])} | {_f(r["mean_right"])} | {_f(r["difference"])} | '
                 f'{r["n_left"]} | {r["n_right"]} | {ptxt} |')
    L += ['', '## Welch two-sided t-test, steps as samples (paper Table 5)', '',
          'As in the paper: every step is one sample. Consecutive steps are autocorrelated, so these '
          'p-values overstate significance; see the next section.', '',
          '| condition | t | df | p | n left | n right | paper p |', '|---|---|---|---|---|---|---|']
    for name, r in conds.items():
        pp = r.get('paper')
        L.append(f'| {name} | {_f(r["welch_t"])} | {_f(r["welch_df"], ".1f")} | {_p(r["welch_p"])} | '
                 f'{r["n_left"]} | {r["n_right"]} | {_p(pp["welch_p"]) if pp else "-"} |')
    return L


def _report_autocorrelation(conds):
    """The phase permutation test and Welch with the effective sample size."""
    L = []
    L += ['', '## Autocorrelation-aware tests (beyond the paper)', '',
          '- **Phase permutation test**: the target-direction labels of whole target phases (contiguous '
          'runs of one direction) are permuted, keeping each phase\'s samples together; statistic = '
          'mean difference (right - left); two-sided p. Its smallest attainable p is limited by the '
          'number of phases (min p).',
          '- **Welch with effective sample size**: n_eff = n (1 - rho1) / (1 + rho1) per direction, '
          'rho1 = lag-1 autocorrelation of x_real within target phases (clipped to [0, 0.999]).', '',
          '| condition | phases (left/right) | permutation p | exact? | min p | rho1 left / right | '
          'n_eff left / right | Welch n_eff p |', '|---|---|---|---|---|---|---|---|']
    for name, r in conds.items():
        a = r['autocorrelation_aware']
        pm, we = a['phase_permutation'], a['welch_effective_n']
        kind = 'exact' if pm['exact'] else f'{pm["n_permutations"]} random'
        L.append(f'| {name} | {pm["n_phases"]} ({pm["n_phases_left"]}/{pm["n_phases_right"]}) | '
                 f'{_p(pm["p"])} | {kind} | '
                 f'{_p(pm["min_p"])} | {_f(we["rho1_left"])} / {_f(we["rho1_right"])} | '
                 f'{_f(we["n_eff_left"], ".1f")} / {_f(we["n_eff_right"], ".1f")} | {_p(we["p"])} |')
    return L


def _report_bhattacharyya(conds):
    """The left/right histograms' Bhattacharyya distance (Fig. 12)."""
    L = []
    L += ['', '## Bhattacharyya distance between the left and right histograms (paper Fig. 12)', '',
          'D_B = -ln(sum_i sqrt(p_i q_i)) over the normalised histograms; inf when they do not overlap.',
          '',
          '| condition | D_B | coefficient BC |', '|---|---|---|']
    for name, r in conds.items():
        L.append(f'| {name} | {_f(r["bhattacharyya"])} | {_f(r["bhattacharyya_coefficient"])} |')
    L.append('')
    return L


def _report_figures(figs, conds):
    """The time series, histograms and Bhattacharyya figures."""
    L = []
    L += ['## Figures', '']
    if figs.get('timeseries'):
        L += ['Time series of x_real and x_virtual, target direction shaded (paper Fig. 8):', '',
              f'![time series]({figs["timeseries"][0]})', '']
    for name in conds:
        if figs.get(f'hist_{name}'):
            L += [f'Histograms of x_real, {name} (orange: bin holding the mean; paper Figs. 9-11):', '',
                  f'![histograms {name}]({figs[f"hist_{name}"][0]})', '']
    if figs.get('bhattacharyya'):
        L += ['Bhattacharyya distance per condition (paper Fig. 12):', '',
              f'![Bhattacharyya distance]({figs["bhattacharyya"][0]})', '']
    return L


def _report_training(trains, figs):
    """Each training bag's reward and learning curve."""
    L = []
    L += ['## Training', '',
          '| bag | steps | mean reward | first 10 % | last 10 % | final moving average |',
          '|---|---|---|---|---|---|']
    for name, r in trains.items():
        L.append(f'| {name} | {r["n_steps"]} | {_f(r["reward_mean"])} | {_f(r["reward_first_tenth"])} | '
                 f'{_f(r["reward_last_tenth"])} | {_f(r["moving_average_final"])} '
                 f'({r["window"]} steps) |')
    L.append('')
    for name in trains:
        if figs.get(f'learning_curve_{name}'):
            L += [f'![learning curve {name}]({figs[f"learning_curve_{name}"][0]})', '']
    return L


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------

def build_parser():
    p = argparse.ArgumentParser(prog='tools/analyze', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('paths', nargs='*', help='bag folders, .mcap/.db3 files, or protocol run folders')
    p.add_argument('--condition', action='append', default=[], metavar='NAME=PATH',
                   help='a bag under an explicit condition name (repeatable)')
    p.add_argument('--out', default='analysis', help='output folder (default: ./analysis)')
    p.add_argument('--bins', type=int, default=20, help='histogram bins over [0, 1] (default 20)')
    p.add_argument('--step-period', type=float, default=1.0,
                   help='step period (s) for resampling the centroid when /agent/step is absent (default 1)')
    p.add_argument('--direction', default=None,
                   help='target direction for bags without /agent/step: left, right, or '
                        'switch:PERIOD_S[:left|right]')
    p.add_argument('--split-modes', action='store_true',
                   help='split a bag holding several agent modes into one condition per mode')
    p.add_argument('--permutations', type=int, default=10000, help='random permutations of the phase test')
    p.add_argument('--seed', type=int, default=0, help='seed of the phase permutation test')
    p.add_argument('--window', type=int, default=50,
                   help='moving-average window of the learning curve (steps)')
    p.add_argument('--step-topic', default='/agent/step')
    p.add_argument('--centroid-topic', default='/school/centroid')
    p.add_argument('--virtual-topic', default='/virtual/centroid')
    p.add_argument('--no-svg', action='store_true', help='PNG figures only')
    return p


def named_conditions(items):
    """--condition NAME=PATH ... -> {name: path}."""
    named = {}
    for item in items:
        name, sep, path = item.partition('=')
        if not sep or not name or not path:
            raise UsageError(f'bad --condition {item!r} (expected NAME=PATH)')
        named[name] = path
    return named


def print_results(res, out):
    for w in res['warnings']:
        print(f'analyze: warning: {w}', file=sys.stderr)
    print(f'analyze: wrote {Path(out) / "report.md"} and results.json')
    print(f'{"condition":<16} {"n_left":>7} {"n_right":>7} {"left":>7} {"right":>7} {"diff":>7} '
          f'{"welch_p":>10} {"perm_p":>8} {"D_B":>7}')
    for name, r in res['conditions'].items():
        perm = r['autocorrelation_aware']['phase_permutation']['p']
        print(f'{name:<16} {r["n_left"]:>7} {r["n_right"]:>7} {_f(r["mean_left"]):>7} '
              f'{_f(r["mean_right"]):>7} {_f(r["difference"]):>7} {_p(r["welch_p"]):>10} {_p(perm):>8} '
              f'{_f(r["bhattacharyya"]):>7}')
    for name, r in res['training'].items():
        print(f'{name:<16} training: {r["n_steps"]} steps, mean reward {_f(r["reward_mean"])}')


def body(args):
    res = analyze_paths(args.paths, args.out, conditions=named_conditions(args.condition), bins=args.bins,
                        step_period=args.step_period, direction=args.direction,
                        split_modes=args.split_modes, n_permutations=args.permutations, seed=args.seed,
                        window=args.window, step_topic=args.step_topic,
                        centroid_topic=args.centroid_topic, virtual_topic=args.virtual_topic,
                        formats=('png',) if args.no_svg else ('png', 'svg'), progress=True)
    print_results(res, args.out)
    if res['problems']:
        raise RunFailure(f'incomplete: {"; ".join(res["problems"])}')


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 nothing can be analysed (AnalyzeError) or bad options, 1 incomplete (a
    condition is missing a direction, ...), 130 Ctrl-C."""
    return run_tool('analyze', build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())
