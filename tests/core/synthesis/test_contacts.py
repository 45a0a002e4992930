"""Collision checks that can fail: an obstacle the arm meets at a new dock is refused, on DemoGen's mug."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dockanywhere.core.augment import Accepted, AugmentConfig, EpisodeAugmenter, robot_config_from_attrs
from dockanywhere.core.dataset import copy_dataset, load_description, open_dataset
from dockanywhere.core.docks.feasibility import Infeasible
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.robot import CollisionChecker, RobotModel
from dockanywhere.core.timing import Timer
from dockanywhere.core.vocabulary import RefusalReason, SegmentKind

REPO = Path(__file__).resolve().parents[3]
MUG = REPO / "data" / "demogen" / "mug.zarr"  # the sample the project ships
SPEC = REPO / "tests" / "data" / "demogen" / "mug.yaml"
CFG = AugmentConfig(sample=SampleSpec(count=1, seed=0))


@pytest.fixture(scope="module")
def clean():
    """The mug source, its robot and episode 0 accepted without obstacles at the source dock turned
    0.8 rad about the mug: far enough round that the arm's shoulder stands where the source arm never was."""
    src = open_dataset(MUG, load_description(SPEC))
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    aug = EpisodeAugmenter(src, 0, CFG, robot, Timer())
    c, s = np.cos(0.8), np.sin(0.8)
    xy = aug.target_xy + np.array([[c, -s], [s, c]]) @ (aug.source_dock[:2] - aug.target_xy)
    dock = np.array([xy[0], xy[1], aug.source_dock[2] + 0.8])
    return src, robot, aug.try_dock(dock)


def _free_spot(robot, acc: Accepted, qs, src, avoid=()) -> np.ndarray:
    """Centre ``(3,)`` world m of the arm sphere, over configurations ``qs`` ``(K, dof)`` at the new
    dock, with the most room between it and the source arm's spheres at every frame (and the
    spheres of ``avoid`` configurations at the new dock): points there can only meet those poses."""
    new = CollisionChecker(robot, acc.dock)
    mov = new.spheres.moving
    # beyond the shoulder: points by the base would be refused as a dock inside an obstacle
    centres = new.sphere_centers(qs)[:, new.spheres.joint >= 3].reshape(-1, 3)
    ep = src.episode(0)
    q_src, ok = robot.ik_trajectory(ep.action_poses(), ep.base_pose, robot.neutral)
    own = CollisionChecker(robot, ep.base_pose)
    others = [own.sphere_centers(q_src[ok])[:, mov]] + [new.sphere_centers(a)[:, mov] for a in avoid]
    oc = np.concatenate([o.reshape(-1, 3) for o in others])
    orad = np.tile(new.spheres.radius[mov], len(oc) // int(mov.sum()))
    room = (np.linalg.norm(centres[:, None] - oc[None], axis=2) - orad[None]).min(axis=1)
    assert room.max() > 0.05, f"no part of the arm at this dock is clear of the others ({room.max():.3f} m)"
    return centres[int(np.argmax(room))]


def _with_obstacle(src, at: np.ndarray, out: Path):
    """``src`` with a 3 x 3 x 3 cm block of scene points at ``at`` (world m) in every frame; the block
    replaces the lowest points (the floor far below the arm), so N stays the same."""
    grid = np.stack(np.meshgrid(*[np.linspace(-0.015, 0.015, 4)] * 3, indexing="ij"), -1).reshape(-1, 3) + at

    def change(ep):
        pc = ep.point_cloud.copy()
        low = np.argsort(pc[..., 2], axis=1)[:, : len(grid)]
        np.put_along_axis(pc[..., 0], low, grid[None, :, 0], axis=1)
        np.put_along_axis(pc[..., 1], low, grid[None, :, 1], axis=1)
        np.put_along_axis(pc[..., 2], low, grid[None, :, 2], axis=1)
        return {"point_cloud": pc}

    copy_dataset(src, out, change=change)
    return open_dataset(out)


def _refusal(src, robot, dock) -> Infeasible:
    aug = EpisodeAugmenter(src, 0, CFG, robot, Timer())
    with pytest.raises(Infeasible) as e:
        aug.try_dock(dock)
    return e.value


def test_obstacle_in_the_skill_arm_path_is_a_collision(clean, tmp_path):
    src, robot, acc = clean
    skill = np.concatenate([np.arange(*s.output) for s in acc.actions.segments if s.kind == SegmentKind.SKILL])
    spot = _free_spot(robot, acc, acc.actions.joints[skill], src, avoid=[acc.actions.joints[0]])
    blocked = _with_obstacle(src, spot, tmp_path / "blocked.zarr")
    err = _refusal(blocked, robot, acc.dock)
    assert err.reason == RefusalReason.COLLISION and "skill" in err.detail, err.detail


def test_obstacle_at_the_carried_start_arm_is_refused(clean, tmp_path):
    src, robot, acc = clean
    blocked = _with_obstacle(src, _free_spot(robot, acc, acc.actions.joints[:1], src), tmp_path / "start.zarr")
    err = _refusal(blocked, robot, acc.dock)
    assert err.reason == RefusalReason.COLLISION and "carried start configuration" in err.detail, err.detail
