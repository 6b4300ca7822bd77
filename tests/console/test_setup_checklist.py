"""The Run tab's set-up checklist (fish_console.setup_checklist, no ROS): what is missing, where it is
made, and the reason the Run controls that need a set-up rig are disabled."""

from fish_console.setup_checklist import checklist
from fish_core import topics

FILES = {'background_file': 'config/rig/background.png', 'lut_file': 'config/rig/classifier_lut.npz',
         'calibration_file': 'config/rig/calibration.yaml'}
LIVE = {topics.CAMERA_IMAGE: 0.1, topics.SCHOOL_CENTROID: 0.2, topics.VIRTUAL_CENTROID: 0.1,
        topics.AGENT_STEP: 0.5}


def by_key(result):
    return {i['key']: i for i in result['items']}


def test_a_rig_with_nothing_set_up_says_what_is_missing_and_where_it_is_made():
    got = checklist({topics.CAMERA_IMAGE: 0.1}, FILES, exists=lambda p: False)
    items = by_key(got)
    assert list(items) == ['camera', 'background', 'classifier', 'calibration', 'tracking', 'display',
                           'agent']
    assert items['camera']['ok'] and not got['ready']
    bg = items['background']
    assert not bg['ok'] and bg['panel'] == 'setup-bg'
    assert 'config/rig/background.png' in bg['detail'] and 'tools/background' in bg['detail']
    assert "console's Set-up tab" in bg['detail']
    cls, cal = items['classifier'], items['calibration']
    assert cls['panel'] == 'setup-cls' and 'tools/train_classifier' in cls['detail']
    assert cal['panel'] == 'setup-cal' and 'tools/calibrate' in cal['detail']
    assert 'no agent/step yet' in items['agent']['detail']
    assert got['blocked'] == ('set the rig up first: background, classifier, calibration, display drawing, '
                              'agent stepping')


def test_a_set_up_rig_is_ready_even_before_fish_are_found():
    got = checklist({**LIVE, topics.SCHOOL_CENTROID: None}, FILES, exists=lambda p: True)
    assert got['ready'] and got['blocked'] is None
    assert not by_key(got)['tracking']['ok']          # said, but no set-up problem: not blocking


def test_stale_topics_unconfigured_files_and_a_silent_tracker():
    got = checklist({**LIVE, topics.CAMERA_IMAGE: 42.0}, {'lut_file': '', 'calibration_file': ''},
                    exists=lambda p: True)
    items = by_key(got)
    assert not items['camera']['ok'] and 'nothing for 42 s' in items['camera']['detail']
    assert not items['background']['ok'] and 'names no background_file' in items['background']['detail']
    assert items['classifier']['ok'] and 'every foreground pixel' in items['classifier']['detail']
    assert items['calibration']['ok']
    silent = by_key(checklist(LIVE, {}, tracker_known=False))
    assert not silent['background']['ok']
    assert 'fish_tracker has not answered' in silent['background']['detail']


def test_a_calibration_of_another_frame_size_is_not_this_rigs():
    got = by_key(checklist(LIVE, FILES, exists=lambda p: True, calibration_size=(640, 540),
                           camera_size=(1280, 1080)))['calibration']
    assert not got['ok'] and 'measured at 640x540, the camera gives 1280x1080' in got['detail']
    assert by_key(checklist(LIVE, FILES, exists=lambda p: True, calibration_size=(640, 540),
                            camera_size=(640, 540)))['calibration']['ok']


def test_a_display_showing_no_fish_just_now_is_still_drawing():
    quiet = {**LIVE, topics.VIRTUAL_CENTROID: 30.0}
    assert not by_key(checklist(quiet, FILES, exists=lambda p: True))['display']['ok']
    got = by_key(checklist(quiet, FILES, exists=lambda p: True, nodes={'virtual_fish_display': True}))
    assert got['display']['ok'] and 'no virtual fish shown now' in got['display']['detail']
    headless = by_key(checklist({**quiet, topics.DISPLAY_IMAGE: 0.1}, FILES, exists=lambda p: True))
    assert headless['display']['ok']


def test_a_running_agent_waiting_for_fish_does_not_block_the_controls():
    quiet = {**LIVE, topics.AGENT_STEP: 20.0, topics.SCHOOL_CENTROID: None}
    got = checklist(quiet, FILES, exists=lambda p: True, nodes={'q_agent': True})
    assert got['ready'] and not by_key(got)['agent']['ok']
    assert checklist(quiet, FILES, exists=lambda p: True)['blocked'] == 'set the rig up first: agent stepping'
