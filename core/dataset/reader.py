"""Open and validate a source dataset; read it episode by episode in the world frame.

:func:`open_dataset` checks everything up front (first the group's metadata, before zarr opens
it, with :mod:`.audit`, since an upload may be hostile; then keys, dtypes, shapes, finiteness
chunk by chunk so memory stays bounded, episode ends, the attribute or description, chunk files)
and raises a one-line :class:`DatasetError` naming the key. :meth:`SourceDataset.episode` then
reads only that episode's slice and returns it with absolute world-frame actions.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from ..vocabulary import COMPRESSION_LEVEL
from .audit import (
    MAX_ATTRIBUTE_BYTES,
    MAX_COMPRESSION_RATIO,
    MAX_DECODED_BYTES,
    GroupAudit,
    audit_group,
    check_expanded_size,
)
from .contract import (
    ATTR_NAME,
    KEY_ACTION,
    KEY_AGENT_POS,
    KEY_BASE_POSE,
    KEY_ENV_SEED,
    KEY_EPISODE_ENDS,
    KEY_JOINT_POS,
    KEY_OBJECT_TRANSFORM,
    KEY_POINT_CLOUD,
    KEY_POINT_LABEL,
    KEY_SOURCE_EPISODE,
    KEY_STATE,
    STATE_KEYS,
    DatasetAttrs,
    DatasetError,
    key_prefix,
)
from .convert import base_to_world, delta_to_absolute, lift_points, lift_rows
from .describe import Description, absolute_description, load_description


@dataclass
class Episode:
    """One episode, world frame, absolute actions (T frames, N points).

    point_cloud: ``(T, N, C) float32``, C = 3 (xyz m, world) or 6 (xyz, then rgb 0-255).
    state: ``(T, Ds) float32``, end-effector pose world frame per ``attrs.state``.
    action: ``(T, Da) float32``, absolute world-frame target poses per ``attrs.action``.
    point_label: ``(T, N) uint8`` or None (0 scene, 1 robot, k >= 2 object k).
    joint_pos: ``(T, dof) float32`` or None. base_pose: ``(3,) float64`` dock x, y m, yaw rad.
    env_seed / source_episode: ints or None. attrs: the dataset's attribute (mode absolute).
    object_transform: ``(K, 4, 4) float64`` world-frame motion of each attribute object
    (``world_T_object' = M @ world_T_object``), or None (no object moved).
    """

    index: int
    point_cloud: np.ndarray
    state: np.ndarray
    action: np.ndarray
    point_label: np.ndarray | None
    joint_pos: np.ndarray | None
    base_pose: np.ndarray
    env_seed: int | None
    attrs: DatasetAttrs = field(repr=False)
    source_episode: int | None = None
    object_transform: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    def ee_poses(self) -> np.ndarray:
        """End-effector poses from the state, ``(T, 4, 4) float64`` world_T_ee (metres)."""
        return self.attrs.state.poses(self.state, self.attrs.rotation)

    def action_poses(self) -> np.ndarray:
        """Target end-effector poses from the action, ``(T, 4, 4) float64`` world frame."""
        return self.attrs.action.poses(self.action, self.attrs.rotation)

    def gripper_state(self) -> np.ndarray:
        """Gripper value from the state, ``(T,) float32`` (compare attrs.gripper_open/closed)."""
        return self.attrs.state.gripper_values(self.state)

    def gripper_action(self) -> np.ndarray:
        """Gripper command from the action, ``(T,) float32``."""
        return self.attrs.action.gripper_values(self.action)

    def written(self, **changes: Any) -> dict[str, Any]:
        """The keyword arguments of ``DatasetWriter.add_episode`` that write this episode again, every
        field it carries; ``changes`` replace fields by name (``action=...``, ``env_seed=None``)."""
        fields = {
            "point_cloud": self.point_cloud,
            "state": self.state,
            "action": self.action,
            "base_pose": self.base_pose,
            "source_episode": self.source_episode,
            "point_label": self.point_label,
            "joint_pos": self.joint_pos,
            "env_seed": self.env_seed,
            "object_transform": self.object_transform,
        }
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"Episode.written: unknown field {sorted(unknown)[0]!r}")
        return fields | changes


# key -> (required, contract dtype)
_ARRAYS: dict[str, tuple[bool, str]] = {
    KEY_POINT_CLOUD: (True, "float32"),
    KEY_STATE: (True, "float32"),
    KEY_ACTION: (True, "float32"),
    KEY_EPISODE_ENDS: (True, "int64"),
    KEY_POINT_LABEL: (False, "uint8"),
    KEY_JOINT_POS: (False, "float32"),
    KEY_BASE_POSE: (False, "float64"),
    KEY_SOURCE_EPISODE: (False, "int64"),
    KEY_ENV_SEED: (False, "int64"),
    KEY_OBJECT_TRANSFORM: (False, "float64"),
}
_FINITE_KEYS = (KEY_POINT_CLOUD, KEY_STATE, KEY_ACTION, KEY_JOINT_POS)


def _chunk_key(arr: zarr.Array, idx: tuple[int, ...]) -> str:
    sep = getattr(arr, "_dimension_separator", None) or "."
    return sep.join(str(i) for i in idx)


def _chunk_slices(arr: zarr.Array, idx: tuple[int, ...]) -> tuple[slice, ...]:
    return tuple(slice(i * c, min((i + 1) * c, s)) for i, c, s in zip(idx, arr.chunks, arr.shape, strict=True))


def _row_chunks(rows: range, rest: tuple[int, ...]) -> Iterator[tuple[int, ...]]:
    """Chunk indices of the chunk rows ``rows`` across the whole grid ``rest`` of the other axes, lazily."""
    for i in rows:
        for k in range(math.prod(rest)):
            yield (i, *_grid_index(k, rest))


def _read_rows(key: str, arr: zarr.Array, start: int, stop: int) -> np.ndarray:
    """``arr[start:stop]``; on a decode failure, names the first unreadable chunk."""
    try:
        return arr[start:stop]
    except Exception:
        pass
    c0 = arr.chunks[0]
    rest = tuple(-(-s // c) for s, c in zip(arr.shape[1:], arr.chunks[1:], strict=True))
    for idx in _row_chunks(range(start // c0, (stop - 1) // c0 + 1), rest):
        try:
            arr[_chunk_slices(arr, idx)]
        except Exception:
            raise DatasetError(f"{key}: cannot read chunk {_chunk_key(arr, idx)} (truncated or corrupt)") from None
    raise DatasetError(f"{key}: cannot read frames {start}..{stop} (corrupt)")


def _grid_index(k: int, grid: tuple[int, ...]) -> tuple[int, ...]:
    """The k-th chunk index of the grid in C order (Python ints: no overflow)."""
    idx = []
    for n in reversed(grid):
        k, i = divmod(k, n)
        idx.append(i)
    return tuple(reversed(idx))


def _check_chunks_present(key: str, arr: zarr.Array, present: int) -> None:
    """Checks that all ``arr.nchunks`` chunk files exist, given the ``present`` files inside the grid:
    when some are missing, one is among the first ``present + 1`` indices, so the walk stops there."""
    if arr.size == 0 or present >= arr.nchunks:
        return
    grid = tuple(-(-s // c) for s, c in zip(arr.shape, arr.chunks, strict=True))
    prefix = f"{arr.path}/" if arr.path else ""
    for k in range(present + 1):
        idx = _grid_index(k, grid)
        if prefix + _chunk_key(arr, idx) not in arr.store:
            raise DatasetError(f"{key}: missing chunk {_chunk_key(arr, idx)} (incomplete dataset)")


def _first_nonfinite(key: str, block: np.ndarray, offset: int) -> None:
    bad = ~np.isfinite(block)
    if not bad.any():
        return
    pos = np.argwhere(bad)[0]
    what = "NaN" if np.isnan(block[tuple(pos)]) else "inf"
    where = f"frame {offset + int(pos[0])}"
    if block.ndim == 2:
        where += f" column {int(pos[1])}"
    elif block.ndim == 3:
        where += f" point {int(pos[1])} channel {int(pos[2])}"
    raise DatasetError(f"{key}: {what} at {where}")


class SourceDataset:
    """A validated dataset opened read-only.

    attrs: DatasetAttrs with action mode ``absolute`` (what :meth:`episode` returns).
    episode_ends: ``(E,) int64``; base_poses: ``(E, 3) float64`` docks (x, y m, yaw rad).
    description: the Description used (None when the dataset carries the attribute).
    """

    def __init__(
        self, path: Path, group: zarr.Group, arrays: dict[str, zarr.Array], desc: Description, described: bool
    ):
        self.path = path
        self._group = group
        self._arrays = arrays
        self._desc = desc
        self.description = desc if described else None
        self.attrs: DatasetAttrs = absolute_description(desc).attrs
        ends = np.asarray(arrays[KEY_EPISODE_ENDS][:]).astype(np.int64)
        self.episode_ends: np.ndarray = ends
        E = len(ends)
        self.base_poses: np.ndarray = (
            np.asarray(arrays[KEY_BASE_POSE][:], dtype=np.float64)
            if KEY_BASE_POSE in arrays
            else np.zeros((E, 3), dtype=np.float64)
        )
        self._env_seed = np.asarray(arrays[KEY_ENV_SEED][:]).astype(np.int64) if KEY_ENV_SEED in arrays else None
        self._source_ep = (
            np.asarray(arrays[KEY_SOURCE_EPISODE][:]).astype(np.int64) if KEY_SOURCE_EPISODE in arrays else None
        )
        self.object_transforms: np.ndarray | None = (
            np.asarray(arrays[KEY_OBJECT_TRANSFORM][:], dtype=np.float64) if KEY_OBJECT_TRANSFORM in arrays else None
        )
        pc = arrays[KEY_POINT_CLOUD]
        self.num_frames: int = int(pc.shape[0])
        self.num_points: int = int(pc.shape[1])
        self.channels: int = int(pc.shape[2])
        self.has_joint_pos: bool = KEY_JOINT_POS in arrays
        self.has_point_label: bool = KEY_POINT_LABEL in arrays

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def source_episodes(self) -> np.ndarray | None:
        """``(E,) int64`` meta/source_episode, or None."""
        return self._source_ep

    @property
    def env_seeds(self) -> np.ndarray | None:
        """``(E,) int64`` meta/env_seed, or None."""
        return self._env_seed

    @property
    def compression_level(self) -> int:
        """The Blosc level of the point clouds' chunks, what a rewrite of this dataset keeps (the writer's
        default when they are not Blosc-compressed)."""
        return int(getattr(self._arrays[KEY_POINT_CLOUD].compressor, "clevel", COMPRESSION_LEVEL))

    def __len__(self) -> int:
        return self.num_episodes

    def __repr__(self) -> str:
        return (
            f"SourceDataset({str(self.path)!r}, episodes={self.num_episodes}, frames={self.num_frames}, "
            f"points={self.num_points}x{self.channels})"
        )

    def frames(self, i: int) -> tuple[int, int]:
        """``(start, stop)`` frame range of episode i in the concatenated arrays."""
        self._check_index(i)
        start = int(self.episode_ends[i - 1]) if i > 0 else 0
        return start, int(self.episode_ends[i])

    def _check_index(self, i: int) -> None:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < self.num_episodes:
            raise DatasetError(f"episode: index {i!r} out of range ({self.num_episodes} episodes)")

    def episode(self, i: int) -> Episode:
        """Read episode i (only its frames): world frame, absolute actions."""
        s, e = self.frames(i)
        a = self._arrays

        def rows(key: str) -> np.ndarray:
            return _read_rows(key, a[key], s, e)

        pc, state, action = rows(KEY_POINT_CLOUD), rows(KEY_STATE), rows(KEY_ACTION)
        label = rows(KEY_POINT_LABEL) if self.has_point_label else None
        joints = rows(KEY_JOINT_POS) if self.has_joint_pos else None
        d, attrs = self._desc, self._desc.attrs
        if d.is_delta:
            action = delta_to_absolute(state, action, attrs, d.delta_from, d.rot_delta)
        W = base_to_world(self.base_poses[i]) if d.frame == "base" else None
        if W is not None:
            pc = lift_points(pc, W)
            state = lift_rows(state, attrs.state, attrs.rotation, W).astype(np.float32)
            action = lift_rows(action, attrs.action, attrs.rotation, W)
        return Episode(
            index=int(i),
            point_cloud=pc,
            state=np.asarray(state, dtype=np.float32),
            action=np.asarray(action, dtype=np.float32),
            point_label=label,
            joint_pos=joints,
            base_pose=self.base_poses[i].copy(),
            env_seed=None if self._env_seed is None else int(self._env_seed[i]),
            attrs=self.attrs,
            source_episode=None if self._source_ep is None else int(self._source_ep[i]),
            object_transform=None if self.object_transforms is None else self.object_transforms[i].copy(),
        )

    def __getitem__(self, i: int) -> Episode:
        return self.episode(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(self.num_episodes):
            yield self.episode(i)


def _check_group_folder(p: Path) -> None:
    if not p.exists():
        raise DatasetError(f"not a zarr group: {p} (does not exist)")
    if not p.is_dir() or not (p / ".zgroup").is_file():
        extra = "; zarr format 3 found, need format 2" if (p / "zarr.json").exists() else ""
        raise DatasetError(f"not a zarr group: {p} (no .zgroup{extra})")


def _open_group(p: Path) -> zarr.Group:
    try:
        return zarr.open_group(zarr.DirectoryStore(str(p)), mode="r")
    except Exception as e:
        raise DatasetError(f"not a zarr group: {p} (cannot open: {type(e).__name__})") from None


def _stored_state_key(g: zarr.Group) -> str:
    """``data/state``, or DP3's ``data/agent_pos`` when only that is there."""
    for key in STATE_KEYS:
        if key in g:
            return key
    return KEY_STATE


