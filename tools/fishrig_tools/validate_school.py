"""tools/validate_school: the individual-based school against real rummy-nose tetras.

Reads a recording of the data's format (one frame per row, columns x1 y1 x2 y2 ... in camera
pixels; the number of fish is the number of column pairs), fits the circular arena's centre and
radius from the positions, runs the model (fish_core.ibm, the published circular arena of that
radius, as many fish) for at least as long, and compares the distributions a biologist would:
speed, kick duration and length (kicks segmented at the local minima of the smoothed speed, i.e.
at the onset of each acceleration phase), distance to the wall, distance between fish, relative
heading and viewing angle; and, where it applies, the centroid model (fish_core.school) beside it.

Writes DIR/validation.json (per statistic: data and model medians, w1, ks, sample sizes; the fitted
arena and kick sampler), DIR/validation.png (overlaid histograms) and DIR/model_trajectories.csv
(t, fish, x, y in cm at the data's frame rate, centre of the arena at (0, 0)).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy import stats as sps
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from fish_core.atomic import atomic_write
from fish_core.ibm import IBMParams
from fish_core.params import SchoolParams

from .cli import RunFailure, UsageError, run_tool

PROG = 'validate_school'
ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATA = ROOT / 'data' / 'rhodostomus' / 'raw_positions_02P1903.dat'
ARENA_RADIUS_CM = 25.0
SMOOTH_FRAMES = 1.0         # Gaussian smoothing of positions (sigma, frames) before differencing
KICK_PROMINENCE = 0.5       # cm/s: a speed minimum must lie this far below the peaks beside it
MAX_SPEED = 60.0            # cm/s: faster frame-to-frame steps are tracking jumps, left out
BURN_IN_S = 60.0            # s of model time dropped before sampling
MIN_RADIUS_PX = 100.0       # the data set's arenas are ~400 px in radius; 02M1803's fish span ~40 px
GAMMA2_Q25, GAMMA2_Q50, GAMMA2_Q75 = 0.961279, 1.678347, 2.692635   # quartiles of Gamma(2, 1)
STATS = ('speed', 'kick_duration', 'kick_length', 'wall_distance', 'fish_distance',
         'relative_heading', 'viewing_angle', 'centroid_speed', 'centroid_wall_distance')
UNITS = {'speed': 'cm/s', 'kick_duration': 's', 'kick_length': 'cm', 'wall_distance': 'cm',
         'fish_distance': 'cm', 'relative_heading': 'rad', 'viewing_angle': 'rad',
         'centroid_speed': 'cm/s', 'centroid_wall_distance': 'cm'}


def load_recording(path: Path) -> np.ndarray:
    """(frames, fish, 2) pixel positions; UsageError naming the file if it is not of the format."""
    try:
        raw = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as err:
        raise UsageError(f'--data {path}: not a readable table of numbers ({err})') from None
    if raw.shape[0] < 50 or raw.shape[1] < 2 or raw.shape[1] % 2:
        raise UsageError(f'--data {path}: need >= 50 rows of x y pairs, got shape {raw.shape}')
    if not np.isfinite(raw).all():
        raise UsageError(f'--data {path}: holds non-finite values')
    return raw.reshape(raw.shape[0], -1, 2)


def fit_arena(xy: np.ndarray, bins: int = 72, q: float = 98.0, rounds: int = 3) -> tuple[np.ndarray, float]:
    """Centre and radius (px) of the arena: a least-squares (Kasa) circle through the outermost
    positions, the q-th percentile of the radius in each of ``bins`` angular sectors around the
    current centre (robust to a stray tracking jump), refitted ``rounds`` times from the bounding
    box's centre. The fish's centres stay a little inside the glass: the radius is that of their
    outermost positions."""
    pts = xy.reshape(-1, 2)
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
    radius = 0.0
    for _ in range(rounds):
        d = pts - centre
        ang = np.arctan2(d[:, 1], d[:, 0])
        r = np.hypot(d[:, 0], d[:, 1])
        sector = ((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins
        outer = []
        for b in range(bins):
            sel = sector == b
            if sel.sum() >= 5:
                keep = sel & (r >= np.percentile(r[sel], q))
                outer.append(pts[keep].mean(axis=0))
        outer = np.array(outer)
        A = np.c_[2.0 * outer, np.ones(len(outer))]
        sol = np.linalg.lstsq(A, (outer ** 2).sum(axis=1), rcond=None)[0]
        centre = sol[:2]
        radius = float(np.sqrt(sol[2] + centre @ centre))
    return centre, radius


def coverage(xy_cm: np.ndarray, radius: float, cell: float = 2.0) -> float:
    """Fraction of the arena's cells (cell x cell cm) that some fish visits: 02M1803's fish stay in
    a corner (a few per cent), 02P1903's cover most of it."""
    edges = np.arange(-radius, radius + cell, cell)
    h, _, _ = np.histogram2d(xy_cm[..., 0].ravel(), xy_cm[..., 1].ravel(), bins=(edges, edges))
    cx = (edges[:-1] + edges[1:]) / 2
    inside = (cx[:, None] ** 2 + cx[None, :] ** 2) < radius ** 2
    return float((h[inside] > 0).mean())


