"""A fault-injection campaign on the simulated graph: does a long run survive nodes dying, freezing and
the clock stalling, and is every step either recorded or accounted for?

  tools/soak --config sim --sim-hours 8 --fault-every 60 --seed 1 --out runs/soak
  tools/soak --sim-hours 0.5 --fault-every 90 --out /tmp/soak            # the short one of the suite

The graph (its configuration's supervision: nodes respawn, the recorder continues its bag) runs for H
hours of sim time while the agent cycles through training and evaluation modes. Faults come at random
sim times, on average every S sim seconds (exponential gaps, from --seed), drawn from:
  kill   SIGKILL of a random graph process, the recorder included;
  stop   SIGSTOP of a random node for 1-4 wall seconds, then SIGCONT (a frozen process);
  clock  SIGSTOP of fish_sim for 1-4 wall seconds (the /clock stalls);
  frames (sim-image) corrupted and malformed frames on camera/image_raw for 2 wall seconds, and the
         tracker frozen for 1 s (frames dropped);
  camera (sim-image) SIGKILL of fish_sim, the simulated camera (the source disappears and comes back).
The soak's own node sees every agent/step; afterwards the bag is compared with it. DIR/soak.json holds
sim_hours, every fault (t, kind, target, recovered_after_s: wall s from the fault's end to a step two
boundaries past the newest one stepped on when it began; null: the loop never moved on, which fails
the soak), stalled (the boundary a stalled loop held at and who had not answered it),
steps_expected (step boundaries passed), steps_recorded (those with a step in the bag),
steps_marked_missing (boundaries without a step in the bag that a recorded outage explains: the
recorder down, or the agent down and counting them as lost), unaccounted (the rest: must be 0),
q_regressions (agent restarts after which its train-step count went back by more than
checkpoint_every: must be 0), rss_slope_mb_per_sim_h (the fastest memory growth of a process
incarnation that lived RSS_WARMUP_SIM_HOURS + RSS_FIT_SIM_HOURS of sim time: the Theil-Sen slope of
its RSS after the warm-up, its largest rise between two samples taken out; must stay below
RSS_SLOPE_LIMIT; a one-time step does not count, a steady growth does; rss_slopes_with_largest_rise
keeps that rise in, for comparison), zombies (processes left behind: must be 0); DIR/soak.png the timeline.
Exit code 0 when every criterion holds, 1 when one fails, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import random
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from fish_core.provenance import git_revision

from .cli import UsageError, run_tool
from .run_leftovers import RUN_ENV, leftover_processes

ROOT = Path(__file__).resolve().parents[2]
KINDS = ('kill', 'stop', 'clock', 'frames', 'camera')
IMAGE_KINDS = ('frames', 'camera')
MODES = ('train', 'learned', 'stay_at_edge', 'no_stimulus')


@dataclass
class Fault:
    t: float                    # sim time it is due (s)
    kind: str
    target: str = ''
    duration: float = 0.0       # wall s (stop, clock, frames)
    done_wall: float | None = None
    mark: float = 0.0           # the newest boundary stepped on when it began (s)
    recovered_after_s: float | None = None      # None: the loop never moved on after it

    def as_dict(self):
        return {'t': round(self.t, 3), 'kind': self.kind, 'target': self.target,
                'duration_s': round(self.duration, 2), 'recovered_after_s': self.recovered_after_s}


def plan_faults(rng: random.Random, sim_seconds: float, mean_gap: float, kinds, processes) -> list[Fault]:
    """Fault times with exponential gaps (mean ``mean_gap`` sim s) over the run, each a kind and a
    target: the whole campaign follows from the seed. Kills go round the processes in a shuffled
    order, so a campaign with as many kills as processes kills each of them (the recorder too)."""
    faults, t = [], rng.expovariate(1.0 / mean_gap)
    nodes = [p for p in processes if p != 'record']
    victims = []
    while t < sim_seconds * 0.95:
        kind = rng.choice(kinds)
        if kind == 'kill':
            if not victims:
                victims = list(processes)
                rng.shuffle(victims)
            target = victims.pop()
        elif kind == 'stop':
            target = rng.choice(nodes)
        elif kind in ('clock', 'camera'):
            target = 'fish_sim'
        else:
            target = 'fish_tracker'
        faults.append(Fault(t, kind, target, rng.uniform(1.0, 4.0) if kind in ('stop', 'clock') else 2.0))
        t += rng.expovariate(1.0 / mean_gap)
    return faults


@dataclass
class Accounting:
    steps_expected: int = 0
    steps_recorded: int = 0
    steps_marked_missing: int = 0
    unaccounted: int = 0
    missing_boundaries: list = field(default_factory=list)


def account(first: int, last: int, seen: set, in_bag: set, recorder_down: list,
            agent_lost: set) -> Accounting:
    """Every step boundary from ``first`` to ``last`` (indices k, t = k * period) is recorded (in the
    bag), marked missing (not in the bag but explained: the soak saw its step while the recorder was
    down -- ``recorder_down``: [(k_from, k_to)] -- or the agent counted it lost to a restart), or
    unaccounted."""
    acc = Accounting()
    for k in range(first, last + 1):
        acc.steps_expected += 1
        if k in in_bag:
            acc.steps_recorded += 1
        elif (k in seen and any(a <= k <= b for a, b in recorder_down)) or k in agent_lost:
            acc.steps_marked_missing += 1
        else:
            acc.unaccounted += 1
            acc.missing_boundaries.append(k)
    return acc


def _rss_kib(pid):
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def theil_sen_slope(xs, ys) -> float:
    """The median of the slopes between every two samples (a robust fitted slope): a one-time step in
    the middle of a flat series gives 0 (at most half of the pairs straddle it), a steady growth its
    rate, whatever a few outliers do. At most 400 evenly spaced samples are used."""
    import numpy as np
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    if len(x) > 400:
        pick = np.linspace(0, len(x) - 1, 400).astype(int)
        x, y = x[pick], y[pick]
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    ok = dx > 0
    if not ok.any():
        return 0.0
    slopes = np.sort((y[j] - y[i])[ok] / dx[ok])
    return float(slopes[(len(slopes) - 1) // 2])        # the lower median: half the pairs flat -> 0


def without_largest_rise(ys):
    """``ys`` with its largest rise between two consecutive samples taken out (every later sample
    lowered by it): what a one-time allocation that stays leaves of a series."""
    import numpy as np
    y = np.asarray(ys, dtype=float)
    if len(y) < 2:
        return y
    rises = np.diff(y)
    k = int(np.argmax(rises))
    if rises[k] <= 0:
        return y
    out = y.copy()
    out[k + 1:] -= rises[k]
    return out


def rss_slopes(samples: dict, warmup_sim_hours: float = 0.3, min_fit_sim_hours: float = 0.5,
               min_samples: int = 30, raw: bool = False) -> dict:
    """MB per sim hour of every process incarnation that lived ``warmup_sim_hours`` and then at least
    ``min_fit_sim_hours`` more: the Theil-Sen slope of its RSS over what follows the warm-up (start-up
    allocations are not growth, and neither is a DDS history filling up: the deepest, agent/step's,
    holds 1000 steps, 0.28 sim hours), with the series' largest rise between two samples taken out
    (``without_largest_rise``; ``raw``: kept). Theil-Sen alone ignores a lone step in a flat series,
    but not one on top of a few small rises (issue 23: fish_sim#46 of seed 7, flat for 0.33 sim h,
    then +0.54 MB over four peer restarts and one +1.9 MB allocation, 0.9 MB of it given back
    20 sim min later, measured 2.96 MB per sim hour); with the step out it is what the rises say.
    A steady growth keeps its rate: one sample interval of it is taken out.
    ``samples``: name -> [(sim s, RSS KiB), ...]."""
    out = {}
    for key, values in samples.items():
        values = [(t, kib) for t, kib in values if kib]
        if not values:
            continue
        tail = [(t, kib) for t, kib in values if t - values[0][0] >= warmup_sim_hours * 3600.0]
        if len(tail) < min_samples or (tail[-1][0] - tail[0][0]) / 3600.0 < min_fit_sim_hours:
            continue
        mb = [kib / 1024.0 for _, kib in tail]
        out[key] = theil_sen_slope([t / 3600.0 for t, _ in tail], mb if raw else without_largest_rise(mb))
    return out


class SoakNode:
    """The soak's own rclpy node: the clock, every agent/step, the strict-lockstep answers (who answered
    which boundary: what a stalled loop waits for), mode switches, bad frames."""

    def __init__(self, namespace='', image=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock

        from fish_core import topics
        from fish_msgs.msg import AgentStep
        from fish_msgs.srv import SetMode

        self.rclpy = rclpy
        rclpy.init(args=['fishrig_soak'])
        self.node = rclpy.create_node('fishrig_soak', namespace=namespace or '/')
        self.node.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.sim_time = 0.0
        self.steps = {}                   # boundary stamp (s) -> step index
        self.newest_step = 0.0            # the newest boundary stepped on (s)
        self.last_step_wall = time.monotonic()     # when a step on a new boundary came last
        self.step_walls = deque(maxlen=200)        # (stamp, wall) of the newest steps
        self.answers = {}                 # boundary stamp (s) -> who answered it (strict lockstep)
        self.node.create_subscription(Clock, topics.CLOCK, self._on_clock, 10)
        self.node.create_subscription(AgentStep, topics.AGENT_STEP, self._on_step,
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self._watch_answers(topics)
        self.client = self.node.create_client(SetMode, topics.SET_MODE_SERVICE)
        self.SetMode = SetMode
        self.image_pub = None
        if image:
            from sensor_msgs.msg import Image
            self.Image = Image
            self.image_pub = self.node.create_publisher(Image, topics.CAMERA_IMAGE, qos_profile_sensor_data)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _on_clock(self, msg):
        self.sim_time = max(self.sim_time, msg.clock.sec + msg.clock.nanosec * 1e-9)

    def _watch_answers(self, topics):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from fish_msgs.msg import LockstepDone, VirtualMotion
        handshake = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        display = 'virtual_fish_display'
        self.node.create_subscription(VirtualMotion, topics.VIRTUAL_MOTION,
                                      lambda m: self._answered(m.header.stamp, display), handshake)
        self.node.create_subscription(LockstepDone, topics.LOCKSTEP_DONE,
                                      lambda m: self._answered(m.header.stamp, m.participant), handshake)

    def _answered(self, stamp, who):
        t = round(stamp.sec + stamp.nanosec * 1e-9, 6)
        self.answers.setdefault(t, set()).add(who)
        if len(self.answers) > 400:           # only the boundaries around the clock matter
            for old in sorted(self.answers)[:100]:
                del self.answers[old]

    def waiting_for(self, boundary, participants):
        """Who has not answered ``boundary`` (s) yet: the agent (its step), the display, the others."""
        got = self.answers.get(round(boundary, 6), set())
        if 'agent' in got:
            got = got | {'q_agent'}           # it answered that it could not step there
        return [who for who in ('q_agent', 'virtual_fish_display', *participants) if who not in got]

    def _on_step(self, msg):
        t = round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 6)
        self.steps[t] = int(msg.step)
        self._answered(msg.header.stamp, 'q_agent')
        if t > self.newest_step:
            self.newest_step = t
            self.last_step_wall = time.monotonic()
            self.step_walls.append((t, self.last_step_wall))

    def wall_of_step(self, t):
        """Wall time the first step at or after boundary ``t`` came (None: none yet)."""
        return next((w for s, w in self.step_walls if s >= t - 1e-6), None)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def set_mode(self, mode):
        if self.client.service_is_ready():
            self.client.call_async(self.SetMode.Request(mode=mode, direction=0, switch_every=-1))

    def bad_frames(self, seconds):
        """Frames the tracker must survive: wrong encoding, data shorter than their size, huge sizes."""
        end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < end:
            m = self.Image()
            m.header.stamp = self.node.get_clock().now().to_msg()
            kind = i % 3
            if kind == 0:
                m.height, m.width, m.encoding, m.step, m.data = 4, 4, 'yuv422', 8, bytes(32)
            elif kind == 1:
                m.height, m.width, m.encoding, m.step, m.data = 540, 640, 'bgr8', 1920, bytes(100)
            else:
                m.height, m.width, m.encoding, m.step, m.data = 100000, 100000, 'bgr8', 300000, bytes(10)
            self.image_pub.publish(m)
            i += 1
            self.spin(0.05)

    def close(self):
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _signal(proc, sig):
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _agent_train_steps(state_dir):
    try:
        return int(json.loads(
            (Path(state_dir) / 'q_checkpoint.npz.state.json').read_text())['train_steps_done'])
    except (OSError, ValueError, KeyError):
        return None


def _zombie_children():
    n = 0
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
                if fields[0] == 'Z' and int(fields[1]) == os.getpid():
                    n += 1
            except (OSError, IndexError):
                pass
    return n


def build_parser():
    p = argparse.ArgumentParser(prog='tools/soak', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--config', default='sim',
                   help='graph configuration with a simulated school (sim, sim-image)')
    p.add_argument('--sim-hours', type=float, default=1.0, help='hours of sim time to run (default 1)')
    p.add_argument('--fault-every', type=float, default=60.0,
                   help='mean sim seconds between faults (default 60)')
    p.add_argument('--seed', type=int, default=0,
                   help='seed of the fault campaign and of the graph (default 0)')
    p.add_argument('--out', default='runs/soak',
                   help='output folder (default runs/soak); must not hold a soak')
    p.add_argument('--faults', default=None,
                   help=f'comma-separated kinds (default: all that apply: {",".join(KINDS)})')
    p.add_argument('--mode-every', type=float, default=300.0,
                   help='sim seconds between mode switches (train, learned, stay_at_edge, no_stimulus; '
                        'default 300)')
    p.add_argument('--checkpoint-every', type=int, default=20,
                   help="the agent's checkpoint_every (default 20)")
    p.add_argument('--stall-timeout', type=float, default=60.0,
                   help='wall seconds without a step: the soak fails')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


@dataclass
class Campaign:
    """One soak: its arguments, the graph configuration's facts it needs, and the planned faults."""
    args: argparse.Namespace
    names: list
    image: bool
    kinds: tuple
    faults: list
    out: Path
    sim_seconds: float


