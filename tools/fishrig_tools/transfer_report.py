"""tools/transfer's report: tables, the comparison with the lab's finding, figures, all
functions of the document transfer.json holds."""

from __future__ import annotations

import math

import numpy as np

from fish_core.paper import TABLE4

from .sweep import report_lines as report_lines_of_sweep
from .transfer_graph import report_lines

GAP_LABELS = {'w1_x_real': 'W1 x_real', 'w1_reward': 'W1 reward', 'w1_displacement': 'W1 displacement'}


def _columns(doc) -> list[tuple[str, int | None]]:
    return [('centroid', None)] + [('ibm', n) for n in doc['params']['n_fish']]


def _label(school, n) -> str:
    return 'centroid model' if school == 'centroid' else f'IBM {n} fish'


def _cells(doc, policy, school, n) -> list[dict]:
    return [r for r in doc['rows'] if r['policy'] == policy and r['school_model'] == school
            and r['n_fish'] == n]


def _values(rows, key) -> np.ndarray:
    return np.array([math.nan if r[key] is None else r[key] for r in rows], dtype=float)


def _mean_sd(v: np.ndarray, fmt='.3f') -> str:
    v = v[np.isfinite(v)]
    if not len(v):
        return '-'
    if len(v) == 1:
        return f'{v[0]:{fmt}}'
    return f'{v.mean():{fmt}} ± {v.std(ddof=1):{fmt}}'


def _p(v: float) -> str:
    return '-' if not math.isfinite(v) else (f'{v:.2g}' if v >= 1e-3 else f'{v:.1e}')


def difference_table(doc) -> list[str]:
    """Guidance (difference right - left, mean ± sd over seeds) per policy and school."""
    cols = _columns(doc)
    lines = ['| policy | ' + ' | '.join(_label(*c) for c in cols) + ' |', '|---|' + '---|' * len(cols)]
    for policy in doc['policies']:
        lines.append(f'| {policy} | ' + ' | '.join(
            _mean_sd(_values(_cells(doc, policy, *c), 'difference')) for c in cols) + ' |')
    return lines


def policy_table(doc, policy) -> list[str]:
    """Paper Table 4/5 layout for one policy: a line per school (means over seeds)."""
    lines = [f'### {policy}', '',
             '| school | mean left | mean right | difference | Welch p (largest) | phase perm. p '
             '(median) | D_B | mean reward |', '|---|---|---|---|---|---|---|---|']
    for school, n in _columns(doc):
        rows = _cells(doc, policy, school, n)
        if not rows:
            continue
        p = _values(rows, 'welch_p')
        perm = _values(rows, 'phase_permutation_p')
        lines.append(f'| {_label(school, n)} | {_mean_sd(_values(rows, "mean_left"))} | '
                     f'{_mean_sd(_values(rows, "mean_right"))} | {_mean_sd(_values(rows, "difference"))} | '
                     f'{_p(float(np.nanmax(p)) if np.isfinite(p).any() else math.nan)} | '
                     f'{_p(float(np.nanmedian(perm)) if np.isfinite(perm).any() else math.nan)} | '
                     f'{_mean_sd(_values(rows, "bhattacharyya"))} | '
                     f'{_mean_sd(_values(rows, "mean_reward"))} |')
    return lines + ['']


def _gap_table(doc) -> list[str]:
    ns = doc['params']['n_fish']
    lines = ['| policy | quantity | ' + ' | '.join(f'{n} fish' for n in ns) + ' |',
             '|---|---|' + '---|' * len(ns)]
    for policy in doc['policies']:
        for key, label in GAP_LABELS.items():
            cells = []
            for n in ns:
                v = np.array([r['gap'][key] for r in _cells(doc, policy, 'ibm', n)], dtype=float)
                cells.append(_mean_sd(v))
            lines.append(f'| {policy} | {label} | ' + ' | '.join(cells) + ' |')
    return lines


