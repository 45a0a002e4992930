"""Audit a zarr group's metadata before zarr opens it or any chunk is decoded.

A dataset may come from an untrusted upload. Its ``.zarray`` files decide what decoding costs: a zero
chunk length divides by zero, a declared shape of billions of rows costs memory to enumerate, a few
kilobytes of all-zero chunks can claim gigabytes, and numcodecs can decode with ``pickle``. So the
group's folder is walked first (no symbolic links, no special files), every metadata file is read
with a size cap and checked (integer shapes and chunks, plain numeric dtypes, allow-listed codecs),
and what the arrays the reader reads would decode to is bounded, in bytes and against the bytes
their chunk files take on disk, all from metadata and ``stat``. :func:`check_expanded_size` bounds
a parsed YAML or JSON value by its expanded size, so a YAML alias bomb is refused without being
expanded.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numcodecs import blosc
from numcodecs.registry import codec_registry

from .errors import DatasetError

KiB, MiB, GiB = 1 << 10, 1 << 20, 1 << 30
# .zarray and .zgroup are a few hundred bytes each
MAX_METADATA_BYTES = 64 * KiB
# each .zattrs file (the root one carries the `dockanywhere` attribute, a few kilobytes)
MAX_ATTRIBUTE_BYTES = 1 * MiB
# What the arrays read may decode to. The reader decodes one chunk at a time, so this bounds time,
# not memory; augmented outputs opened locally reach tens of gigabytes. The service passes its own.
MAX_DECODED_BYTES = 64 * GiB
# One chunk of an array read, decoded at once (the writer's are 2.4 MB; zarr's own guess stays
# under 64 MB). A chunk declared larger than the array is decoded whole, so it counts whole.
MAX_CHUNK_BYTES = 512 * MiB
# Decoded bytes over chunk-file bytes. The DemoGen samples measure 1.58-1.59 in all (point clouds
# 1.57-1.59, actions ~12, states 5-7); an all-zero point cloud under the writer's Blosc zstd comes
# to ~1200 and a chunk bomb to 10^4-10^5, so 1000 leaves real data a margin of more than 600x.
MAX_COMPRESSION_RATIO = 1000.0
# Below this many decoded bytes the ratio is not checked: decoding that much costs nothing, and
# small synthetic datasets of constant values legitimately compress further than 1000x.
RATIO_FLOOR_BYTES = 64 * MiB
# A description's size with its YAML aliases expanded (real ones are about one kilobyte)
MAX_DESCRIBE_BYTES = 256 * KiB

COMPRESSORS = ("blosc", "zstd", "lz4", "zlib", "gzip", "bz2", "lzma")
_NUMERIC_FILTERS = ("delta", "shuffle", "bitround", "quantize", "fixedscaleoffset", "astype")
FILTERS = tuple(f for f in _NUMERIC_FILTERS if f in codec_registry)
_CODEC_DTYPE_FIELDS = ("dtype", "astype", "encode_dtype", "decode_dtype")
_DTYPE_RE = re.compile(r"[<>|=]?[biufc][0-9]{1,2}")
_FILL_WORDS = ("NaN", "Infinity", "-Infinity")
_META_NAMES = (".zarray", ".zgroup", ".zattrs")
_MAX_NDIM = 32


@dataclass(frozen=True)
class ArrayMeta:
    """One array's audited metadata and what its chunk files take on disk.

    shape, chunks: the declared lengths; itemsize: bytes per element; separator: of chunk keys;
    chunk_files / chunk_bytes: the chunk files present inside the chunk grid, and their size.
    """

    key: str
    shape: tuple[int, ...]
    chunks: tuple[int, ...]
    itemsize: int
    separator: str
    chunk_files: int = 0
    chunk_bytes: int = 0

    @property
    def grid(self) -> tuple[int, ...]:
        return tuple(-(-s // c) for s, c in zip(self.shape, self.chunks, strict=True))

    @property
    def nchunks(self) -> int:
        return math.prod(self.grid)

    @property
    def chunk_nbytes(self) -> int:
        """Bytes one chunk decodes to."""
        return math.prod(self.chunks) * self.itemsize

    @property
    def decoded_bytes(self) -> int:
        """Bytes that decoding every chunk of the grid produces (edge chunks are stored whole)."""
        return self.nchunks * self.chunk_nbytes

    def chunk_index(self, name: str) -> tuple[int, ...] | None:
        """The grid index of a chunk file path relative to the array folder, or None if it is none."""
        parts = name.split(self.separator) if self.shape else [name]
        if len(parts) != max(len(self.shape), 1) or not all(_decimal(p) for p in parts):
            return None
        idx = tuple(int(p) for p in parts)
        if not self.shape:
            return idx if idx == (0,) else None
        return idx if all(i < n for i, n in zip(idx, self.grid, strict=True)) else None


@dataclass(frozen=True)
class GroupAudit:
    """The audited arrays of a group, by key (``data/point_cloud``)."""

    arrays: Mapping[str, ArrayMeta]


def _decimal(text: str) -> bool:
    """A non-negative integer written as zarr writes a chunk index (no sign, no leading zero)."""
    return text.isascii() and text.isdigit() and str(int(text)) == text


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_file_size(path: Path, limit: int, name: str) -> int:
    """Checks that the file at ``path`` (shown as ``name``) takes at most ``limit`` bytes; its size."""
    size = os.stat(path).st_size
    if size > limit:
        raise DatasetError(f"{name}: {size} bytes, over the limit of {limit} bytes")
    return size


def read_json_capped(path: Path, limit: int, name: str) -> Any:
    """Checks that the file is at most ``limit`` bytes of valid JSON; the parsed value."""
    check_file_size(path, limit, name)
    try:
        text = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"{name}: cannot read ({e.strerror})") from None
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as e:
        first = " ".join(str(e).split())[:120]
        raise DatasetError(f"{name}: not valid JSON ({first or type(e).__name__})") from None


def _walk(root: Path) -> Iterator[tuple[str, int]]:
    """``(relative posix path, size)`` of every regular file; refuses links and special files."""
    stack = [""]
    while stack:
        rel_dir = stack.pop()
        try:
            with os.scandir(root / rel_dir if rel_dir else root) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as err:
            raise DatasetError(f"{rel_dir or '.'}: cannot list the folder ({err.strerror})") from None
        for e in entries:
            rel = f"{rel_dir}/{e.name}" if rel_dir else e.name
            if e.is_symlink():
                raise DatasetError(f"{rel}: is a symbolic link (no path outside the upload)")
            if e.is_dir(follow_symlinks=False):
                stack.append(rel)
            elif e.is_file(follow_symlinks=False):
                yield rel, e.stat(follow_symlinks=False).st_size
            else:
                raise DatasetError(f"{rel}: not a regular file or folder")


def _int_list(value: Any, minimum: int) -> tuple[int, ...] | None:
    if not isinstance(value, list) or len(value) > _MAX_NDIM:
        return None
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= minimum for v in value):
        return None
    return tuple(value)


def plain_dtype(value: Any, what: str) -> np.dtype:
    """Checks that ``value`` is a plain numeric or bool numpy dtype string (``<f4``, ``|u1``); the dtype."""
    if isinstance(value, str) and _DTYPE_RE.fullmatch(value):
        try:
            dt = np.dtype(value)
        except TypeError:
            dt = None
        if dt is not None and dt.kind in "biufc" and dt.itemsize > 0:
            return dt
    raise DatasetError(f"{what} {_short(value)}: not a plain numeric or bool dtype (no object, string or structured)")


def _check_codec(key: str, role: str, codec: Any, allowed: tuple[str, ...]) -> None:
    if not isinstance(codec, Mapping) or not isinstance(codec.get("id"), str):
        raise DatasetError(f"{key}: .zarray {role} {_short(codec)}: not a codec (a mapping with an id)")
    cid = codec["id"]
    if cid not in allowed:
        raise DatasetError(f"{key}: {role} {_short(cid)} is not allowed (allowed: {', '.join(allowed)})")
    for field_name in _CODEC_DTYPE_FIELDS:
        if field_name in codec:
            plain_dtype(codec[field_name], f"{key}: {role} {cid!r} {field_name}")
    if cid == "blosc" and codec.get("cname") not in blosc.list_compressors():
        names = ", ".join(blosc.list_compressors())
        raise DatasetError(f"{key}: compressor 'blosc' cname {_short(codec.get('cname'))} is unknown (known: {names})")
    if cid == "lzma" and codec.get("filters") is not None:
        raise DatasetError(f"{key}: compressor 'lzma' with custom filters is not allowed")


def _check_codecs(key: str, meta: Mapping[str, Any]) -> None:
    compressor = meta.get("compressor")
    if compressor is not None:
        _check_codec(key, "compressor", compressor, COMPRESSORS)
    filters = meta.get("filters")
    if filters is not None:
        if not isinstance(filters, list):
            raise DatasetError(f"{key}: .zarray filters {_short(filters)}: not a list of codecs")
        for f in filters:
            _check_codec(key, "filter", f, FILTERS)


def _check_fill(key: str, value: Any) -> None:
    def scalar(v: Any) -> bool:
        return v is None or isinstance(v, int | float) or v in _FILL_WORDS

    if scalar(value) or (isinstance(value, list) and len(value) == 2 and all(scalar(v) for v in value)):
        return
    raise DatasetError(f"{key}: .zarray fill_value {_short(value)}: not a number")


def check_array_meta(key: str, meta: Any) -> ArrayMeta:
    """Checks a parsed ``.zarray``: zarr format 2, ``shape`` non-negative integers, ``chunks``
    positive integers of the same length, a plain numeric dtype, order C or F, a known chunk-key
    separator, a numeric fill value and allow-listed codecs; the audited metadata."""
    if not isinstance(meta, Mapping):
        raise DatasetError(f"{key}: .zarray is not a JSON object")
    if meta.get("zarr_format") != 2:
        raise DatasetError(f"{key}: .zarray zarr_format {_short(meta.get('zarr_format'))}, need 2")
    shape = _int_list(meta.get("shape"), 0)
    if shape is None:
        raise DatasetError(f"{key}: .zarray shape {_short(meta.get('shape'))}: not a list of non-negative integers")
    chunks = _int_list(meta.get("chunks"), 1)
    if chunks is None:
        msg = "every chunk length must be a positive integer"
        raise DatasetError(f"{key}: .zarray chunks {_short(meta.get('chunks'))}: {msg}")
    if len(chunks) != len(shape):
        raise DatasetError(f"{key}: .zarray chunks {list(chunks)} and shape {list(shape)} differ in length")
    dt = plain_dtype(meta.get("dtype"), f"{key}: .zarray dtype")
    if meta.get("order") not in ("C", "F"):
        raise DatasetError(f"{key}: .zarray order {_short(meta.get('order'))}: need 'C' or 'F'")
    sep = meta.get("dimension_separator", ".")
    if sep not in (".", "/"):
        raise DatasetError(f"{key}: .zarray dimension_separator {_short(sep)}: need '.' or '/'")
    _check_fill(key, meta.get("fill_value"))
    _check_codecs(key, meta)
    return ArrayMeta(key=key, shape=shape, chunks=chunks, itemsize=dt.itemsize, separator=sep)


def _check_metadata(root: Path, rel: str, max_attribute_bytes: int) -> ArrayMeta | None:
    """Checks one metadata file; the array's metadata for a ``.zarray``, else None."""
    folder, _, name = rel.rpartition("/")
    limit = max_attribute_bytes if name == ".zattrs" else MAX_METADATA_BYTES
    value = read_json_capped(root / rel, limit, rel)
    if name == ".zarray":
        return check_array_meta(folder or ".", value)
    if not isinstance(value, dict):
        raise DatasetError(f"{rel}: not a JSON object")
    if name == ".zgroup" and value.get("zarr_format") != 2:
        raise DatasetError(f"{rel}: zarr_format {_short(value.get('zarr_format'))}, need 2")
    return None


