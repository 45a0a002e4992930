"""A dock whose motion cannot cover its way in its frames is refused before planning, and only such a dock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dockanywhere.core.augment import AugmentConfig, augment
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.synthesis import actions
from dockanywhere.core.synthesis.actions import ActionConfig

DEMOGEN = Path(__file__).resolve().parents[3] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[2] / "data" / "demogen"


def test_the_reach_check_refuses_only_docks_the_step_check_refuses(tmp_path, monkeypatch):
    src = open_dataset(DEMOGEN / "flower.zarr", load_description(SPECS / "flower.yaml"))
    # a tight step limit: the short leading motion cannot follow the larger base moves
    cfg = AugmentConfig(
        sample=SampleSpec(count=3, seed=0),
        actions=ActionConfig(max_step_factor=1.3, grow_frames=False),  # held to the source's frame counts
        episodes=(0, 1),
    )
    early = augment(src, tmp_path / "early.zarr", cfg, progress=False, allow_empty=True).to_json()
    monkeypatch.setattr(actions, "_check_motion_reach", lambda *a, **k: None)
    late = augment(src, tmp_path / "late.zarr", cfg, progress=False, allow_empty=True).to_json()

    def docks(rep, key):
        return [(e["source_episode"], e["dock"]) for e in rep[key]]

    # the same docks accepted, the same refused: the check only refuses earlier
    assert docks(early, "episodes") == docks(late, "episodes")
    assert docks(early, "rejected") == docks(late, "rejected")
    before = [i for i, r in enumerate(early["rejected"]) if "would jump at least" in r["detail"]]
    assert before, "no dock was refused before planning"
    # where nothing else was wrong with the dock, planning paid for the same refusal
    assert any("would jump" in late["rejected"][i]["detail"] for i in before)


def test_grown_frames_take_the_docks_the_source_counts_refuse(tmp_path):
    """With ``grow_frames`` (the default) a dock refused for a jump at the source's frame counts is
    accepted with a longer leading motion whose steps stay within the limit; a dock accepted without
    it gives the same frame counts."""
    src = open_dataset(DEMOGEN / "flower.zarr", load_description(SPECS / "flower.yaml"))
    tight = ActionConfig(max_step_factor=1.3, grow_frames=False)
    sampled = augment(
        src,
        tmp_path / "sampled.zarr",
        AugmentConfig(sample=SampleSpec(count=3, seed=0), actions=tight, episodes=(0,)),
        progress=False,
        allow_empty=True,
    ).to_json()
    docks = tuple(tuple(r["dock"]) for r in sampled["episodes"] + sampled["rejected"] if r["dock"] is not None)

    def run(name, grow):
        cfg = AugmentConfig(docks=docks, actions=ActionConfig(max_step_factor=1.3, grow_frames=grow), episodes=(0,))
        return augment(src, tmp_path / f"{name}.zarr", cfg, progress=False, allow_empty=True).to_json()

    held, grown = run("held", False), run("grown", True)
    jumps = {tuple(r["dock"]) for r in held["rejected"] if "would jump" in r["detail"]}
    assert jumps, "no dock was refused for a jump at the source's frame counts"
    out = {tuple(e["dock"]): e for e in grown["episodes"]}
    assert jumps & set(out), "growing the motions took none of the refused docks"
    kept = {tuple(e["dock"]) for e in held["episodes"]}
    assert kept <= set(out)
    source = src.episode(0).state[:, :3]
    limit = 1.3 * np.linalg.norm(np.diff(source, axis=0), axis=1).max()
    aug = open_dataset(tmp_path / "grown.zarr")
    for k, e in enumerate(grown["episodes"]):
        first = e["segments"][0]
        n_src, n_out = first["source"][1] - first["source"][0], first["output"][1] - first["output"][0]
        assert n_out == n_src if tuple(e["dock"]) in kept else n_out > n_src, (e["dock"], n_src, n_out)
        assert np.linalg.norm(np.diff(aug.episode(k).state[:, :3], axis=0), axis=1).max() <= limit + 1e-5
