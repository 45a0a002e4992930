"""How the contract's point clouds are made from a camera's pixels: the valid points inside a world-frame
crop box (:class:`Workspace`), reduced to a fixed ``N`` by farthest point sampling (:func:`fps_indices`).
``sim record``, the importers and any re-render of a source use these, so every dataset's cloud is the
same kind of sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import fpsample
import numpy as np


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned crop box in the world, ``low``/``high`` ``(3,)`` metres.

    The default keeps the table-top work area and the arm above it; it drops the table
    surface (z < 5 mm), the ground and the robot's base column (x < -0.45 m), as DP3 does.
    """

    low: tuple[float, float, float] = (-0.45, -0.5, 0.005)
    high: tuple[float, float, float] = (0.45, 0.5, 0.8)

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.low, dtype=np.float64), np.asarray(self.high, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise ValueError(f"workspace: need low < high, 3 values each, got {self.low} {self.high}")
        object.__setattr__(self, "low", tuple(lo.tolist()))
        object.__setattr__(self, "high", tuple(hi.tolist()))

    def mask(self, xyz: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points -> ``(...,) bool``, True inside the box."""
        return np.all((xyz >= self.low) & (xyz <= self.high), axis=-1)

    def to_dict(self) -> dict:
        return {"low": list(self.low), "high": list(self.high)}


def fps_indices(xyz: np.ndarray, n: int) -> np.ndarray:
    """``(n,) int64`` farthest-point sample of ``xyz`` ``(M, 3)``, starting at index 0.

    With fewer than ``n`` points every point is kept and the sample is padded by repeating
    it (the contract needs a fixed N); an empty cloud is a ValueError.
    """
    M = len(xyz)
    if M == 0:
        raise ValueError("point cloud: no point inside the workspace box")
    if n >= M:
        return np.resize(np.arange(M), n)
    return np.asarray(
        fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(xyz, dtype=np.float32), n, h=5, start_idx=0),
        dtype=np.int64,
    )
