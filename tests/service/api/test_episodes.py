"""``episodes`` in an augment request: exactly those source episodes, in the order given."""

from __future__ import annotations

import json

import pytest
from conftest import MUG, upload, wait_job, zip_dataset

pytestmark = pytest.mark.service


def _sources(c, dataset_id: str, episodes: list[int], private: str) -> list[int]:
    r = c.post("/v1/jobs/augment", json={"dataset_id": dataset_id, "sample": {"count": 1}, "episodes": episodes})
    assert r.status_code == 202, r.text
    job = wait_job(c, r.json()["id"])
    assert job["state"] == "succeeded", job
    text = c.get(f"/v1/jobs/{job['id']}/artifacts/report.json").text
    assert private not in text  # the report names the dataset by its id, not by a worker's path
    report = json.loads(text)
    assert report["source"] == f"dataset {dataset_id}"
    return [e["source_episode"] for e in report["episodes"]]


def test_episodes_are_honoured_in_order(tmp_path, shared_stack):
    with shared_stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        private = shared_stack.env["DOCKANYWHERE_DATA_DIR"]
        assert _sources(c, ds["id"], [2], private) == [2]
        assert _sources(c, ds["id"], [2, 0], private) == [2, 0]
