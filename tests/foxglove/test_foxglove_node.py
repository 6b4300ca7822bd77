"""fish_foxglove foxglove_node against live publishers (real DDS, separate processes), read by a
Foxglove WebSocket protocol client: channels, schemas, CDR payloads decoded with the advertised
schema (mcap-ros2-support's decoder), image throttling, discovery, and the token rule."""

import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from helpers import testpub
from helpers.foxglove_client import FoxgloveClient
from helpers.testpub import expected_agent_step, plain, same

from fishrig_tools import bagio

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.graph, pytest.mark.timeout(180)]
PUB = testpub.COMMAND
TOKEN = 'fishrig-test-token-0123456789'
SEP = '=' * 80 + '\n'


def pub(processes, *args):
    return processes.start(PUB + list(args), name=f'testpub {args[1]}')


def start_node(processes, env=None, **params):
    params = {'port': 0, 'discovery_period': 0.3, **params}
    node = processes.ros2_run('fish_foxglove', 'foxglove_node', params=params, env=env)
    node.wait_for_output('foxglove: serving ws://', timeout=60)
    url = re.search(r'foxglove: serving (ws://[0-9.]+:\d+)', node.output).group(1)
    return node, url


def decoder(channel):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
    schema = Schema(id=1, name=channel['schemaName'], encoding='ros2msg', data=channel['schema'].encode())
    return DecoderFactory().decoder_for('cdr', schema)


def test_live_topics_with_ros2_schemas_and_cdr_payloads(processes):
    pub(processes, '--topic', '/agent/step', '--forever', '--rate', '20')
    pub(processes, '--topic', '/camera/image_raw', '--type', 'image', '--forever', '--rate', '30', '--qos',
        'best_effort')
    pub(processes, '--topic', '/school/centroid', '--type', 'point', '--forever', '--rate', '20')
    node, url = start_node(processes, image_max_rate=4.0)
    client = FoxgloveClient(url)
    try:
        assert client.subprotocol == 'foxglove.sdk.v1'
        wanted = {'/agent/step': 'fish_msgs/msg/AgentStep', '/camera/image_raw': 'sensor_msgs/msg/Image',
                  '/school/centroid': 'geometry_msgs/msg/PointStamped'}
        assert client.wait_for(lambda: set(wanted) <= set(client.by_topic)), client.by_topic.keys()
        assert client.server_info['supportedEncodings'] == ['cdr']
        assert client.server_info['capabilities'] == []           # read-only: nothing to control
        store = bagio.project_typestore()
        for topic, msgtype in wanted.items():
            ch = client.by_topic[topic]
            assert (ch['schemaName'] == msgtype and ch['encoding'] == 'cdr'
                    and ch['schemaEncoding'] == 'ros2msg')
            # the full concatenated definition, exactly as tools/record stores it in its MCAP schemas
            assert ch['schema'] == bagio.msgdef_and_hash(store, msgtype)[0]
            assert (f'{SEP}MSG: std_msgs/Header\n' in ch['schema']
                    and f'{SEP}MSG: builtin_interfaces/Time\n' in ch['schema'])
        subs = {t: client.subscribe(t) for t in wanted}
        assert client.wait_for(lambda: all(len(client.messages.get(t, [])) >= (4 if 'image' in t else 10)
                                           for t in wanted), timeout=60), \
            {t: len(v) for t, v in client.messages.items()}

        dec = {t: decoder(client.by_topic[t]) for t in wanted}
        for _, raw in client.messages['/agent/step']:
            m = plain(dec['/agent/step'](raw))
            assert same(m, expected_agent_step(m['step'])), m
        for _, raw in client.messages['/school/centroid']:
            m = dec['/school/centroid'](raw)
            i = m.header.stamp.sec - 1000
            assert m.point.x == pytest.approx((i % 100) / 100) and m.point.y == 0.5
        for _, raw in client.messages['/camera/image_raw']:
            m = dec['/camera/image_raw'](raw)
            assert (m.height, m.width, m.encoding, m.step) == (2, 2, 'mono8', 2)
            assert len(set(m.data)) == 1 and len(m.data) == 4
        # images throttled to 4/s (by the server's own receive stamps); the other topics are not
        stamps = [s for s, _ in client.messages['/camera/image_raw']]
        assert min(b - a for a, b in zip(stamps, stamps[1:])) >= 0.25e9 - 2e6
        steps = [plain(dec['/agent/step'](raw))['step'] for _, raw in client.messages['/agent/step']]
        assert steps == list(range(steps[0], steps[0] + len(steps)))    # reliable, every one, in order

        # a topic appearing later is advertised; gone, it is unadvertised
        late = pub(processes, '--topic', '/late/count', '--type', 'int32', '--forever', '--rate', '10')
        assert client.wait_for(lambda: '/late/count' in client.by_topic, timeout=30)
        assert client.by_topic['/late/count']['schema'] == 'int32 data\n'
        late.stop()
        assert client.wait_for(lambda: '/late/count' in client.unadvertised, timeout=30)

        # unsubscribed: no more of that topic
        client.unsubscribe(subs['/camera/image_raw'])
        client.poll(1.0)
        n = len(client.messages['/camera/image_raw'])
        client.poll(1.5)
        assert len(client.messages['/camera/image_raw']) == n
        assert len(client.messages['/agent/step']) > 0
    finally:
        client.close()
    assert node.stop() == 0 and 'Traceback' not in node.output


