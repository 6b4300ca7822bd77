"""What every fishrig command line shares: the harness that runs a tool (its errors -> one line and an
exit code), `--set NODE.PARAM=VALUE` overrides, the run's ROS domain and namespace.

A tool is a parser and a body; the harness maps what the body raises to the exit code, in one place::

    from .cli import RunFailure, UsageError, run_tool

    def body(args) -> int | None:           # None = 0
        if args.hours <= 0:
            raise UsageError('--hours must be > 0')             # 'soak: error: --hours must be > 0', exit 2
        if not campaign_ok(args):
            raise RunFailure('3 steps unaccounted for')         # 'soak: 3 steps unaccounted for', exit 1
        return 0

    def main(argv=None) -> int:
        return run_tool('soak', build_parser(), body, argv)     # Ctrl-C: 'soak: interrupted', exit 130
"""

from __future__ import annotations

import argparse
import os
import random
import sys

import yaml

from fish_core.topics import normalize_namespace
from fish_node.dds import DdsConfigError

USAGE = 2          # bad arguments or input (a parameter, a file): nothing was run
FAILURE = 1        # the run failed (a process died, a write failed, a criterion did not hold)
INTERRUPTED = 130  # Ctrl-C (SIGINT) escaped the body


class UsageError(Exception):
    """Bad arguments or input; one line for the user naming the option or file (exit code 2)."""


class RunFailure(Exception):
    """The run failed; one line for the user saying what (exit code 1)."""


def run_tool(name, parser, body, argv=None, *, interrupted='interrupted', dds_policy=False) -> int:
    """Parse ``argv`` (default: sys.argv[1:]) with ``parser``, run ``body(args)`` and return the exit
    code: the body's (None = 0), 2 with ``NAME: error: message`` for a UsageError (or a bad Fast DDS
    configuration; argparse's own errors exit 2 with its usage line), 1 with ``NAME: message`` for a
    RunFailure, 130 with ``NAME: <interrupted>`` for a Ctrl-C the body did not handle itself.
    ``dds_policy``: put the Fast DDS policy in force first (fish_node.dds: loopback unless opted in),
    for tools that join the ROS graph themselves."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # argparse's own errors exit 2 with its usage line; ``parser`` may also be a function argv -> args
    args = (parser.parse_args if hasattr(parser, 'parse_args') else parser)(argv)
    args._argv = argv
    try:
        if dds_policy:
            from fish_node.dds import apply_policy
            apply_policy()
        code = body(args)
    except (UsageError, DdsConfigError) as err:
        return _say(name, f'error: {err}', USAGE)       # as argparse says its own usage errors
    except RunFailure as err:
        return _say(name, err, FAILURE)
    except (KeyboardInterrupt, _external_shutdown()):
        return _say(name, interrupted, INTERRUPTED)
    return 0 if code is None else int(code)


def _say(name, message, code):
    print(f'{name}: {message}', file=sys.stderr, flush=True)
    return code


def _external_shutdown():
    """rclpy's ExternalShutdownException (a spin ended by a signal) if the tool has imported rclpy
    (only then can it be raised; not importing it here keeps rclpy out of tools that never use it),
    else KeyboardInterrupt."""
    executors = sys.modules.get('rclpy.executors')
    return getattr(executors, 'ExternalShutdownException', KeyboardInterrupt)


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


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage error is one line, ``TOOL: MESSAGE (see --help)``, exit 2, without
    the usage dump (TOOL: the last part of ``prog``)."""

    def error(self, message):
        print(f'{self.prog.rsplit("/", 1)[-1]}: {message} (see --help)', file=sys.stderr)
        raise SystemExit(2)
