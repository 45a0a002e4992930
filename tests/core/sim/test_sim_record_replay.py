"""Record PickCube with the scripted expert, replay it, corrupt it, augment it, evaluate.

One env serves the whole module (start-up ~10 s); CPU rendering is ~0.1 s a step, so
the module runs in about two minutes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.augment import AugmentConfig, augment  # noqa: E402
from dockanywhere.core.dataset import copy_dataset, open_dataset  # noqa: E402
from dockanywhere.core.docks.proposals import SampleSpec  # noqa: E402
from dockanywhere.core.sim.envs import make_env  # noqa: E402
from dockanywhere.core.sim.evaluate import (  # noqa: E402
    EvalPlan,
    ObsSpec,
    ReplayPolicy,
    ScriptedPolicy,
    dataset_cases,
    evaluate,
)
from dockanywhere.core.sim.record import record  # noqa: E402
from dockanywhere.core.sim.replay import replay  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from dockanywhere.core.viz.episode_view import view_episode  # noqa: E402
from sim_helpers import shifted_actions  # noqa: E402

pytestmark = pytest.mark.slow
TASK = "PickCube-v1"
SHARED = Path(os.environ.get("DOCKANYWHERE_SHARED", Path(__file__).resolve().parents[4] / "shared"))


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK)
    yield e
    e.close()


@pytest.fixture(scope="module")
def ref_env():
    """The same env plus the 4x reference camera that replay measures accuracy against."""
    e = make_env(TASK, reference_scale=4)
    yield e
    e.close()


@pytest.fixture(scope="module")
def recorded(pick_cube):
    return pick_cube.path, pick_cube.summary


def test_recorded_dataset_follows_the_contract(recorded, env):
    out, summary = recorded
    assert summary["complete"] and summary["seeds"] == [0, 1]
    src = open_dataset(out)
    assert src.num_episodes == 2 and src.num_points == 1024 and src.channels == 3
    np.testing.assert_array_equal(src.env_seeds, [0, 1])
    np.testing.assert_allclose(src.base_poses, [[-0.615, 0, 0]] * 2)
    ep = src.episode(0)
    assert ep.joint_pos.shape == (ep.num_frames, 7) and ep.action.shape == (ep.num_frames, 10)
    assert {1, 2} <= set(np.unique(ep.point_label).tolist())
    assert src.attrs.robot.is_default and [o.to_dict() for o in src.attrs.objects] == [{"name": "cube", "label": 2}]
    assert src.attrs.camera is not None
    checker = SHARED / "tools" / "check_dataset.py"
    if checker.exists():
        res = subprocess.run([sys.executable, str(checker), str(out)], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout[-2000:]


def test_a_scene_solved_at_reset_is_passed_over(env, tmp_path):
    # PickCube's seed 8 draws its goal where the cube already lies: the task counts as solved
    # before the expert moves, so the demo would show no manipulation
    summary = record(TASK, 1, 8, tmp_path / "s8.zarr", env=env)
    assert summary["solved_at_reset_seeds"] == [8] and summary["seeds"] == [9] and summary["complete"]
    np.testing.assert_array_equal(open_dataset(tmp_path / "s8.zarr").env_seeds, [9])


def test_source_replay_succeeds_and_matches(recorded, env, tmp_path):
    out, _ = recorded
    rep = replay(out, TASK, tmp_path / "r.json", env=env)
    assert json.loads((tmp_path / "r.json").read_text())["overall"]["success"] == 2
    assert [e["success"] for e in rep["episodes"]] == [True, True]
    o = rep["overall"]
    assert o["accuracy_mm"]["all"]["median"] < 0.5 and o["chamfer_mm"]["all"]["median"] < 1.0
    assert max(e["state_pos_err_mm"]["max"] for e in rep["episodes"]) < 1.0


def test_actions_shifted_5cm_fail(recorded, env, tmp_path):
    out, _ = recorded
    bad = tmp_path / "bad.zarr"
    # the fingers close 5 cm above the cube
    copy_dataset(open_dataset(out), bad, change=lambda ep: {"action": shifted_actions(ep, (0.0, 0.0, 0.05))})
    rep = replay(bad, TASK, env=env, episodes=[0])
    assert rep["episodes"][0]["success"] is False


def test_augmented_docks_replay_successfully(recorded, env, tmp_path):
    out, _ = recorded
    cfg = AugmentConfig(sample=SampleSpec(count=2, seed=0), actions=ActionConfig(scale_frames=True), episodes=(0,))
    report = augment(open_dataset(out), tmp_path / "aug.zarr", cfg, progress=False).to_json()
    assert len(report["episodes"]) == 2
    rep = replay(tmp_path / "aug.zarr", TASK, env=env)
    assert [e["success"] for e in rep["episodes"]] == [True, True]
    docks = [e["dock"] for e in rep["episodes"]]
    assert all(np.linalg.norm(np.subtract(d[:2], (-0.615, 0.0))) > 0.02 or abs(d[2]) > 0.03 for d in docks)
    # objects are not edited before the grasp: their points match the render closely
    assert rep["overall"]["accuracy_mm"]["object"]["median"] < 2.0


def test_evaluate_scripted_and_replay_policies(recorded, env):
    table = evaluate(ScriptedPolicy, EvalPlan.at_docks(TASK, [(-0.58, -0.08, -0.3)], 1, 5), env=env)
    assert table.overall.model_dump() == {"success": 1, "episodes": 1, "rate": 1.0} and table.seeds == [5]
    out, _ = recorded
    src = open_dataset(out)
    cases = dataset_cases(src)
    assert cases == {(-0.615, 0.0, 0.0): [0, 1]}
    plan = EvalPlan.from_cases(TASK, {(-0.615, 0.0, 0.0): [1]})
    table = evaluate(ReplayPolicy.factory(src), plan, ObsSpec(src.attrs), env=env)
    assert table.docks[0].per_episode == [True]


def test_evaluate_records_its_first_rollout_for_the_viewer(recorded, env, tmp_path):
    out, _ = recorded
    src = open_dataset(out)
    dock = (-0.615, 0.0, 0.0)
    table = evaluate(
        ReplayPolicy.factory(src),
        EvalPlan.from_cases(TASK, {dock: [1]}),
        ObsSpec(src.attrs),
        env=env,
        record_rollout=tmp_path / "rollout.zarr",
    )
    ep, played = open_dataset(tmp_path / "rollout.zarr").episode(0), src.episode(1)
    assert table.rollout is not None
    steps = table.rollout.steps
    assert table.rollout.success and table.rollout.seed == 1
    assert ep.num_frames == steps <= played.num_frames and ep.env_seed == 1 and ep.base_pose.tolist() == list(dock)
    # the policy replayed episode 1 open loop: the rollout holds the actions it sent and what it saw
    np.testing.assert_array_equal(ep.action, played.action[:steps])
    np.testing.assert_allclose(ep.point_cloud[0], played.point_cloud[0], atol=1e-4)
    np.testing.assert_array_equal(ep.point_label[0], played.point_label[0])
    html = view_episode(tmp_path / "rollout.zarr", 0, tmp_path / "rollout.html").path.read_text()
    assert '"camera":{"eye"' in html  # the viewer starts from the dataset camera's viewpoint


def test_linkwise_editing_beats_the_rigid_edit(recorded, env, tmp_path):
    """With recorded joints (and, here, a camera: the arm is rendered from the robot model) the
    synthesized robot points sit much closer to what the simulator renders at the new dock than the
    paper's rigid edit puts them."""
    out, _ = recorded
    cfg = AugmentConfig(sample=SampleSpec(count=1, seed=3), actions=ActionConfig(scale_frames=True), episodes=(0,))
    src = open_dataset(out)
    augment(src, tmp_path / "linkwise.zarr", cfg, progress=False)
    rigid = tmp_path / "rigid.zarr"
    augment(_without_joints(src, tmp_path / "nojoints.zarr"), rigid, cfg, progress=False)
    errs = {}
    for name in ("linkwise", "rigid"):
        rep = replay(tmp_path / f"{name}.zarr", TASK, env=env)
        assert rep["overall"]["success"] == 1
        errs[name] = rep["overall"]["accuracy_mm"]["robot"]["median"]
    assert errs["linkwise"] < 0.7 * errs["rigid"], errs
    assert errs["linkwise"] < 8.0, errs


