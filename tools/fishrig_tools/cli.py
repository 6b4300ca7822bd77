"""What every fishrig command line shares: `--set NODE.PARAM=VALUE` overrides, the run's ROS domain and
namespace, and the one-line-error convention (tools exit non-zero with a reason, no traceback)."""

from __future__ import annotations

import os
import random

import yaml

from fish_core.topics import normalize_namespace


class UsageError(Exception):
    """Bad arguments; one line for the user (exit code 2)."""


def parse_set(text: str) -> tuple[str, object]:
    """'node.param=value' (or 'use_sim_time=value') -> (key, value), the value read as YAML, the way
    `ros2 run ... -p name:=value` reads it (so `[1, 2]` is a list and `3` an integer)."""
    if '=' not in text:
        raise UsageError(f'--set {text!r}: expected NODE.PARAM=VALUE')
    key, raw = text.split('=', 1)
    key = key.strip()
    if not key:
        raise UsageError(f'--set {text!r}: expected NODE.PARAM=VALUE')
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError:
        value = raw
    return key, value


def parse_sets(items) -> dict[str, dict[str, object]]:
    """['node.param=value', ...] -> {node: {param: value}}; every key must name a node."""
    out: dict[str, dict[str, object]] = {}
    for item in items:
        key, value = parse_set(item)
        node, _, param = key.partition('.')
        if not node or not param:
            raise UsageError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        out.setdefault(node, {})[param] = value
    return out


def choose_domain(spec: str, environ=os.environ) -> int:
    """The ROS domain of a run (sets ROS_DOMAIN_ID, and localhost discovery for a private one, in
    ``environ``): 'auto' = $ROS_DOMAIN_ID if set, else a random private id in 101..199."""
    if spec == 'auto':
        if environ.get('ROS_DOMAIN_ID'):
            return int(environ['ROS_DOMAIN_ID'])
        dom = random.SystemRandom().randrange(101, 200)
        environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    else:
        try:
            dom = int(spec)
        except ValueError:
            raise UsageError(f'--domain-id {spec!r}: expected auto or an integer 0..232') from None
        if not 0 <= dom <= 232:
            raise UsageError(f'--domain-id {dom}: expected 0..232')
    environ['ROS_DOMAIN_ID'] = str(dom)
    return dom


def check_namespace(text: str | None) -> str:
    """--namespace value -> '' or '/name' (UsageError on a name ROS would refuse)."""
    try:
        return normalize_namespace(text)
    except ValueError as err:
        raise UsageError(f'--namespace: {err}') from None


def namespace_ros_args(namespace: str) -> list[str]:
    """ROS arguments that move a node into ``namespace`` and onto that namespace's clock."""
    if not namespace:
        return []
    return ['-r', f'__ns:={namespace}', '-r', f'/clock:={namespace}/clock']
