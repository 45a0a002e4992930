"""Real DemoGen files: import with their YAML description, write, read back, check."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr
from dataset_paths import CHECKER, NAMES, source, spec
from dockanywhere.core.dataset import (
    ATTR_NAME,
    DatasetAttrs,
    copy_dataset,
    load_description,
    open_dataset,
)


@pytest.mark.parametrize("name", NAMES)
def test_round_trip(name: str, tmp_path: Path) -> None:
    src = open_dataset(source(name), spec(name))
    assert src.attrs.action.mode == "absolute"
    assert src.description is not None and src.description.attrs.action.mode == "delta"
    out = tmp_path / f"{name}_out.zarr"
    assert copy_dataset(src, out) == src.num_episodes
    back = open_dataset(out)
    assert back.description is None  # read from the attribute
    assert back.attrs == src.attrs
    np.testing.assert_array_equal(back.episode_ends, src.episode_ends)
    raw = zarr.open_group(str(source(name)), mode="r")
    np.testing.assert_array_equal(back._arrays["data/point_cloud"][:], raw["data/point_cloud"][:])
    np.testing.assert_array_equal(back._arrays["data/state"][:], raw["data/state"][:])
    for a, b in zip(src, back, strict=True):
        np.testing.assert_array_equal(a.point_cloud, b.point_cloud)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.action, b.action)
        # DemoGen deltas are state differences: absolute targets equal the states
        np.testing.assert_allclose(b.action, b.state, atol=1e-6, rtol=0)
        np.testing.assert_allclose(b.action_poses(), b.ee_poses(), atol=1e-6)
        np.testing.assert_array_equal(b.base_pose, np.zeros(3))
        assert b.point_cloud.dtype == np.float32 and b.point_cloud.shape[1:] == (1024, 6)


@pytest.mark.parametrize("name", NAMES)
def test_output_is_plain_zarr2(name: str, tmp_path: Path) -> None:
    out = tmp_path / "out.zarr"
    copy_dataset(open_dataset(source(name), spec(name)), out)
    assert (out / ".zgroup").is_file()
    assert json.loads((out / ".zgroup").read_text())["zarr_format"] == 2
    g = zarr.open_group(str(out), mode="r")
    for key in ("data/point_cloud", "data/state", "data/action"):
        arr = g[key]
        meta = json.loads((out / key / ".zarray").read_text())
        assert meta["zarr_format"] == 2
        assert arr.chunks[0] == 100 and arr.chunks[1:] == arr.shape[1:]
        assert meta["compressor"] == {"id": "blosc", "cname": "zstd", "clevel": 1, "shuffle": 1, "blocksize": 0}
        assert arr.dtype == np.float32
    assert g["meta/episode_ends"].dtype == np.int64
    assert g["meta/base_pose"].dtype == np.float64 and g["meta/base_pose"].shape == (3, 3)
    attr = g.attrs[ATTR_NAME]
    assert DatasetAttrs.from_dict(attr).action.mode == "absolute"
    assert attr["state"] == {"pos": [0, 3], "rot": [3, 6], "gripper": [6, 7]}
    assert attr["gripper"] == {"open": -1.0, "closed": 1.0}
    assert json.loads(json.dumps(attr)) == attr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.zarr"]  # no temp dirs left
    if CHECKER.exists():  # the independent checker of the contract, where it is beside the project
        r = subprocess.run([sys.executable, str(CHECKER), str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.strip().splitlines()[-1].endswith("failed=0")


def test_description_dict_equals_yaml(tmp_path: Path) -> None:
    d = load_description(spec("mug"))
    assert load_description(d.to_dict()) == d
    ds = open_dataset(source("mug"), d.to_dict())
    assert ds.attrs.robot.ee_rotation == (0.0, 1.0, 0.0, 0.0)
    # the output attribute agrees with an equivalent absolute description
    out = tmp_path / "o.zarr"
    copy_dataset(ds, out)
    same = {**ds.attrs.to_dict(), "frame": "world"}
    assert open_dataset(out, same).attrs == ds.attrs


def test_episode_reads_only_its_slice() -> None:
    ds = open_dataset(source("flower"), spec("flower"))
    assert ds.num_points == 1024 and ds.channels == 6 and not ds.has_joint_pos and not ds.has_point_label
    ep = ds.episode(1)
    s, e = ds.frames(1)
    assert ep.num_frames == e - s == 103
    raw = zarr.open_group(str(source("flower")), mode="r")
    np.testing.assert_array_equal(ep.point_cloud, raw["data/point_cloud"][s:e])
    np.testing.assert_array_equal(ep.gripper_state(), raw["data/state"][s:e, 6])
    np.testing.assert_array_equal(ep.gripper_action(), raw["data/action"][s:e, 6])
    closed = ds.attrs.gripper_closed_mask(ep.gripper_action())
    assert 30 <= int(np.argmax(closed)) <= 36
    assert ep.point_label is None and ep.joint_pos is None and ep.env_seed is None


def test_copy_with_changes_replaces_only_the_named_fields(tmp_path: Path) -> None:
    src = open_dataset(source("mug"), spec("mug"))
    out = tmp_path / "seeded.zarr"
    assert copy_dataset(src, out, change=lambda ep: {"env_seed": 100 + ep.index}) == src.num_episodes
    back = open_dataset(out)
    assert [ep.env_seed for ep in back] == [100 + i for i in range(src.num_episodes)]
    for a, b in zip(src, back, strict=True):
        np.testing.assert_array_equal(a.point_cloud, b.point_cloud)
        np.testing.assert_array_equal(a.action, b.action)
    with pytest.raises(TypeError, match="actions"):
        src.episode(0).written(actions=None)
