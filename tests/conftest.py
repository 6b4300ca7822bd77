"""Test-suite wiring: every test run gets its own isolated ROS graph.

At import time (before any rclpy.init in this process or any node started by a test) we pick a
ROS_DOMAIN_ID for this run and restrict discovery to localhost, so parallel runs, pytest-xdist workers
and other machines on the network never see each other's topics. Child processes inherit both. The
project's Fast DDS profile is put in force as in every fishrig process (fish_node.dds: sockets on the
loopback interface only), and the stale shared-memory files of killed processes are removed
(fishrig_tools.dds_cleanup: only groups no live process uses).
"""

import os
import random
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _pick_domain_id():
    # xdist workers get distinct ids from one base chosen per run; plain runs pick at random.
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    index = int(worker[2:]) if worker.startswith('gw') and worker[2:].isdigit() else 0
    base = int(os.environ.setdefault('FISHRIG_TEST_DOMAIN_BASE', str(random.SystemRandom().randrange(1, 90))))
    return 1 + (base + index) % 100   # 1..100: valid Fast DDS domain ids with room for ports


os.environ['ROS_DOMAIN_ID'] = str(_pick_domain_id())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
os.environ.setdefault('PYTHONUNBUFFERED', '1')
os.environ.setdefault('SDL_VIDEODRIVER', 'dummy')
os.environ.setdefault('MPLBACKEND', 'Agg')
# every process a test starts inherits this: one left running after its test is found by it
SESSION_ENV = 'FISHRIG_TEST_SESSION'
os.environ.setdefault(SESSION_ENV, f'{os.getpid()}-{random.SystemRandom().randrange(1 << 30)}')

from fish_node.dds import apply_policy  # noqa: E402 - after the environment above
from fishrig_tools.dds_cleanup import clean_quietly  # noqa: E402

apply_policy()
clean_quietly()


# A test that starts ROS processes or talks DDS is a `graph` test (`scripts/test -m "not graph"` is the
# quick loop). Tests using the fixtures below are marked automatically; any other test that starts one
# of these executables without the marker fails, so the marker cannot silently go stale.
GRAPH_FIXTURES = {'processes', 'rclpy_node'}
ROS_EXECUTABLES = {'ros2', 'graph', 'protocol', 'record', 'play', 'soak'}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if GRAPH_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.graph)


@pytest.fixture(autouse=True)
def _graph_marker_is_honest(request, monkeypatch):
    if request.node.get_closest_marker('graph') is not None:
        return
    real_init = subprocess.Popen.__init__

    def guarded(self, args, *a, **kw):
        argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
        name = os.path.basename(str(argv[0])) if argv else ''
        if name in ROS_EXECUTABLES:
            raise AssertionError(f'{request.node.nodeid} starts {name} (ROS processes): mark it '
                                 '@pytest.mark.graph')
        real_init(self, args, *a, **kw)
    monkeypatch.setattr(subprocess.Popen, '__init__', guarded)


def _orphans():
    """Processes of this test session whose parent is not (the parent died: a tools/graph killed
    with its nodes still running, a node left behind by a test)."""
    marker = f'{SESSION_ENV}={os.environ[SESSION_ENV]}'.encode()

    def ours(pid):
        try:
            with open(f'/proc/{pid}/environ', 'rb') as fh:
                return marker in fh.read().split(b'\0')
        except OSError:
            return False

    # this process and the one that made the marker (the xdist controller of a worker) set it in
    # os.environ: their children are ours whatever their own /proc environ says
    own = {os.getpid(), int(os.environ[SESSION_ENV].split('-')[0])}
    out = []
    for name in os.listdir('/proc'):
        if name.isdigit() and int(name) not in own and ours(name):
            try:
                fields = Path(f'/proc/{name}/stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            # /proc/PID/environ is a process's environment at exec: this process (which set the
            # marker itself) is told by its pid
            parent = fields[1]
            if fields[0] != 'Z' and int(parent) not in own and not ours(parent) and _python(name):
                out.append(int(name))
    return out


def _python(pid):
    # the project's processes (nodes, tools); not helpers that daemonize by design (Chromium's
    # crash handler of a module-scoped browser)
    try:
        return b'python' in Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')[0]
    except OSError:
        return False


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test(request):
    """After a graph test: processes it left orphaned get 3 s to stop by themselves (a node whose
    tools/graph is gone stops: fish_node.stop.watch_parent), then are killed and named in a warning,
    so they cannot load the machine under the tests that follow."""
    yield
    if request.node.get_closest_marker('graph') is None:
        return
    import signal
    import time
    import warnings
    left = _orphans()
    deadline = time.monotonic() + 3.0
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _orphans()
    for pid in left:
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()[:160]
            os.kill(pid, signal.SIGKILL)
        except OSError:
            continue
        warnings.warn(f'{request.node.nodeid} left process {pid} running: {cmd}', stacklevel=1)


@pytest.fixture(scope='session')
def ros_domain_id():
    """The ROS_DOMAIN_ID this test run is isolated in."""
    return int(os.environ['ROS_DOMAIN_ID'])


@pytest.fixture
def rclpy_node(request):
    """An rclpy node in the test process (context initialised and shut down around the test)."""
    import re

    import rclpy

    rclpy.init()
    node = rclpy.create_node('test_' + re.sub(r'\W', '_', request.node.name)[:40])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def processes():
    """Start project executables as separate processes; all are stopped (SIGINT, then kill) after the test."""
    from helpers.graph import ProcessGroup

    group = ProcessGroup()
    try:
        yield group
    finally:
        group.stop_all()
