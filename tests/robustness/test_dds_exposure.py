"""Nothing outside the machine reaches the graph unless asked to (issue 11, item 8).

The project's Fast DDS profile (fish_node.dds, config/dds/) keeps every socket of every graph process
on the loopback interface: a real tools/graph sim run (with the recorder and the Foxglove bridge) is
checked socket by socket from /proc/<pid>/fd and /proc/<pid>/net/{udp,udp6,tcp,tcp6}. The same check
finds the sockets on 0.0.0.0 that Fast DDS opens without the profile (rmw's LOCALHOST mode included),
and an opted-in interface (a veth pair in a private network namespace) is the only other address used.
Two "machines" (network namespaces joined by a veth pair) do not see each other's graph by default and
do once both name the interface and the other as peer.
"""

from __future__ import annotations

import ipaddress
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from helpers.graph import child_pids, wait_for
from helpers.ports import free_port

from fish_node import dds

ROOT = Path(__file__).resolve().parents[2]
NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
EMPTY_PROFILE = f'<?xml version="1.0"?><profiles xmlns="{NS["p"]}"/>'


# --- the profile and the policy (no ROS) ------------------------------------------------------------
def test_the_shipped_profiles_are_the_generated_ones():
    for name, (segment, max_message, shm) in dds.PROFILES.items():
        assert (ROOT / 'config' / 'dds' / name).read_text() == \
            dds.profile_xml(segment, max_message, shared_memory=shm), \
            f'config/dds/{name} differs from fish_node.dds.profile_xml: python -m fish_node.dds --write'
    assert dds.profile_settings(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml') == \
        (dds.LARGE_SEGMENT, dds.LARGE_MAX_MESSAGE, True)
    assert dds.profile_settings(ROOT / 'config' / 'dds' / 'fastdds_udp.xml') == \
        (dds.DEFAULT_SEGMENT, 0, False)


def test_the_udp_profile_has_no_shared_memory_and_the_same_confinement():
    root = ET.fromstring(dds.profile_xml(shared_memory=False))
    types = [t.findtext('p:type', None, NS) for t in root.iterfind('.//p:transport_descriptor', NS)]
    assert types == ['UDPv4']
    rtps = root.find('.//p:participant/p:rtps', NS)
    assert [t.text for t in rtps.iterfind('p:userTransports/p:transport_id', NS)] == ['fishrig_udp']
    assert rtps.findtext('p:useBuiltinTransports', None, NS) == 'false'   # rmw adds no SHM either
    allowed = [i.get('name') for i in root.iterfind('.//p:allowlist/p:interface', NS)]
    assert allowed == ['127.0.0.1']


def test_the_profile_allows_loopback_only_and_no_multicast():
    root = ET.fromstring(dds.profile_xml())
    udp = [t for t in root.iterfind('.//p:transport_descriptor', NS)
           if t.findtext('p:type', None, NS) == 'UDPv4']
    assert len(udp) == 1
    allowed = [i.get('name') for i in udp[0].iterfind('p:interfaces/p:allowlist/p:interface', NS)]
    assert allowed == ['127.0.0.1']
    assert udp[0].find('p:interfaceWhiteList', NS) is None        # deprecated in 2.14 (warns at start)
    rtps = root.find('.//p:participant/p:rtps', NS)
    assert rtps.findtext('p:useBuiltinTransports', None, NS) == 'false'
    assert [t.text for t in rtps.iterfind('p:userTransports/p:transport_id', NS)] == \
        ['fishrig_shm', 'fishrig_udp']
    peers = [a.text for a in rtps.iterfind('p:builtin/p:initialPeersList/p:locator/p:udpv4/p:address', NS)]
    assert peers == ['127.0.0.1']
    # a unicast metatraffic locator is given, so Fast DDS adds no default multicast one
    assert rtps.find('p:builtin/p:metatrafficUnicastLocatorList/p:locator/p:udpv4', NS) is not None
    assert rtps.find('p:builtin/p:metatrafficMulticastLocatorList', NS) is None


def test_the_policy_puts_the_profile_in_force_and_keeps_rmw_out():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_LOCALHOST_ONLY': '1',
           'FISHRIG_ROOT': str(ROOT)}
    policy = dds.apply_policy(env)
    assert policy.managed and policy.loopback_only
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(ROOT / 'config' / 'dds' / 'fastdds.xml')
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT' and 'ROS_LOCALHOST_ONLY' not in env
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml'),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'}
    dds.apply_policy(env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF'          # no discovery at all: left alone
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'].endswith('fastdds_large_images.xml')


def test_a_users_own_profile_is_left_alone(tmp_path):
    own = tmp_path / 'mine.xml'
    own.write_text(EMPTY_PROFILE)
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(own), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'FISHRIG_DDS_INTERFACES': 'no-such-interface'}
    before = dict(env)
    policy = dds.apply_policy(env)
    assert not policy.managed and env == before