def plan_campaign(args) -> Campaign:
    """Check the arguments against the configuration and plan the faults (UsageError if bad)."""
    from . import graph as graph_mod

    if args.sim_hours <= 0 or args.fault_every <= 0 or args.mode_every <= 0:
        raise UsageError('--sim-hours, --fault-every and --mode-every must be > 0')
    cfg = graph_mod.load_config(args.config)
    names = [n['name'] for n in cfg['nodes']]
    if 'fish_sim' not in names:
        raise UsageError(f'--config {args.config}: the soak needs a simulated school (fish_sim)')
    image = cfg['nodes'][names.index('fish_sim')]['parameters'].get('output') == 'image'
    kinds = (tuple(args.faults.split(',')) if args.faults
             else tuple(k for k in KINDS if image or k not in IMAGE_KINDS))
    bad = [k for k in kinds if k not in KINDS or (k in IMAGE_KINDS and not image)]
    if bad:
        raise UsageError(f'--faults {",".join(bad)}: not a fault of this configuration (choose from '
                         f'{", ".join(k for k in KINDS if image or k not in IMAGE_KINDS)})')
    out = Path(args.out)
    if (out / 'soak.json').exists() or (out / 'bag').exists():
        raise UsageError(f'{out} holds a soak already; give another --out')
    sim_seconds = args.sim_hours * 3600.0
    faults = plan_faults(random.Random(args.seed), sim_seconds, args.fault_every, kinds, names + ['record'])
    return Campaign(args, names, image, kinds, faults, out, sim_seconds)