def kinematics(xy: np.ndarray, fps: float) -> dict:
    """Smoothed positions, velocities (cm/s), speeds and headings of (frames, fish, 2) in cm."""
    pos = gaussian_filter1d(xy, SMOOTH_FRAMES, axis=0, mode='nearest') if SMOOTH_FRAMES > 0 else xy
    vel = np.gradient(pos, 1.0 / fps, axis=0)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    return {'pos': pos, 'vel': vel, 'speed': speed, 'heading': np.arctan2(vel[..., 1], vel[..., 0])}


def kicks(pos: np.ndarray, speed: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kicks of one fish: from one local minimum of the speed to the next (the onset of each
    acceleration phase); returns (durations s, lengths cm, peak speeds cm/s), and the glide decay
    time of each kick (peak -> end) is estimated by ``glide_decay``."""
    minima, _ = find_peaks(-speed, prominence=KICK_PROMINENCE)
    if minima.size < 2:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    a, b = minima[:-1], minima[1:]
    dur = (b - a) / fps
    length = np.hypot(*(pos[b] - pos[a]).T)
    peak = np.array([speed[i:j + 1].max() for i, j in zip(a, b)])
    return dur, length, peak


def glide_decay(speed: np.ndarray, fps: float) -> float:
    """Median tau0 over kicks: (t_end - t_peak) / ln(v_peak / v_end)."""
    minima, _ = find_peaks(-speed, prominence=KICK_PROMINENCE)
    taus = []
    for i, j in zip(minima[:-1], minima[1:]):
        k = i + int(np.argmax(speed[i:j + 1]))
        if j > k and speed[j] > 0 and speed[k] > speed[j] * 1.05:
            taus.append((j - k) / fps / math.log(speed[k] / speed[j]))
    return float(np.median(taus)) if taus else math.nan


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def fish_distributions(xy: np.ndarray, fps: float, radius: float) -> dict[str, np.ndarray]:
    """The per-fish statistics of (frames, fish, 2) positions in cm, arena centre at (0, 0).
    Angles are absolute values in [0, pi] (the two senses pooled). Frames where two fish share a
    position (the tracker lost one: 141 of 02P1903's frames) count for no pair statistic."""
    k = kinematics(xy, fps)
    pos, speed, heading = k['pos'], k['speed'], k['heading']
    ok = speed < MAX_SPEED
    out = {'speed': speed[ok], 'wall_distance': radius - np.hypot(pos[..., 0], pos[..., 1])[ok]}
    durations, lengths = [], []
    for f in range(xy.shape[1]):
        dur, length, _ = kicks(pos[:, f], speed[:, f], fps)
        durations.append(dur)
        lengths.append(length)
    out['kick_duration'] = np.concatenate(durations)
    out['kick_length'] = np.concatenate(lengths)
    pair_d, rel, view = [], [], []
    for i in range(xy.shape[1]):
        for j in range(xy.shape[1]):
            if i == j:
                continue
            d = pos[:, j] - pos[:, i]
            dist = np.hypot(d[:, 0], d[:, 1])
            sel = (np.hypot(*(xy[:, j] - xy[:, i]).T) > 1e-6) & ok[:, i] & ok[:, j]
            if i < j:
                pair_d.append(dist[sel])
            rel.append(np.abs(_wrap(heading[sel, j] - heading[sel, i])))
            view.append(np.abs(_wrap(np.arctan2(d[sel, 1], d[sel, 0]) - heading[sel, i])))
    if pair_d:
        out.update(fish_distance=np.concatenate(pair_d), relative_heading=np.concatenate(rel),
                   viewing_angle=np.concatenate(view))
    return out


def centroid_distributions(centroid: np.ndarray, fps: float, radius: float) -> dict[str, np.ndarray]:
    """Speed and wall distance of a school's centroid track (frames, 2) in cm."""
    k = kinematics(centroid[:, None, :], fps)
    ok = k['speed'][:, 0] < MAX_SPEED
    return {'centroid_speed': k['speed'][ok, 0],
            'centroid_wall_distance': (radius - np.hypot(k['pos'][:, 0, 0], k['pos'][:, 0, 1]))[ok]}


def fit_kick_sampler(xy: np.ndarray, fps: float) -> dict[str, float]:
    """The model's kick sampler fitted to the data's kicks (the lab's own sampler gives kicks
    shorter than its stated mean length): mean peak speed (Rayleigh), duration tau_min +
    Gamma(2, scale) by the quartiles (the recording's rests make a long tail that moments would
    follow), and the glide decay tau0 (median over kicks)."""
    k = kinematics(xy, fps)
    durs, peaks, taus = [], [], []
    for f in range(xy.shape[1]):
        dur, _, peak = kicks(k['pos'][:, f], k['speed'][:, f], fps)
        durs.append(dur)
        peaks.append(peak[peak < MAX_SPEED])
        taus.append(glide_decay(k['speed'][:, f], fps))
    dur = np.concatenate(durs)
    if dur.size < 10:
        raise RunFailure(f'only {dur.size} kicks found in the recording: too few to fit the model')
    q25, q50, q75 = np.percentile(dur, [25, 50, 75])
    scale = max(float(q75 - q25) / (GAMMA2_Q75 - GAMMA2_Q25), 1.0 / fps)
    tau_min = max(float(q50) - GAMMA2_Q50 * scale, 1.0 / fps)
    tau0 = float(np.nanmedian(taus))
    return {'v_mean': float(np.concatenate(peaks).mean()) / 100.0, 'tau_min': tau_min,
            'tau_scale': scale, 'tau0': tau0 if math.isfinite(tau0) and tau0 > 0 else 0.8}


def run_ibm(n_fish: int, radius_cm: float, fitted: dict, n_frames: int, fps: float, seed: int,
            k: int) -> tuple[np.ndarray, IBMParams]:
    """(frames, fish, 2) model positions in cm (centre (0, 0)) at the data's frame rate."""
    from fish_core.fast import FastRNG
    from fish_core.ibm_fast import FastIBM
    params = IBMParams(n_fish=n_fish, k_neighbours=min(k, max(n_fish - 1, 1)), geometry='circle',
                       radius=radius_cm / 100.0, **fitted)
    sim = FastIBM(params, rng=FastRNG.from_seed([int(seed), 18, n_fish]))
    times = BURN_IN_S + np.arange(1, n_frames + 1) / fps
    xy = sim.sample(times)[..., :2] * 100.0 - radius_cm
    return xy, params


def run_centroid_model(n_frames: int, fps: float, radius_cm: float, seed: int) -> np.ndarray:
    """(frames, 2) centroid-model track in cm: fish_core.school without virtual fish, its unit
    viewport mapped on the arena's bounding square (the corners lie outside the circle)."""
    from fish_core.school import SchoolModel
    school = SchoolModel(SchoolParams(), np.random.default_rng([int(seed), 18, 0]))
    track = np.empty((n_frames, 2))
    for f in range(n_frames):
        track[f] = school.advance(1.0 / fps, None)
    return (track - 0.5) * 2.0 * radius_cm


def compare(data: np.ndarray, model: np.ndarray) -> dict:
    if data.size == 0 or model.size == 0:
        return {'n_data': int(data.size), 'n_model': int(model.size)}
    return {'median_data': float(np.median(data)), 'median_model': float(np.median(model)),
            'w1': float(sps.wasserstein_distance(data, model)),
            'ks': float(sps.ks_2samp(data, model).statistic),
            'n_data': int(data.size), 'n_model': int(model.size)}


def figure(data: dict, ibm: dict, centroid: dict, path: Path) -> None:
    """One panel per statistic: data, individual-based model and (where it applies) centroid model."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = [s for s in STATS if s in data]
    cols = 3
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 3.0 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        values = [data[name], ibm.get(name, np.zeros(0)), centroid.get(name, np.zeros(0))]
        hi = np.percentile(np.concatenate([v for v in values if v.size]), 99)
        lo = min(0.0, np.percentile(np.concatenate([v for v in values if v.size]), 1))
        edges = np.linspace(lo, hi, 41)
        for v, label, colour in zip(values, ('data', 'individual-based model', 'centroid model'),
                                    ('black', 'tab:blue', 'tab:orange')):
            if v.size:
                ax.hist(v, bins=edges, density=True, histtype='step', color=colour, label=label, lw=1.3)
        ax.set_xlabel(f'{name.replace("_", " ")} ({UNITS[name]})')
        ax.set_yticks([])
    for ax in axes.ravel()[len(names):]:
        ax.axis('off')
    axes[0, 0].legend(loc='upper right', fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_trajectories(path: Path, xy: np.ndarray, fps: float) -> None:
    def write(fh):
        w = csv.writer(fh)
        w.writerow(['t', 'fish', 'x', 'y'])
        for f in range(xy.shape[0]):
            for i in range(xy.shape[1]):
                w.writerow([f'{f / fps:.2f}', i, f'{xy[f, i, 0]:.4f}', f'{xy[f, i, 1]:.4f}'])
    atomic_write(path, write, binary=False)


def table(result: dict) -> str:
    """The comparison as text lines (what the tool prints)."""
    lines = [f'{"statistic":24s} {"data":>8s} {"model":>8s} {"w1":>7s} {"ks":>5s} | '
             f'{"centroid":>8s} {"w1":>7s} {"ks":>5s}']
    for name, row in result['statistics'].items():
        m = row['model']
        c = row.get('centroid_model') or {}
        if 'w1' not in m:
            continue
        cen = (f'{c["median_model"]:8.2f} {c["w1"]:7.2f} {c["ks"]:5.2f}' if 'w1' in c else f'{"n/a":>8s}')
        lines.append(f'{name:24s} {m["median_data"]:8.2f} {m["median_model"]:8.2f} {m["w1"]:7.2f} '
                     f'{m["ks"]:5.2f} | {cen}')
    return '\n'.join(lines)


def validate(data_path: Path, out: Path, fps: float, seed: int, k: int, frames: int | None,
             min_coverage: float) -> dict:
    """The whole check; writes the three files and returns the JSON record."""
    raw = load_recording(data_path)
    if frames:
        raw = raw[:frames]
    centre, radius_px = fit_arena(raw)
    scale = radius_px / ARENA_RADIUS_CM
    xy = (raw - centre) / scale
    cover = coverage(xy, ARENA_RADIUS_CM)
    if radius_px < MIN_RADIUS_PX:
        raise RunFailure(f'{data_path}: the fish stay within {radius_px:.0f} px of a point (the '
                         f'arena\'s radius is about 400 px in this data set): not a usable recording')
    if cover < min_coverage:
        raise RunFailure(f'{data_path}: the fish visit only {cover:.0%} of the arena (< --min-coverage '
                         f'{min_coverage:.0%}): not a usable recording')
    n_frames, n_fish = raw.shape[0], raw.shape[1]
    fitted = fit_kick_sampler(xy, fps)
    model_xy, params = run_ibm(n_fish, ARENA_RADIUS_CM, fitted, n_frames, fps, seed, k)
    cen_track = run_centroid_model(n_frames, fps, ARENA_RADIUS_CM, seed)
    data = {**fish_distributions(xy, fps, ARENA_RADIUS_CM),
            **centroid_distributions(xy.mean(axis=1), fps, ARENA_RADIUS_CM)}
    ibm = {**fish_distributions(model_xy, fps, ARENA_RADIUS_CM),
           **centroid_distributions(model_xy.mean(axis=1), fps, ARENA_RADIUS_CM)}
    cen_point = centroid_distributions(cen_track, fps, ARENA_RADIUS_CM)
    centroid = {'speed': cen_point['centroid_speed'], 'wall_distance': cen_point['centroid_wall_distance'],
                **cen_point}
    stats_out = {}
    for name in STATS:
        if name in data:
            row = {'unit': UNITS[name], 'model': compare(data[name], ibm.get(name, np.zeros(0)))}
            if name in centroid:
                row['centroid_model'] = compare(data[name], centroid[name])
                row['model_closer'] = row['model'].get('w1', math.inf) < row['centroid_model']['w1']
            stats_out[name] = row
    out.mkdir(parents=True, exist_ok=True)
    figure(data, ibm, centroid, out / 'validation.png')
    write_trajectories(out / 'model_trajectories.csv', model_xy, fps)
    ibm_record = {k2: v for k2, v in asdict(params).items() if k2 != 'extra'}
    return {'data': str(data_path), 'frames': n_frames, 'fps': fps, 'n_fish': n_fish, 'seed': seed,
            'arena': {'centre_px': [float(c) for c in centre], 'radius_px': radius_px,
                      'px_per_cm': scale, 'radius_cm': ARENA_RADIUS_CM, 'coverage': cover},
            'kick_sampler_fitted': fitted, 'ibm_params': ibm_record,
            'centroid_model': {'params': asdict(SchoolParams()), 'viewport': 'the arena\'s bounding square'},
            'statistics': stats_out}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='tools/validate_school', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--data', default=str(DEFAULT_DATA),
                    help='recording: rows of x1 y1 [x2 y2 ...] pixels (default: the 02P1903 pair)')
    ap.add_argument('--fps', type=float, default=25.0, help='frame rate of the recording (default 25)')
    ap.add_argument('--seed', type=int, default=0, help='model seed (default 0)')
    ap.add_argument('--k', type=int, default=1, help='top-k neighbours of the model (default 1)')
    ap.add_argument('--frames', type=int, default=None, help='use the first FRAMES frames only')
    ap.add_argument('--quick', action='store_true', help='the first 1500 frames (60 s at 25 fps)')
    ap.add_argument('--min-coverage', type=float, default=0.2,
                    help='refuse recordings whose fish visit less of the arena (default 0.2)')
    return ap


def body(args) -> int:
    path = Path(args.data)
    if not path.is_file():
        raise UsageError(f'--data {path}: no such file')
    if not (args.fps > 0 and math.isfinite(args.fps)):
        raise UsageError(f'--fps must be > 0, got {args.fps}')
    if args.k < 1:
        raise UsageError(f'--k must be >= 1, got {args.k}')
    frames = 1500 if args.quick else args.frames
    if frames is not None and frames < 50:
        raise UsageError(f'--frames must be >= 50, got {frames}')
    out = Path(args.out)
    result = validate(path, out, args.fps, args.seed, args.k, frames, args.min_coverage)
    atomic_write(out / 'validation.json', lambda fh: json.dump(result, fh, indent=1), binary=False)
    print(table(result))
    print(f'{PROG}: wrote {out / "validation.json"}, validation.png, model_trajectories.csv')
    return 0


def main(argv=None) -> int:
    return run_tool(PROG, build_parser(), body, argv)


if __name__ == '__main__':
    raise SystemExit(main())
