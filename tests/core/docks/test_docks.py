"""Dock proposals and the visibility test."""

from __future__ import annotations

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.dataset import CameraSpec
from dockanywhere.core.docks.feasibility import Infeasible, VisibilityConfig, check_visibility, visible_fraction
from dockanywhere.core.docks.proposals import SampleSpec, relative_dock, sample_docks


def camera_looking_down_x() -> CameraSpec:
    # camera at the origin, optical axis (z) along world +x, image x along world -y, image y along world -z
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    ext = frames.pose_matrix(np.zeros(3), R)
    K = np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
    return CameraSpec(extrinsic=ext.tolist(), intrinsic=K.tolist(), width=128, height=128)


def grid(x: float, half: float, n: int = 20) -> np.ndarray:
    y, z = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    return np.stack([np.full(y.size, x), y.ravel(), z.ravel()], axis=1)


def test_occluder_in_front_hides_target_and_refuses_dock():
    cam, cfg = camera_looking_down_x(), VisibilityConfig()
    target = grid(1.0, 0.1)
    wall = grid(0.5, 0.025, 20)  # covers the middle of the target as seen from the camera
    assert visible_fraction(cam, target, np.zeros((0, 3)), cfg) == 1.0
    hidden = visible_fraction(cam, target, wall, cfg)
    assert 0.2 < hidden < 0.9
    behind = visible_fraction(cam, target, wall + [1.0, 0, 0], cfg)  # the same wall behind the target
    assert behind == 1.0
    with pytest.raises(Infeasible) as e:
        check_visibility(cam, [target], [np.zeros((0, 3))], [grid(0.5, 0.2, 60)], cfg)
    assert e.value.reason == "visibility"


def test_sampling_is_seeded_and_keeps_distance_ratio():
    spec = SampleSpec(count=4, distance_ratio=(0.9, 1.1), seed=3)
    src, target = np.zeros(3), np.array([0.5, 0.06])
    a = list(sample_docks(spec, src, target, episode=1))
    b = list(sample_docks(spec, src, target, episode=1))
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    ratio = np.linalg.norm(np.stack(a)[:, :2] - target, axis=1) / np.linalg.norm(src[:2] - target)
    assert np.all((ratio >= 0.9 - 1e-9) & (ratio <= 1.1 + 1e-9))
    np.testing.assert_allclose(relative_dock(src, target, 1.0, 0.0, 0.0), src, atol=1e-12)
