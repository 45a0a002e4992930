"""The end-to-end check over real HTTP: Redis broker, a worker process, S3 (moto) and PostgreSQL."""

from __future__ import annotations

import uuid
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
import zarr
from conftest import MUG, OTHER_TOKEN, SPECS, upload, wait_job, wait_until, zip_dataset
from dockanywhere.core.cli import main as cli_main

pytestmark = pytest.mark.service


def arrays(path: Path) -> dict[str, np.ndarray]:
    root = zarr.open(str(path), "r")
    return {f"{g}/{k}": root[g][k][:] for g in ("data", "meta") for k in root[g].array_keys()}


def cli_augment(tmp: Path, *args: str) -> Path:
    out = tmp / "cli.zarr"
    assert (
        cli_main(
            ["augment", str(MUG), "--describe", str(SPECS / "mug.yaml"), "--out", str(out), "--no-progress", *args]
        )
        == 0
    )
    return out


def s3_env(moto_s3, pg_url: str | None = None) -> dict[str, str]:
    env = {
        "DOCKANYWHERE_STORAGE_URL": f"s3://{moto_s3.bucket}/t-{uuid.uuid4().hex[:8]}",
        "DOCKANYWHERE_S3_ENDPOINT_URL": moto_s3.endpoint_url,
    }
    if pg_url:
        env["DOCKANYWHERE_DATABASE_URL"] = pg_url
    return env


def test_upload_augment_download_equals_cli(tmp_path, redis_server, moto_s3, pg_url, make_stack):
    stack = make_stack(redis_server.url, **s3_env(moto_s3, pg_url))
    stack.start_api()
    stack.start_worker()
    with stack.client() as c:
        r = upload(c, zip_dataset(MUG, tmp_path / "mug.zip"))
        assert r.status_code == 201, r.text
        ds = r.json()
        assert ds["summary"]["episodes"] == 3 and ds["summary"]["points_per_frame"] == 1024
        r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "sample": {"count": 4}, "seed": 0})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        job = wait_job(c, job_id)
        assert job["state"] == "succeeded", (job, stack.log_tail())
        assert job["progress"] == 1.0 and job["result"]["episodes"] == 12 and job["finished_at"]

        names = {a["name"]: a for a in c.get(f"/v1/jobs/{job_id}/artifacts").json()["items"]}
        assert set(names) == {
            "dataset.zarr.zip",
            "report.json",
            "dock_map.png",
            *(f"viewer/episode_{i}.html" for i in range(3)),
        }
        r = c.get(f"/v1/jobs/{job_id}/artifacts/dataset.zarr.zip")
        assert r.status_code == 307  # S3: a presigned URL, fetched without our token
        blob = httpx.get(r.headers["location"]).content
        assert len(blob) == names["dataset.zarr.zip"]["size_bytes"]
        (tmp_path / "got.zip").write_bytes(blob)
        with zipfile.ZipFile(tmp_path / "got.zip") as z:
            z.extractall(tmp_path / "got")
        got = next(p for p in (tmp_path / "got").rglob(".zgroup")).parent
        want = arrays(cli_augment(tmp_path, "--docks", "4", "--seed", "0"))
        have = arrays(got)
        assert want.keys() == have.keys()
        for k in want:
            np.testing.assert_array_equal(want[k], have[k], err_msg=k)

        info = wait_until(
            lambda: (d := c.get(f"/v1/datasets/{ds['id']}").json())["inspect_state"] == "ready" and d,
            60,
            "the dataset's inspection",
        )
        assert [s["kind"] for s in info["inspect"]["parsed"][0]["segments"]] == ["motion", "skill", "motion", "skill"]
        listed = c.get("/v1/jobs", params={"state": "succeeded"}).json()
        assert [j["id"] for j in listed["items"]] == [job_id] and listed["total"] == 1

    with stack.client(OTHER_TOKEN) as other:  # another token sees none of it
        assert other.get(f"/v1/jobs/{job_id}").status_code == 404
        assert other.get(f"/v1/datasets/{ds['id']}").status_code == 404
        assert other.get(f"/v1/jobs/{job_id}/artifacts/report.json").status_code == 404
        assert other.get("/v1/jobs").json()["total"] == 0
    assert httpx.get(f"{stack.url}/v1/jobs/{job_id}").status_code == 401
    assert httpx.get(f"{stack.url}/v1/jobs", headers={"Authorization": "Bearer nope"}).status_code == 401
    assert httpx.get(f"{stack.url}/readyz").json()["status"] == "ready"


