"""World <-> base conversions for pd_ee_pose (pure numpy; no simulator needed)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.sim.control import (
    gripper_from_sim,
    gripper_to_sim,
    pd_ee_pose_action,
    pd_ee_pose_target,
    world_to_base,
)
from scipy.spatial.transform import Rotation


def _random_poses(rng, n: int) -> np.ndarray:
    return frames.pose_matrix(rng.uniform(-0.5, 0.5, (n, 3)), Rotation.random(n, random_state=rng).as_matrix())


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, np.pi])
def test_world_to_base_exact_on_rotated_base(yaw):
    rng = np.random.default_rng(1)
    world_T_base = frames.se2_matrix(np.array([-0.55, 0.13, yaw]))
    targets = _random_poses(rng, 50)
    B = world_to_base(targets, world_T_base)
    np.testing.assert_allclose(world_T_base @ B, targets, atol=1e-12)
    # the base-frame position is the world offset rotated by -yaw, not merely the offset
    off = targets[:, :3, 3] - world_T_base[:3, 3]
    c, s = np.cos(yaw), np.sin(yaw)
    np.testing.assert_allclose(B[:, 0, 3], c * off[:, 0] + s * off[:, 1], atol=1e-12)
    np.testing.assert_allclose(B[:, 1, 3], -s * off[:, 0] + c * off[:, 1], atol=1e-12)
    rows = pd_ee_pose_action(targets, np.zeros(50), world_T_base)
    assert rows.shape == (50, 7) and rows.dtype == np.float32
    back = pd_ee_pose_target(rows, world_T_base)
    np.testing.assert_allclose(back[:, :3, 3], targets[:, :3, 3], atol=2e-7)
    assert frames.rotation_angles_between(back[:, :3, :3], targets[:, :3, :3]).max() < 1e-6


def test_intrinsic_xyz_euler_matches_rx_ry_rz_and_gimbal_lock():
    """ManiSkill builds the target with pytorch3d's euler_angles_to_matrix(.., "XYZ") = Rx @ Ry @ Rz."""
    rng = np.random.default_rng(2)
    T = _random_poses(rng, 5)
    # pitch of exactly +-90 deg (gimbal lock), as when a peg is stood upright
    T[3, :3, :3] = Rotation.from_euler("XYZ", [0.3, np.pi / 2, -0.4]).as_matrix()
    T[4, :3, :3] = Rotation.from_euler("XYZ", [0.0, -np.pi / 2, 1.1]).as_matrix()
    rows = pd_ee_pose_action(T, np.zeros(5), np.eye(4)).astype(np.float64)
    for row, want in zip(rows, T, strict=True):
        a, b, c = row[3:6]
        Rx = Rotation.from_rotvec([a, 0, 0]).as_matrix()
        Ry = Rotation.from_rotvec([0, b, 0]).as_matrix()
        Rz = Rotation.from_rotvec([0, 0, c]).as_matrix()
        np.testing.assert_allclose(Rx @ Ry @ Rz, want[:3, :3], atol=1e-6)


def test_gripper_mapping():
    np.testing.assert_array_equal(gripper_to_sim(np.array([-1.0, 1.0, 0.0, 3.0])), [1.0, -1.0, 0.0, -1.0])
    np.testing.assert_allclose(gripper_from_sim(gripper_to_sim(np.array([-1.0, 0.25, 1.0]))), [-1.0, 0.25, 1.0])
    # a dataset with open 0 / closed 1 maps the same way
    np.testing.assert_array_equal(gripper_to_sim(np.array([0.0, 1.0]), 0.0, 1.0), [1.0, -1.0])


def test_quaternion_rows_stay_continuous():
    R = Rotation.from_euler("z", np.linspace(0, 4 * np.pi, 200)[:, None]).as_matrix()
    q = frames.encode_rotations(R, "quat_wxyz")
    assert np.linalg.norm(np.diff(q, axis=0), axis=1).max() < 0.1
    np.testing.assert_allclose(frames.rotation_to_matrix(q, "quat_wxyz"), R, atol=1e-12)


def test_cli_registers_without_loading_the_simulator():
    code = (
        "import argparse, sys\n"
        "from dockanywhere.core.sim.cli import register\n"
        "p = argparse.ArgumentParser(prog='dockanywhere'); sub = p.add_subparsers(dest='command')\n"
        "register(sub)\n"
        "a = p.parse_args(['sim', 'eval', '--task', 'PickCube-v1', '--dock=-0.6,0.1,0.2', '--episodes', '3'])\n"
        "assert a.command == 'sim' and a.sim_command == 'eval' and a.dock == [(-0.6, 0.1, 0.2)]\n"
        "a = p.parse_args(['sim', 'record', '--task', 'StackCube-v1', '--out', 'x.zarr'])\n"
        "assert a.episodes == 10 and a.num_points == 1024\n"
        "assert not any(m.split('.')[0] in ('mani_skill', 'sapien', 'torch') for m in sys.modules), 'heavy import'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
