"""What the page shows, gathered from the topics (no rclpy): the newest values, the step history,
health figures and alarms. The node's callbacks call the ``on_*`` methods (any thread); the web
server calls :meth:`ConsoleState.snapshot` about 10 times a second and :meth:`steps_since` for the
time series. Everything returned is plain JSON-able data (NaN -> None)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque

import numpy as np

from fish_core import agent_step, topics
from fish_core.policies import POLICIES
from fish_core.timing import stamp_to_seconds
from fish_core.validate import NO_STIMULUS

from .health import RateMeter, StepHealth, parse_tracker_report
from .overlay import ViewMap, primitives
from .setup_checklist import checklist

#: the topics whose rates and ages the page shows (relative names: the tank's namespace is put in front)
TOPICS = (
    topics.CAMERA_IMAGE,
    topics.TRACKER_DEBUG_IMAGE,
    topics.SCHOOL_CENTROID,
    topics.VIRTUAL_CENTROID,
    topics.AGENT_STEP,
    topics.AGENT_REWARD,
    topics.DISPLAY_IMAGE,
    topics.PROTOCOL_STATUS,
)
STIMULUS_MODES = tuple(m for m in POLICIES if m != NO_STIMULUS)
# nodes a tank's graph is made of (one of the camera sources is enough)
EXPECTED_NODES = ('q_agent', 'virtual_fish_display')
SOURCE_NODES = ('fish_sim', 'fish_camera')


def clean(v):
    """JSON-safe scalar: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def step_to_dict(msg) -> dict:
    """fish_msgs/AgentStep (any object with its fields) -> dict with 'stamp' in seconds."""
    d = {k: clean(v) for k, v in agent_step.from_message(msg).items()}
    d['learned'] = bool(d['learned'])
    d['stamp'] = stamp_to_seconds(msg.header.stamp)
    return d


