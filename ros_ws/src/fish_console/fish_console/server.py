"""The console's web server (no rclpy): a Starlette app served by uvicorn in its own thread.

Routes
  GET  /                      the page (web/index.html; every asset it loads is under /static)
  GET  /static/...            web/ (hand-written JS and CSS, no CDN)
  WS   /ws                    live data: JSON text messages (state ~10/s, steps as they come) and
                              binary frame packets (frames.py); the client says which image channels
                              it wants ({"type": "subscribe", "channels": [...]})
  GET  /api/state             the same state as JSON (read-only)
  GET  /api/qtable            the agent's Q table (read-only)
  GET  /api/snapshot.png      the newest camera/display frame with overlays (read-only)
  GET  /api/preview/{id}.jpg  a pending background/calibration result (read-only)
  POST /api/...               control and set-up: every one needs the token (header X-Fishrig-Token)

Every request's Host must be one the console answers to; a websocket's or POST's Origin must be the
console's own (security.py). The controller (the ROS node) does the work; its methods may block, so
they run in the thread pool.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import threading
import time

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from .frames import CHANNELS
from .security import TOKEN_HEADER, AccessPolicy, token_ok

WEB_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'web')
STATE_PERIOD = 0.1  # s between state messages (10 Hz)
log = logging.getLogger('fish_console.server')


class ControlError(Exception):
    """A refused or failed control request: message for the user, HTTP status."""

    def __init__(self, message, status=400):
        super().__init__(message)
        self.status = status


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def dumps(obj) -> str:
    try:
        return json.dumps(obj, separators=(',', ':'), allow_nan=False)
    except ValueError:
        return json.dumps(_json_safe(obj), separators=(',', ':'), allow_nan=False)


class Client:
    def __init__(self, ws: WebSocket):
        self.ws = ws
        self.channels = set()
        self.mail = {}  # kind -> newest payload (latest-only per kind)
        self.event = asyncio.Event()
        self.seq = 0  # newest step sent
        self.sent_frames = 0
        self.skipped_frames = 0

    def post(self, kind, payload):
        if kind in self.mail and kind.startswith('frame:'):
            self.skipped_frames += 1
        self.mail[kind] = payload
        self.event.set()


class Hub:
    """Between the ROS side (threads) and the asyncio side: frames to the clients that want them."""

    def __init__(self, state):
        self.state = state
        self.loop = None
        self.clients: set[Client] = set()
        self._wanted = {c: 0 for c in CHANNELS}
        self._lock = threading.Lock()
        self.frames = {c: None for c in CHANNELS}  # newest packet per channel (for snapshots)

    # called from any thread
    def wanted(self, channel) -> bool:
        with self._lock:
            return self._wanted[channel] > 0

    def wanted_channels(self):
        with self._lock:
            return {c for c, n in self._wanted.items() if n > 0}

    def n_clients(self):
        return len(self.clients)

    def publish_frame(self, channel: str, packet: bytes):
        self.frames[channel] = packet
        loop = self.loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._deliver, channel, packet)

    def _deliver(self, channel, packet):
        for c in self.clients:
            if channel in c.channels:
                c.post('frame:' + channel, packet)

    # asyncio side
    def _recount(self):
        with self._lock:
            for ch in self._wanted:
                self._wanted[ch] = sum(1 for c in self.clients if ch in c.channels)


def create_app(state, controller, policy: AccessPolicy, hub: Hub | None = None, web_dir: str = WEB_DIR):
    hub = hub or Hub(state)

    # --- helpers ------------------------------------------------------------------------------
    def headers(extra=None):
        h = {
            'Cache-Control': 'no-store',
            'X-Content-Type-Options': 'nosniff',
            'X-Frame-Options': 'DENY',
            'Referrer-Policy': 'no-referrer',
        }
        h.update(extra or {})
        return h

    def refuse(message, status):
        return JSONResponse({'ok': False, 'error': message}, status_code=status, headers=headers())

    async def body(request) -> dict:
        raw = await request.body()
        if not raw:
            return {}
        if len(raw) > 64 * 1024:
            raise ControlError('request body too large', 413)
        try:
            data = json.loads(raw)
        except ValueError:
            raise ControlError('request body is not JSON') from None
        if not isinstance(data, dict):
            raise ControlError('request body must be a JSON object')
        return data

    def control(fn):
        """A control or file-writing endpoint: Origin (if a browser sent one) and token checked first."""

        async def endpoint(request: Request):
            origin = request.headers.get('origin')
            if origin is not None and not policy.origin_ok(origin, request.headers.get('host')):
                return refuse(f'origin {origin} may not control this console', 403)
            if not token_ok(policy.token, request.headers.get(TOKEN_HEADER)):
                return refuse(
                    'read-only: this request needs the access token (open the URL the console printed, '
                    'or paste the token in the page)',
                    403,
                )
            try:
                data = await body(request)
                result = await run_in_threadpool(fn, data, request)
            except ControlError as err:
                return refuse(str(err), err.status)
            except Exception as err:  # the page gets a reason, the log the traceback
                log.exception('control request %s failed', request.url.path)
                return refuse(f'{type(err).__name__}: {err}', 500)
            return Response(
                dumps({'ok': True, **(result or {})}), media_type='application/json', headers=headers()
            )

        return endpoint

    # --- pages and read-only data ---------------------------------------------------------------
    csp = (
        "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; style-src 'self'; "
        "script-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'none'"
    )

    async def index(request):
        return FileResponse(
            os.path.join(web_dir, 'index.html'), headers=headers({'Content-Security-Policy': csp})
        )

    async def api_state(request):
        return Response(dumps(state.snapshot()), media_type='application/json', headers=headers())

    async def api_qtable(request):
        try:
            data = await run_in_threadpool(controller.qtable)
        except ControlError as err:
            return refuse(str(err), err.status)
        return Response(dumps({'ok': True, 'table': data}), media_type='application/json', headers=headers())

    async def api_snapshot(request):
        channel = request.query_params.get('channel', 'camera')
        if channel not in ('camera', 'display', 'mask'):
            return refuse('channel must be camera, display or mask', 400)
        layers = [x for x in request.query_params.get('layers', '').split(',') if x]
        try:
            png = await run_in_threadpool(controller.snapshot_png, channel, layers)
        except ControlError as err:
            return refuse(str(err), err.status)
        return Response(png, media_type='image/png', headers=headers())

    async def api_preview(request):
        pid = request.path_params['pid']
        try:
            jpg = await run_in_threadpool(controller.preview, pid)
        except ControlError as err:
            return refuse(str(err), err.status)
        return Response(jpg, media_type='image/jpeg', headers=headers())

    async def api_protocol_report(request):
        name, which = request.path_params['name'], request.path_params['file']
        try:
            data, kind = await run_in_threadpool(controller.protocol_report, name, which)
        except ControlError as err:
            return refuse(str(err), err.status)
        return Response(data, media_type=kind, headers=headers({'Content-Disposition': 'inline'}))

    async def api_hello(request):
        given = request.headers.get(TOKEN_HEADER)
        return JSONResponse(
            {
                'ok': True,
                'control': token_ok(policy.token, given) if given else False,
                'namespace': state.namespace,
            },
            headers=headers(),
        )

    # --- websocket ------------------------------------------------------------------------------
    async def ws_endpoint(websocket: WebSocket):
        origin = websocket.headers.get('origin')
        if not policy.origin_ok(origin, websocket.headers.get('host')):
            log.warning('websocket from origin %r refused', origin)
            await websocket.close(code=1008)
            return
        await websocket.accept()
        client = Client(websocket)
        hub.clients.add(client)
        sender = asyncio.create_task(_sender(client))
        try:
            await websocket.send_text(
                dumps({'type': 'hello', 'namespace': state.namespace, 'server_time': time.time()})
            )
            while True:
                msg = await websocket.receive_text()
                try:
                    data = json.loads(msg)
                except ValueError:
                    continue
                if not isinstance(data, dict):
                    continue
                if data.get('type') == 'subscribe' and isinstance(data.get('channels'), list):
                    client.channels = {c for c in data['channels'] if c in CHANNELS}
                    hub._recount()
                    controller.channels_changed(hub.wanted_channels())
                elif data.get('type') == 'ping':
                    client.post(
                        'pong', dumps({'type': 'pong', 't': data.get('t'), 'server_time': time.time()})
                    )
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            hub.clients.discard(client)
            sender.cancel()
            hub._recount()
            controller.channels_changed(hub.wanted_channels())

    async def _sender(client: Client):
        ws = client.ws
        try:
            while True:
                await client.event.wait()
                client.event.clear()
                mail, client.mail = client.mail, {}
                for kind, payload in mail.items():
                    if kind == 'state':
                        steps = state.steps_since(client.seq)
                        if steps:
                            client.seq = steps[-1]['seq']
                            await ws.send_text(dumps({'type': 'steps', 'steps': steps}))
                        await ws.send_text(payload)
                    elif kind.startswith('frame:'):
                        await ws.send_bytes(payload)
                        client.sent_frames += 1
                    else:
                        await ws.send_text(payload)
        except (asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
            pass
        except Exception:  # a client that went away mid-send
            log.debug('websocket sender ended', exc_info=True)

    async def ticker():
        while True:
            await asyncio.sleep(STATE_PERIOD)
            if not hub.clients:
                continue
            try:
                text = dumps(state.snapshot())
            except Exception:  # never let one bad value stop the live view
                log.exception('state snapshot failed')
                continue
            for c in list(hub.clients):
                c.post('state', text)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        hub.loop = asyncio.get_running_loop()
        task = asyncio.create_task(ticker())
        try:
            yield
        finally:
            task.cancel()

    # --- control endpoints (token) ----------------------------------------------------------------
    routes = [
        Route('/', index),
        Route('/api/hello', api_hello),
        Route('/api/state', api_state),
        Route('/api/qtable', api_qtable),
        Route('/api/snapshot.png', api_snapshot),
        Route('/api/preview/{pid:str}.jpg', api_preview),
        Route('/api/protocol/report/{name:str}/{file:str}', api_protocol_report),
        WebSocketRoute('/ws', ws_endpoint),
        Mount('/static', app=StaticFiles(directory=web_dir), name='static'),
    ]
    for path, name in [
        ('/api/mode', 'set_mode'),
        ('/api/tank', 'set_tank'),
        ('/api/record', 'record'),
        ('/api/display', 'display'),
        ('/api/tracker', 'tracker'),
        ('/api/background/capture', 'background_capture'),
        ('/api/background/confirm', 'background_confirm'),
        ('/api/calibration/auto', 'calibration_auto'),
        ('/api/calibration/manual', 'calibration_manual'),
        ('/api/calibration/confirm', 'calibration_confirm'),
        ('/api/classifier/freeze', 'classifier_freeze'),
        ('/api/classifier/train', 'classifier_train'),
        ('/api/classifier/confirm', 'classifier_confirm'),
        ('/api/discard', 'discard'),
        ('/api/protocol/start', 'protocol_start'),
        ('/api/protocol/stop', 'protocol_stop'),
    ]:
        method = getattr(controller, name)
        routes.append(Route(path, control(lambda data, request, m=method: m(data)), methods=['POST']))

    app = Starlette(routes=routes, lifespan=lifespan)

    # every request: Host check (DNS rebinding); the app is wrapped as plain ASGI so websockets are covered
    async def guarded(scope, receive, send):
        if scope['type'] in ('http', 'websocket'):
            host = dict(scope.get('headers') or []).get(b'host', b'').decode('latin-1')
            if not policy.host_ok(host):
                if scope['type'] == 'http':
                    await PlainTextResponse(f'host {host!r} not served here', status_code=400)(
                        scope, receive, send
                    )
                else:
                    await send({'type': 'websocket.close', 'code': 1008})
                return
        await app(scope, receive, send)

    guarded.hub = hub
    guarded.app = app
    return guarded


class ServerThread:
    """uvicorn in a daemon thread (its own event loop); stop() asks it to exit."""

    def __init__(self, asgi_app, host, port, log_level='warning'):
        import uvicorn

        self.config = uvicorn.Config(
            asgi_app,
            host=host,
            port=port,
            log_level=log_level,
            access_log=False,
            ws='websockets-sansio',
            # JPEG frames do not compress, and deflating them and the state was 7 % of the console's CPU
            ws_per_message_deflate=False,
            lifespan='on',
            ws_max_size=1 << 20,
            timeout_graceful_shutdown=0.5,      # a node's stop has 1.5 s (fish_node.stop): pages reconnect
        )
        self.server = uvicorn.Server(self.config)
        self.thread = threading.Thread(target=self._run, name='console-http', daemon=True)
        self.error = None

    def _run(self):
        try:
            self.server.run()
        except BaseException as err:  # reported by the node
            self.error = err

    def start(self, timeout=10.0):
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started and self.thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not self.server.started:
            raise RuntimeError(
                f'web server did not start on {self.config.host}:{self.config.port}'
                + (f': {self.error}' if self.error else ' (port in use?)')
            )

    def stop(self, timeout=1.0):
        self.server.should_exit = True
        self.thread.join(timeout)
