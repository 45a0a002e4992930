"""Bad input through the CLI: a one-line reason, exit code 2, never a partial output."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

MUG = Path(__file__).resolve().parents[2] / "data" / "demogen" / "mug.zarr"
SPEC = Path(__file__).resolve().parents[1] / "data" / "demogen" / "mug.yaml"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dockanywhere.core.cli", *args], capture_output=True, text=True)


def writable_copy(tmp: Path) -> Path:
    dst = tmp / "mug.zarr"
    shutil.copytree(MUG, dst)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def assert_user_error(res: subprocess.CompletedProcess, *needles: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("dockanywhere: error:"), line
    for n in needles:
        assert n in line, line


def augment(src: Path, out: Path, *extra: str, spec: Path = SPEC) -> subprocess.CompletedProcess:
    return run("augment", str(src), "--out", str(out), "--describe", str(spec), "--no-progress", *extra)


def test_truncated_chunk(tmp_path):
    src = writable_copy(tmp_path)
    chunk = src / "data" / "point_cloud" / "0.0.0"
    chunk.write_bytes(chunk.read_bytes()[:100])
    res = augment(src, tmp_path / "out.zarr", "--docks", "2")
    assert_user_error(res, "data/point_cloud")
    assert not (tmp_path / "out.zarr").exists()


def test_not_a_zarr(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("hello")
    assert_user_error(augment(tmp_path / "junk", tmp_path / "out.zarr", "--docks", "2"), "zarr")


@pytest.mark.parametrize(
    "key,value,needle",
    [
        ("data/action", "nan", "data/action"),
        ("data/state", "shape", "data/state"),
        ("meta/episode_ends", "order", "meta/episode_ends"),
    ],
)
def test_corrupt_arrays(tmp_path, key, value, needle):
    src = writable_copy(tmp_path)
    g = zarr.open(str(src), mode="r+")
    if value == "nan":
        a = g[key][:]
        a[10, 0] = np.nan
        g[key][:] = a
    elif value == "shape":
        g.create_dataset(key, data=np.zeros((len(g[key]), 5), np.float32), overwrite=True)
    else:
        g[key][:] = np.array([63, 50, 191])
    res = augment(src, tmp_path / "out.zarr", "--docks", "2")
    assert_user_error(res, needle)
    assert not (tmp_path / "out.zarr").exists()


def test_empty_object_box(tmp_path):
    spec = tmp_path / "spec.yaml"
    text = SPEC.read_text().replace("objects: []", "objects: [{name: mug, box: [[0.5, 0.1, 0.1], [0.4, 0.2, 0.2]]}]")
    spec.write_text(text)
    assert_user_error(augment(MUG, tmp_path / "out.zarr", "--docks", "2", spec=spec), "objects[0].box")


def test_dock_inside_an_obstacle_is_refused_with_its_reason(tmp_path):
    out, rep = tmp_path / "out.zarr", tmp_path / "r.json"
    # the first dock stands on the cup rack; the second is a fine dock
    res = augment(MUG, out, "--dock=0.45,-0.17,0", "--dock=0.03,0.02,0.05", "--episodes", "0", "--report", str(rep))
    assert res.returncode == 0, res.stderr
    report = json.loads(rep.read_text())
    assert [(r["dock"][:2], r["reason"]) for r in report["rejected"]] == [([0.45, -0.17], "collision")]
    assert "obstacle" in report["rejected"][0]["detail"]
    assert [e["dock"] for e in report["episodes"]] == [[0.03, 0.02, 0.05]]


def test_unreachable_dock_list_gives_no_output(tmp_path):
    out = tmp_path / "out.zarr"
    res = augment(MUG, out, "--dock=-2,0,0", "--dock=0,3,1.0")
    assert_user_error(res, "no dock was accepted", "reachability")
    assert not out.exists() and not any(p.name.startswith(".out.zarr") for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    "flags,needle",
    [
        (["--dock=1,2"], "x,y,yaw"),
        (["--dock=nan,0,0"], "finite"),
        (["--docks", "0"], "--docks: Input should be greater than or equal to 1"),
    ],
)
def test_bad_dock_arguments(tmp_path, flags, needle):
    assert_user_error(augment(MUG, tmp_path / "out.zarr", *flags), needle)


def test_inspect_shows_segments_and_objects():
    res = run("inspect", str(MUG), "--describe", str(SPEC), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["episodes"] == 3 and len(info["parsed"]) == 3
    seg = info["parsed"][0]["segments"]
    assert [s["kind"] for s in seg] == ["motion", "skill", "motion", "skill"]
    assert len(info["parsed"][0]["objects"]) >= 2
    # each episode replayed at its own dock through every check
    cal = info["parsed"][0]["calibration"]
    assert cal["checks"]["self_collision"] == "passed" and cal["warnings"] == []
