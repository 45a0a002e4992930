"""Point-cloud fidelity: a dataset frame against what the simulator renders for it.

* **Chamfer** (symmetric, per frame): ``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)``
  between the dataset's ``N`` points and the rendered cloud sampled the same way (crop +
  FPS to ``N``); reported in mm as the median and 95th percentile over frames.
* **Chamfer floor** (per frame, with a reference camera): the same Chamfer between the camera's
  sampled cloud and the reference camera's cloud sampled the same way: two samplings of the same
  surfaces that share no point, which is what a synthesized cloud (the source's pixels, moved) and
  a fresh render are even when the synthesis is exact. Replaying a source dataset its Chamfer is
  ~0 instead, because the replay re-renders the very pixels the recorder sampled.
* **Accuracy** (per point): each dataset point's distance to the *full* rendered cloud
  (cropped, not sampled), so sampling noise does not count; median / p95 over points, mm.
  When the replay renders a reference camera (the dataset camera with k x k times the pixels,
  same pose), accuracy is measured against that dense cloud: at the dataset camera's own
  resolution the rendered points are a pixel footprint apart (~11 mm at 128 px and 1 m), so a
  point placed exactly on a surface, but between two pixel rays, would read ~4 mm.
  ``accuracy_camera_mm`` keeps the figure against the dataset camera's own render.

Both are also given per label group: ``robot`` (label 1) and ``object`` (labels >= 2),
Chamfer within the group (dataset group vs rendered group), accuracy for the dataset
points of the group against the whole rendered cloud.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

GROUPS = ("all", "robot", "object")


def group_mask(labels: np.ndarray, group: str) -> np.ndarray:
    """``(...,) bool`` points of ``group`` (``all``, ``robot`` = label 1, ``object`` = label >= 2)."""
    lab = np.asarray(labels)
    if group == "all":
        return np.ones(lab.shape, dtype=bool)
    return lab == 1 if group == "robot" else lab >= 2


def chamfer_m(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (m) between ``(Na, 3)`` and ``(Nb, 3)``; NaN if either is empty."""
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    da = cKDTree(b).query(a)[0]
    db = cKDTree(a).query(b)[0]
    return 0.5 * (float(da.mean()) + float(db.mean()))


@dataclass
class Rendered:
    """What the simulator rendered for one frame, world metres.

    sampled_*: the camera's cloud sampled to N like the dataset ``(N, 3)``, ``(N,)``;
    full_xyz: the camera's cropped cloud ``(M, 3)``; dense_xyz: the reference camera's ``(M', 3)``;
    dense_sampled_*: the reference cloud sampled to N the same way (for the Chamfer floor).
    """

    sampled_xyz: np.ndarray
    sampled_label: np.ndarray
    full_xyz: np.ndarray
    dense_xyz: np.ndarray | None = None
    dense_sampled_xyz: np.ndarray | None = None
    dense_sampled_label: np.ndarray | None = None


def _nearest(d: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    return cKDTree(cloud).query(d)[0] if len(cloud) else np.full(len(d), np.nan)


#: report keys with one value per frame (Chamfer) and one per dataset point (accuracy), metres
PER_FRAME = ("chamfer_mm", "chamfer_floor_mm")
PER_POINT = ("accuracy_mm", "accuracy_camera_mm")


class FidelityAccumulator:
    """Collects per-frame Chamfer and per-point accuracy (metres) for one or more episodes."""

    def __init__(self) -> None:
        # report key -> label group -> per-frame floats (PER_FRAME) or per-frame point arrays (PER_POINT)
        self.values: dict[str, dict[str, list]] = {k: defaultdict(list) for k in PER_FRAME + PER_POINT}

    def add_frame(self, data_xyz: np.ndarray, data_label: np.ndarray | None, r: Rendered) -> None:
        """data_*: the dataset's ``(N, 3)`` world points and ``(N,)`` labels (None: only ``all``)."""
        d = np.asarray(data_xyz, dtype=np.float64)
        camera = _nearest(d, r.full_xyz)
        dense = camera if r.dense_xyz is None else _nearest(d, r.dense_xyz)
        v = self.values
        for g in GROUPS if data_label is not None else ("all",):
            m = group_mask(data_label, g) if data_label is not None else np.ones(len(d), bool)
            rendered = r.sampled_xyz[group_mask(r.sampled_label, g)]
            v["chamfer_mm"][g].append(chamfer_m(d[m], rendered))
            v["accuracy_mm"][g].append(dense[m])
            v["accuracy_camera_mm"][g].append(camera[m])
            if r.dense_sampled_xyz is not None:
                other = r.dense_sampled_xyz[group_mask(r.dense_sampled_label, g)]
                v["chamfer_floor_mm"][g].append(chamfer_m(rendered, other))

    def merge(self, other: FidelityAccumulator) -> None:
        for key, per_group in other.values.items():
            for g, v in per_group.items():
                self.values[key][g].extend(v)

    def summary(self) -> dict:
        """``{chamfer_mm | chamfer_floor_mm: {group: {median, p95, frames}},
        accuracy_mm | accuracy_camera_mm: {group: {median, p95, mean, points}}}``."""
        return {key: {g: (_frame_summary if key in PER_FRAME else _point_summary)(v) for g, v in per_group.items()}
                for key, per_group in self.values.items()}


def _frame_summary(values: list[float]) -> dict:
    c = np.asarray(values, dtype=np.float64)
    c = c[np.isfinite(c)] * 1000.0
    return _stats(c) | {"frames": int(len(c))}


def _point_summary(values: list[np.ndarray]) -> dict:
    a = np.concatenate(values) * 1000.0 if values else np.zeros(0)
    a = a[np.isfinite(a)]
    return _stats(a) | {"mean": _r(a.mean()) if len(a) else None, "points": int(len(a))}


def _r(x: float) -> float:
    return round(float(x), 3)


def _stats(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"median": None, "p95": None}
    return {"median": _r(np.median(x)), "p95": _r(np.percentile(x, 95))}


def _error_stats(e: np.ndarray) -> dict:
    return _stats(e) | {"max": _r(e.max()) if len(e) else None}


def error_stats_mm(err_m: np.ndarray) -> dict:
    """``{median, p95, max}`` in mm of errors given in metres ``(K,)``."""
    return _error_stats(np.asarray(err_m, dtype=np.float64) * 1000.0)


def error_stats_deg(err_rad: np.ndarray) -> dict:
    """``{median, p95, max}`` in degrees of errors given in radians ``(K,)``."""
    return _error_stats(np.degrees(np.asarray(err_rad, dtype=np.float64)))
