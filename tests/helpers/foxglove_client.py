"""A Foxglove WebSocket protocol client for tests (`websockets` library; subprotocol foxglove.sdk.v1,
the current name of foxglove.websocket.v1, or the old name): collects the server's advertisements,
subscribes, and parses binary message frames."""

import json
import struct
import time

SUBPROTOCOL = 'foxglove.sdk.v1'
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


class FoxgloveClient:
    def __init__(self, url, headers=None, open_timeout=10, subprotocol=SUBPROTOCOL):
        from websockets.sync.client import connect
        self._cm = connect(url, subprotocols=[subprotocol], max_size=None, compression=None,
                           open_timeout=open_timeout, additional_headers=headers)
        self.ws = self._cm.__enter__()
        self.server_info = None
        self.channels = {}            # id -> advertised channel dict
        self.by_topic = {}            # topic -> channel dict
        self.subs = {}                # subscription id -> channel id
        self.messages = {}            # topic -> [(receive timestamp ns, payload bytes)]
        self.times = []
        self.unadvertised = []
        self._next_sub = 1

    @property
    def subprotocol(self):
        return self.ws.subprotocol

    def poll(self, timeout=0.2):
        """Handle what arrives within `timeout` s."""
        from websockets.exceptions import ConnectionClosed
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            except ConnectionClosed:
                raise
            self._handle(msg)

    def _handle(self, msg):
        if isinstance(msg, str):
            data = json.loads(msg)
            op = data.get('op')
            if op == 'serverInfo':
                self.server_info = data
            elif op == 'advertise':
                for ch in data['channels']:
                    self.channels[ch['id']] = ch
                    self.by_topic[ch['topic']] = ch
            elif op == 'unadvertise':
                for cid in data['channelIds']:
                    ch = self.channels.pop(cid, None)
                    if ch is not None:
                        self.unadvertised.append(ch['topic'])
                        self.by_topic.pop(ch['topic'], None)
            return
        op = msg[0]
        if op == OP_MESSAGE_DATA:
            sub_id, stamp = struct.unpack_from('<IQ', msg, 1)
            cid = self.subs.get(sub_id)
            if cid is not None and cid in self.channels:
                self.messages.setdefault(self.channels[cid]['topic'], []).append((stamp, bytes(msg[13:])))
        elif op == OP_TIME:
            self.times.append(struct.unpack_from('<Q', msg, 1)[0])

    def wait_for(self, predicate, timeout=30.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.poll(0.1)
        return predicate()

    def subscribe(self, topic):
        ch = self.by_topic[topic]
        sid = self._next_sub
        self._next_sub += 1
        self.subs[sid] = ch['id']
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': sid, 'channelId': ch['id']}]}))
        return sid

    def unsubscribe(self, sid):
        self.ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [sid]}))
        self.subs.pop(sid, None)

    def close(self):
        self._cm.__exit__(None, None, None)
