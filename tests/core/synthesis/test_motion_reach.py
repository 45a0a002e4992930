"""A dock whose motion cannot cover its way in its frames is refused before planning, and only such a dock."""

from __future__ import annotations

from pathlib import Path

from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.pipeline import AugmentConfig, augment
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
    early = augment(src, tmp_path / "early.zarr", cfg, progress=False, allow_empty=True)
    monkeypatch.setattr(actions, "_check_motion_reach", lambda *a, **k: None)
    late = augment(src, tmp_path / "late.zarr", cfg, progress=False, allow_empty=True)

    def docks(rep, key):
        return [(e["source_episode"], e["dock"]) for e in rep[key]]

    # the same docks accepted, the same refused: the check only refuses earlier
    assert docks(early, "episodes") == docks(late, "episodes")
    assert docks(early, "rejected") == docks(late, "rejected")
    before = [i for i, r in enumerate(early["rejected"]) if "would jump at least" in r["detail"]]
    assert before, "no dock was refused before planning"
    # where nothing else was wrong with the dock, planning paid for the same refusal
    assert any("would jump" in late["rejected"][i]["detail"] for i in before)
