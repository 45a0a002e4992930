"""Export a contract-v1 dataset to the LeRobot v3 layout (``codebase_version`` ``v3.0``).

LeRobot's own writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` in the
standalone ``lerobot-dataset`` package) cannot live beside this project's pins: it brings
opencv-python-headless < 4.13, which moves numpy back to 2.2, and imports torchvision
without declaring it. So the layout is written here with pyarrow, as LeRobot 0.6 writes it:

* ``meta/info.json``: only the fields LeRobot's ``DatasetInfo`` knows (features, fps, counts,
  path templates, robot_type, splits), so loading it warns about nothing;
* ``meta/stats.json``: per feature of info.json ``min``, ``max``, ``mean``, ``std``, ``count``
  and the quantiles ``q01`` ... ``q99`` (QUANTILES normalisation needs them), shaped as LeRobot
  shapes them (:mod:`.lerobot_stats`: per channel for the point cloud, per point slot for labels);
* ``meta/tasks.parquet``: the task strings (the index) and their ``task_index``;
* ``meta/episodes/chunk-000/file-000.parquet``: per episode its length, task, frame range, data
  file and LeRobot's ``stats/<feature>/<stat>`` columns (the episode's stats, lists of floats),
  then this project's columns (:data:`EPISODE_COLUMNS`);
* ``data/chunk-XXX/file-YYY.parquet``: one row per frame, files of about 100 MB.

Where our metadata lives: LeRobot's tools rebuild info.json from ``DatasetInfo`` (dropping
other fields) and ``aggregate_datasets`` (``lerobot-edit-dataset merge``) creates a fresh
``meta/``, but they copy the episodes tables row for row with every column. So everything of
ours is an episode column, which survives a merge; each episode carries its source's attribute:

* ``dockanywhere/dock``: the episode's base pose (x, y m, yaw rad);
* ``dockanywhere/source_episode``, ``dockanywhere/env_seed``: when the dataset has them;
* ``dockanywhere/object_transform``: the placement, K 4x4 world-frame object motions, row-major;
* ``dockanywhere/attribute``: the ``dockanywhere`` attribute as a JSON string.

(LeRobot's ``delete_episodes`` / ``split`` rebuild the rows from its own columns and drop ours.)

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
from dockanywhere.core.dataset.simulated import SIM_ATTR
from tqdm import tqdm

from .lerobot_stats import DatasetStats, stat_columns

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200  # LeRobot's default; no videos are written
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"

STATE, ACTION, POINT_CLOUD = "observation.state", "action", "observation.point_cloud"
POINT_LABEL, JOINT_POS = "observation.point_label", "observation.joint_pos"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
EPISODE_DOCK, EPISODE_SOURCE = "dockanywhere/dock", "dockanywhere/source_episode"
EPISODE_ENV_SEED, EPISODE_OBJECT_TRANSFORM = "dockanywhere/env_seed", "dockanywhere/object_transform"
EPISODE_ATTRIBUTE = "dockanywhere/attribute"
EPISODE_COLUMNS = (EPISODE_DOCK, EPISODE_SOURCE, EPISODE_ENV_SEED, EPISODE_OBJECT_TRANSFORM, EPISODE_ATTRIBUTE)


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


def default_task(src: SourceDataset) -> str:
    """The task string of an export without ``--task``: the attribute's ``task``, else a ``name`` it
    carries, else the task ``sim record`` noted, else the dataset folder's name."""
    ext = src.attrs.extensions or {}
    sim = zarr.open_group(str(src.path), mode="r").attrs.get(SIM_ATTR) or {}
    for value in (src.attrs.task, ext.get("name"), sim.get("task") if isinstance(sim, dict) else None):
        if isinstance(value, str) and value.strip():
            return value
    return src.path.stem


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

    repo_id: the name to load it by (``LeRobotDataset(repo_id, root=out)``); LeRobot keeps it
    outside info.json. task: the episodes' task string (default: :func:`default_task`). The
    folder is built under a temporary name beside ``out`` and renamed into place at the end, so
    ``out`` is never half-written.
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
        summary = _write(src, tmp, fps, task or default_task(src), progress)
        if out.exists() or out.is_symlink():
            shutil.rmtree(out) if out.is_dir() and not out.is_symlink() else out.unlink()
        os.rename(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return summary | {"out": str(out), "repo_id": repo_id}


class _DataFiles:
    """``data/chunk-XXX/file-YYY.parquet`` files of about :data:`DATA_FILE_MB` each, episode by episode."""

    def __init__(self, root: Path, schema: pa.Schema) -> None:
        self.root, self.schema = root, schema
        self.writer: pq.ParquetWriter | None = None
        self.file_index, self.file_bytes = 0, 0

    def write(self, cols: dict[str, np.ndarray]) -> tuple[int, int]:
        """Append one episode's frame columns; returns its ``(chunk_index, file_index)``."""
        if self.writer is not None and self.file_bytes > DATA_FILE_MB * 2**20:
            self.close()
            self.file_index, self.file_bytes = self.file_index + 1, 0
        chunk, fidx = divmod(self.file_index, CHUNKS_SIZE)
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=fidx)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, self.schema)
        columns = [_column(cols[k], self.schema.field(k).type) for k in self.schema.names]
        self.writer.write_table(pa.table(columns, schema=self.schema))
        self.file_bytes += sum(v.nbytes for v in cols.values())
        return chunk, fidx

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _episode_row(
    src: SourceDataset, e: int, ep, task: str, where: tuple[int, int], start: int, ep_stats: dict, extra: dict
) -> dict[str, Any]:
    """One row of ``meta/episodes``: LeRobot's columns in its order, then ours (``dockanywhere/...``)."""
    row: dict[str, Any] = {
        "episode_index": e,
        "tasks": [task],
        "length": ep.num_frames,
        "data/chunk_index": where[0],
        "data/file_index": where[1],
        "dataset_from_index": start,
        "dataset_to_index": start + ep.num_frames,
        **stat_columns(ep_stats),
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
        EPISODE_DOCK: ep.base_pose.tolist(),
    }
    if src.source_episodes is not None:
        row[EPISODE_SOURCE] = int(src.source_episodes[e])
    if src.env_seeds is not None:
        row[EPISODE_ENV_SEED] = int(src.env_seeds[e])
    if extra.get("placements") is not None:
        row[EPISODE_OBJECT_TRANSFORM] = extra["placements"][e].tolist()
    row[EPISODE_ATTRIBUTE] = extra["attribute"]
    return row


