"""Stream episodes into a contract-v1 dataset, atomically.

:class:`DatasetWriter` writes into a hidden sibling directory ``.{name}.partial-{uuid}``
and renames it to the final path on :meth:`DatasetWriter.close`. Frames are buffered and
only whole ``chunk_frames`` chunks are appended to the zarr arrays (the last, partial chunk
on close), so memory is bounded by ``chunk_frames`` + one episode and no chunk is written
twice. On an error inside the ``with`` block nothing appears under the final name.

Layout written: zarr format 2, Blosc zstd clevel 1 with byte shuffle, chunks
``(chunk_frames, ...)`` along time for ``data/*``, one chunk for ``meta/*``.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from numcodecs import Blosc, blosc

from ..vocabulary import COMPRESSION_LEVEL
from .contract import (
    ATTR_NAME,
    KEY_ACTION,
    KEY_BASE_POSE,
    KEY_ENV_SEED,
    KEY_EPISODE_ENDS,
    KEY_JOINT_POS,
    KEY_OBJECT_TRANSFORM,
    KEY_POINT_CLOUD,
    KEY_POINT_LABEL,
    KEY_SOURCE_EPISODE,
    KEY_STATE,
    DatasetAttrs,
    DatasetError,
)

# Blosc's own threads compress one chunk to different bytes from run to run (numcodecs uses them when
# called from the main thread, where a dataset's last chunk is written): the same episodes written twice
# must give the same files, so every chunk is compressed on the calling thread alone.
blosc.use_threads = False


def compressor(level: int = COMPRESSION_LEVEL) -> Blosc:
    """The contract's Blosc zstd with byte shuffle at ``level`` (0: stored uncompressed, 9: smallest)."""
    if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level <= 9:
        raise DatasetError(f"compression_level: need an integer in 0..9, got {level!r}")
    return Blosc(cname="zstd", clevel=level, shuffle=Blosc.SHUFFLE)


def _float(key: str, x: Any, ndim: int) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "fiu" or a.ndim != ndim:
        raise DatasetError(f"{key}: need a {ndim}-D float array, got {a.dtype} shape {a.shape}")
    a = a.astype(np.float32, copy=False)
    if not np.isfinite(a).all():
        pos = tuple(int(v) for v in np.argwhere(~np.isfinite(a))[0])
        raise DatasetError(f"{key}: not finite at frame {pos[0]} (index {list(pos)})")
    return a


def _int_or_none(key: str, v: Any) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise DatasetError(f"{key}: need an integer, got {v!r}")
    return int(v)


def _is_zarr_dir(p: Path) -> bool:
    return p.is_dir() and ((p / ".zgroup").exists() or not any(p.iterdir()))


