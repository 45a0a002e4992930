"""A hostile but ordinary token holder against a live API: every upload that tries to read a file of the
server, exhaust its memory or crash its parser gets a 4xx with one line naming what is wrong, nothing of it
is stored, and the API process stays small (it never parses an upload itself: a child process does).

Each case also checks that no byte of the canary file (a stand-in for the server's secrets) appears
anywhere under the stack's data folder.
"""

from __future__ import annotations

import contextlib
import json
import secrets
import shutil
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import h5py
import httpx
import numpy as np
import pytest
import zarr
from conftest import MUG, SPECS, Stack, api_only, upload, wait_until, zip_dataset
from numcodecs import Blosc

pytestmark = pytest.mark.service

MAX_API_RSS = 500 << 20


@pytest.fixture(scope="module")
def canary(tmp_path_factory) -> tuple[Path, bytes]:
    secret = b"CANARY-" + secrets.token_hex(16).encode()
    path = tmp_path_factory.mktemp("canary") / "secret.txt"
    path.write_bytes(secret * 64)
    return path, secret


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    with api_only(tmp_path_factory.mktemp("hostile")) as s:
        yield s


def _peak_rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM in /proc status")


def _refused(r: httpx.Response, status: int, *needles: str) -> str:
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and "\n" not in detail, detail
    for n in needles:
        assert n in detail, detail
    return detail


def _nothing_leaked(stack: Stack, canary: tuple[Path, bytes]) -> None:
    """No file under the stack's data folder holds the canary, and no dataset was stored."""
    _, secret = canary
    for p in (stack.root / "data").rglob("*"):
        if p.is_file() and p.suffix != ".log":
            assert secret not in p.read_bytes(), f"{p} holds the canary"
    with stack.client() as c:
        assert c.get("/v1/datasets").json()["total"] == 0


def _post(stack: Stack, zip_path: Path, describe: Path | None = SPECS / "mug.yaml") -> httpx.Response:
    with stack.client() as c:
        return upload(c, zip_path, describe=describe)


def _mug_copy(tmp_path: Path) -> Path:
    dst = tmp_path / "mug.zarr"
    shutil.copytree(MUG, dst)
    return dst


def _edit_zarray(root: Path, key: str, **changes) -> None:
    meta = root / key / ".zarray"
    meta.write_text(json.dumps(json.loads(meta.read_text()) | changes))


def _robomimic_with_external_cloud(path: Path, target: Path, T: int = 8, P: int = 64) -> Path:
    """robomimic's layout whose point cloud is an external-storage dataset reading ``target``."""
    with h5py.File(path, "w") as f:
        g = f.create_group("data/demo_0")
        f["data"].attrs["env_args"] = json.dumps({"env_name": "Lift", "env_kwargs": {"robots": ["Panda"]}})
        g.attrs["num_samples"] = T
        g["actions"] = np.zeros((T, 7))
        obs = g.create_group("obs")
        obs["robot0_eef_pos"] = np.zeros((T, 3))
        obs["robot0_eef_quat"] = np.tile([0.0, 0.0, 0.0, 1.0], (T, 1))
        obs["robot0_gripper_qpos"] = np.zeros((T, 2))
        nbytes = target.stat().st_size
        obs.create_dataset("point_cloud", shape=(nbytes,), dtype="u1", external=[(str(target), 0, nbytes)])
    return path


def test_external_storage_reads_no_server_file(stack, canary, tmp_path):
    h5 = _robomimic_with_external_cloud(tmp_path / "lift.hdf5", canary[0])
    with stack.client() as c, h5.open("rb") as f:
        r = c.post("/v1/datasets", files={"file": ("lift.hdf5", f)}, data={"format": "robomimic"})
    _refused(r, 422, "lift.hdf5", "data/demo_0/obs/point_cloud", "external")
    assert canary[1] not in r.content
    _nothing_leaked(stack, canary)


@pytest.mark.parametrize(
    ("key", "changes", "needle"),
    [
        ("data/point_cloud", {"chunks": [0, 1024, 6]}, "chunks"),
        ("data/state", {"chunks": [0, 7]}, "chunks"),
        ("meta/episode_ends", {"chunks": [0]}, "chunks"),
        ("data/point_cloud", {"shape": ["a", 1024, 6]}, "shape"),
        ("data/action", {"shape": [-3, 7]}, "shape"),
        ("data/point_cloud", {"compressor": {"id": "pickle"}}, "pickle"),
    ],
)
def test_malformed_zarray_is_a_422(stack, canary, tmp_path, key, changes, needle):
    root = _mug_copy(tmp_path)
    _edit_zarray(root, key, **changes)
    _refused(_post(stack, zip_dataset(root, tmp_path / "bad.zip")), 422, key, needle)
    _nothing_leaked(stack, canary)


def test_a_declared_shape_is_refused_from_the_metadata(stack, canary, tmp_path):
    """T = 3e9 rows with a matching episode_ends: refused before any chunk is read or enumerated."""
    root = _mug_copy(tmp_path)
    T = 3_000_000_000
    for key, tail in (("data/point_cloud", [1024, 6]), ("data/state", [7]), ("data/action", [7])):
        _edit_zarray(root, key, shape=[T, *tail], chunks=[1, *tail])
    ends = zarr.open_array(str(root / "meta/episode_ends"), mode="r+")
    ends[-1] = T
    t0 = time.monotonic()
    _refused(_post(stack, zip_dataset(root, tmp_path / "big.zip")), 422, "bytes")
    assert time.monotonic() - t0 < 30
    assert _peak_rss(stack.api.pid) < MAX_API_RSS
    _nothing_leaked(stack, canary)


