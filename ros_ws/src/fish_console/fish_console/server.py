"""The console's web server (no rclpy): a Starlette app served by uvicorn in its own thread.

Routes
  GET  /                      the page (web/index.html; every asset it loads is under /static)
  GET  /static/...            web/ (hand-written JS and CSS, no CDN)
  WS   /ws                    live data (live.py): JSON text messages (state ~10/s, steps as they
                              come) and binary frame packets (frames.py); the client says which image
                              channels it wants ({"type": "subscribe", "channels": [...]})
  GET  /api/state             the same state as JSON (read-only)
  GET  /api/hello             whether the token given (header X-Fishrig-Token) unlocks control
  GET  /api/...               read-only: the Q table, snapshots, previews, protocol reports
  POST /api/...               control and set-up: every one needs the token

The /api endpoints but state and hello are the concern modules' (control.CONCERNS: run control,
tracker tuning, background, calibration, classifier, views, the workbench), each with its POSTS and
GETS tables, made into routes by router.py. Every request's Host must be one the console answers to;
a websocket's or POST's Origin must be the console's own (security.py). The controller (the ROS
node) does the work; its methods may block, so they run in the thread pool.
"""

from __future__ import annotations

import os
import threading
import time

from starlette.applications import Starlette
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles

from .control import CONCERNS
from .live import Hub, LiveFeed
from .router import ControlError, concern_routes, headers, json_response
from .security import TOKEN_HEADER, AccessPolicy, token_ok

WEB_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'web')
CSP = (
    "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; style-src 'self'; "
    "script-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'none'"
)


def create_app(state, controller, policy: AccessPolicy, hub: Hub | None = None, web_dir: str = WEB_DIR):
    """The console's ASGI app: the page, the live feed, every concern's endpoints, behind the Host
    check. ``controller``: anything with the concerns' endpoint methods (control.Controller)."""
    hub = hub or Hub(state)
    live = LiveFeed(state, controller, policy, hub)

    async def index(request):
        page = os.path.join(web_dir, 'index.html')
        return FileResponse(page, headers=headers({'Content-Security-Policy': CSP}))

    async def api_state(request):
        return json_response(state.snapshot())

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

    routes = [
        Route('/', index),
        Route('/api/hello', api_hello),
        Route('/api/state', api_state),
        WebSocketRoute('/ws', live.endpoint),
        Mount('/static', app=StaticFiles(directory=web_dir), name='static'),
    ]
    for concern in CONCERNS:
        routes += concern_routes(concern, controller, policy)
    return _host_checked(Starlette(routes=routes, lifespan=live.lifespan), policy, hub)


def _host_checked(app, policy: AccessPolicy, hub: Hub):
    """Every request: Host check (DNS rebinding); the app is wrapped as plain ASGI so websockets are
    covered."""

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


__all__ = ['ControlError', 'Hub', 'ServerThread', 'create_app']   # the node and the tests import these here