class Watch:
    """The soak while its graph runs: one ``turn()`` every 0.1 s follows the supervisor's events
    (recorder outages), the faults' recoveries, memory, mode switches, and injects the fault due."""

    PERIOD = 1.0                  # the agent's step period (s)

    def __init__(self, campaign: Campaign, handle, soak: SoakNode, glog):
        self.c, self.handle, self.soak, self.glog = campaign, handle, soak, glog
        self.rss, self.recorder_down, self.agent_restarts, self.timeline = {}, [], [], []
        self.pending = list(campaign.faults)
        self.events_seen, self.mode_i, self.last_rss = 0, 0, 0.0
        self.next_mode = campaign.args.mode_every
        self.participants = ('record',)       # tools/graph adds the recorder when it records

    def turn(self):
        """One turn of the loop; returns a problem (str) that ends the run, or None."""
        soak, args = self.soak, self.c.args
        soak.spin(0.1)
        dead = self.handle.check()
        if dead:
            return f'{dead[0].name} is down for good: ' + dead[0].report()
        self.timeline.append((time.time(), soak.sim_time))
        self._follow_events()
        self._recoveries()
        if time.monotonic() - soak.last_step_wall > args.stall_timeout:
            return self.stall_problem()
        if soak.sim_time >= self.next_mode:
            self.mode_i += 1
            soak.set_mode(MODES[self.mode_i % len(MODES)])
            self.next_mode += args.mode_every
        if time.monotonic() - self.last_rss > 1.0:
            self._sample_rss()
        if self.pending and soak.sim_time >= self.pending[0].t:
            self._inject(self.pending.pop(0))
        self._agent_counts()
        return None

    def stall_problem(self):
        b = self.soak.sim_time        # the held clock: strict lockstep holds it at the boundary itself
        who = self.soak.waiting_for(b, self.participants) if self.soak.answers else ['q_agent']
        self.stalled = {'boundary_s': round(b, 3), 'waiting_for': who}
        return (f'no agent/step for {self.c.args.stall_timeout:g} s at sim time {b:.1f} s: boundary '
                f'{b:g} s waits for {", ".join(who) or "nobody (the clock did not move on)"}')

    def open_faults(self):
        return [f for f in self.c.faults if f.done_wall is not None and f.recovered_after_s is None]

    def settle(self):
        """After the last sim second: let the faults injected last show that the loop moved on."""
        end = time.monotonic() + self.c.args.stall_timeout
        while self.open_faults() and time.monotonic() < end:
            self.soak.spin(0.1)
            self._recoveries()

    def _follow_events(self):
        for ev in self.handle.events[self.events_seen:]:
            if ev['process'] == 'record' and ev['kind'] == 'died':
                self.recorder_down.append([ev['t_wall'], None])
            elif ev['process'] == 'record' and ev['kind'] == 'restarted' and self.recorder_down:
                # the restarted recorder needs its discovery pass before it records: the window
                # ends a little after the restart (every step seen then is looked for in the bag)
                self.recorder_down[-1][1] = ev['t_wall'] + 5.0
        self.events_seen = len(self.handle.events)

    def _recoveries(self):
        # recovered: a step two boundaries past the newest one stepped on when the fault began (the
        # next one may have been on its way already), so the loop moved on after the fault
        for f in self.open_faults():
            wall = self.soak.wall_of_step(f.mark + 2 * self.PERIOD)
            if wall is not None:
                f.recovered_after_s = round(max(0.0, wall - f.done_wall), 2)

    def _sample_rss(self):
        self.last_rss = time.monotonic()
        for name, p in self.handle.processes.items():
            if p.alive:
                self.rss.setdefault(f'{name}#{p.starts}', []).append((self.soak.sim_time, _rss_kib(p.pid)))

    def _inject(self, f: Fault):
        proc = self.handle.processes.get(f.target)
        f.mark = self.soak.newest_step
        if proc is None or not proc.alive:
            f.done_wall = time.monotonic()
            return
        if f.kind in ('kill', 'camera'):
            if f.target == 'q_agent':
                self.agent_restarts.append({'before': _agent_train_steps(self.c.out / 'state'),
                                            'after': None, 'starts': proc.starts, 'wall': time.monotonic()})
            _signal(proc, signal.SIGKILL)
        elif f.kind in ('stop', 'clock'):
            _signal(proc, signal.SIGSTOP)
            self.soak.spin(f.duration)
            _signal(proc, signal.SIGCONT)
        elif f.kind == 'frames':
            self.soak.bad_frames(f.duration)
            _signal(proc, signal.SIGSTOP)
            self.soak.spin(1.0)
            _signal(proc, signal.SIGCONT)
        f.done_wall = time.monotonic()
        self.glog(f'[soak] fault {f.kind} {f.target} at sim {self.soak.sim_time:.1f} s')

    def _agent_counts(self):
        agent = self.handle.processes['q_agent']
        for r in self.agent_restarts:    # the restarted agent's count, once it has stepped again
            if (r['after'] is None and agent.starts > r['starts']
                    and self.soak.last_step_wall > r['wall'] + 1.0):
                r['after'] = _agent_train_steps(self.c.out / 'state')

    def q_regressions(self):
        return sum(1 for r in self.agent_restarts if r['before'] is not None and r['after'] is not None
                   and r['before'] - r['after'] > self.c.args.checkpoint_every)