class ConsoleState:
    def __init__(
        self, history: int = 900, reward_window: int = 50, step_period: float = 1.0, clock=time.monotonic
    ):
        self._lock = threading.RLock()
        self.clock = clock
        self.history = deque(maxlen=history)
        self.reward_window = reward_window
        self.seq = 0
        self.runs = None      # fish_console.protocol_runs.ProtocolRuns: protocol runs started from the page
        self.reset_tank('', step_period)

    def reset_tank(self, namespace: str, step_period: float | None = None):
        with self._lock:
            self.namespace = namespace
            self.meters = {t: RateMeter() for t in TOPICS}
            self.step = None
            self.policy = None        # policy:=ppo: {'step', 'probabilities'} of the newest learned step
            self.centroid = None
            self.virtual = None
            self.reward = None
            self.rewards = deque(maxlen=self.reward_window)
            self.history.clear()
            self.steps_health = StepHealth(step_period or getattr(self, 'step_period', 1.0))
            self.step_period = self.steps_health.period
            self.protocol = None
            self.protocol_t = None
            self.tracker = None
            self.tracker_t = None
            self.tracker_params = {}
            self.tracker_files = None   # the tracker's background_file, lut_file, calibration_file
            self.logs = deque(maxlen=80)
            self.nodes = {}
            self.nodes_seen = set()
            self.calibration = None
            self.calibration_path = None
            self.frames = {'camera': None, 'mask': None, 'display': None}  # (width, height) of the messages
            self.camera_published = 0
            self.tracker_prev = None  # (wall, tracker frames, camera frames published) at a report
            self.tracker_dropped = None  # share of the camera's frames the tracker did not process
            self.display_paused = None
            self.pattern = None
            self.recording = None
            self.setup = {}
            self.started = self.clock()

    # --- inputs (called from ROS callbacks) -----------------------------------------------------
    def on_message(self, topic: str, now: float | None = None, count: int = 1):
        """``count`` messages of ``topic`` (a reader that keeps only the newest image sees the publisher's
        sequence number jump by the frames it did not take)."""
        with self._lock:
            m = self.meters[topic]
            t = self.clock() if now is None else now
            for _ in range(max(1, min(int(count), 1000))):
                m.tick(t)
            if topic == topics.CAMERA_IMAGE:
                self.camera_published += max(1, int(count))

    def on_policy(self, msg):
        """agent/policy (std_msgs/Float32MultiArray): a PPO policy's probabilities of dw = -dw_max..dw_max
        at the step its dimension's label names ('step N')."""
        label = msg.layout.dim[0].label if msg.layout.dim else ''
        step = int(label.split()[1]) if label.startswith('step ') and label.split()[1].isdigit() else None
        with self._lock:
            self.policy = {'step': step, 'probabilities': [round(float(p), 5) for p in msg.data]}

    def on_step(self, msg, now: float | None = None):
        now = self.clock() if now is None else now
        d = step_to_dict(msg)
        with self._lock:
            self.meters[topics.AGENT_STEP].tick(now)
            d['latency_ms'] = None
            lat = self.steps_health.on_step(d['stamp'], now, d['mode'])
            if lat is not None:
                d['latency_ms'] = 1e3 * lat
            self.step = d
            self.rewards.append(d['reward'])
            self.seq += 1
            self.history.append(
                {
                    'seq': self.seq,
                    'step': d['step'],
                    't': d['stamp'],
                    'x_real': d['x_real'],
                    'x_virtual': d['x_virtual'],
                    'direction': d['direction'],
                    'reward': d['reward'],
                    'mode': d['mode'],
                    'reward_avg': self._reward_avg(),
                }
            )

    def _reward_avg(self):
        vals = [r for r in self.rewards if r is not None]
        return sum(vals) / len(vals) if vals else None

    def on_centroid(self, x, y, stamp, now=None):
        now = self.clock() if now is None else now
        with self._lock:
            self.meters[topics.SCHOOL_CENTROID].tick(now)
            self.centroid = (clean(x), clean(y), stamp)
            self.steps_health.on_centroid(stamp, now)

    def on_virtual(self, x, y, stamp, now=None):
        with self._lock:
            self.meters[topics.VIRTUAL_CENTROID].tick(self.clock() if now is None else now)
            self.virtual = (clean(x), clean(y), stamp)

    def on_reward(self, r, now=None):
        with self._lock:
            self.meters[topics.AGENT_REWARD].tick(self.clock() if now is None else now)
            self.reward = clean(r)

    def on_protocol(self, text: str, now=None):
        now = self.clock() if now is None else now
        with self._lock:
            self.meters[topics.PROTOCOL_STATUS].tick(now)
            try:
                data = json.loads(text)
                self.protocol = data if isinstance(data, dict) else {'error': 'not a JSON object'}
            except ValueError as err:
                self.protocol = {'error': f'protocol/status is not JSON: {err}'}
            self.protocol_t = now

    def on_log(self, level: int, name: str, text: str, stamp: float, now=None):
        """A /rosout line: tracker diagnostics are parsed; warnings and errors are kept for the page."""
        now = self.clock() if now is None else now
        with self._lock:
            if name.split('.')[-1] == 'fish_tracker':
                rep = parse_tracker_report(text)
                if rep is not None:
                    self.tracker, self.tracker_t = rep, now
                    # frames the camera published vs frames the tracker processed between two reports
                    if self.tracker_prev is not None and self.camera_published > self.tracker_prev[2]:
                        pub = self.camera_published - self.tracker_prev[2]
                        done = rep['frames'] - self.tracker_prev[1]
                        if done >= 0:
                            self.tracker_dropped = max(0.0, min(1.0, 1.0 - done / pub))
                    self.tracker_prev = (now, rep['frames'], self.camera_published)
            if level >= 30:  # WARN, ERROR, FATAL
                self.logs.append(
                    {
                        'level': {30: 'WARN', 40: 'ERROR', 50: 'FATAL'}.get(level, str(level)),
                        'name': name,
                        'text': text[:500],
                        'stamp': stamp,
                        'wall': time.time(),
                    }
                )

    def on_frame_size(self, channel, width, height):
        with self._lock:
            self.frames[channel] = (int(width), int(height))

    def forget(self, topic: str):
        """The console stopped reading ``topic`` (nobody shows it): its rate starts again, no alarm."""
        with self._lock:
            self.meters[topic] = RateMeter()

    def set_nodes(self, names: set[str]):
        with self._lock:
            self.nodes_seen |= set(names) & set(EXPECTED_NODES + SOURCE_NODES + ('fish_tracker',))
            self.nodes = {n: (n in names) for n in sorted(self.nodes_seen | set(EXPECTED_NODES))}

    def set_calibration(self, cal, path=None):
        with self._lock:
            self.calibration, self.calibration_path = cal, path

    def set(self, **kw):
        with self._lock:
            for k, v in kw.items():
                setattr(self, k, v)

    # --- outputs ----------------------------------------------------------------------------------
    def steps_since(self, seq: int) -> list[dict]:
        with self._lock:
            return [dict(h) for h in self.history if h['seq'] > seq]

    def _following(self, n=60, max_lag=5):
        """How well the school follows the virtual group over the last n stimulus steps: the largest
        Pearson r of x_real(t) against x_virtual(t - lag), lag 0..max_lag steps (the school lags
        behind). None when there are too few steps or one of them does not move."""
        pts = [
            (h['x_real'], h['x_virtual'])
            for h in list(self.history)[-(n + max_lag) :]
            if h['mode'] in STIMULUS_MODES and h['x_real'] is not None and h['x_virtual'] is not None
        ]
        if len(pts) < n // 2 + max_lag:
            return None
        a = np.asarray(pts, float)
        best = None
        for lag in range(max_lag + 1):
            xr, xv = a[lag:, 0], a[: len(a) - lag, 1]
            if xr.std() < 1e-9 or xv.std() < 1e-9:
                continue
            r = float(np.corrcoef(xr, xv)[0, 1])
            best = r if best is None else max(best, r)
        return best

    def _alarms(self, now, rates):
        alarms, warnings = [], []
        for topic, m in self.meters.items():
            # the debug image stops when nobody watches the mask; the protocol's own warning is below
            if m.stalled(now) and topic not in (topics.TRACKER_DEBUG_IMAGE, topics.PROTOCOL_STATUS):
                alarms.append(f'{topic}: nothing for {m.age(now):.1f} s (usually {m.usual:.1f}/s)')
        for n, alive in self.nodes.items():
            if not alive and n in self.nodes_seen:
                alarms.append(f'node {n} is gone')
        if (
            self.meters[topics.CAMERA_IMAGE].count
            and not self.meters[topics.CAMERA_IMAGE].stalled(now)
            and self.meters[topics.SCHOOL_CENTROID].stalled(now)
        ):
            alarms.append('the tracker finds no fish in the camera frames')
        if (
            self.protocol
            and self.protocol.get('phase') not in (None, 'done', 'finished')
            and self.meters[topics.PROTOCOL_STATUS].stalled(now)
        ):
            warnings.append('tools/protocol stopped reporting')
        r = self._following()
        if r is not None and r < 0.1:
            warnings.append(
                f'the school is not following the virtual group (r = {r:.2f} over the last 60 steps, '
                'best lag up to 5 steps)'
            )
        if self.steps_health.missed:
            warnings.append(f'{self.steps_health.missed} step boundaries missed since the console started')
        return alarms, warnings

    def overlays(self):
        cal = self.calibration
        if cal is None:
            return None
        step = self.step
        w = int(step['num_cells']) if step and step.get('num_cells') else 10
        real = self.centroid[:2] if self.centroid else None
        virt = self.virtual[:2] if self.virtual else None
        if step is not None and step.get('mode') == NO_STIMULUS:
            virt = None
        out = {'num_cells': w}
        cam_size = self.frames.get('camera') or tuple(cal.camera_size)
        cam = ViewMap.camera(cal, cam_size)
        out['camera'] = {'map': cam.as_dict(), 'prims': primitives(cam, w, step, real, virt)}
        disp = ViewMap.display(cal)
        out['display'] = {'map': disp.as_dict(), 'prims': primitives(disp, w, step, real, virt)}
        return out

    def snapshot(self, now=None) -> dict:
        now = self.clock() if now is None else now
        with self._lock:
            rates = {t: round(m.rate(now), 2) for t, m in self.meters.items()}
            ages = {t: (None if m.age(now) is None else round(m.age(now), 2)) for t, m in self.meters.items()}
            alarms, warnings = self._alarms(now, rates)
            sh = self.steps_health
            return {
                'type': 'state',
                'wall': time.time(),
                'namespace': self.namespace,
                'tanks': list(getattr(self, 'tanks', [])),
                'step': self.step,
                'policy': self.policy,
                'reward': self.reward,
                'reward_avg': self._reward_avg(),
                'centroid': list(self.centroid) if self.centroid else None,
                'virtual': list(self.virtual) if self.virtual else None,
                'health': {
                    'rates': rates,
                    'ages': ages,
                    'missed_boundaries': sh.missed,
                    'steps_seen': sh.steps,
                    'step_latency_ms': sh.latency_ms(),
                    'tracker': self.tracker,
                    'tracker_age': None if self.tracker_t is None else round(now - self.tracker_t, 1),
                    'tracker_dropped': self.tracker_dropped,
                    'nodes': dict(self.nodes),
                    'following_r': self._following(),
                },
                'alarms': alarms,
                'warnings': warnings,
                'protocol': self.protocol,
                'protocol_age': None if self.protocol_t is None else round(now - self.protocol_t, 1),
                'frames': {k: (list(v) if v else None) for k, v in self.frames.items()},
                'overlay': self.overlays(),
                'calibration': None
                if self.calibration is None
                else {
                    **{k: getattr(self.calibration, k) for k in 'abcdefgh'},
                    'camera_size': list(self.calibration.camera_size),
                    'display_size': list(self.calibration.display_size),
                    'path': self.calibration_path,
                },
                'tracker_params': dict(self.tracker_params),
                'display': {'paused': self.display_paused, 'pattern': self.pattern},
                'recording': self.recording,
                'setup': dict(self.setup),
                'checklist': checklist(ages, self.tracker_files or {}, self.tracker_files is not None,
                                       calibration_size=self.calibration and self.calibration.camera_size,
                                       camera_size=self.frames.get('camera'), nodes=self.nodes),
                'protocol_run': self.runs.status() if self.runs is not None else None,
                'logs': list(self.logs)[-15:],
                'seq': self.seq,
            }
