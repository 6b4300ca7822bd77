"""The first day on the `rig` configuration in a real Chromium (issue 22): Aravis's fake GigE camera in
a loopback-only network namespace, the display's window on Xvfb, no set-up files yet; the checklist,
background, classifier (clicks on a frozen frame of the camera's test pattern) and calibration (by
clicks: this camera cannot see the display) made in the Set-up tab, the tracker started without a
restart, a short protocol from the page to its linked report (helpers.first_day; screenshots
runs/test-artifacts/first-day/rig/)."""

import pytest
from helpers.first_day import calibrate_by_clicks, dark_and_bright, run_first_day, xvfb

pytestmark = [pytest.mark.graph, pytest.mark.timeout(600), pytest.mark.xdist_group('browser')]


def test_first_day_on_the_rig(fake_camera, processes, tmp_path):
    fake_camera.start('RIG001')
    with xvfb() as display:
        run_first_day(processes, 'rig', tmp_path, dark_and_bright, calibrate_by_clicks, tracking=False,
                      # 640x540 (a region of the sensor): the rig's 1280x1080 frames left the tracker
                      # of a loaded 2-core test machine behind the camera and the agent without steps
                      # a centroid may be 0.9 s old at the agent (0.5 s at the rig): there the tracker is
                      # not behind three other test sessions
                      extra=['--set', 'fish_camera.source=aravis://', '--set', 'fish_camera.width=640',
                             '--set', 'fish_camera.height=540', '--set', 'q_agent.stale_timeout=0.9'],
                      env={'DISPLAY': display, 'SDL_VIDEODRIVER': 'x11'})
