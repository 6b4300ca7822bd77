"""A test hook: a process SIGKILLs itself at a named point of the strict-lockstep handshake.

``FISHRIG_KILL_AT="fish_sim:published:12,q_agent:saving:30"`` makes the process named ``fish_sim``
kill itself right after it published boundary 12 s, and ``q_agent`` right before it saves its state
for boundary 30 s; each point fires once (a marker file in ``FISHRIG_KILL_MARKS``, a folder, is
created before the kill, so the respawned process passes the same point unharmed). Without
``FISHRIG_KILL_AT`` (every real run) :func:`kill_point` returns at once. Used by
``tests/closed_loop/test_lockstep_kills.py``; the points each participant has are listed in fish_sim's
README ("Strict lockstep", the handshake's states). No rclpy here.
"""

from __future__ import annotations

import os
import signal

ENV = 'FISHRIG_KILL_AT'
MARKS_ENV = 'FISHRIG_KILL_MARKS'


def _parse(text: str) -> dict[tuple[str, str], set[float]]:
    points: dict[tuple[str, str], set[float]] = {}
    for item in filter(None, (part.strip() for part in text.split(','))):
        who, point, stamp = item.split(':')
        points.setdefault((who, point), set()).add(round(float(stamp), 6))
    return points


_POINTS = _parse(os.environ.get(ENV, ''))


def kill_point(who: str, point: str, stamp: float) -> None:
    """``who`` is at ``point`` of the handshake for the boundary stamped ``stamp`` (sim s): SIGKILL
    this process if a test asked for it and it has not been done yet."""
    if not _POINTS:
        return
    stamp = round(stamp, 6)
    if stamp not in _POINTS.get((who, point), ()):
        return
    marks = os.environ.get(MARKS_ENV) or '/tmp'
    try:
        fd = os.open(os.path.join(marks, f'{who}.{point}.{stamp:g}'), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return                              # done once already: the respawned process goes on
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)
