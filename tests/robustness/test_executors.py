"""fish_node.run on either executor (``FISHRIG_EXECUTOR=single|events``, issue 20): a probe node with
a timer on the simulated clock, subscriptions (message; message and info) and a service works the
same on both; SIGINT and
SIGTERM end it within 2 s with exit code 0 and no traceback; a callback that raises ends it with that
error (one traceback, exit code 1) within seconds, not a spin that ignores signals (rclpy 7.1's
events executor without a deadline); a bad value of the variable is one line and exit code 2."""

from __future__ import annotations

import os
import re
import signal
import sys
import time

import pytest
from helpers.graph import call_service, wait_for

from fish_node.executor import EXECUTOR_ENV, EXECUTORS

pytestmark = pytest.mark.graph

LIMIT = 2.0         # s from a stop signal to the exit

PROBE = r'''
import fish_node.early
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger
from fish_node import run


class Probe(Node):
    def __init__(self):
        super().__init__('exec_probe', parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.create_timer(0.1, self.tick)
        self.create_subscription(String, 'exec_probe/in', self.heard, 10)
        self.create_subscription(String, 'exec_probe/in', self.heard_with_info, 10)
        self.create_service(Trigger, 'exec_probe/ask', self.ask)
        print('probe ready', flush=True)

    def tick(self):
        print(f'tick {self.get_clock().now().nanoseconds / 1e9:.2f}', flush=True)

    def heard(self, msg):
        print(f'heard {msg.data}', flush=True)
        if msg.data == 'raise':
            raise ValueError('the probe was asked to fail')

    def heard_with_info(self, msg, info):
        print(f'heard {msg.data} sent at {info["source_timestamp"]}', flush=True)

    def ask(self, request, response):
        response.success, response.message = True, 'answered'
        return response


run(Probe, 'exec_probe')
'''


@pytest.fixture(params=EXECUTORS)
def probe(request, processes):
    return processes.start([sys.executable, '-c', PROBE], env={EXECUTOR_ENV: request.param},
                           name=f'probe on {request.param}')


def _ticks(p):
    return [float(x) for x in re.findall(r'^tick (\S+)$', p.output, re.M)]


def _publish_clock(publisher, seconds):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    ns = int(seconds * 1e9)
    publisher.publish(Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)))


def _stop(p, sig):
    t0 = time.monotonic()
    p.send_signal(sig)
    p.proc.wait(3 * LIMIT)
    return time.monotonic() - t0


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_timers_on_sim_time_subscriptions_services_and_the_stop(probe, rclpy_node, sig):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    probe.wait_for_output('probe ready')
    clock = rclpy_node.create_publisher(Clock, '/clock', 10)
    said = rclpy_node.create_publisher(String, 'exec_probe/in', 10)
    # the timer fires on the simulated clock only: 0.1 s steps of it, whatever the wall time
    t = 0.0
    deadline = time.monotonic() + 20
    while len(_ticks(probe)) < 5 and time.monotonic() < deadline:
        t += 0.05
        _publish_clock(clock, t)
        said.publish(String(data='hello'))
        time.sleep(0.02)
    ticks = _ticks(probe)
    assert len(ticks) >= 5 and ticks == sorted(ticks), probe.output
    assert 0.1 <= ticks[0] and ticks[-1] <= t + 1e-9, f'not the simulated clock ({t:.2f} s):\n{probe.output}'
    assert 'heard hello' in probe.output, probe.output
    assert re.search(r'^heard hello sent at \d+$', probe.output, re.M), probe.output   # (message, info)
    answer = call_service(rclpy_node, rclpy_node.create_client(Trigger, 'exec_probe/ask'), Trigger.Request())
    assert answer is not None and answer.message == 'answered', probe.output
    dt = _stop(probe, sig)
    assert dt <= LIMIT and probe.proc.returncode == 0, \
        f'{dt:.2f} s, exit {probe.proc.returncode}:\n{probe.output}'
    assert 'Traceback' not in probe.output, probe.output


def test_a_raising_callback_ends_the_node_with_its_error(probe, rclpy_node):
    from std_msgs.msg import String
    probe.wait_for_output('probe ready')
    said = rclpy_node.create_publisher(String, 'exec_probe/in', 10)
    t0 = time.monotonic()
    while probe.proc.poll() is None and time.monotonic() - t0 < 15:
        said.publish(String(data='raise'))
        time.sleep(0.1)
    out = probe.output
    assert probe.proc.poll() is not None, f'still running 15 s after its callback raised:\n{out}'
    assert probe.proc.returncode == 1, out
    assert out.count('Traceback') == 1 and 'ValueError: the probe was asked to fail' in out, out
    assert 'FATAL' not in out, out          # the events executor's own report of the exception


def test_a_bad_value_is_one_line_and_exit_code_2(processes):
    p = processes.start([sys.executable, '-c', PROBE], env={EXECUTOR_ENV: 'threads'})
    wait_for(lambda: p.proc.poll() is not None, 20, 'the probe exits')
    lines = [line for line in p.output.splitlines() if line.strip()]
    assert p.proc.returncode == 2, p.output
    assert len(lines) == 1 and EXECUTOR_ENV in lines[0] and "'threads'" in lines[0], p.output
    assert 'probe ready' not in p.output


def test_unset_or_empty_is_the_default():
    from fish_node.executor import DEFAULT_EXECUTOR, chosen_executor
    assert chosen_executor({}) == DEFAULT_EXECUTOR == chosen_executor({EXECUTOR_ENV: ' '})
    assert DEFAULT_EXECUTOR in EXECUTORS
    assert os.environ.get(EXECUTOR_ENV, DEFAULT_EXECUTOR) in EXECUTORS
