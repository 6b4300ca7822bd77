"""The rig's set-up files (the tracker's background, classifier and calibration): what each one is and
how to make it, in one table for the tracker's "waiting for set-up" message and the console's checklist."""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class SetupFile:
    param: str        # the tracker parameter that names the file
    what: str         # what it is, for a person
    panel: str        # the console's Set-up panel that makes it (element id in the page)
    tool: str         # the CLI that makes it; {path} / {folder} = where it goes

    def how_to_make(self, path: str) -> str:
        folder = os.path.dirname(path) or '.'
        return (f"make it in the console's Set-up tab ({self.what} panel) or with "
                + self.tool.format(path=path, folder=folder))


SETUP_FILES = (
    SetupFile('background_file', 'background', 'setup-bg',
              'tools/background --topic /camera/image_raw --out {path}'),
    SetupFile('lut_file', 'classifier', 'setup-cls',
              'tools/train_classifier --frames FRAME.png --interactive --out-dir {folder}'),
    SetupFile('calibration_file', 'calibration', 'setup-cal',
              'tools/calibrate --frame FRAME.png --interactive --out {path}'),
)
BY_PARAM = {f.param: f for f in SETUP_FILES}


def missing_message(param: str, path: str) -> str:
    """One line: which set-up file is missing, where it goes and how to make it."""
    item = BY_PARAM[param]
    return f'no {item.what} yet ({param} {path} does not exist): {item.how_to_make(path)}'
