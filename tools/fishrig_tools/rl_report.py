"""tools/rl_study's figures (learning curves) and report.md."""

from __future__ import annotations

import numpy as np

LABELS = {'q_table': 'tabular Q (fast trainer)', 'ppo': 'PPO (JAX)'}
TRAINED = [(learner, school) for learner in ('q_table', 'ppo') for school in ('centroid', 'ibm')]


SMOOTH_UPDATES = 4     # PPO's rollouts: 32 steps each, half a switch period: averaged over 4 (128 steps)


def _mean_curve(runs, key, window=1):
    """(x, mean, std) of the runs' curves on the first run's x (all runs of a policy share them),
    each run's rewards first a trailing mean over ``window`` points."""
    from .stats import moving_average
    x = np.array([c[key] for c in runs[0]['curve']])
    n = min(len(r['curve']) for r in runs)
    y = np.array([moving_average([c['guidance'] for c in r['curve'][:n]], window) for r in runs])
    if key == 'wall_s':
        x = np.mean([[c['wall_s'] for c in r['curve'][:n]] for r in runs], axis=0)
    return x[:n], y.mean(axis=0), y.std(axis=0)


def plot_curves(results, out):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    files = []
    for key, name, label in (('env_steps', 'fig_learning_steps', 'environment steps'),
                             ('wall_s', 'fig_learning_wall', 'wall seconds (one worker)')):
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for learner, school in TRAINED:
            runs = [r for r in results if r['learner'] == learner and r['school'] == school and r['curve']]
            if not runs:
                continue
            x, m, s = _mean_curve(runs, key, SMOOTH_UPDATES if learner == 'ppo' else 1)
            where = 'centroid school' if school == 'centroid' else f'IBM {runs[0]["n_fish"]} fish'
            ax.plot(x, m, label=f'{LABELS[learner]}, {where}', ls='-' if school == 'centroid' else '--')
            ax.fill_between(x, m - s, m + s, alpha=0.25)
        ax.set_xscale('log')
        ax.set_xlabel(label)
        ax.set_ylabel('mean reward r_n while training')
        ax.set_title('Learning curves (mean ± std over seeds; PPO: 4 updates averaged)', fontsize=9)
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f'{name}.png', dpi=150)
        plt.close(fig)
        files.append(f'{name}.png')
    return files


def _p(v):
    return 'n/a' if v is None or not np.isfinite(v) else f'{v:.2g}'


def _vs_table(doc):
    """Per policy and evaluation school: Welch's test of its per-seed differences against each
    baseline's on the same school."""
    L = ['| policy | school | difference (mean ± sd) | median Welch p | mean D_B | R | '
         'vs stay at edge: Δdiff (Welch p) | vs no stimulus: Δdiff (Welch p) | training s |',
         '|---|---|---|---|---|---|---|---|---|']
    for r in doc['summary']:
        where = 'centroid model' if r['school_model'] == 'centroid' else f'IBM {r["n_fish"]} fish'
        L.append(f'| {r["policy"]} | {where} | {r["difference_mean"]:+.3f} ± {r["difference_std"]:.3f} | '
                 f'{_p(r["welch_p_median"])} | {r["bhattacharyya_mean"]:.3f} | {r["R_mean"]:+.3f} | '
                 f'{r["vs_stay_at_edge"]["difference"]:+.3f} ({_p(r["vs_stay_at_edge"]["welch_p"])}) | '
                 f'{r["vs_no_stimulus"]["difference"]:+.3f} ({_p(r["vs_no_stimulus"]["welch_p"])}) | '
                 f'{r["train_wall_s_mean"]:.1f} |')
    return L


def markdown(cfg, doc):
    from .sweep import report_lines
    from .transfer_report import difference_table, policy_table
    L = ['# Tabular Q against PPO on the simulated schools (issue 19)', '',
         f'Preset `{cfg["preset"]}`, {cfg["seeds"]} seeds, p = {cfg["p"]}, target switched every '
         f'{cfg["switch_every"]} steps; every learner trained on the centroid school and on the '
         f'individual-based school of {cfg["train_fish"]} fish; Q: N = {cfg["q_steps"]} steps; PPO: '
         f'{cfg["ppo_steps"]} env steps, reward `{cfg["reward"]}`; protocol evaluation: '
         f'{cfg["eval_steps"]} steps per policy, school and seed from a fresh start, the same draws for '
         f'every policy of a seed on a school; git {doc["git_revision"]}; wall {doc["wall_time_s"]:.0f} s.',
         '', '## Guidance: difference of mean x_real (right - left), mean ± sd over seeds', '',
         'Rows: the policy and the school it learned on; columns: the school it is evaluated on '
         '(tools/transfer\'s layout).', '', *difference_table(doc), '',
         '## Against the baselines on the same school', '', *_vs_table(doc), '',
         'difference, Welch p, D_B: per seed as tools/analyze computes them for a rig phase '
         '(stats.direction_stats), then over seeds; the "vs" columns: Welch\'s test of the per-seed '
         'differences against the baseline\'s. R: mean r_n over the evaluation (mirrored frame).', '',
         '## Per policy (paper Tables 4/5)', '']
    for policy in doc['policies']:
        L += policy_table(doc, policy)
    L += ['## Learning curves', '',
          '`fig_learning_steps.png`, `fig_learning_wall.png` (mean r_n of the training steps; the table '
          'explores with epsilon 1 -> 0, PPO samples its policy).', '',
          '## The sweep', '', *report_lines(doc['sweep']), '']
    return '\n'.join(L)