def _mean_difference(doc, policy, school, n) -> float:
    v = _values(_cells(doc, policy, school, n), 'difference')
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def _verdict(doc, policy) -> str:
    """5 versus 8 fish in words: a change is one only beyond the seeds' spread (sum of the two sds)."""
    if policy == 'no_stimulus':
        return 'the control: no guidance expected at any size'
    v5, v8 = (_values(_cells(doc, policy, 'ibm', n), 'difference') for n in (5, 8))
    d5, d8 = float(np.nanmean(v5)), float(np.nanmean(v8))
    if not (math.isfinite(d5) and math.isfinite(d8)):
        return 'undefined'
    spread = sum(float(np.nanstd(v, ddof=1)) if len(v) > 1 else 0.0 for v in (v5, v8))
    if d5 <= spread:
        return 'no guidance with 5 fish to degrade (within the seeds\' spread of 0)'
    change = (d8 - d5) / d5
    if abs(d8 - d5) <= spread:
        return (f'8 fish keep the 5-fish guidance ({change:+.0%}, within the seeds\' spread): not the '
                'marked degradation the lab saw')
    if change < 0:
        return (f'8 fish lose {-change:.0%} of the 5-fish guidance'
                + (', a marked degradation as the lab saw' if change <= -0.3 else ''))
    return f'8 fish guide better than 5 ({change:+.0%}): the opposite of the lab\'s finding'


def _transfer_lines(doc) -> list[str]:
    """How much of the centroid-trained table's guidance survives the other school, and how the
    learned tables compare with simply staying at the edge."""
    own = _mean_difference(doc, 'centroid_trained', 'centroid', None)
    L = []
    for n in doc['params']['n_fish']:
        d = {p: _mean_difference(doc, p, 'ibm', n)
             for p in ('centroid_trained', 'ibm_trained', 'stay_at_edge')}
        kept = f'{d["centroid_trained"] / own:.0%}' if math.isfinite(own) and own > 0 else '-'
        L.append(f'- {n} fish: the centroid-trained table keeps {kept} of the guidance it has on its own '
                 f'model ({own:.3f}); centroid-trained {d["centroid_trained"]:.3f}, IBM-trained '
                 f'{d["ibm_trained"]:.3f}, stay_at_edge {d["stay_at_edge"]:.3f}.')
    return L


def lab_comparison(doc) -> list[str]:
    """What the individual-based school says about 5 versus 8 fish, in numbers, beside the lab's
    finding (PPO on live rummy-nose tetras: guidance worked with 5 fish, degraded markedly with 8)."""
    ns = doc['params']['n_fish']
    L = ['## Against the lab\'s finding', '',
         'The lab\'s own follow-up (PPO guidance of live rummy-nose tetras) found that guidance worked '
         'with 5 fish and degraded markedly with 8. The centroid model cannot say anything about the '
         'number of fish; the individual-based school can:', '']
    if not (5 in ns and 8 in ns):
        return L + ['(this run has no 5- and 8-fish schools: run with `--n-fish 1,3,5,8`)', '']
    for policy in doc['policies']:
        by_n = ', '.join(f'{n}: {_mean_difference(doc, policy, "ibm", n):.3f}' for n in ns)
        L.append(f'- **{policy}**: difference by number of fish {by_n}; {_verdict(doc, policy)}.')
    L += ['', 'Between the schools, and against staying at the edge:', '', *_transfer_lines(doc)]
    return L + ['', 'Differences are means over seeds; the per-seed values and their spread are in '
                'the tables above and in `transfer.json`.', '']


