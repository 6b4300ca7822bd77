"""Figures of the analysis (matplotlib, Agg): paper Figs. 8-12 plus the learning curve. PNG + SVG."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from . import stats

RIGHT_BG, LEFT_BG = '#cfe2f3', '#fce5cd'
REAL, VIRTUAL, BAR, MEAN_BAR = '#1f1f1f', '#c0392b', '#7f9fbf', '#ff8c00'
plt.rcParams.update({'font.size': 9, 'axes.titlesize': 9, 'axes.labelsize': 9, 'legend.fontsize': 8,
                     'svg.fonttype': 'none', 'figure.dpi': 100})


def save(fig, out_dir: Path, name: str, formats=('png', 'svg')) -> list[str]:
    files = []
    for fmt in formats:
        path = Path(out_dir) / f'{name}.{fmt}'
        fig.savefig(path, dpi=200 if fmt == 'png' else None, bbox_inches='tight',
                    metadata={'Date': None} if fmt == 'svg' else None)
        files.append(path.name)
    plt.close(fig)
    return files


def _shade(ax, t, direction):
    for start, stop, d in stats.phases(direction):
        if d == 0:
            continue
        t0 = t[start]
        t1 = t[stop] if stop < len(t) else t[-1] + (t[-1] - t[-2] if len(t) > 1 else 1.0)
        ax.axvspan(t0, t1, color=RIGHT_BG if d == 1 else LEFT_BG, lw=0, zorder=0)


def timeseries(conditions: dict, out_dir, formats=('png', 'svg')) -> list[str]:
    """Fig. 8: x_real (and x_virtual) against time, one panel per condition, target direction shaded."""
    names = [n for n, s in conditions.items() if len(s)]
    if not names:
        return []
    fig, axes = plt.subplots(len(names), 1, figsize=(7.0, 1.9 * len(names) + 0.6), squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        s = conditions[name]
        _shade(ax, s.t, s.direction)
        if np.isfinite(s.x_virtual).any():
            ax.plot(s.t, s.x_virtual, color=VIRTUAL, lw=0.7, ls='--', label='x_virtual')
        ax.plot(s.t, s.x_real, color=REAL, lw=0.9, label='x_real')
        ax.set_ylim(0, 1)
        ax.set_xlim(s.t[0], s.t[-1] if s.t[-1] > s.t[0] else s.t[0] + 1)
        ax.set_ylabel('x (viewport)')
        ax.set_title(f'{name}  (n = {len(s)} steps)', loc='left')
        ax.grid(axis='y', lw=0.3, alpha=0.6)
    axes[-1, 0].set_xlabel('time since first step (s)')
    handles = [plt.Line2D([], [], color=REAL, lw=0.9, label='x_real (real school)'),
               plt.Line2D([], [], color=VIRTUAL, lw=0.7, ls='--', label='x_virtual (virtual fish)'),
               Patch(color=LEFT_BG, label='target: left (x = 0)'),
               Patch(color=RIGHT_BG, label='target: right (x = 1)')]
    fig.legend(handles=handles, loc='lower center', ncol=4, frameon=False, bbox_to_anchor=(0.5, -0.01))
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return save(fig, out_dir, 'timeseries', formats)


def histograms(name, result, edges, out_dir, formats=('png', 'svg')) -> list[str]:
    """Figs. 9-11: histograms of x_real per target direction, the bin holding the mean in orange."""
    fig, axes = plt.subplots(2, 1, figsize=(4.6, 4.2), sharex=True)
    width = np.diff(edges)
    top = max(max(result['hist_left'] or [0]), max(result['hist_right'] or [0]), 1)
    for ax, side, label in ((axes[0], 'left', 'guiding toward the left (x = 0)'),
                            (axes[1], 'right', 'guiding toward the right (x = 1)')):
        counts = np.asarray(result[f'hist_{side}'])
        colors = [BAR] * len(counts)
        mb = result[f'mean_bin_{side}']
        if mb is not None:
            colors[mb] = MEAN_BAR
        ax.bar(edges[:-1], counts, width=width, align='edge', color=colors, edgecolor='white', lw=0.4)
        mean = result[f'mean_{side}']
        n = result[f'n_{side}']
        mtxt = f', mean = {mean:.3f}' if isinstance(mean, float) and math.isfinite(mean) else ''
        ax.set_title(f'{name}: {label}, n = {n}{mtxt}', loc='left')
        ax.set_ylabel('steps')
        ax.set_ylim(0, top * 1.08)
        ax.set_xlim(edges[0], edges[-1])
    axes[1].set_xlabel('x (viewport)')
    fig.legend(handles=[Patch(color=MEAN_BAR, label='bin holding the mean')], loc='upper right',
               frameon=False, bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return save(fig, out_dir, f'hist_{name}', formats)


def bhattacharyya_bars(values: dict, out_dir, formats=('png', 'svg'), sizes=None) -> list[str]:
    """Fig. 12: Bhattacharyya distance between the left/right histograms per condition.

    sizes: {name: (n_left, n_right)} shown under the condition names."""
    names = list(values)
    if not names:
        return []
    finite = [v for v in values.values() if isinstance(v, float) and math.isfinite(v)]
    top = max(finite) if finite else 1.0
    fig, ax = plt.subplots(figsize=(1.2 + 1.1 * len(names), 3.0))
    for i, name in enumerate(names):
        v = values[name]
        if isinstance(v, float) and math.isinf(v):
            ax.bar(i, top * 1.15, color='white', edgecolor=BAR, hatch='//')
            ax.text(i, top * 1.17, 'inf (disjoint)', ha='center', va='bottom', fontsize=8)
        elif isinstance(v, float) and math.isfinite(v):
            ax.bar(i, v, color=BAR)
            ax.text(i, v, f'{v:.3f}', ha='center', va='bottom', fontsize=8)
        else:
            ax.text(i, 0.02 * top, 'n/a', ha='center', va='bottom', fontsize=8)
    labels = [f'{n}\n(n = {sizes[n][0]} / {sizes[n][1]})' if sizes and n in sizes else n for n in names]
    ax.set_xticks(range(len(names)), labels)
    ax.set_ylabel('Bhattacharyya distance $D_B$')
    ax.set_xlabel('condition (n = steps guiding left / right)' if sizes else 'condition')
    ax.set_ylim(0, top * 1.3)
    ax.set_xlim(-0.6, len(names) - 0.4)
    fig.tight_layout()
    return save(fig, out_dir, 'bhattacharyya', formats)


def learning_curve(name, samples, window, out_dir, formats=('png', 'svg')) -> list[str]:
    """Reward per training step and its trailing moving average."""
    fig, ax = plt.subplots(figsize=(7.0, 2.6))
    x = np.arange(len(samples)) if len(samples) else np.zeros(0)
    r = samples.reward
    ax.plot(x, r, color=BAR, lw=0.5, alpha=0.7, label='reward $r_n$ per step')
    ax.plot(x, stats.moving_average(r, window), color=REAL, lw=1.4, label=f'moving average ({window} steps)')
    ax.axhline(0, color='gray', lw=0.5)
    ax.set_ylim(-1.05, 1.05)
    ax.set_xlabel('training step n (since the first recorded step)')
    ax.set_ylabel('reward (-1 to 1)')
    ax.set_title(f'{name}: learning curve (n = {len(samples)} steps)', loc='left')
    ax.legend(loc='lower right', frameon=False)
    fig.tight_layout()
    return save(fig, out_dir, f'learning_curve_{name}', formats)
