"""Helpers for the machine-vision camera tests: a loopback-only network namespace, Aravis's GigE Vision
camera simulator (arv-fake-gv-camera-0.8, Debian aravis-tools, installed when missing), pylon's camera
emulation (PYLON_CAMEMU) and a subscriber that records what the camera node publishes.

The emulators and every node of a test run inside the namespace (``netns`` fixture, first in the
test's arguments, before ``rclpy_node``), so camera discovery broadcasts never leave the machine."""

import errno
import os
import shutil
import signal
import socket
import time

import pytest
from graph_helpers import call_service, spin_until
from netns import interfaces, loopback_netns
from sysdeps import ensure_debian

FAKE_CAMERA = 'arv-fake-gv-camera-0.8'
PYLON_ENV = {'PYLON_CAMEMU': '1'}


def require_aravis():
    try:
        import gi
        gi.require_version('Aravis', '0.8')
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as err:
        pytest.fail(f'the Aravis bindings are missing ({err}): run scripts/setup --cameras')


def require_pypylon():
    try:
        import pypylon.pylon  # noqa: F401
    except ImportError as err:
        pytest.fail(f'pypylon is missing ({err}): run scripts/setup --cameras')


@pytest.fixture
def netns():
    with loopback_netns():
        assert interfaces() == ['lo']
        yield


def gvcp_port_bound():
    """Whether a GigE Vision control port (UDP 3956 on 127.0.0.1) is taken: the fake camera is up."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(('127.0.0.1', 3956))
        except OSError as err:
            return err.errno == errno.EADDRINUSE
    return False


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f'{what} within {timeout} s')


class FakeCamera:
    """arv-fake-gv-camera-0.8 on 127.0.0.1, started, killed (a camera that vanishes) and restarted."""

    def __init__(self, processes):
        self.processes = processes
        self.proc = None

    def start(self, serial='FISH01', loss_per_thousand=0):
        assert self.proc is None or self.proc.proc.poll() is not None
        cmd = [FAKE_CAMERA, '-i', '127.0.0.1', '-s', serial]
        if loss_per_thousand:
            cmd += ['-r', str(loss_per_thousand)]
        self.proc = self.processes.start(cmd, name=f'fake camera {serial}')
        wait_for(gvcp_port_bound, 15, 'the fake camera did not bind 127.0.0.1:3956')
        return self

    def kill(self):
        """SIGKILL: the camera is gone at once, as when its cable is pulled."""
        self.proc.stop(signal.SIGKILL)
        wait_for(lambda: not gvcp_port_bound(), 15, 'the killed fake camera still holds its port')


@pytest.fixture
def fake_camera(netns, processes):
    ensure_debian(['aravis-tools'], lambda: shutil.which(FAKE_CAMERA) is not None)
    require_aravis()
    return FakeCamera(processes)


@pytest.fixture
def pylon_emulation(netns, monkeypatch):
    require_pypylon()
    monkeypatch.setitem(os.environ, 'PYLON_CAMEMU', '1')


class Frames:
    """Everything published on camera/image_raw: (header stamp ns, receive ns, width, height, encoding)."""

    def __init__(self, node, topic='/camera/image_raw'):
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Image

        self.node = node
        self.got = []
        self.last = None
        node.create_subscription(Image, topic, self._on, qos_profile_sensor_data)

    def _on(self, msg):
        self.got.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, time.time_ns(),
                         msg.width, msg.height, msg.encoding))
        self.last = msg

    def wait(self, n, timeout, proc=None):
        ok = spin_until(self.node, lambda: len(self.got) >= n, timeout=timeout)
        assert ok, f'{len(self.got)} of {n} frames within {timeout} s' + (f':\n{proc.output[-4000:]}' if proc else '')

    def collect(self, seconds):
        """Frames received during the next ``seconds`` (spinning)."""
        start = len(self.got)
        spin_until(self.node, lambda: False, timeout=seconds)
        return self.got[start:]


class Diagnostics:
    """The camera node's /diagnostics status values, as {key: value} dicts."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray

        self.node = node
        self.got = []
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 10)

    def _on(self, msg):
        for st in msg.status:
            if st.name.endswith(': camera'):
                self.got.append({kv.key: kv.value for kv in st.values})

    def wait_for(self, predicate, timeout):
        assert spin_until(self.node, lambda: any(predicate(v) for v in self.got), timeout=timeout), \
            f'no such diagnostics within {timeout} s; last: {self.got[-1:]}'
        return next(v for v in self.got if predicate(v))


def set_parameters(node, target, **values):
    """SetParameters on node ``target`` -> [SetParametersResult, ...] (fails the test on no answer)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = node.create_client(SetParameters, f'/{target}/set_parameters')
    assert spin_until(node, lambda: client.service_is_ready(), timeout=20), 'no set_parameters service'
    req = SetParameters.Request(parameters=[
        Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v)))
        for k, v in values.items()])
    answer = call_service(node, client, req, timeout=20)
    assert answer is not None, 'set_parameters did not answer'
    return answer.results


def check_stamps(frames, bound_s=1.0):
    """Header stamps strictly increase, never lie after their frame was received here and never more
    than ``bound_s`` before (stamps and receive times are both on the wall clock: no use_sim_time)."""
    stamps = [f[0] for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), 'stamps not strictly increasing'
    lags = [(recv - stamp) / 1e9 for stamp, recv, *_ in frames]
    assert min(lags) >= 0.0, f'a stamp lies after its frame was received ({min(lags):.4f} s)'
    assert max(lags) < bound_s, f'a stamp lies {max(lags):.3f} s before its frame was received'
    return lags


def median_interval(frames):
    import numpy as np
    return float(np.median(np.diff([f[0] for f in frames]))) / 1e9