def _get_array(g: zarr.Group, key: str, required: bool) -> zarr.Array | None:
    meta_file = Path(g.store.path) / key / ".zarray"
    try:
        node = g[key]
    except KeyError:
        if meta_file.exists():
            raise DatasetError(f"{key}: cannot open array (bad .zarray)") from None
        if required:
            raise DatasetError(f"{key}: missing (required key)") from None
        return None
    except Exception as e:
        raise DatasetError(f"{key}: cannot open array ({type(e).__name__}: bad .zarray)") from None
    if not isinstance(node, zarr.Array):
        raise DatasetError(f"{key}: is a group, need an array")
    return node


def _check_dtype(key: str, arr: zarr.Array, want: str) -> None:
    dt = np.dtype(arr.dtype)
    if dt == np.dtype(want):
        return
    if want == "int64" and dt.kind in "iu":
        return  # other integer widths are cast on read
    raise DatasetError(f"{key}: dtype {dt}, the contract needs {want}")


def _read_attrs(g: zarr.Group, max_attribute_bytes: int) -> dict[str, Any] | None:
    """The root ``dockanywhere`` attribute; its file's size was audited before zarr opened the group."""
    try:
        raw = g.attrs.asdict()
    except Exception as e:
        raise DatasetError(f"{ATTR_NAME}: cannot read root attributes (.zattrs: {type(e).__name__})") from None
    if ATTR_NAME not in raw:
        return None
    value = raw[ATTR_NAME]
    if isinstance(value, str):  # tolerate a JSON string
        try:
            value = json.loads(value)
        except ValueError:
            raise DatasetError(f"{ATTR_NAME}: attribute is a string but not JSON") from None
    check_expanded_size(value, max_attribute_bytes, ATTR_NAME)
    return value


