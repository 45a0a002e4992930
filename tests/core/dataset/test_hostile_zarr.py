"""Hostile zarr groups are refused from their metadata, before zarr opens them or a chunk is decoded.

Each case edits a copy of the real mug sample the way a hostile upload would; the refusal is one
exact line. The alias bomb and the huge declared shape must cost milliseconds and little memory.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zarr
from dataset_paths import NAMES, source, spec
from dockanywhere.core.dataset import DatasetError, load_description, open_dataset
from dockanywhere.core.dataset import reader as reader_module
from dockanywhere.core.dataset.audit import (
    COMPRESSORS,
    FILTERS,
    MAX_ATTRIBUTE_BYTES,
    MAX_CHUNK_BYTES,
    MAX_COMPRESSION_RATIO,
    MAX_DECODED_BYTES,
    MAX_DESCRIBE_BYTES,
    check_expanded_size,
)
from numcodecs import Blosc

T_HUGE = 3_000_000_000


def _refused(fn: Any) -> str:
    with pytest.raises(DatasetError) as ei:
        fn()
    msg = str(ei.value)
    assert "\n" not in msg, msg
    return msg


def _edit(root: Path, key: str, **changes: Any) -> None:
    path = root / key / ".zarray"
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


def _open(root: Path, **limits: Any) -> Any:
    return open_dataset(root, spec("mug"), **limits)


def _forbid_zarr_open(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if zarr opens a group from here on (the audit must refuse first)."""

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("zarr.open_group was called before the audit refused")

    monkeypatch.setattr(reader_module.zarr, "open_group", refuse)


@pytest.fixture
def no_zarr_open(monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid_zarr_open(monkeypatch)


@pytest.mark.parametrize("name", NAMES)
def test_real_samples_still_open(name: str) -> None:
    ds = open_dataset(source(name), spec(name))
    assert ds.num_episodes == 3 and ds.channels == 6


@pytest.mark.parametrize(
    "key,chunks",
    [("data/point_cloud", [0, 1024, 6]), ("data/state", [100, 0]), ("meta/episode_ends", [0])],
)
def test_zero_chunk_length(mug_copy: Path, no_zarr_open: None, key: str, chunks: list[int]) -> None:
    _edit(mug_copy, key, chunks=chunks)
    msg = _refused(lambda: _open(mug_copy))
    assert msg == f"{key}: .zarray chunks {chunks}: every chunk length must be a positive integer"


@pytest.mark.parametrize(
    "key,shape",
    [
        ("data/state", ["a", 7]),
        ("data/point_cloud", ["a", 1024, 6]),
        ("data/point_cloud", [True, 1024, 6]),
        ("data/action", [191.0, 7]),
        ("meta/episode_ends", [-3]),
        ("meta/episode_ends", "3"),
    ],
)
def test_shape_not_integers(mug_copy: Path, no_zarr_open: None, key: str, shape: Any) -> None:
    _edit(mug_copy, key, shape=shape)
    msg = _refused(lambda: _open(mug_copy))
    assert msg == f"{key}: .zarray shape {shape!r}: not a list of non-negative integers"


def test_chunks_and_shape_lengths_differ(mug_copy: Path, no_zarr_open: None) -> None:
    _edit(mug_copy, "data/state", chunks=[100])
    msg = _refused(lambda: _open(mug_copy))
    assert msg == "data/state: .zarray chunks [100] and shape [191, 7] differ in length"


def _declare_huge(root: Path, row_chunk: int) -> None:
    _edit(root, "data/point_cloud", shape=[T_HUGE, 1024, 6], chunks=[row_chunk, 1024, 6])
    for key in ("data/state", "data/action"):
        _edit(root, key, shape=[T_HUGE, 7])
    z = zarr.open_group(str(root), mode="a")
    z["meta/episode_ends"][:] = np.array([1_000_000_000, 2_000_000_000, T_HUGE])


_PROBE = """
import json, resource, sys, time
from dockanywhere.core.dataset import DatasetError, open_dataset
out = []
for path, limits in json.loads(sys.argv[1]):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    try:
        open_dataset(path, sys.argv[2], **limits)
        msg = None
    except DatasetError as e:
        msg = str(e)
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    out.append({"msg": msg, "seconds": time.perf_counter() - t, "rss_kib": grown})
print(json.dumps(out))
"""


def test_huge_declared_shape_costs_nothing(tmp_path: Path) -> None:
    # 1-row chunks declare 3e9 chunks; 100-row chunks 3e7: both once cost gigabytes to enumerate
    roots = []
    for row_chunk in (1, 100):
        root = tmp_path / f"huge{row_chunk}.zarr"
        shutil.copytree(source("mug"), root)
        for p in [root, *root.rglob("*")]:
            p.chmod(0o755 if p.is_dir() else 0o644)
        _declare_huge(root, row_chunk)
        roots.append(root)
    relaxed = {"max_decoded_bytes": 10**30, "max_compression_ratio": 1e30}
    cases = [(str(r), {}) for r in roots] + [(str(r), relaxed) for r in roots]
    res = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(cases), str(spec("mug"))], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    results = json.loads(res.stdout)
    state = T_HUGE * 7 * 4
    for row_chunk, r in zip((1, 100), results[:2], strict=True):
        total = T_HUGE * 1024 * 6 * 4 + 2 * state + 3 * 8
        assert r["msg"] == (
            f"data/point_cloud: shape [{T_HUGE}, 1024, 6] with chunks [{row_chunk}, 1024, 6] makes the arrays "
            f"read decode to {total} bytes, over the limit of {MAX_DECODED_BYTES} bytes"
        )
    for r in results[2:]:  # past the size bounds, the chunk grid is still never enumerated
        assert r["msg"] == "data/point_cloud: missing chunk 2.0.0 (incomplete dataset)"
    for r in results:
        assert r["seconds"] < 1.0, results
        assert r["rss_kib"] < 100 * 1024, results


