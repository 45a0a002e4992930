"""The grid query answers what a kd-tree answers, on a real cloud and on awkward cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from dockanywhere.core import neighbours as nearest
from dockanywhere.core.neighbours import nearest_within
from scipy.spatial import cKDTree

FLOWER = Path(__file__).resolve().parents[2] / "data" / "demogen" / "flower.zarr"


def _assert_as_kdtree(ref: np.ndarray, query: np.ndarray, radius: float) -> None:
    d, i = nearest_within(ref, query, radius)
    dk, ik = cKDTree(ref).query(query, distance_upper_bound=radius)
    np.testing.assert_array_equal(np.isfinite(d), np.isfinite(dk))
    hit = np.isfinite(dk)
    np.testing.assert_allclose(d[hit], dk[hit], rtol=0, atol=1e-12)
    # where two reference points are equally near, either is the nearest
    same = i[hit] == ik[hit]
    np.testing.assert_allclose(
        np.linalg.norm(ref[i[hit][~same]] - query[hit][~same], axis=1), dk[hit][~same], atol=1e-12
    )
    assert (i[~hit] == len(ref)).all()


def test_real_cloud_against_its_first_frame():
    z = zarr.open(str(FLOWER), mode="r")
    stop = int(z["meta/episode_ends"][0])
    xyz = z["data/point_cloud"][:stop, :, :3].astype(np.float64)
    d, _ = nearest_within(xyz[0], xyz.reshape(-1, 3), 0.015)
    # the arm moves: some points of later frames are near nothing static, and many are near
    assert 0.2 < np.isfinite(d).mean() < 0.9
    _assert_as_kdtree(xyz[0], xyz.reshape(-1, 3), 0.015)


def test_ties_duplicates_and_points_outside():
    rng = np.random.default_rng(0)
    grid = np.round(rng.uniform(0, 0.1, (300, 3)), 2)  # on a 1 cm lattice: many exact ties
    ref = np.vstack([grid, grid[:20]])  # duplicated points
    query = np.vstack([np.round(rng.uniform(-0.05, 0.15, (2000, 3)), 3), [[1e3, 1e3, 1e3]]])
    _assert_as_kdtree(ref, query, 0.01)


@pytest.mark.parametrize("max_cells", [nearest.MAX_CELLS, 10])
def test_points_not_finite_are_near_nothing(monkeypatch, max_cells):
    monkeypatch.setattr(nearest, "MAX_CELLS", max_cells)
    d, i = nearest_within(np.zeros((3, 3)), [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, 0]], 0.01)
    assert np.isinf(d[:2]).all() and (i[:2] == 3).all() and d[2] == 0


def test_wide_scene_uses_the_kdtree(monkeypatch):
    rng = np.random.default_rng(1)
    ref, query = rng.uniform(-3, 3, (500, 3)), rng.uniform(-3, 3, (500, 3))
    monkeypatch.setattr(nearest, "MAX_CELLS", 10)
    _assert_as_kdtree(ref, query, 0.5)


def test_empty_reference_and_bad_radius():
    d, _ = nearest_within(np.zeros((0, 3)), np.zeros((4, 3)), 0.01)
    assert np.isinf(d).all()
    with pytest.raises(ValueError, match="radius"):
        nearest_within(np.zeros((1, 3)), np.zeros((1, 3)), 0.0)
