"""Sphere model, scene obstacles and the collision checker on the built-in Panda."""

import numpy as np
import pinocchio as pin
import pytest
from dockanywhere.core import frames
from dockanywhere.core.robot import CollisionChecker, RobotConfig, RobotModel, SceneObstacles, sphere_model
from dockanywhere.core.robot.collision import _link_points, points_in_spheres

FOLDED = np.array([0.0, 0.0, 0.0, -3.0, 0.0, 0.5, 0.785])  # hand folded back onto link1


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_config(RobotConfig(ee_rotation=(0.0, 1.0, 0.0, 0.0)))


def test_spheres_cover_collision_geometry(robot):
    sp = sphere_model(robot)
    assert sphere_model(robot) is sp
    assert sp.center.shape == (len(sp.radius), 3) and sp.pairs.shape[1] == 2
    for link, (joint, pts) in _link_points(robot).items():
        sel = sp.link == link
        assert np.all(sp.joint[sel] == joint)
        d = np.linalg.norm(pts[:, None] - sp.center[sel][None], axis=2) - sp.radius[sel][None]
        assert d.min(axis=1).max() < 0.01, robot.link_names[link]
    # every link with collision geometry has spheres, and the spheres are reasonably tight
    assert set(sp.link.tolist()) == set(range(len(robot.link_names)))
    assert sp.radius.max() < 0.15


def test_self_collision(robot):
    cc = CollisionChecker(robot, (0.0, 0.0, 0.0))
    assert cc.is_valid(robot.neutral)
    assert cc.clearance(robot.neutral) > 0
    assert not cc.is_valid(FOLDED)
    assert "self-collision" in cc.why_invalid(FOLDED)
    # the exact meshes agree that FOLDED is in collision
    geom = robot.collision_model.copy()
    geom.addAllCollisionPairs()
    gdata = pin.GeometryData(geom)
    assert pin.computeCollisions(robot.pin_model, robot.pin_model.createData(), geom, gdata, FOLDED, True)


def test_joint_limits(robot):
    cc = CollisionChecker(robot, (0.0, 0.0, 0.0))
    q = robot.neutral.copy()
    q[3] = 0.5  # beyond panda_joint4's upper limit
    assert not cc.is_valid(q)
    assert "joint limits" in cc.why_invalid(q)


def test_scene_downsampling():
    pts = np.random.default_rng(0).uniform(0, 0.1, (5000, 3))
    scene = SceneObstacles.from_points(pts, voxel=0.02)
    assert scene.points.shape == (125, 3) and scene.tree is not None
    assert len(SceneObstacles.from_points(np.zeros((0, 3))).points) == 0
    assert SceneObstacles.from_points(pts, voxel=0).points.shape == (5000, 3)


def _ball(center, r=0.05, step=0.01):
    g = np.arange(-r, r + 1e-9, step)
    pts = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)
    return pts[np.linalg.norm(pts, axis=1) <= r] + center


@pytest.mark.parametrize("dock", [(0.0, 0.0, 0.0), (1.0, 2.0, 2.0)])
def test_scene_collision_and_batch(robot, dock):
    ee = robot.fk(robot.neutral, dock)[:3, 3]
    scene = SceneObstacles.from_points(_ball(ee))
    cc = CollisionChecker(robot, dock, scene)
    assert not cc.is_valid(robot.neutral)
    assert "scene collision" in cc.why_invalid(robot.neutral)
    assert cc.clearance(robot.neutral) < 0
    qs = robot.neutral + np.random.default_rng(1).normal(0, 0.4, (60, 7))
    batch = cc.valid_batch(qs)
    assert batch.shape == (60,) and batch.dtype == bool
    assert batch.tolist() == [cc.is_valid(q) for q in qs]
    assert batch.any() and not batch.all()
    # the margin makes a nearby config invalid
    far = SceneObstacles.from_points(_ball(ee + [0, 0, -0.2], r=0.03))
    gap = CollisionChecker(robot, dock, far).scene_clearance(robot.neutral)
    assert gap > 0
    assert not CollisionChecker(robot, dock, far, margin=gap + 0.01).is_valid(robot.neutral)


