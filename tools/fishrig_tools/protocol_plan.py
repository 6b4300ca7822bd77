"""A protocol as data (as Stytra's ``Protocol`` vs its ``ProtocolRunner``): phases read from a YAML file,
checked, scaled and expanded into the plan the runner executes. No ROS here.

A protocol file (``config/protocol/paper.yaml`` is the paper's)::

    name: paper
    description: ...
    switch_every: 60          # K: the target direction flips every K steps of a phase (0 = hold)
    warm_start:               # the offline Q table training starts from (omit: start from Q = 0)
      p_ignore: 0.6
      steps: 1000000
      switch_every: protocol  # trained with the protocol's K ('protocol'), or an integer (0 = one way)
    phases:
      - {name: train, mode: train, steps: 1800}
      - {name: learned, mode: learned, steps: 900, rest: 120}

Each phase: ``name`` (unique; its bag folder and analysis condition), ``mode`` (an agent policy),
``steps``, ``recorded`` (default true: one bag holding exactly its steps), ``switch_every`` (default:
the protocol's K), ``rest`` (steps of no_stimulus before the phase, not recorded; default 0),
``direction`` (+1 right / -1 left at the phase's start; default +1).

Scaling (``--steps-scale``) multiplies every phase and rest length (at least 1 step); K is kept (the
school needs K steps to follow a switch) but capped at half the shortest recorded evaluation phase,
so every condition sees both target directions.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from fish_core.policies import POLICIES

from .cli import UsageError

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL_DIR = ROOT / 'config' / 'protocol'
DEFAULT_PROTOCOL = PROTOCOL_DIR / 'paper.yaml'
REST_MODE = 'no_stimulus'
PHASE_KEYS = {'name', 'mode', 'steps', 'recorded', 'switch_every', 'rest', 'direction'}
WARM_START_KEYS = {'p_ignore', 'steps', 'switch_every'}


class ProtocolFileError(UsageError):
    """A protocol file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Phase:
    name: str
    mode: str
    steps: int
    recorded: bool = True
    switch_every: int | None = None     # None: the protocol's K
    rest: int = 0
    direction: int = 1


@dataclass(frozen=True)
class WarmStart:
    p_ignore: float = 0.6
    steps: int = 1_000_000
    switch_every: int | None = None     # None: the protocol's K


@dataclass(frozen=True)
class Protocol:
    name: str
    phases: tuple[Phase, ...]
    switch_every: int = 0
    warm_start: WarmStart | None = None
    description: str = ''
    path: str = ''


@dataclass(frozen=True)
class PlannedPhase:
    """One phase as the runner executes it (rests are phases of their own here)."""

    name: str
    mode: str
    steps: int
    recorded: bool
    switch_every: int
    direction: int = 1

    def as_dict(self) -> dict:
        return {'phase': self.name, 'mode': self.mode, 'steps': self.steps, 'recorded': self.recorded,
                'switch_every': self.switch_every, 'direction': self.direction}


def _int(where, key, value, low):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ProtocolFileError(f'{where}: {key} must be an integer >= {low}, got {value!r}')
    return value


def _phase(where, raw) -> Phase:
    if not isinstance(raw, dict):
        raise ProtocolFileError(f'{where}: a phase must be a mapping with name, mode and steps')
    unknown = set(raw) - PHASE_KEYS
    if unknown:
        raise ProtocolFileError(f'{where}: unknown keys {", ".join(sorted(unknown))} '
                                f'(a phase has {", ".join(sorted(PHASE_KEYS))})')
    for key in ('name', 'mode', 'steps'):
        if key not in raw:
            raise ProtocolFileError(f'{where}: missing {key}')
    name = str(raw['name'])
    if not name or not all(c.isalnum() or c in '_-' for c in name):
        raise ProtocolFileError(f'{where}: name {name!r} must be letters, digits, _ or - (it names a folder)')
    mode = raw['mode']
    if mode not in POLICIES:
        raise ProtocolFileError(f'{where}: mode {mode!r} is not one of {", ".join(POLICIES)}')
    recorded = raw.get('recorded', True)
    if not isinstance(recorded, bool):
        raise ProtocolFileError(f'{where}: recorded must be true or false, got {recorded!r}')
    k = raw.get('switch_every')
    direction = raw.get('direction', 1)
    if direction not in (1, -1) or not isinstance(direction, int) or isinstance(direction, bool):
        raise ProtocolFileError(f'{where}: direction must be 1 (right) or -1 (left), got {direction!r}')
    return Phase(name=name, mode=mode, steps=_int(where, 'steps', raw['steps'], 1), recorded=recorded,
                 switch_every=None if k is None else _int(where, 'switch_every', k, 0),
                 rest=_int(where, 'rest', raw.get('rest', 0), 0), direction=direction)