def _owner(rel: str, arrays: Mapping[str, ArrayMeta]) -> tuple[ArrayMeta, str] | None:
    """The array whose folder holds the file ``rel`` (the nearest one), and the path inside it."""
    parts = rel.split("/")
    for n in range(len(parts) - 1, 0, -1):
        meta = arrays.get("/".join(parts[:n]))
        if meta is not None:
            return meta, "/".join(parts[n:])
    return None


def _count_chunks(files: list[tuple[str, int]], arrays: dict[str, ArrayMeta]) -> dict[str, ArrayMeta]:
    counts = {k: [0, 0] for k in arrays}
    for rel, size in files:
        hit = _owner(rel, arrays)
        if hit is not None and hit[0].chunk_index(hit[1]) is not None:
            counts[hit[0].key][0] += 1
            counts[hit[0].key][1] += size
    return {k: replace(m, chunk_files=counts[k][0], chunk_bytes=counts[k][1]) for k, m in arrays.items()}


def check_decoded_size(read: list[ArrayMeta], max_decoded_bytes: int, max_compression_ratio: float) -> None:
    """Checks that each chunk of the arrays read decodes to at most :data:`MAX_CHUNK_BYTES`, that the
    arrays decode to at most ``max_decoded_bytes`` in all, and, past :data:`RATIO_FLOOR_BYTES`, to at
    most ``max_compression_ratio`` times their chunk files' bytes."""
    for m in read:
        if m.chunk_nbytes > MAX_CHUNK_BYTES:
            raise DatasetError(
                f"{m.key}: chunks {list(m.chunks)} decode to {m.chunk_nbytes} bytes each, over the limit of "
                f"{MAX_CHUNK_BYTES} bytes per chunk"
            )
    total = sum(m.decoded_bytes for m in read)
    if total > max_decoded_bytes:
        big = max(read, key=lambda m: m.decoded_bytes)
        raise DatasetError(
            f"{big.key}: shape {list(big.shape)} with chunks {list(big.chunks)} makes the arrays read decode to "
            f"{total} bytes, over the limit of {max_decoded_bytes} bytes"
        )
    _check_ratio(read, total, max_compression_ratio)


