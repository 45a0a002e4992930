"""``dockanywhere serve`` as a newcomer runs it: one command, the API and its embedded worker."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from conftest import MUG, QUICK_RECOVERY, SPECS, TOKEN, free_port, stack_env, upload, wait_job, wait_until, zip_dataset

pytestmark = pytest.mark.service

FLOWER = MUG.parent / "flower.zarr"
# other tests may keep every core busy (pytest-xdist): an idle-priority worker would get no CPU at all
BUSY_MACHINE = {"DOCKANYWHERE_EMBEDDED_WORKER_PRIORITY": "normal"}


def _readyz(url: str) -> dict | None:
    try:
        return httpx.get(f"{url}/readyz", timeout=2).json()
    except httpx.HTTPError:
        return None


def _serve(tmp_path, port: int, **extra: str) -> subprocess.Popen:
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115
    return subprocess.Popen(
        [sys.executable, "-m", "dockanywhere.service.cli", "serve", "--port", str(port)],
        env=stack_env(tmp_path, None, **extra),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _process_tree(pid: int) -> list[int]:
    kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [pid, *(p for k in kids for p in _process_tree(int(k)))]


def _worker_pid(tmp_path, url: str, other_than: int | None = None) -> int:
    """The pid of the embedded worker once /readyz says it is ready (and it is not ``other_than``)."""

    def ready_pid() -> int | None:
        ready = list((tmp_path / "data" / "run").glob("worker-*.ready"))
        if not ready or (r := _readyz(url)) is None or r["status"] != "ready":
            return None
        try:
            pid = int(ready[0].read_text())
        except (FileNotFoundError, ValueError):
            return None
        return pid if pid != other_than else None

    return wait_until(ready_pid, 120, "the embedded worker")


def test_serve_starts_its_worker_again_when_it_dies_and_the_job_finishes(tmp_path):
    """The one-machine stack has one worker: SIGKILLed mid-job (with its pool) it is started again and
    the job it held succeeds (the heartbeat and reaper at ``QUICK_RECOVERY``'s pace), and it ends, after
    its grace (here one second), when serve is SIGKILLed; a torn message file in the embedded broker's
    queue (a writer that died mid-write) is set aside and does not stop the worker."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _serve(tmp_path, port, **QUICK_RECOVERY, DOCKANYWHERE_EMBEDDED_WORKER_GRACE_S="1", **BUSY_MACHINE)
    try:
        first = _worker_pid(tmp_path, url)
        queue = tmp_path / "data" / "broker" / "queue"
        (queue / "000000000000001_torn.augment.msg").write_bytes(b'{"body": "eyJ')
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60) as c:
            ds = upload(c, zip_dataset(FLOWER, tmp_path / "flower.zip"), SPECS / "flower.yaml").json()
            job = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 12}, "seed": 0})
            job_id = job.json()["id"]
            wait_until(lambda: "part" in c.get(f"/v1/jobs/{job_id}").json()["stage"], 120, "a part to start")
            assert (queue / "rejected" / f"{first}-000000000000001_torn.augment.msg").exists()
            for pid in _process_tree(first):
                os.kill(pid, signal.SIGKILL)
            assert c.get(f"/v1/jobs/{job_id}").json()["state"] == "running"
            second = _worker_pid(tmp_path, url, other_than=first)
            done = wait_job(c, job_id, timeout_s=180)
        assert done["state"] == "succeeded", (tmp_path / "serve.log").read_text()[-3000:]
        assert done["result"]["episodes"] == 36
        assert "the worker (pid" in (tmp_path / "serve.log").read_text()
        # serve itself SIGKILLed: its worker must not live on as an orphan taking jobs
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        wait_until(lambda: not _alive(second), 60, "the orphaned worker to stop")
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=60)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (ended, not yet reaped by its new parent) counts as gone
    return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"


def test_serve_is_ready_only_once_its_worker_has_loaded(tmp_path):
    """/readyz says the embedded worker is "starting" until the worker has loaded the engine, then
    "ok"; a job queued after that starts without waiting for imports; stopping removes the ready file."""
    env = stack_env(tmp_path, None, **BUSY_MACHINE)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "dockanywhere.service.cli", "serve", "--port", str(port)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        first = wait_until(lambda: _readyz(url), 30, "the API to answer", every_s=0.05)
        seen = {first["checks"]["worker"]}
        ready = wait_until(
            lambda: (r := _readyz(url)) and seen.add(r["checks"]["worker"]) is None and r["status"] == "ready" and r,
            120,
            "the embedded worker",
        )
        assert ready["checks"] == {"broker": "ok", "store": "ok", "records": "ok", "worker": "ok"}
        assert "starting" in seen, "the API answered only after the worker was up: nothing was checked"
        assert httpx.get(f"{url}/readyz").status_code == 200
        ready_files = list((tmp_path / "data" / "run").glob("worker-*.ready"))
        assert len(ready_files) == 1

        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60) as c:
            ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
            job = c.post(
                "/v1/jobs/augment", json={"dataset_id": ds["id"], "docks": [[0.03, 0.02, 0.05]], "seed": 1}
            ).json()
            done = wait_job(c, job["id"], timeout_s=120)
        assert done["state"] == "succeeded", (tmp_path / "serve.log").read_text()[-3000:]
        worker = int(ready_files[0].read_text())
    finally:
        proc.terminate()  # serve alone, as `kill PID` would: it must stop its worker itself
        code = proc.wait(timeout=60)
        log.close()
    assert code == 128 + signal.SIGTERM
    assert not ready_files[0].exists()
    try:
        os.kill(worker, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not alive, "the embedded worker outlived serve"
