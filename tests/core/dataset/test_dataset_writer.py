"""DatasetWriter: atomic publish, bounded buffering, consistency checks, optional keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from dataset_paths import source, spec
from dockanywhere.core.dataset import (
    DatasetError,
    DatasetWriter,
    copy_dataset,
    description_from_flags,
    open_dataset,
)

ATTRS = description_from_flags("euler_xyz").attrs  # absolute, pos 0:3 rot 3:6 gripper 6:7


def _episode(T: int, N: int = 8, C: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pc = rng.uniform(-1, 1, (T, N, C)).astype(np.float32)
    st = rng.uniform(-1, 1, (T, 7)).astype(np.float32)
    return pc, st, st + np.float32(0.01)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_exception_mid_way_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with pytest.raises(RuntimeError, match="boom"), DatasetWriter(out, ATTRS) as w:
        for i in range(3):
            w.add_episode(*_episode(150, seed=i), base_pose=np.zeros(3))
        raise RuntimeError("boom")
    assert _leftovers(tmp_path) == []


def test_error_from_add_episode_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    with (
        pytest.raises(DatasetError, match=r"data/point_cloud: row shape \(9, 3\) differs"),
        DatasetWriter(out, ATTRS) as w,
    ):
        w.add_episode(*_episode(120), base_pose=np.zeros(3))
        w.add_episode(*_episode(10, N=9), base_pose=np.zeros(3))
    assert _leftovers(tmp_path) == []


def test_existing_dataset_kept_on_failure(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    copy_dataset(open_dataset(source("egg"), spec("egg")), out)
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    with pytest.raises(RuntimeError), DatasetWriter(out, ATTRS, overwrite=True) as w:
        w.add_episode(*_episode(5), base_pose=np.zeros(3))
        raise RuntimeError("stop")
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
    assert _leftovers(tmp_path) == ["out.zarr"]


def test_zero_episodes(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no episodes to write"), DatasetWriter(tmp_path / "o.zarr", ATTRS):
        pass
    assert _leftovers(tmp_path) == []


def test_exists_without_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    out.mkdir()
    (out / ".zgroup").write_text('{"zarr_format": 2}')
    with pytest.raises(DatasetError, match="path: .* already exists"):
        DatasetWriter(out, ATTRS)
    assert _leftovers(tmp_path) == ["o.zarr"]
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("important")
    with pytest.raises(DatasetError, match="refusing to overwrite"):
        DatasetWriter(other, ATTRS, overwrite=True)
    assert (other / "keep.txt").exists()


def test_overwrite_replaces(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    copy_dataset(open_dataset(source("egg"), spec("egg")), out)
    with DatasetWriter(out, ATTRS, overwrite=True) as w:
        w.add_episode(*_episode(7), base_pose=[1.0, 2.0, 0.5])
    ds = open_dataset(out)
    assert ds.num_episodes == 1 and ds.num_points == 8 and ds.channels == 3
    np.testing.assert_array_equal(ds.base_poses, [[1.0, 2.0, 0.5]])
    assert _leftovers(tmp_path) == ["o.zarr"]


def test_delta_attrs_rejected(tmp_path: Path) -> None:
    delta = description_from_flags("euler_xyz", action_mode="delta").attrs
    with pytest.raises(DatasetError, match="action.mode: outputs carry absolute actions"):
        DatasetWriter(tmp_path / "o.zarr", delta)


def test_buffer_bounded_and_chunks_appended_whole(tmp_path: Path) -> None:
    lengths = [37, 150, 5, 99, 1, 230, 64, 100, 3]
    out = tmp_path / "o.zarr"
    with DatasetWriter(out, ATTRS, chunk_frames=100) as w:
        for i, T in enumerate(lengths):
            w.add_episode(*_episode(T, seed=i), base_pose=np.zeros(3))
            assert w.buffered_frames < 100
            written = w._arrays["data/point_cloud"].shape[0]
            assert written % 100 == 0 and written + w.buffered_frames == sum(lengths[: i + 1])
        assert w.peak_buffered_frames <= 100 + max(lengths)
    ds = open_dataset(out)
    assert ds.episode_ends.tolist() == np.cumsum(lengths).tolist()
    for i, T in enumerate(lengths):
        pc, st, ac = _episode(T, seed=i)
        ep = ds.episode(i)
        np.testing.assert_array_equal(ep.point_cloud, pc)
        np.testing.assert_array_equal(ep.state, st)
        np.testing.assert_array_equal(ep.action, ac)
    assert zarr.open_group(str(out), mode="r")["data/state"].chunks == (100, 7)


def test_optional_keys_round_trip(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    with DatasetWriter(out, ATTRS) as w:
        for i, T in enumerate([30, 80]):
            pc, st, ac = _episode(T, C=6, seed=i)
            w.add_episode(
                pc,
                st,
                ac,
                base_pose=[0.1 * i, 0.0, 0.3],
                source_episode=i,
                env_seed=100 + i,
                point_label=np.full(pc.shape[:2], i + 1, dtype=np.int64),
                joint_pos=np.zeros((T, 7)),
            )
    g = zarr.open_group(str(out), mode="r")
    assert g["meta/source_episode"].dtype == np.int64 and g["meta/source_episode"][:].tolist() == [0, 1]
    assert g["meta/env_seed"][:].tolist() == [100, 101]
    assert g["data/point_label"].dtype == np.uint8 and g["data/joint_pos"].dtype == np.float32
    ds = open_dataset(out)
    assert ds.has_point_label and ds.has_joint_pos
    ep = ds.episode(1)
    assert ep.env_seed == 101 and ep.source_episode == 1 and ep.joint_pos.shape == (80, 7)
    assert (ep.point_label == 2).all()
    copy_dataset(ds, tmp_path / "copy.zarr")
    again = open_dataset(tmp_path / "copy.zarr")
    assert again.env_seeds.tolist() == [100, 101] and again.source_episodes.tolist() == [0, 1]


def test_env_seed_only_when_given_for_all(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    with DatasetWriter(out, ATTRS) as w:
        w.add_episode(*_episode(4), base_pose=np.zeros(3), env_seed=3)
        w.add_episode(*_episode(4), base_pose=np.zeros(3), source_episode=0)
    g = zarr.open_group(str(out), mode="r")
    assert "env_seed" not in g["meta"]
    assert g["meta/source_episode"][:].tolist() == [-1, 0]


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"state": np.zeros((5, 6))}, "data/state: gripper columns [6, 7] exceed the row width 6"),
        ({"action": np.zeros((4, 7))}, "data/action: 4 frames, point cloud has 5"),
        ({"point_cloud": np.zeros((5, 8, 4))}, "data/point_cloud: last dimension 4"),
        ({"state": np.full((5, 7), np.nan)}, "data/state: not finite at frame 0"),
        ({"base_pose": [0.0, 1.0]}, "meta/base_pose: need finite (x, y, yaw)"),
        ({"point_label": np.zeros((5, 7), dtype=np.uint8)}, "data/point_label: need integer (5, 8)"),
    ],
)
def test_add_episode_validation(tmp_path: Path, kwargs: dict, needle: str) -> None:
    pc, st, ac = _episode(5)
    args = {"point_cloud": pc, "state": st, "action": ac, "base_pose": np.zeros(3), **kwargs}
    w = DatasetWriter(tmp_path / "o.zarr", ATTRS)
    with pytest.raises(DatasetError) as ei:
        w.add_episode(**args)
    assert needle in str(ei.value)
    w.abort()
    assert _leftovers(tmp_path) == []


def test_optional_key_consistency(tmp_path: Path) -> None:
    pc, st, ac = _episode(5)
    with (
        pytest.raises(DatasetError, match="data/joint_pos: given for some episodes"),
        DatasetWriter(tmp_path / "o.zarr", ATTRS) as w,
    ):
        w.add_episode(pc, st, ac, base_pose=np.zeros(3), joint_pos=np.zeros((5, 7)))
        w.add_episode(pc, st, ac, base_pose=np.zeros(3))
    assert _leftovers(tmp_path) == []


def test_the_same_episodes_give_the_same_bytes(tmp_path: Path) -> None:
    # a last chunk that is mostly padding is where threaded Blosc used to vary from run to run
    rng = np.random.default_rng(0)
    pc = np.round(rng.uniform(-1, 1, (130, 1024, 6)), 2).astype(np.float32)
    st = rng.uniform(-1, 1, (130, 7)).astype(np.float32)
    files = []
    for run in range(4):
        out = tmp_path / f"out{run}.zarr"
        with DatasetWriter(out, ATTRS) as w:
            w.add_episode(pc, st, st, base_pose=np.zeros(3))
        files.append({p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()})
    assert all(f == files[0] for f in files[1:])
