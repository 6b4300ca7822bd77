"""Per-step samples of one condition, from /agent/step records or from a resampled centroid topic.

Pure functions over decoded messages (anything with the fields of fish_msgs/msg/AgentStep or
geometry_msgs/msg/PointStamped); no bag or ROS I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FIELDS = ('step', 't', 'stamp_ns', 'direction', 'x_real', 'y_real', 'x_virtual', 'reward')


@dataclass
class Samples:
    """Columns of equal length; direction 0 = unknown; t in seconds since the condition's first step."""
    step: np.ndarray
    t: np.ndarray
    stamp_ns: np.ndarray
    direction: np.ndarray
    x_real: np.ndarray
    y_real: np.ndarray
    x_virtual: np.ndarray
    reward: np.ndarray
    mode: list = field(default_factory=list)
    source: str = ''
    dropped: int = 0          # steps discarded because x_real was not finite

    def __len__(self):
        return len(self.step)

    def select(self, mask):
        mask = np.asarray(mask, dtype=bool)
        cols = {k: getattr(self, k)[mask] for k in FIELDS}
        s = Samples(**cols, mode=[m for m, keep in zip(self.mode, mask) if keep], source=self.source)
        if len(s):
            s.t = (s.stamp_ns - s.stamp_ns[0]) * 1e-9
        return s

    def modes(self):
        out = {}
        for m in self.mode:
            out[m] = out.get(m, 0) + 1
        return out


def _stamp(header, fallback_ns):
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns > 0 else int(fallback_ns)


def _finish(cols, modes, source):
    arr = {k: np.asarray(v, dtype=float if k not in ('step', 'stamp_ns', 'direction') else np.int64)
           for k, v in cols.items()}
    good = np.isfinite(arr['x_real'])
    dropped = int((~good).sum())
    arr = {k: v[good] for k, v in arr.items()}
    modes = [m for m, g in zip(modes, good) if g]
    t = (arr['stamp_ns'] - arr['stamp_ns'][0]) * 1e-9 if len(arr['stamp_ns']) else np.zeros(0)
    return Samples(step=arr['step'], t=t, stamp_ns=arr['stamp_ns'], direction=arr['direction'],
                   x_real=arr['x_real'], y_real=arr['y_real'], x_virtual=arr['x_virtual'],
                   reward=arr['reward'], mode=modes, source=source, dropped=dropped)


def from_agent_steps(messages, topic='/agent/step') -> Samples:
    """messages: [(bag timestamp ns, AgentStep)]; sorted by header stamp (then step: robust to an agent
    restart)."""
    rows = sorted(((int(m.step), _stamp(m.header, ns), m) for ns, m in messages), key=lambda r: (r[1], r[0]))
    cols = {k: [] for k in FIELDS if k != 't'}
    modes = []
    for step, stamp, m in rows:
        d = int(m.direction)
        cols['step'].append(step)
        cols['stamp_ns'].append(stamp)
        cols['direction'].append(d if d in (-1, 1) else 0)
        cols['x_real'].append(float(m.x_real))
        cols['y_real'].append(float(m.y_real))
        cols['x_virtual'].append(float(m.x_virtual))
        cols['reward'].append(float(m.reward))
        modes.append(str(m.mode))
    return _finish(cols, modes, f'{topic} (fish_msgs/msg/AgentStep, one record per agent step)')


def parse_direction(spec):
    """'left'|'-1' -> -1, 'right'|'+1'|'1' -> +1, 'switch:PERIOD[:left|right]' -> callable(t_s) -> dir.

    None -> None (unknown). Raises ValueError with a readable message on anything else.
    """
    if spec is None or spec == '':
        return None
    s = str(spec).strip().lower()
    fixed = {'left': -1, '-1': -1, 'right': 1, '+1': 1, '1': 1}
    if s in fixed:
        return fixed[s]
    if s.startswith('switch:'):
        parts = s.split(':')
        try:
            period = float(parts[1])
        except (IndexError, ValueError):
            raise ValueError(f'bad --direction {spec!r}: expected switch:PERIOD_S[:left|right]') from None
        first = fixed.get(parts[2], None) if len(parts) > 2 else 1
        if period <= 0 or first is None:
            raise ValueError(f'bad --direction {spec!r}: expected switch:PERIOD_S[:left|right], PERIOD_S > 0')
        return lambda t: first * (1 - 2 * (int(math.floor(t / period)) % 2))
    raise ValueError(f'bad --direction {spec!r}: expected left, right, -1, +1 or '
                     'switch:PERIOD_S[:left|right]')


def from_centroid(centroid, virtual=None, period=1.0, direction=None, topic='/school/centroid') -> Samples:
    """Resample PointStamped messages to one sample per `period` seconds (mean of the samples in each
    period bin, bins anchored at the first centroid message; empty bins are skipped).

    direction: None (unknown -> 0), -1/+1, or a callable of t (s since the first sample).
    The reward is recomputed as the paper's r = 2(x-0.5) (right) / 2(0.5-x) (left) when the
    direction is known, else NaN.
    """
    if period <= 0:
        raise ValueError('step period must be > 0')
    pts = sorted((_stamp(m.header, ns), float(m.point.x), float(m.point.y)) for ns, m in centroid)
    cols = {k: [] for k in FIELDS if k != 't'}
    if not pts:
        return _finish(cols, [], '')
    t0 = pts[0][0]
    per = int(round(period * 1e9))
    stamps = np.array([p[0] for p in pts], dtype=np.int64)
    k = (stamps - t0) // per
    xs = np.array([p[1] for p in pts])
    ys = np.array([p[2] for p in pts])
    uniq, inv = np.unique(k, return_inverse=True)
    cnt = np.bincount(inv)
    mx = np.bincount(inv, xs) / cnt
    my = np.bincount(inv, ys) / cnt
    vx = np.full(len(uniq), np.nan)
    if virtual:
        vp = sorted((_stamp(m.header, ns), float(m.point.x)) for ns, m in virtual)
        vs = np.array([p[0] for p in vp], dtype=np.int64)
        vk = (vs - t0) // per
        vxs = np.array([p[1] for p in vp])
        ok = vk >= 0
        vu, vinv = np.unique(vk[ok], return_inverse=True)
        if len(vu):
            vmean = np.bincount(vinv, vxs[ok]) / np.bincount(vinv)
            pos = np.searchsorted(vu, uniq)
            hit = (pos < len(vu)) & (vu[np.minimum(pos, len(vu) - 1)] == uniq)
            vx[hit] = vmean[pos[hit]]
    for i, step in enumerate(uniq):
        ts = float(step) * period
        if direction is None:
            d = 0
        elif callable(direction):
            d = int(direction(ts))
        else:
            d = int(direction)
        cols['step'].append(int(step))
        cols['stamp_ns'].append(int(t0 + step * per))
        cols['direction'].append(d)
        cols['x_real'].append(mx[i])
        cols['y_real'].append(my[i])
        cols['x_virtual'].append(vx[i])
        cols['reward'].append(2 * (mx[i] - 0.5) * d if d else math.nan)
    return _finish(cols, [''] * len(uniq), f'{topic} (geometry_msgs/msg/PointStamped) resampled to '
                   f'{period:g} s steps (mean per step)')
