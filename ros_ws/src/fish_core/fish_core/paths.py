"""Where the checkout's files are: the project root and paths that configurations give relative to it.

Graph configurations name files such as ``config/sim/background.png``; a node started from another
working directory finds them under ``$FISHRIG_ROOT`` (set by env.sh).
"""

from __future__ import annotations

import os
from pathlib import Path

CALIBRATION_FILE = 'config/calibration.yaml'


def project_root() -> Path:
    """The fishrig checkout: $FISHRIG_ROOT if set, else the current working directory."""
    return Path(os.environ.get('FISHRIG_ROOT') or os.getcwd())


def resolve_path(path: str) -> str:
    """A relative path that does not exist from the working directory is tried under the project
    root; anything else (absolute, existing, empty) is returned as given."""
    if path and not os.path.isabs(path) and not os.path.exists(path):
        candidate = project_root() / path
        if candidate.exists():
            return str(candidate)
    return path


def default_calibration_path() -> str:
    """The rig's calibration file, config/calibration.yaml of the checkout."""
    return str(project_root() / CALIBRATION_FILE)
