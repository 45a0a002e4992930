"""Merging docking runs that split the arms between them, on the committed cpu-scale results."""

from __future__ import annotations

import copy
import json
from pathlib import Path

from dockanywhere.core.cli import main
from dockanywhere.core.experiments.docking import ARMS
from dockanywhere.core.experiments.report import merge_results

RESULTS = Path(__file__).resolve().parents[3] / "docs" / "experiments" / "pickcube-cpu" / "results.json"


def _only(results: dict, arms: set[str]) -> dict:
    part = copy.deepcopy(results)
    part["rows"] = [r for r in part["rows"] if r["arm"] in arms]
    part["arms"] = {a: v for a, v in part["arms"].items() if a in arms}
    part["protocol"]["optimizer_steps"] = {a: v for a, v in part["protocol"]["optimizer_steps"].items() if a in arms}
    part["protocol"]["experiment"]["arms"] = [a for a in part["protocol"]["experiment"]["arms"] if a in arms]
    return part


def test_split_runs_merge_back_to_the_whole_table(tmp_path):
    whole = json.loads(RESULTS.read_text())
    a = _only(whole, {"dp3", "dp3+translation"})
    b = _only(whole, {"dp3+dockanywhere+placements", "dp3+dockanywhere"})
    # the second run ran its arms in another order: the merged table follows the experiment's order
    assert merge_results([b, a], ARMS) == whole

    files = []
    for i, part in enumerate((a, b)):
        files.append(tmp_path / f"r{i}.json")
        files[-1].write_text(json.dumps(part))
    assert main(["experiment", "merge", *map(str, files), "--out", str(tmp_path / "m")]) == 0
    assert json.loads((tmp_path / "m" / "results.json").read_text()) == whole
    assert "dp3+dockanywhere+placements" in (tmp_path / "m" / "results.md").read_text()
    assert (tmp_path / "m" / "success_vs_distance.png").stat().st_size > 10_000


def test_runs_of_other_experiments_or_repeated_arms_are_refused(tmp_path, capsys):
    whole = json.loads(RESULTS.read_text())
    a, b = _only(whole, {"dp3"}), _only(whole, {"dp3+translation"})
    b["protocol"]["unseen_docks"] = b["protocol"]["unseen_docks"][:2]
    files = [tmp_path / "a.json", tmp_path / "b.json", tmp_path / "a2.json"]
    for f, part in zip(files, (a, b, a), strict=True):
        f.write_text(json.dumps(part))
    assert main(["experiment", "merge", str(files[0]), str(files[1]), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another experiment" in err[0] and "unseen_docks" in err[0]
    assert main(["experiment", "merge", str(files[0]), str(files[2]), "--out", str(tmp_path / "m")]) == 2
    assert "arm 'dp3' is in more than one" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
