"""Faults, each on real processes: a worker killed mid-job, Redis restarted with a job queued or running,
the object store down for a while, and a cancelled job. Every faulted job must finish within 3 minutes of
the fault. The heartbeat, stale time and reaper run at ``QUICK_RECOVERY``'s pace (the defaults'
proportions at a fifth of the time); the broker's visibility timeout keeps its default (an hour)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import boto3
import numpy as np
import pytest
from conftest import MUG, QUICK_RECOVERY, upload, wait_job, wait_until, zip_dataset
from test_e2e import arrays, cli_augment, s3_env

pytestmark = pytest.mark.service

FLOWER = MUG.parent / "flower.zarr"
FLOWER_SPEC = Path(__file__).resolve().parents[2] / "data" / "demogen" / "flower.yaml"
WITHIN_S = 180
STALE_S = float(QUICK_RECOVERY["DOCKANYWHERE_HEARTBEAT_STALE_S"])


def _parts_computed(stack) -> list[int]:
    """The parts the workers computed (once each, if no work was repeated), from their logs."""
    return sorted(int(m) for m in re.findall(r"augmented part (\d+)", stack.log_tail(10**7)))


def _dataset_zip(c, job_id: str) -> bytes:
    r = c.get(f"/v1/jobs/{job_id}/artifacts/dataset.zarr.zip", follow_redirects=True)
    assert r.status_code == 200, r.text
    return r.content


def _submit(c, dataset_id: str, count: int = 4, seed: int = 0) -> str:
    r = c.post("/v1/jobs/augment", json={"dataset_id": dataset_id, "sample": {"count": count}, "seed": seed})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _store_keys(moto_s3, prefix: str) -> list[str]:
    s3 = boto3.client(
        "s3",
        endpoint_url=moto_s3.endpoint_url,
        region_name="us-east-1",
        aws_access_key_id="testing",
        aws_secret_access_key="testing",
    )
    pages = s3.get_paginator("list_objects_v2").paginate(Bucket=moto_s3.bucket, Prefix=prefix)
    return sorted(o["Key"] for p in pages for o in p.get("Contents", []))


def test_worker_killed_mid_job_another_finishes_it(tmp_path, redis_server, moto_s3, make_stack):
    env = s3_env(moto_s3)  # the broker's visibility timeout stays at its default (an hour)
    stack = make_stack(redis_server.url, **env, **QUICK_RECOVERY)
    stack.start_api()
    first = stack.start_worker()
    with stack.client() as c:
        ds = upload(c, zip_dataset(FLOWER, tmp_path / "flower.zip"), FLOWER_SPEC).json()
        job_id = _submit(c, ds["id"], count=12)
        wait_until(lambda: "part" in c.get(f"/v1/jobs/{job_id}").json()["stage"], 120, "a part to start")
        stack.kill_worker(first)  # SIGKILL, mid-part: its message stays unacknowledged
        assert c.get(f"/v1/jobs/{job_id}").json()["state"] == "running"
        stack.start_worker()
        job = wait_job(c, job_id, timeout_s=WITHIN_S)
        assert job["state"] == "succeeded", (job, stack.log_tail())
    prefix = env["DOCKANYWHERE_STORAGE_URL"].split("/", 3)[3]
    keys = _store_keys(moto_s3, f"{prefix}/jobs/{job_id}/")
    assert [k.split("/artifacts/", 1)[1] for k in keys] == [
        "dataset.zarr.zip",
        "dock_map.png",
        "report.json",
        *(f"viewer/episode_{i}.html" for i in range(3)),
    ], keys
    with stack.client() as c:
        report = c.get(f"/v1/jobs/{job_id}/artifacts/report.json", follow_redirects=True).json()
    assert len(report["episodes"]) == job["result"]["episodes"] == 36  # no episode twice, none missing
    assert [e["source_episode"] for e in report["episodes"]] == sorted(e["source_episode"] for e in report["episodes"])


def test_redis_restarted_with_job_queued_still_completes(tmp_path, redis_server, make_stack):
    stack = make_stack(redis_server.url, **QUICK_RECOVERY)
    stack.start_api()
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        job_id = _submit(c, ds["id"])
        assert c.get(f"/v1/jobs/{job_id}").json()["state"] == "queued"
    redis_server.stop()  # this Redis keeps nothing on disk: the queued message is gone
    redis_server.start()
    stack.stop_api()
    stack.start_api()  # start-up re-queues jobs that were accepted but never started
    stack.start_worker()
    with stack.client() as c:
        job = wait_job(c, job_id)
        assert job["state"] == "succeeded", (job, stack.log_tail())
        assert job["result"]["episodes"] == 12


def test_redis_restarted_mid_job_output_equals_undisturbed_run(tmp_path, redis_server, make_stack):
    stack = make_stack(redis_server.url, **QUICK_RECOVERY)
    stack.start_api()
    stack.start_worker()
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        job_id = _submit(c, ds["id"], count=3, seed=2)
        wait_until(lambda: "part" in c.get(f"/v1/jobs/{job_id}").json()["stage"], 120, "a part to start")
        redis_server.stop()  # nothing on disk: the queued parts and the running part's message are gone
        redis_server.start()
        t0 = time.monotonic()
        job = wait_job(c, job_id, timeout_s=WITHIN_S)
        assert job["state"] == "succeeded", (job, stack.log_tail())
        assert time.monotonic() - t0 < WITHIN_S
        disturbed = _dataset_zip(c, job_id)
        undisturbed = wait_job(c, _submit(c, ds["id"], count=3, seed=2))
        assert undisturbed["state"] == "succeeded"
        assert disturbed == _dataset_zip(c, undisturbed["id"])
        assert job["result"]["episodes"] == undisturbed["result"]["episodes"] > 0


def test_store_down_for_the_stale_time_mid_job_no_part_computed_twice(tmp_path, redis_server, moto_s3, make_stack):
    """The store stays down as long as a silent step takes to look dead (the stale time), yet the progress
    never goes back and no part is computed twice."""
    stack = make_stack(redis_server.url, **s3_env(moto_s3), **QUICK_RECOVERY)
    stack.start_api()
    stack.start_worker()
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        job_id = _submit(c, ds["id"], count=3)
        wait_until(lambda: "part" in c.get(f"/v1/jobs/{job_id}").json()["stage"], 120, "a part to start")
        moto_s3.stop()
        try:
            wait_until(
                lambda: "waiting for storage" in c.get(f"/v1/jobs/{job_id}").json()["stage"],
                90,
                "the worker to wait for the store",
            )
            seen = [c.get(f"/v1/jobs/{job_id}").json()["progress"]]
            t_end = time.monotonic() + STALE_S
            while time.monotonic() < t_end:
                seen.append(c.get(f"/v1/jobs/{job_id}").json()["progress"])
                time.sleep(1)
        finally:
            moto_s3.start()
        job = wait_job(c, job_id, timeout_s=WITHIN_S)
        assert job["state"] == "succeeded", (job, stack.log_tail())
    assert seen == sorted(seen) and seen[0] > 0, (seen, stack.log_tail(30000))  # the outage kept the progress
    assert _parts_computed(stack) == [0, 1, 2], stack.log_tail()


def test_store_down_for_a_while_job_retries(tmp_path, redis_server, moto_s3, make_stack):
    stack = make_stack(redis_server.url, **s3_env(moto_s3), **QUICK_RECOVERY)
    stack.start_api()
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        moto_s3.stop()
        try:
            job_id = _submit(c, ds["id"])
            stack.start_worker()
            wait_until(
                lambda: "waiting for storage" in c.get(f"/v1/jobs/{job_id}").json()["stage"],
                90,
                "the worker to retry on the store outage",
            )
            time.sleep(1)
        finally:
            moto_s3.start()
        job = wait_job(c, job_id, timeout_s=180)
        assert job["state"] == "succeeded", (job, stack.log_tail())
    assert "storage unavailable" not in stack.log_tail(20000)


def test_cancelled_job_stops_and_says_so(tmp_path, local_stack):
    # a stack of its own (not shared_stack): the worker's log must say that this job stopped
    stack = local_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(FLOWER, tmp_path / "flower.zip"), FLOWER_SPEC).json()
        job_id = _submit(c, ds["id"], count=20)
        wait_until(lambda: "part" in c.get(f"/v1/jobs/{job_id}").json()["stage"], 120, "a part to start")
        r = c.delete(f"/v1/jobs/{job_id}")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        assert c.delete(f"/v1/jobs/{job_id}").status_code == 409
        time.sleep(6)  # the worker notices at its next progress report and stops
        job = c.get(f"/v1/jobs/{job_id}").json()
        assert job["state"] == "cancelled" and job["result"] is None
        assert c.get(f"/v1/jobs/{job_id}/artifacts").json()["items"] == []
    store = Path(stack.env["DOCKANYWHERE_DATA_DIR"]) / "store" / "jobs" / job_id
    assert not (store / "artifacts").exists()
    assert not (store / "parts").exists() or not any((store / "parts").iterdir())
    cache = Path(stack.env["DOCKANYWHERE_DATA_DIR"]) / "worker-cache" / "parts" / job_id
    assert not cache.exists()
    assert "stopped" in stack.log_tail(20000) or "cancelled" in stack.log_tail(20000)


def test_same_request_twice_gives_identical_datasets(tmp_path, shared_stack):
    """Idempotent outputs: two jobs of the same request produce byte-identical dataset zips."""
    stack = shared_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        blobs = []
        for _ in range(2):
            job = wait_job(c, _submit(c, ds["id"], count=2, seed=5))
            assert job["state"] == "succeeded"
            blobs.append(c.get(f"/v1/jobs/{job['id']}/artifacts/dataset.zarr.zip").content)
    assert blobs[0] == blobs[1]
    want = arrays(cli_augment(tmp_path, "--docks", "2", "--seed", "5"))
    assert len(np.asarray(want["meta/episode_ends"])) == job["result"]["episodes"]
