"""Segmentation on DemoGen's real demonstrations: the bounded refinement keeps the hand-made boundaries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.parsing.parse import ParseConfig, parse_episode
from dockanywhere.core.parsing.segments import SegmentConfig

REPO = Path(__file__).resolve().parents[3]
DEMOGEN = REPO / "data" / "demogen"  # the sample the project ships
SPECS = REPO / "tests" / "data" / "demogen"
# DemoGen's hand-made motion/skill boundaries (data/demogen/README.md)
HAND_MADE = {"mug": [0, 5, 39, 46], "flower": [0, 6, 68, 83], "egg": [0, 7]}


def _parsed(name: str, cfg: ParseConfig):
    src = open_dataset(DEMOGEN / f"{name}.zarr", load_description(SPECS / f"{name}.yaml"))
    return [parse_episode(src.episode(i), src.attrs, cfg) for i in range(src.num_episodes)]


@pytest.mark.parametrize("name", sorted(HAND_MADE))
def test_default_parse_matches_hand_made_boundaries(name):
    for p in _parsed(name, ParseConfig()):
        got = [s.start for s in p.segments]
        assert len(got) == len(HAND_MADE[name]), got
        assert np.abs(np.subtract(got, HAND_MADE[name])).max() <= 3, (got, HAND_MADE[name])


def test_refinement_only_moves_boundaries_over_alignment_above_the_target():
    """Flower's teleoperator turns the gripper in place above the flowers: those frames join the
    skill. Without turns in place (refinement limited to plain hovering) the boundary stays within
    ``refine_frames`` of the threshold rule's."""
    rule = _parsed("flower", ParseConfig(segments=SegmentConfig(fine_motion=False)))
    refined = _parsed("flower", ParseConfig())
    for r, f in zip(rule, refined, strict=True):
        assert r.segments[1].start - f.segments[1].start > 15  # the in-place turn before the grasp
    # a refinement radius of one threshold leaves no room above the target: the rule stands
    tight = _parsed("flower", ParseConfig(segments=SegmentConfig(refine_radius=1.0)))
    for r, t in zip(rule, tight, strict=True):
        assert abs(t.segments[1].start - r.segments[1].start) <= 2


def test_refine_options_are_validated():
    with pytest.raises(ValueError, match="refine_radius"):
        SegmentConfig(refine_radius=0.5)
    with pytest.raises(ValueError, match="refine_frames"):
        SegmentConfig(refine_frames=-1)


def test_an_episode_that_starts_near_its_target_gets_a_leading_motion(tmp_path):
    """Mug's demos cut to start inside their first skill (frame 6 of the skill from 5): frame 0
    becomes a one-frame leading motion, said in the notes, and the trimmed demos augment to new
    docks with that motion grown, their skills verbatim."""
    from dockanywhere.core.augment import AugmentConfig, augment
    from dockanywhere.core.dataset import DatasetWriter
    from dockanywhere.core.docks.proposals import SampleSpec

    src = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    trimmed = tmp_path / "trimmed.zarr"
    with DatasetWriter(trimmed, src.attrs) as w:
        for i in range(src.num_episodes):
            ep = src.episode(i)
            cut = {
                k: v[6:]
                for k, v in ep.written().items()
                if k in ("point_cloud", "state", "action") or k == "point_label" and v is not None
            }
            w.add_episode(**ep.written(**cut, source_episode=i))
    short = open_dataset(trimmed)
    for i in range(short.num_episodes):
        p = parse_episode(short.episode(i), short.attrs, ParseConfig())
        assert [(s.kind, s.start) for s in p.segments[:2]] == [("motion", 0), ("skill", 1)], p.segments
        assert any("one-frame leading motion" in n for n in p.notes), p.notes
    report = augment(
        short, tmp_path / "aug.zarr", AugmentConfig(sample=SampleSpec(count=2, seed=0)), progress=False
    ).to_json()
    assert len(report["episodes"]) == 2 * short.num_episodes, report["rejected"][:3]
    aug = open_dataset(tmp_path / "aug.zarr")
    for k, e in enumerate(report["episodes"]):
        motion, skill = e["segments"][:2]
        assert motion["output"][1] > 1  # the approach the new dock needs
        a, b = skill["output"]
        s0, s1 = skill["source"]
        np.testing.assert_array_equal(aug.episode(k).state[a:b], short.episode(e["source_episode"]).state[s0:s1])
