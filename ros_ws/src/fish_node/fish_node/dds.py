"""Nothing outside the machine reaches the graph unless asked to: the Fast DDS profile in force.

This runtime's Fast DDS (2.14, from the ros-jazzy wheels) has no security plugins, and by default it
binds every participant's UDP sockets to all interfaces (``0.0.0.0`` and the machine's address),
even with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: in that mode rmw_fastrtps (Jazzy) replaces
the transports by its own shared-memory and UDPv4 transports, the UDP one without an interface
allow-list, and appends them to any the XML profile gives. So the confinement is a profile of ours
and the range is set so that rmw leaves the transports alone:

- ``config/dds/fastdds.xml`` (the default) and ``config/dds/fastdds_large_images.xml`` (the same with a
  32 MB shared-memory segment for camera-sized frames; the image configurations use it): shared
  memory plus UDPv4 allowed on 127.0.0.1 only, discovery by unicast to 127.0.0.1 (no multicast),
  ``maxInitialPeersRange`` 32 as rmw's LOCALHOST mode; ``config/dds/fastdds_udp.xml``, UDPv4 on
  127.0.0.1 alone (no shared memory), for the centroid-only ``sim`` graph, whose processes are
  restarted often by a soak: Fast DDS 2.14's shared memory can leave a participant that restarts
  on the port of a SIGKILLed one deaf (it re-creates the port while the others keep writing into
  the old one, eProsima/Fast-DDS#5053), a UDP port has no such state; small messages lose nothing
  by it. All three are written by :func:`profile_xml` (``python -m fish_node.dds --write``
  regenerates them; a test keeps them equal).
- :func:`apply_policy` runs in every fishrig process before ``rclpy.init`` (``fish_node.run``, the
  tools, the test suite): no ``FASTRTPS_DEFAULT_PROFILES_FILE`` -> the default profile; a fishrig
  profile in force -> ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (and the deprecated
  ``ROS_LOCALHOST_ONLY=1``) become ``SYSTEM_DEFAULT``, so rmw adds no unrestricted transport (the
  profile does the localhost discovery itself and talks to participants in LOCALHOST mode as usual);
  any other profile file is the user's own Fast DDS configuration and is left alone, as is the range.
- A multi-machine rig opts in by naming its interfaces and peers: ``FISHRIG_DDS_INTERFACES`` (names
  or addresses, e.g. ``eth1``) and ``FISHRIG_DDS_PEERS`` (addresses or host names of the other
  machines). The process then uses a profile derived from the one in force (same segment size) that
  also allows those interfaces and discovers those peers by unicast (still no multicast), written
  once per content under ``$TMPDIR/fishrig-dds-<uid>/``. What that exposes: see README.md
  ("Network exposure") and docs/architecture.md ("Several tanks").

No rclpy import here: plain environment and file handling (a test runs it without ROS).
"""

from __future__ import annotations

import hashlib
import ipaddress
import os
import re
import socket
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ENV_PROFILE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
ENV_RANGE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
ENV_LOCALHOST_ONLY = 'ROS_LOCALHOST_ONLY'
ENV_INTERFACES = 'FISHRIG_DDS_INTERFACES'
ENV_PEERS = 'FISHRIG_DDS_PEERS'
#: every profile written by profile_xml carries this marker (an XML comment)
MARKER = 'fishrig-dds-profile'
LOOPBACK = '127.0.0.1'
DEFAULT_SEGMENT = 0                     # 0: Fast DDS's default shared-memory segment (512 KB)
LARGE_SEGMENT = 32 * 1024 * 1024        # camera frames (1280x1080 bgr8, 4 MB) through shared memory
LARGE_MAX_MESSAGE = 16 * 1024 * 1024
MAX_INITIAL_PEERS_RANGE = 32            # participants per host reached by discovery (rmw LOCALHOST: 32)
#: shipped profile -> (shared-memory segment size, maxMessageSize, shared memory on)
PROFILES = {'fastdds.xml': (DEFAULT_SEGMENT, 0, True),
            'fastdds_large_images.xml': (LARGE_SEGMENT, LARGE_MAX_MESSAGE, True),
            'fastdds_udp.xml': (DEFAULT_SEGMENT, 0, False)}


