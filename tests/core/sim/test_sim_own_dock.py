"""A simulator-recorded source (joints, camera, rendered robot points) passes every check at its own
dock, visibility included, and is accepted there."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.cli import main  # noqa: E402
from dockanywhere.core.dataset import open_dataset  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recorded(pick_cube) -> Path:
    return pick_cube.path


def test_a_recorded_source_is_accepted_at_its_own_dock(recorded, tmp_path):
    src = open_dataset(recorded)
    dock = ",".join(repr(float(v)) for v in src.base_poses[0])
    assert np.all(src.base_poses == src.base_poses[0])  # one dock for both episodes
    out, rep = tmp_path / "out.zarr", tmp_path / "report.json"
    args = ["augment", str(recorded), f"--dock={dock}", "--out", str(out), "--report", str(rep), "--no-progress"]
    # one process: this one has the simulator loaded, and a fork of it hangs
    assert main([*args, "--workers", "1"]) == 0
    report = json.loads(rep.read_text())
    assert not report["rejected"] and len(report["episodes"]) == src.num_episodes
    assert "warnings" not in report
    for s in report["source_episodes"]:
        assert s["calibration"]["checks"] == {
            "reachability": "passed",
            "self_collision": "passed",
            "scene_collision": "passed",
            "planning": "passed",
            "visibility": "passed",
        }
        assert s["calibration"]["allowed_pairs"] == []
    res = open_dataset(out)
    for i, ep in enumerate(report["episodes"]):
        assert ep["robot_points"] == "rendered" and ep["checks"]["visibility"]["new"] > 0
        # the source's own dock replays the source: its commands, not a replanned path
        np.testing.assert_array_equal(res.episode(i).action, src.episode(ep["source_episode"]).action)
