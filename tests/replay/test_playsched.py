"""fishrig_tools.playsched: tools/play's timing, naming and QoS rules, without ROS."""

import pytest

from fishrig_tools import playsched as ps

S = 1_000_000_000


def test_due_times_scale_with_the_rate_and_offset():
    sch = ps.Schedule.for_bag(100 * S, 110 * S, rate=2.0, start_offset_s=4.0)
    assert sch.start_ns == 104 * S and sch.period_s == pytest.approx(3.0)
    assert sch.due(104 * S) == pytest.approx(0.0)
    assert sch.due(110 * S) == pytest.approx(3.0)
    assert sch.due(105 * S) == pytest.approx(0.5)
    assert not sch.plays(103 * S) and sch.plays(104 * S)


def test_loop_passes_follow_each_other_and_the_clock_wraps():
    sch = ps.Schedule.for_bag(0, 10 * S, rate=10.0, loop=True)
    assert sch.due(0, iteration=1) == pytest.approx(1.0)           # pass 2 starts one period later
    assert sch.due(5 * S, iteration=2) == pytest.approx(2.5)
    assert sch.bag_time(0.25) == int(2.5 * S)
    assert sch.bag_time(1.25) == int(2.5 * S)                      # wrapped back to the start
    once = ps.Schedule.for_bag(0, 10 * S, rate=10.0)
    assert once.bag_time(5.0) == 10 * S                            # no loop: holds the end
    assert once.bag_time(-1.0) == 0


def test_one_message_bag_cannot_spin_and_bad_values_are_refused():
    sch = ps.Schedule.for_bag(5 * S, 5 * S, rate=1.0, loop=True)
    assert sch.period_s > 0
    with pytest.raises(ps.UsageError, match='--rate'):
        ps.Schedule.for_bag(0, S, rate=0.0)
    with pytest.raises(ps.UsageError, match='--rate'):
        ps.Schedule.for_bag(0, S, rate=float('nan'))
    with pytest.raises(ps.UsageError, match='past the end'):
        ps.Schedule.for_bag(0, S, start_offset_s=2.0)
    with pytest.raises(ps.UsageError, match='--start-offset'):
        ps.Schedule.for_bag(0, S, start_offset_s=-1.0)


def test_output_names_namespace_remap_and_clock():
    remaps = ps.parse_remaps(['/school/centroid:=old/centroid', '/agent/step:=/elsewhere/step'])
    assert ps.output_name('/agent/action', remaps, '/') == '/agent/action'
    assert ps.output_name('/agent/action', remaps, '/tank1') == '/tank1/agent/action'
    assert ps.output_name('/school/centroid', remaps, '/tank1') == '/tank1/old/centroid'   # relative target
    assert ps.output_name('/school/centroid', remaps, '/') == '/old/centroid'
    assert ps.output_name('/agent/step', remaps, '/tank1') == '/elsewhere/step'           # absolute target
    assert ps.output_name('/clock', {}, '/tank1') == '/clock'
    # what create_publisher gets: relative names, resolved in the player node's namespace
    assert ps.publish_name('/agent/action', remaps) == 'agent/action'
    assert ps.publish_name('/school/centroid', remaps) == 'old/centroid'
    assert ps.publish_name('/agent/step', remaps) == '/elsewhere/step'
    assert ps.publish_name('/clock', remaps) == '/clock'
    assert ps.check_namespace('tank1/') == '/tank1' and ps.check_namespace('') == '/'
    for bad in ('no_separator', '/a:=', ':=b', '/a:=b c'):
        with pytest.raises(ps.UsageError, match='--remap'):
            ps.parse_remaps([bad])
    with pytest.raises(ps.UsageError, match='--namespace'):
        ps.check_namespace('tank 1')


def test_topic_selection():
    topics = ['/agent/step', '/camera/image_raw', '/school/centroid', '/rosout']
    assert ps.select_topics(topics) == sorted(topics)
    assert ps.select_topics(topics, only=['/agent/step', 'school/centroid']) == \
        ['/agent/step', '/school/centroid']
    assert ps.select_topics(topics, exclude='^/(rosout|camera)') == ['/agent/step', '/school/centroid']
    with pytest.raises(ps.UsageError, match='not in the bag: /nope'):
        ps.select_topics(topics, only=['/nope'])
    with pytest.raises(ps.UsageError, match='--exclude'):
        ps.select_topics(topics, exclude='(')


def test_replay_qos_from_recorded_offers():
    rel_tl = {'reliability': 'reliable', 'durability': 'transient_local', 'depth': 1}
    be_vol = {'reliability': 'best_effort', 'durability': 'volatile', 'depth': 5}
    assert ps.replay_qos([rel_tl]) == {'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                                       'durability': 'transient_local'}
    assert ps.replay_qos([be_vol])['reliability'] == 'best_effort'
    mixed = ps.replay_qos([rel_tl, be_vol])
    assert mixed == {'history': 'keep_last', 'depth': 5, 'reliability': 'reliable', 'durability': 'volatile'}
    assert ps.replay_qos([])['depth'] == 10
    # a depth floor for reliable volatile topics only (transient local: what late joiners get)
    assert ps.replay_qos([{'reliability': 'reliable', 'durability': 'volatile', 'depth': 10}],
                         min_depth=100)['depth'] == 100
    assert ps.replay_qos([rel_tl], min_depth=100)['depth'] == 1
    assert ps.replay_qos([be_vol], min_depth=100)['depth'] == 5


def test_timing_summary():
    s = ps.timing_summary([0.001] * 98 + [0.010, 0.020], 10 * S, 1.0)
    assert s['error_p50_ms'] == pytest.approx(1.0) and s['error_max_ms'] == pytest.approx(20.0)
    assert 1.0 < s['error_p99_ms'] < 20.0 and s['achieved_rate'] == pytest.approx(10.0)
    assert ps.percentile([3, 1, 2], 50) == 2