def test_opting_in_names_interfaces_and_peers(tmp_path, monkeypatch):
    monkeypatch.setattr(dds.tempfile, 'gettempdir', lambda: str(tmp_path))
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml'),
           'FISHRIG_DDS_INTERFACES': 'lo', 'FISHRIG_DDS_PEERS': '127.0.0.2, localhost'}
    policy = dds.apply_policy(env)
    assert policy.managed and not policy.loopback_only
    assert policy.interfaces == ['lo'] and policy.peers == ['127.0.0.2', '127.0.0.1']
    path = Path(env['FASTRTPS_DEFAULT_PROFILES_FILE'])
    assert path.parent == tmp_path / f'fishrig-dds-{os.getuid()}' and dds.is_fishrig_profile(path)
    root = ET.parse(path).getroot()
    assert [i.get('name') for i in root.iterfind('.//p:allowlist/p:interface', NS)] == ['127.0.0.1', 'lo']
    assert [a.text for a in root.iterfind('.//p:initialPeersList/p:locator/p:udpv4/p:address', NS)] == \
        ['127.0.0.1', '127.0.0.2']
    assert dds.profile_settings(path) == (dds.LARGE_SEGMENT, dds.LARGE_MAX_MESSAGE, True)   # from the base
    env2 = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(ROOT / 'config' / 'dds' / 'fastdds_large_images.xml'))
    dds.apply_policy(env2)
    assert env2['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(path)        # the same content, the same file


@pytest.mark.parametrize('env,needle', [
    ({'FISHRIG_DDS_INTERFACES': 'no-such-if0'},
     "FISHRIG_DDS_INTERFACES: no network interface 'no-such-if0'"),
    ({'FISHRIG_DDS_INTERFACES': '::1'}, 'FISHRIG_DDS_INTERFACES: ::1 is not IPv4'),
    ({'FISHRIG_DDS_PEERS': '10.0.0.2'}, 'FISHRIG_DDS_PEERS needs FISHRIG_DDS_INTERFACES'),
    ({'FISHRIG_DDS_INTERFACES': 'lo', 'FISHRIG_DDS_PEERS': 'no-such-host.invalid'},
     "FISHRIG_DDS_PEERS: cannot resolve 'no-such-host.invalid'"),
])
def test_a_bad_opt_in_is_refused_naming_the_variable(env, needle):
    with pytest.raises(dds.DdsConfigError, match=re.escape(needle)):
        dds.apply_policy({'FISHRIG_ROOT': str(ROOT), **env})


def test_show():
    env = {k: v for k, v in os.environ.items() if not k.startswith(('FISHRIG_DDS', 'FASTRTPS'))}
    out = subprocess.run([sys.executable, '-m', 'fish_node.dds', '--show'], capture_output=True,
                         text=True, env={**env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'scope: the loopback interface only' in out.stdout
    assert 'sets ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT' in out.stdout


# --- sockets of real processes -------------------------------------------------------------------------
def _decode(hex_addr):
    ip_hex, port_hex = hex_addr.split(':')
    raw = bytes.fromhex(ip_hex)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
    else:                          # four host-order 32-bit words
        ip = ipaddress.IPv6Address(b''.join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
        if ip.ipv4_mapped:
            ip = ip.ipv4_mapped
    return ip, int(port_hex, 16)


def inet_sockets(pid):
    """[(protocol, local address, port)] of every IPv4/IPv6 socket process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            m = re.fullmatch(r'socket:\[(\d+)\]', os.readlink(f'/proc/{pid}/fd/{fd}'))
        except OSError:
            continue
        if m:
            inodes.add(m.group(1))
    out = []
    for proto in ('udp', 'udp6', 'tcp', 'tcp6'):
        with open(f'/proc/{pid}/net/{proto}') as fh:
            for line in fh.readlines()[1:]:
                fields = line.split()
                if fields[9] in inodes:
                    ip, port = _decode(fields[1])
                    out.append((proto, ip, port))
    return out


def exposed(pids):
    """{pid: [(protocol, address, port)]} of sockets bound to anything but a loopback address."""
    bad = {}
    for pid in pids:
        wrong = [(p, str(ip), port) for p, ip, port in inet_sockets(pid) if not ip.is_loopback]
        if wrong:
            bad[pid] = wrong
    return bad


def _all_on_udp(parent, n):
    """Whether ``parent`` has ``n`` children and each holds a UDP socket (discovery done, data flowing)."""
    try:
        pids = child_pids(parent)
        return len(pids) == n and all(any(proto == 'udp' for proto, _, _ in inet_sockets(p)) for p in pids)
    except OSError:             # a process that is still starting or just went
        return False


@pytest.mark.graph
def test_the_sim_graph_binds_nothing_but_loopback(processes, tmp_path):
    # ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST as the suite sets it and an engineer would: the policy
    # turns it into SYSTEM_DEFAULT in every process, else rmw would add a UDP transport on 0.0.0.0
    port = free_port()
    g = processes.start([str(ROOT / 'tools' / 'graph'), 'sim', '--namespace', '/exposure', '--record',
                         str(tmp_path / 'bag'), '--foxglove', str(port)],
                        env={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, name='tools/graph sim')
    g.wait_for_output('steps=', timeout=90)
    g.wait_for_output('foxglove: serving', timeout=30)
    wait_for(lambda: _all_on_udp(g.proc.pid, 5), 30, 'five graph processes with UDP sockets')
    pids = child_pids(g.proc.pid)
    names = {p: Path(f'/proc/{p}/comm').read_text().strip() for p in pids}
    assert len(pids) == 5, names                     # sim, display, agent, recorder, foxglove
    sockets = {p: inet_sockets(p) for p in pids}
    for p, socks in sockets.items():
        assert any(proto == 'udp' for proto, _, _ in socks), f'{names[p]} holds no UDP socket: {socks}'
    assert any(proto == 'tcp' and pt == port for socks in sockets.values() for proto, _, pt in socks)
    bad = exposed(pids)
    assert not bad, {names[p]: v for p, v in bad.items()}
    if shutil.which('ss'):                           # the same seen by ss, for the record
        ss = subprocess.run(['ss', '-ulpnH'], capture_output=True, text=True).stdout
        ours = [line for line in ss.splitlines() if any(f'pid={p},' in line for p in pids)]
        assert ours and all(re.search(r'\s127\.0\.0\.1:\d+\s', line) for line in ours), '\n'.join(ours)
    g.stop()
    assert g.proc.returncode == 0, g.output[-3000:]


@pytest.mark.graph
def test_without_the_profile_the_same_check_sees_the_network(processes, tmp_path):
    # the situation before: a Fast DDS configuration of the user's own (here an empty profile), rmw's
    # LOCALHOST mode: sockets on 0.0.0.0 (and the machine's address); the check above would fail
    own = tmp_path / 'mine.xml'
    own.write_text(EMPTY_PROFILE)
    node = processes.ros2_run('fish_sim', 'sim_node', '--ros-args', '-r', '__ns:=/exposure_before',
                              env={'FASTRTPS_DEFAULT_PROFILES_FILE': str(own),
                                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    node.wait_for_output('fish_sim ready', timeout=60)
    time.sleep(0.5)
    bad = exposed([node.proc.pid])
    assert bad and any(addr == '0.0.0.0' for _, addr, _ in bad[node.proc.pid]), inet_sockets(node.proc.pid)


@pytest.fixture
def veth_interface():
    """A private network namespace (this thread and its children) with lo and a veth pair, fishrig0
    at 10.254.0.1: the opt-in is tried without touching the machine's own network."""
    from helpers.netns import loopback_netns
    from helpers.sysdeps import ensure
    ensure('iproute2')
    with loopback_netns():
        for cmd in (['ip', 'link', 'add', 'fishrig0', 'type', 'veth', 'peer', 'name', 'fishrig1'],
                    ['ip', 'addr', 'add', '10.254.0.1/24', 'dev', 'fishrig0'],
                    ['ip', 'link', 'set', 'fishrig0', 'up'], ['ip', 'link', 'set', 'fishrig1', 'up']):
            r = subprocess.run(cmd, capture_output=True, text=True)
            assert r.returncode == 0, f'{" ".join(cmd)}: {r.stderr}'
        yield '10.254.0.1'


@pytest.mark.graph
def test_an_opted_in_interface_is_the_only_other_address(veth_interface, tmp_path):
    from helpers.graph import NodeProcess
    runs = {}
    for label, extra in (('default', {}), ('opted in', {'FISHRIG_DDS_INTERFACES': 'fishrig0',
                                                          'TMPDIR': str(tmp_path)})):
        cmd = ['ros2', 'run', 'fish_sim', 'sim_node', '--ros-args', '-r', f'__ns:=/optin{len(runs)}']
        node = NodeProcess(cmd, env=extra, name=f'sim ({label})')
        try:
            node.wait_for_output('fish_sim ready', timeout=60)
            time.sleep(0.5)
            runs[label] = {str(ip) for proto, ip, _ in inet_sockets(node.proc.pid) if proto == 'udp'}
        finally:
            node.stop(signal.SIGINT)
    assert runs['default'] == {'127.0.0.1'}, runs
    assert runs['opted in'] == {'127.0.0.1', veth_interface}, runs


LISTENER = r'''
import sys, time
from fish_node.dds import apply_policy
apply_policy()
import rclpy
from geometry_msgs.msg import PointStamped
rclpy.init()
node = rclpy.create_node('two_machines_listener')
got = []
node.create_subscription(PointStamped, '/two_machines/school/centroid', got.append, 10)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end and len(got) < 20:
    rclpy.spin_once(node, timeout_sec=0.1)
print('received', len(got), flush=True)
'''


@pytest.fixture
def two_machines():
    """Two network namespaces joined by a veth pair, 10.253.0.1 and 10.253.0.2: two machines on one
    lab network, as far as DDS can tell (each has its own loopback and interfaces)."""
    from helpers.sysdeps import ensure
    ensure('iproute2')
    if os.geteuid() != 0:
        raise AssertionError('network namespaces need root (CI runs as root)')
    tag = f'{os.getpid() % 100000}'
    a, b = f'fra{tag}', f'frb{tag}'
    cmds = [['ip', 'netns', 'add', a], ['ip', 'netns', 'add', b],
            ['ip', 'link', 'add', f'fva{tag}', 'type', 'veth', 'peer', 'name', f'fvb{tag}'],
            ['ip', 'link', 'set', f'fva{tag}', 'netns', a], ['ip', 'link', 'set', f'fvb{tag}', 'netns', b],
            ['ip', '-n', a, 'addr', 'add', '10.253.0.1/24', 'dev', f'fva{tag}'],
            ['ip', '-n', b, 'addr', 'add', '10.253.0.2/24', 'dev', f'fvb{tag}']]
    for ns, dev in ((a, 'lo'), (a, f'fva{tag}'), (b, 'lo'), (b, f'fvb{tag}')):
        cmds.append(['ip', '-n', ns, 'link', 'set', dev, 'up'])
    try:
        for cmd in cmds:
            r = subprocess.run(cmd, capture_output=True, text=True)
            assert r.returncode == 0, f'{" ".join(cmd)}: {r.stderr}'
        yield {'a': (a, f'fva{tag}', '10.253.0.1'), 'b': (b, f'fvb{tag}', '10.253.0.2')}
    finally:
        for ns in (a, b):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


@pytest.mark.graph
def test_two_machines_talk_only_when_they_opt_in(two_machines, tmp_path):
    from helpers.graph import NodeProcess
    (ns_a, if_a, ip_a), (ns_b, if_b, ip_b) = two_machines['a'], two_machines['b']
    received = {}
    for mode in ('default', 'opted in'):
        env_a = {'TMPDIR': str(tmp_path)}
        env_b = dict(env_a)
        if mode == 'opted in':
            env_a.update(FISHRIG_DDS_INTERFACES=if_a, FISHRIG_DDS_PEERS=ip_b)
            env_b.update(FISHRIG_DDS_INTERFACES=if_b, FISHRIG_DDS_PEERS=ip_a)
        talker = NodeProcess(['ip', 'netns', 'exec', ns_a, 'env', *[f'{k}={v}' for k, v in env_a.items()],
                              'ros2', 'run', 'fish_sim', 'sim_node', '--ros-args',
                              '-r', '__ns:=/two_machines'], name=f'sim on machine a ({mode})')
        try:
            talker.wait_for_output('fish_sim ready', timeout=60)
            cmd = ['ip', 'netns', 'exec', ns_b, 'env', *[f'{k}={v}' for k, v in env_b.items()],
                   sys.executable, '-c', LISTENER, '8' if mode == 'default' else '30']
            listener = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            m = re.search(r'received (\d+)', listener.stdout)
            assert m, listener.stdout + listener.stderr
            received[mode] = int(m.group(1))
        finally:
            talker.stop(signal.SIGINT)
    assert received['default'] == 0, received           # each machine's graph stays on its loopback
    assert received['opted in'] >= 20, received         # the named interface and peer carry it
