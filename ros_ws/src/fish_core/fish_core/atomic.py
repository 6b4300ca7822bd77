"""Atomic file writes for state files (Q tables, study results): a crash never leaves half a file."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], object], binary: bool = True,
                 check: Callable[[Path], object] | None = None, durable: bool = True) -> Path:
    """Call ``write(fh)`` on a temp file in ``path``'s folder, fsync it, optionally ``check(temp_path)``
    (raise to refuse it), then rename it over ``path`` and fsync the folder.

    ``durable=False`` skips both fsyncs: the rename is still atomic for a process killed at any
    moment (the page cache survives it), only a power cut may lose the newest version; for small
    state written every step, where an fsync each time would cost more than the step.

    On any error -- in ``write``, in ``check``, or an interrupt -- the temp file is removed and the
    previous ``path`` (if any) is left untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix='.' + path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb' if binary else 'w', newline=None if binary else '') as fh:
            write(fh)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        if check is not None:
            check(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if not durable:
        return path
    try:                                 # make the rename itself durable (not possible everywhere)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path
