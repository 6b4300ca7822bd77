"""Plain logic of the Foxglove node (no rclpy): where it may listen, the access token, image
throttling, and the token gate in front of a non-local listener.

The Foxglove WebSocket protocol (and foxglove-sdk's server) has no authentication. So the SDK's
server always listens on 127.0.0.1; when the node is asked to listen anywhere else, or is given a
token, a gate (the `websockets` library) listens on the asked address instead, lets a WebSocket
handshake through only if it carries the token (`?token=...` in the URL, or
`Authorization: Bearer ...`), answers 401 otherwise, and relays the accepted connection frame by
frame to the local SDK server.

Subprotocols: foxglove-sdk (0.30) speaks `foxglove.sdk.v1`, the name foxglove_bridge >= 3 and the
current Foxglove app use for what was `foxglove.websocket.v1` (the same protocol, renamed). The gate
accepts either name from a client and speaks `foxglove.sdk.v1` to the SDK, so clients that only know
the old name (older Foxglove Studio, Lichtblick) connect through it.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import os
import socket
import threading
import time
from http import HTTPStatus
from urllib.parse import parse_qs, urlsplit

SUBPROTOCOL = 'foxglove.sdk.v1'              # what foxglove-sdk's server speaks
SUBPROTOCOLS = (SUBPROTOCOL, 'foxglove.websocket.v1')   # what the gate accepts
TOKEN_ENV = 'FISHRIG_FOXGLOVE_TOKEN'
IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')


class ConfigError(Exception):
    """The node cannot start as configured; the message names the parameter."""


def is_loopback(address: str) -> bool:
    """True for 127.0.0.0/8, ::1 and names that resolve only to loopback (e.g. localhost)."""
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(address, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def read_token(token_file: str, environ=os.environ) -> str:
    """The access token: the first line of token_file if given, else $FISHRIG_FOXGLOVE_TOKEN, else ''.
    (Never a ROS parameter: parameters are readable by anyone on the graph and go into every bag.)"""
    if token_file:
        try:
            with open(token_file, encoding='utf8') as fh:
                token = fh.readline().strip()
        except OSError as err:
            raise ConfigError(f'bad parameter token_file: cannot read {token_file!r} '
                              f'({err.strerror})') from None
        if not token:
            raise ConfigError(f'bad parameter token_file: {token_file!r} holds no token')
    else:
        token = environ.get(TOKEN_ENV, '').strip()
    if token and len(token) < 16:
        raise ConfigError('bad parameter token_file: the access token must have at least 16 characters')
    return token


def check_bind(address: str, token: str) -> bool:
    """Whether the token gate is needed; ConfigError for a non-local address without a token."""
    if not address:
        raise ConfigError('bad parameter address: empty')
    if not is_loopback(address) and not token:
        raise ConfigError(f'bad parameter address: {address!r} is not a loopback address; a non-local '
                          f'listener needs an access token (token_file:=PATH or ${TOKEN_ENV}), '
                          'refusing to start without one')
    return bool(token)


def token_ok(path: str, headers, token: str) -> bool:
    """Whether a handshake (request path with query, headers mapping) carries the token."""
    given = parse_qs(urlsplit(path).query).get('token', [''])[0]
    auth = headers.get('Authorization', '') if headers is not None else ''
    if not given and auth.lower().startswith('bearer '):
        given = auth[7:].strip()
    return bool(token) and hmac.compare_digest(given.encode(), token.encode())


class Throttle:
    """At most `rate` messages per second per key on the steady clock (0 = no limit).

    The bound is a wall-clock one on purpose: it limits what goes over the socket, which is a wall
    time matter whatever the graph's sim time does."""

    def __init__(self, rate: float, clock=time.monotonic):
        self.period = 1.0 / rate if rate > 0 else 0.0
        self.clock = clock
        self.last = {}
        self.dropped = 0

    def allow(self, key) -> bool:
        if not self.period:
            return True
        now = self.clock()
        last = self.last.get(key)
        if last is not None and now - last < self.period:
            self.dropped += 1
            return False
        self.last[key] = now
        return True


class TokenGate:
    """A WebSocket listener on (address, port) that relays clients to ws://127.0.0.1:upstream: only
    those that carry the token when one is set (token '' = everyone: the legacy-name gate on loopback)."""

    def __init__(self, address, port, upstream_port, token, log=print):
        self.address, self.port, self.upstream_port, self.token = \
            address, int(port), int(upstream_port), token
        self.log = log
        self.loop = None
        self.server = None
        self.thread = None
        self.refused = 0
        self.accepted = 0
        self._ready = threading.Event()
        self._error = None

    def start(self, timeout=10.0):
        self.thread = threading.Thread(target=self._run, name='foxglove-gate', daemon=True)
        self.thread.start()
        self._ready.wait(timeout)
        if self._error is not None:
            raise ConfigError(f'bad parameter port: cannot listen on {self.address}:{self.port} '
                              f'({self._error})')
        return self.port

    def _run(self):
        self.loop = asyncio.new_event_loop()
        try:
            self.loop.run_until_complete(self._serve())
        finally:
            self.loop.close()

    async def _serve(self):
        from websockets.asyncio.server import serve
        try:
            self.server = await serve(self._relay, self.address, self.port, subprotocols=list(SUBPROTOCOLS),
                                      process_request=self._check, max_size=None, compression=None)
        except OSError as err:
            self._error = err.strerror or str(err)
            self._ready.set()
            return
        self.port = self.server.sockets[0].getsockname()[1]
        self._ready.set()
        await self.server.wait_closed()

    def _check(self, connection, request):
        if not self.token or token_ok(request.path, request.headers, self.token):
            return None
        self.refused += 1
        self.log(f'refused a connection without a valid access token from {connection.remote_address[0]}')
        return connection.respond(HTTPStatus.UNAUTHORIZED, 'missing or wrong access token\n')

    async def _relay(self, client):
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed
        self.accepted += 1
        try:
            async with connect(f'ws://127.0.0.1:{self.upstream_port}', subprotocols=[SUBPROTOCOL],
                               max_size=None, compression=None, open_timeout=10) as upstream:
                async def pump(src, dst):
                    try:
                        async for message in src:
                            await dst.send(message)
                    except ConnectionClosed:
                        pass
                    finally:
                        await dst.close()
                await asyncio.gather(pump(client, upstream), pump(upstream, client))
        except (OSError, ConnectionClosed, asyncio.TimeoutError) as err:
            self.log(f'relay to the local server failed: {err}')

    def stop(self):
        if self.loop is not None and self.server is not None:
            self.loop.call_soon_threadsafe(self.server.close)
        if self.thread is not None:
            self.thread.join(5.0)
