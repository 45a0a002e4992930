"""Kinematics of the built-in Panda: FK conventions, dock/mount composition and IK."""

import numpy as np
import pinocchio as pin
import pytest
from dockanywhere.core import frames
from dockanywhere.core.robot import PANDA_HOME, RobotConfig, RobotModel

DOWN = (0.0, 1.0, 0.0, 0.0)  # the sample data's ee_rotation


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_config(RobotConfig(ee_rotation=DOWN))


@pytest.fixture(scope="module")
def plain():
    return RobotModel.from_config(RobotConfig())


def test_config_validation():
    with pytest.raises(ValueError):
        RobotConfig(mount=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        RobotConfig(ee_rotation=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        RobotConfig(name="ur5")
    with pytest.raises(ValueError):
        RobotConfig(gripper_opening=-0.01)
    assert RobotConfig(mount=[0, 0, 0.1, 0, 0, 0]).mount == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)


def test_model_is_cached_and_reduced(robot):
    assert RobotModel.from_config(RobotConfig(ee_rotation=DOWN)) is robot
    assert robot.dof == 7 and robot.lower.shape == robot.upper.shape == (7,)
    np.testing.assert_allclose(robot.neutral, PANDA_HOME)
    assert robot.link_names[0] == "panda_link0" and "panda_hand" in robot.link_names


def test_fk_matches_pinocchio(plain, robot):
    data = plain.pin_model.createData()
    pin.framesForwardKinematics(plain.pin_model, data, plain.neutral)
    tcp = data.oMf[plain.pin_model.getFrameId("panda_hand_tcp")].homogeneous
    np.testing.assert_allclose(plain.fk(plain.neutral), tcp, atol=1e-12)
    down = frames.pose_matrix(np.zeros(3), frames.rotation_to_matrix(np.array(DOWN), "quat_wxyz"))
    np.testing.assert_allclose(robot.fk(robot.neutral), tcp @ down, atol=1e-12)
    # rotation identity in the data = gripper pointing straight down at the home pose
    np.testing.assert_allclose(robot.fk(robot.neutral)[:3, :3], np.eye(3), atol=1e-3)


def test_fk_follows_dock_and_mount(robot):
    q = robot.neutral + 0.1
    T0 = robot.fk(q)
    dock = np.array([1.0, -2.0, np.pi / 2])
    T1 = robot.fk(q, dock)
    np.testing.assert_allclose(T1, frames.se2_matrix(dock) @ T0, atol=1e-12)
    # the EE's x axis turns by 90 degrees with the dock
    np.testing.assert_allclose(T1[:3, 0], frames.se2_matrix(dock)[:3, :3] @ T0[:3, 0], atol=1e-12)
    mount = (0.1, 0.0, 0.5, 0.0, 0.0, 0.3)
    mounted = RobotModel.from_config(RobotConfig(ee_rotation=DOWN, mount=mount))
    M = frames.pose_matrix(np.array(mount[:3]), frames.rotation_to_matrix(np.array(mount[3:]), "euler_xyz"))
    np.testing.assert_allclose(mounted.arm_base(dock), frames.se2_matrix(dock) @ M, atol=1e-12)
    np.testing.assert_allclose(mounted.fk(q, dock), frames.se2_matrix(dock) @ M @ T0, atol=1e-12)


def test_fk_and_link_poses_batch(robot):
    qs = np.stack([robot.neutral, robot.neutral + 0.2])
    T = robot.fk(qs, (0.5, 0.5, 1.0))
    assert T.shape == (2, 4, 4)
    np.testing.assert_allclose(T[1], robot.fk(qs[1], (0.5, 0.5, 1.0)))
    L = robot.link_poses(qs, (0.5, 0.5, 1.0))
    assert L.shape == (2, len(robot.link_names), 4, 4)
    np.testing.assert_allclose(L[0, 0], robot.arm_base((0.5, 0.5, 1.0)), atol=1e-12)
    hand = robot.link_names.index("panda_hand")
    # tcp is 0.1034 m along the hand's z axis
    tcp = L[:, hand] @ frames.pose_matrix(np.array([0, 0, 0.1034]), np.eye(3))
    np.testing.assert_allclose(tcp[:, :3, 3], T[:, :3, 3], atol=1e-6)


@pytest.mark.parametrize("dock", [(0.0, 0.0, 0.0), (1.5, -0.7, 2.5), (-0.3, 0.4, -1.2)])
def test_ik_round_trip(robot, dock):
    rng = np.random.default_rng(7)
    margin = 0.15 * (robot.upper - robot.lower)
    for _ in range(15):
        q_true = rng.uniform(robot.lower + margin, robot.upper - margin)
        target = robot.fk(q_true, dock)
        res = robot.ik(target, dock, robot.neutral)
        assert res.ok, (res.pos_err, res.rot_err)
        assert res.pos_err < 1e-3 and res.rot_err < 1e-2
        assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
        T = robot.fk(res.q, dock)
        assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < 1e-3
        assert frames.rotation_angles_between(T[:3, :3], target[:3, :3]) < 1e-2


def test_ik_unreachable(robot):
    target = robot.fk(robot.neutral)
    target[:3, 3] += [2.0, 0.0, 0.0]
    res = robot.ik(target, (0, 0, 0), robot.neutral, restarts=2)
    assert not res.ok and res.pos_err > 0.5
    assert not robot.reachable(target[None], (0, 0, 0))


def _line(robot, dock, length=0.3, n=40):
    start = robot.fk(robot.neutral, dock)
    T = np.repeat(start[None], n, axis=0)
    direction = frames.se2_matrix(np.asarray(dock))[:3, :3] @ np.array([0.2, 1.0, -0.3])  # in the dock frame
    T[:, :3, 3] += np.linspace(0, length, n)[:, None] * direction / np.linalg.norm(direction)
    return T


@pytest.mark.parametrize("dock", [(0.0, 0.0, 0.0), (2.0, 1.0, -np.pi / 2)])
def test_ik_trajectory_line(robot, dock):
    targets = _line(robot, dock)
    q, ok = robot.ik_trajectory(targets, dock, robot.neutral)
    assert q.shape == (len(targets), 7) and q.dtype == np.float64 and ok.dtype == bool
    assert ok.all()
    assert np.abs(np.diff(q, axis=0)).max() < 0.1  # continuous: no branch jumps
    err = np.linalg.norm(robot.fk(q, dock)[:, :3, 3] - targets[:, :3, 3], axis=1)
    assert err.max() < 1e-3
    assert robot.reachable(targets, dock, robot.neutral)


def test_ik_trajectory_flags_unreachable_frames(robot):
    targets = _line(robot, (0, 0, 0), n=10)
    targets[5:, 0, 3] += 2.0
    q, ok = robot.ik_trajectory(targets, (0, 0, 0), robot.neutral)
    assert ok[:5].all() and not ok[5:].any()
    assert robot.ik_trajectory(targets[:0], (0, 0, 0))[0].shape == (0, 7)