def report_markdown(doc, figures) -> str:
    p = doc['params']
    plan = ', '.join(f'{x["phase"]} {x["steps"]}' for x in p['plan'])
    L = ['# Transfer study: policies on the centroid model and on an individual-based school', '',
         f'Protocol `{p["protocol"]}` on the fast path ({plan}; '
         f'target flipped every {p["switch_every"]} steps); offline tables p = {p["p_ignore"]:g}, '
         f'N = {p["warm_steps"]:.0e}, K = {p["warm_switch_every"]}; `ibm_trained` learned on '
         f'{p["train_fish"]} fish (top-{p["k_neighbours"]}); seeds {p["seeds"]}; git {doc["git_revision"]}; '
         f'{doc["wall_time_s"]:.0f} s on {doc["engine"]}.' + (' **Quick form: not a result.**'
                                                                     if p['quick'] else ''), '',
         '## Guidance: difference of mean x_real (right - left), mean ± sd over seeds', '',
         *difference_table(doc), '',
         f'Paper Table 4 (rig, live fish): learned {TABLE4["learned"].difference:.3f}, stay_at_edge '
         f'{TABLE4["stay_at_edge"].difference:.3f}, no_stimulus {TABLE4["no_stimulus"].difference:.3f}.', '',
         '## Per policy (paper Tables 4/5)', '',
         'Welch p on steps, the largest over seeds (steps are autocorrelated, so it overstates the '
         'evidence; the phase permutation p permutes whole target phases, as tools/analyze does).', '']
    for policy in doc['policies']:
        L += policy_table(doc, policy)
    L += ['## Sim-to-sim gap (RoboFish, Hocke et al. 2026)', '',
          '1-Wasserstein distance between the individual-based school\'s and the centroid model\'s '
          'distributions (same policy, same seed) of x_real, of the reward and of the per-step '
          'displacement of the measured centroid (viewport units); mean ± sd over seeds.', '',
          *_gap_table(doc), '', *lab_comparison(doc), *report_lines(doc.get('graph_check')),
          *(['## The sweep', '', *report_lines_of_sweep(doc['sweep']), ''] if doc.get('sweep') else []),
          '## Figures', '']
    L += [f'![{name}]({name})' for name in figures]
    L += ['', '## How the numbers are made', '',
          '- Every protocol run goes through the fast path (fish_core.fast / ibm_fast), one agent step '
          'at a time, as q_agent steps it: epsilon over the train phase\'s steps from the offline '
          'table, each phase starting guiding right, the target flipped every K steps (the world '
          'mirrored), rests of no_stimulus between phases. A sample is what agent/step holds: '
          'x_real at the step\'s boundary and the step\'s target direction.',
          '- The baselines are the stay_at_edge and no_stimulus phases of the run from the '
          'centroid-trained table (the paper\'s protocol as tools/protocol runs it).',
          '- One difference from the graph: the fast path learns the transition of the step before a '
          'switch (in the old frame), the agent node skips it; one update in K.', '']
    return '\n'.join(L)


def plot_figures(doc, out) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    ns = doc['params']['n_fish']
    files = []
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for i, policy in enumerate(doc['policies']):
        c = colours[i % len(colours)]
        per_n = [_values(_cells(doc, policy, 'ibm', n), 'difference') for n in ns]
        ax.errorbar(ns, [np.nanmean(v) for v in per_n],
                    yerr=[np.nanstd(v, ddof=1) if len(v) > 1 else 0 for v in per_n], color=c, marker='o',
                    ms=4, capsize=2, label=f'{policy} (IBM)')
        for n, v in zip(ns, per_n):
            ax.plot([n] * len(v), v, '.', color=c, alpha=0.35, ms=4)
        ax.axhline(_mean_difference(doc, policy, 'centroid', None), color=c, ls='--', lw=1,
                   label=f'{policy} (centroid model)')
    ax.axhline(0.0, color='grey', lw=0.6)
    ax.set_xticks(ns)
    ax.set_xlabel('number of fish (individual-based school)')
    ax.set_ylabel('difference of mean x_real (right - left)')
    ax.set_title('Guidance against the number of fish (dashed: centroid model)')
    ax.legend(fontsize=6.5, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / 'fig_difference_vs_fish.png', dpi=150)
    plt.close(fig)
    files.append('fig_difference_vs_fish.png')
    files.append(_plot_gap(doc, out, plt, colours))
    return files


def _plot_gap(doc, out, plt, colours) -> str:
    ns = doc['params']['n_fish']
    fig, axes = plt.subplots(1, len(GAP_LABELS), figsize=(9.0, 3.2))
    for ax, (key, label) in zip(axes, GAP_LABELS.items()):
        for i, policy in enumerate(doc['policies']):
            means = [np.mean([r['gap'][key] for r in _cells(doc, policy, 'ibm', n)]) for n in ns]
            ax.plot(ns, means, marker='o', ms=4, color=colours[i % len(colours)], label=policy)
        ax.set_xticks(ns)
        ax.set_xlabel('number of fish')
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel('IBM vs centroid model')
    axes[0].legend(fontsize=6.5)
    fig.tight_layout()
    fig.savefig(out / 'fig_gap_vs_fish.png', dpi=150)
    plt.close(fig)
    return 'fig_gap_vs_fish.png'