def _chunk_bomb(tmp_path: Path, T: int = 190_000, N: int = 1024) -> Path:
    """A contract dataset whose all-zero chunks of 1000 frames decode to 24 MB each (4.6 GB in all)
    from a zip of a few hundred kilobytes: one compressed chunk, copied under every chunk name."""
    root = tmp_path / "bomb.zarr"
    g = zarr.open_group(str(root), mode="w")
    comp = Blosc(cname="zstd", clevel=9)
    pc = g.create_dataset("data/point_cloud", shape=(T, N, 6), chunks=(1000, N, 6), dtype="f4", compressor=comp)
    pc[:1000] = 0.0
    for i in range(1, T // 1000):
        shutil.copyfile(root / "data/point_cloud/0.0.0", root / f"data/point_cloud/{i}.0.0")
    for key in ("data/state", "data/action"):
        g.create_dataset(key, data=np.zeros((T, 7), "f4"), chunks=(100_000, 7), compressor=comp)
    g.create_dataset("meta/episode_ends", data=np.array([T], "i8"))
    return zip_dataset(root, tmp_path / "bomb.zip")


def test_a_chunk_bomb_is_refused_before_decoding(stack, canary, tmp_path):
    bomb = _chunk_bomb(tmp_path)
    assert bomb.stat().st_size < 2 << 20
    _refused(_post(stack, bomb), 422, "data/point_cloud")
    assert _peak_rss(stack.api.pid) < MAX_API_RSS
    _nothing_leaked(stack, canary)


def test_a_yaml_alias_bomb_is_refused_fast_and_small(stack, canary, tmp_path):
    levels = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, name = chr(ord("a") + i - 1), chr(ord("a") + i)
        levels.append(f"{name}: &{name} [{','.join(['*' + prev] * 10)}]")
    bomb = tmp_path / "describe.yaml"
    bomb.write_text("\n".join(levels) + "\n")
    assert bomb.stat().st_size < 4096
    t0 = time.monotonic()
    r = _post(stack, zip_dataset(MUG, tmp_path / "mug.zip"), describe=bomb)
    _refused(r, 422, "describe")
    assert time.monotonic() - t0 < 20 and len(r.content) < 4096
    assert _peak_rss(stack.api.pid) < MAX_API_RSS
    _nothing_leaked(stack, canary)


def test_a_huge_attribute_is_refused(stack, canary, tmp_path):
    root = _mug_copy(tmp_path)
    attrs = {"dockanywhere": {"notes": "x" * (20 << 20)}}
    (root / ".zattrs").write_text(json.dumps(attrs))
    _refused(_post(stack, zip_dataset(root, tmp_path / "fat.zip")), 422, ".zattrs")
    _nothing_leaked(stack, canary)


def test_duplicate_authorization_is_refused(stack):
    headers = [("Authorization", "Bearer token-alice"), ("Authorization", "Bearer token-bob")]
    r = httpx.get(f"{stack.url}/v1/datasets", headers=headers)
    _refused(r, 400, "Authorization")


def test_a_large_header_is_refused(stack):
    r = httpx.get(f"{stack.url}/v1/datasets", headers={"Authorization": "Bearer " + "x" * (64 << 10)})
    _refused(r, 431, "DOCKANYWHERE_MAX_HEADER_BYTES")


def test_a_huge_head_is_cut_off_while_it_arrives(stack):
    """The server stops reading a head that never ends: 431 and a closed connection, well before 64 MB."""
    with socket.create_connection(("127.0.0.1", stack.api_port), timeout=30) as sock:
        sock.sendall(b"GET /v1/datasets HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer ")
        sent, answer = 0, b""
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            while sent < 64 << 20:
                sock.sendall(b"x" * (1 << 16))
                sent += 1 << 16
        with contextlib.suppress(ConnectionResetError):
            answer = sock.recv(4096)
    assert sent < 8 << 20, sent
    assert not answer or answer.startswith(b"HTTP/1.1 431"), answer[:80]


def test_the_validator_holds_no_secret(stack):
    """The child that parses uploads gets none of the API's settings, tokens or cloud keys."""
    from dockanywhere.service.ingest import child_env

    env = child_env(stack.env | {"AWS_SESSION_TOKEN": "x", "MY_PASSWORD": "y", "PYTHONPATH": "/p"})
    assert not [k for k in env if k.startswith(("DOCKANYWHERE_", "AWS_")) or "PASSWORD" in k]
    assert env["PYTHONPATH"] == "/p" and "PATH" in env


def test_a_real_upload_still_passes(stack, tmp_path):
    with stack.client() as c:
        r = upload(c, zip_dataset(MUG, tmp_path / "mug.zip"))
        assert r.status_code == 201, r.text
        assert r.json()["summary"]["episodes"] == 3
        assert c.delete(f"/v1/datasets/{r.json()['id']}").status_code == 204


def test_work_queued_for_a_deleted_dataset_stops(make_stack, tmp_path):
    """The inspection queued at upload meets a deleted dataset: the worker drops it and keeps no copy."""
    stack = make_stack(None)
    stack.start_api()
    with stack.client() as c:
        r = upload(c, zip_dataset(MUG, tmp_path / "mug.zip"))
        assert r.status_code == 201, r.text
        dataset_id = r.json()["id"]
        assert c.delete(f"/v1/datasets/{dataset_id}").status_code == 204
    stack.start_worker()
    wait_until(lambda: f"dataset {dataset_id} was deleted" in stack.log_tail(20000), 120, "the dropped inspection")
    assert not (stack.root / "data" / "worker-cache" / "datasets" / dataset_id).exists()
    assert "Traceback" not in stack.log_tail(20000)
