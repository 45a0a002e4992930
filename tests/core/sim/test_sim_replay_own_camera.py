"""Replaying an unmodified source reads a Chamfer of ~0, within the floor, whatever camera and
crop the source was made with: replay renders the dataset's own camera, crops with the dataset's
own box (recorded, an attribute extension, else its points' bounds) and samples to its N."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mani_skill")

import zarr  # noqa: E402
from dockanywhere.core.dataset import DatasetWriter, open_dataset  # noqa: E402
from dockanywhere.core.dataset.clouds import Workspace  # noqa: E402
from dockanywhere.core.dataset.simulated import SIM_ATTR  # noqa: E402
from dockanywhere.core.sim.envs import CameraSetup, make_env  # noqa: E402
from dockanywhere.core.sim.observe import contract_attrs  # noqa: E402
from dockanywhere.core.sim.record import record  # noqa: E402
from dockanywhere.core.sim.replay import BOUNDS_MARGIN_M, replay, source_crop  # noqa: E402
from dockanywhere.core.tasks import task_spec  # noqa: E402

TASK = "PickCube-v1"
#: not ``sim record``'s camera (128 x 128, from +x +y) nor its crop
CAMERA = CameraSetup.looking_at((0.35, -0.65, 0.6), (-0.15, 0.0, 0.1), width=160, height=120, fov_deg=60)
CROP = Workspace((-0.35, -0.4, 0.01), (0.35, 0.4, 0.6))


def _tiny(path, extensions: dict | None = None, points: np.ndarray | None = None):
    """A 1-episode, 2-frame dataset of ``points`` ``(2, N, 3)`` with the contract attribute of ``TASK``."""
    attrs = contract_attrs(task_spec(TASK), CameraSetup().spec().to_dict())
    attrs = dataclasses.replace(attrs, extensions={**(attrs.extensions or {}), **(extensions or {})})
    pts = points if points is not None else np.zeros((2, 4, 3), dtype=np.float32)
    with DatasetWriter(path, attrs) as w:
        w.add_episode(pts, np.zeros((2, 11), np.float32), np.zeros((2, 10), np.float32), base_pose=np.zeros(3))
    return open_dataset(path)


def test_crop_comes_from_the_extension_else_the_points(tmp_path):
    box = [[-0.2, -0.3, 0.02], [0.3, 0.3, 0.5]]
    crop, origin = source_crop(_tiny(tmp_path / "ext.zarr", {"workspace_box": box}))
    assert origin == "workspace_box" and crop.to_dict() == {"low": box[0], "high": box[1]}
    pts = np.array([[[0.1, -0.2, 0.05], [0.3, 0.2, 0.4]]] * 2, dtype=np.float32)
    crop, origin = source_crop(_tiny(tmp_path / "pts.zarr", points=pts))
    assert origin == "points"
    np.testing.assert_allclose(crop.low, pts[0].min(0) - BOUNDS_MARGIN_M, atol=1e-6)
    np.testing.assert_allclose(crop.high, pts[0].max(0) + BOUNDS_MARGIN_M, atol=1e-6)
    assert source_crop(_tiny(tmp_path / "arg.zarr"), CROP) == (CROP, "argument")


def _assert_reads_as_itself(rep: dict) -> None:
    o = rep["overall"]
    assert o["success"] == o["episodes"] >= 1
    for g in ("all", "robot"):
        floor = o["chamfer_floor_mm"][g]["median"]
        assert floor > 1.0, rep  # two samplings of the same surfaces: a few mm apart
        assert o["chamfer_mm"][g]["median"] <= 1.1 * floor and o["chamfer_mm"][g]["p95"] <= 1.1 * floor, (g, o)
        assert o["accuracy_mm"][g]["median"] < 2.0 and o["accuracy_mm"][g]["p95"] < 4.0, (g, o)


@pytest.mark.slow
def test_unmodified_source_reads_within_the_floor(tmp_path, capsys):
    own = tmp_path / "own.zarr"
    env = make_env(TASK, camera=CAMERA, reference_scale=4)
    try:
        record(TASK, 1, 0, own, camera=CAMERA, workspace=CROP, env=env)
        # the crop then comes from the attribute's workspace_box only, as an augmented output's does
        del zarr.open_group(str(own), mode="r+").attrs[SIM_ATTR]
        rep = replay(own, TASK, env=env)
    finally:
        env.close()
    assert rep["camera"] == "dataset" and rep["camera_size"] == [160, 120] and rep["workspace_from"] == "workspace_box"
    assert "replay: episode 0 (1/1): success True" in capsys.readouterr().err  # one line per episode, no tty
    _assert_reads_as_itself(rep)

    default = tmp_path / "default.zarr"
    env = make_env(TASK, reference_scale=4)
    try:
        record(TASK, 1, 0, default, env=env)
        rep = replay(default, TASK, env=env)
    finally:
        env.close()
    assert rep["workspace_from"] == "dockanywhere_sim" and rep["camera_size"] == [128, 128]
    _assert_reads_as_itself(rep)
