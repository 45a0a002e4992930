"""Robot-points fidelity at the source's own dock: the sampling floor, the choice of the default mode,
a recording that keeps its rendered points and the same recording told of a camera it was not seen
from, which falls back to link-wise points with a warning."""

from __future__ import annotations

import json
import math

import fpsample
import numpy as np
import pytest
import zarr
from dockanywhere.core.augment.fidelity import choose_mode, sampling_floor_m
from dockanywhere.core.dataset import copy_dataset, open_dataset
from dockanywhere.core.neighbours import chamfer_m
from dockanywhere.core.report import GroupFidelity
from dockanywhere.core.vocabulary import RobotPoints


def _surface(kind: str, rng: np.random.Generator, m: int = 30000) -> np.ndarray:
    if kind == "plane":
        return np.c_[rng.uniform(0, 0.2, m), rng.uniform(0, 0.1, m), np.zeros(m)]
    v = rng.normal(size=(m, 3))
    return 0.05 * v / np.linalg.norm(v, axis=1, keepdims=True)


def _fps_from(points: np.ndarray, n: int, start: int) -> np.ndarray:
    """``n`` points of ``points`` by farthest point sampling from index ``start`` (as the recorder samples)."""
    return points[fpsample.bucket_fps_kdline_sampling(points.astype(np.float32), n, h=5, start_idx=start)]


@pytest.mark.parametrize("kind", ["plane", "sphere"])
@pytest.mark.parametrize("n", [100, 400])
def test_the_floor_reads_what_two_samplings_of_the_surface_read(kind, n):
    rng = np.random.default_rng(7)
    dense = _surface(kind, rng)
    sample = _fps_from(dense, n, 0)
    truth = np.median([chamfer_m(sample, _fps_from(dense, n, int(s))) for s in rng.integers(1, len(dense), 4)])
    # the scale was measured at 2.3-2.5 over planes, spheres and cylinders of 64-600 points
    assert 0.8 <= sampling_floor_m(sample) / truth <= 1.2


def test_no_floor_from_a_handful_of_points():
    assert math.isnan(sampling_floor_m(np.zeros((40, 3))))  # one distinct point, repeated
    assert math.isnan(sampling_floor_m(np.random.default_rng(0).normal(size=(20, 3))))


def _g(ratio: float | None, empty: float = 0.0) -> GroupFidelity:
    return GroupFidelity(chamfer_mm=None if ratio is None else 4 * ratio, floor_mm=4.0, ratio=ratio, empty=empty)


def test_the_default_is_rendered_only_within_the_limit_and_never_empty():
    def modes(robot: GroupFidelity) -> dict:
        return {
            RobotPoints.RIGID: {"robot": _g(0)},
            RobotPoints.LINKWISE: {"robot": _g(0)},
            RobotPoints.RENDERED: {"robot": robot},
        }

    assert choose_mode(modes(_g(1.1)), None)[0] == RobotPoints.RENDERED
    mode, why = choose_mode(modes(_g(1.5)), None)
    assert mode == RobotPoints.LINKWISE and "1.50x the sampling floor" in why
    mode, why = choose_mode(modes(_g(1.0, empty=0.25)), None)
    assert mode == RobotPoints.LINKWISE and "25% of the frames" in why
    assert choose_mode(modes(_g(1.5)), RobotPoints.RENDERED) == (RobotPoints.RENDERED, "rendered: asked for")
    assert choose_mode({RobotPoints.RIGID: {"robot": _g(0)}}, None)[0] == RobotPoints.RIGID


@pytest.mark.slow
def test_a_recording_keeps_rendered_points_and_a_camera_it_was_not_seen_from_gets_linkwise(pick_cube, tmp_path):
    pytest.importorskip("mani_skill")
    from dockanywhere.core.augment.measure import measure_fidelity
    from dockanywhere.core.cli import main

    own = measure_fidelity(open_dataset(pick_cube.path), progress=False)
    for row in own["episodes"]:
        f = row["fidelity"]
        assert f["chosen"] == "rendered" and f["modes"]["rendered"]["robot"]["ratio"] <= 1.2, f
        assert f["modes"]["linkwise"]["robot"]["ratio"] < 0.1 and f["modes"]["rendered"]["robot"]["empty"] == 0

    # the same recording, its camera attribute turned half way round the table: the robot model is
    # rendered from the other side, so its points are the arm's back and the source's are its front
    moved = tmp_path / "moved.zarr"
    copy_dataset(open_dataset(pick_cube.path), moved)
    g = zarr.open_group(str(moved), mode="r+")
    attr = json.loads(json.dumps(dict(g.attrs["dockanywhere"])))
    turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    attr["camera"]["extrinsic"] = (turn @ np.asarray(attr["camera"]["extrinsic"])).tolist()
    g.attrs["dockanywhere"] = attr
    dock = ",".join(repr(float(v)) for v in open_dataset(moved).base_poses[0])
    base = ["augment", str(moved), f"--dock={dock}", "--episodes", "0", "--no-progress", "--workers", "1"]
    assert main([*base, "--out", str(tmp_path / "a.zarr"), "--report", str(tmp_path / "a.json")]) == 0
    rep = json.loads((tmp_path / "a.json").read_text())
    f = rep["source_episodes"][0]["fidelity"]
    assert f["chosen"] == "linkwise" and f["modes"]["rendered"]["robot"]["ratio"] > 1.2 and not f["asked"], f
    assert [e["robot_points"] for e in rep["episodes"]] == ["linkwise"]
    assert any("robot points linkwise: rendered gives" in w for w in rep["warnings"]), rep.get("warnings")
    # asked for, rendered is kept (and said to be asked for), without a warning
    asked = [
        *base,
        "--robot-points",
        "rendered",
        "--out",
        str(tmp_path / "b.zarr"),
        "--report",
        str(tmp_path / "b.json"),
    ]
    assert main(asked) == 0
    rep = json.loads((tmp_path / "b.json").read_text())
    assert rep["source_episodes"][0]["fidelity"]["asked"] and rep["episodes"][0]["robot_points"] == "rendered"
    assert not any("robot points" in w for w in rep.get("warnings", []))
