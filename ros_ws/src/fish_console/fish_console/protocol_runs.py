"""Protocol runs started from the console (no rclpy): the protocol files offered, the checks of a start
request, the one child process (`tools/protocol --attach`: it drives the graph the console belongs to,
never a second one), stopping it cleanly, and the run's report served read-only.

The child runs in its own session, so a closed browser tab (or a page reload) does not touch it; the
Stop button sends SIGINT (tools/protocol stops its phases, closes the bags and exits 130). Paths never
come from a request: the run folder name is checked against RUN_NAME and goes under ``runs_root``; the
protocol is one of the files listed in ``protocol_dir``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

from .recording import interrupt

RUN_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$')
LABEL_MAX = 200
REPORT_FILES = {'report.md': 'text/plain; charset=utf-8', 'results.json': 'application/json'}
START_FILE = 'console_run.json'     # who started the run, when, with which protocol file and label


class RunError(ValueError):
    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def protocol_files(protocol_dir: Path) -> list[str]:
    """The protocol files a run may use: *.yaml directly in ``protocol_dir``, by name."""
    try:
        return sorted(p.name for p in Path(protocol_dir).iterdir() if p.suffix == '.yaml' and p.is_file())
    except OSError:
        return []


def check_run_name(name) -> str:
    if not isinstance(name, str) or not RUN_NAME.match(name) or '..' in name:
        raise RunError('out must be a folder name: letters, digits, _ . - (at most 64, no path)')
    return name


def check_request(data: dict, protocol_dir: Path, runs_root: Path) -> tuple[Path, Path, str]:
    """{protocol, out, label} -> (protocol file, run folder, label); RunError naming the field."""
    if not isinstance(data, dict):
        raise RunError('the request must be a JSON object')
    proto = data.get('protocol')
    if proto not in protocol_files(protocol_dir):
        raise RunError(f'protocol must be one of {", ".join(protocol_files(protocol_dir)) or "(none)"}')
    out = Path(runs_root) / check_run_name(data.get('out'))
    label = data.get('label', '')
    if not isinstance(label, str) or len(label) > LABEL_MAX or any(ord(c) < 32 for c in label):
        raise RunError(f'label must be text of at most {LABEL_MAX} characters, one line')
    if out.exists():
        raise RunError(f'{out.name} exists already under {runs_root}: choose another folder name', 409)
    return Path(protocol_dir) / proto, out, label


def command(tool: str, config: str, protocol: Path, out: Path, namespace: str) -> list[str]:
    """The child's command line: the protocol on the running graph (see tools/protocol --attach)."""
    cmd = [tool, '--attach', '--config', config, '--protocol', str(protocol), '--out', str(out),
           '--no-progress']
    return cmd + (['--namespace', namespace] if namespace else [])


class ProtocolRuns:
    """At most one protocol child per console (one tank). ``popen`` and ``clock`` are for tests."""

    def __init__(self, tool: str, config: str, protocol_dir: Path, runs_root: Path,
                 popen=subprocess.Popen, clock=time.time):
        self.tool, self.config = tool, config
        self.protocol_dir, self.runs_root = Path(protocol_dir), Path(runs_root)
        self.popen, self.clock = popen, clock
        self.proc = None
        self.run = None            # {name, out, protocol, label, started, ended, returncode}

    def active(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, data: dict, namespace: str = '', other_run: str | None = None,
              blocked: str | None = None) -> dict:
        """Start a run; RunError 409 while one is active on this tank (``other_run``: what the tank's
        protocol/status says is running, e.g. a tools/protocol started in a terminal) or while the rig
        is not set up (``blocked``: the set-up checklist's reason)."""
        if self.active():
            raise RunError(f'a protocol run is active on this tank ({self.run["name"]}): stop it first', 409)
        if other_run:
            raise RunError(f'a protocol run is active on this tank ({other_run}): stop it first', 409)
        if blocked:
            raise RunError(blocked, 409)
        protocol, out, label = check_request(data, self.protocol_dir, self.runs_root)
        out.mkdir(parents=True)
        record = {'name': out.name, 'out': str(out), 'protocol': protocol.name, 'label': label,
                  'started': self.clock(), 'ended': None, 'returncode': None}
        (out / START_FILE).write_text(json.dumps({**record, 'started_by': 'fish_console'}, indent=1) + '\n')
        cmd = command(self.tool, self.config, protocol, out, namespace)
        log = open(out / 'protocol.log', 'ab')
        try:
            self.proc = self.popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        finally:
            log.close()
        self.run = record
        return self.status()

    def stop(self, timeout: float = 60.0) -> dict:
        """SIGINT to the run (tools/protocol ends its phase, closes the bags, exits 130); SIGKILL of
        its process group only if it has not ended after ``timeout`` s."""
        if not self.active():
            raise RunError('no protocol run is active', 409)
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        return self.status()

    def close(self, timeout: float = 1.0) -> None:
        """The console is stopping (its graph with it): SIGINT to a running run, which closes its bags
        and exits by itself; waited for ``timeout`` s only, so the console's stop stays quick."""
        if self.active():
            interrupt(self.proc, timeout)

    def status(self) -> dict:
        """{active, run: {..., returncode, report}} (report: the served file names that exist)."""
        if self.run is None:
            return {'active': False, 'run': None, 'protocols': protocol_files(self.protocol_dir)}
        code = self.proc.poll() if self.proc is not None else None
        if code is not None and self.run['returncode'] is None:
            self.run.update(returncode=code, ended=self.clock())
        out = Path(self.run['out'])
        report = [n for n in REPORT_FILES if (out / 'analysis' / n).is_file()]
        return {'active': code is None, 'run': {**self.run, 'report': report, 'state': _state(code)},
                'protocols': protocol_files(self.protocol_dir)}

    def report_file(self, name, which) -> tuple[bytes, str]:
        """(bytes, content type) of report.md / results.json of run ``name`` (checked, under runs_root)."""
        if which not in REPORT_FILES:
            raise RunError(f'only {", ".join(REPORT_FILES)} are served', 404)
        path = self.runs_root / check_run_name(name) / 'analysis' / which
        try:
            return path.read_bytes(), REPORT_FILES[which]
        except OSError:
            raise RunError(f'{name} has no {which} (yet)', 404) from None


def other_run(protocol: dict | None, age: float | None, fresh: float = 10.0) -> str | None:
    """What the tank's protocol/status says is running (a run in a phase, reported within ``fresh``
    s), or None."""
    if not protocol or age is None or age > fresh or protocol.get('phase') in (None, 'done', 'finished'):
        return None
    where = protocol.get('run_dir') or 'tools/protocol'
    return f'{where}, phase {protocol.get("phase")}'


def _state(code) -> str:
    return {None: 'running', 0: 'done', 130: 'stopped', -signal.SIGINT: 'stopped'}.get(
        code, f'failed (exit {code})')
