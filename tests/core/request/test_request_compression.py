"""The output compressor's level is a request option: the chunks carry it, the values do not change,
and a merge of parts keeps it (the simulator's rewrite of kept episodes reads it the same way)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from dockanywhere.core.cli import main
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.merge import merge_parts

ROOT = Path(__file__).resolve().parents[3]
MUG = ROOT / "data" / "demogen" / "mug.zarr"
MUG_YAML = ROOT / "tests" / "data" / "demogen" / "mug.yaml"


def _augment(out: Path, *flags: str) -> None:
    argv = ["augment", str(MUG), "--describe", str(MUG_YAML), "--dock=0.03,0.02,0.05", "--episodes", "0"]
    assert main([*argv, "--out", str(out), "--report", str(out) + ".json", "--no-progress", *flags]) == 0


def test_the_level_reaches_every_chunk_and_changes_no_value(tmp_path):
    _augment(tmp_path / "default.zarr")
    _augment(tmp_path / "stored.zarr", "--compression-level", "0")
    _augment(tmp_path / "small.zarr", "--compression-level", "9")
    default, stored, small = (
        zarr.open_group(str(tmp_path / n), mode="r") for n in ("default.zarr", "stored.zarr", "small.zarr")
    )
    for key in ("data/point_cloud", "data/state", "data/action", "meta/episode_ends"):
        assert default[key].compressor.clevel == 1 and stored[key].compressor.clevel == 0, key
        assert small[key].compressor.clevel == 9 and small[key].compressor.cname == "zstd", key
        np.testing.assert_array_equal(default[key][:], stored[key][:])
        np.testing.assert_array_equal(default[key][:], small[key][:])
    assert stored["data/point_cloud"].nbytes_stored > default["data/point_cloud"].nbytes_stored
    assert open_dataset(tmp_path / "small.zarr").compression_level == 9


def test_a_merge_of_parts_keeps_their_level(tmp_path):
    _augment(tmp_path / "part.zarr", "--compression-level", "4")
    report = json.loads(Path(str(tmp_path / "part.zarr") + ".json").read_text())
    merge_parts([(tmp_path / "part.zarr", report)], tmp_path / "merged.zarr")
    assert open_dataset(tmp_path / "merged.zarr").compression_level == 4


@pytest.mark.parametrize("level", ["10", "-1"])
def test_a_level_outside_0_9_is_refused_naming_the_flag(tmp_path, capsys, level):
    argv = ["augment", str(MUG), "--describe", str(MUG_YAML), "--docks", "1", "--out", str(tmp_path / "o.zarr")]
    assert main([*argv, f"--compression-level={level}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dockanywhere: error: --compression-level: Input should be") and err.count("\n") == 1, err
    assert list(tmp_path.iterdir()) == []
