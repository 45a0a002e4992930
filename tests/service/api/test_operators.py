"""What operators need over HTTP: per-token quotas (429 with a message), deleting datasets and a job's
artifacts, and tokens with ids that can be rotated."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from conftest import MUG, upload, wait_job, zip_dataset

pytestmark = pytest.mark.service


def _client(stack, token: str) -> httpx.Client:
    return httpx.Client(base_url=stack.url, headers={"Authorization": f"Bearer {token}"}, timeout=60)


def test_quotas_answer_429_with_a_message(tmp_path, make_stack):
    stack = make_stack(None, DOCKANYWHERE_MAX_ACTIVE_JOBS_PER_TOKEN="1", DOCKANYWHERE_MAX_OUTPUTS_PER_REQUEST="6")
    stack.start_api()  # no worker: the first job stays queued
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 3}})
        assert r.status_code == 429 and "9 output episodes" in r.json()["detail"] and "6" in r.json()["detail"]
        assert c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 2}}).status_code == 202
        r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 1}})
        assert r.status_code == 429 and "1 jobs queued or running" in r.json()["detail"], r.text
        r = c.post("/v1/jobs/train", json={"dataset_id": ds["id"]})
        assert r.status_code == 429


def test_delete_dataset_and_artifacts(tmp_path, shared_stack):
    stack = shared_stack
    store = stack.env["DOCKANYWHERE_DATA_DIR"] + "/store"
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        job = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 1}}).json()
        r = c.delete(f"/v1/datasets/{ds['id']}")
        assert r.status_code == 409 and job["id"] in r.json()["detail"]  # still in use
        job = wait_job(c, job["id"])
        assert job["state"] == "succeeded", (job, stack.log_tail())
        assert c.delete(f"/v1/datasets/{ds['id']}").status_code == 204
        assert c.get(f"/v1/datasets/{ds['id']}").status_code == 404
        assert c.delete(f"/v1/datasets/{ds['id']}").status_code == 404
        assert not _files(store, f"datasets/{ds['id']}")
        names = {a["name"] for a in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
        assert {"dataset.zarr.zip", "dock_map.png", "report.json", "viewer/episode_0.html"} <= names
        assert c.delete(f"/v1/jobs/{job['id']}/artifacts").status_code == 204
        assert c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"] == []
        assert c.get(f"/v1/jobs/{job['id']}").json()["state"] == "succeeded"  # the record stays
        assert not _files(store, f"jobs/{job['id']}")


def _files(store: str, prefix: str) -> list:
    root = Path(store) / prefix
    return [p for p in root.rglob("*") if p.is_file()] if root.exists() else []


def test_a_rotated_token_keeps_its_data(tmp_path, make_stack):
    first = make_stack(None, DOCKANYWHERE_API_TOKENS="alice:old-secret")
    first.start_api()
    with _client(first, "old-secret") as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
    first.stop_api()
    first.env["DOCKANYWHERE_API_TOKENS"] = "alice:new-secret"
    first.start_api()
    with _client(first, "new-secret") as c:
        assert c.get(f"/v1/datasets/{ds['id']}").status_code == 200
    with _client(first, "old-secret") as c:
        assert c.get(f"/v1/datasets/{ds['id']}").status_code == 401