def start_campaign(c: Campaign, glog):
    """The graph (seeded, training, supervision that outlasts the planned kills) and the soak's node."""
    from . import graph as graph_mod

    overrides = {'fish_sim.seed': c.args.seed, 'q_agent.seed': c.args.seed, 'q_agent.mode': 'train',
                 'q_agent.train_steps': max(2, int(c.sim_seconds)),
                 'q_agent.checkpoint_every': c.args.checkpoint_every,
                 'q_agent.log_every': 0}
    # the campaign kills each process many times: at strict lockstep's pace a fault every 60 sim s is
    # one every few wall seconds, so the rig's give-up rule (5 restarts in 300 s) would end the run
    handle = graph_mod.start_graph(c.args.config, overrides=overrides, record_dir=c.out / 'bag', log=glog,
                                   state_dir=c.out / 'state', env={RUN_ENV: str(c.out.resolve())},
                                   supervision_overrides={'max_restarts': len(c.faults) + 5})
    return handle, SoakNode(image=c.image)


def drive(watch: Watch):
    """Run the campaign to its last sim second (or a problem); returns the problem or None."""
    c, bar = watch.c, None
    if not c.args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=int(c.sim_seconds), unit='sim s', desc='soak', file=sys.stderr,
                   mininterval=0.5 if sys.stderr.isatty() else 15.0)
    try:
        while watch.soak.sim_time < c.sim_seconds:
            problem = watch.turn()
            if problem is not None:
                return problem
            if bar is not None:
                # update(), not a set n: it prints at mininterval also when stderr is a log file
                done = int(min(watch.soak.sim_time, c.sim_seconds))
                if done > bar.n:
                    bar.update(done - bar.n)
        watch.settle()
        return None
    finally:
        if bar is not None:
            bar.close()


