"""robomimic / MimicGen HDF5 -> contract zarr, on files written here in robomimic's layout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.formats.robomimic import depth_points
from scipy.spatial.transform import Rotation

T, P = 12, 600


def _demo_arrays(rng: np.random.Generator, T: int) -> dict:
    """An end-effector moving along x while turning about z, closing the gripper half way."""
    pos = np.stack([np.linspace(-0.1, 0.1, T), np.full(T, 0.05), np.linspace(0.3, 0.2, T)], axis=1)
    quat_xyzw = Rotation.from_euler(
        "xyz", np.stack([np.full(T, np.pi), np.zeros(T), np.linspace(0, 0.5, T)], axis=1)
    ).as_quat()
    grip = np.where(np.arange(T) < T // 2, -1.0, 1.0)
    actions = np.concatenate([rng.normal(0, 0.1, (T, 6)), grip[:, None]], axis=1)  # OSC deltas + gripper
    fingers = np.stack([np.where(grip < 0, 0.04, 0.01), -np.where(grip < 0, 0.04, 0.01)], axis=1)
    cloud = np.concatenate(
        [rng.uniform([-0.3, -0.3, 0.01], [0.3, 0.3, 0.3], (T, P, 3)), rng.integers(0, 256, (T, P, 3))], axis=2
    )
    return {
        "actions": actions,
        "robot0_eef_pos": pos,
        "robot0_eef_quat": quat_xyzw,
        "robot0_gripper_qpos": fingers,
        "robot0_joint_pos": rng.normal(0, 0.5, (T, 7)),
        "point_cloud": cloud,
    }


def write_robomimic(path: Path, demos: list[dict], *, drop: str | None = None, env_name: str = "Lift") -> Path:
    """robomimic's layout: data/demo_i/{actions, states, rewards, dones, obs/*}, data.attrs env_args."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {"robots": ["Panda"]}})
        data.attrs["total"] = sum(len(d["actions"]) for d in demos)
        for i, d in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = len(d["actions"])
            g.create_dataset("actions", data=d["actions"])
            g.create_dataset("states", data=np.zeros((len(d["actions"]), 32)))
            g.create_dataset("rewards", data=np.zeros(len(d["actions"])))
            g.create_dataset("dones", data=np.zeros(len(d["actions"]), dtype=np.int64))
            obs = g.create_group("obs")
            for k, v in d.items():
                if k != "actions" and k != drop:
                    obs.create_dataset(k, data=v)
    return path


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dockanywhere.core.cli", *args], capture_output=True, text=True)


@pytest.fixture
def demos() -> list[dict]:
    rng = np.random.default_rng(0)
    return [_demo_arrays(rng, T), _demo_arrays(rng, T + 3)]


def test_point_cloud_demos_import(tmp_path: Path, demos) -> None:
    src = write_robomimic(tmp_path / "lift.hdf5", demos)
    out = tmp_path / "lift.zarr"
    res = run(
        "import",
        str(src),
        "--format",
        "robomimic",
        "--out",
        str(out),
        "--num-points",
        "256",
        "--rotation",
        "quat_xyzw",
        "--dock=-0.56,0,0",
        "--no-progress",
    )
    assert res.returncode == 0, res.stderr
    ds = open_dataset(out)
    assert ds.num_episodes == 2 and ds.num_points == 256 and ds.channels == 6
    assert ds.attrs.task == "Lift" and ds.attrs.extension_warning() is None  # the contract lists it
    np.testing.assert_allclose(ds.base_poses, [[-0.56, 0, 0]] * 2)
    for i, d in enumerate(demos):
        ep = ds.episode(i)
        np.testing.assert_allclose(ep.state[:, :3], d["robot0_eef_pos"], atol=1e-6)
        R = ds.attrs.state.poses(ep.state, "quat_xyzw")[:, :3, :3]
        np.testing.assert_allclose(R, Rotation.from_quat(d["robot0_eef_quat"]).as_matrix(), atol=1e-6)
        # deltas become the pose reached next; the last frame holds its pose
        np.testing.assert_allclose(ep.action[:-1, :3], d["robot0_eef_pos"][1:], atol=1e-6)
        np.testing.assert_allclose(ep.action[-1, :3], d["robot0_eef_pos"][-1], atol=1e-6)
        np.testing.assert_array_equal(ep.action[:, -1], d["actions"][:, -1])
        np.testing.assert_allclose(
            ep.state[:, -1], d["robot0_gripper_qpos"][:, 0] - d["robot0_gripper_qpos"][:, 1], atol=1e-6
        )
        np.testing.assert_allclose(ep.joint_pos, d["robot0_joint_pos"], atol=1e-6)
        # every sampled point is one of the frame's points (xyz and its colour)
        for t in (0, len(ep.point_cloud) - 1):
            src_rows = {tuple(np.round(r, 4)) for r in d["point_cloud"][t].astype(np.float32)}
            assert all(tuple(np.round(r, 4)) in src_rows for r in ep.point_cloud[t])


