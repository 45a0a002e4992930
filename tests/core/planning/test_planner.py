"""Joint-space planning around point obstacles and end-effector-uniform retiming (Panda)."""

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.planning import (
    PlannerConfig,
    PlanningError,
    densify,
    ee_path_length,
    plan_joint_path,
    plan_segment,
    retime_uniform,
    scaled_frame_count,
)
from dockanywhere.core.robot import CollisionChecker, RobotConfig, RobotModel, SceneObstacles

DOCKS = [(0.0, 0.0, 0.0), (1.0, -1.0, np.pi / 2)]


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_config(RobotConfig(ee_rotation=(0.0, 1.0, 0.0, 0.0)))


def _to_world(dock, p):
    return frames.transform_points(frames.se2_matrix(np.asarray(dock)), np.asarray(p, dtype=float))


def _endpoints(robot, dock):
    """IK for two EE poses 0.6 m apart (y = -0.3 and +0.3 in the dock frame)."""
    qs = []
    for y in (-0.3, 0.3):
        T = frames.se2_matrix(np.asarray(dock)) @ frames.pose_matrix(np.array([0.45, y, 0.25]), np.eye(3))
        res = robot.ik(T, dock, robot.neutral)
        assert res.ok
        qs.append(res.q)
    return qs


def _wall(dock):
    """A point wall in the dock's x-z plane (y = 0) in front of the arm."""
    x, z = np.meshgrid(np.arange(0.3, 0.75, 0.01), np.arange(0.0, 0.45, 0.01))
    return _to_world(dock, np.stack([x.ravel(), np.zeros(x.size), z.ravel()], 1))


def test_config_validation():
    for bad in ({"planner": "Nope"}, {"time_limit_s": 0}, {"resolution": -1.0}, {"seed": -1}, {"seed": 1.5}):
        with pytest.raises(ValueError):
            PlannerConfig(**bad)
    for name in ("RRTConnect", "RRTstar", "AORRTC"):
        assert PlannerConfig(planner=name).planner == name


def test_densify_keeps_waypoints():
    path = np.array([[0.0, 0.0], [0.1, -0.05], [0.1, 0.2]])
    d = densify(path, 0.02)
    assert np.abs(np.diff(d, axis=0)).max() <= 0.02 + 1e-12
    for w in path:
        assert np.any(np.all(d == w, axis=1))
    # the fewest equal steps per segment (0.1 rad -> 5, 0.25 rad -> 13), on the segment's line
    assert len(d) == 1 + 5 + 13
    np.testing.assert_allclose(d[1:6], path[0] + np.arange(1, 6)[:, None] / 5 * (path[1] - path[0]))
    np.testing.assert_allclose(np.diff(d[5:], axis=0), np.broadcast_to((path[2] - path[1]) / 13, (13, 2)))
    # a repeated waypoint is one step that stays
    np.testing.assert_array_equal(densify(path[[0, 0, 1]], 0.02)[:2], path[[0, 0]])


@pytest.mark.parametrize("dock", DOCKS)
def test_direct_path_without_obstacles(robot, dock):
    qa, qb = _endpoints(robot, dock)
    cc = CollisionChecker(robot, dock)
    path = plan_joint_path(cc, qa, qb, PlannerConfig())
    assert path.dtype == np.float64 and path.shape[1] == 7
    assert np.array_equal(path[0], qa) and np.array_equal(path[-1], qb)
    assert np.abs(np.diff(path, axis=0)).max() <= 0.02 + 1e-12
    # a straight joint-space segment
    t = np.linspace(0, 1, len(path))[:, None]
    np.testing.assert_allclose(path, qa + t * (qb - qa), atol=1e-9)


