"""Batched forward kinematics agrees with pinocchio's, for the Panda and for other joint types."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from dockanywhere.core.robot import RobotConfig, RobotModel
from dockanywhere.core.robot.batch_fk import BatchFK


def _pin_joint_poses(model: pin.Model, qs: np.ndarray) -> np.ndarray:
    data = model.createData()
    out = []
    for q in qs:
        pin.forwardKinematics(model, data, q)
        out.append([M.homogeneous for M in data.oMi])
    return np.asarray(out)


def test_panda_joint_and_link_poses_match_pinocchio():
    robot = RobotModel.from_config(RobotConfig())
    rng = np.random.default_rng(0)
    qs = np.vstack([rng.uniform(robot.lower, robot.upper, (40, robot.dof)), robot.lower, robot.upper])
    batch = BatchFK.of(robot.pin_model)
    assert batch is not None
    np.testing.assert_allclose(batch.joint_poses(qs), _pin_joint_poses(robot.pin_model, qs), atol=1e-12)
    dock = (0.4, -0.3, 1.2)
    # the model's fk and link poses against pinocchio's frame placements
    m, d, W = robot.pin_model, robot.pin_model.createData(), robot.world_T_origin(dock)
    ee, links = [], []
    for q in qs:
        pin.framesForwardKinematics(m, d, q)
        ee.append(W @ d.oMf[robot.ee_fid].homogeneous @ robot.tcp_T_ee)
        links.append([W @ d.oMf[f].homogeneous for f in robot.link_fids])
    np.testing.assert_allclose(robot.fk(qs, dock), ee, atol=1e-12)
    np.testing.assert_allclose(robot.fk(qs[0], dock), ee[0], atol=1e-12)
    np.testing.assert_allclose(robot.link_poses(qs, dock), links, atol=1e-12)


def test_unaligned_and_prismatic_joints():
    model = pin.Model()
    place = pin.SE3(pin.utils.rpyToMatrix(0.3, -0.2, 0.7), np.array([0.1, 0.0, 0.2]))
    j = model.addJoint(0, pin.JointModelRevoluteUnaligned(0.0, 0.6, 0.8), place, "r")
    j = model.addJoint(j, pin.JointModelPY(), place, "p")
    j = model.addJoint(j, pin.JointModelPrismaticUnaligned(0.6, 0.0, 0.8), place, "pu")
    model.addJoint(j, pin.JointModelRX(), place, "rx")
    batch = BatchFK.of(model)
    assert batch is not None
    qs = np.random.default_rng(2).uniform(-2, 2, (25, model.nq))
    np.testing.assert_allclose(batch.joint_poses(qs), _pin_joint_poses(model, qs), atol=1e-12)


@pytest.mark.parametrize("joint", [pin.JointModelSpherical(), pin.JointModelFreeFlyer()])
def test_other_joint_types_get_no_batched_kinematics(joint):
    model = pin.Model()
    model.addJoint(0, joint, pin.SE3.Identity(), "j")
    assert BatchFK.of(model) is None