def _write_zero_chunks(root: Path, key: str, shape: tuple[int, ...], chunks: tuple[int, ...], codec: Blosc) -> int:
    """An array of all-zero chunks written file by file (never held whole); the bytes its chunks take."""
    folder = root / key
    shutil.rmtree(folder)
    folder.mkdir()
    meta = {
        "zarr_format": 2,
        "shape": list(shape),
        "chunks": list(chunks),
        "dtype": "<f4",
        "compressor": codec.get_config(),
        "fill_value": 0.0,
        "filters": None,
        "order": "C",
    }
    (folder / ".zarray").write_text(json.dumps(meta))
    blob = codec.encode(np.zeros(chunks, dtype=np.float32))
    nrows = -(-shape[0] // chunks[0])
    for i in range(nrows):
        (folder / (f"{i}." + ".".join("0" * (len(shape) - 1)))).write_bytes(blob)
    return nrows * len(blob)


def test_chunk_bomb_refused_by_the_ratio(mug_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    codec = Blosc(cname="zstd", clevel=9, shuffle=Blosc.BITSHUFFLE)
    T = 100_000  # 1000 chunks of 2.4 MB of zeros: 2.4 GB decoded from about 100 kB
    disk = _write_zero_chunks(mug_copy, "data/point_cloud", (T, 1024, 6), (100, 1024, 6), codec)
    for key in ("data/state", "data/action"):
        disk += _write_zero_chunks(mug_copy, key, (T, 7), (T, 7), codec)
    zarr.open_group(str(mug_copy), mode="a")["meta/episode_ends"][:] = np.array([T // 3, 2 * T // 3, T])
    disk += (mug_copy / "meta" / "episode_ends" / "0").stat().st_size
    total = T * 1024 * 6 * 4 + 2 * T * 7 * 4 + 3 * 8
    assert total <= MAX_DECODED_BYTES and total > MAX_COMPRESSION_RATIO * disk
    _forbid_zarr_open(monkeypatch)
    msg = _refused(lambda: _open(mug_copy))
    assert msg == (
        f"data/point_cloud: the arrays read decode to {total} bytes from {disk} bytes of chunk files "
        f"(ratio {total / disk:.0f}), over the compression-ratio limit of {MAX_COMPRESSION_RATIO:g}"
    )
    msg = _refused(lambda: _open(mug_copy, max_decoded_bytes=1 << 30))
    assert msg == (
        f"data/point_cloud: shape [{T}, 1024, 6] with chunks [100, 1024, 6] makes the arrays read decode to "
        f"{total} bytes, over the limit of {1 << 30} bytes"
    )


def test_oversized_chunks_count_whole(mug_copy: Path, no_zarr_open: None) -> None:
    # three episode ends in one chunk of 2^28 rows: decoding it writes 2 GiB
    _edit(mug_copy, "meta/episode_ends", chunks=[1 << 28])
    assert _refused(lambda: _open(mug_copy)) == (
        f"meta/episode_ends: chunks [268435456] decode to {1 << 31} bytes each, over the limit of "
        f"{MAX_CHUNK_BYTES} bytes per chunk"
    )
    _edit(mug_copy, "meta/episode_ends", chunks=[1 << 25])
    msg = _refused(lambda: _open(mug_copy, max_decoded_bytes=1 << 28))
    assert msg.startswith("meta/episode_ends: shape [3] with chunks [33554432] makes the arrays read decode to ")


@pytest.mark.parametrize(
    "where,codec,msg",
    [
        ("filters", [{"id": "pickle"}], f"filter 'pickle' is not allowed (allowed: {', '.join(FILTERS)})"),
        ("filters", [{"id": "vlen-utf8"}], f"filter 'vlen-utf8' is not allowed (allowed: {', '.join(FILTERS)})"),
        ("filters", [{"id": "json2", "encoding": "utf-8"}], "filter 'json2' is not allowed"),
        ("filters", [{"id": "astype", "encode_dtype": "|O", "decode_dtype": "<f4"}], "filter 'astype' encode_dtype"),
        ("compressor", {"id": "pickle"}, f"compressor 'pickle' is not allowed (allowed: {', '.join(COMPRESSORS)})"),
        ("compressor", {"id": "blosc", "cname": "evil", "clevel": 3, "shuffle": 1}, "compressor 'blosc' cname 'evil'"),
        ("compressor", "blosc", ".zarray compressor 'blosc': not a codec (a mapping with an id)"),
    ],
)
def test_codecs_are_allow_listed(mug_copy: Path, no_zarr_open: None, where: str, codec: Any, msg: str) -> None:
    _edit(mug_copy, "data/state", **{where: codec})
    got = _refused(lambda: _open(mug_copy))
    assert got.startswith(f"data/state: {msg}"), got


def test_pickle_filter_exact_message(mug_copy: Path, no_zarr_open: None) -> None:
    _edit(mug_copy, "data/state", filters=[{"id": "pickle", "protocol": 5}])
    assert _refused(lambda: _open(mug_copy)) == (
        "data/state: filter 'pickle' is not allowed (allowed: delta, shuffle, bitround, quantize, fixedscaleoffset, "
        "astype)"
    )


@pytest.mark.parametrize("dtype", ["|O", "<U8", "|S4", "|V8", "<M8[ns]", [["x", "<f4"]], "(2,)<f4", "float32"])
def test_dtype_must_be_plain_numeric(mug_copy: Path, no_zarr_open: None, dtype: Any) -> None:
    _edit(mug_copy, "data/state", dtype=dtype)
    msg = _refused(lambda: _open(mug_copy))
    why = "not a plain numeric or bool dtype (no object, string or structured)"
    assert msg == f"data/state: .zarray dtype {dtype!r}: {why}"


@pytest.mark.parametrize(
    "change,msg",
    [
        ({"order": "K"}, "data/state: .zarray order 'K': need 'C' or 'F'"),
        ({"dimension_separator": "\\"}, "data/state: .zarray dimension_separator '\\\\': need '.' or '/'"),
        ({"zarr_format": 3}, "data/state: .zarray zarr_format 3, need 2"),
        ({"fill_value": {"x": 1}}, "data/state: .zarray fill_value {'x': 1}: not a number"),
    ],
)
def test_other_array_fields(mug_copy: Path, no_zarr_open: None, change: dict, msg: str) -> None:
    _edit(mug_copy, "data/state", **change)
    assert _refused(lambda: _open(mug_copy)) == msg


def test_metadata_files_are_capped(mug_copy: Path, no_zarr_open: None) -> None:
    path = mug_copy / "data" / "state" / ".zarray"
    path.write_text(path.read_text() + " " * 70_000)
    size = path.stat().st_size
    assert _refused(lambda: _open(mug_copy)) == f"data/state/.zarray: {size} bytes, over the limit of 65536 bytes"
    path.write_text("[" * 50_000)
    assert _refused(lambda: _open(mug_copy)).startswith("data/state/.zarray: not valid JSON (")


def test_huge_root_attributes(mug_copy: Path, no_zarr_open: None) -> None:
    attrs = load_description(spec("mug")).attrs.to_dict()
    (mug_copy / ".zattrs").write_text(json.dumps({"dockanywhere": {**attrs, "notes": "x" * (2 << 20)}}))
    size = (mug_copy / ".zattrs").stat().st_size
    msg = _refused(lambda: open_dataset(mug_copy))
    assert msg == f".zattrs: {size} bytes, over the limit of {MAX_ATTRIBUTE_BYTES} bytes"
    msg = _refused(lambda: open_dataset(mug_copy, max_attribute_bytes=4096))
    assert msg == f".zattrs: {size} bytes, over the limit of 4096 bytes"


def test_attribute_counted_expanded(mug_copy: Path) -> None:
    attrs = load_description(spec("mug")).attrs.to_dict()
    attrs["action"]["mode"] = "absolute"
    (mug_copy / ".zattrs").write_text(json.dumps({"dockanywhere": {**attrs, "notes": [0] * 20_000}}))
    assert (mug_copy / ".zattrs").stat().st_size < 65536
    msg = _refused(lambda: open_dataset(mug_copy, max_attribute_bytes=65536))
    assert msg == "dockanywhere: over the limit of 65536 bytes when expanded (aliases counted at each use)"


def test_symlinks_and_special_files_refused(mug_copy: Path, no_zarr_open: None) -> None:
    (mug_copy / "data" / "link").symlink_to("/etc/passwd")
    assert _refused(lambda: _open(mug_copy)) == "data/link: is a symbolic link (no path outside the upload)"
    (mug_copy / "data" / "link").unlink()
    chunk = mug_copy / "data" / "state" / "1.0"
    shutil.move(chunk, mug_copy.parent / "outside")
    chunk.symlink_to(mug_copy.parent / "outside")
    assert _refused(lambda: _open(mug_copy)) == "data/state/1.0: is a symbolic link (no path outside the upload)"
    chunk.unlink()
    os.mkfifo(mug_copy / "meta" / "pipe")
    assert _refused(lambda: _open(mug_copy)) == "meta/pipe: not a regular file or folder"


def test_stray_files_do_not_hide_a_missing_chunk(mug_copy: Path) -> None:
    state = mug_copy / "data" / "state"
    (state / "1.0").rename(state / "7.0")  # outside the grid of 2 chunks: zarr would count it
    assert _refused(lambda: _open(mug_copy)) == "data/state: missing chunk 1.0 (incomplete dataset)"


def test_nested_chunk_keys(mug_copy: Path) -> None:
    g = zarr.open_group(str(mug_copy), mode="a")
    data = g["data/state"][:]
    g.create_dataset("data/state", data=data, chunks=(100, 7), dimension_separator="/", overwrite=True)
    assert (mug_copy / "data" / "state" / "1" / "0").is_file()
    assert open_dataset(mug_copy, spec("mug")).episode(2).state.shape == (64, 7)
    (mug_copy / "data" / "state" / "1" / "0").unlink()
    assert _refused(lambda: _open(mug_copy)) == "data/state: missing chunk 1/0 (incomplete dataset)"


def _alias_bomb(levels: int) -> str:
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    prev = "a"
    for i in range(levels):
        name = f"l{i}"
        lines.append(f"{name}: &{name} [{', '.join(['*' + prev] * 10)}]")
        prev = name
    return "\n".join(lines) + "\n"


def test_yaml_alias_bomb(tmp_path: Path) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb(9))  # 10^10 strings once expanded, from under a kilobyte
    assert path.stat().st_size < 1024
    t = time.perf_counter()
    msg = _refused(lambda: load_description(path))
    assert time.perf_counter() - t < 0.5
    assert msg == f"{path}: over the limit of {MAX_DESCRIBE_BYTES} bytes when expanded (aliases counted at each use)"
    t = time.perf_counter()
    msg = _refused(lambda: check_expanded_size(yaml.safe_load(_alias_bomb(9)), 1 << 20, "describe"))
    assert time.perf_counter() - t < 0.5
    assert msg == "describe: over the limit of 1048576 bytes when expanded (aliases counted at each use)"


def test_self_referencing_yaml(tmp_path: Path) -> None:
    path = tmp_path / "loop.yaml"
    path.write_text("a: &a [*a, *a]\n")
    assert _refused(lambda: load_description(path)).endswith("when expanded (aliases counted at each use)")


def test_description_dict_and_deep_nesting(tmp_path: Path) -> None:
    d = yaml.safe_load(_alias_bomb(6))
    assert _refused(lambda: load_description(d)).startswith("describe: over the limit of")
    path = tmp_path / "deep.yaml"
    path.write_text("a: " + "[" * 20_000 + "]" * 20_000 + "\n")
    assert _refused(lambda: load_description(path)) == f"{path}: not valid YAML (nested too deeply)"
    path.write_text("a: " + "1" * 5000 + "\n")
    assert _refused(lambda: load_description(path)).startswith(f"{path}: not valid YAML (Exceeds the limit")
    path.write_text("x" * (MAX_DESCRIBE_BYTES + 1))
    assert _refused(lambda: load_description(path)) == (
        f"{path}: {MAX_DESCRIBE_BYTES + 1} bytes, over the limit of {MAX_DESCRIBE_BYTES} bytes"
    )


def test_expanded_size_counts() -> None:
    check_expanded_size({"a": [1, 2.5, None, True], "b": "x" * 100}, 200, "v")
    assert _refused(lambda: check_expanded_size("x" * 199, 200, "v")).startswith("v: over the limit of 200 bytes")
    shared = ["y" * 50]
    check_expanded_size([shared, shared], 200, "v")
    assert _refused(lambda: check_expanded_size([shared] * 4, 200, "v")).startswith("v: over the limit")