def test_depth_with_camera_parameters(tmp_path: Path, demos) -> None:
    """A camera 1 m above the table looking down sees the plane z = 0.05 m at depth 0.95 m."""
    H = W = 32
    K = np.array([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]])
    world_T_cam = np.eye(4)
    world_T_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # OpenCV z forward = world -z
    world_T_cam[:3, 3] = [0.0, 0.0, 1.0]
    d = {k: v for k, v in demos[0].items() if k != "point_cloud"}
    d["agentview_depth"] = np.full((T, H, W, 1), 0.95, dtype=np.float32)
    d["agentview_intrinsic"] = K
    d["agentview_extrinsic"] = world_T_cam
    src = write_robomimic(tmp_path / "depth.hdf5", [d])
    out = tmp_path / "depth.zarr"
    res = run("import", str(src), "--format", "robomimic", "--out", str(out), "--num-points", "128", "--no-progress")
    assert res.returncode == 0, res.stderr
    pts = open_dataset(out).episode(0).point_cloud
    assert pts.shape == (T, 128, 3)
    np.testing.assert_allclose(pts[..., 2], 0.05, atol=1e-5)
    xyz, valid = depth_points(
        d["agentview_depth"][..., 0], np.broadcast_to(K, (T, 3, 3)), np.broadcast_to(world_T_cam, (T, 4, 4))
    )
    # the corner pixel (0, 0) looks at x = -W/2 / f * 0.95, y = +H/2 / f * 0.95 (image y down = world -y)
    np.testing.assert_allclose(xyz[0, 0], [-16 / 40 * 0.95, 16 / 40 * 0.95, 0.05], atol=1e-6)  # float32 depth
    assert valid.all()


def assert_refused(res: subprocess.CompletedProcess, out: Path, *needles: str) -> None:
    assert res.returncode == 2, res.stderr
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("dockanywhere: error:") and "Traceback" not in line, line
    for n in needles:
        assert n in line, line
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]  # no partial left


def test_depth_without_camera_is_refused(tmp_path: Path, demos) -> None:
    d = {k: v for k, v in demos[0].items() if k != "point_cloud"}
    d["agentview_depth"] = np.full((T, 8, 8, 1), 0.9, dtype=np.float32)
    d["agentview_intrinsic"] = np.eye(3)
    src = write_robomimic(tmp_path / "nocam.hdf5", [d])
    out = tmp_path / "out.zarr"
    assert_refused(
        run("import", str(src), "--format", "robomimic", "--out", str(out), "--no-progress"),
        out,
        "agentview_extrinsic missing",
    )


def test_images_only_are_refused(tmp_path: Path, demos) -> None:
    src = write_robomimic(tmp_path / "rgb.hdf5", demos, drop="point_cloud")
    out = tmp_path / "out.zarr"
    assert_refused(
        run("import", str(src), "--format", "robomimic", "--out", str(out), "--no-progress"),
        out,
        "no point cloud or depth observation",
    )


def test_broken_files(tmp_path: Path, demos) -> None:
    good = write_robomimic(tmp_path / "good.hdf5", demos)
    out = tmp_path / "out.zarr"
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    assert_refused(
        run("import", str(truncated), "--format", "robomimic", "--out", str(out), "--no-progress"),
        out,
        "truncated.hdf5",
        "not a readable HDF5 file",
    )
    missing = write_robomimic(tmp_path / "missing.hdf5", demos, drop="robot0_eef_quat")
    assert_refused(
        run("import", str(missing), "--format", "robomimic", "--out", str(out), "--no-progress"),
        out,
        "data/demo_0/obs/robot0_eef_quat: missing",
    )
    bad = [dict(demos[0]), demos[1]]
    bad[1] = dict(demos[1], robot0_eef_pos=demos[1]["robot0_eef_pos"][:, :2])
    shaped = write_robomimic(tmp_path / "shape.hdf5", bad)
    # the first demo converts; the second's wrong shape still leaves nothing under the output name
    assert_refused(
        run("import", str(shaped), "--format", "robomimic", "--out", str(out), "--no-progress"),
        out,
        "data/demo_1/obs/robot0_eef_pos: shape (15, 2), need (15, 3)",
    )
    none = tmp_path / "none.hdf5"
    assert_refused(
        run("import", str(none), "--format", "robomimic", "--out", str(out), "--no-progress"), out, "no such file"
    )
