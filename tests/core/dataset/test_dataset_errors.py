"""Every bad input gives a one-line DatasetError that names the key (real data, copied first)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr
from dataset_paths import source, spec
from dockanywhere.core.dataset import ATTR_NAME, DatasetError, copy_dataset, load_description, open_dataset


def _raises(fn, *needles: str) -> str:
    with pytest.raises(DatasetError) as ei:
        fn()
    msg = str(ei.value)
    assert "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg
    return msg


def _replace(path: Path, key: str, data: np.ndarray) -> None:
    g = zarr.open_group(str(path), mode="a")
    chunks = (100,) + data.shape[1:] if data.ndim > 1 else None
    g.create_dataset(key, data=data, chunks=chunks, overwrite=True)


def _raw(path: Path, key: str) -> np.ndarray:
    return zarr.open_group(str(path), mode="r")[key][:]


def _desc() -> dict:
    return yaml.safe_load(spec("mug").read_text())


def test_truncated_chunk(mug_copy: Path) -> None:
    chunk = mug_copy / "data" / "point_cloud" / "1.0.0"
    chunk.write_bytes(chunk.read_bytes()[:1000])
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/point_cloud: cannot read chunk 1.0.0 (truncated")


def test_garbage_chunk(mug_copy: Path) -> None:
    (mug_copy / "data" / "action" / "0.0").write_bytes(b"\x00" * 64)
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/action: cannot read chunk 0.0")


def test_missing_chunk(mug_copy: Path) -> None:
    (mug_copy / "data" / "state" / "1.0").unlink()
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/state: missing chunk 1.0")


def test_not_zarr(tmp_path: Path) -> None:
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "x.txt").write_text("hi")
    msg = _raises(lambda: open_dataset(tmp_path / "plain", spec("mug")), "not a zarr group:", "(no .zgroup)")
    assert str(tmp_path / "plain") in msg
    _raises(lambda: open_dataset(tmp_path / "nothing", spec("mug")), "not a zarr group:", "does not exist")
    (tmp_path / "f.zarr").write_text("x")
    _raises(lambda: open_dataset(tmp_path / "f.zarr", spec("mug")), "not a zarr group:")


@pytest.mark.parametrize("key", ["data/action", "meta/episode_ends", "data/point_cloud"])
def test_missing_key(mug_copy: Path, key: str) -> None:
    shutil.rmtree(mug_copy / key)
    _raises(lambda: open_dataset(mug_copy, spec("mug")), f"{key}: missing")


def test_wrong_shapes(mug_copy: Path) -> None:
    _replace(mug_copy, "data/state", _raw(mug_copy, "data/state")[:-1])
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/state: shape (190, 7)", "(191, D)")


def test_point_cloud_channels(mug_copy: Path) -> None:
    _replace(mug_copy, "data/point_cloud", _raw(mug_copy, "data/point_cloud")[..., :4].copy())
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/point_cloud: shape (191, 1024, 4)")


def test_state_width_too_small(mug_copy: Path) -> None:
    _replace(mug_copy, "data/state", _raw(mug_copy, "data/state")[:, :6].copy())
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/state: gripper columns [6, 7] exceed")


@pytest.mark.parametrize("key", ["data/state", "data/action", "data/point_cloud"])
def test_float64_rejected(mug_copy: Path, key: str) -> None:
    _replace(mug_copy, key, _raw(mug_copy, key).astype(np.float64))
    _raises(lambda: open_dataset(mug_copy, spec("mug")), f"{key}: dtype float64", "float32")


def test_int32_episode_ends_cast(mug_copy: Path) -> None:
    _replace(mug_copy, "meta/episode_ends", _raw(mug_copy, "meta/episode_ends").astype(np.int32))
    ds = open_dataset(mug_copy, spec("mug"))
    assert ds.episode_ends.dtype == np.int64 and ds.episode_ends.tolist() == [63, 127, 191]


def test_float_episode_ends_rejected(mug_copy: Path) -> None:
    _replace(mug_copy, "meta/episode_ends", _raw(mug_copy, "meta/episode_ends").astype(np.float64))
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "meta/episode_ends: dtype float64")


@pytest.mark.parametrize("bad,where", [(np.nan, "NaN at frame 150 column 3"), (np.inf, "inf at frame 150 column 3")])
def test_nonfinite_action(mug_copy: Path, bad: float, where: str) -> None:
    a = _raw(mug_copy, "data/action")
    a[150, 3] = bad
    _replace(mug_copy, "data/action", a)
    _raises(lambda: open_dataset(mug_copy, spec("mug")), f"data/action: {where}")


def test_nan_point_cloud(mug_copy: Path) -> None:
    pc = _raw(mug_copy, "data/point_cloud")
    pc[12, 5, 2] = np.nan
    _replace(mug_copy, "data/point_cloud", pc)
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/point_cloud: NaN at frame 12 point 5 channel 2")


@pytest.mark.parametrize(
    "ends,needle",
    [
        ([63, 63, 191], "meta/episode_ends: not strictly increasing at index 1"),
        ([127, 63, 191], "meta/episode_ends: not strictly increasing at index 1"),
        ([63, 127, 190], "meta/episode_ends: last end 190 != T = 191"),
        ([0, 127, 191], "meta/episode_ends: first end 0 must be > 0"),
    ],
)
def test_bad_episode_ends(mug_copy: Path, ends: list[int], needle: str) -> None:
    _replace(mug_copy, "meta/episode_ends", np.asarray(ends, dtype=np.int64))
    _raises(lambda: open_dataset(mug_copy, spec("mug")), needle)


def test_unknown_rotation_code(tmp_path: Path) -> None:
    d = _desc()
    d["rotation"] = "euler_zzz"
    msg = _raises(lambda: open_dataset(source("mug"), d), "rotation: unknown code 'euler_zzz' (known: ")
    assert "euler_xyz" in msg


def test_rotation_width_mismatch() -> None:
    d = _desc()
    d["rotation"] = "quat_wxyz"
    _raises(lambda: load_description(d), "state.rot: columns [3, 6] are 3 wide", "'quat_wxyz' needs 4")


def test_rotation_width_mismatch_in_attribute(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    copy_dataset(open_dataset(source("egg"), spec("egg")), out)
    g = zarr.open_group(str(out), mode="a")
    attr = dict(g.attrs[ATTR_NAME])
    attr["rotation"] = "rot6d"
    g.attrs[ATTR_NAME] = attr
    _raises(lambda: open_dataset(out), "dockanywhere.state.rot:", "'rot6d' needs 6")


def test_empty_object_box() -> None:
    d = _desc()
    d["objects"] = [{"name": "mug", "box": [[0.1, 0.0, 0.0], [0.1, 0.2, 0.3]]}]
    _raises(lambda: load_description(d), "objects[0].box: empty box")


def test_unknown_yaml_key(tmp_path: Path) -> None:
    text = spec("mug").read_text().replace("frame: world", "frmae: world")
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    _raises(lambda: load_description(p), "frmae: unknown key", str(p))
    d = _desc()
    d["action"]["delta_form"] = "state"
    _raises(lambda: load_description(d), "action.delta_form: unknown key")


def test_bad_yaml_syntax(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("rotation: [euler_xyz\nstate: {")
    _raises(lambda: load_description(p), "not valid YAML")
    _raises(lambda: load_description(tmp_path / "none.yaml"), "no such file")


def test_no_attribute_no_description() -> None:
    _raises(lambda: open_dataset(source("mug")), "dockanywhere:", "give a description")


def test_attribute_and_disagreeing_description(tmp_path: Path) -> None:
    out = tmp_path / "o.zarr"
    copy_dataset(open_dataset(source("egg"), spec("egg")), out)
    _raises(lambda: open_dataset(out, spec("egg")), "describe: dataset already carries the 'dockanywhere' attribute")


def test_optional_key_shapes(mug_copy: Path) -> None:
    g = zarr.open_group(str(mug_copy), mode="a")
    g.create_dataset("meta/base_pose", data=np.zeros((3, 2)))
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "meta/base_pose: shape (3, 2), need (3, 3)")
    g.create_dataset("meta/base_pose", data=np.zeros((3, 3)), overwrite=True)
    g.create_dataset("data/point_label", data=np.zeros((191, 1024), dtype=np.int16), chunks=(100, 1024))
    _raises(lambda: open_dataset(mug_copy, spec("mug")), "data/point_label: dtype int16", "uint8")


def test_episode_index_out_of_range() -> None:
    ds = open_dataset(source("egg"), spec("egg"))
    _raises(lambda: ds.episode(3), "episode: index 3 out of range (3 episodes)")
