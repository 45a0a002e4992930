"""The augment report read back through its models: the same JSON, typed refusals, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from dockanywhere.core.cli import main
from dockanywhere.core.report import AugmentReport, parse_report
from dockanywhere.core.vocabulary import RefusalReason, SegmentKind

ROOT = Path(__file__).resolve().parents[2]
FLOWER = ROOT / "data" / "demogen" / "flower.zarr"
SPEC = Path(__file__).resolve().parents[1] / "data" / "demogen" / "flower.yaml"


@pytest.fixture(scope="module")
def flower_report(tmp_path_factory) -> Path:
    """Two source episodes with docks sampled far around (wide bearings, a small budget): some docks
    are refused and a source episode runs out of proposals."""
    tmp = tmp_path_factory.mktemp("flower")
    rep = tmp / "report.json"
    args = ["augment", str(FLOWER), "--describe", str(SPEC), "--docks", "3", "--budget", "5"]
    args += ["--bearing-deg=-60,60", "--episodes", "0,1", "--out", str(tmp / "out.zarr"), "--report", str(rep)]
    assert main([*args, "--no-progress", "--workers", "1"]) == 0
    return rep


def test_the_written_report_is_its_models_json(flower_report):
    text = flower_report.read_text()
    report = parse_report(flower_report)
    assert json.dumps(report.to_json(), indent=1) == text  # nothing added, dropped or reordered
    assert AugmentReport.model_validate_json(text) == report


def test_refusals_and_segments_are_typed(flower_report):
    report = parse_report(flower_report)
    assert report.episodes and report.rejected
    assert {r.reason for r in report.rejected} <= set(RefusalReason)
    spent = [r for r in report.rejected if r.reason == RefusalReason.BUDGET]
    assert spent and all(r.dock is None for r in spent)  # a budget refusal is about a source episode
    assert all(r.dock is not None for r in report.rejected if r.reason != RefusalReason.BUDGET)
    for ep in report.episodes:
        assert [s.kind for s in ep.segments][:2] == [SegmentKind.MOTION, SegmentKind.SKILL]
        assert ep.segments[-1].output[1] == ep.num_frames
    summary = report.summary()
    assert summary.episodes == len(report.episodes)
    assert summary.frames == report.episodes[-1].frames[1]
    assert summary.rejected == len(report.rejected) - len(spent)


def test_a_wrong_report_is_one_line_naming_the_field(flower_report, tmp_path, capsys):
    raw = json.loads(flower_report.read_text())
    del raw["episodes"][0]["frames"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"^report: episodes\.0\.frames: Field required"):
        parse_report(bad)
    assert main(["plot", str(bad), "--out", str(tmp_path / "map.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "episodes.0.frames" in err
    assert not (tmp_path / "map.png").exists()