@pytest.mark.parametrize("dock", DOCKS)
def test_plans_around_a_wall(robot, dock):
    qa, qb = _endpoints(robot, dock)
    cc = CollisionChecker(robot, dock, SceneObstacles.from_points(_wall(dock)))
    assert cc.is_valid(qa) and cc.is_valid(qb)
    assert not cc.valid_batch(densify(np.stack([qa, qb]), 0.02)).all()  # the straight line is blocked
    path = plan_joint_path(cc, qa, qb, PlannerConfig(seed=3))
    assert np.array_equal(path[0], qa) and np.array_equal(path[-1], qb)
    assert cc.valid_batch(densify(path, 0.005)).all()
    # the EE passes above the wall (top at z = 0.45 m)
    assert robot.fk(path, dock)[:, 2, 3].max() > 0.45


def test_deterministic_with_seed(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    cc = CollisionChecker(robot, DOCKS[0], SceneObstacles.from_points(_wall(DOCKS[0])))
    p1 = plan_joint_path(cc, qa, qb, PlannerConfig(seed=5))
    p2 = plan_joint_path(cc, qa, qb, PlannerConfig(seed=5))
    np.testing.assert_array_equal(p1, p2)
    p3 = plan_joint_path(cc, qa, qb, PlannerConfig(seed=0))
    np.testing.assert_array_equal(p3, plan_joint_path(cc, qa, qb, PlannerConfig(seed=0)))


def test_start_in_collision(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    hand = robot.link_poses(qa)[robot.link_names.index("panda_hand"), :3, 3]
    cc = CollisionChecker(robot, DOCKS[0], SceneObstacles.from_points(hand[None]))
    with pytest.raises(PlanningError) as err:
        plan_joint_path(cc, qa, qb)
    assert err.value.reason == "collision" and "start" in err.value.detail


def test_blocked_goal(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    ee = robot.fk(qb)[:3, 3]
    g = np.arange(-0.15, 0.151, 0.02)
    box = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) + ee
    cc = CollisionChecker(robot, DOCKS[0], SceneObstacles.from_points(box))
    with pytest.raises(PlanningError) as err:
        plan_joint_path(cc, qa, qb, PlannerConfig(time_limit_s=0.05))
    assert err.value.reason in ("collision", "planning")


def test_base_inside_obstacle(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    pts = np.array([[0.0, 0.0, 0.08], [0.02, 0.0, 0.1]])
    cc = CollisionChecker(robot, DOCKS[0], SceneObstacles.from_points(pts, voxel=0))
    with pytest.raises(PlanningError) as err:
        plan_joint_path(cc, qa, qb)
    assert err.value.reason == "collision" and "base" in err.value.detail


@pytest.fixture(scope="module")
def long_path(robot):
    qa, qb = _endpoints(robot, DOCKS[1])
    cc = CollisionChecker(robot, DOCKS[1], SceneObstacles.from_points(_wall(DOCKS[1])))
    return cc, plan_joint_path(cc, qa, qb, PlannerConfig(seed=1))


def _ee_steps(robot, dock, q):
    T = robot.fk(q, dock)
    return frames.pose_step_lengths(T) + 0.1 * frames.rotation_angles_between(T[:-1, :3, :3], T[1:, :3, :3])


@pytest.mark.parametrize("include_start", [True, False])
def test_retime_uniform_long_path(robot, include_start):
    dock = DOCKS[1]
    qa = robot.neutral.copy()
    qb = qa + np.array([1.8, 0.5, -0.6, 0.9, 1.0, -0.8, 1.2])  # a long, EE-non-uniform joint line
    path = densify(np.stack([qa, qb]), 0.02)
    n = 60
    q = retime_uniform(path, robot, dock, n, include_start=include_start)
    assert q.shape == (n, 7) and q.dtype == np.float64
    raw = _ee_steps(robot, dock, path[np.linspace(0, len(path) - 1, n).astype(int)])
    assert raw.max() / raw.min() > 2  # uniform joint steps are far from uniform EE steps
    steps = _ee_steps(robot, dock, np.concatenate([path[:1], q, path[-1:]]))
    if include_start:
        assert np.array_equal(q[0], path[0]) and steps[0] < 1e-6
        steps = steps[1:]
    assert not np.allclose(q[-1], path[-1])  # the goal is the next skill's first frame
    assert steps.max() / steps.min() < 1.5


@pytest.mark.parametrize("include_start", [True, False])
def test_retime_planned_path(robot, long_path, include_start):
    cc, path = long_path
    q = retime_uniform(path, robot, DOCKS[1], 50, include_start=include_start)
    assert np.array_equal(q[0], path[0]) == include_start
    steps = _ee_steps(robot, DOCKS[1], np.concatenate([q, path[-1:]]))
    med = np.median(steps)
    # chords shrink only where the path turns a corner
    assert np.percentile(steps, 10) > 0.9 * med and steps.max() < 1.1 * med
    assert cc.valid_batch(q).all()


def test_retime_semantics_on_a_straight_path(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    path = densify(np.stack([qa, qb]), 0.02)
    q = retime_uniform(path, robot, DOCKS[0], 3, include_start=False)
    pa, p = robot.fk(qa)[:3, 3], robot.fk(q)[:, :3, 3]
    total = ee_path_length(path, robot, DOCKS[0])
    d = np.concatenate([[np.linalg.norm(p[0] - pa)], np.linalg.norm(np.diff(p, axis=0), axis=1)])
    np.testing.assert_allclose(d, total / 4, rtol=0.15)  # frames at s = 1/4, 2/4, 3/4
    assert retime_uniform(path, robot, DOCKS[0], 0, include_start=True).shape == (0, 7)
    still = retime_uniform(np.stack([qa, qa]), robot, DOCKS[0], 4, include_start=True)
    np.testing.assert_allclose(still, np.repeat(qa[None], 4, axis=0))


def test_scaled_frame_count(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    path = densify(np.stack([qa, qb]), 0.02)
    length = ee_path_length(path, robot, DOCKS[0])
    assert length > 0.5
    assert scaled_frame_count(path, robot, DOCKS[0], 20, length) == 20
    assert scaled_frame_count(path, robot, DOCKS[0], 20, 2 * length) == 10
    assert scaled_frame_count(path, robot, DOCKS[0], 20, 0.0) == 20
    assert scaled_frame_count(path, robot, DOCKS[0], 20, length / 10) == 80  # capped at 4x


def test_plan_segment(robot):
    qa, qb = _endpoints(robot, DOCKS[0])
    cc = CollisionChecker(robot, DOCKS[0], SceneObstacles.from_points(_wall(DOCKS[0])))
    seg = plan_segment(cc, qa, qb, 30, include_start=True, cfg=PlannerConfig(seed=2))
    assert seg.shape == (30, 7) and np.array_equal(seg[0], qa)
    assert cc.valid_batch(seg).all()


@pytest.mark.parametrize("dock", DOCKS)
def test_cartesian_line_keeps_the_hand_on_the_chord(robot, dock):
    from dockanywhere.core.planning.planner import cartesian_path

    qa, qb = _endpoints(robot, dock)
    checker = CollisionChecker(robot, dock)
    path = cartesian_path(checker, qa, qb, PlannerConfig())
    assert path is not None
    np.testing.assert_array_equal(path[0], qa)
    np.testing.assert_array_equal(path[-1], qb)
    p = robot.fk(path, dock)[:, :3, 3]
    a, b = p[0], p[-1]
    u = (b - a) / np.linalg.norm(b - a)
    off = np.linalg.norm((p - a) - ((p - a) @ u)[:, None] * u, axis=1)
    assert off.max() < 0.01  # within 1 cm of the straight line (IK tolerance plus joint interpolation)
    # plan_joint_path takes the shorter of the joint line and the Cartesian line
    chosen = plan_joint_path(checker, qa, qb)
    assert ee_path_length(chosen, robot, dock) <= 1.3 * np.linalg.norm(b - a) + 0.01
