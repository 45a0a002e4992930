"""Object placements on simulator data: skills follow their object, the moved cube's points are where
ManiSkill renders the moved cube, the task still succeeds, and overlapping placements are refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.augment import AugmentConfig, augment  # noqa: E402
from dockanywhere.core.dataset import copy_dataset, open_dataset  # noqa: E402
from dockanywhere.core.docks.placements import PlacementSpec  # noqa: E402
from dockanywhere.core.sim.envs import make_env  # noqa: E402
from dockanywhere.core.sim.record import record  # noqa: E402
from dockanywhere.core.sim.replay import replay  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from dockanywhere.core.vocabulary import RefusalReason  # noqa: E402

pytestmark = pytest.mark.slow
DOCK = (-0.64, -0.05, -0.1)
MOVE = {"cube": (0.05, -0.04, 0.6)}


def _record(task: str, n: int, folder: Path) -> Path:
    out = folder / "src.zarr"
    env = make_env(task)
    try:
        assert record(task, n, 0, out, env=env)["complete"]
    finally:
        env.close()
    return out


@pytest.fixture(scope="module")
def pick(pick_cube, tmp_path_factory) -> tuple[Path, Path, dict]:
    folder = tmp_path_factory.mktemp("pick")
    src = pick_cube.path
    cfg = AugmentConfig(
        docks=(DOCK,), placements=PlacementSpec(explicit=(MOVE,)), actions=ActionConfig(scale_frames=True)
    )
    report = augment(open_dataset(src), folder / "aug.zarr", cfg, progress=False).to_json()
    assert len(report["episodes"]) == 2, report["rejected"]
    return src, folder / "aug.zarr", report


def test_skill_poses_are_the_source_poses_carried_by_the_placement(pick):
    src, out, report = pick
    s, o = open_dataset(src), open_dataset(out)
    for i, ep in enumerate(report["episodes"]):
        M = o.object_transforms[i, 0]  # about this episode's own cube centre
        assert not np.allclose(M, np.eye(4)) and ep["placement"] == {"cube": list(MOVE["cube"])}
        skill = next(seg for seg in ep["segments"] if seg["kind"] == "skill")
        (a0, a1), (b0, b1) = skill["output"], skill["source"]
        new = o.episode(i).action_poses()[a0:a1]
        old = s.episode(ep["source_episode"]).action_poses()[b0:b1]
        np.testing.assert_allclose(new, M @ old, atol=1e-5)


def test_moved_cube_points_match_the_moved_cube_rendered_in_maniskill(pick, tmp_path):
    _, out, _ = pick
    rep = replay(out, "PickCube-v1", reference=None)
    assert rep["overall"]["success"] == rep["overall"]["episodes"] == 2  # the goal moved with the cube
    moved = rep["overall"]["chamfer_mm"]["object"]["median"]
    assert moved <= 6.0, rep["overall"]["chamfer_mm"]
    # the same points replayed without moving the simulated cube: far off, so the test can fail
    stale = tmp_path / "stale.zarr"
    copy_dataset(open_dataset(out), stale, change=lambda ep: {"object_transform": None})
    far = replay(stale, "PickCube-v1", reference=None, episodes=[0])["overall"]["chamfer_mm"]["object"]["median"]
    assert far > 3 * moved, (far, moved)


def test_stacking_placement_onto_the_other_cube_is_refused(tmp_path):
    from dockanywhere.core.parsing.parse import ParseConfig, parse_episode

    src = _record("StackCube-v1", 1, tmp_path)
    ds = open_dataset(src)
    ep = ds.episode(0)
    # the place skill follows the container, whatever stage its anchor merged into
    parsed = parse_episode(ep, ds.attrs, ParseConfig())
    targets = [parsed.objects.names[parsed.skill_target(s, ep.point_cloud[0, :, :3])] for s in parsed.skills]
    assert targets[0] == "cubeA" and targets[-1] == "cubeB", targets
    lab = {o.name: o.label for o in ds.attrs.objects}
    xyz, labels = ep.point_cloud[0, :, :3], ep.point_label[0]
    a, b = (xyz[labels == lab[n]].mean(axis=0) for n in ("cubeA", "cubeB"))
    onto = {"cubeA": (float(b[0] - a[0]), float(b[1] - a[1]), 0.0)}
    cfg = AugmentConfig(
        docks=(DOCK,), placements=PlacementSpec(explicit=(onto,)), actions=ActionConfig(scale_frames=True)
    )
    report = augment(ds, tmp_path / "out.zarr", cfg, progress=False, allow_empty=True).to_json()
    assert report["output"] is None
    (refusal,) = report["rejected"]
    assert refusal["reason"] == RefusalReason.PLACEMENT and "cubeA would overlap cubeB" in refusal["detail"]
    assert refusal["placement"] == {"cubeA": [round(v, 6) for v in onto["cubeA"]]}


def test_replay_policy_evaluation_rebuilds_the_moved_objects(pick):
    from dockanywhere.core.sim.evaluate import EvalPlan, ObsSpec, ReplayPolicy, evaluate

    _, out, _ = pick
    src = open_dataset(out)
    table = evaluate(ReplayPolicy.factory(src), EvalPlan.from_dataset("PickCube-v1", src), ObsSpec.of_dataset(src))
    assert table.overall.success == table.overall.episodes == 2


@pytest.mark.parametrize("task", ["PickCube-v1", "StackCube-v1"])
def test_ten_demos_at_two_docks_times_two_placements_still_succeed(task, tmp_path):
    """10 expert demos augmented to 2 sampled docks x 2 sampled placements (the cubes moved up to 8 cm and
    +-45 deg), every output replayed in ManiSkill (``--validate sim``, state only): the task's own
    success for >= 95 % of them."""
    from dockanywhere.core.cli import main

    src, rep = _record(task, 10, tmp_path), tmp_path / "report.json"
    args = ["augment", str(src), "--docks", "2", "--placements", "2", "--seed", "0", "--scale-frames"]
    args += ["--validate", "sim", "--out", str(tmp_path / "aug.zarr"), "--report", str(rep), "--no-progress"]
    assert main(args) == 0
    report = json.loads(rep.read_text())
    sim = report["simulation"]
    # 40 requested; docks and placements that fail a check are refused before the simulator (StackCube:
    # a moved cube that would overlap the other one), and a source episode may run out of proposals
    assert sim["replayed"] >= 30, report["rejected"]
    assert sim["succeeded"] >= 0.95 * sim["replayed"], sim
    assert len(report["episodes"]) == sim["succeeded"]
    assert all(any(any(v) for v in e["placement"].values()) for e in report["episodes"])
