"""Synthetic fishrig bags written with rosbags (tests, benchmarks, trying out analyze without a rig).

make_graph_bag(path, x_real, direction, ...) writes what a run of the graph records: /agent/step
(1 per step) with the given x_real and direction, and optionally /agent/action, /agent/reward,
/school/centroid (centroid_hz) and /virtual/centroid (virtual_hz) around each step.
"""

from __future__ import annotations

import json

import numpy as np

from . import bagio

NS = 1_000_000_000


def _types(store):
    t = store.types
    return (t['fish_msgs/msg/AgentStep'], t['std_msgs/msg/Header'], t['builtin_interfaces/msg/Time'],
            t['geometry_msgs/msg/PointStamped'], t['geometry_msgs/msg/Point'], t['std_msgs/msg/Int8'],
            t['std_msgs/msg/Float32'], t['std_msgs/msg/String'])


def agent_step(store, n, stamp_ns, x_real, direction, mode='learned', x_virtual=float('nan'), **kw):
    AgentStep, Header, Time, *_ = _types(store)
    reward = 2 * (x_real - 0.5) if direction > 0 else 2 * (0.5 - x_real)
    fields = dict(header=Header(stamp=Time(sec=int(stamp_ns // NS), nanosec=int(stamp_ns % NS)),
                                frame_id='viewport'),
                  step=int(n), episode_step=int(n), mode=mode, direction=int(direction), num_cells=10,
                  w_real=int(min(9, max(0, x_real * 10))), w_virtual=-1, action=0, action_absolute=0,
                  w_target=-1, x_target=float('nan'), y_target=float('nan'), reward=float(reward),
                  epsilon=0.0, learned=mode == 'train', x_real=float(x_real), y_real=0.5,
                  x_virtual=float(x_virtual), y_virtual=float('nan'), q_max=0.0)
    fields.update(kw)
    return AgentStep(**fields)


def graph_messages(x_real, direction, mode='learned', t0_ns=1_700_000_000 * NS, step_period=1.0,
                   centroid_hz=0.0, virtual_hz=0.0, x_virtual=None, extras=True, run_info=None, store=None):
    """Yield (topic, msgtype, timestamp_ns, message) in time order for a synthetic run."""
    store = store or bagio.project_typestore()
    _, Header, Time, PointStamped, Point, Int8, Float32, String = _types(store)
    x_real = np.asarray(x_real, dtype=float)
    direction = np.asarray(direction)
    modes = [mode] * len(x_real) if isinstance(mode, str) else list(mode)
    xv = np.full(len(x_real), np.nan) if x_virtual is None else np.asarray(x_virtual, dtype=float)
    per = int(step_period * NS)

    def hdr(ns):
        return Header(stamp=Time(sec=int(ns // NS), nanosec=int(ns % NS)), frame_id='viewport')

    if run_info is not None:
        yield bagio.RUN_INFO_TOPIC, 'std_msgs/msg/String', t0_ns - 1, String(data=json.dumps(run_info))
    for n in range(len(x_real)):
        ts = t0_ns + n * per
        batch = []
        x_next = x_real[n + 1] if n + 1 < len(x_real) else x_real[n]
        if centroid_hz > 0:
            k = max(1, int(round(centroid_hz * step_period)))
            for j in range(k):
                tj = ts + j * per // k
                xj = x_real[n] + (x_next - x_real[n]) * j / k
                batch.append((tj, '/school/centroid', 'geometry_msgs/msg/PointStamped',
                              PointStamped(header=hdr(tj), point=Point(x=float(xj), y=0.5, z=0.0))))
        if virtual_hz > 0:
            k = max(1, int(round(virtual_hz * step_period)))
            for j in range(k):
                tj = ts + j * per // k + 1000
                vx = xv[n] if np.isfinite(xv[n]) else 0.5
                batch.append((tj, '/virtual/centroid', 'geometry_msgs/msg/PointStamped',
                              PointStamped(header=hdr(tj), point=Point(x=float(vx), y=0.5, z=0.0))))
        step = agent_step(store, n, ts, x_real[n], int(direction[n]), modes[n], xv[n])
        batch.append((ts + 2000, '/agent/step', 'fish_msgs/msg/AgentStep', step))
        if extras:
            batch.append((ts + 3000, '/agent/action', 'std_msgs/msg/Int8', Int8(data=int(direction[n]) * 2)))
            batch.append((ts + 4000, '/agent/reward', 'std_msgs/msg/Float32',
                          Float32(data=float(step.reward))))
        for tj, topic, msgtype, msg in sorted(batch, key=lambda b: b[0]):
            yield topic, msgtype, tj, msg


def make_graph_bag(path, x_real, direction, storage='mcap', **kw):
    return bagio.write_synthetic_bag(path, graph_messages(x_real, direction, **kw), storage=storage)


def alternating_direction(n_steps, phase_len, first=1):
    """+1/-1 switching every phase_len steps (starting with `first`)."""
    return np.array([first * (1 - 2 * ((i // phase_len) % 2)) for i in range(n_steps)], dtype=int)