def _check_ratio(read: list[ArrayMeta], total: int, max_compression_ratio: float) -> None:
    disk = sum(m.chunk_bytes for m in read)
    if total <= RATIO_FLOOR_BYTES or total <= max_compression_ratio * disk:
        return
    worst = max(read, key=lambda m: m.decoded_bytes - max_compression_ratio * m.chunk_bytes)
    ratio = f"{total / disk:.0f}" if disk else "unbounded"
    raise DatasetError(
        f"{worst.key}: the arrays read decode to {total} bytes from {disk} bytes of chunk files "
        f"(ratio {ratio}), over the compression-ratio limit of {max_compression_ratio:g}"
    )


def audit_group(
    root: str | os.PathLike[str],
    read_keys: Collection[str],
    *,
    max_decoded_bytes: int = MAX_DECODED_BYTES,
    max_compression_ratio: float = MAX_COMPRESSION_RATIO,
    max_attribute_bytes: int = MAX_ATTRIBUTE_BYTES,
) -> GroupAudit:
    """Checks a zarr format 2 group folder before zarr opens it: no symbolic link or special file
    anywhere, every ``.zarray`` / ``.zgroup`` (64 KiB) and ``.zattrs`` (``max_attribute_bytes``) valid
    JSON within its cap, every array's metadata (see :func:`check_array_meta`), and the decoded size
    of the arrays at ``read_keys`` (see :func:`check_decoded_size`). Decodes nothing; its work is
    bounded by the files present. Returns the audited arrays with their chunk-file counts."""
    base = Path(root)
    files = list(_walk(base))
    arrays: dict[str, ArrayMeta] = {}
    for rel, _ in files:
        if rel.rpartition("/")[2] in _META_NAMES:
            meta = _check_metadata(base, rel, max_attribute_bytes)
            if meta is not None:
                arrays[meta.key] = meta
    arrays = _count_chunks(files, arrays)
    read = [arrays[k] for k in read_keys if k in arrays]
    check_decoded_size(read, max_decoded_bytes, max_compression_ratio)
    return GroupAudit(arrays=arrays)


