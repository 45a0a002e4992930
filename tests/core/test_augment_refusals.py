"""Episodes that cannot be augmented are refused with their reason, never half-made."""

from __future__ import annotations

from pathlib import Path

import pytest
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.parsing.parse import ParseConfig
from dockanywhere.core.parsing.segments import SegmentConfig
from dockanywhere.core.pipeline import AugmentConfig, AugmentError, augment
from dockanywhere.core.vocabulary import RefusalReason

DEMOGEN = Path(__file__).resolve().parents[2] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[1] / "data" / "demogen"


def test_docks_out_of_reach_are_refused_and_nothing_is_written(tmp_path):
    src = open_dataset(DEMOGEN / "egg.zarr", load_description(SPECS / "egg.yaml"))
    cfg = AugmentConfig(docks=((4.0, 0.0, 0.0), (0.0, -3.0, 1.0)))  # metres from the table
    rep = augment(src, tmp_path / "o.zarr", cfg, progress=False, allow_empty=True)
    assert rep["episodes"] == [] and rep["output"] is None
    assert {r["reason"] for r in rep["rejected"]} == {RefusalReason.REACHABILITY}
    assert len(rep["rejected"]) == 2 * src.num_episodes
    with pytest.raises(AugmentError):
        augment(src, tmp_path / "o.zarr", cfg, progress=False)
    assert not (tmp_path / "o.zarr").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no temporary folder left either


def test_an_episode_near_its_target_throughout_keeps_all_but_its_first_frame(tmp_path):
    src = open_dataset(DEMOGEN / "egg.zarr", load_description(SPECS / "egg.yaml"))
    # a 1.9 m threshold puts every frame near the target: one skill, after a one-frame leading motion
    cfg = AugmentConfig(sample=SampleSpec(count=2), parse=ParseConfig(segments=SegmentConfig(threshold=1.9)))
    rep = augment(src, tmp_path / "o.zarr", cfg, progress=False)
    for s in rep["source_episodes"]:
        assert [(x["kind"], x["source"]) for x in s["segments"]] == [("motion", [0, 1]), ("skill", [1, s["frames"]])]
    assert len(rep["episodes"]) == 2 * src.num_episodes, rep["rejected"][:3]
