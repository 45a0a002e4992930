"""HDF5 files that make the importers read other files are refused before anything is read.

Each hostile file is a valid robomimic file (built by the robomimic test's helper) whose point
cloud reaches a canary file holding a random secret: through external storage, a virtual
dataset over external storage, an external link, or a link that names a path. The test first
shows that plain h5py does hand over the secret, then that the import refuses with one line
naming the key, writes no output, and leaves the secret in no file but the canary.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from dockanywhere.core.dataset import DatasetError
from dockanywhere.core.formats.hdf5 import open_h5, read
from dockanywhere.core.formats.maniskill import import_maniskill
from dockanywhere.core.formats.robomimic import import_robomimic
from test_formats_robomimic import P, T, _demo_arrays, assert_refused, run, write_robomimic

CLOUD = "data/demo_0/obs/point_cloud"


@pytest.fixture
def canary(tmp_path: Path) -> tuple[Path, bytes]:
    """A file of T * P * 6 bytes: a random secret, repeated."""
    secret = f"canary-{secrets.token_hex(16)}".encode()
    path = tmp_path / "secret" / "canary.bin"
    path.parent.mkdir()
    path.write_bytes((secret * (T * P * 6 // len(secret) + 1))[: T * P * 6])
    return path, secret


def _robomimic(tmp_path: Path, name: str = "hostile.hdf5") -> Path:
    rng = np.random.default_rng(0)
    return write_robomimic(tmp_path / name, [_demo_arrays(rng, T), _demo_arrays(rng, T + 3)])


def _external_storage(f: h5py.File, canary: Path) -> None:
    del f[CLOUD]
    f.create_dataset(CLOUD, (T, P, 6), "u1", external=[(str(canary), 0, T * P * 6)])


def _rgb_source(f: h5py.File, key: str, canary: Path) -> None:
    f.create_dataset(key, (T, P, 3), "u1", external=[(str(canary), 0, T * P * 3)])


def _virtual(f: h5py.File, source_file: str, source_key: str) -> None:
    """The cloud's xyz from this file, its rgb channels from ``source_key`` in ``source_file``."""
    f["data/demo_0/obs/xyz"] = f[CLOUD][..., :3]
    del f[CLOUD]
    layout = h5py.VirtualLayout((T, P, 6), np.float64)
    layout[..., :3] = h5py.VirtualSource(".", "data/demo_0/obs/xyz", shape=(T, P, 3))
    layout[..., 3:] = h5py.VirtualSource(source_file, source_key, shape=(T, P, 3))
    f.create_virtual_dataset(CLOUD, layout)


def _virtual_same_file(f: h5py.File, canary: Path) -> None:
    _rgb_source(f, "data/demo_0/obs/rgb_source", canary)  # visited after the cloud: the cloud is named
    _virtual(f, ".", "data/demo_0/obs/rgb_source")


def _virtual_other_file(f: h5py.File, canary: Path) -> None:
    other = Path(f.filename).with_name("rgb_source.h5")
    with h5py.File(other, "w") as g:
        _rgb_source(g, "rgb", canary)
    _virtual(f, str(other), "rgb")


def _external_link(f: h5py.File, canary: Path) -> None:
    other = Path(f.filename).with_name("cloud.h5")
    cloud = f[CLOUD][()]
    cloud[..., 3:] = np.frombuffer(canary.read_bytes()[: T * P * 3], np.uint8).reshape(T, P, 3)
    with h5py.File(other, "w") as g:
        g["cloud"] = cloud
    del f[CLOUD]
    f[CLOUD] = h5py.ExternalLink(str(other), "cloud")


def _dangling(f: h5py.File, canary: Path) -> None:
    del f[CLOUD]
    f[CLOUD] = h5py.SoftLink("/nowhere/point_cloud")


def _soft_in_file(f: h5py.File, canary: Path) -> None:
    f.move(CLOUD, "data/demo_0/cloud_copy")
    f[CLOUD] = h5py.SoftLink("/data/demo_0/cloud_copy")


CASES: dict[str, tuple[Callable[[h5py.File, Path], None], str, bool]] = {
    # name: (edit, what the message says, whether plain h5py reads the secret)
    "external_storage": (_external_storage, "external storage in another file", True),
    "virtual_same_file": (_virtual_same_file, "a virtual dataset (mapped from this file)", True),
    "virtual_other_file": (_virtual_other_file, "a virtual dataset (mapped from '/", True),
    "external_link": (_external_link, "an external link to another file", True),
    "dangling_soft_link": (_dangling, "a soft link (to '/nowhere/point_cloud') is not allowed", False),
    "soft_link": (_soft_in_file, "a soft link (to '/data/demo_0/cloud_copy') is not allowed", False),
}


def _hostile(tmp_path: Path, canary: Path, case: str) -> Path:
    src = _robomimic(tmp_path)
    with h5py.File(src, "r+") as f:
        CASES[case][0](f, canary)
    return src


def _leaks(path: Path, key: str, secret: bytes) -> bool:
    """Whether plain h5py hands over the secret at ``key`` (in the bytes or in the rgb channels)."""
    with h5py.File(path, "r") as f:
        a = f[key][()]
    return secret in a.tobytes() or secret in a[..., 3:].astype(np.uint8).tobytes()


def assert_secret_nowhere(tmp_path: Path, canary: Path, secret: bytes) -> None:
    for p in tmp_path.rglob("*"):
        if p.is_file() and p != canary:
            assert secret not in p.read_bytes(), p