def run(args, log=print):
    c = plan_campaign(args)
    c.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randrange(101, 200)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    log(f'soak: {args.config}, {args.sim_hours:g} sim hours, {len(c.faults)} faults ({", ".join(c.kinds)}), '
        f'seed {args.seed}, ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}')
    logfile = open(c.out / 'graph.log', 'a', buffering=1)
    lock = threading.Lock()

    def glog(line):
        with lock:
            logfile.write(line + '\n')
    t_wall0 = time.monotonic()
    handle, soak = start_campaign(c, glog)
    watch = Watch(c, handle, soak, glog)
    try:
        problem = drive(watch)
    finally:
        try:
            if soak.rclpy.ok():         # after a Ctrl-C rclpy's context is gone: nothing to spin
                soak.spin(1.0)
        finally:
            soak.close()
            codes = handle.stop()
            logfile.close()
    wall = time.monotonic() - t_wall0
    time.sleep(1.0)
    zombies = len(leftover_processes(c.out)) + _zombie_children()
    result = report(watch, problem, wall, codes, zombies)
    (c.out / 'soak.json').write_text(json.dumps(result, indent=2, default=str))
    (c.out / 'rss.json').write_text(json.dumps(watch.rss))      # every sample: (sim s, KiB) per incarnation
    plot(result, c.faults, c.out / 'soak.png')
    return result


