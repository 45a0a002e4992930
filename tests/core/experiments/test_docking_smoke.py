"""``experiment docking --scale smoke``: the whole protocol (five arms, docks x scenes) runs on real
simulator data, and what results.json says can be recomputed from its episode rows."""

from __future__ import annotations

import itertools
import json
import time

import numpy as np
import pytest

pytest.importorskip("mani_skill", reason="the simulator is installed by scripts/setup_sim.sh")
pytestmark = pytest.mark.slow

ROW_KEYS = {
    "task",
    "arm",
    "train_seed",
    "dock",
    "dock_condition",
    "scene",
    "env_seed",
    "success",
    "steps",
    "nearest_dx_m",
    "nearest_dy_m",
    "nearest_dxy_m",
    "nearest_dyaw_deg",
}


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(c - h, 0.0), min(c + h, 1.0)


def _endpoint(rows: list[dict], arm: str, base: str, scene: str, boot: dict) -> tuple[float, list[float]]:
    """Mean over the shared unseen-dock cases of (arm's mean over train seeds - base's), and its
    percentile bootstrap over the cases."""
    succ: dict[tuple, dict[str, list[bool]]] = {}
    for r in rows:
        if r["dock_condition"] != "source" and r["scene"] == scene:
            succ.setdefault((*r["dock"], r["env_seed"]), {}).setdefault(r["arm"], []).append(r["success"])
    d = np.array([np.mean(v[arm]) - np.mean(v[base]) for _, v in sorted(succ.items()) if arm in v and base in v])
    rng = np.random.default_rng(boot["seed"])
    means = d[rng.integers(0, len(d), size=(boot["resamples"], len(d)))].mean(axis=1)
    return float(d.mean()), list(np.percentile(means, [2.5, 97.5]))


def test_smoke_experiment_follows_the_protocol(tmp_path):
    from dockanywhere.core.cli import main
    from dockanywhere.core.dataset import open_dataset
    from dockanywhere.core.experiments.protocol import ARMS, DOCK_CONDITIONS, ENDPOINTS, SCENES

    out = tmp_path / "exp"
    t0 = time.perf_counter()
    assert main(["experiment", "docking", "--scale", "smoke", "--out", str(out), "--no-progress"]) == 0
    first_s = time.perf_counter() - t0
    res = json.loads((out / "results.json").read_text())
    p, rows = res["protocol"], res["episodes"]
    assert p["seed_range"] == "dev" and p["success"] == "lift" and p["scale"] == "smoke"
    assert rows and all(set(r) == ROW_KEYS for r in rows)
    # every (arm, dock condition, scene) cell, every dock on every scene
    assert {(r["arm"], r["dock_condition"], r["scene"]) for r in rows} == set(
        itertools.product(ARMS, DOCK_CONDITIONS, SCENES)
    )
    assert len(rows) == len(ARMS) * len(p["eval_docks"]) * (1 + 1 + 1)
    # the same number of updates for every model, whatever the size of its data
    assert len(res["models"]) == len(ARMS)
    assert {m["optimizer_steps"] for m in res["models"]} == {p["optimizer_steps"]} == {20}
    # demo scenes are the recorded seeds; new ones were never tried by the recorder; unseen docks never trained
    assert set(p["scenes"]["demo"]) <= set(p["recorder"]["seeds"])
    tried = {s for k in ("seeds", "failed_seeds", "solved_at_reset_seeds") for s in p["recorder"][k]}
    assert p["scenes"]["new"] == [10_000] and not tried & set(p["scenes"]["new"])
    conds = {tuple(d["dock"]): d["dock_condition"] for d in p["eval_docks"]}
    assert all(conds[tuple(r["dock"])] == r["dock_condition"] for r in rows)
    train = np.asarray(p["train_docks"])
    for d, c in conds.items():
        assert (c == "source") == (d == tuple(p["source_dock"]))
        assert c == "source" or np.min(np.abs(train - d).sum(axis=1)) > 1e-3
    # cells: counts and Wilson intervals from the rows
    for c in res["cells"]:
        ok = [
            r["success"]
            for r in rows
            if (r["arm"], r["dock_condition"], r["scene"]) == tuple(c[k] for k in ("arm", "dock_condition", "scene"))
        ]
        assert (c["successes"], c["episodes"]) == (sum(ok), len(ok))
        assert c["wilson95"] == pytest.approx(_wilson(sum(ok), len(ok)), abs=1e-4)
    # E1 and E2 from the rows
    for name, (arm, base, scene) in ENDPOINTS.items():
        diff, ci = _endpoint(rows, arm, base, scene, p["bootstrap"])
        e = res["endpoints"][name]
        assert e["cases"] == 2 and e["difference"] == pytest.approx(diff, abs=1e-4)
        assert e["bootstrap95"] == pytest.approx(ci, abs=1e-4)
    _check_training_data(out, open_dataset, p)
    md = (out / "results.md").read_text()
    assert "| dp3+placements |" in md and "**E1**" in md and "**E2**" in md and "Seed range: `dev`" in md
    assert (out / "success_vs_distance.png").read_bytes()[:4] == b"\x89PNG"

    # a second run reuses every finished step: nothing is recorded, augmented, trained or evaluated again
    stamps = {
        f: f.stat().st_mtime_ns for f in (*out.glob("evals/*.json"), *out.glob("data/*.json"), out / "source.json")
    }
    t0 = time.perf_counter()
    assert main(["experiment", "docking", "--scale", "smoke", "--out", str(out), "--no-progress"]) == 0
    again_s = time.perf_counter() - t0
    assert {f: f.stat().st_mtime_ns for f in stamps} == stamps
    assert json.loads((out / "results.json").read_text()) == res
    print(f"smoke experiment: {first_s:.0f} s, again {again_s:.0f} s")


def _check_training_data(out, open_dataset, p: dict) -> None:
    """Translation: the train docks' positions with the source's heading; the placements control: the
    source dock with objects moved, as many episodes as docks x placements; that arm: train docks, moved."""
    data = {
        a: open_dataset(out / "data" / f"{a}.zarr")
        for a in ("dp3", "dp3+translation", "dp3+placements", "dp3+dockanywhere+placements")
    }
    n_src = data["dp3"].num_episodes
    trans = data["dp3+translation"].base_poses[n_src:]
    if len(trans):
        np.testing.assert_allclose(trans[:, 2], p["source_dock"][2])
        train_xy = np.asarray(p["train_docks"])[:, :2]
        assert np.abs(trans[:, None, :2] - train_xy[None]).sum(axis=2).min(axis=1).max() < 1e-6
    control = data["dp3+placements"]
    np.testing.assert_allclose(control.base_poses, np.broadcast_to(p["source_dock"], control.base_poses.shape))
    if control.num_episodes > n_src:
        assert not np.allclose(control.object_transforms[n_src:], np.eye(4))
    placed = data["dp3+dockanywhere+placements"]
    if placed.num_episodes > n_src:
        assert not np.allclose(placed.object_transforms[n_src:], np.eye(4))
        docks = {tuple(np.round(d, 4)) for d in placed.base_poses[n_src:]}
        assert docks <= {tuple(d) for d in p["train_docks"]}
    exp = p["experiment"]
    asked = n_src * exp["train_docks"] * exp["placements"]
    arms = json.loads((out / "results.json").read_text())["arms"]
    assert (
        arms["dp3+placements"]["augment"]["requested"]
        == arms["dp3+dockanywhere+placements"]["augment"]["requested"]
        == asked
    )
