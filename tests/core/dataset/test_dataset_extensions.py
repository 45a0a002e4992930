"""Attribute keys the contract does not list: kept, carried to outputs, named once; typos refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zarr
from dataset_paths import source, spec
from dockanywhere.core.dataset import ATTR_NAME, DatasetAttrs, DatasetError, copy_dataset, open_dataset

# mug has no camera and no listed objects: those levels are covered on the attribute alone
TOP = {"crop_box": [[-0.2, -0.4, 0.08], [0.6, 0.4, 0.6]], "notes": {"operator": "kb", "session": 3}}
NESTED = {"state": {"units": "m"}, "robot": {"serial": "PA-17"}, "gripper": {"kind": "parallel"}}
PATHS = ["state.units", "gripper.kind", "robot.serial", "crop_box", "notes"]
CAMERA = {
    "extrinsic": [[1, 0, 0, 0.5], [0, -1, 0, 0], [0, 0, -1, 1.2], [0, 0, 0, 1]],
    "intrinsic": [[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]],
    "width": 128,
    "height": 128,
}


def _with_extensions(d: dict) -> dict:
    """The attribute ``d`` plus extension keys at the top and inside known keys."""
    out = {**d, **TOP}
    for k, ext in NESTED.items():
        out[k] = {**d[k], **ext}
    return out


@pytest.fixture
def extended(tmp_path: Path) -> tuple[Path, dict]:
    """mug.zarr with its attribute written into it, plus extension keys at every level."""
    path = tmp_path / "mug_ext.zarr"
    copy_dataset(open_dataset(source("mug"), spec("mug")), path)
    g = zarr.open_group(str(path), mode="r+")
    attr = _with_extensions(g.attrs[ATTR_NAME])
    g.attrs[ATTR_NAME] = attr
    return path, attr


def test_extensions_are_kept_and_named(extended) -> None:
    path, attr = extended
    attrs = open_dataset(path).attrs
    assert sorted(attrs.extension_keys) == sorted(PATHS)
    assert attrs.to_dict() == attr
    assert all(p in attrs.extension_warning() for p in PATHS)
    # equality is about what the contract defines
    assert attrs == DatasetAttrs.from_dict({**attr, "notes": "other"})


def test_augment_keeps_extensions(extended, tmp_path: Path) -> None:
    path, attr = extended
    out, rep = tmp_path / "out.zarr", tmp_path / "r.json"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "dockanywhere.core.cli",
            "augment",
            str(path),
            "--docks",
            "2",
            "--seed",
            "0",
            "--episodes",
            "0",
            "--out",
            str(out),
            "--report",
            str(rep),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    warnings = [line for line in res.stderr.splitlines() if line.startswith("dockanywhere: warning:")]
    assert len(warnings) == 1 and all(p in warnings[0] for p in PATHS), res.stderr
    assert res.stderr.count("dockanywhere:") == 1, res.stderr  # one prefix, none inside the message
    written = zarr.open_group(str(out), mode="r").attrs[ATTR_NAME]
    for key, value in TOP.items():
        assert written[key] == value
    for key in NESTED:
        assert written[key] == attr[key], key
    report = json.loads(rep.read_text())
    assert report["warnings"] == [line.removeprefix("dockanywhere: warning: ") for line in warnings]
    assert sorted(open_dataset(out).attrs.extension_keys) == sorted(PATHS)


def test_listed_task_is_carried_without_a_warning(extended) -> None:
    path, attr = extended
    d = DatasetAttrs.from_dict(attr).replace(extensions=None).to_dict() | {"task": "hang the mug"}
    attrs = DatasetAttrs.from_dict(d)
    assert attrs.task == "hang the mug" and attrs.extension_keys == [] and attrs.extension_warning() is None
    assert attrs.to_dict()["task"] == "hang the mug"
    with pytest.raises(DatasetError, match="task: must be a non-empty string"):
        DatasetAttrs.from_dict({**d, "task": 3})


def test_extensions_in_camera_and_objects_round_trip(extended) -> None:
    path, attr = extended
    d = {
        **attr,
        "camera": {**CAMERA, "convention": "opencv"},
        "objects": [
            {"name": "mug", "box": [[0, 0, 0], [0.1, 0.1, 0.1]], "colour": "pink"},
            {"name": "rack", "label": 3},
        ],
    }
    attrs = DatasetAttrs.from_dict(d)
    assert {"objects[0].colour", "camera.convention"} <= set(attrs.extension_keys)
    assert attrs.to_dict() == d
    assert attrs.camera.width == 128 and attrs.objects[1].label == 3


@pytest.mark.parametrize(
    "where,typo,right",
    [
        ((), "rotaion", "rotation"),
        (("camera",), "intrinsics", "intrinsic"),
        (("state",), "gripers", "gripper"),
        (("robot",), "ee_rotaton", "ee_rotation"),
    ],
)
def test_misspelt_known_key_suggests_the_name(extended, where, typo, right) -> None:
    path, attr = extended
    attr["camera"] = dict(CAMERA)
    node = attr
    for k in where:
        node = node[k]
    node[typo] = node.pop(right) if right in node else 2
    g = zarr.open_group(str(path), mode="r+")
    g.attrs[ATTR_NAME] = attr
    with pytest.raises(DatasetError) as ei:
        open_dataset(path)
    msg = str(ei.value)
    assert "\n" not in msg and f"did you mean {right!r}" in msg and typo in msg, msg


def test_misspelt_key_through_the_cli(extended, tmp_path: Path) -> None:
    path, attr = extended
    attr["rotaion"] = attr.pop("rotation")
    zarr.open_group(str(path), mode="r+").attrs[ATTR_NAME] = attr
    res = subprocess.run(
        [sys.executable, "-m", "dockanywhere.core.cli", "inspect", str(path)], capture_output=True, text=True
    )
    assert res.returncode == 2
    assert res.stderr.strip() == ("dockanywhere: error: dockanywhere.rotaion: unknown key; did you mean 'rotation'?"), (
        res.stderr
    )
