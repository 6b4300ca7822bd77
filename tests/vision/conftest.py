"""Shared fixtures for the vision tests: a simulated rig (calibration, camera view, background, a
trained classifier) built once per session."""

import pytest
from camera_helpers import fake_camera, netns, pylon_emulation  # noqa: F401 - machine-vision fixtures
from sim_rig import SimRig, trained_on


@pytest.fixture(scope='session')
def sim_rig():
    return SimRig()


@pytest.fixture(scope='session')
def small_rig():
    """320x270 frames (260 kB): below Fast DDS's default 512 kB shared-memory segment, so graph tests
    do not depend on UDP fragments of best-effort samples arriving (see fish_camera README)."""
    return SimRig(size=(320, 270), seed=2)


@pytest.fixture(scope='session')
def trained():
    # trained on a rig of its own: the shared sim_rig's camera noise and fish move with every frame a
    # test renders, so a LUT trained on it depended on which tests had run before in that worker
    return trained_on(SimRig())