def _contract_arrays(g: zarr.Group, state_key: str) -> dict[str, zarr.Array]:
    """The contract's arrays the group holds, by contract key (``state`` read from ``state_key``),
    each of the dtype it needs; DatasetError names a required one that is missing."""
    arrays: dict[str, zarr.Array] = {}
    for key, (required, dtype) in _ARRAYS.items():
        arr = _get_array(g, state_key if key == KEY_STATE else key, required)
        if arr is not None:
            _check_dtype(key, arr, dtype)
            arrays[key] = arr
    return arrays


def _check_shapes(arrays: Mapping[str, zarr.Array]) -> int:
    """Check that the arrays' shapes agree; returns ``T``, the frames. Also checks that the object
    transforms are finite (read whole: one row per episode)."""
    pc, ends = arrays[KEY_POINT_CLOUD], arrays[KEY_EPISODE_ENDS]
    if pc.ndim != 3 or pc.shape[2] not in (3, 6):
        raise DatasetError(f"{KEY_POINT_CLOUD}: shape {pc.shape}, need (T, N, 3) or (T, N, 6)")
    T, N = int(pc.shape[0]), int(pc.shape[1])
    if T == 0 or N == 0:
        raise DatasetError(f"{KEY_POINT_CLOUD}: shape {pc.shape} is empty")
    for key in (KEY_STATE, KEY_ACTION, KEY_JOINT_POS):
        if key in arrays and (arrays[key].ndim != 2 or arrays[key].shape[0] != T):
            raise DatasetError(f"{key}: shape {arrays[key].shape}, need ({T}, D) to match {KEY_POINT_CLOUD}")
    if KEY_POINT_LABEL in arrays and arrays[KEY_POINT_LABEL].shape != (T, N):
        raise DatasetError(f"{KEY_POINT_LABEL}: shape {arrays[KEY_POINT_LABEL].shape}, need ({T}, {N})")
    if ends.ndim != 1 or ends.shape[0] == 0:
        raise DatasetError(f"{KEY_EPISODE_ENDS}: shape {ends.shape}, need (E,) with E >= 1")
    E = int(ends.shape[0])
    if KEY_BASE_POSE in arrays and arrays[KEY_BASE_POSE].shape != (E, 3):
        raise DatasetError(f"{KEY_BASE_POSE}: shape {arrays[KEY_BASE_POSE].shape}, need ({E}, 3)")
    for key in (KEY_ENV_SEED, KEY_SOURCE_EPISODE):
        if key in arrays and arrays[key].shape != (E,):
            raise DatasetError(f"{key}: shape {arrays[key].shape}, need ({E},)")
    if KEY_OBJECT_TRANSFORM in arrays:
        shp = arrays[KEY_OBJECT_TRANSFORM].shape
        if len(shp) != 4 or shp[0] != E or shp[2:] != (4, 4):
            raise DatasetError(f"{KEY_OBJECT_TRANSFORM}: shape {shp}, need ({E}, K, 4, 4)")
        _first_nonfinite(KEY_OBJECT_TRANSFORM, _read_rows(KEY_OBJECT_TRANSFORM, arrays[KEY_OBJECT_TRANSFORM], 0, E), 0)
    return T


