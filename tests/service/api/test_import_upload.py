"""POST /v1/datasets with format=robomimic: the HDF5 file is imported and stored as a contract zarr."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import h5py
import httpx
import numpy as np
import pytest
from conftest import Stack, api_only

pytestmark = pytest.mark.service

T, P = 10, 400


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    with api_only(tmp_path_factory.mktemp("import-upload")) as s:
        yield s


def robomimic_file(path: Path) -> Path:
    """One demo in robomimic's layout with a world-frame point-cloud observation."""
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {}})
        g = data.create_group("demo_0")
        g.create_dataset("actions", data=np.concatenate([np.zeros((T, 6)), -np.ones((T, 1))], axis=1))
        obs = g.create_group("obs")
        obs["robot0_eef_pos"] = np.stack([np.linspace(0, 0.1, T), np.zeros(T), np.full(T, 0.3)], axis=1)
        obs["robot0_eef_quat"] = np.tile([1.0, 0, 0, 0], (T, 1))
        obs["robot0_gripper_qpos"] = np.tile([0.04, -0.04], (T, 1))
        obs["point_cloud"] = rng.uniform([-0.3, -0.3, 0.01], [0.3, 0.3, 0.3], (T, P, 3))
    return path


def post(c: httpx.Client, path: Path, fmt: str) -> httpx.Response:
    return c.post(
        "/v1/datasets", files={"file": (path.name, path.read_bytes(), "application/x-hdf5")}, data={"format": fmt}
    )


def test_robomimic_upload_is_imported(stack, tmp_path) -> None:
    src = robomimic_file(tmp_path / "lift.hdf5")
    with stack.client() as c:
        r = post(c, src, "robomimic")
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["summary"]["episodes"] == 1 and body["summary"]["frames"] == T
        assert body["summary"]["points_per_frame"] == 1024 and body["summary"]["attrs"]["task"] == "Lift"
        assert c.get(f"/v1/datasets/{body['id']}").status_code == 200


def test_broken_uploads_name_the_problem(stack, tmp_path) -> None:
    src = robomimic_file(tmp_path / "lift.hdf5")
    truncated = tmp_path / "cut.hdf5"
    truncated.write_bytes(src.read_bytes()[:2000])
    with stack.client() as c:
        r = post(c, truncated, "robomimic")
        assert r.status_code == 422 and "not a readable HDF5 file" in r.json()["detail"], r.text
        r = post(c, src, "maniskill")  # no .json beside it
        assert r.status_code == 422 and "metadata" in r.json()["detail"], r.text
        r = post(c, src, "lerobot")
        assert r.status_code == 422, r.text
