"""Debian packages a test needs (a browser, a virtual screen, a camera emulator), installed on demand.

A test that needs a real external part calls :func:`ensure_debian` from a fixture. When the part is
already there nothing happens; otherwise the packages are installed with apt-get (CI runs as root;
elsewhere ``sudo -n`` is tried). When they cannot be installed the test FAILS with the reason: it
never skips, because a skipped browser or camera test would stand in for a real one.

One install at a time across pytest-xdist workers and parallel runs (a file lock), and ``apt-get
update`` only when an install failed (the package lists do not know a package yet, or the network
failed for a moment: four more tries within about 2.5 minutes).

``python tests/helpers/sysdeps.py`` (scripts/test runs it first) installs every package of :data:`SUITE`
at once, before the tests start: a network that fails later in the run then costs no test.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence

LOCK_PATH = '/tmp/fishrig-apt.lock'
RETRY_PAUSES = (0.0, 15.0, 45.0, 90.0)   # s before each further try


class SystemDependencyError(RuntimeError):
    """A Debian package a test needs is missing and could not be installed."""


def _apt_prefix() -> list[str]:
    if os.geteuid() == 0:
        return []
    if shutil.which('sudo') and subprocess.run(['sudo', '-n', 'true'], capture_output=True).returncode == 0:
        return ['sudo', '-n']
    raise SystemDependencyError('not root and no password-less sudo: install the packages by hand')


def _apt(args: Sequence[str], prefix: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, 'DEBIAN_FRONTEND': 'noninteractive'}
    return subprocess.run([*prefix, 'apt-get', *args], capture_output=True, text=True, env=env, timeout=1800)


def ensure_debian(packages: Sequence[str], present: Callable[[], bool]) -> None:
    """Make ``present()`` true by installing ``packages`` with apt-get if it is not already.

    ``present`` checks the need itself (e.g. ``lambda: shutil.which('chromium') is not None``), so a
    machine that has the part some other way (another distribution, a manual install) is left alone.
    Raises SystemDependencyError naming the packages and apt's last lines when it cannot be done."""
    if present():
        return
    if not shutil.which('apt-get'):
        raise SystemDependencyError(f'{", ".join(packages)} missing and this machine has no apt-get')
    with open(LOCK_PATH, 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if present():                      # another worker installed it while we waited
            return
        prefix = _apt_prefix()
        # apt retries each download itself; a failed install is tried again after refreshing the
        # package lists (stale lists), and after a pause (a mirror or DNS that failed for a moment:
        # CI twice lost every aravis test to "Temporary failure resolving 'deb.debian.org'")
        args = ['-o', 'Acquire::Retries=3', 'install', '-y', '--no-install-recommends', *packages]
        result = _apt(args, prefix)
        for pause in RETRY_PAUSES:
            if result.returncode == 0:
                break
            time.sleep(pause)
            _apt(['-o', 'Acquire::Retries=3', 'update'], prefix)
            result = _apt(args, prefix)
        if result.returncode != 0 or not present():
            tail = '\n'.join((result.stdout + result.stderr).strip().splitlines()[-8:])
            raise SystemDependencyError(f'could not install {", ".join(packages)} with apt-get '
                                        f'(exit {result.returncode}):\n{tail}')


def _which(name: str) -> Callable[[], bool]:
    return lambda: shutil.which(name) is not None


#: what the suite's tests need from Debian: packages and the check that they are there
SUITE = {
    'chromium': (['chromium'], _which('chromium')),                      # tests/console (browser)
    'aravis-tools': (['aravis-tools'], _which('arv-fake-gv-camera-0.8')),  # tests/vision (GigE camera)
    'iproute2': (['iproute2'], _which('ip')),                            # tests/robustness (veth)
    'xvfb': (['xvfb'], _which('Xvfb')),                                  # tests/console (display window)
}


def ensure(name: str) -> None:
    """ensure_debian for one entry of :data:`SUITE`."""
    packages, present = SUITE[name]
    ensure_debian(packages, present)


def main() -> int:
    """Install what the suite needs now; a failure is reported (the tests that need it will fail)."""
    missing = [name for name, (_, present) in SUITE.items() if not present()]
    for name in missing:
        try:
            ensure(name)
            print(f'sysdeps: installed {name}')
        except SystemDependencyError as err:
            print(f'sysdeps: {err}\nsysdeps: the tests that need {name} will fail', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
