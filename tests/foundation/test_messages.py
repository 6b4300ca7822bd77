"""fish_msgs: a message crosses real DDS between two `ros2 run` processes intact, and round-trips a bag."""

import json
import math
import random

import pytest

STEP_TYPE = 'fish_msgs/msg/AgentStep'


def random_step(seed):
    """An AgentStep with every field set to a distinct, non-default value."""
    rng = random.Random(seed)
    return {
        'header': {'stamp': {'sec': rng.randrange(1, 10**6), 'nanosec': rng.randrange(10**9)},
                   'frame_id': 'viewport'},
        'step': rng.randrange(1, 2**40), 'episode_step': rng.randrange(1, 10**6), 'mode': 'stay_at_edge',
        'direction': -1, 'num_cells': 10, 'w_real': 3, 'w_virtual': 7, 'action': -2, 'action_absolute': 2,
        'w_target': 5, 'x_target': 0.45, 'y_target': rng.random(), 'reward': 0.25, 'epsilon': 0.5,
        'learned': True, 'x_real': rng.random(), 'y_real': rng.random(), 'x_virtual': rng.random(),
        'y_virtual': rng.random(), 'q_max': -rng.random() * 3,
    }


def test_agent_step_message_definition_covers_every_field():
    from fish_msgs.msg import AgentStep

    assert set(AgentStep.get_fields_and_field_types()) == set(random_step(0))


def test_the_step_record_table_is_the_message_definition():
    """fish_core.agent_step's table, the generated class, AgentStep.msg and the agent's StepRecord agree."""
    from dataclasses import fields
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory

    from fish_core import agent_step
    from fish_msgs.msg import AgentStep
    from q_agent.agent_core import StepRecord

    generated = list(AgentStep.get_fields_and_field_types().items())
    assert generated[0] == ('header', 'std_msgs/Header')
    assert list(agent_step.FIELD_TYPES) == generated[1:]
    msg_file = Path(get_package_share_directory('fish_msgs')) / 'msg' / 'AgentStep.msg'
    declared = [line.split('#', 1)[0].split()[1] for line in msg_file.read_text().splitlines()
                if line.split('#', 1)[0].strip()]
    assert declared == ['header', *agent_step.FIELDS]
    assert set(agent_step.FIELDS) <= {f.name for f in fields(StepRecord)}


def test_a_step_record_round_trips_through_the_message():
    from types import SimpleNamespace

    from fish_core import agent_step
    from fish_msgs.msg import AgentStep

    values = random_step(2)
    del values['header']
    record = SimpleNamespace(stamp=12.5, **values)
    msg = agent_step.to_message(record, AgentStep())
    stamp = msg.header.stamp
    assert (stamp.sec, stamp.nanosec, msg.header.frame_id) == (12, 500_000_000, 'viewport')
    got = agent_step.from_message(msg)
    assert list(got) == list(agent_step.FIELDS)
    for key, value in values.items():    # float32 fields carry float32 precision
        assert got[key] == (pytest.approx(value, rel=1e-6) if isinstance(value, float) else value), key
    centroid_stamp = AgentStep().header.stamp
    centroid_stamp.sec, centroid_stamp.nanosec = 3, 7
    msg = agent_step.to_message(record, AgentStep(), centroid_stamp)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 7)


def test_message_arrives_intact_between_two_ros2_run_processes(processes):
    sent = random_step(1)
    echo = processes.ros2_run('fish_msgs', 'msg_tool', 'echo', '/fishrig_test/step', STEP_TYPE,
                              '--count', '1', '--timeout', '60')
    pub = processes.ros2_run('fish_msgs', 'msg_tool', 'pub', '/fishrig_test/step', STEP_TYPE,
                             json.dumps(sent), '--rate', '5')
    assert echo.proc.wait(60) == 0, echo.output
    pub.stop()
    received = json.loads(echo.output.strip().splitlines()[-1])
    for key, value in sent.items():
        if isinstance(value, float):
            # float32 fields carry float32 precision; float64 fields are exact
            assert received[key] == pytest.approx(value, rel=1e-6), key
        else:
            assert received[key] == value, key


def test_agent_step_round_trips_through_a_rosbags_bag(tmp_path):
    from pathlib import Path

    from ament_index_python.packages import get_package_share_directory
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    share = Path(get_package_share_directory('fish_msgs'))
    msg_file = share / 'msg' / 'AgentStep.msg'
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msg_file.read_text(), STEP_TYPE))
    AgentStep = store.types[STEP_TYPE]
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']

    values = [random_step(seed) for seed in range(5)]
    values[2]['x_virtual'] = math.nan

    def build(v):
        fields = dict(v)
        h = fields.pop('header')
        return AgentStep(header=Header(stamp=Time(**h['stamp']), frame_id=h['frame_id']), **fields)

    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/agent/step', STEP_TYPE, typestore=store)
        for i, v in enumerate(values):
            writer.write(conn, i * 10**9, store.serialize_cdr(build(v), STEP_TYPE))

    with Reader(bag) as reader:
        got = [store.deserialize_cdr(raw, conn.msgtype) for conn, _, raw in reader.messages()]
    assert len(got) == len(values)
    for msg, v in zip(got, values):
        assert msg.header.stamp.sec == v['header']['stamp']['sec'] and msg.header.frame_id == 'viewport'
        for key, value in v.items():
            if key == 'header':
                continue
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(getattr(msg, key))
            elif isinstance(value, float):
                assert getattr(msg, key) == pytest.approx(value, rel=1e-6), key
            else:
                assert getattr(msg, key) == value, key

    # The same bytes decode with rclpy's generated type (the definitions agree).
    from rclpy.serialization import deserialize_message

    from fish_msgs.msg import AgentStep as RclpyStep
    raw = store.serialize_cdr(build(values[0]), STEP_TYPE)
    native = deserialize_message(bytes(raw), RclpyStep)
    assert native.step == values[0]['step'] and native.mode == values[0]['mode']