def _check_episodes(arrays: Mapping[str, zarr.Array], audit: GroupAudit, T: int) -> None:
    """Check that the required arrays' chunks are all there, that ``episode_ends`` cut the ``T`` frames
    into non-empty episodes, and that the docks are finite."""
    for key in (KEY_POINT_CLOUD, KEY_STATE, KEY_ACTION, KEY_EPISODE_ENDS):
        _check_chunks_present(key, arrays[key], _present(audit, arrays[key]))
    E = int(arrays[KEY_EPISODE_ENDS].shape[0])
    ends = _read_rows(KEY_EPISODE_ENDS, arrays[KEY_EPISODE_ENDS], 0, E).astype(np.int64)
    if ends[0] <= 0:
        raise DatasetError(f"{KEY_EPISODE_ENDS}: first end {ends[0]} must be > 0")
    steps = np.diff(ends)
    if np.any(steps <= 0):
        raise DatasetError(f"{KEY_EPISODE_ENDS}: not strictly increasing at index {int(np.argmax(steps <= 0)) + 1}")
    if ends[-1] != T:
        raise DatasetError(f"{KEY_EPISODE_ENDS}: last end {ends[-1]} != T = {T} frames")
    if KEY_BASE_POSE in arrays:
        _first_nonfinite(KEY_BASE_POSE, _read_rows(KEY_BASE_POSE, arrays[KEY_BASE_POSE], 0, E), 0)


