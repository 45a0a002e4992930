"""BackgroundWriter: same bytes as the synchronous writer, errors surface, nothing half-written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dockanywhere.core.dataset import (
    BackgroundWriter,
    DatasetError,
    DatasetWriter,
    description_from_flags,
    open_dataset,
)

ATTRS = description_from_flags("euler_xyz").attrs


def _episode(T: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pc = rng.uniform(-1, 1, (T, 16, 6)).astype(np.float32)
    st = rng.uniform(-1, 1, (T, 7)).astype(np.float32)
    return pc, st, st + np.float32(0.01)


def _write(writer, lengths) -> None:
    with writer as w:
        for i, T in enumerate(lengths):
            w.add_episode(*_episode(T, i), base_pose=np.array([0.1 * i, 0.0, 0.0]), source_episode=i)


def test_same_dataset_as_synchronous_writer(tmp_path: Path) -> None:
    lengths = [130, 70, 250, 1]
    _write(DatasetWriter(tmp_path / "sync.zarr", ATTRS), lengths)
    bg = BackgroundWriter(DatasetWriter(tmp_path / "bg.zarr", ATTRS), max_pending=1)
    _write(bg, lengths)
    assert len(bg.write_seconds) == len(lengths)
    a, b = open_dataset(tmp_path / "sync.zarr"), open_dataset(tmp_path / "bg.zarr")
    assert list(a.episode_ends) == list(b.episode_ends) == list(np.cumsum(lengths))
    for i in range(len(lengths)):
        ea, eb = a.episode(i), b.episode(i)
        np.testing.assert_array_equal(ea.point_cloud, eb.point_cloud)
        np.testing.assert_array_equal(ea.action, eb.action)
        np.testing.assert_array_equal(ea.base_pose, eb.base_pose)


def test_error_in_writer_thread_reaches_caller_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    pc, st, ac = _episode(20, 0)
    bad = ac.copy()
    bad[3, 0] = np.nan
    with pytest.raises(DatasetError, match="not finite at frame 3"), BackgroundWriter(DatasetWriter(out, ATTRS)) as w:
        w.add_episode(pc, st, ac, base_pose=np.zeros(3))
        w.add_episode(pc, st, bad, base_pose=np.zeros(3))
        for _ in range(5):  # the error shows up at a later call or at close, never silently
            w.add_episode(pc, st, ac, base_pose=np.zeros(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_caller_exception_aborts(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"), BackgroundWriter(DatasetWriter(tmp_path / "o.zarr", ATTRS)) as w:
        w.add_episode(*_episode(150, 0), base_pose=np.zeros(3))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
