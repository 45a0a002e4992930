"""Episodes that cannot be augmented are refused with their reason, never half-made."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dockanywhere.core.augment import AugmentConfig, AugmentError, augment
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.parsing.parse import ParseConfig
from dockanywhere.core.parsing.segments import SegmentConfig
from dockanywhere.core.vocabulary import RefusalReason

DEMOGEN = Path(__file__).resolve().parents[2] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[1] / "data" / "demogen"


def test_docks_out_of_reach_are_refused_and_nothing_is_written(tmp_path):
    src = open_dataset(DEMOGEN / "egg.zarr", load_description(SPECS / "egg.yaml"))
    cfg = AugmentConfig(docks=((4.0, 0.0, 0.0), (0.0, -3.0, 1.0)))  # metres from the table
    rep = augment(src, tmp_path / "o.zarr", cfg, progress=False, allow_empty=True).to_json()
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
    rep = augment(src, tmp_path / "o.zarr", cfg, progress=False).to_json()
    for s in rep["source_episodes"]:
        assert [(x["kind"], x["source"]) for x in s["segments"]] == [("motion", [0, 1]), ("skill", [1, s["frames"]])]
    assert len(rep["episodes"]) == 2 * src.num_episodes, rep["rejected"][:3]


def test_placements_are_refused_for_an_episode_that_hides_an_object(tmp_path):
    """An object of the attribute with no point in an episode's first frame (a cube hidden behind
    the arm) cannot be moved consistently: the simulator would move it and the dataset's points and
    the skills that handle it would not follow. Such an episode is refused whole, up front."""
    import dataclasses

    from dockanywhere.core.dataset import DatasetWriter, ObjectSpec
    from dockanywhere.core.docks.placements import PlacementSpec
    from dockanywhere.core.parsing.parse import parse_episode

    src = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    # the mug sample with its own parse as point labels (its two objects are 2 and 3), and a third
    # object (label 4: a few of object 3's points) that only the last episode shows
    objects = (ObjectSpec("mug", label=2), ObjectSpec("plate", label=3), ObjectSpec("cup", label=4))
    labelled = tmp_path / "labelled.zarr"
    with DatasetWriter(labelled, dataclasses.replace(src.attrs, objects=objects)) as w:
        for i in range(src.num_episodes):
            ep = src.episode(i)
            labels = parse_episode(ep, src.attrs, ParseConfig()).masks.labels.copy()
            if i == src.num_episodes - 1:
                cup = np.flatnonzero(labels[0] == 3)[:8]
                labels[:, cup] = np.where(labels[:, cup] == 3, 4, labels[:, cup])
            w.add_episode(**ep.written(point_label=labels))
    cfg = AugmentConfig(sample=SampleSpec(count=1), placements=PlacementSpec(count=1, xy_m=0.02, yaw_deg=10))
    rep = augment(open_dataset(labelled), tmp_path / "o.zarr", cfg, progress=False, allow_empty=True).to_json()
    whole = {r["source_episode"]: r for r in rep["rejected"] if r["dock"] is None}
    hidden = set(range(src.num_episodes - 1))
    assert set(whole) >= hidden, rep["rejected"]
    for i in hidden:
        assert whole[i]["reason"] == RefusalReason.PLACEMENT and "cup is not in the first frame" in whole[i]["detail"]
    assert {e["source_episode"] for e in rep["episodes"]} <= {src.num_episodes - 1}
