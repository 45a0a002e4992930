"""The compiled in-place moves give what gathering, transforming and scattering gives."""

from __future__ import annotations

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.synthesis.point_moves import move_points, move_points_by_link, nearest_sphere_links


def test_selected_points_move_by_their_frames_transform():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-1, 1, (7, 50, 6)).astype(np.float32)
    mask = rng.random((7, 50)) < 0.4
    T = np.stack(
        [
            frames.pose_matrix(rng.normal(size=3), frames.rotation_to_matrix(rng.normal(size=3), "rotvec"))
            for _ in range(7)
        ]
    )
    want = cloud.copy()
    f, n = np.nonzero(mask)
    want[f, n, :3] = frames.transform_points(T[f], cloud[f, n, :3].astype(np.float64)[:, None])[:, 0]
    got = cloud.copy()
    move_points(got, mask, T)
    np.testing.assert_allclose(got, want, atol=1e-6)
    np.testing.assert_array_equal(got[~mask], cloud[~mask])  # colours and unselected points untouched
    np.testing.assert_array_equal(got[..., 3:], cloud[..., 3:])


def _poses(rng, shape):
    rot = frames.rotation_to_matrix(rng.normal(size=(*shape, 3)), "rotvec")
    return frames.pose_matrix(rng.normal(size=(*shape, 3)), rot)


def test_points_move_with_the_link_of_their_nearest_sphere():
    """Against the plain way: a (points x spheres) table of distance minus radius, its argmin's
    link, that link's motion in the point's frame."""
    rng = np.random.default_rng(1)
    T, N, S, L = 6, 300, 25, 4
    cloud = rng.uniform(-1, 1, (T, N, 3)).astype(np.float32)
    mask = rng.random((T, N)) < 0.5
    centres, radius = rng.uniform(-1, 1, (T, S, 3)), rng.uniform(0.01, 0.3, S)
    link, motion = rng.integers(0, L, S), _poses(rng, (T, L))
    f, n = np.nonzero(mask)
    xyz = cloud[f, n].astype(np.float64)
    nearest = np.argmin(np.linalg.norm(xyz[:, None] - centres[f], axis=2) - radius, axis=1)
    M = motion[f, link[nearest]]
    want = cloud.copy()
    want[f, n] = np.einsum("mij,mj->mi", M[:, :3, :3], xyz) + M[:, :3, 3]
    got = cloud.copy()
    links = nearest_sphere_links(cloud, mask, centres, radius, link)
    np.testing.assert_array_equal(links[mask], link[nearest])
    assert (links[~mask] == -1).all()
    move_points_by_link(got, links, motion)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_array_equal(got[~mask], cloud[~mask])
    assert np.abs(got[mask] - cloud[mask]).max() > 0.1  # they did move


def test_refuses_a_copy_it_cannot_edit_in_place():
    with pytest.raises(ValueError, match="float32"):
        move_points(np.zeros((2, 3, 3)), np.ones((2, 3), bool), np.broadcast_to(np.eye(4), (2, 4, 4)))
    with pytest.raises(ValueError, match="float32"):
        move_points_by_link(np.zeros((2, 3, 3)), np.zeros((2, 3), int), np.eye(4)[None, None])