def tally(watch: Watch):
    """The bag against the steps the soak saw: (Accounting, the recorder's outages in sim s)."""
    from fish_core.timing import boundary_index

    from . import bagio
    period, soak = Watch.PERIOD, watch.soak
    seen = {boundary_index(t, period) for t in soak.steps}
    bag = bagio.read_bag(watch.c.out / 'bag', topics={'/agent/step'})
    in_bag = {boundary_index(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, period)
              for _, m in bag.deserialize('/agent/step')} if '/agent/step' in bag.topics() else set()

    def sim_at(t_wall):                 # the sim time the soak saw at a wall time (its own timeline)
        before = [sim for wall, sim in watch.timeline if wall <= t_wall]
        return before[-1] if before else 0.0
    down_sim = [(sim_at(a), soak.sim_time if b is None else sim_at(b)) for a, b in watch.recorder_down]
    # a killed recorder loses what it had not flushed (at most its flush period) and records again after
    # its restart, repair and discovery: its outage is the gap of the bag around its death
    recorded = sorted(in_bag)
    down_k = []
    for a, _ in down_sim:
        k = boundary_index(a, period)
        lo = max((j for j in recorded if j <= k), default=None)
        hi = min((j for j in recorded if j > k), default=None)
        down_k.append((k if lo is None else lo + 1, k if hi is None else hi - 1))
    # the run as recorded: from the first step in the bag (a recorder joins a running graph after
    # its discovery pass; what came before was never meant to be in the bag)
    first = min(in_bag) if in_bag else 0
    last = boundary_index(min(soak.sim_time, watch.c.sim_seconds), period) - 1
    return account(first, last, seen, in_bag, down_k, agent_lost=set()), down_sim