class DdsConfigError(ValueError):
    """A FISHRIG_DDS_* setting that cannot be used (the message names the variable)."""


@dataclass
class Policy:
    """What :func:`apply_policy` put in force."""
    profile: str
    managed: bool                       # a fishrig profile (False: the user's own Fast DDS XML)
    interfaces: list[str] = field(default_factory=list)     # beyond loopback (opt-in)
    peers: list[str] = field(default_factory=list)
    changed: dict[str, str | None] = field(default_factory=dict)

    @property
    def loopback_only(self) -> bool:
        return self.managed and not self.interfaces


def profiles_dir() -> Path:
    """config/dds of the checkout: $FISHRIG_ROOT, else the checkout this (symlink-installed) file is in."""
    root = os.environ.get('FISHRIG_ROOT')
    if root and (Path(root) / 'config' / 'dds').is_dir():
        return Path(root) / 'config' / 'dds'
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / 'config' / 'dds').is_dir() and (parent / 'ros_ws').is_dir():
            return parent / 'config' / 'dds'
    return Path(root or os.getcwd()) / 'config' / 'dds'


def default_profile() -> Path:
    return profiles_dir() / 'fastdds.xml'


def large_images_profile() -> Path:
    return profiles_dir() / 'fastdds_large_images.xml'


def udp_profile() -> Path:
    return profiles_dir() / 'fastdds_udp.xml'


# --- the profile ---------------------------------------------------------------------------------
def profile_xml(segment_size: int = DEFAULT_SEGMENT, max_message_size: int = 0,
                interfaces: tuple[str, ...] | list[str] = (), peers: tuple[str, ...] | list[str] = (),
                shared_memory: bool = True) -> str:
    """The Fast DDS XML profile: shared memory (unless ``shared_memory`` is False) + UDPv4 allowed on
    loopback and ``interfaces`` only, discovery by unicast to loopback and ``peers`` (addresses), no
    multicast."""
    allowed = [LOOPBACK] + [i for i in interfaces if i != LOOPBACK]
    peer_list = [LOOPBACK] + [p for p in peers if p != LOOPBACK]
    scope = 'this machine only' if not interfaces else 'loopback and ' + ', '.join(interfaces)
    shm = ['      <transport_id>fishrig_shm</transport_id>', '      <type>SHM</type>']
    if segment_size:
        shm.append(f'      <segment_size>{int(segment_size)}</segment_size>')
    if max_message_size:
        shm.append(f'      <maxMessageSize>{int(max_message_size)}</maxMessageSize>')
    allow = '\n'.join(f'          <interface name="{_xml(i)}"/>' for i in allowed)
    peer_xml = '\n'.join(f'          <locator><udpv4><address>{_xml(p)}</address></udpv4></locator>'
                         for p in peer_list)
    size_note = (f'{segment_size // (1024 * 1024)} MB shared-memory segment: camera-sized frames stay in\n'
                 '     shared memory (with the default 512 KB they go out as UDP fragments and best-effort\n'
                 '     frames are lost)' if segment_size else "Fast DDS's default shared-memory segment")
    if not shared_memory:
        size_note = ('No shared memory: a participant restarted after a SIGKILL cannot be left deaf by\n'
                     "     a stale shared-memory port (Fast DDS 2.14); for small messages, not camera frames")
    transports = (['fishrig_shm'] if shared_memory else []) + ['fishrig_udp']
    shm_descriptor = ('    <transport_descriptor>\n' + '\n'.join(shm) + '\n    </transport_descriptor>\n'
                      if shared_memory else '')
    channels = ('Shared memory between the processes of this machine plus UDPv4' if shared_memory
                else 'UDPv4 only (no shared memory)')
    user_transports = '\n'.join(f'        <transport_id>{t}</transport_id>' for t in transports)
    return f'''<?xml version="1.0" encoding="UTF-8" ?>
<!-- {MARKER}: written by fish_node.dds.profile_xml (python -m fish_node.dds), do not edit by hand.
     Scope: {scope}. {channels} on
     {", ".join(allowed)} only: every socket is bound to those addresses, never to 0.0.0.0.
     Discovery: unicast to {", ".join(peer_list)} (participant ports up to {MAX_INITIAL_PEERS_RANGE} per
     host), no multicast.
     {size_note}.
     fishrig processes set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST to SYSTEM_DEFAULT when this profile
     is in force (in LOCALHOST mode rmw_fastrtps adds its own UDP transport bound to all interfaces). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
{shm_descriptor}    <transport_descriptor>
      <transport_id>fishrig_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>{MAX_INITIAL_PEERS_RANGE}</maxInitialPeersRange>
      <interfaces>
        <allowlist>
{allow}
        </allowlist>
      </interfaces>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="fishrig_participant" is_default_profile="true">
    <rtps>
      <userTransports>
{user_transports}
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <!-- a unicast locator of any address: no default multicast locator; Fast DDS puts the
             allowed addresses in -->
        <metatrafficUnicastLocatorList>
          <locator><udpv4/></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
{peer_xml}
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
'''


