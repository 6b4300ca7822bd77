"""fishrig_tools.bagio: project types registered from the .msg files, bag round trips, truncated bags."""

import math
import re
from pathlib import Path

import pytest
from helpers.testpub import expected_agent_step

from fishrig_tools import bagio, synthbag

STEP = 'fish_msgs/msg/AgentStep'


def msg_fields(path):
    names = []
    for line in Path(path).read_text().splitlines():
        line = line.split('#', 1)[0].strip()
        if line and '=' not in line.split()[-1]:
            names.append(line.split()[1])
    return names


def build(store, values, typename=STEP):
    cls = store.types[typename]
    fields = {}
    for name, desc in store.fielddefs[typename][1]:
        v = values[name]
        if isinstance(v, dict):
            fields[name] = build(store, v, desc[1])   # (Nodetype.NAME, 'pkg/msg/Type')
        else:
            fields[name] = v
    return cls(**fields)


def as_dict(msg):
    if hasattr(msg, '__dataclass_fields__'):
        return {k: as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != '__msgtype__'}
    return msg


def assert_same(got, want, path=''):
    if isinstance(want, dict):
        for k, v in want.items():
            assert_same(got[k], v, f'{path}{k}.')
    elif isinstance(want, float) and math.isnan(want):
        assert math.isnan(got), path
    else:
        assert got == pytest.approx(want, rel=1e-7) if isinstance(want, float) else got == want, path


def test_agent_step_registered_from_msg_file_not_hand_copied():
    store = bagio.project_typestore()
    share = bagio.interface_dir('fish_msgs')
    fields = [name for name, _ in store.fielddefs[STEP][1]]
    assert fields == msg_fields(share / 'msg' / 'AgentStep.msg')
    src = Path(bagio.__file__).read_text()
    assert 'x_virtual' not in src and 'episode_step' not in src   # no copy of the definition in the tool


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_agent_step_round_trips_through_a_bag(tmp_path, storage):
    store = bagio.project_typestore()
    msgs = [('/agent/step', STEP, 10**9 * (i + 1), build(store, expected_agent_step(i))) for i in range(50)]
    bag = bagio.write_synthetic_bag(tmp_path / 'bag', msgs, storage=storage, custom_data={'k': 'v'})
    got = bagio.read_bag(bag)
    assert not got.truncated and got.message_count == 50 and got.custom_data == {'k': 'v'}
    assert got.topics() == {'/agent/step': STEP}
    # the bag carries the definition itself (rosbag2 style) and the RIHS01 hash
    conn = got.connections[0]
    assert 'float64 x_virtual' in conn.msgdef and re.fullmatch(r'RIHS01_[0-9a-f]{64}', conn.digest)
    decoded = got.deserialize('/agent/step')
    assert [t for t, _ in decoded] == [10**9 * (i + 1) for i in range(50)]
    for i, (_, m) in enumerate(decoded):
        assert_same(as_dict(m), expected_agent_step(i))


def test_cut_mcap_is_read_up_to_the_last_complete_chunk(tmp_path):
    store = bagio.project_typestore()
    writer = bagio.BagWriter(tmp_path / 'bag', flush_period=-1)
    writer.add_topic('/agent/step', STEP)
    sizes = []
    for i in range(300):
        writer.write('/agent/step', 10**9 * (i + 1),
                     store.serialize_cdr(build(store, expected_agent_step(i)), STEP))
        if i % 100 == 99:
            writer.flush()              # closes a chunk: what a hard kill keeps
            sizes.append(writer.writer.storage.bio.tell())
    mcap = tmp_path / 'bag' / 'bag.mcap'
    # as a SIGKILL leaves it: no metadata.yaml, no summary; cut inside the third chunk
    data = mcap.read_bytes()[:sizes[1] + (sizes[2] - sizes[1]) // 2]
    writer.writer.storage.bio.close()
    mcap.write_bytes(data)
    got = bagio.read_bag(tmp_path / 'bag')
    assert got.truncated
    assert got.note.startswith('bag truncated: read 200 messages up to t=199.000 s')
    steps = got.deserialize('/agent/step')
    assert len(steps) == 200
    assert_same(as_dict(steps[-1][1]), expected_agent_step(199))


def test_not_a_bag_and_empty_mcap_are_clear_errors(tmp_path):
    (tmp_path / 'notes').mkdir()
    (tmp_path / 'notes' / 'a.txt').write_text('x')
    with pytest.raises(bagio.BagError, match='not a rosbag2 bag'):
        bagio.read_bag(tmp_path / 'notes')
    (tmp_path / 'cut').mkdir()
    (tmp_path / 'cut' / 'cut.mcap').write_bytes(b'')
    with pytest.raises(bagio.BagError, match='empty'):
        bagio.read_bag(tmp_path / 'cut')
    with pytest.raises(bagio.BagError, match='no such file'):
        bagio.read_bag(tmp_path / 'missing')


def test_repair_drops_the_empty_part_a_recorder_killed_at_its_start_left(tmp_path):
    # found by a dense soak (issue 23): the recorder was killed right after its restart, before its new
    # part had its MCAP header; every later restart refused the bag ('cannot repair ... empty') for good
    store = bagio.project_typestore()
    msgs = [('/agent/step', STEP, 10**9 * (i + 1), build(store, expected_agent_step(i))) for i in range(5)]
    bag = bagio.write_synthetic_bag(tmp_path / 'bag', msgs)
    (bag / f'{bagio.PART_PREFIX}0').mkdir()
    (bag / f'{bagio.PART_PREFIX}0' / f'{bagio.PART_PREFIX}0.mcap').write_bytes(b'')
    said = []
    bagio.repair_bag(bag, log=said.append)
    assert not (bag / f'{bagio.PART_PREFIX}0').exists() and any('empty' in line for line in said)
    assert bagio.read_bag(bag).message_count == 5


def test_adapt_qos_like_rosbag2():
    rel_tl = {'reliability': 'reliable', 'durability': 'transient_local'}
    be_vol = {'reliability': 'best_effort', 'durability': 'volatile'}
    assert bagio.adapt_qos([rel_tl]) == {'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable',
                                         'durability': 'transient_local'}
    mixed = bagio.adapt_qos([rel_tl, be_vol])
    assert mixed['reliability'] == 'best_effort' and mixed['durability'] == 'volatile'


def test_select_topic_excludes_images_unless_asked():
    from fishrig_tools.record import select_topic
    assert select_topic('/school/centroid', 'geometry_msgs/msg/PointStamped', set(), False, None)
    assert not select_topic('/camera/image_raw', 'sensor_msgs/msg/Image', set(), False, None)
    assert select_topic('/camera/image_raw', 'sensor_msgs/msg/Image', set(), True, None)
    assert select_topic('/camera/image_raw', 'sensor_msgs/msg/Image', {'/camera/image_raw'}, False, None)
    assert not select_topic('/school/centroid', 'geometry_msgs/msg/PointStamped', {'/agent/step'},
                            False, None)
    assert not select_topic('/rosout', 'rcl_interfaces/msg/Log', set(), False, '^/rosout$')


def test_synthetic_graph_bag_has_the_graph_topics(tmp_path):
    d = synthbag.alternating_direction(20, 5)
    bag = synthbag.make_graph_bag(tmp_path / 'g', [0.5] * 20, d, centroid_hz=10, virtual_hz=20)
    got = bagio.read_bag(bag)
    counts = {c.topic: c.count for c in got.connections}
    assert counts == {'/school/centroid': 200, '/virtual/centroid': 400, '/agent/step': 20,
                      '/agent/action': 20, '/agent/reward': 20}