def test_allow_contacts_and_mask(robot):
    ee = robot.fk(robot.neutral)[:3, 3]
    obj = _ball(ee, r=0.05)
    wall = _ball(ee + [0.4, 0, 0], r=0.03)
    scene = SceneObstacles.from_points(np.concatenate([obj, wall]))
    cc = CollisionChecker(robot, (0, 0, 0), scene)
    assert not cc.is_valid(robot.neutral)
    n = cc.allow_contacts([robot.neutral])
    assert 0 < n <= len(obj)
    assert cc.is_valid(robot.neutral)
    assert len(cc.scene.points) == len(scene.points) - n  # the far points stay
    mask = np.linalg.norm(scene.points - ee, axis=1) < 0.2
    assert CollisionChecker(robot, (0, 0, 0), scene, allowed_points_mask=mask).is_valid(robot.neutral)


def test_base_in_collision(robot):
    dock = np.array([1.0, 1.0, 0.5])
    base = robot.arm_base(dock)[:3, 3]
    assert not CollisionChecker(robot, dock).base_in_collision()
    g = np.arange(-1.0, 1.0, 0.02)
    floor = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    floor = np.concatenate([floor + dock[:2], np.zeros((len(floor), 1))], 1)
    assert not CollisionChecker(robot, dock, SceneObstacles.from_points(floor)).base_in_collision()
    inside = SceneObstacles.from_points(np.concatenate([floor, _ball(base + [0, 0, 0.08], r=0.04)]))
    assert CollisionChecker(robot, dock, inside).base_in_collision()
    # a raised arm: points in the column under link0 count as the base too
    raised = RobotModel.from_config(RobotConfig(mount=(0, 0, 0.4, 0, 0, 0)))
    column = SceneObstacles.from_points(_ball(frames.se2_matrix(dock)[:3, 3] + [0, 0, 0.2], r=0.03))
    assert CollisionChecker(raised, dock, column).base_in_collision()


def test_points_in_spheres_of_a_swept_arm(robot):
    checker = CollisionChecker(robot, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    qs = robot.neutral + rng.normal(scale=0.3, size=(20, robot.dof))
    centres, radius = checker.sphere_centers(qs), checker.spheres.radius + 0.02
    points = rng.uniform([-0.3, -0.6, 0.0], [0.9, 0.6, 1.2], (3000, 3))
    d = np.linalg.norm(points[:, None, None] - centres[None], axis=-1)  # (N, F, S)
    want = (d <= radius).any(axis=(1, 2))
    assert 50 < want.sum() < 2900  # the arm sweeps through some of the box, not all of it
    np.testing.assert_array_equal(points_in_spheres(points, centres, radius), want)
    assert not points_in_spheres(np.zeros((0, 3)), centres, radius).any()


@pytest.mark.parametrize("margin", [-0.01, 0.0, 0.03])
def test_compiled_validity_agrees_with_the_kdtree(robot, monkeypatch, margin):
    rng = np.random.default_rng(4)
    scene = SceneObstacles.from_points(rng.uniform([0.1, -0.6, 0.0], [0.9, 0.6, 1.0], (1500, 3)))
    checker = CollisionChecker(robot, (0.0, 0.0, 0.0), scene, margin=margin)
    qs = np.vstack([robot.neutral + rng.normal(scale=0.5, size=(300, robot.dof)), robot.neutral])
    got = checker.valid_batch(qs)
    monkeypatch.setattr(checker, "_grid", None)  # the broadphase and kd-tree path
    want = checker.valid_batch(qs)
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < len(qs)  # both outcomes occur
    np.testing.assert_array_equal(got, [checker.why_invalid(q) == "" for q in qs])


def test_an_allowed_pair_is_left_out_of_the_self_collision_test():
    robot = RobotModel.from_config()
    dock = np.zeros(3)
    free = CollisionChecker(robot, dock)
    q = np.array(robot.neutral)
    q[5] = robot.lower[5]  # the wrist folded flat onto the hand
    contacts = free.self_contacts(q[None])
    assert contacts and not free.is_valid(q)
    allowed = CollisionChecker(robot, dock, allowed_pairs=[c.links[::-1] for c in contacts])
    assert allowed.is_valid(q) and allowed.self_contacts(q[None]) == []
    assert allowed.without_labels({2}).allowed_pairs == allowed.allowed_pairs
    one = CollisionChecker(robot, dock, allowed_pairs=[contacts[0].links])
    assert contacts[0].describe() not in one.why_invalid(q)
