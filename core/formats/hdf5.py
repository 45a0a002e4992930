"""Reading foreign HDF5 files with one-line errors that name the file and the key.

Everything a broken file can do (truncated, a key missing, a shape that does not fit)
becomes a :class:`DatasetError` whose message starts with ``<file>: <key>``; h5py's own
exceptions never reach the user.

A file can also make HDF5 read *other* files: an external link, a dataset with external
storage (raw bytes of any file by name, e.g. ``/proc/self/environ``) or a virtual dataset
whose sources are other files, or datasets of this one with external storage. Imports run
on uploads, so whatever such a path names would end up in the output. :func:`open_h5`
therefore audits every link of the file before the importer reads anything, and
:func:`read` refuses such a dataset again, for callers that opened the file themselves.
Virtual datasets are refused whatever their sources, and soft links dangling or not:
robomimic and ManiSkill write neither, and a soft link only names a path, which cannot be
judged without resolving it, and resolving it may cross into another file.

HDF5's own access options do not close this hole (checked with HDF5 2.0), so none is set and
the refusals are the protection. ``h5py.File`` has no keyword for any of them. The
external-storage prefix (``H5Pset_efile_prefix``, env ``HDF5_EXTFILE_PREFIX``) applies to
relative names only: an absolute name is opened as it is. The virtual-dataset and
external-link prefixes (``H5Pset_virtual_prefix`` / ``HDF5_VDS_PREFIX``, ``H5Pset_elink_prefix``
/ ``HDF5_EXT_PREFIX``) are only the first place searched: an absolute name is tried as it is
first, a relative one falls back to the file's folder and the working directory. A dataset
opened with one efile prefix cannot be opened again with another while the first handle
lives, and ``H5Pset_nlinks`` cannot forbid following a link (one traversal at least).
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
from h5py import h5d, h5g, h5l, h5o, h5p


@contextmanager
def open_h5(path: str | os.PathLike[str]) -> Iterator[h5py.File]:
    """Open ``path`` read-only and :func:`audit` it; a missing, truncated, non-HDF5 or hostile file is a
    one-line DatasetError."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such file")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise DatasetError(f"{p}: not a readable HDF5 file (truncated or corrupt: {_first_line(e)})") from None
    try:
        audit(f)
        yield f
    finally:
        f.close()


def audit(f: h5py.File) -> None:
    """Refuse a file with any link or dataset that makes HDF5 read another file (see the module docstring).

    A walk of the links and the datasets' creation properties: no data is read, no link followed.
    """
    name = Path(f.filename).name
    try:
        found = _first_problem(f)
    except (OSError, RuntimeError, KeyError, ValueError) as e:
        raise DatasetError(f"{name}: not a readable HDF5 file (truncated or corrupt: {_first_line(e)})") from None
    if found:
        key, problem = found
        raise DatasetError(f"{name}: {_show(key, 160, quote=False)}: {problem}")


def _first_problem(f: h5py.File) -> tuple[str, str] | None:
    """The first ``(key, why)`` in the file's links (name order, depth first), or None."""
    links: list[tuple[bytes, int]] = []
    # H5Lvisit, which Group.visititems_links (h5py >= 3.11) wraps at ten times the cost: it lists soft
    # and external links without following them and walks a group reached twice (hard-link cycles) once
    f.id.links.visit(lambda key, info: links.append((key, info.type)), info=True)
    for key, kind in links:
        if kind != h5l.TYPE_HARD:
            problem: str | None = _link_problem(f.id, key, kind)
        else:
            oid = h5o.open(f.id, key)
            problem = _stored_elsewhere(oid) if isinstance(oid, h5d.DatasetID) else None
        if problem:
            return _text(key), problem
    return None


def _link_problem(group: h5g.GroupID, name: bytes, kind: int) -> str:
    """Why the link ``name`` in ``group`` (not a hard link) is refused; its target is read, never opened."""
    if kind == h5l.TYPE_EXTERNAL:
        target = group.links.get_val(name)[0]
        return f"an external link to another file ({_show(_text(target))}) is not allowed"
    if kind == h5l.TYPE_SOFT:
        return f"a soft link (to {_show(_text(group.links.get_val(name)))}) is not allowed"
    return f"a user-defined link (class {kind}) is not allowed"


def _stored_elsewhere(dataset: h5d.DatasetID) -> str | None:
    """Why a dataset's bytes are not in this file (external storage, virtual), or None."""
    plist = dataset.get_create_plist()
    if plist.get_external_count() > 0:
        return f"external storage in another file ({_show(_text(plist.get_external(0)[0]))}) is not allowed"
    if plist.get_layout() == h5d.VIRTUAL:
        return f"a virtual dataset (mapped from {_virtual_sources(plist)}) is not allowed"
    return None


def _virtual_sources(plist: h5p.PropDCID) -> str:
    """The files a virtual dataset maps from, for a message ("." is the file itself)."""
    others = sorted({plist.get_virtual_filename(i) for i in range(plist.get_virtual_count())} - {"."})
    if not others:
        return "this file"
    return _show(others[0]) + (f" and {len(others) - 1} more files" if len(others) > 1 else "")


def _hard_path(f: h5py.File, key: str) -> Any:
    """The object at ``key``, reached through hard links only; None when missing; a DatasetError on any other link."""
    node: Any = f
    walked = []
    for part in (p for p in key.split("/") if p):
        walked.append(part)
        if not isinstance(node, h5py.Group) or part not in node:
            return None
        kind = node.id.links.get_info(part.encode()).type
        if kind != h5l.TYPE_HARD:
            at = _show("/".join(walked), 160, quote=False)
            raise DatasetError(f"{Path(f.filename).name}: {at}: {_link_problem(node.id, part.encode(), kind)}")
        node = node[part]
    return node


def _text(name: bytes) -> str:
    return name.decode("utf-8", errors="replace")


def _show(text: str, limit: int = 80, quote: bool = True) -> str:
    """Text from the file for a one-line message: cut to ``limit`` characters, quoted (always, or when unprintable)."""
    cut = text if len(text) <= limit else text[:limit] + "..."
    return repr(cut) if quote or not cut.isprintable() else cut


def _first_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text[:160] or type(e).__name__


def read(f: h5py.File, key: str, shape: Sequence[int | None], what: str = "") -> np.ndarray:
    """The array at ``key`` with ``shape`` (None: any length on that axis); else a DatasetError.

    what: a hint appended to the "missing" message, e.g. "(record with obs_mode='pointcloud')".
    """
    name = Path(f.filename).name
    node = _hard_path(f, key)
    if node is None:
        raise DatasetError(f"{name}: {key}: missing{' ' + what if what else ''}")
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(f"{name}: {key}: is a group, need an array")
    problem = _stored_elsewhere(node.id)
    if problem:
        raise DatasetError(f"{name}: {key}: {problem}")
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
