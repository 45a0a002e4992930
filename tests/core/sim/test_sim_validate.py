"""``validate: sim``: augmented PickCube episodes replayed in ManiSkill, only the successes kept.

Two expert episodes are recorded (rendered: ~0.1 s a step), augmented to two sampled docks each,
then validated in a ``state`` env (nothing rendered: a few ms a step). Corrupted copies, whose
actions close the gripper 5 cm above the cube, must be rejected with reason ``simulation``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.augment import AugmentConfig, AugmentError, augment  # noqa: E402
from dockanywhere.core.cli import main  # noqa: E402
from dockanywhere.core.dataset import copy_dataset, open_dataset  # noqa: E402
from dockanywhere.core.docks.proposals import SampleSpec  # noqa: E402
from dockanywhere.core.sim.envs import make_env  # noqa: E402
from dockanywhere.core.sim.validate import OBS_STATE, keep_successes  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from sim_helpers import shifted_actions  # noqa: E402

pytestmark = pytest.mark.slow
TASK = "PickCube-v1"
UP_5CM = (0.0, 0.0, 0.05)  # the fingers close 5 cm above the cube


@pytest.fixture(scope="module")
def recorded(pick_cube) -> Path:
    assert pick_cube.summary["complete"]
    return pick_cube.path


@pytest.fixture(scope="module")
def augmented(recorded, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("aug") / "aug.zarr"
    cfg = AugmentConfig(sample=SampleSpec(count=2, seed=0), actions=ActionConfig(scale_frames=True))
    report = augment(open_dataset(recorded), out, cfg, progress=False).to_json()
    assert len(report["episodes"]) == 4, report["rejected"]
    return out, report


@pytest.fixture(scope="module")
def state_env():
    e = make_env(TASK, obs_mode=OBS_STATE)
    yield e
    e.close()


def _shifted_copy(src_path: Path, out: Path, shift, which=None, seeds: bool = True) -> Path:
    """A copy of ``src_path`` whose episodes in ``which`` (default all) have their action targets
    moved by ``shift`` (world m); seeds=False drops meta/env_seed."""

    def change(ep) -> dict:
        moved = {"action": shifted_actions(ep, shift)} if which is None or ep.index in which else {}
        return moved | ({} if seeds else {"env_seed": None})

    copy_dataset(open_dataset(src_path), out, change=change)
    return out


def _frames_match(report: dict, path: Path) -> None:
    ds = open_dataset(path)
    assert [e["frames"] for e in report["episodes"]] == [list(ds.frames(i)) for i in range(ds.num_episodes)]
    assert report["episodes"][-1]["frames"][1] == ds.num_frames


def test_successful_episodes_are_kept_unchanged(augmented, state_env, tmp_path):
    path, report = augmented
    out = tmp_path / "kept.zarr"
    rep = keep_successes(path, report, TASK, out, env=state_env, progress=False)
    assert rep["simulation"] == {"task": TASK, "replayed": 4, "succeeded": 4}
    assert rep["feasibility"]["simulation"] == "replayed in PickCube-v1: 4 of 4 succeeded"
    assert rep["output"] == str(out) and not any(r["reason"] == "simulation" for r in rep["rejected"])
    assert all(e["checks"]["simulation"].startswith("succeeded at frame") for e in rep["episodes"])
    _frames_match(rep, out)
    a, b = open_dataset(path), open_dataset(out)
    np.testing.assert_array_equal(a.env_seeds, b.env_seeds)
    np.testing.assert_array_equal(a.base_poses, b.base_poses)
    for i in range(a.num_episodes):
        ea, eb = a.episode(i), b.episode(i)
        np.testing.assert_array_equal(ea.action, eb.action)
        np.testing.assert_array_equal(ea.point_cloud, eb.point_cloud)
        np.testing.assert_array_equal(ea.joint_pos, eb.joint_pos)
        assert ea.source_episode == eb.source_episode
    assert report["episodes"][1]["frames"][0] > 0 and "simulation" not in report.get("feasibility", {}), (
        "the input report must not be modified"
    )


def test_failures_are_rejected_and_the_rest_renumbered(augmented, state_env, tmp_path):
    path, report = augmented
    mixed = _shifted_copy(path, tmp_path / "mixed.zarr", UP_5CM, which={0, 2})
    rep = keep_successes(mixed, report, TASK, tmp_path / "kept.zarr", env=state_env, progress=False)
    assert [e["dock"] for e in rep["episodes"]] == [report["episodes"][i]["dock"] for i in (1, 3)]
    _frames_match(rep, tmp_path / "kept.zarr")
    assert rep["episodes"][0]["frames"][0] == 0
    sim = [r for r in rep["rejected"] if r["reason"] == "simulation"]
    assert [(r["source_episode"], r["dock"]) for r in sim] == [
        (report["episodes"][i]["source_episode"], report["episodes"][i]["dock"]) for i in (0, 2)
    ]
    assert all(r["detail"].startswith("replayed in PickCube-v1 at its dock: the task did not succeed in ") for r in sim)
    assert rep["feasibility"]["simulation"] == "replayed in PickCube-v1: 2 of 4 succeeded"


def test_nothing_succeeds(augmented, state_env, tmp_path):
    path, report = augmented
    bad = _shifted_copy(path, tmp_path / "bad.zarr", UP_5CM)
    out = tmp_path / "kept.zarr"
    with pytest.raises(AugmentError, match=r"no episode succeeded in simulation \(replayed in PickCube-v1: 0 of 4"):
        keep_successes(bad, report, TASK, out, env=state_env, progress=False)
    rep = keep_successes(bad, report, TASK, out, env=state_env, progress=False, allow_empty=True)
    assert rep["output"] is None and rep["episodes"] == []
    assert [r["reason"] for r in rep["rejected"]].count("simulation") == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.zarr"], "nothing written, no partial left"


def test_bad_inputs_name_the_problem(augmented, tmp_path):
    path, report = augmented
    unseeded = _shifted_copy(path, tmp_path / "unseeded.zarr", (0.0, 0.0, 0.0), seeds=False)
    with pytest.raises(ValueError, match="episode 0 .* no meta/env_seed"):
        keep_successes(unseeded, report, TASK, tmp_path / "x.zarr", progress=False)
    with pytest.raises(ValueError, match="the report lists 3 episodes"):
        keep_successes(path, report | {"episodes": report["episodes"][:3]}, TASK, tmp_path / "x.zarr")
    with pytest.raises(ValueError, match="unknown task 'Doom-v1'"):
        keep_successes(path, report, "Doom-v1", tmp_path / "x.zarr")
    assert not (tmp_path / "x.zarr").exists()


def test_cli_augment_with_validation(recorded, tmp_path, capsys):
    out, rep_path = tmp_path / "out.zarr", tmp_path / "report.json"
    rc = main(
        [
            "augment",
            str(recorded),
            "--docks",
            "2",
            "--seed",
            "0",
            "--scale-frames",
            "--validate",
            "sim",
            "--out",
            str(out),
            "--report",
            str(rep_path),
            "--no-progress",
            "--workers",
            "1",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    rep = json.loads(rep_path.read_text())
    assert rep["feasibility"]["simulation"].startswith("replayed in PickCube-v1: ")  # the task came from the source
    assert rep["output"] == str(out) and rep["simulation"]["succeeded"] == len(rep["episodes"]) > 0
    _frames_match(rep, out)
    assert "failed in simulation" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.zarr", "report.json"], "the unvalidated copy is gone"
    rc = main(["augment", str(recorded), "--docks", "1", "--validate", "sim", "--out", str(out)])
    assert rc == 2 and "already exists" in capsys.readouterr().err