def test_token_rule_and_legacy_subprotocol(processes):
    from websockets.exceptions import InvalidStatus

    # a non-local address without a token: refused at start, one line, exit 2 (nothing listens)
    env = {k: v for k, v in os.environ.items() if k != 'FISHRIG_FOXGLOVE_TOKEN'}
    for params, text in [({'address': '0.0.0.0'}, 'needs an access token'),
                         ({'token_file': '/nonexistent/token'}, 'bad parameter token_file'),
                         ({'image_max_rate': -1.0}, 'bad parameter image_max_rate')]:
        cmd = ['ros2', 'run', 'fish_foxglove', 'foxglove_node', '--ros-args'] + \
            [w for k, v in params.items() for w in ('-p', f'{k}:={v}')]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
        assert proc.returncode == 2, (params, proc.stdout, proc.stderr)
        out = proc.stdout + proc.stderr
        assert text in out and 'Traceback' not in out and 'serving' not in out
    proc = subprocess.run(['ros2', 'run', 'fish_foxglove', 'foxglove_node'], capture_output=True, text=True,
                          timeout=60, env={**env, 'FISHRIG_FOXGLOVE_TOKEN': 'short'})
    assert proc.returncode == 2 and 'at least 16 characters' in proc.stdout + proc.stderr

    # with a token (here on loopback, the same gate as for a non-local address): refused without it
    pub(processes, '--topic', '/agent/step', '--forever', '--rate', '20')
    node, url = start_node(processes, env={'FISHRIG_FOXGLOVE_TOKEN': TOKEN})
    for bad in (url, url + '/?token=wrong-token-wrong-token', url + '/?token=' + TOKEN[:-1]):
        with pytest.raises(InvalidStatus, match='401'):
            FoxgloveClient(bad)
    with pytest.raises(InvalidStatus, match='401'):
        FoxgloveClient(url, headers={'Authorization': 'Bearer nope'})
    for client in (FoxgloveClient(url + '/?token=' + TOKEN),
                   FoxgloveClient(url, headers={'Authorization': f'Bearer {TOKEN}'}),
                   FoxgloveClient(url + '/?token=' + TOKEN, subprotocol='foxglove.websocket.v1')):
        try:
            assert client.wait_for(lambda: '/agent/step' in client.by_topic), client.by_topic
            client.subscribe('/agent/step')
            assert client.wait_for(lambda: len(client.messages.get('/agent/step', [])) >= 3)
            m = plain(decoder(client.by_topic['/agent/step'])(client.messages['/agent/step'][-1][1]))
            assert same(m, expected_agent_step(m['step']))
        finally:
            client.close()
    assert node.output.count('refused a connection without a valid access token') >= 4
    assert node.stop() == 0


def test_legacy_subprotocol_name_on_loopback_without_token(processes):
    pub(processes, '--topic', '/school/centroid', '--type', 'point', '--forever', '--rate', '20')
    node, url = start_node(processes, legacy_subprotocol=True)
    client = FoxgloveClient(url, subprotocol='foxglove.websocket.v1')
    try:
        assert client.subprotocol == 'foxglove.websocket.v1'
        assert client.wait_for(lambda: '/school/centroid' in client.by_topic)
        client.subscribe('/school/centroid')
        assert client.wait_for(lambda: len(client.messages.get('/school/centroid', [])) >= 3)
        m = decoder(client.by_topic['/school/centroid'])(client.messages['/school/centroid'][0][1])
        assert m.point.y == 0.5
    finally:
        client.close()
    time.sleep(0.2)
    assert node.stop() == 0
