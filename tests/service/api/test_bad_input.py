"""Bad input over HTTP: each gets its status code and a message naming the problem, never a 5xx."""

from __future__ import annotations

import io
import json
import shutil
import stat
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
import zarr
from conftest import MUG, OTHER_TOKEN, TOKEN, Stack, stack_env, upload, zip_dataset

pytestmark = pytest.mark.service

LIMIT = 8 << 20  # a small upload limit for this stack, so the over-limit case is cheap


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Stack:
    root = tmp_path_factory.mktemp("bad-input")
    s = Stack(
        root,
        stack_env(root, None, DOCKANYWHERE_MAX_UPLOAD_BYTES=str(LIMIT), DOCKANYWHERE_MAX_UNZIPPED_BYTES=str(4 * LIMIT)),
    )
    s.start_api()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def dataset_id(stack, tmp_path_factory) -> str:
    with stack.client() as c:
        r = upload(c, zip_dataset(MUG, tmp_path_factory.mktemp("z") / "mug.zip"))
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _zip(tmp: Path, entries: dict[str, bytes], symlink: str | None = None) -> Path:
    path = tmp / "x.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            z.writestr(info, "/etc/passwd")
    return path


def _post_zip(stack: Stack, path: Path, describe: bool = True) -> httpx.Response:
    with stack.client() as c:
        return upload(
            c, path, describe=Path(__file__).resolve().parents[2] / "data/demogen/mug.yaml" if describe else None
        )


def _detail(r: httpx.Response) -> str:
    return r.json()["detail"]


def test_not_a_zip(stack, tmp_path):
    (tmp_path / "x.zip").write_bytes(b"this is not a zip file at all")
    r = _post_zip(stack, tmp_path / "x.zip")
    assert r.status_code == 422 and "zip" in _detail(r).lower()


