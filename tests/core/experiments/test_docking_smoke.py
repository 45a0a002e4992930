"""``experiment docking --scale smoke``: every step runs on real simulator data (minutes on 2 cores)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mani_skill", reason="the simulator is installed by scripts/setup_sim.sh")
pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore::DeprecationWarning")]


def test_smoke_experiment_writes_the_table(tmp_path):
    from dockanywhere.core.cli import main
    from dockanywhere.core.dataset import open_dataset

    out = tmp_path / "exp"
    assert main(["experiment", "docking", "--scale", "smoke", "--out", str(out), "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["arms"]) == ["DP3", "DP3 + DockAnywhere"]
    src, aug = open_dataset(out / "source.zarr"), open_dataset(out / "augmented.zarr")
    both = open_dataset(out / "source_plus_augmented.zarr")
    assert both.num_episodes == src.num_episodes + aug.num_episodes
    assert res["arms"]["DP3"]["train"]["episodes"] == src.num_episodes
    assert res["arms"]["DP3 + DockAnywhere"]["train"]["episodes"] == both.num_episodes
    # evaluation docks: the source dock, then docks the augmentation never produced
    docks = np.asarray(res["docks"])
    np.testing.assert_allclose(docks[0], src.base_poses[0])
    train_docks = aug.base_poses
    for d in docks[1:]:
        assert np.min(np.abs(train_docks - d).sum(axis=1)) > 1e-3
    for arm in res["arms"].values():
        table = arm["eval"]
        assert [r["dock"] for r in table["docks"]] == res["docks"] and table["overall"]["episodes"] == len(docks)
        assert table["seeds"] == [1000]  # evaluation scenes are not the training seeds
    md = (out / "results.md").read_text()
    assert "| **all docks** |" in md and "DP3 + DockAnywhere" in md
    assert (out / "success_vs_distance.png").read_bytes()[:4] == b"\x89PNG"


def test_train_scenes_evaluate_on_the_recorded_seeds(tmp_path):
    """--eval-scenes train: every dock is tried on the source demos' own scenes (only the dock changes)."""
    from dockanywhere.core.cli import main

    out = tmp_path / "exp"
    assert main(["experiment", "docking", "--scale", "smoke", "--eval-scenes", "train", "--out", str(out),
                 "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    seeds = res["recorded"]["seeds"][:1]
    assert all(arm["eval"]["seeds"] == seeds for arm in res["arms"].values())
    assert f"train scenes (seeds {seeds})" in (out / "results.md").read_text()


def test_unknown_eval_scenes_is_refused():
    from dockanywhere.core.experiments.docking import DockingExperiment

    with pytest.raises(ValueError, match="eval_scenes"):
        DockingExperiment.at_scale("smoke", eval_scenes="both")
