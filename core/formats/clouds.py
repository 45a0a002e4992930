"""Per-frame point clouds from a foreign recording, cropped and sampled as ``sim record`` does.

Each frame's valid points inside the world-frame workspace box are reduced to ``N`` by
farthest point sampling (:func:`~dockanywhere.core.dataset.clouds.fps_indices`, as the simulator recorder does),
so an imported dataset has the same kind of cloud as one recorded here.
"""

from __future__ import annotations

import numpy as np
from dockanywhere.core.dataset import DatasetError
from dockanywhere.core.dataset.clouds import Workspace, fps_indices
from tqdm import tqdm


def sample_frames(
    xyz: np.ndarray,
    valid: np.ndarray,
    workspace: Workspace,
    n: int,
    *,
    rgb: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    key: str = "point cloud",
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Crop and sample every frame.

    xyz: ``(T, P, 3)`` world, metres; valid: ``(T, P) bool`` (pixels with a point); rgb:
    ``(T, P, 3)`` 0-255 or None; labels: ``(T, P)`` contract labels or None. Returns points
    ``(T, n, 3 | 6) float32`` (xyz [+ rgb]) and labels ``(T, n) uint8`` (None when not given).
    """
    keep = valid & workspace.mask(xyz)
    empty = np.flatnonzero(~keep.any(axis=1))
    if len(empty):
        raise DatasetError(
            f"{key}: frame {int(empty[0])} has no point inside the workspace box "
            f"{list(workspace.low)}..{list(workspace.high)}"
        )
    C = 6 if rgb is not None else 3
    pts = np.empty((len(xyz), n, C), dtype=np.float32)
    lab = np.empty((len(xyz), n), dtype=np.uint8) if labels is not None else None
    for t in tqdm(range(len(xyz)), desc="sample", unit="frame", disable=not progress, leave=False):
        idx = np.flatnonzero(keep[t])
        pick = idx[fps_indices(xyz[t, idx], n)]
        pts[t, :, :3] = xyz[t, pick]
        if rgb is not None:
            pts[t, :, 3:] = rgb[t, pick]
        if lab is not None and labels is not None:
            lab[t] = labels[t, pick]
    return pts, lab
