"""Merging docking runs split by arm and by train seed; cells and endpoints recomputed from the rows.

The results are built here as the experiment writes them (its protocol, dock plan and row keys), with
seeded random outcomes: no simulator needed.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from dockanywhere.core.cli import main
from dockanywhere.core.experiments.protocol import ARMS, NEAREST_KEYS, DockingExperiment, DockPlan, nearest_distances
from dockanywhere.core.experiments.report import merge_results, summarise

#: success probability per arm in the made-up results (so that E1 and E2 are not zero)
RATE = {
    "dp3": 0.2,
    "dp3+translation": 0.3,
    "dp3+dockanywhere": 0.5,
    "dp3+placements": 0.4,
    "dp3+dockanywhere+placements": 0.7,
}


def _results(train_seeds=(0, 1)) -> dict:
    exp = DockingExperiment.at_scale("cpu", near_docks=2, far_docks=2, demo_scenes=3, new_scenes=3)
    plan = DockPlan.draw(exp)
    scenes = [("demo", s) for s in range(3)] + [("new", s) for s in range(10_000, 10_003)]
    protocol = {
        "task": exp.task,
        "scale": exp.scale,
        "seed_range": exp.seed_range,
        "success": exp.success,
        "optimizer_steps": 100,
        **plan.describe(),
        "scenes": {"demo": [0, 1, 2], "new": [10_000, 10_001, 10_002], "near": []},
        "recorder": {"seeds": list(range(10)), "failed_seeds": [], "solved_at_reset_seeds": []},
        "bootstrap": {"resamples": 2000, "seed": 0},
        "experiment": exp.shared(),
    }
    rng = np.random.default_rng(7)
    near = nearest_distances(np.array([d for d, _ in plan.eval]), plan.trained)
    rows, models = [], []
    for arm in ARMS:
        for ts in train_seeds:
            models.append({"arm": arm, "train_seed": ts, "optimizer_steps": 100, "final_loss": 0.1})
            for i, (dock, cond) in enumerate(plan.eval):
                for scene, seed in scenes:
                    rows.append(
                        {
                            "task": exp.task,
                            "arm": arm,
                            "train_seed": ts,
                            "dock": list(dock),
                            "dock_condition": cond,
                            "scene": scene,
                            "env_seed": seed,
                            "success": bool(rng.uniform() < RATE[arm]),
                            "steps": int(rng.integers(20, 200)),
                            **dict(zip(NEAREST_KEYS, near[i].round(4).tolist(), strict=True)),
                        }
                    )
    arms = {a: {"episodes": 10 + 30 * (a != "dp3"), "frames": 600, "augment": None} for a in ARMS}
    return summarise({"protocol": protocol, "arms": arms, "models": models, "episodes": rows})


def _only(results: dict, arms: set[str], seeds: set[int]) -> dict:
    part = copy.deepcopy(results)
    keep = lambda r: r["arm"] in arms and r["train_seed"] in seeds  # noqa: E731
    part["episodes"] = [r for r in part["episodes"] if keep(r)]
    part["models"] = [m for m in part["models"] if keep(m)]
    part["arms"] = {a: v for a, v in part["arms"].items() if a in arms}
    return summarise(part)


def test_runs_split_by_arm_and_train_seed_merge_back_to_the_whole(tmp_path):
    whole = _results()
    parts = [
        _only(whole, {"dp3+dockanywhere", "dp3"}, {1}),  # out of order: the merge follows ARMS
        _only(whole, {"dp3", "dp3+dockanywhere"}, {0}),
        _only(whole, {"dp3+translation", "dp3+placements", "dp3+dockanywhere+placements"}, {0, 1}),
    ]
    # a part alone has its own (other) endpoints; the merge recomputes them from all the rows
    assert parts[0]["endpoints"]["E1"] != whole["endpoints"]["E1"] and parts[0]["endpoints"]["E2"] is None
    assert merge_results(parts) == whole

    files = []
    for i, part in enumerate(parts):
        files.append(tmp_path / f"r{i}.json")
        files[-1].write_text(json.dumps(part))
    assert main(["experiment", "merge", *map(str, files), "--out", str(tmp_path / "m")]) == 0
    merged = json.loads((tmp_path / "m" / "results.json").read_text())
    assert merged == json.loads(json.dumps(whole))
    md = (tmp_path / "m" / "results.md").read_text()
    assert "| dp3+placements | 0,1 |" in md and "**E1**" in md and "**E2**" in md and "bootstrap" in md
    assert (tmp_path / "m" / "success_vs_distance.png").stat().st_size > 10_000


def test_merged_cells_and_endpoints_are_the_rows_own():
    whole = _results()
    for c in whole["cells"]:
        sel = [
            r["success"]
            for r in whole["episodes"]
            if (r["arm"], r["dock_condition"], r["scene"]) == (c["arm"], c["dock_condition"], c["scene"])
        ]
        assert (c["successes"], c["episodes"]) == (sum(sel), len(sel))
    e1 = whole["endpoints"]["E1"]
    assert e1["cases"] == 4 * 3 and e1["per_train_seed"].keys() == {"0", "1"}
    assert e1["by_condition"]["unseen_near"]["cases"] == 2 * 3


def test_runs_of_other_experiments_or_repeated_models_are_refused(tmp_path, capsys):
    whole = _results()
    a, b = _only(whole, {"dp3"}, {0, 1}), _only(whole, {"dp3+dockanywhere"}, {0, 1})
    other = copy.deepcopy(b)
    other["protocol"]["seed_range"] = "final"
    other["protocol"]["train_docks"] = other["protocol"]["train_docks"][:2]
    again = _only(whole, {"dp3"}, {1})
    retrained = _only(whole, {"dp3+dockanywhere"}, {1})
    retrained["arms"]["dp3+dockanywhere"]["episodes"] += 1
    files = {}
    for name, part in {"a": a, "b": b, "other": other, "again": again, "retrained": retrained}.items():
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(part))
    out = tmp_path / "m"
    for pair, message in (
        (("a", "other"), "another experiment (protocol differs in seed_range, train_docks)"),
        (("a", "again"), "model 'dp3' seed 1 is in more than one"),
        (("b", "retrained"), "arm 'dp3+dockanywhere' was trained on other data"),
    ):
        assert main(["experiment", "merge", *(str(files[p]) for p in pair), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]
    (tmp_path / "old.json").write_text(json.dumps({"protocol": {}, "rows": []}))
    assert main(["experiment", "merge", str(files["a"]), str(tmp_path / "old.json"), "--out", str(out)]) == 2
    assert "not a docking experiment's results.json" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ValueError, match="no results"):
        merge_results([])
