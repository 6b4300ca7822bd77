"""Who may do what on the console (no rclpy, no web framework): bind policy, token, origins, hosts.

- The console binds 127.0.0.1 unless told otherwise. Any other address is reachable from the network,
  so it needs an access token given by the user (parameter ``token`` or $FISHRIG_CONSOLE_TOKEN, at
  least 16 characters) or ``token:=generate``; without one it refuses to start.
- On 127.0.0.1 a token is generated at start unless one is given. It is printed once (in the URL).
- Without the token the page is read-only: every control or file-writing request must carry it
  (header ``X-Fishrig-Token``); comparisons are constant-time.
- Browsers send an Origin with websocket handshakes and POSTs: only the console's own origin (and
  ``allowed_origins``) are accepted, so another site open in the same browser cannot read the live
  stream or drive the rig. The Host header is checked too (DNS rebinding).
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
from dataclasses import dataclass, field
from urllib.parse import urlsplit

TOKEN_HEADER = 'x-fishrig-token'
MIN_TOKEN_LENGTH = 16
ENV_TOKEN = 'FISHRIG_CONSOLE_TOKEN'


class SecurityConfigError(ValueError):
    """A bind/token combination the console refuses to start with (message names the parameter)."""


def is_loopback(host: str) -> bool:
    if host in ('localhost', 'ip6-localhost'):
        return True
    try:
        return ipaddress.ip_address(host.strip('[]')).is_loopback
    except ValueError:
        return False


def resolve_token(host: str, token: str = '', environ=os.environ) -> tuple[str, bool]:
    """(token, generated) for a bind address; SecurityConfigError when the console must not start.

    token '' -> $FISHRIG_CONSOLE_TOKEN if set; else generated on loopback and refused elsewhere;
    'generate' -> a new random token; anything else is used as given (>= 16 characters unless the
    bind is loopback)."""
    token = (token or environ.get(ENV_TOKEN, '')).strip()
    if token == 'generate':
        return secrets.token_urlsafe(24), True
    if not token:
        if is_loopback(host):
            return secrets.token_urlsafe(24), True
        raise SecurityConfigError(
            f'bad parameter token: host {host} is reachable from the network, so the console needs an '
            f'access token: give token:=<secret of >= {MIN_TOKEN_LENGTH} characters> (or ${ENV_TOKEN}), or '
            'token:=generate to have one printed once'
        )
    if not is_loopback(host) and len(token) < MIN_TOKEN_LENGTH:
        raise SecurityConfigError(
            f'bad parameter token: {len(token)} characters is too short for host {host} '
            f'(at least {MIN_TOKEN_LENGTH})'
        )
    if any(c.isspace() for c in token) or not token.isprintable():
        raise SecurityConfigError('bad parameter token: must be printable and without spaces')
    return token, False


def token_ok(expected: str, given: str | None) -> bool:
    if not expected or not given:
        return False
    return hmac.compare_digest(expected.encode(), given.encode())


def _origin_tuple(url: str):
    parts = urlsplit(url)
    if parts.scheme not in ('http', 'https') or not parts.hostname:
        return None
    port = parts.port or (443 if parts.scheme == 'https' else 80)
    return parts.scheme, parts.hostname.lower(), port


@dataclass
class AccessPolicy:
    """The running console's rules; ``host``/``port`` are the bind address."""

    host: str
    port: int
    token: str
    allowed_origins: list[str] = field(default_factory=list)
    allowed_hosts: list[str] = field(default_factory=list)

    def hostnames(self) -> set[str]:
        names = {h.lower().strip('[]') for h in self.allowed_hosts}
        if is_loopback(self.host) or self.host in ('0.0.0.0', '::'):
            names |= {'127.0.0.1', 'localhost', '::1'}
        if self.host not in ('0.0.0.0', '::'):
            names.add(self.host.lower().strip('[]'))
        return names

    def host_ok(self, host_header: str | None) -> bool:
        """The request's Host (name[:port]) is one this console answers to (DNS-rebinding guard)."""
        if not host_header:
            return False
        parts = urlsplit('//' + host_header)
        name = (parts.hostname or '').lower()
        if self.host in ('0.0.0.0', '::') and not self.allowed_hosts:
            return True  # every interface and no list given: names cannot be known in advance
        return name in self.hostnames()

    def origin_ok(self, origin: str | None, host_header: str | None) -> bool:
        """A browser Origin is accepted when it is the page's own (the host:port the request was sent
        to, itself an accepted Host) or listed in allowed_origins; a missing or opaque ('null')
        Origin is refused."""
        if not origin or origin == 'null':
            return False
        o = _origin_tuple(origin)
        if o is None:
            return False
        for allowed in self.allowed_origins:
            a = _origin_tuple(allowed)
            if a is not None and a == o:
                return True
        if host_header and self.host_ok(host_header):
            h = _origin_tuple('http://' + host_header)
            if h is not None and (o[1], o[2]) == (h[1], h[2]):
                return True
        return False

    def url(self, with_token=True) -> str:
        host = '127.0.0.1' if self.host in ('0.0.0.0', '::') else self.host
        if ':' in host and not host.startswith('['):
            host = f'[{host}]'
        base = f'http://{host}:{self.port}/'
        return base + (f'#token={self.token}' if with_token and self.token else '')
