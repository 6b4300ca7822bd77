"""The first day on `sim-image` in a real Chromium (issue 22): no set-up files yet, the checklist says
what is missing, background, classifier (clicks) and calibration (automatically from the ArUco markers
the simulated camera sees) made in the Set-up tab, tracking without a restart, a short protocol from
the page to its linked report (helpers.first_day; screenshots runs/test-artifacts/first-day/sim-image/).
The rig's journey: tests/vision/test_first_day_rig.py."""

import pytest
from helpers.first_day import calibrate_by_markers, dark_and_red, run_first_day

pytestmark = [pytest.mark.graph, pytest.mark.timeout(600), pytest.mark.xdist_group('browser')]


def test_first_day_on_sim_image(processes, tmp_path):
    run_first_day(processes, 'sim-image', tmp_path, dark_and_red, calibrate_by_markers, tracking=True)