def test_one_machine_default_streams_artifacts(tmp_path, shared_stack):
    """No Redis, no S3: the embedded broker and a local store; downloads stream with Content-Length."""
    stack = shared_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        body = {"dataset_id": ds["id"], "docks": [[0.03, 0.02, 0.05], [-0.02, 0.03, -0.05]], "seed": 1}
        job = wait_job(c, c.post("/v1/jobs/augment", json=body).json()["id"])
        assert job["state"] == "succeeded", (job, stack.log_tail())
        r = c.get(f"/v1/jobs/{job['id']}/artifacts/report.json")
        assert r.status_code == 200 and int(r.headers["content-length"]) == len(r.content)
        report = r.json()
        assert {tuple(e["dock"]) for e in report["episodes"]} <= {(0.03, 0.02, 0.05), (-0.02, 0.03, -0.05)}
        png = c.get(f"/v1/jobs/{job['id']}/artifacts/dock_map.png")
        assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
    want = arrays(cli_augment(tmp_path, "--dock=0.03,0.02,0.05", "--dock=-0.02,0.03,-0.05", "--seed", "1"))
    assert len(report["episodes"]) == len(np.asarray(want["meta/episode_ends"]))


def test_augment_train_evaluate_chain(tmp_path, shared_stack):
    """sim-recorded demo -> augment -> train (queue "train") -> a checkpoint that loads and acts
    -> evaluate it closed loop in ManiSkill (queue "sim") at a dock it never saw."""
    import pytest

    pytest.importorskip("mani_skill", reason="the simulator is installed by scripts/setup_sim.sh")
    import torch
    from dockanywhere.core.sim.record import record
    from dockanywhere.core.training import load_policy

    rec = record("PickCube-v1", 1, 3, tmp_path / "pick.zarr")
    assert rec["complete"]
    stack = shared_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(tmp_path / "pick.zarr", tmp_path / "pick.zip"), describe=None).json()
        aug = wait_job(
            c,
            c.post(
                "/v1/jobs/augment",
                json={"dataset_id": ds["id"], "sample": {"count": 1}, "options": {"scale_frames": True}},
            ).json()["id"],
        )
        assert aug["state"] == "succeeded", (aug, stack.log_tail())
        r = c.post(
            "/v1/jobs/train", json={"augment_job_id": aug["id"], "epochs": 1, "batch_size": 16, "num_points": 64}
        )
        assert r.status_code == 202, r.text
        job = wait_job(c, r.json()["id"], timeout_s=300)
        assert job["state"] == "succeeded", (job, stack.log_tail())
        assert job["result"]["steps"] >= 1 and job["result"]["samples_per_s"] > 0
        names = {a["name"] for a in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
        assert names == {"checkpoint.zip", "loss.png", "tensorboard.zip", "run.json"}
        (tmp_path / "ckpt.zip").write_bytes(c.get(f"/v1/jobs/{job['id']}/artifacts/checkpoint.zip").content)
        with zipfile.ZipFile(tmp_path / "ckpt.zip") as z:
            z.extractall(tmp_path / "ckpt")
        policy = load_policy(tmp_path / "ckpt", device="cpu")
        src = zarr.open(str(tmp_path / "pick.zarr"), "r")
        obs = {
            "point_cloud": torch.from_numpy(src["data/point_cloud"][:2, :64, :3][None]),
            "agent_pos": torch.from_numpy(src["data/state"][:2][None]),
        }
        act = policy.predict_action(obs)["action"]
        assert act.shape == (1, policy.config.n_action_steps, src["data/action"].shape[1])
        assert torch.isfinite(act).all()

        run = c.get(f"/v1/jobs/{job['id']}/artifacts/run.json").text
        assert stack.env["DOCKANYWHERE_DATA_DIR"] not in run and f"augment job {aug['id']}" in run
        for doc in (tmp_path / "ckpt").rglob("*.json"):
            assert stack.env["DOCKANYWHERE_DATA_DIR"] not in doc.read_text(), doc

        def evaluate(episodes: int):
            body = {"checkpoint_job_id": job["id"], "task": "PickCube-v1", "docks": [[-0.6, 0.05, 0.1]], "seed": 7}
            return c.post("/v1/jobs/evaluate", json={**body, "episodes": episodes})

        r = evaluate(2)
        assert r.status_code == 202, r.text
        seen = []
        ev = wait_until(
            lambda: (
                (j := c.get(f"/v1/jobs/{r.json()['id']}").json())
                and (seen.append((j["progress"], j["stage"])) or j["state"] in ("succeeded", "failed") and j)
            ),
            300,
            "the evaluate job",
            every_s=0.3,
        )
        assert ev["state"] == "succeeded", (ev, stack.log_tail())
        assert ("episode 1/2" in {stage for _, stage in seen}) and [p for p, _ in seen] == sorted(p for p, _ in seen)
        table = c.get(f"/v1/jobs/{ev['id']}/artifacts/results.json").json()
        assert table["task"] == "PickCube-v1" and table["seeds"] == [7, 8]
        assert table["docks"][0]["dock"] == [-0.6, 0.05, 0.1] and table["overall"]["episodes"] == 2
        assert ev["result"]["overall"] == table["overall"]
        assert table["rollout"]["seed"] == 7 and table["rollout"]["steps"] >= 1
        viewer = c.get(f"/v1/jobs/{ev['id']}/artifacts/viewer/rollout.html")
        assert viewer.status_code == 200 and "Plotly.newPlot" in viewer.text

        # a cancel stops an evaluation at its next episode: no results, the worker says it stopped
        r = evaluate(20)
        wait_until(
            lambda: c.get(f"/v1/jobs/{r.json()['id']}").json()["stage"].startswith("episode 1/20"),
            300,
            "the first episode",
        )
        assert c.delete(f"/v1/jobs/{r.json()['id']}").status_code == 200
        wait_until(lambda: f"job {r.json()['id']} stopped" in stack.log_tail(10**6), 60, "the worker to stop")
        assert c.get(f"/v1/jobs/{r.json()['id']}").json()["state"] == "cancelled"
        assert not (Path(stack.env["DOCKANYWHERE_DATA_DIR"]) / "store" / "jobs" / r.json()["id"]).exists()


@pytest.mark.slow
def test_validated_augment_job(tmp_path, shared_stack, pick_cube):
    """``validate: sim``: each part replays its episodes in ManiSkill on the worker before assemble merges them;
    a source the simulator did not record (mug) is refused at submit, naming options.validate."""
    assert pick_cube.summary["complete"]
    with shared_stack.client() as c:
        ds = upload(c, zip_dataset(pick_cube.path, tmp_path / "pick.zip"), describe=None).json()
        job = wait_job(
            c,
            c.post(
                "/v1/jobs/augment",
                json={
                    "dataset_id": ds["id"],
                    "sample": {"count": 2},
                    "options": {"scale_frames": True, "validate": "sim"},
                },
            ).json()["id"],
        )
        assert job["state"] == "succeeded", (job, shared_stack.log_tail())
        assert job["params"]["request"]["options"]["validate"] == "sim"
        report = c.get(f"/v1/jobs/{job['id']}/artifacts/report.json").json()
        assert report["simulation"] == {"task": "PickCube-v1", "replayed": 4, "succeeded": job["result"]["episodes"]}
        assert (
            report["feasibility"]["simulation"] == f"replayed in PickCube-v1: {job['result']['episodes']} of 4 "
            "succeeded"
        )
        assert [e["frames"][0] for e in report["episodes"]][:1] == [0]
        mug = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        r = c.post(
            "/v1/jobs/augment", json={"dataset_id": mug["id"], "sample": {"count": 1}, "options": {"validate": "sim"}}
        )
        assert r.status_code == 422 and r.json()["detail"].startswith("options.validate: "), r.text
