"""Atomic file writes for state files (Q tables, study results): a crash never leaves half a file."""

import os
import tempfile
from pathlib import Path


def atomic_write(path, write, binary=True):
    """Call ``write(fh)`` on a temp file in ``path``'s folder, fsync it, then rename it over ``path``.

    On any error the temp file is removed and the previous ``path`` (if any) is left untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix='.' + path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb' if binary else 'w', **({} if binary else {'newline': ''})) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