@pytest.mark.parametrize("case", list(CASES))
def test_import_refuses(tmp_path: Path, canary, case: str) -> None:
    path, secret = canary
    src = _hostile(tmp_path, path, case)
    _, says, live = CASES[case]
    if live:
        assert _leaks(src, CLOUD, secret)  # the file is a working attack on plain h5py
    out = tmp_path / "out.zarr"
    with pytest.raises(DatasetError) as e:
        import_robomimic(src, out, progress=False)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and msg.startswith(f"hostile.hdf5: {CLOUD}: "), msg
    assert says in msg and msg.endswith("is not allowed"), msg
    assert not out.exists()
    assert_secret_nowhere(tmp_path, path, secret)


def test_cli_refuses_with_one_line(tmp_path: Path, canary) -> None:
    path, secret = canary
    src = _hostile(tmp_path, path, "virtual_other_file")
    out = tmp_path / "out.zarr"
    res = run("import", str(src), "--format", "robomimic", "--out", str(out), "--no-progress")
    # the message cuts a long path at 80 characters, so only its start is certain to be shown
    source = str(tmp_path / "rgb_source.h5")
    assert_refused(res, out, f"hostile.hdf5: {CLOUD}: a virtual dataset (mapped from '{source[:60]}", "not allowed")
    assert secret.decode() not in res.stdout + res.stderr
    assert_secret_nowhere(tmp_path, path, secret)


def test_maniskill_refuses_before_the_simulator(tmp_path: Path, canary) -> None:
    """The audit runs on opening, before the scene is rebuilt: no mani-skill needed."""
    path, secret = canary
    src = tmp_path / "pick.h5"
    with h5py.File(src, "w") as f:
        f["traj_0/actions"] = np.zeros((T - 1, 8), np.float32)
        f["traj_0/obs/pointcloud/xyzw"] = np.zeros((T, P, 4), np.float32)
        layout = h5py.VirtualLayout((T, P, 3), np.uint8)
        layout[:] = h5py.VirtualSource(".", "traj_0/obs/pointcloud/source", shape=(T, P, 3))
        f.create_virtual_dataset("traj_0/obs/pointcloud/rgb", layout)
        f.create_dataset("traj_0/obs/pointcloud/source", (T, P, 3), "u1", external=[(str(path), 0, T * P * 3)])
    meta = {"env_info": {"env_id": "PickCube-v1"}, "episodes": [{"episode_id": 0, "episode_seed": 0}]}
    src.with_suffix(".json").write_text(json.dumps(meta))
    assert _leaks(src, "traj_0/obs/pointcloud/rgb", secret)
    out = tmp_path / "out.zarr"
    with pytest.raises(
        DatasetError, match=r"^pick\.h5: traj_0/obs/pointcloud/rgb: a virtual dataset \(mapped from this file\)"
    ):
        import_maniskill(src, out, progress=False)
    assert not out.exists()
    assert_secret_nowhere(tmp_path, path, secret)


@pytest.mark.parametrize(
    ("case", "key", "says"),
    [
        ("external_storage", CLOUD, "external storage in another file"),
        ("virtual_other_file", CLOUD, r"a virtual dataset \(mapped from '/"),
        ("external_link", CLOUD, "an external link to another file"),
        ("soft_link", CLOUD, "a soft link"),
    ],
)
def test_read_refuses_without_the_audit(tmp_path: Path, canary, case: str, key: str, says: str) -> None:
    """``read`` on a file opened without :func:`open_h5` refuses too."""
    path, secret = canary
    src = _hostile(tmp_path, path, case)
    with h5py.File(src, "r") as f, pytest.raises(DatasetError, match=rf"^hostile\.hdf5: {key}: {says}"):
        read(f, key, (T, None, None))


def test_read_refuses_a_link_on_the_way(tmp_path: Path) -> None:
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as g:
        g["obs/x"] = np.zeros(3)
    src = tmp_path / "pick.h5"
    with h5py.File(src, "w") as f:
        f["data"] = h5py.ExternalLink(str(other), "/obs")
    with h5py.File(src, "r") as f, pytest.raises(DatasetError, match=r"^pick\.h5: data: an external link"):
        read(f, "data/x", (3,))


def test_hard_link_cycles_end(tmp_path: Path, canary) -> None:
    path, _ = canary
    src = _hostile(tmp_path, path, "external_link")
    with h5py.File(src, "r+") as f:
        f["data/demo_0/a_loop"] = f["data"]  # a hard link back up the tree, walked before the cloud
    with pytest.raises(DatasetError, match=rf"^hostile\.hdf5: {CLOUD}: an external link to another file"), open_h5(src):
        pass


def test_names_from_the_file_stay_on_one_line(tmp_path: Path) -> None:
    src = tmp_path / "pick.h5"
    with h5py.File(src, "w") as f:
        f["obs/a\nb"] = h5py.ExternalLink("/tmp/" + "x" * 300 + "\nforged: line", "/data")
    with pytest.raises(DatasetError) as e, open_h5(src):
        pass
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and len(msg) < 200, msg
    assert msg.startswith("pick.h5: 'obs/a\\nb': an external link to another file ('/tmp/xxx") and "forged" not in msg


def test_valid_file_opens_and_reads(tmp_path: Path) -> None:
    src = _robomimic(tmp_path, "good.hdf5")
    with open_h5(src) as f:
        assert read(f, CLOUD, (T, P, 6)).shape == (T, P, 6)
