"""Reading foreign HDF5 files with one-line errors that name the file and the key.

Everything a broken file can do (truncated, a key missing, a shape that does not fit)
becomes a :class:`DatasetError` whose message starts with ``<file>: <key>``; h5py's own
exceptions never reach the user.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from dockanywhere.core.dataset import DatasetError


@contextmanager
def open_h5(path: str | os.PathLike[str]) -> Iterator[h5py.File]:
    """Open ``path`` read-only; a missing, truncated or non-HDF5 file is a one-line DatasetError."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such file")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise DatasetError(f"{p}: not a readable HDF5 file (truncated or corrupt: {_first_line(e)})") from None
    try:
        yield f
    finally:
        f.close()


def _first_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text[:160] or type(e).__name__


def read(f: h5py.File, key: str, shape: Sequence[int | None], what: str = "") -> np.ndarray:
    """The array at ``key`` with ``shape`` (None: any length on that axis); else a DatasetError.

    what: a hint appended to the "missing" message, e.g. "(record with obs_mode='pointcloud')".
    """
    name = Path(f.filename).name
    node = f.get(key)
    if node is None:
        raise DatasetError(f"{name}: {key}: missing{' ' + what if what else ''}")
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(f"{name}: {key}: is a group, need an array")
    got = tuple(node.shape)
    if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got, strict=False)):
        need = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise DatasetError(f"{name}: {key}: shape {got}, need {need}")
    try:
        return node[()]
    except (OSError, ValueError, RuntimeError) as e:
        raise DatasetError(f"{name}: {key}: cannot read ({_first_line(e)}; the file may be truncated)") from None


def require_group(f: h5py.File, key: str) -> h5py.Group:
    """The group at ``key``, else a one-line DatasetError."""
    node = f.get(key)
    if not isinstance(node, h5py.Group):
        raise DatasetError(f"{Path(f.filename).name}: {key}: missing (need a group)")
    return node


def group_keys(f: h5py.File, key: str, prefix: str) -> list[str]:
    """Names under group ``key`` that start with ``prefix``, in numeric order (``demo_2`` before ``demo_10``)."""
    node = require_group(f, key) if key else f
    names = [k for k in node if k.startswith(prefix) and k[len(prefix) :].isdigit()]
    return sorted(names, key=lambda k: int(k[len(prefix) :]))


def attr_text(node: Any, name: str) -> str | None:
    """A string attribute (bytes decoded), or None."""
    v = node.attrs.get(name)
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)
