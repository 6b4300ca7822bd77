"""What the console does for a request from the page (no rclpy): one :class:`Controller` made of one
small controller per concern, each in its own module with the routes it answers (router.py):

- ``run_control``: the agent's mode and direction, the tank watched, recording, the display's pause
  and pattern, protocol runs started from the page
- ``tracker_tuning``: the tracker's settings, and its debug image while a page shows the mask
- ``background_setup``, ``calibration_setup``, ``classifier_setup``: the set-up workflows (capture or
  compute, preview, write when confirmed)
- ``views``: the read-only Q table and snapshots
- ``workbench``: what the set-up concerns share (configured files, camera frames on demand, results
  waiting for their confirmation; discard and preview)

Every request is checked before anything happens; a refused one raises
:class:`~fish_console.router.ControlError` with a message for the page and an HTTP status.

The ROS side is a *port* (``console_node.ConsoleNode`` implements it; the unit tests give their own):

- ``tank`` (namespace, '' = the root) and ``tanks()``; ``switch_tank(ns)``
- ``set_mode(mode, direction) -> message`` (the agent's ``q_agent/set_mode``)
- ``set_params(node, values)`` for ``fish_tracker`` and ``virtual_fish_display`` (raises ControlError
  with the node's reason when it refuses); ``send_params(node, values) -> bool``, the same without
  waiting for the answer (False: the node is not there), for :meth:`Controller.housekeeping`, which
  runs in the node's executor and must never block it
- ``camera_frame(after_wall, timeout) -> (bgr, stamp)``: a camera frame received after ``after_wall``
- ``newest(channel) -> (bgr, stamp) | None``: the newest frame of ``camera``, ``mask`` or ``display``
- ``decode(raw) -> (bgr, stamp)``: a serialized sensor_msgs/Image (what a capture collects)
- ``pattern()``: the newest ``display/calibration_pattern`` layout (dict) or None
- ``agent_params``, ``tracker_params``: the parameters read from those nodes (dicts)
- ``info(text)``, ``warning(text)``: the node's logger
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from . import (
    background_setup,
    calibration_setup,
    classifier_setup,
    run_control,
    tracker_tuning,
    views,
    workbench,
)
from .recording import Recorder
from .router import ControlError, endpoint_names
from .workbench import PENDING_TTL, Capture, Workbench, resolve_path

#: the concern modules: their POSTS and GETS tables are the console's HTTP API (server.create_app),
#: and the methods those name are the Controller's
CONCERNS = (run_control, tracker_tuning, background_setup, calibration_setup, classifier_setup, views,
            workbench)


class Controller:
    """The console's request handling. ``params``: the console's own parameters (host, port, files,
    preview sizes, record_dir, manage_tracker_debug); ``state``: the ConsoleState the page shows.

    Each endpoint's method (``set_mode``, ``background_capture``, ..., ``qtable``) is an attribute,
    bound to the concern that answers it."""

    def __init__(self, state, port, params: dict, recorder: Recorder | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 wall: Callable[[], float] = time.time):
        self.state = state
        # Capture is looked up here at each capture, so a test can give this module another one
        self.bench = Workbench(state, port, params, clock, sleep, wall,
                               new_capture=lambda n, every: Capture(n, every))
        self.run = run_control.RunControl(self.bench, recorder)
        self.tuning = tracker_tuning.TrackerTuning(self.bench)
        self.calibration = calibration_setup.CalibrationSetup(self.bench)
        parts = ((run_control, self.run), (tracker_tuning, self.tuning),
                 (background_setup, background_setup.BackgroundSetup(self.bench)),
                 (calibration_setup, self.calibration),
                 (classifier_setup, classifier_setup.ClassifierSetup(self.bench)),
                 (views, views.Views(self.bench)), (workbench, self.bench))
        for module, part in parts:
            for name in endpoint_names(module):
                setattr(self, name, getattr(part, name))

    # what the node's topic reader looks at: the captures and frame requests waiting for frames, and
    # which image channels some page shows
    @property
    def captures(self) -> list:
        return self.bench.captures

    @property
    def frame_waiters(self) -> int:
        return self.bench.frame_waiters

    @property
    def wanted(self) -> set:
        return self.tuning.wanted

    def housekeeping(self):
        """The node calls it a few times a second: expire unconfirmed results, show the recorder's
        status, switch the tracker's debug image with the mask view (tracker_tuning)."""
        self.bench.expire()
        self.run.housekeeping()
        self.tuning.housekeeping()

    def channels_changed(self, wanted):
        self.tuning.channels_changed(wanted)

    def forget_tank(self):
        """A new tank is watched: its tracker's debug state is unknown, pending results are kept."""
        self.tuning.forget_tank()

    def load_calibration(self):
        self.calibration.load_calibration()

    def close(self):
        self.run.close()


__all__: list[Any] = ['Capture', 'ControlError', 'Controller', 'PENDING_TTL', 'resolve_path']