def _xml(text: str) -> str:
    return text.replace('&', '&amp;').replace('<', '&lt;').replace('>', '&gt;').replace('"', '&quot;')


def is_fishrig_profile(path: str | os.PathLike[str]) -> bool:
    try:
        with open(path, 'rb') as fh:
            return MARKER.encode() in fh.read(512)
    except OSError:
        return False


def profile_settings(path: str | os.PathLike[str]) -> tuple[int, int, bool]:
    """(segment_size, maxMessageSize, shared memory on) of a fishrig profile (sizes 0: default)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return DEFAULT_SEGMENT, 0, True
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    shm = root.find('.//p:transport_descriptor[p:type="SHM"]', ns)
    seg = root.find('.//p:transport_descriptor[p:type="SHM"]/p:segment_size', ns)
    msg = root.find('.//p:transport_descriptor[p:type="SHM"]/p:maxMessageSize', ns)
    return (int(seg.text) if seg is not None and seg.text else DEFAULT_SEGMENT,
            int(msg.text) if msg is not None and msg.text else 0, shm is not None)


# --- the opt-in --------------------------------------------------------------------------------
def split_list(text: str | None) -> list[str]:
    return [w for w in re.split(r'[\s,;]+', text or '') if w]


def check_interfaces(names: list[str]) -> list[str]:
    """Interface names or IPv4 addresses; a name must exist here, an address must be IPv4."""
    known = {name for _, name in socket.if_nameindex()}
    out = []
    for name in names:
        try:
            addr = ipaddress.ip_address(name)
        except ValueError:
            if name not in known:
                raise DdsConfigError(f'{ENV_INTERFACES}: no network interface {name!r} on this machine '
                                     f'(have: {", ".join(sorted(known))}); give a name or an IPv4 address')
            out.append(name)
            continue
        if addr.version != 4:
            raise DdsConfigError(f'{ENV_INTERFACES}: {name} is not IPv4 (the profile uses UDPv4 only)')
        out.append(str(addr))
    return out


def resolve_peers(peers: list[str]) -> list[str]:
    """Peer host names or addresses -> IPv4 addresses (a name that does not resolve is an error)."""
    out = []
    for peer in peers:
        try:
            addr = ipaddress.ip_address(peer)
            if addr.version != 4:
                raise DdsConfigError(f'{ENV_PEERS}: {peer} is not IPv4 (the profile uses UDPv4 only)')
            out.append(str(addr))
        except ValueError:
            try:
                out.append(socket.gethostbyname(peer))
            except OSError as err:
                raise DdsConfigError(f'{ENV_PEERS}: cannot resolve {peer!r}: {err}') from None
    return out


def network_profile(base: str | os.PathLike[str], interfaces: list[str], peers: list[str]) -> Path:
    """Write (once per content) the opt-in profile derived from ``base`` and return its path."""
    segment, max_message, shared_memory = profile_settings(base)
    text = profile_xml(segment, max_message, interfaces, peers, shared_memory)
    folder = Path(tempfile.gettempdir()) / f'fishrig-dds-{os.getuid()}'
    folder.mkdir(mode=0o700, exist_ok=True)
    if folder.stat().st_uid != os.getuid():
        raise DdsConfigError(f'{folder} belongs to another user; cannot write the DDS profile there')
    path = folder / f'fastdds-{hashlib.sha256(text.encode()).hexdigest()[:16]}.xml'
    if not path.is_file() or path.read_text() != text:
        fd, tmp = tempfile.mkstemp(prefix='.' + path.name + '.', dir=folder)   # atomic: others read it
        with os.fdopen(fd, 'w') as fh:
            fh.write(text)
        os.replace(tmp, path)
    return path


# --- the policy ----------------------------------------------------------------------------------
def apply_policy(environ=None) -> Policy:
    """Put the graph's DDS configuration in force in ``environ`` (default ``os.environ``) before
    rclpy.init; returns what it did. Raises :class:`DdsConfigError` for a bad FISHRIG_DDS_* value."""
    env = os.environ if environ is None else environ
    changed: dict[str, str | None] = {}

    def put(name, value):
        if env.get(name) != value:
            changed[name] = value
            if value is None:
                env.pop(name, None)
            else:
                env[name] = value

    profile = env.get(ENV_PROFILE) or str(default_profile())
    if not is_fishrig_profile(profile):
        return Policy(profile, False)           # the user's own Fast DDS configuration (or none found)
    interfaces = check_interfaces(split_list(env.get(ENV_INTERFACES)))
    peers = resolve_peers(split_list(env.get(ENV_PEERS)))
    if peers and not interfaces:
        raise DdsConfigError(f'{ENV_PEERS} needs {ENV_INTERFACES}: the interface the peers are reached on '
                             '(without it the graph stays on loopback and cannot reach them)')
    if interfaces or peers:
        profile = str(network_profile(profile, interfaces, peers))
    put(ENV_PROFILE, profile)
    if env.get(ENV_RANGE, '').upper() == 'LOCALHOST':
        put(ENV_RANGE, 'SYSTEM_DEFAULT')
    if env.get(ENV_LOCALHOST_ONLY) is not None:
        put(ENV_LOCALHOST_ONLY, None)
    return Policy(profile, True, interfaces, peers, changed)


def main(argv=None) -> int:
    """``python -m fish_node.dds [--write | --show]``: regenerate config/dds/*.xml, or print what
    the current environment puts in force."""
    args = sys.argv[1:] if argv is None else argv
    if args == ['--write']:
        for name, (segment, max_message, shared_memory) in PROFILES.items():
            path = profiles_dir() / name
            path.write_text(profile_xml(segment, max_message, shared_memory=shared_memory))
            print(f'wrote {path}')
        return 0
    if args in ([], ['--show']):
        try:
            policy = apply_policy(dict(os.environ))
        except DdsConfigError as err:
            print(f'fish_node.dds: {err}', file=sys.stderr)
            return 2
        print(f'profile: {policy.profile}')
        if not policy.managed:
            scope = 'not managed by fishrig (your own Fast DDS profile)'
        elif policy.loopback_only:
            scope = 'the loopback interface only'
        else:
            scope = 'loopback + ' + ', '.join(policy.interfaces)
        print(f'scope: {scope}')
        if policy.peers:
            print(f'peers: {", ".join(policy.peers)}')
        for name, value in policy.changed.items():
            print(f'sets {name}={value if value is not None else "(unset)"}')
        return 0
    print(main.__doc__, file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
