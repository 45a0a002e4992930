"""The source's own dock is a test the engine runs on itself: every shipped sample passes it and is
reproduced there, and a source that disagrees with the model corrects the model instead of being
refused everywhere."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from dockanywhere.core.augment import AugmentConfig, EpisodeAugmenter, robot_config_from_attrs
from dockanywhere.core.cli import main
from dockanywhere.core.dataset import DatasetWriter, load_description, open_dataset
from dockanywhere.core.docks.calibration import Calibration
from dockanywhere.core.docks.feasibility import Infeasible
from dockanywhere.core.robot import CollisionChecker, RobotModel
from dockanywhere.core.synthesis.actions import ActionConfig, generate_actions
from dockanywhere.core.timing import Timer
from dockanywhere.core.vocabulary import CheckOutcome, OwnDockCheck, RefusalReason

ROOT = Path(__file__).resolve().parents[3]
DEMOGEN, SPECS = ROOT / "data" / "demogen", ROOT / "tests" / "data" / "demogen"
PAIR = "panda_link5 / panda_rightfinger"
#: the source's own dock (0, 0, 0) and three docks a few cm / degrees from it
NEARBY = ["0,0,0", "0.02,0,0", "0,0.02,0.03", "-0.02,-0.01,-0.03"]


def run_augment(tmp_path: Path, source: Path, docks: list[str], *describe: str) -> dict:
    out, rep = tmp_path / "out.zarr", tmp_path / "report.json"
    flags = [f"--dock={d}" for d in docks]
    args = ["augment", str(source), *describe, *flags, "--out", str(out), "--report", str(rep), "--no-progress"]
    assert main([*args, "--overwrite"]) == 0
    return json.loads(rep.read_text())


@pytest.mark.parametrize("name", ["mug", "flower", "egg"])
def test_a_shipped_sample_passes_every_check_at_its_own_dock_and_is_reproduced_there(tmp_path, name):
    spec = SPECS / f"{name}.yaml"
    report = run_augment(tmp_path, DEMOGEN / f"{name}.zarr", ["0,0,0"], "--describe", str(spec))
    assert "warnings" not in report and not report["rejected"]
    for s in report["source_episodes"]:
        cal = s["calibration"]
        assert set(cal["checks"]) == {c.value for c in OwnDockCheck}
        # no camera attribute: visibility cannot be checked anywhere
        assert cal["checks"] == dict.fromkeys(cal["checks"], "passed") | {"visibility": "skipped"}
        assert cal["allowed_pairs"] == cal["corrections"] == cal["warnings"] == []
    src = open_dataset(DEMOGEN / f"{name}.zarr", load_description(spec))
    out = open_dataset(tmp_path / "out.zarr")
    assert out.num_episodes == src.num_episodes
    for i in range(out.num_episodes):
        o, s = out.episode(i), src.episode(out.source_episodes[i])
        assert report["episodes"][i]["segments"] == [
            {"kind": seg["kind"], "source": seg["source"], "output": seg["source"]}
            for seg in report["source_episodes"][out.source_episodes[i]]["segments"]
        ]
        np.testing.assert_allclose(o.state, s.state, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(o.action, s.action, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(o.point_cloud, s.point_cloud)


def folded_wrist_source(path: Path, joints: bool) -> Path:
    """DemoGen's flower, episode 0, as a contract-v1 Panda dataset with frames 24-36 of its first skill
    turned (about the tool centre point, so the parse is the same) to where the engine's IK folds the
    wrist onto the hand: joint 6 ramped to 0.1 rad, so the model's link-5 and finger spheres overlap.
    joints: record the joints of that folded branch (else the dataset has none)."""
    src = open_dataset(DEMOGEN / "flower.zarr", load_description(SPECS / "flower.yaml"))
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    ep, dock = src.episode(0), np.zeros(3)
    poses = ep.action_poses()
    q, _ = robot.ik_trajectory(poses, dock, robot.neutral)
    t = np.arange(24, 37)
    w = np.clip(1.6 * np.minimum(t - 23, 37 - t) / 6.5, 0.0, 1.0)  # a tent from 0 to 1 and back
    folded = q[t].copy()
    folded[:, 5] = (1 - w) * folded[:, 5] + w * 0.1
    poses[t, :3, :3] = robot.fk(folded, dock)[:, :3, :3]
    rows = {k: getattr(src.attrs, k).with_poses(getattr(ep, k), poses, src.attrs.rotation) for k in ("state", "action")}
    if joints:
        rows["joint_pos"] = robot.ik_trajectory(poses, dock, robot.neutral)[0].astype(np.float32)
    with DatasetWriter(path, src.attrs) as w_:
        w_.add_episode(**ep.written(**rows))
    return path


@pytest.fixture(scope="module", params=[False, True], ids=["no-joints", "recorded-joints"])
def folded(request, tmp_path_factory) -> tuple[Path, bool]:
    path = tmp_path_factory.mktemp("folded") / "folded.zarr"
    return folded_wrist_source(path, request.param), request.param


def test_the_folded_source_disagrees_with_the_engines_model(folded):
    """Without its calibration, the engine refuses the source at its own dock: the model's IK branch
    puts link 5 into the fingers where the demonstration was recorded."""
    path, _ = folded
    src = open_dataset(path)
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    aug = EpisodeAugmenter(src, 0, AugmentConfig(docks=((0.0, 0.0, 0.0),)), robot, Timer())
    checker = CollisionChecker(robot, aug.source_dock, aug.scene, margin=-0.01)
    dock = aug.source_dock
    with pytest.raises(Infeasible) as e:
        generate_actions(aug.parsed, robot, checker, dock, dock, ActionConfig(), joint_pos=aug.episode.joint_pos)
    assert e.value.reason == RefusalReason.COLLISION and f"self-collision {PAIR}" in e.value.detail


def test_the_folded_source_corrects_the_model_and_is_kept_at_and_near_its_dock(folded, tmp_path):
    path, joints = folded
    report = run_augment(tmp_path, path, NEARBY)
    assert not report["rejected"], report["rejected"]
    assert [e["dock"] for e in report["episodes"]] == [[float(v) for v in d.split(",")] for d in NEARBY]
    cal = report["source_episodes"][0]["calibration"]
    assert cal["checks"]["self_collision"] == "corrected"
    # one line per mismatch, naming the pair, in the report's warnings too
    assert any(PAIR in w for w in cal["warnings"])
    assert report["warnings"] == [f"source episode 0: {w}" for w in cal["warnings"]]
    if joints:  # the recorded joints are the source's: the pair touches there and is allowed
        assert ["panda_link5", "panda_rightfinger"] in cal["allowed_pairs"]
    else:  # another IK branch reaches the same poses without the overlap: the model's branch was wrong
        assert cal["allowed_pairs"] == [] and cal["checks"]["reachability"] == "passed"
        assert any("seeded from the source's own joints" in w for w in cal["warnings"])


def test_a_calibration_names_every_check():
    with pytest.raises(ValueError, match="no outcome for"):
        Calibration(0, {OwnDockCheck.REACHABILITY: CheckOutcome.PASSED})
    with pytest.raises(ValueError, match="two link names"):
        Calibration(0, dict.fromkeys(OwnDockCheck, "passed"), allowed_pairs=(("panda_link5",),))
    cal = Calibration(0, dict.fromkeys(OwnDockCheck, "passed"))
    refused = cal.at_own_dock(Infeasible(RefusalReason.VISIBILITY, "target visible 10% of its points"), True)
    assert refused.relaxed(OwnDockCheck.VISIBILITY) and "target visible 10%" in refused.warnings[0]
    assert cal.at_own_dock(None, False).checks[OwnDockCheck.VISIBILITY] == CheckOutcome.SKIPPED


def test_a_robot_mounted_elsewhere_relaxes_reachability_and_keeps_the_own_dock(tmp_path):
    """Egg described with the arm 42 cm behind where it was: the model reaches the source's poses only
    within 21 cm. The engine refuses every dock for it; calibrated, the IK tolerance is relaxed for the
    source with a warning naming a frame, and its own dock replays the source."""
    spec = yaml.safe_load((SPECS / "egg.yaml").read_text())
    spec["robot"]["mount"] = [-0.42, 0, 0, 0, 0, 0]
    (tmp_path / "egg.yaml").write_text(yaml.safe_dump(spec))
    src = open_dataset(DEMOGEN / "egg.zarr", load_description(tmp_path / "egg.yaml"))
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    aug = EpisodeAugmenter(src, 0, AugmentConfig(docks=((0.0, 0.0, 0.0),)), robot, Timer())
    dock = aug.source_dock
    with pytest.raises(Infeasible) as e:
        generate_actions(aug.parsed, robot, CollisionChecker(robot, dock, aug.scene), dock, dock, ActionConfig())
    assert e.value.reason == RefusalReason.REACHABILITY
    assert aug.calibration.checks[OwnDockCheck.REACHABILITY] == CheckOutcome.RELAXED
    report = run_augment(tmp_path, DEMOGEN / "egg.zarr", ["0,0,0"], "--describe", str(tmp_path / "egg.yaml"))
    assert len(report["episodes"]) == 3 and not report["rejected"]
    assert all(w.startswith("source episode ") and "reachability: frame " in w for w in report["warnings"])
