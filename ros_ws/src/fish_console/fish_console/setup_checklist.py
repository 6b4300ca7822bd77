"""The rig's set-up checklist on the Run tab (no rclpy): camera frames arriving, the tracker's
background, classifier and calibration files, the display drawing, the agent stepping. Each item says
what is missing and which Set-up panel (or tool) makes it; ``blocked`` is the reason the Run controls
that need a set-up rig are disabled (None once everything is there)."""

from __future__ import annotations

import os
from collections.abc import Callable

from fish_core import topics
from fish_core.paths import resolve_path
from fish_core.setup_files import SETUP_FILES, missing_message

FRESH = 5.0     # s: a topic whose newest message is older is "not arriving"


def _arriving(ages: dict, topic: str) -> float | None:
    age = ages.get(topic)
    return age if age is not None and age <= FRESH else None


def _live_item(key: str, label: str, ages: dict, topic: str, missing: str) -> dict:
    age = _arriving(ages, topic)
    if age is not None:
        return {'key': key, 'label': label, 'ok': True, 'detail': f'{topic} arriving'}
    seen = ages.get(topic)
    detail = (f'{topic}: nothing for {seen:.0f} s; {missing}' if seen is not None
              else f'no {topic} yet; {missing}')
    return {'key': key, 'label': label, 'ok': False, 'detail': detail}


def _file_item(spec, path: str, exists: Callable[[str], bool]) -> dict:
    item = {'key': spec.what, 'label': spec.what, 'panel': spec.panel}
    if not path:
        if spec.param == 'background_file':
            return {**item, 'ok': False, 'detail': 'the tracker names no background_file'}
        used = 'every foreground pixel is a real fish' if spec.param == 'lut_file' else \
            'the camera frame is taken as the viewport'
        return {**item, 'ok': True, 'detail': f'none configured: {used}'}
    if exists(resolve_path(path)):
        return {**item, 'ok': True, 'detail': path}
    return {**item, 'ok': False, 'detail': missing_message(spec.param, path)}


def _size_check(item: dict, calibration_size, camera_size) -> dict:
    """A calibration measured at another frame size (e.g. the packaged one of the simulated rig on a
    real camera) is not this rig's."""
    if item['ok'] and calibration_size and camera_size and tuple(calibration_size) != tuple(camera_size):
        cw, ch = calibration_size
        w, h = camera_size
        return {**item, 'ok': False, 'detail': f'{item["detail"]} was measured at {cw}x{ch}, the camera '
                f'gives {w}x{h}: calibrate this rig (Set-up tab, calibration panel, or tools/calibrate)'}
    return item


def _display_item(ages: dict, nodes: dict) -> dict:
    """Drawing: its virtual/centroid (or headless frames) arriving; a display that shows no fish just
    now (no_stimulus, paused) publishes neither, so its node being there counts too."""
    item = _live_item('display', 'display drawing', ages, topics.VIRTUAL_CENTROID,
                      'is virtual_fish_display running?')
    if not item['ok'] and _arriving(ages, topics.DISPLAY_IMAGE) is not None:
        return {**item, 'ok': True, 'detail': f'{topics.DISPLAY_IMAGE} arriving'}
    if not item['ok'] and nodes.get('virtual_fish_display'):
        return {**item, 'ok': True, 'detail': 'virtual_fish_display running (no virtual fish shown now)'}
    return item


def checklist(ages: dict, files: dict, tracker_known: bool = True,
              exists: Callable[[str], bool] = os.path.exists, calibration_size=None, camera_size=None,
              nodes: dict | None = None) -> dict:
    """``ages``: topic -> seconds since its newest message (None = never); ``files``: the tracker's
    file parameters (background_file, lut_file, calibration_file) as it reports them;
    ``tracker_known`` False while the tracker has not answered (its files are then unknown);
    ``calibration_size`` (the calibration's camera_size) and ``camera_size`` (the frames'), if known;
    ``nodes``: node name -> alive (the console's discovery)."""
    items = [_live_item('camera', 'camera frames', ages, topics.CAMERA_IMAGE,
                        'is the camera connected and fish_camera running?')]
    for spec in SETUP_FILES:
        if tracker_known:
            item = _file_item(spec, files.get(spec.param) or '', exists)
            if spec.param == 'calibration_file' and files.get(spec.param):
                item = _size_check(item, calibration_size, camera_size)
            items.append(item)
        else:
            items.append({'key': spec.what, 'label': spec.what, 'panel': spec.panel, 'ok': False,
                          'detail': 'fish_tracker has not answered yet (is it running?)'})
    items.append(_live_item('tracking', 'tracker finding fish', ages, topics.SCHOOL_CENTROID,
                            'the tracker publishes once its files are there and fish are in view'))
    items.append(_display_item(ages, nodes or {}))
    agent = _live_item('agent', 'agent stepping', ages, topics.AGENT_STEP,
                       'q_agent steps once the tracker publishes centroids (is it running?)')
    if not agent['ok'] and (nodes or {}).get('q_agent'):
        agent['waits'] = True             # running: it steps when fish are tracked, no set-up missing
    items.append(agent)
    # the tracker finding fish and a running agent waiting for them need fish in view, not set-up
    missing = [i['label'] for i in items if not i['ok'] and i['key'] != 'tracking' and not i.get('waits')]
    blocked = ('set the rig up first: ' + ', '.join(missing)) if missing else None
    return {'ready': not missing, 'items': items, 'blocked': blocked}
