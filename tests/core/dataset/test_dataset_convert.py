"""Delta-action semantics and the base-frame lift, on small synthetic arrays and on real data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr
from dataset_paths import source, spec
from dockanywhere.core.dataset import (
    ActionLayout,
    ColumnLayout,
    DatasetAttrs,
    DatasetError,
    delta_to_absolute,
    description_from_flags,
    open_dataset,
)
from dockanywhere.core.frames import se2_matrix, transform_points
from scipy.spatial.transform import Rotation

RNG = np.random.default_rng(7)


def _attrs(rotation: str = "euler_xyz") -> DatasetAttrs:
    k = 4 if rotation.startswith("quat") else 3
    cols = {"pos": (0, 3), "rot": (3, 3 + k), "gripper": (3 + k, 4 + k)}
    return DatasetAttrs(rotation=rotation, state=ColumnLayout(**cols), action=ActionLayout(**cols, mode="delta"))


def _synthetic(T: int = 5) -> tuple[np.ndarray, np.ndarray]:
    state = np.zeros((T, 7))
    state[:, :3] = RNG.uniform(-0.5, 0.5, (T, 3))
    state[:, 3:6] = RNG.uniform(-0.8, 0.8, (T, 3))
    state[:, 6] = RNG.choice([-1.0, 1.0], T)
    action = np.zeros((T, 7))
    action[:, :3] = RNG.uniform(-0.02, 0.02, (T, 3))
    action[:, 3:6] = RNG.uniform(-0.1, 0.1, (T, 3))
    action[:, 6] = RNG.choice([-1.0, 1.0], T)
    return state, action


def _R(e: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("xyz", e).as_matrix()


def _check_rot(got_codes: np.ndarray, want_R: np.ndarray) -> None:
    np.testing.assert_allclose(_R(got_codes), want_R, atol=1e-12)


def test_previous_state_additive() -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "previous_state", "additive")
    np.testing.assert_allclose(out[0, :6], s[0, :6])
    np.testing.assert_allclose(out[1:, :6], s[:-1, :6] + a[1:, :6])
    np.testing.assert_array_equal(out[:, 6], a[:, 6])  # gripper copied


def test_previous_state_reproduces_states_when_deltas_are_differences() -> None:
    s, a = _synthetic()
    a[1:, :6] = s[1:, :6] - s[:-1, :6]
    for rot_delta in ("additive",):
        out = delta_to_absolute(s, a, _attrs(), "previous_state", rot_delta)
        np.testing.assert_allclose(out[:, :6], s[:, :6], atol=1e-12)


def test_state_additive() -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "state", "additive")
    np.testing.assert_allclose(out[:, :6], s[:, :6] + a[:, :6])


def test_previous_target_additive() -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "previous_target", "additive")
    np.testing.assert_allclose(out[:, :6], s[0, :6] + np.cumsum(a[:, :6], axis=0))


@pytest.mark.parametrize("rot_delta", ["world", "local"])
def test_state_world_local(rot_delta: str) -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "state", rot_delta)
    np.testing.assert_allclose(out[:, :3], s[:, :3] + a[:, :3])
    want = _R(a[:, 3:6]) @ _R(s[:, 3:6]) if rot_delta == "world" else _R(s[:, 3:6]) @ _R(a[:, 3:6])
    _check_rot(out[:, 3:6], want)


@pytest.mark.parametrize("rot_delta", ["world", "local"])
def test_previous_state_world_local(rot_delta: str) -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "previous_state", rot_delta)
    np.testing.assert_allclose(out[0, :6], s[0, :6])
    Rs, dR = _R(s[:-1, 3:6]), _R(a[1:, 3:6])
    _check_rot(out[1:, 3:6], dR @ Rs if rot_delta == "world" else Rs @ dR)
    np.testing.assert_allclose(out[1:, :3], s[:-1, :3] + a[1:, :3])


@pytest.mark.parametrize("rot_delta", ["world", "local"])
def test_previous_target_world_local(rot_delta: str) -> None:
    s, a = _synthetic()
    out = delta_to_absolute(s, a, _attrs(), "previous_target", rot_delta)
    R, p = _R(s[0, 3:6]), s[0, :3].copy()
    for t in range(len(s)):
        dR = _R(a[t, 3:6])
        R = dR @ R if rot_delta == "world" else R @ dR
        p = p + a[t, :3]
        _check_rot(out[t, 3:6], R)
        np.testing.assert_allclose(out[t, :3], p)


def test_quaternion_world_delta() -> None:
    T = 4
    qs = Rotation.random(T, random_state=1)
    dq = Rotation.from_rotvec(RNG.uniform(-0.1, 0.1, (T, 3)))
    s = np.zeros((T, 8))
    s[:, 3:7] = qs.as_quat(scalar_first=True)
    a = np.zeros((T, 8))
    a[:, 3:7] = dq.as_quat(scalar_first=True)
    a[:, 7] = [1, -1, 1, -1]
    out = delta_to_absolute(s, a, _attrs("quat_wxyz"), "state", "world")
    got = Rotation.from_quat(out[:, 3:7], scalar_first=True)
    np.testing.assert_allclose(got.as_matrix(), (dq * qs).as_matrix(), atol=1e-12)
    assert np.all(np.sum(out[:, 3:7] * s[:, 3:7], axis=1) > 0)  # sign follows the reference
    np.testing.assert_array_equal(out[:, 7], a[:, 7])


def test_unknown_delta_options() -> None:
    s, a = _synthetic()
    with pytest.raises(DatasetError, match="delta_from: unknown 'next'"):
        delta_to_absolute(s, a, _attrs(), "next", "additive")
    with pytest.raises(DatasetError, match="action.rot_delta: unknown 'body'"):
        description_from_flags("euler_xyz", action_mode="delta", rot_delta="body")


def _write_source(path: Path, pc: np.ndarray, state: np.ndarray, action: np.ndarray, ends, base) -> None:
    g = zarr.open_group(str(path), mode="w")
    g.create_dataset("data/point_cloud", data=pc.astype(np.float32), chunks=(100, *pc.shape[1:]))
    g.create_dataset("data/state", data=state.astype(np.float32), chunks=(100, state.shape[1]))
    g.create_dataset("data/action", data=action.astype(np.float32), chunks=(100, action.shape[1]))
    g.create_dataset("meta/episode_ends", data=np.asarray(ends, dtype=np.int64))
    g.create_dataset("meta/base_pose", data=np.asarray(base, dtype=np.float64))


def test_rotated_base_frame_lift(tmp_path: Path) -> None:
    """frame: base -> points, states and (delta) actions are lifted by se2_matrix(base_pose)."""
    T, N = 12, 20
    pc = np.concatenate([RNG.uniform(-1, 1, (T, N, 3)), RNG.uniform(0, 255, (T, N, 3))], axis=2)
    s, a = _synthetic(T)
    q = Rotation.from_euler("xyz", s[:, 3:6]).as_quat(scalar_first=True)
    state = np.concatenate([s[:, :3], q, s[:, 6:]], axis=1)
    action = np.concatenate([a[:, :3], Rotation.from_rotvec(a[:, 3:6]).as_quat(scalar_first=True), a[:, 6:]], 1)
    base = [[0.4, -0.3, 0.9], [-1.0, 2.0, -2.5]]
    _write_source(tmp_path / "src.zarr", pc, state, action, [5, T], base)
    desc = description_from_flags(
        "quat_wxyz", action_mode="delta", delta_from="previous_state", rot_delta="local", frame="base"
    )
    ds = open_dataset(tmp_path / "src.zarr", desc)
    raw_state = state.astype(np.float32).astype(np.float64)
    raw_action = action.astype(np.float32).astype(np.float64)
    for i, (s0, s1) in enumerate([(0, 5), (5, T)]):
        ep = ds.episode(i)
        W = se2_matrix(np.asarray(base[i]))
        want_pts = transform_points(W, pc[s0:s1, :, :3].astype(np.float32))
        np.testing.assert_allclose(ep.point_cloud[..., :3], want_pts, atol=1e-5)
        np.testing.assert_array_equal(ep.point_cloud[..., 3:], pc[s0:s1, :, 3:].astype(np.float32))
        base_poses = desc.attrs.state.poses(raw_state[s0:s1], "quat_wxyz")
        np.testing.assert_allclose(ep.ee_poses(), W @ base_poses, atol=1e-5)
        absolute = delta_to_absolute(raw_state[s0:s1], raw_action[s0:s1], desc.attrs, "previous_state", "local")
        want_act = W @ desc.attrs.action.poses(absolute, "quat_wxyz")
        np.testing.assert_allclose(ep.action_poses(), want_act, atol=1e-5)
        np.testing.assert_array_equal(ep.gripper_action(), action[s0:s1, 7].astype(np.float32))
        np.testing.assert_array_equal(ep.base_pose, base[i])
        # points held still relative to the gripper stay so after the lift
        rel_src = transform_points(np.linalg.inv(base_poses[0]), pc[s0, :, :3])
        rel_out = transform_points(np.linalg.inv(ep.ee_poses()[0]), ep.point_cloud[0, :, :3])
        np.testing.assert_allclose(rel_out, rel_src, atol=1e-5)


def test_demogen_in_base_frame(mug_copy: Path) -> None:
    """The real mug data read as base-frame data at a rotated dock."""
    g = zarr.open_group(str(mug_copy), mode="a")
    docks = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, np.pi / 2], [-2.0, 0.3, -2.0]])
    g.create_dataset("meta/base_pose", data=docks)
    d = yaml.safe_load(spec("mug").read_text())
    d["frame"] = "base"
    ds = open_dataset(mug_copy, d)
    plain = open_dataset(source("mug"), spec("mug"))
    for i in range(3):
        ep, ref = ds.episode(i), plain.episode(i)
        W = se2_matrix(docks[i])
        np.testing.assert_allclose(ep.point_cloud[..., :3], transform_points(W, ref.point_cloud[..., :3]), atol=1e-5)
        np.testing.assert_allclose(ep.ee_poses(), W @ ref.ee_poses(), atol=1e-5)
        np.testing.assert_allclose(ep.action_poses(), W @ ref.action_poses(), atol=1e-5)
        np.testing.assert_allclose(ep.action, ep.state, atol=1e-5)
        if i == 0:  # identity dock: numbers untouched
            np.testing.assert_array_equal(ep.state, ref.state)
