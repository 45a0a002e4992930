"""Numba's on-disk cache, filled before the first job.

The engine's kernels (kinematics, IK, collision, neighbour queries, point moves, the z-buffer) are
compiled on first call and cached beside their sources. A fresh install would pay that compile
(tens of seconds) inside its first augmentation; :func:`warm` calls every kernel once instead,
through the same functions the pipeline calls, so the cached specialisations are the ones a job
uses (those functions fix the dtypes and layouts they pass). The Docker images and the set-up run
``python -m dockanywhere.core.compiled`` once the package is installed.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def warm() -> float:
    """Call every compiled kernel once on small inputs of the pipeline's types; returns seconds."""
    from .dataset.specs import CameraSpec
    from .neighbours import nearest_within
    from .robot import CollisionChecker, RobotConfig, RobotModel, SceneObstacles
    from .robot.collision import points_in_spheres
    from .synthesis.point_moves import move_points, move_points_by_link, nearest_sphere_links
    from .synthesis.robot_points import render_robot_points
    from .vocabulary import LABEL_ROBOT

    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    robot = RobotModel.from_config(RobotConfig())
    dock = np.array([-0.6, 0.0, 0.0])
    qs = robot.neutral + rng.normal(0.0, 0.05, (4, robot.dof))
    targets = robot.fk(qs, dock)
    robot.link_poses(qs, dock)
    robot.ik(targets[0], dock)
    robot.ik_trajectory(targets, dock, qs[0])
    robot.track_path(targets, dock, qs[0])

    scene = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.3], (500, 3))
    nearest_within(scene, scene[:50] + 0.001, 0.01)
    checker = CollisionChecker(
        robot, dock, SceneObstacles.from_points(scene, labels=np.zeros(len(scene), int)), margin=-0.01
    )
    checker.valid_batch(qs)
    centres = checker.sphere_centers(qs)
    points_in_spheres(scene, centres, checker.spheres.radius)

    cloud = np.ascontiguousarray(centres[:, :64], dtype=np.float32)  # (4, 64, 3): points on the arm
    labels = np.full(cloud.shape[:2], LABEL_ROBOT, dtype=np.uint8)
    arm = labels == LABEL_ROBOT
    links = nearest_sphere_links(cloud, arm, centres, checker.spheres.radius, checker.spheres.link)
    move_points_by_link(cloud, links, robot.link_poses(qs, dock))
    move_points(cloud, arm, targets)
    camera = CameraSpec(
        # 1 m in front of the dock, looking back at the arm (OpenCV camera axes)
        extrinsic=[[0.0, 0.0, -1.0, 0.4], [1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]],
        intrinsic=[[50.0, 0.0, 32.0], [0.0, 50.0, 32.0], [0.0, 0.0, 1.0]],
        width=64,
        height=64,
    )
    box = (np.array([-2.0, -2.0, -1.0]), np.array([2.0, 2.0, 2.0]))
    render_robot_points(robot, camera, qs, dock, cloud, labels, box)
    return time.perf_counter() - t0


def main() -> int:
    print(f"compiled kernels cached in {warm():.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