def _without_joints(src, path):
    copy_dataset(src, path, change=lambda ep: {"joint_pos": None})
    return open_dataset(path)


def test_reference_camera_sees_the_same_surfaces_denser(ref_env):
    from dockanywhere.core.dataset.clouds import Workspace
    from dockanywhere.core.sim.envs import REFERENCE_UID, reset
    from dockanywhere.core.sim.observe import full_cloud, label_lut
    from scipy.spatial import cKDTree

    obs, _ = reset(ref_env, 0, (-0.6, 0.05, 0.2))
    lut = label_lut(ref_env)
    cam, ref = full_cloud(obs, lut, Workspace()), full_cloud(obs, lut, Workspace(), REFERENCE_UID)
    assert len(ref.xyz) > 10 * len(cam.xyz)
    # every camera pixel lies on a surface the reference camera sees (mm depth quantisation aside)
    assert np.percentile(cKDTree(ref.xyz).query(cam.xyz)[0], 99) < 0.004
    assert set(np.unique(cam.label)) <= set(np.unique(ref.label))


def test_fidelity_targets_against_the_reference_render(recorded, ref_env, tmp_path):
    """Replaying the source gives the floors (Chamfer of two samplings that share no point; accuracy
    of exact pixels against the dense render); a link-wise augmented episode at a new dock stays
    under 3 mm. (Its Chamfer depends on how much of the arm's shoulder enters the crop at that dock,
    which the source never saw: the 1.5x-floor target is measured over the validation set by
    scripts/sim_validation.sh, not on one episode.)"""
    out, _ = recorded
    src = replay(out, TASK, env=ref_env, episodes=[0])["overall"]
    assert src["chamfer_mm"]["all"]["median"] < 1.0  # the very pixels the recorder sampled
    floor = src["chamfer_floor_mm"]["all"]["median"]
    assert 2.0 < floor < 10.0, floor
    assert src["accuracy_camera_mm"]["all"]["median"] < 0.5 and src["accuracy_mm"]["all"]["median"] < 2.0
    cfg = AugmentConfig(sample=SampleSpec(count=1, seed=3), actions=ActionConfig(scale_frames=True), episodes=(0,))
    augment(open_dataset(out), tmp_path / "aug.zarr", cfg, progress=False)
    rep = replay(tmp_path / "aug.zarr", TASK, env=ref_env)
    assert rep["reference_scale"] == 4 and rep["overall"]["success"] == 1
    aug = rep["overall"]
    assert aug["accuracy_mm"]["all"]["median"] < 3.0, aug["accuracy_mm"]
    # the dataset camera's own render is too sparse to tell: a pixel footprint is ~1 cm there
    assert aug["accuracy_camera_mm"]["all"]["median"] > aug["accuracy_mm"]["all"]["median"]
