"""Pure logic of `tools/play` (no rclpy, no bag I/O): when each message goes out, which topics are
played and under which names, the publisher QoS from the recorded offers, timing statistics.

Time model (as `ros2 bag play`): playback starts at bag time ``start_ns`` (the bag's first stamp plus
``--start-offset``) at wall time 0; a message stamped ``t`` of loop pass ``k`` is due at wall time
``k * period + (t - start_ns) / rate`` seconds, ``period = (end_ns - start_ns) / rate`` (the bag's
span, at least 1 ms, so a one-message bag cannot spin). The bag time shown on /clock at wall time
``w`` is ``start_ns + ((w mod period) * rate)``: it jumps back to ``start_ns`` on each new pass.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .cli import UsageError

CLOCK_TOPIC = '/clock'
MIN_SPAN_NS = 1_000_000


@dataclass(frozen=True)
class Schedule:
    start_ns: int               # bag time at which playback begins (first stamp + start offset)
    end_ns: int                 # the bag's last stamp
    rate: float = 1.0           # bag seconds per wall second
    loop: bool = False

    def __post_init__(self):
        if not (self.rate > 0 and math.isfinite(self.rate)):
            raise UsageError(f'--rate must be a finite number > 0, got {self.rate!r}')
        if self.end_ns < self.start_ns:
            raise UsageError('--start-offset is past the end of the bag')

    @classmethod
    def for_bag(cls, first_ns, last_ns, rate=1.0, start_offset_s=0.0, loop=False):
        if not (start_offset_s >= 0 and math.isfinite(start_offset_s)):
            raise UsageError(f'--start-offset must be >= 0 s, got {start_offset_s!r}')
        start = int(first_ns) + int(round(start_offset_s * 1e9))
        if start > last_ns:
            span = (last_ns - first_ns) * 1e-9
            raise UsageError(f'--start-offset {start_offset_s:g} s is past the end of the bag '
                                 f'({span:.3f} s long)')
        return cls(start, int(last_ns), float(rate), bool(loop))

    @property
    def span_ns(self) -> int:
        return max(self.end_ns - self.start_ns, MIN_SPAN_NS)

    @property
    def period_s(self) -> float:
        """Wall seconds of one pass through the bag."""
        return self.span_ns * 1e-9 / self.rate

    def due(self, stamp_ns: int, iteration: int = 0) -> float:
        """Wall seconds after the start of playback at which a message stamped stamp_ns is due."""
        return iteration * self.period_s + (int(stamp_ns) - self.start_ns) * 1e-9 / self.rate

    def bag_time(self, wall_s: float) -> int:
        """Bag time (ns) at wall_s seconds after the start (for /clock)."""
        if wall_s <= 0:
            return self.start_ns
        if self.loop:
            passes = math.floor(wall_s / self.period_s)
            wall_s -= passes * self.period_s
        elif wall_s >= self.period_s:
            return self.start_ns + self.span_ns
        return self.start_ns + int(round(wall_s * self.rate * 1e9))

    def plays(self, stamp_ns: int) -> bool:
        return stamp_ns >= self.start_ns


def parse_remaps(items) -> dict:
    """['FROM:=TO', ...] -> {FROM: TO}. FROM is a bag topic (absolute); TO absolute or relative."""
    out = {}
    for item in items or ():
        if ':=' not in item:
            raise UsageError(f'--remap {item!r}: expected FROM:=TO')
        src, dst = item.split(':=', 1)
        if not src.startswith('/'):
            src = '/' + src
        if not src.strip('/') or not dst.strip('/') or not _valid_name(dst):
            raise UsageError(f'--remap {item!r}: expected FROM:=TO with valid topic names')
        out[src] = dst
    return out


def check_namespace(ns: str | None) -> str:
    """'' or None -> '/'; 'tank1' or '/tank1/' -> '/tank1'."""
    if not ns or ns == '/':
        return '/'
    ns = '/' + ns.strip('/')
    if not _valid_name(ns):
        raise UsageError(f'--namespace {ns!r}: not a valid ROS namespace')
    return ns


def _valid_name(name: str) -> bool:
    return bool(re.fullmatch(r'/?[A-Za-z_~][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*', name.rstrip('/')))


def publish_name(topic: str, remaps: dict) -> str:
    """The name given to create_publisher for a bag topic: relative (resolved in the player node's
    namespace) for a bag topic and for a relative remap target; absolute for /clock and for a remap
    target starting with '/'."""
    name = remaps.get(topic)
    if name is None:
        return CLOCK_TOPIC if topic == CLOCK_TOPIC else topic.lstrip('/')
    return name


def output_name(topic: str, remaps: dict, namespace: str = '/') -> str:
    """The fully qualified name a bag topic is published under.

    A bag topic (absolute, e.g. /agent/step) is played relative to the namespace
    (/tank1/agent/step); /clock stays absolute; a remap target starting with '/' is absolute, any
    other target is relative to the namespace."""
    name = publish_name(topic, remaps)
    if name.startswith('/'):
        return name
    return (namespace.rstrip('/') + '/' + name) if namespace != '/' else '/' + name


def select_topics(topics, only=None, exclude=None) -> list:
    """Bag topics to play: all, or those listed in `only`, minus those matching the `exclude` regex."""
    if exclude:
        try:
            rx = re.compile(exclude)
        except re.error as err:
            raise UsageError(f'--exclude {exclude!r}: bad regular expression ({err})') from None
    wanted = None if not only else {t if t.startswith('/') else '/' + t for t in only}
    if wanted:
        unknown = sorted(wanted - set(topics))
        if unknown:
            raise UsageError(f'--topics: not in the bag: {", ".join(unknown)} '
                                 f'(the bag has {", ".join(sorted(topics))})')
    return [t for t in sorted(topics)
            if (wanted is None or t in wanted) and not (exclude and rx.search(t))]


def replay_qos(offers: list, default_depth: int = 10, min_depth: int = 0) -> dict:
    """Publisher QoS for a topic from the offers recorded in the bag (plain dicts).

    All offers equal in reliability and durability: that profile (as rosbag2's player). Mixed
    offers: reliable if any was (a reliable writer also serves best-effort readers), transient local
    only if all were. Keep-last with the largest recorded depth (at least default_depth when none is
    known). No offers recorded: reliable, volatile, keep-last default_depth. A reliable volatile
    topic keeps at least min_depth samples: history depth is not part of QoS matching, and a deeper
    writer history lets a briefly stalled reader (a recorder on a busy machine) catch up instead of
    losing samples; transient local topics keep their recorded depth (it is what late joiners get)."""
    if not offers:
        return {'history': 'keep_last', 'depth': max(default_depth, int(min_depth)),
                'reliability': 'reliable', 'durability': 'volatile'}
    rel = {o.get('reliability') for o in offers}
    dur = {o.get('durability') for o in offers}
    depths = [int(o.get('depth') or 0) for o in offers]
    out = {'history': 'keep_last', 'depth': max(depths + [0]) or default_depth,
           'reliability': 'reliable' if 'reliable' in rel else 'best_effort',
           'durability': 'transient_local' if dur == {'transient_local'} else 'volatile'}
    if out['reliability'] == 'reliable' and out['durability'] == 'volatile':
        out['depth'] = max(out['depth'], int(min_depth))
    return out


def percentile(values, q: float) -> float:
    """q-th percentile (0..100, linear interpolation) of a non-empty sequence; NaN if empty."""
    xs = sorted(values)
    if not xs:
        return float('nan')
    pos = (len(xs) - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def timing_summary(errors_s, bag_span_ns: int, wall_s: float) -> dict:
    """Figures of a playback: lateness of each publish (s) and the achieved rate factor."""
    return {'messages': len(errors_s),
            'error_p50_ms': percentile(errors_s, 50) * 1e3 if errors_s else float('nan'),
            'error_p99_ms': percentile(errors_s, 99) * 1e3 if errors_s else float('nan'),
            'error_max_ms': max(errors_s) * 1e3 if errors_s else float('nan'),
            'achieved_rate': (bag_span_ns * 1e-9 / wall_s) if wall_s > 0 else float('nan'),
            'wall_s': wall_s}
