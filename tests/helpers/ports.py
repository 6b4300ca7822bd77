"""A free TCP port on the loopback interface, for a server a test or a benchmark starts."""

import socket


def free_port():
    """A port nothing listens on when asked (the kernel's pick for a bind to port 0)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]
