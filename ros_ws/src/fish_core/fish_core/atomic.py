"""Atomic file writes for state files (Q tables, study results): a crash never leaves half a file."""

from __future__ import annotations

import json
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


#: the largest record :func:`rewrite_small` overwrites in place (one page: see there)
PAGE_SIZE = os.sysconf('SC_PAGE_SIZE') if hasattr(os, 'sysconf') else 4096


def rewrite_small(path: str | os.PathLike[str], text: str) -> Path:
    """Replace a small text state file that is rewritten at every step (a node's run state, JSON).

    The file is overwritten in place with ONE ``pwrite`` at offset 0, padded with spaces to the
    file's size (JSON readers ignore trailing whitespace), never truncated or renamed: a rename over
    an existing file makes ext4 force the new data out first (its ``auto_da_alloc`` heuristic), about
    a millisecond per write, which in strict lockstep was a third of each step. A process killed at
    any moment leaves the old or the new record, never a mix: a write of at most one page into the
    page cache is done whole or not at all (the kernel checks for a fatal signal between pages). A
    power cut may lose the newest record, as with ``atomic_write(durable=False)``. A file that does
    not exist yet, a record over one page or any failure goes through :func:`atomic_write`
    (``durable=False``) instead."""
    path = Path(path)
    data = text.encode()
    if len(data) <= PAGE_SIZE:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        except OSError:
            fd = -1
        if fd >= 0:
            try:
                size = os.fstat(fd).st_size
                record = data.ljust(size, b' ')
                if len(record) <= PAGE_SIZE and os.pwrite(fd, record, 0) == len(record):
                    return path
            except OSError:
                pass
            finally:
                os.close(fd)
    return atomic_write(path, lambda fh: fh.write(data), durable=False)


def write_state(path: str | os.PathLike[str], state: dict) -> str | None:
    """Write a node's small JSON run state with :func:`rewrite_small`; None when written, else why not
    (``'PATH not written: ERROR'``), for the node to log: a full disk must not stop the loop."""
    try:
        rewrite_small(path, json.dumps(state))
    except OSError as err:
        return f'{path} not written: {err}'
    return None
