"""A loopback-only network namespace for the calling thread and every process it starts.

Camera discovery broadcasts: Aravis sends GigE Vision discovery to 255.255.255.255 from every
interface, pylon's GigE transport layer does the same. A test or benchmark that runs the vendors'
emulators must not send that out of the machine's real interfaces, so it moves its main thread into
a fresh network namespace that holds only ``lo`` (brought up here), starts the emulator, the nodes and
its own rclpy context from there (children and threads inherit the namespace; DDS then runs on this
namespace's loopback), and moves back at the end. Needs CAP_SYS_ADMIN (root; CI runs as root).

    with loopback_netns():
        ...   # processes started here see only 127.0.0.1
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import socket
import struct

CLONE_NEWNET = 0x40000000
SIOCGIFFLAGS, SIOCSIFFLAGS = 0x8913, 0x8914
IFF_UP = 0x1


class NetnsError(RuntimeError):
    """The loopback-only network namespace could not be made (not root?)."""


def _libc():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.unshare.argtypes = [ctypes.c_int]
    libc.setns.argtypes = [ctypes.c_int, ctypes.c_int]
    return libc


def _loopback_up():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = struct.pack('16sH14x', b'lo', 0)
        flags = struct.unpack('16sH', fcntl.ioctl(s, SIOCGIFFLAGS, ifr)[:18])[1]
        fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack('16sH14x', b'lo', flags | IFF_UP))


def interfaces():
    """Names of this thread's network interfaces (``socket.if_nameindex``)."""
    return [name for _, name in socket.if_nameindex()]


@contextlib.contextmanager
def loopback_netns():
    libc = _libc()
    original = os.open('/proc/thread-self/ns/net', os.O_RDONLY)
    try:
        if libc.unshare(CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise NetnsError(f'cannot create a network namespace ({os.strerror(err)}): the camera emulator '
                             'tests isolate discovery broadcasts on a loopback-only namespace and need root')
        try:
            _loopback_up()
            yield
        finally:
            if libc.setns(original, CLONE_NEWNET) != 0:
                raise NetnsError(f'cannot return to the original network namespace '
                                 f'({os.strerror(ctypes.get_errno())})')
    finally:
        os.close(original)
