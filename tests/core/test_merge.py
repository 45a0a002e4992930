"""A job run in parts (one per source episode) and merged equals one whole run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from dockanywhere.core.augment import AugmentConfig, AugmentError, augment
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.merge import merge_parts, merge_reports
from dockanywhere.core.report import AugmentReport

DEMOGEN = Path(__file__).resolve().parents[2] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[1] / "data" / "demogen"


def _arrays(path: Path) -> dict[str, np.ndarray]:
    root = zarr.open(str(path), "r")
    return {f"{g}/{k}": root[g][k][:] for g in ("data", "meta") for k in root[g].array_keys()}


def test_parts_merge_to_the_whole_run(tmp_path: Path) -> None:
    src = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    cfg = AugmentConfig(sample=SampleSpec(count=2, seed=3))
    whole = augment(src, tmp_path / "whole.zarr", cfg, progress=False).to_json()
    parts = []
    for i in range(src.num_episodes):
        part_cfg = AugmentConfig(sample=cfg.sample, episodes=(i,))
        rep = augment(src, tmp_path / f"part{i}.zarr", part_cfg, progress=False, allow_empty=True)
        parts.append((rep.output, rep))
    merged = merge_parts(parts, tmp_path / "merged.zarr")
    a, b = _arrays(tmp_path / "whole.zarr"), _arrays(tmp_path / "merged.zarr")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    attrs = [zarr.open(str(tmp_path / n), "r").attrs.asdict() for n in ("whole.zarr", "merged.zarr")]
    assert attrs[0] == attrs[1]
    strip = ("stages_ms", "wall_ms")
    for key in ("episodes", "rejected"):
        assert [{k: v for k, v in e.items() if k not in strip} for e in whole[key]] == [
            {k: v for k, v in e.items() if k not in strip} for e in merged[key]
        ]


def test_process_pool_gives_the_same_dataset(tmp_path: Path) -> None:
    src = open_dataset(DEMOGEN / "flower.zarr", load_description(SPECS / "flower.yaml"))
    cfg = AugmentConfig(sample=SampleSpec(count=3, seed=1))
    one = augment(src, tmp_path / "one.zarr", cfg, progress=False).to_json()
    two = augment(src, tmp_path / "two.zarr", cfg, progress=False, workers=2).to_json()
    assert two["workers"] == 2 and one["workers"] == 1
    a, b = _arrays(tmp_path / "one.zarr"), _arrays(tmp_path / "two.zarr")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert [e["dock"] for e in one["episodes"]] == [e["dock"] for e in two["episodes"]]
    assert [r["detail"] for r in one["rejected"]] == [r["detail"] for r in two["rejected"]]


def test_empty_parts_are_reported_not_written(tmp_path: Path) -> None:
    src = open_dataset(DEMOGEN / "mug.zarr", load_description(SPECS / "mug.yaml"))
    far = AugmentConfig(docks=((3.0, 3.0, 0.0),), episodes=(0,))  # 4 m away: nothing is reachable
    rep = augment(src, tmp_path / "p.zarr", far, progress=False, allow_empty=True).to_json()
    assert rep["output"] is None and rep["episodes"] == [] and rep["rejected"][0]["reason"] == "reachability"
    assert not (tmp_path / "p.zarr").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(AugmentError, match="no dock was accepted"):
        merge_parts([(None, rep)], tmp_path / "m.zarr")


def test_merged_warnings_are_each_parts_in_order_once() -> None:
    """A warning about the source is in every part, one about a source episode in that episode's
    part: merged, each appears once, in the order one whole run lists them."""

    def part(*warnings: str) -> AugmentReport:
        return AugmentReport(
            source="s",
            warnings=list(warnings),
            episodes=[],
            rejected=[],
            source_episodes=[],
            timing={},
            feasibility={},
            output=None,
        )

    ext = "keys of the 'dockanywhere' attribute that the contract does not list are kept and carried: notes"
    parts = [part(ext, "source episode 0: a"), part(ext), part(ext, "source episode 2: b", "source episode 2: c")]
    merged = merge_reports(parts, None)
    assert merged["warnings"] == [ext, "source episode 0: a", "source episode 2: b", "source episode 2: c"]
    assert "warnings" not in merge_reports([part(), part()], None)
