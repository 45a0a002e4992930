"""Time the rendered robot points alone: every frame of the first episodes of a source with joints
and a camera, at the source dock and two shifted ones, after one warm-up call.

    .venv/bin/python scripts/bench_render.py SRC.zarr [--episodes 4]

Prints milliseconds per frame; the pipeline's other stages are left out (``dockanywhere bench``
times those).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from dockanywhere.core.augment import robot_config_from_attrs
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.robot.model import RobotModel
from dockanywhere.core.synthesis.robot_points import render_robot_points, surface_samples

#: dock shifts (dx m, dy m, dyaw rad) from each episode's own dock
SHIFTS = ((0.0, 0.0, 0.0), (0.05, -0.08, 0.0), (-0.05, 0.1, 0.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("--episodes", type=int, default=4)
    args = ap.parse_args()
    src = open_dataset(args.source)
    if src.attrs.camera is None:
        raise SystemExit("the source has no camera: its robot points are not rendered")
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    surface_samples(robot, 0.004)
    jobs = []
    for e in range(min(args.episodes, src.num_episodes)):
        ep = src.episode(e)
        if ep.joint_pos is None:
            raise SystemExit(f"episode {e} has no joints: its robot points are not rendered")
        for shift in SHIFTS:
            q, dock = ep.joint_pos.astype(np.float64), np.asarray(ep.base_pose) + shift
            jobs.append((q, dock, ep.point_cloud.copy(), ep.point_label))
    xyz = src.episode(0).point_cloud[..., :3].reshape(-1, 3)
    box = (xyz.min(axis=0), xyz.max(axis=0))
    q, dock, pc, labels = jobs[0]
    render_robot_points(robot, src.attrs.camera, q, dock, pc.copy(), labels, box)  # compiles or loads the z-buffer
    t0 = time.perf_counter()
    for q, dock, pc, labels in jobs:
        render_robot_points(robot, src.attrs.camera, q, dock, pc, labels, box)
    dt = time.perf_counter() - t0
    frames = sum(len(j[0]) for j in jobs)
    print(f"{frames} frames: {dt * 1000 / frames:.2f} ms a frame ({dt:.2f} s)")


if __name__ == "__main__":
    main()