def _check_frames(arrays: Mapping[str, zarr.Array], T: int) -> None:
    """Read every per-frame array chunk by chunk: each must decode, and the float ones be finite."""
    for key in _FINITE_KEYS + (KEY_POINT_LABEL,):
        if key not in arrays:
            continue
        arr = arrays[key]
        step = int(arr.chunks[0])
        for start in range(0, T, step):
            block = _read_rows(key, arr, start, min(start + step, T))
            if key != KEY_POINT_LABEL:
                _first_nonfinite(key, block, start)


def open_dataset(
    path: str | os.PathLike[str],
    description: Description | Mapping[str, Any] | str | Path | None = None,
    *,
    max_decoded_bytes: int = MAX_DECODED_BYTES,
    max_compression_ratio: float = MAX_COMPRESSION_RATIO,
    max_attribute_bytes: int = MAX_ATTRIBUTE_BYTES,
) -> SourceDataset:
    """Open and validate a dataset.

    description: a Description, a dict, or a YAML path (see describe.py); needed when the
    dataset has no ``dockanywhere`` attribute. If both are present they must agree
    (description frame ``world``, same attribute), else DatasetError.
    Before zarr opens the group its metadata is audited (see audit.py): the arrays read may decode
    to at most ``max_decoded_bytes``, and to ``max_compression_ratio`` times their chunk files'
    bytes; each ``.zattrs`` file and the parsed attribute take at most ``max_attribute_bytes``.
    """
    p = Path(path).expanduser().resolve()
    _check_group_folder(p)
    audit = audit_group(
        p,
        (*_ARRAYS, KEY_AGENT_POS),
        max_decoded_bytes=max_decoded_bytes,
        max_compression_ratio=max_compression_ratio,
        max_attribute_bytes=max_attribute_bytes,
    )
    g = _open_group(p)
    state_key = _stored_state_key(g)
    arrays = _contract_arrays(g, state_key)
    T = _check_shapes(arrays)
    _check_episodes(arrays, audit, T)
    desc, described = _resolve_description(g, p, description, max_attribute_bytes)
    if state_key != KEY_STATE:
        desc = dataclasses.replace(desc, attrs=desc.attrs.replace(state_key=state_key))
    with key_prefix(f"{ATTR_NAME if not described else 'describe'}: "):
        desc.attrs.state.validate_width(int(arrays[KEY_STATE].shape[1]), desc.attrs.rotation, KEY_STATE)
        desc.attrs.action.validate_width(int(arrays[KEY_ACTION].shape[1]), desc.attrs.rotation, KEY_ACTION)
    _check_frames(arrays, T)
    return SourceDataset(p, g, arrays, desc, described)


def _present(audit: GroupAudit, arr: zarr.Array) -> int:
    meta = audit.arrays.get(arr.path)
    return meta.chunk_files if meta is not None else 0


def _resolve_description(
    g: zarr.Group, p: Path, description: Description | Mapping[str, Any] | str | Path | None, max_attribute_bytes: int
) -> tuple[Description, bool]:
    raw = _read_attrs(g, max_attribute_bytes)
    given = load_description(description) if description is not None else None
    if raw is None:
        if given is None:
            raise DatasetError(
                f"{ATTR_NAME}: {p} has no '{ATTR_NAME}' attribute; give a description (spec file or flags)"
            )
        return given, True
    with key_prefix(f"{ATTR_NAME}."):
        attrs = DatasetAttrs.from_dict(raw)
    if given is None:
        return Description(attrs=attrs), False
    if given.attrs != attrs or given.frame != "world":
        raise DatasetError(
            f"describe: dataset already carries the '{ATTR_NAME}' attribute and the description disagrees"
        )
    # agrees; its delta options apply if the attribute says mode delta, and the attribute's extensions stay
    return dataclasses.replace(given, attrs=given.attrs.replace(extensions=attrs.extensions)), False
