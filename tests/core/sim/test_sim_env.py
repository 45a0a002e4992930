"""The dock env: fixed camera, base placement, exact base-frame targets, labels, FK agreement."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core import frames  # noqa: E402
from dockanywhere.core.dataset.clouds import Workspace  # noqa: E402
from dockanywhere.core.robot import RobotModel  # noqa: E402
from dockanywhere.core.sim.control import pd_ee_pose_action  # noqa: E402
from dockanywhere.core.sim.envs import (  # noqa: E402
    NOMINAL_DOCK,
    CameraSetup,
    _np,
    base_pose,
    camera_params,
    make_env,
    reset,
    tcp_pose,
)
from dockanywhere.core.sim.observe import full_cloud, label_lut  # noqa: E402

pytestmark = pytest.mark.slow
ROTATED = (-0.55, 0.12, 0.45)


@pytest.fixture(scope="module")
def env():
    e = make_env("PickCube-v1")
    yield e
    e.close()


def test_camera_stays_fixed_while_the_base_moves(env):
    reset(env, 0, NOMINAL_DOCK)
    cam0 = camera_params(env)
    base0 = base_pose(env)
    reset(env, 0, ROTATED)
    cam1 = camera_params(env)
    np.testing.assert_allclose(base_pose(env), frames.se2_matrix(np.array(ROTATED)), atol=1e-6)
    assert not np.allclose(base0, base_pose(env))
    np.testing.assert_allclose(cam1["extrinsic"], cam0["extrinsic"], atol=1e-7)
    np.testing.assert_allclose(cam1["intrinsic"], cam0["intrinsic"])
    # what the simulator reports is the configured OpenCV world_from_camera
    setup = CameraSetup()
    np.testing.assert_allclose(cam0["extrinsic"], setup.world_T_cam, atol=1e-5)
    np.testing.assert_allclose(cam0["intrinsic"], setup.intrinsic, atol=1e-4)
    assert (cam0["width"], cam0["height"]) == (128, 128)
    # a point in front of the camera projects inside the image with that extrinsic/intrinsic
    obs, _ = reset(env, 0, ROTATED)
    cloud = full_cloud(obs, label_lut(env), Workspace())
    cam_pts = frames.transform_points(frames.invert(np.asarray(cam1["extrinsic"])), cloud.xyz)
    uv = cam_pts @ np.asarray(cam1["intrinsic"]).T
    uv = uv[:, :2] / uv[:, 2:]
    assert (cam_pts[:, 2] > 0).all() and (uv >= -0.5).all() and (uv <= 128.5).all()


def test_world_target_reaches_the_controller_exactly_on_a_rotated_base(env):
    reset(env, 1, ROTATED)
    target = tcp_pose(env)
    target[:3, 3] += [0.03, -0.02, 0.04]
    env.step(pd_ee_pose_action(target, -1.0, base_pose(env)))
    ctrl = env.unwrapped.agent.controller.controllers["arm"]
    base_T_target = frames.pose7_to_matrix(_np(ctrl._target_pose.raw_pose)[0])
    np.testing.assert_allclose(base_pose(env) @ base_T_target, target, atol=2e-6)


def test_core_fk_matches_maniskill_tcp_at_a_rotated_dock(env):
    """Dataset robot entry 'panda' with zero mount: core's FK from the dock is ManiSkill's TCP."""
    reset(env, 2, ROTATED)
    robot = RobotModel.from_config()
    q = _np(env.unwrapped.agent.robot.get_qpos())[0, :7]
    T = robot.fk(q, ROTATED)
    np.testing.assert_allclose(T[:3, 3], tcp_pose(env)[:3, 3], atol=1e-5)
    assert frames.rotation_angles_between(T[:3, :3], tcp_pose(env)[:3, :3]) < 1e-4


def test_segmentation_labels(env):
    obs, _ = reset(env, 3, NOMINAL_DOCK)
    cloud = full_cloud(obs, label_lut(env), Workspace())
    labels = set(np.unique(cloud.label).tolist())
    assert {1, 2} <= labels <= {0, 1, 2}
    cube = cloud.xyz[cloud.label == 2]
    centre = _np(env.unwrapped.cube.pose.p)[0]
    assert np.abs(cube - centre).max() < 0.02 * np.sqrt(3) + 2e-3  # inside the 4 cm cube (+ 1 mm depth steps)
