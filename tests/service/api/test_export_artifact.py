"""An augment job with options.export "lerobot" publishes lerobot.zip: the output as a LeRobot v3 folder."""

from __future__ import annotations

import io
import json
import zipfile

import pyarrow.parquet as pq
import pytest
from conftest import MUG, upload, wait_job, zip_dataset

pytestmark = pytest.mark.service


def test_lerobot_artifact(tmp_path, shared_stack):
    with shared_stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        body = {
            "dataset_id": ds["id"],
            "docks": [[0.03, 0.02, 0.05]],
            "seed": 1,
            "episodes": [0],
            "options": {"export": "lerobot"},
        }
        job = wait_job(c, c.post("/v1/jobs/augment", json=body).json()["id"])
        assert job["state"] == "succeeded", (job, shared_stack.log_tail())
        names = [a["name"] for a in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]]
        assert "lerobot.zip" in names and job["result"]["artifacts"][-1] == "report.json"
        report = c.get(f"/v1/jobs/{job['id']}/artifacts/report.json").json()
        r = c.get(f"/v1/jobs/{job['id']}/artifacts/lerobot.zip")
        assert r.status_code == 200
        bad = c.post("/v1/jobs/augment", json=body | {"options": {"export": "rlds"}})
        assert bad.status_code == 422
    zipfile.ZipFile(io.BytesIO(r.content)).extractall(tmp_path / "lerobot")
    info = json.loads((tmp_path / "lerobot" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and "repo_id" not in info  # LeRobot's DatasetInfo has no such field
    assert info["total_episodes"] == len(report["episodes"])
    assert info["total_frames"] == report["episodes"][-1]["frames"][1]
    episodes = pq.read_table(tmp_path / "lerobot" / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["dockanywhere/dock"] for e in episodes] == [e["dock"] for e in report["episodes"]]
