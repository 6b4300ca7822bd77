"""A subscriber process for the machine-vision camera tests: runs next to the nodes inside the test's
loopback-only network namespace and prints one JSON line per message it gets (prefix ``PROBE``).

Fast DDS keeps process-wide state from the network namespace a process first used, so the pytest
process (which ran other graph tests before) cannot join the namespace's graph itself; this process
starts inside it and reports what it sees on stdout.

  camera_probe.py [--set-after N NODE NAME=VALUE ...]   # SetParameters on NODE once N frames came
"""

import argparse
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import ExternalShutdownException
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


def say(kind, **fields):
    print('PROBE ' + json.dumps({'t': kind, **fields}), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--set-after', nargs='+', metavar='ARG', default=None,
                    help='N NODE NAME=VALUE ...: set these double parameters once N frames arrived')
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('camera_probe')
    frames = [0]
    pending = None
    if args.set_after:
        n, target, *assignments = args.set_after
        pending = (int(n), node.create_client(SetParameters, f'/{target}/set_parameters'),
                   [a.split('=', 1) for a in assignments])

    def on_image(msg):
        frames[0] += 1
        say('frame', stamp=msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, recv=time.time_ns(),
            w=msg.width, h=msg.height, enc=msg.encoding, std=float(_std(msg)))

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith(': camera'):
                say('diag', level=int.from_bytes(st.level, 'little') if isinstance(st.level, bytes)
                    else int(st.level), values={kv.key: kv.value for kv in st.values})

    def on_centroid(msg):
        say('centroid', x=msg.point.x, y=msg.point.y, frame_id=msg.header.frame_id)

    node.create_subscription(Image, '/camera/image_raw', on_image, qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    node.create_subscription(PointStamped, '/school/centroid', on_centroid, 10)
    say('ready')
    future = None
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
            if pending and frames[0] >= pending[0] and future is None and pending[1].service_is_ready():
                req = SetParameters.Request(parameters=[
                    Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                           double_value=float(v))) for k, v in pending[2]])
                future = pending[1].call_async(req)
            if future is not None and future.done():
                say('set', results=[{'successful': r.successful, 'reason': r.reason}
                                    for r in future.result().results])
                pending, future = None, None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _std(msg):
    import numpy as np
    return np.frombuffer(bytes(msg.data[: 4096 * 3]), np.uint8).std() if len(msg.data) else 0.0


if __name__ == '__main__':
    sys.exit(main())
