"""The job's progress callback counts proposals even when no progress bar is shown (the service's case)."""

from __future__ import annotations

from pathlib import Path

from dockanywhere.core.augment import AugmentConfig, augment
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec

DEMOGEN = Path(__file__).resolve().parents[3] / "data" / "demogen"  # the sample the project ships
SPECS = Path(__file__).resolve().parents[2] / "data" / "demogen"


def test_progress_without_a_bar_rises_to_one(tmp_path):
    source = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    cfg = AugmentConfig(sample=SampleSpec(count=3, seed=0), episodes=(1,))
    seen: list[float] = []
    augment(source, tmp_path / "out.zarr", cfg, progress=False, on_progress=lambda f, stage: seen.append(f))
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(set(seen)) > 2, seen
