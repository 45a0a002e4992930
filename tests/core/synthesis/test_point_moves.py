"""The compiled in-place move gives what gathering, transforming and scattering gives."""

from __future__ import annotations

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.synthesis.point_moves import move_points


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


def test_refuses_a_copy_it_cannot_edit_in_place():
    with pytest.raises(ValueError, match="float32"):
        move_points(np.zeros((2, 3, 3)), np.ones((2, 3), bool), np.broadcast_to(np.eye(4), (2, 4, 4)))
