"""Reading the project's model files (.npz: Q tables, checkpoints, the tracker's classifier and LUT)
without trusting them.

``np.load(..., allow_pickle=False)`` already refuses pickled object arrays, but it allocates an
array of the size its header declares before reading any data: a 1 MB file that claims (and
compresses) a 1 GB array makes a 1 GB array. :func:`read_npz` first reads every member's .npy header
and refuses, before anything is allocated, object dtypes, Fortran order, members that are not .npy
arrays, arrays that together declare more than ``max_bytes``, and any array larger than the data its
member holds (a truncated file); only then are the arrays read (with ``allow_pickle=False``).
Every problem is an :class:`NpzError` naming the file.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

#: default limit of the arrays of one model file, in bytes (the tracker's LUT is 2 MB, a Q table of
#: W = 100 cells with 201 actions 16 MB)
MAX_BYTES = 64 * 1024 * 1024


class NpzError(ValueError):
    """A .npz file that is missing, unreadable, corrupt, or holds what a model file may not hold."""


def _header(fh, path: Path, member: str) -> tuple[tuple[int, ...], np.dtype]:
    try:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy_format.read_array_header_2_0(fh)
        else:
            raise ValueError(f'unsupported .npy format version {version}')
    except Exception as err:      # bad magic, unparsable header: a corrupt file
        raise NpzError(f'{path}: member {member} is not a valid .npy array ({err})') from None
    if dtype.hasobject:
        raise NpzError(f'{path}: array {member} holds Python objects (a pickle); model files hold plain '
                       'numbers and strings only')
    if fortran and len(shape) > 1:
        raise NpzError(f'{path}: array {member} is stored in Fortran order (not written by fishrig)')
    return tuple(int(n) for n in shape), dtype


def read_npz(path: str | os.PathLike[str], max_bytes: int = MAX_BYTES) -> dict[str, np.ndarray]:
    """All arrays of the .npz at ``path`` (name -> array), after checking every member's header (see
    the module docstring). NpzError naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise NpzError(f'{path} does not exist' if not path.exists() else f'{path} is not a file')
    try:
        total = 0
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith('.npy'):
                    raise NpzError(f'{path}: member {info.filename!r} is not a .npy array')
                with zf.open(info) as fh:
                    shape, dtype = _header(fh, path, info.filename)
                    header_len = fh.tell()
                n_bytes = math.prod(shape) * dtype.itemsize
                total += n_bytes
                if total > max_bytes:
                    raise NpzError(f'{path}: array {info.filename[:-4]} of shape {shape} ({n_bytes} bytes) '
                                   f'makes the file hold more than a model file may ({max_bytes} bytes)')
                if n_bytes > info.file_size - header_len:
                    raise NpzError(f'{path}: array {info.filename[:-4]} is truncated (its header declares '
                                   f'{n_bytes} bytes of data, the file holds {info.file_size - header_len})')
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except NpzError:
        raise
    except OSError as err:
        raise NpzError(f'cannot read {path}: {err.strerror or err}') from None
    except Exception as err:      # zipfile.BadZipFile, CRC errors, EOF, zlib errors: a corrupt file
        raise NpzError(f'{path} is not a valid .npz file ({type(err).__name__}: {err})') from None
