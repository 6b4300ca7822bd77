"""The page's live data (no rclpy): one websocket per page with the state about 10 times a second,
the steps as they come, and the image channels it asked for; the :class:`Hub` between the ROS side
(threads) and the event loop."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time

from starlette.websockets import WebSocket, WebSocketDisconnect

from .frames import CHANNELS
from .router import dumps

STATE_PERIOD = 0.1  # s between state messages (10 Hz)
log = logging.getLogger('fish_console.server')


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


class LiveFeed:
    """The websocket endpoint (``endpoint``) and the state ticker (run by ``lifespan``); the
    controller hears which image channels the pages want (``channels_changed``)."""

    def __init__(self, state, controller, policy, hub: Hub):
        self.state, self.controller, self.policy, self.hub = state, controller, policy, hub

    async def endpoint(self, websocket: WebSocket):
        origin = websocket.headers.get('origin')
        if not self.policy.origin_ok(origin, websocket.headers.get('host')):
            log.warning('websocket from origin %r refused', origin)
            await websocket.close(code=1008)
            return
        await websocket.accept()
        client = Client(websocket)
        self.hub.clients.add(client)
        sender = asyncio.create_task(self._sender(client))
        try:
            await websocket.send_text(
                dumps({'type': 'hello', 'namespace': self.state.namespace, 'server_time': time.time()})
            )
            while True:
                self._on_message(client, await websocket.receive_text())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            self.hub.clients.discard(client)
            sender.cancel()
            self.hub._recount()
            self.controller.channels_changed(self.hub.wanted_channels())

    def _on_message(self, client: Client, msg: str):
        try:
            data = json.loads(msg)
        except ValueError:
            return
        if not isinstance(data, dict):
            return
        if data.get('type') == 'subscribe' and isinstance(data.get('channels'), list):
            client.channels = {c for c in data['channels'] if c in CHANNELS}
            self.hub._recount()
            self.controller.channels_changed(self.hub.wanted_channels())
        elif data.get('type') == 'ping':
            client.post('pong', dumps({'type': 'pong', 't': data.get('t'), 'server_time': time.time()}))

    async def _sender(self, client: Client):
        ws = client.ws
        try:
            while True:
                await client.event.wait()
                client.event.clear()
                mail, client.mail = client.mail, {}
                for kind, payload in mail.items():
                    if kind == 'state':
                        steps = self.state.steps_since(client.seq)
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

    async def _ticker(self):
        while True:
            await asyncio.sleep(STATE_PERIOD)
            if not self.hub.clients:
                continue
            try:
                text = dumps(self.state.snapshot())
            except Exception:  # never let one bad value stop the live view
                log.exception('state snapshot failed')
                continue
            for c in list(self.hub.clients):
                c.post('state', text)

    @contextlib.asynccontextmanager
    async def lifespan(self, app):
        self.hub.loop = asyncio.get_running_loop()
        task = asyncio.create_task(self._ticker())
        try:
            yield
        finally:
            task.cancel()
