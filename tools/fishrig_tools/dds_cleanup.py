"""Remove the Fast DDS shared-memory files that killed processes left behind, and nothing else.

A participant that exits normally removes its shared-memory files; one killed with SIGKILL (a test
tearing a graph down, tools/graph killing a straggler, a crash) leaves them in ``/dev/shm``:

- ``fastrtps_<16 hex>``: its data segment, with ``fastrtps_<16 hex>_el``, a lock file the owner holds
  (flock) while it lives;
- ``fastrtps_port<N>``: a port (a listener queue; N follows from the domain and the participant
  index), with ``_el`` / ``_sl`` lock files held by its live listeners, and
  ``sem.fastrtps_port<N>_mutex``, the port's named mutex (a POSIX semaphore).

They cost more than space: a port mutex left locked by a process killed while it held it makes
Fast DDS 2.14 wait 2 s for it whenever that port is opened or removed, at start-up and again while a
node stops after Ctrl-C; a dead listener still registered in a port makes each opener's health
check wait 1 s. Ports are reused by the next participant of the same domain and index.

A file group (a segment and its lock; a port, its locks and its mutex) is removed only when all of
these hold: no live process has any of its files mapped (``/proc/*/maps``) or open (``/proc/*/fd``),
none of its lock files can be found locked (a non-blocking flock probe, held while removing, as
``fastdds shm clean`` does; Fast DDS re-checks a lock file after taking it and recreates it if it
vanished), each file is older than ``min_age`` seconds (nothing being created right now), and the
files belong to this user (root: any). Processes whose ``/proc`` entries cannot be read are other
users' and cannot have this user's files open for writing. Segment names are random, so a dead one
is never reused; a port is reused only by a participant of the same domain and index, so the one
remaining race (a participant of that domain starting between the scan and the unlink) needs the
graph being cleaned for to be starting already, which the callers (tools/graph before it starts a
graph, the test suite at its start) rule out.

``fastdds shm clean`` (in the Fast DDS wheel's CLI) decides on the lock files alone: it removes a
port whose listener just closed while writers still use it, and a segment between its creation and
its lock; this module is the careful equivalent.

    python -m fishrig_tools.dds_cleanup [--dry-run] [--min-age S]
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .cli import UsageError, run_tool

SHM_DIR = Path('/dev/shm')
MIN_AGE = 5.0
_SEGMENT = re.compile(r'^fastrtps_([0-9a-f]{16})(_el|_sl)?$')
_PORT = re.compile(r'^fastrtps_port(\d{1,5})(_el|_sl)?$')
_PORT_MUTEX = re.compile(r'^sem\.fastrtps_port(\d{1,5})_mutex$')


@dataclass
class CleanupReport:
    removed: list[str] = field(default_factory=list)     # file names
    kept_in_use: int = 0                                # groups some live process uses
    kept_young: int = 0                                 # groups younger than min_age
    kept_foreign: int = 0                               # groups of another user
    errors: list[str] = field(default_factory=list)

    @property
    def groups_removed(self) -> int:
        return len({_group_key(n) for n in self.removed})

    def summary(self) -> str:
        text = (f'{self.groups_removed} stale Fast DDS shared-memory group(s) removed '
                f'({len(self.removed)} files); kept {self.kept_in_use} in use, {self.kept_young} '
                f'younger than the minimum age, {self.kept_foreign} of other users')
        return text + (f'; {len(self.errors)} error(s): {"; ".join(self.errors[:3])}' if self.errors else '')


def _group_key(name: str) -> str | None:
    m = _SEGMENT.match(name)
    if m:
        return f'segment {m.group(1)}'
    m = _PORT.match(name) or _PORT_MUTEX.match(name)
    if m:
        return f'port {m.group(1)}'
    return None


def groups(shm_dir: Path = SHM_DIR) -> dict[str, list[str]]:
    """Fast DDS file groups in ``shm_dir``: key ('segment <hex>' / 'port <N>') -> file names."""
    out: dict[str, list[str]] = {}
    try:
        names = os.listdir(shm_dir)
    except FileNotFoundError:
        return out
    for name in names:
        key = _group_key(name)
        if key is not None:
            out.setdefault(key, []).append(name)
    return out


def files_in_use(shm_dir: Path = SHM_DIR) -> set[str]:
    """Names of files in ``shm_dir`` that a live process has mapped or open (all readable processes)."""
    prefix = str(shm_dir).rstrip('/') + '/'
    used: set[str] = set()
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/maps') as fh:
                for line in fh:
                    i = line.find(prefix)
                    if i >= 0:
                        used.add(line[i + len(prefix):].rstrip('\n').removesuffix(' (deleted)'))
        except OSError:
            pass
        try:
            fds = os.listdir(f'/proc/{pid}/fd')
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f'/proc/{pid}/fd/{fd}')
            except OSError:
                continue
            if target.startswith(prefix):
                used.add(target[len(prefix):])
    return used


def _probe_lock(path: Path):
    """Take a non-blocking exclusive flock on a lock file -> open fd (held) or None if locked/gone."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def clean(shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE, dry_run: bool = False,
          now: float | None = None) -> CleanupReport:
    """Remove the stale Fast DDS file groups of ``shm_dir`` (see the module docstring)."""
    shm_dir = Path(shm_dir)
    report = CleanupReport()
    now = time.time() if now is None else now
    uid = os.geteuid()
    all_groups = groups(shm_dir)
    if not all_groups:
        return report
    used = files_in_use(shm_dir)
    for key, names in sorted(all_groups.items()):
        if any(n in used for n in names):
            report.kept_in_use += 1
            continue
        stats = {}
        for n in names:
            try:
                stats[n] = os.lstat(shm_dir / n)
            except FileNotFoundError:
                continue
        if not stats:
            continue
        if uid != 0 and any(st.st_uid != uid for st in stats.values()):
            report.kept_foreign += 1
            continue
        if any(now - max(st.st_mtime, st.st_ctime) < min_age for st in stats.values()):
            report.kept_young += 1
            continue
        held = []
        locked = False
        for n in stats:
            if n.endswith(('_el', '_sl')):
                fd = _probe_lock(shm_dir / n)
                if fd is None:
                    locked = True
                    break
                held.append(fd)
        try:
            if locked:
                report.kept_in_use += 1
                continue
            if dry_run:
                report.removed.extend(sorted(stats))
                continue
            # data first, lock files last (while their probe lock is still held)
            for n in sorted(stats, key=lambda n: n.endswith(('_el', '_sl'))):
                try:
                    os.unlink(shm_dir / n)
                    report.removed.append(n)
                except OSError as err:
                    if err.errno != errno.ENOENT:
                        report.errors.append(f'{n}: {err.strerror}')
        finally:
            for fd in held:
                os.close(fd)
    return report


