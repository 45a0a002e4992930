"""zarr -> LeRobot v3 folder -> read back with pyarrow, frame for frame, and checked the way LeRobot's
loader and tools read it (info fields, stats per feature with quantiles, per-episode stats columns),
on the DemoGen samples, an augmented mug and an augmented mug with moved objects."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
import zarr
from dockanywhere.core.augment import AugmentConfig, augment
from dockanywhere.core.dataset import DatasetWriter, ObjectSpec, open_dataset
from dockanywhere.core.dataset.simulated import SIM_ATTR
from dockanywhere.core.docks.placements import PlacementSpec
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.formats.lerobot import EPISODE_ATTRIBUTE, default_task, export_lerobot
from dockanywhere.core.formats.lerobot_stats import QUANTILE_KEYS, QUANTILES, STAT_KEYS, DatasetStats
from dockanywhere.core.parsing.parse import ParseConfig, parse_episode

ROOT = Path(__file__).resolve().parents[3]
SAMPLES, SPECS = ROOT / "data" / "demogen", ROOT / "tests" / "data" / "demogen"
MUG, MUG_SPEC = SAMPLES / "mug.zarr", SPECS / "mug.yaml"
# the fields LeRobot 0.6's DatasetInfo knows; any other one is warned about on every load
DATASET_INFO_FIELDS = {
    "codebase_version",
    "fps",
    "features",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "chunks_size",
    "data_files_size_in_mb",
    "video_files_size_in_mb",
    "data_path",
    "video_path",
    "robot_type",
    "splits",
    "tools",
}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dockanywhere.core.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def augmented(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("aug") / "mug_aug.zarr"
    augment(
        open_dataset(MUG, MUG_SPEC), out, AugmentConfig(sample=SampleSpec(count=2), episodes=(0, 2)), progress=False
    )
    return out


def read_back(root: Path) -> tuple[dict, list[dict], dict[str, np.ndarray]]:
    """info.json, the episodes table and every frame column, read as LeRobot's layout says."""
    info = json.loads((root / "meta" / "info.json").read_text())
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in episodes})
    tables = [pq.read_table(root / info["data_path"].format(chunk_index=c, file_index=f)) for c, f in files]
    cols = {}
    for name, ft in info["features"].items():
        parts = [t.column(name).to_pylist() for t in tables]
        cols[name] = np.asarray([v for p in parts for v in p], dtype=ft["dtype"])
    return info, episodes, cols


def test_export_reads_back_frame_for_frame(augmented: Path, tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    res = run(
        "export",
        str(augmented),
        "--format",
        "lerobot",
        "--out",
        str(out),
        "--repo-id",
        "local/mug",
        "--task",
        "hang the mug",
        "--fps",
        "10",
        "--no-progress",
    )
    assert res.returncode == 0, res.stderr
    src = open_dataset(augmented)
    info, episodes, cols = read_back(out)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and set(info) <= DATASET_INFO_FIELDS
    assert info["total_episodes"] == src.num_episodes and info["total_frames"] == src.num_frames
    assert info["features"]["observation.point_cloud"]["shape"] == [1024, 6]
    assert [e["episode_index"] for e in episodes] == list(range(src.num_episodes))
    np.testing.assert_array_equal([e["dockanywhere/dock"] for e in episodes], src.base_poses)
    np.testing.assert_array_equal([e["dockanywhere/source_episode"] for e in episodes], src.source_episodes)
    for e, row in enumerate(episodes):
        ep = src.episode(e)
        s, t = row["dataset_from_index"], row["dataset_to_index"]
        assert (s, t) == src.frames(e) and row["length"] == ep.num_frames and row["tasks"] == ["hang the mug"]
        np.testing.assert_array_equal(cols["observation.state"][s:t], ep.state)
        np.testing.assert_array_equal(cols["action"][s:t], ep.action)
        np.testing.assert_array_equal(cols["observation.point_cloud"][s:t], ep.point_cloud)
        np.testing.assert_array_equal(cols["frame_index"][s:t], np.arange(ep.num_frames))
        np.testing.assert_array_equal(cols["episode_index"][s:t], e)
        np.testing.assert_allclose(cols["timestamp"][s:t], np.arange(ep.num_frames) / 10, rtol=1e-6)
    np.testing.assert_array_equal(cols["index"], np.arange(src.num_frames))
    stats = json.loads((out / "meta" / "stats.json").read_text())
    all_states = np.concatenate([src.episode(e).state for e in range(src.num_episodes)]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], all_states.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["std"], all_states.std(axis=0), atol=1e-6)
    pc = cols["observation.point_cloud"].reshape(-1, 6)
    np.testing.assert_allclose(stats["observation.point_cloud"]["max"], pc.max(axis=0))
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "hang the mug"}]
    # the parquet schema tells datasets / LeRobot the feature types
    hf = json.loads(
        pq.read_schema(out / info["data_path"].format(chunk_index=0, file_index=0)).metadata[b"huggingface"]
    )
    assert hf["info"]["features"]["observation.point_cloud"] == {
        "shape": [1024, 6],
        "dtype": "float32",
        "_type": "Array2D",
    }