class DatasetWriter:
    """Write a dataset episode by episode.

    path: final dataset directory. attrs: the ``dockanywhere`` attribute (action mode must be
    ``absolute``). overwrite: replace an existing dataset at ``path`` (only a zarr group or
    an empty directory) at close. chunk_frames: frames per chunk along time (100 by contract).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        attrs: DatasetAttrs,
        *,
        overwrite: bool = False,
        chunk_frames: int = 100,
        compression_level: int = COMPRESSION_LEVEL,
    ):
        if not isinstance(attrs, DatasetAttrs):
            raise DatasetError("attrs: need a DatasetAttrs")
        if attrs.action.mode != "absolute":
            raise DatasetError(f"action.mode: outputs carry absolute actions, got {attrs.action.mode!r}")
        if isinstance(chunk_frames, bool) or not isinstance(chunk_frames, int) or chunk_frames < 1:
            raise DatasetError(f"chunk_frames: need a positive integer, got {chunk_frames!r}")
        self.path = Path(path).expanduser().absolute()
        self.attrs = attrs
        self.overwrite = overwrite
        self.chunk_frames = chunk_frames
        self.compressor = compressor(compression_level)
        self._check_target()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.parent / f".{self.path.name}.partial-{uuid.uuid4().hex}"
        self._group = zarr.open_group(zarr.DirectoryStore(str(self._tmp)), mode="w")
        self._arrays: dict[str, zarr.Array] = {}
        self._pending: dict[str, list[np.ndarray]] = {}
        self._buffered = 0
        self.peak_buffered_frames = 0
        self._shape: dict[str, tuple[int, ...]] = {}
        self._ends: list[int] = []
        self._base: list[np.ndarray] = []
        self._source: list[int | None] = []
        self._seed: list[int | None] = []
        self._objT: list[np.ndarray | None] = []
        self._closed = False

    # --- context manager -------------------------------------------------
    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()

    @property
    def buffered_frames(self) -> int:
        """Frames held in memory, not yet written (always < chunk_frames between calls)."""
        return self._buffered

    @property
    def num_episodes(self) -> int:
        return len(self._ends)

    def _check_target(self) -> None:
        if self.path.exists() or self.path.is_symlink():
            if not self.overwrite:
                raise DatasetError(f"path: {self.path} already exists (pass overwrite=True to replace it)")
            if not _is_zarr_dir(self.path):
                raise DatasetError(f"path: refusing to overwrite {self.path} (not a zarr group or empty directory)")

    # --- writing ----------------------------------------------------------
    def _create(self, key: str, row_shape: tuple[int, ...], dtype: str) -> None:
        self._arrays[key] = self._group.create_dataset(
            self.attrs.state_key if key == KEY_STATE else key,
            shape=(0, *row_shape),
            chunks=(self.chunk_frames, *row_shape),
            dtype=dtype,
            compressor=self.compressor,
            write_empty_chunks=True,
        )
        self._pending[key] = []
        self._shape[key] = row_shape

    def add_episode(
        self,
        point_cloud: np.ndarray,
        state: np.ndarray,
        action: np.ndarray,
        *,
        base_pose: np.ndarray,
        source_episode: int | None = None,
        point_label: np.ndarray | None = None,
        joint_pos: np.ndarray | None = None,
        env_seed: int | None = None,
        object_transform: np.ndarray | None = None,
    ) -> None:
        """Append one episode of T frames.

        point_cloud: ``(T, N, 3|6)`` world xyz m [+ rgb 0-255]; state ``(T, Ds)``; action
        ``(T, Da)`` absolute world targets (all cast to float32, must be finite).
        base_pose: ``(3,)`` dock x, y m, yaw rad. point_label: ``(T, N)`` ints 0..255 or None;
        joint_pos: ``(T, dof)`` or None (each either for every episode or for none).
        object_transform: ``(K, 4, 4) float64`` world-frame motion of each of the attribute's K
        objects (``world_T_object' = M @ world_T_object``) or None (nothing moved: identity).
        """
        if self._closed:
            raise DatasetError("writer: already closed")
        pc = _float(KEY_POINT_CLOUD, point_cloud, 3)
        st = _float(KEY_STATE, state, 2)
        ac = _float(KEY_ACTION, action, 2)
        T = pc.shape[0]
        if T == 0:
            raise DatasetError(f"{KEY_POINT_CLOUD}: episode has no frames")
        if pc.shape[2] not in (3, 6):
            raise DatasetError(f"{KEY_POINT_CLOUD}: last dimension {pc.shape[2]}, need 3 or 6")
        for key, a in ((KEY_STATE, st), (KEY_ACTION, ac)):
            if a.shape[0] != T:
                raise DatasetError(f"{key}: {a.shape[0]} frames, point cloud has {T}")
        self.attrs.state.validate_width(st.shape[1], self.attrs.rotation, KEY_STATE)
        self.attrs.action.validate_width(ac.shape[1], self.attrs.rotation, KEY_ACTION)
        rows: dict[str, np.ndarray] = {KEY_POINT_CLOUD: pc, KEY_STATE: st, KEY_ACTION: ac}
        if point_label is not None:
            lab = np.asarray(point_label)
            if lab.shape != pc.shape[:2] or lab.dtype.kind not in "iu":
                raise DatasetError(f"{KEY_POINT_LABEL}: need integer {pc.shape[:2]}, got {lab.dtype} {lab.shape}")
            if lab.size and (lab.min() < 0 or lab.max() > 255):
                raise DatasetError(f"{KEY_POINT_LABEL}: values outside 0..255")
            rows[KEY_POINT_LABEL] = lab.astype(np.uint8, copy=False)
        if joint_pos is not None:
            jp = _float(KEY_JOINT_POS, joint_pos, 2)
            if jp.shape[0] != T:
                raise DatasetError(f"{KEY_JOINT_POS}: {jp.shape[0]} frames, point cloud has {T}")
            rows[KEY_JOINT_POS] = jp
        bp = np.asarray(base_pose, dtype=np.float64)
        if bp.shape != (3,) or not np.isfinite(bp).all():
            raise DatasetError(f"{KEY_BASE_POSE}: need finite (x, y, yaw), got {base_pose!r}")
        src = _int_or_none(KEY_SOURCE_EPISODE, source_episode)
        seed = _int_or_none(KEY_ENV_SEED, env_seed)
        objT = _object_transform(object_transform, len(self.attrs.objects))

        if not self._arrays:
            for key, a in rows.items():
                self._create(key, a.shape[1:], "uint8" if key == KEY_POINT_LABEL else "float32")
        if set(rows) != set(self._arrays):
            missing = sorted(set(rows) ^ set(self._arrays))[0]
            raise DatasetError(f"{missing}: given for some episodes but not others")
        for key, a in rows.items():
            if a.shape[1:] != self._shape[key]:
                raise DatasetError(f"{key}: row shape {a.shape[1:]} differs from earlier episodes {self._shape[key]}")
        for key, a in rows.items():
            self._pending[key].append(a)
        self._buffered += T
        self.peak_buffered_frames = max(self.peak_buffered_frames, self._buffered)
        self._ends.append((self._ends[-1] if self._ends else 0) + T)
        self._base.append(bp)
        self._source.append(src)
        self._seed.append(seed)
        self._objT.append(objT)
        self._flush(final=False)

    def _flush(self, final: bool) -> None:
        n = self._buffered if final else (self._buffered // self.chunk_frames) * self.chunk_frames
        if n == 0:
            return
        for key, parts in self._pending.items():
            block = np.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]
            self._arrays[key].append(block[:n], axis=0)
            rest = block[n:]
            self._pending[key] = [rest.copy()] if len(rest) else []
        self._buffered -= n

    # --- finishing --------------------------------------------------------
    def close(self) -> None:
        """Flush, write meta arrays and the attribute, then rename into place."""
        if self._closed:
            return
        try:
            if not self._ends:
                raise DatasetError("writer: no episodes to write")
            self._check_target()
            self._flush(final=True)
            E = len(self._ends)
            meta = {
                KEY_EPISODE_ENDS: np.asarray(self._ends, dtype=np.int64),
                KEY_BASE_POSE: np.stack(self._base).astype(np.float64),
            }
            if any(s is not None for s in self._source):
                meta[KEY_SOURCE_EPISODE] = np.asarray([-1 if s is None else s for s in self._source], np.int64)
            if all(s is not None for s in self._seed):
                meta[KEY_ENV_SEED] = np.asarray(self._seed, dtype=np.int64)
            if any(m is not None for m in self._objT):
                eye = np.broadcast_to(np.eye(4), (len(self.attrs.objects), 4, 4))
                meta[KEY_OBJECT_TRANSFORM] = np.stack([eye if m is None else m for m in self._objT])
            for key, arr in meta.items():
                self._group.create_dataset(
                    key, data=arr, chunks=(E,) + arr.shape[1:], compressor=self.compressor, dtype=arr.dtype
                )
            self._group.attrs[ATTR_NAME] = self.attrs.to_dict()
            self._publish()
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def _publish(self) -> None:
        old = None
        if self.path.exists() or self.path.is_symlink():
            old = self.path.parent / f".{self.path.name}.old-{uuid.uuid4().hex}"
            os.rename(self.path, old)
        try:
            os.rename(self._tmp, self.path)
        except BaseException:
            if old is not None:
                os.rename(old, self.path)
            raise
        if old is not None:
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old, ignore_errors=True)
            else:
                old.unlink(missing_ok=True)

    def abort(self) -> None:
        """Drop everything written so far; the final path is left untouched."""
        self._closed = True
        self._pending = {}
        self._buffered = 0
        shutil.rmtree(self._tmp, ignore_errors=True)


def _object_transform(m: np.ndarray | None, k: int) -> np.ndarray | None:
    if m is None:
        return None
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (k, 4, 4):
        raise DatasetError(f"{KEY_OBJECT_TRANSFORM}: need finite ({k}, 4, 4) (one per attribute object), got {a.shape}")
    if not np.isfinite(a).all():
        raise DatasetError(f"{KEY_OBJECT_TRANSFORM}: values must be finite")
    if not np.allclose(a[:, 3], [0.0, 0.0, 0.0, 1.0]):
        raise DatasetError(f"{KEY_OBJECT_TRANSFORM}: last rows must be [0, 0, 0, 1]")
    return a


def copy_dataset(
    src: Any, out_path: str | Path, *, overwrite: bool = False, change: Callable[[Any], dict] | None = None
) -> int:
    """Stream every episode of ``src`` (a SourceDataset) through a DatasetWriter, unchanged or with
    ``change(episode)`` replacing fields by name (see ``Episode.written``).

    Returns the number of episodes written. Output actions are absolute world targets.
    """
    with DatasetWriter(out_path, src.attrs, overwrite=overwrite) as w:
        for ep in src:
            w.add_episode(**ep.written(**(change(ep) if change else {})))
        return w.num_episodes