def clean_quietly(log=None, **kwargs) -> CleanupReport | None:
    """:func:`clean` for callers that must not fail because of it (tools/graph, the test set-up):
    errors become a log line; a line is logged when something was removed."""
    try:
        report = clean(**kwargs)
    except Exception as err:   # a clean-up problem must not stop a run
        if log is not None:
            log(f'[dds] shared-memory clean-up skipped: {err}')
        return None
    if log is not None and (report.removed or report.errors):
        log('[dds] ' + report.summary())
    return report


def build_parser():
    parser = argparse.ArgumentParser(prog='python -m fishrig_tools.dds_cleanup',
                                     description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--dir', default=str(SHM_DIR), help='shared-memory folder (default /dev/shm)')
    parser.add_argument('--min-age', type=float, default=MIN_AGE,
                        help=f'only files older than this many seconds (default {MIN_AGE:g})')
    parser.add_argument('--dry-run', action='store_true', help='list what would be removed, remove nothing')
    parser.add_argument('-v', '--verbose', action='store_true', help='name every file removed')
    return parser


def body(args):
    if args.min_age < 0:
        raise UsageError('--min-age must be >= 0')
    report = clean(Path(args.dir), args.min_age, args.dry_run)
    if args.verbose or args.dry_run:
        for n in report.removed:
            print(('would remove ' if args.dry_run else 'removed ') + n)
    print(('(dry run) ' if args.dry_run else '') + report.summary())
    return 1 if report.errors else 0     # the summary names the files it could not remove


def main(argv=None) -> int:
    return run_tool('dds_cleanup', build_parser(), body, argv)


if __name__ == '__main__':
    sys.exit(main())