def _write(src: SourceDataset, root: Path, fps: int, task: str, progress: bool) -> dict:
    feats = features(src)
    stats, files = DatasetStats(), _DataFiles(root, _schema(feats))
    placements = None if src.object_transforms is None else src.object_transforms.reshape(src.num_episodes, -1)
    extra = {"placements": placements, "attribute": json.dumps(src.attrs.to_dict())}
    episodes: list[dict] = []
    start = 0
    try:
        for e in tqdm(range(src.num_episodes), desc="export", unit="ep", disable=not progress):
            ep = src.episode(e)
            cols = _frame_columns(ep, e, start, 0, fps, src.has_point_label, src.has_joint_pos)
            where = files.write(cols)
            ep_stats = {k: stats.add(k, v) for k, v in cols.items()}
            episodes.append(_episode_row(src, e, ep, task, where, start, ep_stats, extra))
            start += ep.num_frames
    finally:
        files.close()
    _histogram_pass(src, stats, episodes, fps)
    _write_meta(root, src, feats, stats.to_dict(), episodes, fps, task)
    return {
        "format": "lerobot",
        "episodes": len(episodes),
        "frames": start,
        "task": task,
        "data_files": files.file_index + 1,
    }


def _histogram_pass(src: SourceDataset, stats: DatasetStats, episodes: list[dict], fps: int) -> None:
    """Read the episodes again for the features whose dataset quantiles need histograms (large data)."""
    pending = stats.pending()
    for e in range(src.num_episodes) if pending else ():
        ep = src.episode(e)
        cols = _frame_columns(ep, e, episodes[e]["dataset_from_index"], 0, fps, src.has_point_label, src.has_joint_pos)
        for k in pending:
            stats.add_histogram(k, cols[k])


def _write_meta(
    root: Path, src: SourceDataset, feats: dict, stats: dict, episodes: list[dict], fps: int, task: str
) -> None:
    meta = root / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": src.attrs.robot.name,
        "total_episodes": len(episodes),
        "total_frames": episodes[-1]["dataset_to_index"],
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": feats,
    }
    (root / INFO_PATH).write_text(json.dumps(info, indent=2))
    (root / STATS_PATH).write_text(json.dumps({k: {s: v.tolist() for s, v in st.items()} for k, st in stats.items()}))
    _write_tasks(root, task)
    pq.write_table(pa.Table.from_pylist(episodes), root / EPISODES_PATH.format(chunk_index=0, file_index=0))


def _write_tasks(root: Path, task: str) -> None:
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
