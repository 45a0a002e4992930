"""The obstacle scene never calls the source demonstration itself a collision."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dockanywhere.core.augment import AugmentConfig, EpisodeAugmenter, robot_config_from_attrs
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.robot import CollisionChecker, RobotModel
from dockanywhere.core.timing import Timer

DEMOGEN = Path(__file__).resolve().parents[2] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[1] / "data" / "demogen"


@pytest.mark.parametrize("name", ["mug", "flower", "egg"])
def test_source_motion_is_free_at_its_own_dock(name):
    src = open_dataset(DEMOGEN / f"{name}.zarr", load_description(SPECS / f"{name}.yaml"))
    cfg = AugmentConfig(sample=SampleSpec(count=1))
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    for i in range(src.num_episodes):
        aug = EpisodeAugmenter(src, i, cfg, robot, Timer())
        # every frame, also those the swept volume skipped
        q, ok = robot.ik_trajectory(aug.parsed.action_poses, aug.source_dock, robot.neutral)
        assert ok.all()  # IK reaches every source target at the source dock
        checker = CollisionChecker(robot, aug.source_dock, aug.scene, margin=cfg.collision_margin)
        assert checker.valid_batch(q).all(), f"{name} episode {i}: {checker.why_invalid(q[~checker.valid_batch(q)][0])}"
        assert len(aug.scene.points) > 50  # the objects are still obstacles


def test_a_scene_derives_its_label_subsets_and_grids_once():
    """Every dock of a source episode asks for the scene without its skill's target and for its
    grid: the same objects come back, equal to deriving them afresh."""
    src = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    scene = EpisodeAugmenter(src, 0, AugmentConfig(sample=SampleSpec(count=1)), robot, Timer()).scene
    labels = [int(k) for k in np.unique(scene.labels) if k >= 2]
    assert labels and len(scene.points) > 50
    sub = scene.without_labels(labels[:1])
    assert sub is scene.without_labels(np.array(labels[:1], dtype=np.uint8))
    np.testing.assert_array_equal(sub.points, scene.without(scene.of_labels(labels[:1])).points)
    assert len(sub.points) < len(scene.points)
    assert scene.grid(0.1) is scene.grid(0.1) is not scene.grid(0.2)
    a = CollisionChecker(robot, src.episode(0).base_pose, scene).without_labels(labels[:1])
    b = CollisionChecker(robot, np.asarray(src.episode(0).base_pose) + [0.05, 0, 0], scene).without_labels(labels[:1])
    assert a.scene is b.scene and a._grid is b._grid is not None
