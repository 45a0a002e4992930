"""The compiled IK takes the steps the pinocchio solver takes: same solutions, same failures."""

from __future__ import annotations

import numpy as np
import pytest
from dockanywhere.core.robot import RobotConfig, RobotModel
from dockanywhere.core.robot.chain_ik import _log6

DOWN = (0.0, 1.0, 0.0, 0.0)
DOCK = (0.2, -0.1, 0.4)


@pytest.fixture(scope="module")
def robot():
    return RobotModel.from_config(RobotConfig(ee_rotation=DOWN))


def _both(robot, monkeypatch, call):
    compiled = call()
    with monkeypatch.context() as m:
        m.setattr(robot, "_chain", None)  # the same model solved through pinocchio
        reference = call()
    return compiled, reference


def test_single_poses_from_neutral_and_from_random_restarts(robot, monkeypatch):
    rng = np.random.default_rng(0)
    targets = robot.fk(rng.uniform(robot.lower, robot.upper, (40, robot.dof)), DOCK)
    # half of them moved out of reach: the restarts run and both solvers give up alike
    targets[::2, 2, 3] += 2.0
    got, ref = _both(robot, monkeypatch, lambda: [robot.ik(T, DOCK) for T in targets])
    assert [g.ok for g in got] == [r.ok for r in ref]
    assert sum(g.ok for g in got) >= 15
    for g, r in zip(got, ref, strict=True):
        if g.ok:
            np.testing.assert_allclose(g.q, r.q, atol=1e-8)
        else:  # rounding differs over hundreds of iterations that do not converge; the miss does not
            assert g.pos_err == pytest.approx(r.pos_err, rel=1e-4)


def test_trajectory_and_tracking(robot, monkeypatch):
    rng = np.random.default_rng(1)
    a, b = rng.uniform(robot.lower, robot.upper, (2, robot.dof)) * 0.5
    path = robot.fk(a + np.linspace(0, 1, 60)[:, None] * (b - a), DOCK)
    path[30:33, 2, 3] += 3.0  # three frames out of reach: the fallback runs and fails there
    (q, ok), (q_ref, ok_ref) = _both(robot, monkeypatch, lambda: robot.ik_trajectory(path, DOCK, a))
    np.testing.assert_array_equal(ok, ok_ref)
    assert ok.sum() == 57
    np.testing.assert_allclose(q, q_ref, atol=1e-8)
    got, ref = _both(robot, monkeypatch, lambda: robot.track(path[5], DOCK, q[4]))
    assert got.ok and ref.ok
    np.testing.assert_allclose(got.q, ref.q, atol=1e-9)


def test_a_tracked_path_is_track_frame_by_frame(robot, monkeypatch):
    """``track_path`` = ``track`` from the last solved frame, in both solvers; unsolved frames do
    not move the start of the next."""
    rng = np.random.default_rng(2)
    a, b = rng.uniform(robot.lower, robot.upper, (2, robot.dof)) * 0.5
    path = robot.fk(a + np.linspace(0, 1, 40)[:, None] * (b - a), DOCK)
    path[20:22, 2, 3] += 3.0
    q, ok = robot.track_path(path, DOCK, a)
    assert ok.sum() == 38 and not ok[20:22].any()
    start = a
    for t, T in enumerate(path):
        r = robot.track(T, DOCK, start)
        assert r.ok == ok[t]
        if r.ok:
            np.testing.assert_array_equal(q[t], r.q)
            start = r.q
    (_, ok_c), (q_ref, ok_ref) = _both(robot, monkeypatch, lambda: robot.track_path(path, DOCK, a))
    np.testing.assert_array_equal(ok_c, ok_ref)
    np.testing.assert_allclose(q[ok], q_ref[ok], atol=1e-8)


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.3, 2.0, np.pi - 1e-4, np.pi])
def test_se3_log_matches_pinocchio_up_to_a_half_turn(angle):
    import pinocchio as pin

    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = pin.exp3(axis * angle)
    p = np.array([0.1, -0.2, 0.05])
    got = _log6(np.ascontiguousarray(R), p)
    want = pin.log6(pin.SE3(R, p)).vector
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(got, want, atol=1e-9)
    else:  # at a half turn the axis's sign is a matter of convention: the rotation is the same
        np.testing.assert_allclose(pin.exp6(got).homogeneous, pin.exp6(want).homogeneous, atol=1e-6)
