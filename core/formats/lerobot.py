"""Export a contract-v1 dataset to the LeRobot v3 layout (``codebase_version`` ``v3.0``).

LeRobot's own writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` in the
standalone ``lerobot-dataset`` package) cannot live beside this project's pins: it brings
opencv-python-headless < 4.13, which moves numpy back to 2.2, and imports torchvision
without declaring it. So the layout is written here with pyarrow, as LeRobot writes it:

* ``meta/info.json``: features, fps, counts, path templates;
* ``meta/stats.json``: min / max / mean / std / count per feature (point clouds per channel);
* ``meta/tasks.parquet``: the task strings (the index) and their ``task_index``;
* ``meta/episodes/chunk-000/file-000.parquet``: per episode its length, task, frame range
  and data file, plus ``dockanywhere/dock`` (x, y m, yaw rad), ``dockanywhere/source_episode``,
  ``dockanywhere/env_seed`` and ``dockanywhere/object_transform`` (the placement: K 4x4
  world-frame object motions, row-major) when the dataset has them;
* ``data/chunk-XXX/file-YYY.parquet``: one row per frame, files of about 100 MB.

LeRobot has no point-cloud feature type: ``observation.point_cloud`` is a float32 ``(N, C)``
array feature per frame (xyz world m [+ rgb 0-255]), the community's way. The parquet
schemas carry the Hugging Face ``datasets`` feature metadata LeRobot's loader reads.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr
from dockanywhere.core.dataset import DatasetError, SourceDataset, open_dataset
from tqdm import tqdm

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
KEY_OBJECT_TRANSFORM = "meta/object_transform"

STATE, ACTION, POINT_CLOUD = "observation.state", "action", "observation.point_cloud"
POINT_LABEL, JOINT_POS = "observation.point_label", "observation.joint_pos"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _column_names(layout, width: int, prefix: str) -> list[str]:
    names = [f"{prefix}_{j}" for j in range(width)]
    for j, axis in zip(range(*layout.pos), "xyz", strict=True):
        names[j] = axis
    for i, j in enumerate(range(*layout.rot)):
        names[j] = f"rot_{i}"
    for i, j in enumerate(range(*layout.gripper)):
        names[j] = "gripper" if i == 0 else f"gripper_{i}"
    return names


def features(src: SourceDataset) -> dict[str, dict[str, Any]]:
    """LeRobot's feature dictionary for ``src``."""
    ep = src.episode(0)
    out: dict[str, dict[str, Any]] = {
        STATE: {
            "dtype": "float32",
            "shape": [ep.state.shape[1]],
            "names": _column_names(src.attrs.state, ep.state.shape[1], "state"),
        },
        ACTION: {
            "dtype": "float32",
            "shape": [ep.action.shape[1]],
            "names": _column_names(src.attrs.action, ep.action.shape[1], "action"),
        },
        POINT_CLOUD: {
            "dtype": "float32",
            "shape": [src.num_points, src.channels],
            "names": ["points", "xyz" if src.channels == 3 else "xyz_rgb"],
        },
    }
    if src.has_point_label:
        out[POINT_LABEL] = {"dtype": "uint8", "shape": [src.num_points], "names": None}
    if ep.joint_pos is not None:
        out[JOINT_POS] = {"dtype": "float32", "shape": [ep.joint_pos.shape[1]], "names": None}
    out["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in INDEX_FEATURES[1:]:
        out[k] = {"dtype": "int64", "shape": [1], "names": None}
    return out


def _arrow_type(ft: dict) -> pa.DataType:
    value = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    shape = ft["shape"]
    if shape == [1]:
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    return pa.list_(pa.list_(value))  # datasets' Array2D storage


def _hf_feature(ft: dict) -> dict:
    """The ``datasets`` feature JSON (schema metadata) matching :func:`_arrow_type`."""
    shape = ft["shape"]
    if shape == [1]:
        return {"dtype": ft["dtype"], "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": shape[0], "_type": "Sequence"}
    return {"shape": shape, "dtype": ft["dtype"], "_type": "Array2D"}


def _schema(feats: dict[str, dict]) -> pa.Schema:
    meta = {"info": {"features": {k: _hf_feature(ft) for k, ft in feats.items()}}}
    return pa.schema([(k, _arrow_type(ft)) for k, ft in feats.items()], metadata={"huggingface": json.dumps(meta)})


def _column(values: np.ndarray, typ: pa.DataType) -> pa.Array:
    """A frame column from ``(T,)``, ``(T, D)`` or ``(T, N, C)`` values, without a Python loop per frame."""
    v = np.ascontiguousarray(values)
    if v.ndim == 1:
        return pa.array(v, type=typ)
    if v.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(pa.array(v.ravel(), type=typ.value_type), v.shape[1])
    T, N, C = v.shape
    inner = pa.ListArray.from_arrays(
        pa.array(np.arange(0, T * N * C + 1, C, dtype=np.int32)), pa.array(v.ravel(), type=typ.value_type.value_type)
    )
    return pa.ListArray.from_arrays(pa.array(np.arange(0, T * N + 1, N, dtype=np.int32)), inner)


class _Stats:
    """Running min / max / sum / sum of squares per feature, reduced to shape ``reduce_to``."""

    def __init__(self) -> None:
        self.acc: dict[str, dict[str, Any]] = {}

    def add(self, key: str, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64)
        v = v.reshape(-1, v.shape[-1]) if v.ndim > 1 else v.reshape(-1, 1)
        a = self.acc.setdefault(
            key,
            {
                "min": np.full(v.shape[1], np.inf),
                "max": np.full(v.shape[1], -np.inf),
                "sum": np.zeros(v.shape[1]),
                "sq": np.zeros(v.shape[1]),
                "n": 0,
            },
        )
        a["min"] = np.minimum(a["min"], v.min(axis=0))
        a["max"] = np.maximum(a["max"], v.max(axis=0))
        a["sum"] += v.sum(axis=0)
        a["sq"] += (v * v).sum(axis=0)
        a["n"] += len(v)

    def to_dict(self, frames: dict[str, int]) -> dict[str, dict[str, list]]:
        out = {}
        for k, a in self.acc.items():
            mean = a["sum"] / a["n"]
            std = np.sqrt(np.maximum(a["sq"] / a["n"] - mean * mean, 0.0))
            out[k] = {
                "min": a["min"].tolist(),
                "max": a["max"].tolist(),
                "mean": mean.tolist(),
                "std": std.tolist(),
                "count": [frames[k]],
            }
        return out


def _task(src: SourceDataset, task: str | None) -> str:
    if task:
        return task
    ext = src.attrs.extensions or {}
    return str(ext["task"]) if isinstance(ext.get("task"), str) else src.path.stem


def _object_transforms(src: SourceDataset) -> np.ndarray | None:
    g = zarr.open_group(str(src.path), mode="r")
    if KEY_OBJECT_TRANSFORM not in g:
        return None
    m = np.asarray(g[KEY_OBJECT_TRANSFORM][:], dtype=np.float64)
    if m.ndim != 4 or m.shape[0] != src.num_episodes or m.shape[2:] != (4, 4):
        raise DatasetError(f"{KEY_OBJECT_TRANSFORM}: shape {m.shape}, need ({src.num_episodes}, K, 4, 4)")
    return m.reshape(src.num_episodes, -1)


def _frame_columns(
    ep, e: int, start: int, task_index: int, fps: int, has_label: bool, has_joints: bool
) -> dict[str, np.ndarray]:
    T = ep.num_frames
    cols = {STATE: ep.state, ACTION: ep.action, POINT_CLOUD: ep.point_cloud}
    if has_label:
        cols[POINT_LABEL] = ep.point_label
    if has_joints:
        cols[JOINT_POS] = ep.joint_pos
    cols["timestamp"] = (np.arange(T) / fps).astype(np.float32)
    cols["frame_index"] = np.arange(T, dtype=np.int64)
    cols["episode_index"] = np.full(T, e, dtype=np.int64)
    cols["index"] = np.arange(start, start + T, dtype=np.int64)
    cols["task_index"] = np.full(T, task_index, dtype=np.int64)
    return cols


def export_lerobot(
    dataset: str | os.PathLike | SourceDataset,
    out: str | os.PathLike,
    *,
    repo_id: str = "local/dockanywhere",
    fps: int = 20,
    task: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Write ``dataset`` as a LeRobot v3 dataset folder ``out``; returns a summary.

    task: the episodes' task string (default: the attribute's ``task`` extension, else the
    dataset's name). The folder is built under a temporary name beside ``out`` and renamed
    into place at the end, so ``out`` is never half-written.
    """
    src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
        raise DatasetError(f"fps: need a positive integer, got {fps!r}")
    out = Path(out).expanduser().absolute()
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise FileExistsError(f"{out} already exists (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{uuid.uuid4().hex}"
    try:
        summary = _write(src, tmp, repo_id, fps, _task(src, task), progress)
        if out.exists() or out.is_symlink():
            shutil.rmtree(out) if out.is_dir() and not out.is_symlink() else out.unlink()
        os.rename(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return summary | {"out": str(out)}


def _write(src: SourceDataset, root: Path, repo_id: str, fps: int, task: str, progress: bool) -> dict:
    feats = features(src)
    schema = _schema(feats)
    stats, placements = _Stats(), _object_transforms(src)
    episodes: list[dict] = []
    writer, file_index, file_bytes, start = None, 0, 0, 0
    try:
        for e in tqdm(range(src.num_episodes), desc="export", unit="ep", disable=not progress):
            ep = src.episode(e)
            cols = _frame_columns(ep, e, start, 0, fps, src.has_point_label, src.has_joint_pos)
            if writer is not None and file_bytes > DATA_FILE_MB * 2**20:
                writer.close()
                writer, file_index, file_bytes = None, file_index + 1, 0
            chunk, fidx = divmod(file_index, CHUNKS_SIZE)
            if writer is None:
                path = root / DATA_PATH.format(chunk_index=chunk, file_index=fidx)
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, schema)
            writer.write_table(pa.table([_column(cols[k], schema.field(k).type) for k in schema.names], schema=schema))
            file_bytes += sum(v.nbytes for v in cols.values())
            for k, v in cols.items():
                if k not in (POINT_LABEL,):
                    stats.add(k, v)
            row = {
                "episode_index": e,
                "tasks": [task],
                "length": ep.num_frames,
                "data/chunk_index": chunk,
                "data/file_index": fidx,
                "dataset_from_index": start,
                "dataset_to_index": start + ep.num_frames,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "dockanywhere/dock": ep.base_pose.tolist(),
            }
            if src.source_episodes is not None:
                row["dockanywhere/source_episode"] = int(src.source_episodes[e])
            if src.env_seeds is not None:
                row["dockanywhere/env_seed"] = int(src.env_seeds[e])
            if placements is not None:
                row["dockanywhere/object_transform"] = placements[e].tolist()
            episodes.append(row)
            start += ep.num_frames
    finally:
        if writer is not None:
            writer.close()
    _write_meta(root, src, feats, stats.to_dict({k: start for k in feats}), episodes, repo_id, fps, task, file_index)
    return {
        "format": "lerobot",
        "repo_id": repo_id,
        "episodes": len(episodes),
        "frames": start,
        "task": task,
        "data_files": file_index + 1,
    }


def _write_meta(
    root: Path,
    src: SourceDataset,
    feats: dict,
    stats: dict,
    episodes: list[dict],
    repo_id: str,
    fps: int,
    task: str,
    last_file: int,
) -> None:
    meta = root / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    total = episodes[-1]["dataset_to_index"]
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": src.attrs.robot.name,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": feats,
        "repo_id": repo_id,
        "dockanywhere": {"attribute": src.attrs.to_dict(), "source": str(src.path), "data_files": last_file + 1},
    }
    (root / INFO_PATH).write_text(json.dumps(info, indent=2))
    (root / STATS_PATH).write_text(json.dumps(stats, indent=2))
    tasks = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task])})
    # pandas reads the "task" column back as the index, as LeRobot's load_tasks expects
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "pandas_version": "2.2.0",
    }
    pq.write_table(tasks.replace_schema_metadata({"pandas": json.dumps(pandas_meta)}), root / TASKS_PATH)
    pq.write_table(pa.Table.from_pylist(episodes), root / EPISODES_PATH.format(chunk_index=0, file_index=0))