def test_truncated_zip(stack, tmp_path):
    full = zip_dataset(MUG, tmp_path / "mug.zip").read_bytes()
    (tmp_path / "x.zip").write_bytes(full[: len(full) // 2])
    r = _post_zip(stack, tmp_path / "x.zip")
    assert r.status_code == 422, r.text


@pytest.mark.parametrize("name", ["../evil/.zgroup", "/abs/.zgroup", "a/../../b"])
def test_unsafe_paths(stack, tmp_path, name):
    r = _post_zip(stack, _zip(tmp_path, {".zgroup": b'{"zarr_format": 2}', name: b"x"}))
    assert r.status_code == 422 and ("path" in _detail(r).lower() or ".." in _detail(r)), _detail(r)


def test_symlink_entry(stack, tmp_path):
    r = _post_zip(stack, _zip(tmp_path, {".zgroup": b'{"zarr_format": 2}'}, symlink="data/link"))
    assert r.status_code == 422 and "link" in _detail(r).lower(), _detail(r)


def test_zip_bomb(stack, tmp_path):
    # 200 MB of zeros deflates to ~200 kB: far over this stack's 32 MB unzipped limit
    path = tmp_path / "bomb.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(".zgroup", b'{"zarr_format": 2}')
        with z.open("data/big", "w", force_zip64=True) as f:
            for _ in range(200):
                f.write(bytes(1 << 20))
    assert path.stat().st_size < LIMIT
    r = _post_zip(stack, path)
    assert r.status_code == 422 and ("uncompressed" in _detail(r).lower() or "limit" in _detail(r).lower()), r.text


@pytest.mark.parametrize("over", [100 << 10, 2 << 20])  # caught while copying / by the body limit
def test_upload_over_the_size_limit(stack, tmp_path, over):
    path = tmp_path / "big.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr("noise", np.random.default_rng(0).bytes(LIMIT + over))
    r = _post_zip(stack, path)
    assert r.status_code == 413, r.text
    assert _detail(r) == f"upload over the limit of {LIMIT} bytes (DOCKANYWHERE_MAX_UPLOAD_BYTES)"


def test_valid_zip_invalid_zarr(stack, tmp_path):
    bad = tmp_path / "bad.zarr"
    shutil.copytree(MUG, bad)
    for p in [bad, *bad.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    root = zarr.open(str(bad), "r+")
    a = root["data/action"][:]
    a[10, 2] = np.nan
    root["data/action"][:] = a
    r = _post_zip(stack, zip_dataset(bad, tmp_path / "bad.zip"))
    assert r.status_code == 422 and "data/action: NaN at frame 10" in _detail(r), _detail(r)
    shutil.rmtree(bad / "meta")
    r = _post_zip(stack, zip_dataset(bad, tmp_path / "bad2.zip"))
    assert r.status_code == 422 and "episode_ends" in _detail(r), _detail(r)


def test_no_description_for_an_undescribed_source(stack, tmp_path):
    r = _post_zip(stack, zip_dataset(MUG, tmp_path / "mug.zip"), describe=False)
    assert r.status_code == 422 and "dockanywhere" in _detail(r), _detail(r)


def test_bad_describe_yaml(stack, tmp_path):
    with stack.client() as c:
        files = {
            "file": ("mug.zip", zip_dataset(MUG, tmp_path / "mug.zip").open("rb"), "application/zip"),
            "describe": ("d.yaml", b"rotation: [unclosed", "application/yaml"),
        }
        r = c.post("/v1/datasets", files=files)
    assert r.status_code == 422 and "describe" in _detail(r)


def test_oversized_describe_is_refused_not_truncated(stack, tmp_path):
    with stack.client() as c:
        files = {
            "file": ("mug.zip", zip_dataset(MUG, tmp_path / "mug.zip").open("rb"), "application/zip"),
            "describe": ("d.yaml", b"# " + b"x" * (1 << 20) + b"\nrotation: euler_xyz\n", "application/yaml"),
        }
        r = c.post("/v1/datasets", files=files)
    assert r.status_code == 422 and "describe: over" in _detail(r)


def test_unknown_dataset_and_job(stack):
    with stack.client() as c:
        assert c.get("/v1/datasets/0123456789abcdef").status_code == 404
        r = c.post("/v1/jobs/augment", json={"dataset_id": "nope", "sample": {"count": 2}})
        assert r.status_code == 404 and "nope" in _detail(r)
        assert c.get("/v1/jobs/nope").status_code == 404
        assert c.delete("/v1/jobs/nope").status_code == 404
        assert c.get("/v1/jobs/nope/artifacts/report.json").status_code == 404


def test_another_users_job(stack, dataset_id):
    with stack.client() as c:
        job_id = c.post("/v1/jobs/augment", json={"dataset_id": dataset_id, "sample": {"count": 1}}).json()["id"]
    with stack.client(OTHER_TOKEN) as other:
        assert other.get(f"/v1/jobs/{job_id}").status_code == 404
        assert other.delete(f"/v1/jobs/{job_id}").status_code == 404
        r = other.post("/v1/jobs/augment", json={"dataset_id": dataset_id, "sample": {"count": 1}})
        assert r.status_code == 404
    with stack.client() as c:
        assert c.delete(f"/v1/jobs/{job_id}").json()["state"] == "cancelled"


@pytest.mark.parametrize(
    "body, where",
    [
        (b'{"dataset_id": "x", "sample": {"count": 2}', "json"),  # malformed JSON
        (b'{"dataset_id": "D", "docks": [["0.1", "0", "0"]]}', "docks"),  # strings
        (b'{"dataset_id": "D", "docks": [[NaN, 0, 0]]}', "docks"),  # NaN (Python's JSON reads it)
        (b'{"dataset_id": "D", "docks": [[0.1, 0]]}', "docks"),  # two numbers
        (b'{"dataset_id": "D"}', "docks"),  # neither docks nor sample
        (b'{"dataset_id": "D", "sample": {"count": 0}}', "count"),
        (b'{"dataset_id": "D", "sample": {"count": 2, "yaw_deg": [10, -10]}}', "yaw_deg"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "options": {"planner": "magic"}}', "planner"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "episodes": [99]}', "episodes"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "options": {"validate": "bogus"}}', "options.validate"),
        (
            b'{"dataset_id": "D", "sample": {"count": 2}, "options": {"validate": "sim", "sim_task": "Doom"}}',
            "options.sim_task",
        ),
        (b'{"dataset_id": "D", "sample": {"count": 2, "bearing_deg": [-200, 0]}}', "bearing_deg"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "options": {"boundaries": [0, 5, 5, 39]}}', "boundaries"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "episodes": []}', "episodes"),
        (b'{"dataset_id": "D", "sample": {"count": 2}, "episodes": [1, 0, 1]}', "episodes"),
        # mug was recorded by DemoGen, not in the simulator: nothing to replay
        (
            b'{"dataset_id": "D", "sample": {"count": 2}, "options": {"validate": "sim", "sim_task": "PickCube-v1"}}',
            "options.validate",
        ),
    ],
)
def test_bad_job_requests(stack, dataset_id, body, where):
    with stack.client() as c:
        r = c.post(
            "/v1/jobs/augment",
            content=body.replace(b'"D"', json.dumps(dataset_id).encode()),
            headers={"Content-Type": "application/json"},
        )
    assert r.status_code == 422, r.text
    assert where in _detail(r).lower() or where in json.dumps(r.json()).lower(), r.text


def test_auth_required(stack):
    assert httpx.post(f"{stack.url}/v1/datasets", files={"file": ("x.zip", io.BytesIO(b"x"))}).status_code == 401
    r = httpx.get(f"{stack.url}/v1/jobs", headers={"Authorization": f"Basic {TOKEN}"})
    assert r.status_code == 401


def test_bad_train_and_evaluate_requests(stack, dataset_id):
    with stack.client() as c:
        r = c.post("/v1/jobs/train", json={"dataset_id": dataset_id, "augment_job_id": "x"})
        assert r.status_code == 422 and "not both" in _detail(r)
        assert c.post("/v1/jobs/train", json={"augment_job_id": "nope"}).status_code == 404
        queued = c.post("/v1/jobs/augment", json={"dataset_id": dataset_id, "sample": {"count": 1}}).json()["id"]
        r = c.post("/v1/jobs/train", json={"augment_job_id": queued})
        assert r.status_code == 409 and "succeeded augment job" in _detail(r)
        c.delete(f"/v1/jobs/{queued}")
        r = c.post("/v1/jobs/train", json={"dataset_id": dataset_id, "epochs": "3"})
        assert r.status_code == 422
        r = c.post("/v1/jobs/evaluate", json={"checkpoint_job_id": "x", "docks": [[0, 0, 0]]})
        assert r.status_code == 404 and "x" in _detail(r)
        r = c.post("/v1/jobs/evaluate", json={"checkpoint_job_id": queued, "docks": [[0, 0, 0]]})
        assert r.status_code == 409 and "succeeded train job" in _detail(r)
        r = c.post("/v1/jobs/evaluate", json={"checkpoint_job_id": queued, "docks": [[0, 0, 0]], "task": "Doom"})
        assert r.status_code == 422
        r = c.post("/v1/jobs/evaluate", json={"checkpoint_job_id": queued, "docks": [[0, 0, 0]] * 10, "episodes": 50})
        assert r.status_code == 422 and "500 closed-loop runs" in _detail(r), r.text


@pytest.mark.parametrize("path", ["/v1/jobs", "/v1/datasets"])
@pytest.mark.parametrize("offset", ["9223372036854775808", "99999999999999999999999"])
def test_huge_offsets_are_refused_by_name(stack, path, offset):
    with stack.client() as c:
        r = c.get(path, params={"offset": offset})
    assert r.status_code == 422 and "offset" in _detail(r), r.text


def test_deeply_nested_inputs_are_refused(stack, tmp_path):
    deep = b"[" * 20000 + b"]" * 20000
    with stack.client() as c:
        r = c.post("/v1/jobs/augment", content=deep, headers={"Content-Type": "application/json"})
        assert r.status_code in (400, 422) and "body" in _detail(r), r.text
        zipped = zip_dataset(MUG, tmp_path / "mug.zip")
        files = {
            "file": ("mug.zip", zipped.open("rb"), "application/zip"),
            "describe": ("d.yaml", b"a: " + b"[" * 20000 + b"]" * 20000, "application/yaml"),
        }
        r = c.post("/v1/datasets", files=files)
    assert r.status_code == 422 and "describe" in _detail(r), r.text


def test_upload_error_names_no_server_path(stack, tmp_path):
    r = _post_zip(stack, zip_dataset(MUG, tmp_path / "mug.zip"), describe=False)
    assert r.status_code == 422, r.text
    data_dir = stack.env["DOCKANYWHERE_DATA_DIR"]
    assert data_dir not in r.text and "/tmp" not in r.text and "upload-" not in r.text, r.text
    assert _detail(r).startswith("dockanywhere: mug.zip has no")


def test_train_num_points_over_the_datasets_n(stack, dataset_id):
    with stack.client() as c:
        r = c.post("/v1/jobs/train", json={"dataset_id": dataset_id, "num_points": 2048})
    assert r.status_code == 422 and "num_points" in _detail(r) and "1024" in _detail(r), r.text


def test_evaluate_needs_a_policy_trained_on_simulator_data(stack, dataset_id):
    from dockanywhere.service.records import Records, owner_id

    # a train job on mug (DemoGen data, no meta/env_seed) that succeeded, as its worker would record it
    records = Records(f"sqlite:///{stack.env['DOCKANYWHERE_DATA_DIR']}/dockanywhere.db")
    job = records.create_job(owner_id(TOKEN), "train", {"dataset_id": dataset_id, "preset": "simple_dp3"})
    assert records.mark_running(job.id) and records.mark_succeeded(job.id, {"epochs": 1})
    with stack.client() as c:
        r = c.post("/v1/jobs/evaluate", json={"checkpoint_job_id": job.id, "docks": [[-0.6, 0, 0]]})
    assert r.status_code == 422 and "checkpoint_job_id" in _detail(r) and "simulator" in _detail(r), r.text