#: the memory criterion: no process incarnation grows faster than RSS_SLOPE_LIMIT MB per sim hour
#: (Theil-Sen slope, its largest single rise taken out: rss_slopes) over the RSS_FIT_SIM_HOURS or
#: more it lived after its first RSS_WARMUP_SIM_HOURS
RSS_SLOPE_LIMIT = 2.0
RSS_WARMUP_SIM_HOURS = 0.3
RSS_FIT_SIM_HOURS = 0.5


def report(watch: Watch, problem, wall, codes, zombies) -> dict:
    c, soak, args = watch.c, watch.soak, watch.c.args
    acc, down_sim = tally(watch)
    slopes = rss_slopes(watch.rss, RSS_WARMUP_SIM_HOURS, RSS_FIT_SIM_HOURS)
    raw = rss_slopes(watch.rss, RSS_WARMUP_SIM_HOURS, RSS_FIT_SIM_HOURS, raw=True)
    who = max(slopes, key=slopes.get, default='')
    faults = [f.as_dict() for f in c.faults if f.done_wall is not None]
    unrecovered = [f for f in faults if f['recovered_after_s'] is None]
    result = {
        'tool': 'fishrig soak', 'created': dt.datetime.now(dt.timezone.utc).isoformat(),
        'git': git_revision(), 'config': args.config, 'seed': args.seed, 'fault_every_s': args.fault_every,
        'sim_hours': round(soak.sim_time / 3600.0, 4), 'sim_hours_asked': args.sim_hours,
        'wall_s': round(wall, 1), 'faults': faults, 'faults_planned': len(c.faults),
        'unrecovered_faults': len(unrecovered), 'stalled': getattr(watch, 'stalled', None),
        'steps_expected': acc.steps_expected, 'steps_recorded': acc.steps_recorded,
        'steps_marked_missing': acc.steps_marked_missing, 'unaccounted': acc.unaccounted,
        'unaccounted_boundaries': acc.missing_boundaries[:50], 'q_regressions': watch.q_regressions(),
        'agent_restarts': len(watch.agent_restarts),
        'rss_slope_mb_per_sim_h': round(slopes.get(who, 0.0), 3), 'rss_slope_process': who,
        'rss_slopes_measured': len(slopes), 'rss_slope_limit': RSS_SLOPE_LIMIT,
        'rss_slopes': {k: round(v, 3) for k, v in slopes.items()},
        'rss_slopes_with_largest_rise': {k: round(v, 3) for k, v in raw.items()},
        'rss_warmup_sim_hours': RSS_WARMUP_SIM_HOURS, 'rss_fit_sim_hours': RSS_FIT_SIM_HOURS,
        'zombies': zombies, 'exit_codes': codes, 'events': len(watch.handle.events), 'problem': problem,
        'recorder_down_sim_s': [[round(a, 1), round(b, 1)] for a, b in down_sim],
        'rss_kib': {k: [v for _, v in vs if v][::max(1, len(vs) // 20)] for k, vs in watch.rss.items()},
    }
    result['passed'] = (problem is None and acc.unaccounted == 0 and result['q_regressions'] == 0
                        and zombies == 0 and result['rss_slope_mb_per_sim_h'] < RSS_SLOPE_LIMIT
                        and not unrecovered)
    return result


def plot(result, faults, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    done = [f for f in faults if f.done_wall is not None]
    fig, ax = plt.subplots(figsize=(10, 3.6))
    colours = {'kill': 'tab:red', 'stop': 'tab:orange', 'clock': 'tab:purple', 'frames': 'tab:blue',
               'camera': 'tab:green'}
    for kind in KINDS:
        fs = [f for f in done if f.kind == kind]
        if fs:
            ax.scatter([f.t / 60 for f in fs],
                       [f.recovered_after_s if f.recovered_after_s is not None else -0.5 for f in fs],
                       label=kind, color=colours[kind], s=18)
    ax.axhline(0, color='grey', lw=0.5)
    ax.set_xlabel('sim time (min)')
    ax.set_ylabel('recovered after (wall s)')
    ax.set_title(f"soak {result['config']}: {result['sim_hours']:.2f} sim h, {len(done)} faults; unaccounted "
                 f"{result['unaccounted']}, q regressions {result['q_regressions']}, "
                 f"zombies {result['zombies']}, rss slope {result['rss_slope_mb_per_sim_h']:.2f} MB/sim h",
                 fontsize=9)
    ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def body(args) -> int:
    res = run(args)
    kinds = {}
    for f in res['faults']:
        kinds[f['kind']] = kinds.get(f['kind'], 0) + 1
    rec = [f['recovered_after_s'] for f in res['faults'] if f['recovered_after_s'] is not None]
    print(f"soak: {res['sim_hours']:.2f} sim hours in {res['wall_s']:.0f} s wall, {len(res['faults'])} "
          f"faults ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))}); recovered after "
          f"{(sorted(rec)[len(rec) // 2] if rec else math.nan):.2f} s median, "
          f"{max(rec, default=math.nan):.2f} s worst, {res['unrecovered_faults']} never")
    print(f"soak: steps expected {res['steps_expected']}, recorded {res['steps_recorded']}, marked missing "
          f"{res['steps_marked_missing']}, unaccounted {res['unaccounted']}; q regressions "
          f"{res['q_regressions']}; rss slope {res['rss_slope_mb_per_sim_h']:.2f} MB per sim hour "
          f"({res['rss_slope_process'] or '-'}, {res['rss_slopes_measured']} incarnations lived "
          f"{res['rss_warmup_sim_hours']:g} + {res['rss_fit_sim_hours']:g} sim h); zombies {res['zombies']}")
    if res['problem']:
        print(f"soak: {res['problem']}", file=sys.stderr)
    print(f"soak: {'PASSED' if res['passed'] else 'FAILED'} -> {Path(args.out) / 'soak.json'}, soak.png")
    return 0 if res['passed'] else 1


def main(argv=None) -> int:
    return run_tool('soak', build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())