def parse_protocol(data, where='protocol') -> Protocol:
    """A protocol from its YAML data (dict); ProtocolFileError names ``where`` and the field."""
    if not isinstance(data, dict) or not isinstance(data.get('phases'), list) or not data['phases']:
        raise ProtocolFileError(f'{where}: must be a mapping with a non-empty list `phases`')
    unknown = set(data) - {'name', 'description', 'switch_every', 'warm_start', 'phases'}
    if unknown:
        raise ProtocolFileError(f'{where}: unknown keys {", ".join(sorted(unknown))}')
    phases = tuple(_phase(f'{where}: phase #{i + 1}', p) for i, p in enumerate(data['phases']))
    names = [p.name for p in phases]
    rest_names = [f'rest_before_{p.name}' for p in phases if p.rest]
    dup = sorted({n for n in names + rest_names if (names + rest_names).count(n) > 1})
    if dup:
        raise ProtocolFileError(f'{where}: phase name {dup[0]!r} is used twice')
    ws = data.get('warm_start')
    warm = None
    if ws is not None:
        if not isinstance(ws, dict) or set(ws) - WARM_START_KEYS:
            raise ProtocolFileError(f'{where}: warm_start must be a mapping of '
                                    f'{", ".join(sorted(WARM_START_KEYS))}')
        p = ws.get('p_ignore', 0.6)
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            raise ProtocolFileError(f'{where}: warm_start.p_ignore must be in [0, 1], got {p!r}')
        steps = ws.get('steps', 1_000_000)
        if isinstance(steps, float) and steps.is_integer():
            steps = int(steps)
        k = ws.get('switch_every', 'protocol')
        warm = WarmStart(p_ignore=float(p), steps=_int(where, 'warm_start.steps', steps, 1),
                         switch_every=None if k == 'protocol'
                         else _int(where, 'warm_start.switch_every', k, 0))
    return Protocol(name=str(data.get('name') or where), phases=phases,
                    switch_every=_int(where, 'switch_every', data.get('switch_every', 0), 0),
                    warm_start=warm, description=str(data.get('description', '')).strip())


def load_protocol(path=None) -> Protocol:
    """Read a protocol file (default: the paper's); ProtocolFileError naming the file on any problem."""
    path = Path(path) if path is not None else DEFAULT_PROTOCOL
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ProtocolFileError(f'protocol file {path}: {err.strerror or err}') from None
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as err:
        raise ProtocolFileError(f'protocol file {path} is not valid YAML: {err}') from None
    return replace(parse_protocol(data, f'protocol file {path}'), path=str(path))


def override(protocol: Protocol, train_steps=None, eval_steps=None, rest_steps=None,
             switch_every=None) -> Protocol:
    """The command line's shortcuts: every train phase's steps, every recorded evaluation phase's
    steps, every rest that the file has (> 0), the protocol's K (and each phase's own K)."""
    phases = []
    for p in protocol.phases:
        if train_steps is not None and p.mode == 'train':
            p = replace(p, steps=train_steps)
        elif eval_steps is not None and p.recorded and p.mode != 'train':
            p = replace(p, steps=eval_steps)
        if rest_steps is not None and p.rest:
            p = replace(p, rest=rest_steps)
        if switch_every is not None:
            p = replace(p, switch_every=None)
        phases.append(p)
    return replace(protocol, phases=tuple(phases),
                   switch_every=protocol.switch_every if switch_every is None else switch_every)


def without_training(protocol: Protocol) -> Protocol:
    """The protocol for a policy trained offline (tools/protocol --policy): no train phase, no warm
    start; the rests and evaluation phases as they are."""
    return replace(protocol, phases=tuple(p for p in protocol.phases if p.mode != 'train'), warm_start=None)


def scaled(n: int, scale: float) -> int:
    return max(1, int(round(n * scale)))


def make_plan(protocol: Protocol, steps_scale=1.0) -> tuple[list[PlannedPhase], int]:
    """The phases the runner executes (rests inserted) and the K in force for phases without their own."""
    if steps_scale <= 0:
        raise UsageError('--steps-scale must be > 0')
    steps = {p.name: scaled(p.steps, steps_scale) for p in protocol.phases}
    evals = [steps[p.name] for p in protocol.phases if p.recorded and p.mode != 'train']
    k = protocol.switch_every
    shortest = min(evals) if evals else 0
    if k > 0 and shortest >= 2:
        k = min(k, shortest // 2)
    plan = []
    for p in protocol.phases:
        if p.rest:
            plan.append(PlannedPhase(f'rest_before_{p.name}', REST_MODE, scaled(p.rest, steps_scale),
                                     False, k))
        plan.append(PlannedPhase(p.name, p.mode, steps[p.name], p.recorded,
                                 k if p.switch_every is None else p.switch_every, p.direction))
    return plan, k


def train_steps(plan) -> int:
    """N of the agent's epsilon schedule: all train-mode steps of the plan (at least 1)."""
    return max(1, sum(p.steps for p in plan if p.mode == 'train'))
