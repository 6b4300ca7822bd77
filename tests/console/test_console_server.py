"""The console's web server on a real uvicorn socket (no ROS): every refusal of the security rules,
and the live websocket. The controller here records what reached it; the node's own wiring is
tested against real nodes in test_console_node.py and test_console_browser.py."""

import json
import urllib.error
import urllib.request

import pytest
import websockets.sync.client as wsc
from builtin_interfaces.msg import Time
from helpers.ports import free_port
from websockets.exceptions import InvalidStatus

from fish_console.security import AccessPolicy
from fish_console.server import ControlError, ServerThread, create_app
from fish_console.state import ConsoleState
from fish_msgs.msg import AgentStep

TOKEN = 'test-token-0123456789abcdef'


class RecordingController:
    """Records the control calls that got through the web layer."""

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        if name in (
            'set_mode',
            'set_tank',
            'record',
            'display',
            'tracker',
            'background_capture',
            'background_confirm',
            'calibration_auto',
            'calibration_manual',
            'calibration_confirm',
            'discard',
            'classifier_freeze',
            'classifier_train',
            'classifier_confirm',
            'protocol_start',
            'protocol_stop',
        ):

            def call(data):
                if data.get('fail'):
                    raise ControlError('refused by the node', 409)
                self.calls.append((name, data))
                return {'message': f'{name} done'}

            return call
        raise AttributeError(name)

    def channels_changed(self, wanted):
        self.calls.append(('channels', sorted(wanted)))

    def qtable(self):
        raise ControlError('no table', 404)


@pytest.fixture
def server():
    port = free_port()
    state = ConsoleState()
    ctl = RecordingController()
    app = create_app(state, ctl, AccessPolicy('127.0.0.1', port, TOKEN))
    srv = ServerThread(app, '127.0.0.1', port)
    srv.start()
    try:
        yield f'http://127.0.0.1:{port}', state, ctl, port
    finally:
        srv.stop()


def request(url, data=None, headers=None, method=None):
    body = None if data is None else json.dumps(data).encode()
    req = urllib.request.Request(
        url,
        data=body,
        headers={'Content-Type': 'application/json', **(headers or {})},
        method=method or ('POST' if data is not None else 'GET'),
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as err:
        return err.code, err.headers, err.read()


def test_page_and_assets_are_served_locally_with_a_strict_policy(server):
    base, *_ = server
    status, headers, body = request(base + '/')
    assert status == 200 and b'fishrig' in body
    csp = headers['Content-Security-Policy']
    assert "default-src 'self'" in csp and "script-src 'self'" in csp and 'frame-ancestors' in csp
    assert b'http://' not in body and b'https://' not in body  # no CDN, nothing from outside
    for asset in ('app.js', 'style.css'):
        status, _, text = request(f'{base}/static/{asset}')
        assert status == 200 and b'https://' not in text and b'http://' not in text
    assert request(base + '/static/favicon.svg')[0] == 200
    assert request(base + '/static/../console_node.py')[0] == 404  # no way out of web/
    assert request(base + '/api/state')[0] == 200


def test_every_control_request_needs_the_token(server):
    base, _, ctl, _ = server
    for path in (
        '/api/mode',
        '/api/record',
        '/api/display',
        '/api/tracker',
        '/api/background/capture',
        '/api/background/confirm',
        '/api/calibration/auto',
        '/api/calibration/manual',
        '/api/calibration/confirm',
        '/api/tank',
        '/api/discard',
        '/api/classifier/freeze',
        '/api/classifier/train',
        '/api/classifier/confirm',
    ):
        status, _, body = request(base + path, {'mode': 'train'})
        assert status == 403 and b'read-only' in body, path
        status, _, body = request(base + path, {'mode': 'train'}, {'X-Fishrig-Token': TOKEN[:-1] + 'X'})
        assert status == 403, path
    assert ctl.calls == []
    status, _, body = request(base + '/api/mode', {'mode': 'train'}, {'X-Fishrig-Token': TOKEN})
    assert status == 200 and json.loads(body)['ok'] and ctl.calls == [('set_mode', {'mode': 'train'})]
    # the node's refusal reaches the page with its reason
    status, _, body = request(base + '/api/mode', {'fail': True}, {'X-Fishrig-Token': TOKEN})
    assert status == 409 and json.loads(body)['error'] == 'refused by the node'
    # a GET cannot control
    assert request(base + '/api/mode', headers={'X-Fishrig-Token': TOKEN})[0] == 405
    # bad bodies are refused before the node sees them
    status, _, body = request(base + '/api/mode', headers={'X-Fishrig-Token': TOKEN}, method='POST')
    assert status == 200  # empty body = {} (the node checks what is missing)
    req = urllib.request.Request(
        base + '/api/mode', data=b'[1, 2]', method='POST', headers={'X-Fishrig-Token': TOKEN}
    )
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=5)
    assert err.value.code == 400


def test_other_origins_and_hosts_are_refused(server):
    base, _, ctl, port = server
    status, _, body = request(
        base + '/api/mode', {'mode': 'train'}, {'X-Fishrig-Token': TOKEN, 'Origin': 'http://evil.example'}
    )
    assert status == 403 and b'origin' in body and ctl.calls == []
    status, _, _ = request(
        base + '/api/mode',
        {'mode': 'train'},
        {'X-Fishrig-Token': TOKEN, 'Origin': f'http://127.0.0.1:{port}'},
    )
    assert status == 200
    # DNS rebinding: a page of another name that resolves to 127.0.0.1
    assert request(base + '/', headers={'Host': f'attacker.example:{port}'})[0] == 400
    assert request(base + '/api/state', headers={'Host': f'attacker.example:{port}'})[0] == 400


def test_websocket_origin_check_and_live_state(server):
    base, state, ctl, port = server
    url = f'ws://127.0.0.1:{port}/ws'
    for origin in ('http://evil.example', 'null'):
        with pytest.raises(InvalidStatus) as err:
            wsc.connect(url, origin=origin, open_timeout=5).close()
        assert err.value.response.status_code == 403
    with pytest.raises(InvalidStatus):  # no Origin: not a browser page of ours
        wsc.connect(url, open_timeout=5).close()
    m = AgentStep(step=41, mode='learned', direction=1, num_cells=10, x_real=0.3, x_virtual=0.6)
    m.header.stamp = Time(sec=41)
    state.on_step(m)
    with wsc.connect(url, origin=f'http://127.0.0.1:{port}', open_timeout=5) as ws:
        assert json.loads(ws.recv(5))['type'] == 'hello'
        ws.send(json.dumps({'type': 'subscribe', 'channels': ['camera', 'bogus']}))
        kinds = {}
        while 'state' not in kinds:
            msg = json.loads(ws.recv(5))
            kinds[msg['type']] = msg
        assert kinds['steps']['steps'][-1]['step'] == 41 and kinds['state']['step']['step'] == 41
    assert ('channels', ['camera']) in ctl.calls
