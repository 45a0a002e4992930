"""A dependency down: the API answers 503 with Retry-After (JSON) and names no server to a client
without a token; /readyz gives the reasons only with a token."""

from __future__ import annotations

import httpx
import pytest
from conftest import MUG, TOKEN, free_port, upload, wait_job, zip_dataset

pytestmark = pytest.mark.service


def test_store_down_answers_503_and_hides_the_endpoint(tmp_path, make_stack):
    dead = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    stack = make_stack(None, DOCKANYWHERE_STORAGE_URL="s3://secret-bucket/p", DOCKANYWHERE_S3_ENDPOINT_URL=dead)
    stack.start_api()
    with stack.client() as c:
        r = upload(c, zip_dataset(MUG, tmp_path / "mug.zip"))
    assert r.status_code == 503, r.text
    assert int(r.headers["Retry-After"]) > 0 and "object store" in r.json()["detail"]
    anonymous = httpx.get(f"{stack.url}/readyz")
    assert anonymous.status_code == 503 and anonymous.json()["checks"]["store"] == "unreachable"
    for secret in ("secret-bucket", dead, "127.0.0.1"):
        assert secret not in r.text and secret not in anonymous.text
    detailed = httpx.get(f"{stack.url}/readyz", headers={"Authorization": f"Bearer {TOKEN}"}).json()
    assert detailed["checks"]["store"].startswith("unreachable: ")


def test_distributed_api_is_not_ready_without_workers(redis_server, make_stack):
    stack = make_stack(redis_server.url)
    stack.start_api()
    body = httpx.get(f"{stack.url}/readyz", timeout=10).json()
    assert body["status"] == "not ready" and body["checks"]["worker"] == "no worker answers", body


def test_artifact_reads_while_the_store_is_down_answer_503(tmp_path, moto_s3, make_stack):
    from test_e2e import s3_env

    env = s3_env(moto_s3)
    stack = make_stack(None, **env)
    stack.start_api()
    stack.start_worker()
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 1}})
        job = wait_job(c, r.json()["id"])
        assert job["state"] == "succeeded", (job, stack.log_tail())
        moto_s3.stop()
        try:
            answers = [
                c.get(f"/v1/jobs/{job['id']}/artifacts"),
                c.get(f"/v1/jobs/{job['id']}/artifacts/report.json"),
                upload(c, zip_dataset(MUG, tmp_path / "again.zip")),
            ]
        finally:
            moto_s3.start()
    for r in answers:
        assert r.status_code == 503 and r.headers["Retry-After"] == "10", r.text
        assert r.json()["detail"].startswith("the object store is unreachable")
        assert moto_s3.endpoint_url not in r.text and env["DOCKANYWHERE_STORAGE_URL"].split("/")[2] not in r.text
