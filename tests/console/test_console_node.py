"""console_node as its own process over real DDS: refusals at start-up, the token kept off /rosout,
tanks under namespaces found on the network and switched (token needed), protocol/status shown, and
a recording started and stopped from the API."""

import json
import socket
import time
import urllib.error
import urllib.request

import pytest
from builtin_interfaces.msg import Time
from helpers.graph import call_service, spin_until
from helpers.ports import free_port
from rcl_interfaces.msg import Log
from rcl_interfaces.srv import GetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from fish_msgs.msg import AgentStep

pytestmark = pytest.mark.graph
TOKEN = 'node-test-token-0123456789'


def http(url, data=None, token=None):
    headers = {'Content-Type': 'application/json'}
    if token:
        headers['X-Fishrig-Token'] = token
    req = urllib.request.Request(
        url,
        data=None if data is None else json.dumps(data).encode(),
        headers=headers,
        method='POST' if data is not None else 'GET',
    )
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b'{}')


@pytest.mark.parametrize(
    'params, expect',
    [
        (dict(host='0.0.0.0'), 'bad parameter token: host 0.0.0.0 is reachable from the network'),
        (dict(host='0.0.0.0', token='short'), 'bad parameter token: 5 characters is too short'),
        (dict(port=0), 'bad parameter port'),
        (dict(preview_fps=0.0), 'bad parameter preview_fps'),
    ],
)
def test_refuses_to_start(processes, params, expect):
    proc = processes.ros2_run('fish_console', 'console_node', params=params)
    assert proc.proc.wait(30) == 2
    assert expect in proc.output and 'Traceback' not in proc.output, proc.output


def test_busy_port_is_refused(processes):
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        proc = processes.ros2_run('fish_console', 'console_node', params={'port': s.getsockname()[1]})
        assert proc.proc.wait(30) == 2
    assert 'bad parameter port' in proc.output and 'Traceback' not in proc.output, proc.output


def step_msg(n, x):
    m = AgentStep(
        step=n,
        mode='train',
        direction=1,
        num_cells=10,
        w_real=int(x * 10),
        w_virtual=3,
        w_target=5,
        x_target=0.55,
        y_target=0.5,
        x_real=x,
        y_real=0.5,
        x_virtual=0.35,
        y_virtual=0.5,
        epsilon=0.5,
    )
    m.header.stamp = Time(sec=n)
    return m


def test_tanks_protocol_status_token_off_rosout_and_recording(processes, rclpy_node, tmp_path):
    node = rclpy_node
    logs = []
    # /rosout keeps its recent lines for late joiners (transient local): the start-up lines are seen
    node.create_subscription(
        Log,
        '/rosout',
        lambda m: logs.append(m.msg),
        QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        ),
    )
    pubs = {ns: node.create_publisher(AgentStep, f'{ns}/agent/step', 10) for ns in ('/tank1', '/tank2')}
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    status = node.create_publisher(String, '/tank1/protocol/status', latched)
    status.publish(
        String(
            data=json.dumps(
                {
                    'phase': 'learned',
                    'mode': 'learned',
                    'index': 1,
                    'phases': 4,
                    'step': 120,
                    'steps': 900,
                    'elapsed_s': 30.0,
                    'eta_s': 700.0,
                    'run_dir': 'runs/x',
                    'config': 'sim',
                }
            )
        )
    )
    port = free_port()
    # started under /tank1 (as tools/graph --namespace tank1 --console does): it watches its own tank
    proc = processes.ros2_run(
        'fish_console',
        'console_node',
        '--ros-args', '-r', '__ns:=/tank1',
        params={'port': port, 'token': TOKEN, 'record_dir': str(tmp_path / 'rec')},
    )
    proc.wait_for_output('console: open', timeout=30)
    # a token given is never printed (whoever gave it has it; tools/graph prints the URL itself), and
    # it does not stay in the parameter, which `ros2 param get` and every bag's run info would show
    assert f'console: open http://127.0.0.1:{port}/ (with #token=' in proc.output
    assert TOKEN not in proc.output
    cli = node.create_client(GetParameters, '/tank1/fish_console/get_parameters')
    assert cli.wait_for_service(timeout_sec=20)
    got = call_service(node, cli, GetParameters.Request(names=['token', 'port']))
    assert got is not None and [v.string_value for v in got.values][0] == ''
    assert got.values[1].integer_value == port
    base = f'http://127.0.0.1:{port}'

    def state():
        return http(base + '/api/state')[1]

    def publish_until(pred, timeout=20):
        deadline = time.monotonic() + timeout
        n = 0
        while time.monotonic() < deadline:
            n += 1
            pubs['/tank1'].publish(step_msg(n, 0.2))
            pubs['/tank2'].publish(step_msg(1000 + n, 0.8))
            spin_until(node, lambda: False, 0.2)
            s = state()
            if pred(s):
                return s
        raise AssertionError(f'state never matched: {json.dumps(s)[:800]}')

    s = publish_until(lambda s: s['step'] and s['tanks'] == ['/tank1', '/tank2'])
    assert (
        s['namespace'] == '/tank1' and s['step']['step'] < 1000 and s['step']['x_real'] == pytest.approx(0.2)
    )
    assert s['protocol']['phase'] == 'learned' and s['protocol']['steps'] == 900
    # switching tanks changes what everyone sees: it needs the token, and only known tanks
    assert http(base + '/api/tank', {'namespace': '/tank2'})[0] == 403
    assert http(base + '/api/tank', {'namespace': '/etc/passwd'}, TOKEN)[0] == 400
    assert http(base + '/api/tank', {'namespace': '/tank2'}, TOKEN)[0] == 200
    s = publish_until(lambda s: s['namespace'] == '/tank2' and s['step'] and s['step']['step'] > 1000)
    assert s['step']['x_real'] == pytest.approx(0.8) and s['protocol'] is None
    # the token went to stdout only: /rosout (recorded in every bag) never carried it
    spin_until(node, lambda: any('console ready' in m for m in logs), 10)
    assert any('console ready' in m for m in logs)
    assert not any(TOKEN in m for m in logs)
    # a recording from the page: a bag folder under record_dir (no path in the request)
    assert http(base + '/api/record', {'action': 'start'})[0] == 403
    code, body = http(base + '/api/record', {'action': 'start', 'label': 'from the test'}, TOKEN)
    assert code == 200 and body['recording']['running'], body
    path = body['recording']['path']
    assert path.startswith(str(tmp_path / 'rec' / 'console-'))
    assert http(base + '/api/record', {'action': 'start'}, TOKEN)[0] == 409  # one at a time
    publish_until(lambda s: s['recording'] and s['recording']['running'], 10)
    # recording for real: its node is up and has subscribed (its log is the state's last lines of it)
    publish_until(lambda s: any(line.startswith('record: subscribed') for line in s['recording']['log']), 30)
    code, body = http(base + '/api/record', {'action': 'stop'}, TOKEN)
    assert code == 200 and body['recording']['exit_code'] == 0, body
    assert (tmp_path / 'rec').is_dir() and any(
        p.name == 'metadata.yaml' for p in (tmp_path / 'rec').rglob('*')
    )
    # nodes absent: the control requests say which service is missing
    code, body = http(base + '/api/mode', {'mode': 'train'}, TOKEN)
    assert code == 503 and 'q_agent/set_mode is not available' in body['error']
    assert proc.stop() == 0 and 'Traceback' not in proc.output, proc.output