def _node(value: Any) -> tuple[int, Iterable[Any] | None]:
    """The serialized size a value adds by itself, and its children (None for a scalar)."""
    if isinstance(value, str | bytes):
        return len(value) + 2, None
    if value is None or isinstance(value, bool):
        return 5, None
    if isinstance(value, int):
        return max(8, value.bit_length() // 3), None
    if isinstance(value, float):
        return 8, None
    if isinstance(value, Mapping):
        return 2 + 2 * len(value), (x for kv in value.items() for x in kv)
    if isinstance(value, list | tuple | set | frozenset):
        return 2 + len(value), value
    return 8, None


_END = object()


def _expanded_size(obj: Any, limit: int) -> int:
    """The expanded size of ``obj``, or a number over ``limit`` as soon as one is reached. Each distinct
    container is walked once and its size remembered for its other appearances."""
    size, children = _node(obj)
    if children is None:
        return size
    sizes: dict[int, int] = {}
    walking = {id(obj)}
    frames: list[list[Any]] = [[obj, iter(children), size]]  # container, its children, size so far
    while True:
        top = frames[-1]
        if top[2] > limit:
            return int(top[2])
        child = next(top[1], _END)
        if child is _END:
            frames.pop()
            walking.discard(id(top[0]))
            sizes[id(top[0])] = top[2]
            if not frames:
                return int(top[2])
            frames[-1][2] += top[2]
            continue
        size, grand = _node(child)
        if grand is None:
            top[2] += size
        elif id(child) in sizes:
            top[2] += sizes[id(child)]
        elif id(child) in walking:
            return limit + 1  # it contains itself: it expands without end
        else:
            walking.add(id(child))
            frames.append([child, iter(grand), size])


def check_expanded_size(obj: Any, limit_bytes: int, what: str) -> None:
    """Checks that a parsed YAML/JSON value serializes to about ``limit_bytes`` or less: strings count
    their length, numbers 8, containers their items, and a shared reference (a YAML alias) counts
    every time it appears, without expanding it; the walk stops as soon as the count passes the
    limit, so a billion-laughs document costs microseconds. Raises a one-line DatasetError naming
    ``what``."""
    if _expanded_size(obj, limit_bytes) > limit_bytes:
        raise DatasetError(f"{what}: over the limit of {limit_bytes} bytes when expanded (aliases counted at each use)")