def test_export_refusals_leave_nothing(augmented: Path, tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    out.mkdir()
    res = run("export", str(augmented), "--format", "lerobot", "--out", str(out), "--no-progress")
    assert res.returncode == 2 and "already exists" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = run("export", str(MUG), "--format", "lerobot", "--out", str(tmp_path / "x"), "--no-progress")
    assert res.returncode == 2 and "no 'dockanywhere' attribute" in res.stderr, res.stderr
    res = run("export", str(augmented), "--format", "lerobot", "--out", str(tmp_path / "y"), "--repo-id", "mug")
    assert res.returncode == 2 and "--repo-id: need owner/name" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lerobot"]


def stat_shape(ft: dict) -> list[int]:
    """LeRobot's stats shape of a non-image feature: every axis but the last is reduced."""
    return [1] if ft["shape"] == [1] else [ft["shape"][-1]]


def check_lerobot_layout(root: Path) -> tuple[dict, dict, list[dict], dict[str, np.ndarray]]:
    """What LeRobot's loader and tools read, checked against the frames; returns info, stats, episodes, frames."""
    info, episodes, cols = read_back(root)
    assert set(info) <= DATASET_INFO_FIELDS, set(info) - DATASET_INFO_FIELDS
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert set(stats) == set(info["features"])
    n = info["total_frames"]
    for name, ft in info["features"].items():
        st = stats[name]
        assert set(st) == set(STAT_KEYS), name
        assert st["count"] == [n]
        for key in STAT_KEYS[:4] + QUANTILE_KEYS:
            assert np.shape(st[key]) == tuple(stat_shape(ft)), (name, key)
        rows = cols[name].reshape(n, -1, stat_shape(ft)[0]).reshape(-1, stat_shape(ft)[0]).astype(np.float64)
        np.testing.assert_allclose(st["min"], rows.min(axis=0))
        np.testing.assert_allclose(st["max"], rows.max(axis=0))
        np.testing.assert_allclose(st["mean"], rows.mean(axis=0), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(st["std"], rows.std(axis=0), rtol=1e-6, atol=1e-9)
        q = np.quantile(rows, QUANTILES, axis=0)
        np.testing.assert_allclose([st[k] for k in QUANTILE_KEYS], q, rtol=1e-12, atol=1e-12)
        check_episode_stats(name, ft, episodes, cols[name])
    return info, stats, episodes, cols


def check_episode_stats(name: str, ft: dict, episodes: list[dict], values: np.ndarray) -> None:
    """LeRobot's per-episode ``stats/<feature>/<stat>`` columns: the episode's own stats, in its shapes."""
    width = stat_shape(ft)[0]
    for row in episodes:
        s, t = row["dataset_from_index"], row["dataset_to_index"]
        rows = values[s:t].reshape(-1, width).astype(np.float64)
        assert row[f"stats/{name}/count"] == [t - s]
        for key in STAT_KEYS:
            assert len(row[f"stats/{name}/{key}"]) == (1 if key == "count" else width), (name, key)
        np.testing.assert_allclose(row[f"stats/{name}/mean"], rows.mean(axis=0), rtol=1e-9, atol=1e-9)
        q = np.quantile(rows, QUANTILES, axis=0)
        np.testing.assert_allclose([row[f"stats/{name}/{k}"] for k in QUANTILE_KEYS], q, rtol=1e-12, atol=1e-12)


def described(name: str, **extra) -> dict:
    """The shipped description of a DemoGen sample, with ``extra`` keys added."""
    return {**yaml.safe_load((SPECS / f"{name}.yaml").read_text()), **extra}


@pytest.mark.parametrize("name", ["mug", "flower", "egg"])
def test_samples_export_as_lerobot_reads_them(name: str, tmp_path: Path) -> None:
    src = open_dataset(SAMPLES / f"{name}.zarr", described(name, task=f"the {name} task"))
    summary = export_lerobot(src, tmp_path / name, progress=False)
    info, _, episodes, _ = check_lerobot_layout(tmp_path / name)
    assert summary["task"] == f"the {name} task" and {tuple(e["tasks"]) for e in episodes} == {(f"the {name} task",)}
    assert json.loads(episodes[0][EPISODE_ATTRIBUTE]) == src.attrs.to_dict()
    assert "observation.point_label" not in info["features"]  # the samples have no labels
    # without a task anywhere, the folder's name
    assert default_task(open_dataset(SAMPLES / f"{name}.zarr", SPECS / f"{name}.yaml")) == name


@pytest.fixture(scope="module")
def placed(tmp_path_factory) -> Path:
    """The mug with its own parse as point labels (mug 2, plate 3) and a task, augmented to 1 dock x 1
    placement per episode: point labels and ``meta/object_transform`` in the output."""
    root = tmp_path_factory.mktemp("placed")
    src = open_dataset(MUG, MUG_SPEC)
    objects = (ObjectSpec("mug", label=2), ObjectSpec("plate", label=3))
    attrs = dataclasses.replace(src.attrs, objects=objects, extensions={"task": "hang the mug on the rack"})
    with DatasetWriter(root / "mug_labelled.zarr", attrs) as w:
        for i in range(src.num_episodes):
            ep = src.episode(i)
            w.add_episode(**ep.written(point_label=parse_episode(ep, src.attrs, ParseConfig()).masks.labels))
    cfg = AugmentConfig(sample=SampleSpec(count=1), placements=PlacementSpec(count=1, xy_m=0.02, yaw_deg=10))
    report = augment(open_dataset(root / "mug_labelled.zarr"), root / "mug_placed.zarr", cfg, progress=False).to_json()
    assert "warnings" not in report  # the listed task is no extension
    return root / "mug_placed.zarr"


def test_placements_export_with_labels_and_task(placed: Path, tmp_path: Path) -> None:
    out = tmp_path / "lerobot"
    res = run(
        "export", str(placed), "--format", "lerobot", "--out", str(out), "--repo-id", "local/mug", "--no-progress"
    )
    assert res.returncode == 0, res.stderr
    src = open_dataset(placed)
    info, stats, episodes, cols = check_lerobot_layout(out)
    assert info["features"]["observation.point_label"]["shape"] == [src.num_points]
    assert np.shape(stats["observation.point_label"]["q50"]) == (src.num_points,)  # per point slot, as LeRobot
    assert np.shape(stats["observation.point_cloud"]["q99"]) == (6,)  # per channel
    assert all(e["tasks"] == ["hang the mug on the rack"] for e in episodes)
    np.testing.assert_array_equal(cols["observation.point_label"], np.concatenate([e.point_label for e in src]))
    K = len(src.attrs.objects)
    for e, row in enumerate(episodes):
        np.testing.assert_array_equal(
            np.reshape(row["dockanywhere/object_transform"], (K, 4, 4)), src.object_transforms[e]
        )
        assert json.loads(row[EPISODE_ATTRIBUTE]) == src.attrs.to_dict()


def test_default_task_falls_back_to_the_sim_record_note(placed: Path, tmp_path: Path) -> None:
    from dockanywhere.core.dataset import copy_dataset

    src = open_dataset(placed)
    path = tmp_path / "pick_aug.zarr"
    copy_dataset(src, path)
    g = zarr.open_group(str(path), mode="r+")
    g.attrs["dockanywhere"] = {k: v for k, v in g.attrs["dockanywhere"].items() if k != "task"}
    assert default_task(open_dataset(path)) == "pick_aug"
    g.attrs[SIM_ATTR] = {"task": "PickCube-v1"}
    assert default_task(open_dataset(path)) == "PickCube-v1"


def test_large_data_quantiles_from_histograms(placed: Path) -> None:
    """Past the exact budget the dataset quantiles come from a second, histogram pass: exact for the
    integer labels, within one bin width for the point cloud."""
    src = open_dataset(placed)
    exact, binned = DatasetStats(), DatasetStats(exact_values=0, bins=1024)
    for ep in src:
        for key, values in (("pc", ep.point_cloud), ("label", ep.point_label)):
            binned.add(key, values, exact.add(key, values))
    assert binned.pending() == ["pc", "label"] and exact.pending() == []
    for ep in src:
        binned.add_histogram("pc", ep.point_cloud)
        binned.add_histogram("label", ep.point_label)
    want, got = exact.to_dict(), binned.to_dict()
    for k in ("label", "pc"):
        for s in ("min", "max", "mean", "std", "count"):
            np.testing.assert_allclose(got[k][s], want[k][s], rtol=1e-12)
    for q in QUANTILE_KEYS:
        np.testing.assert_array_equal(got["label"][q], want["label"][q])
        width = (want["pc"]["max"] - want["pc"]["min"]) / 1024
        assert np.all(np.abs(got["pc"][q] - want["pc"][q]) <= width), q
