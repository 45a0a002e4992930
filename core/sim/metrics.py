"""Point-cloud fidelity: a dataset frame against what the simulator renders for it.

* **Chamfer** (symmetric, per frame): ``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)``
  between the dataset's ``N`` points and the rendered cloud sampled the same way (crop +
  FPS to ``N``); reported in mm as the median and 95th percentile over frames.
* **Accuracy** (per point): each dataset point's distance to the *full* rendered cloud
  (cropped, not sampled), so sampling noise does not count; median / p95 over points, mm.

Both are also given per label group: ``robot`` (label 1) and ``object`` (labels >= 2),
Chamfer within the group (dataset group vs rendered group), accuracy for the dataset
points of the group against the whole rendered cloud.
"""

from __future__ import annotations

from collections import defaultdict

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


class FidelityAccumulator:
    """Collects per-frame Chamfer and per-point accuracy (metres) for one or more episodes."""

    def __init__(self) -> None:
        self.chamfer: dict[str, list[float]] = defaultdict(list)
        self.accuracy: dict[str, list[np.ndarray]] = defaultdict(list)

    def add_frame(self, data_xyz: np.ndarray, data_label: np.ndarray | None, sampled_xyz: np.ndarray,
                  sampled_label: np.ndarray, full_xyz: np.ndarray, full_label: np.ndarray) -> None:
        """data_*: the dataset's ``(N, 3)`` points and ``(N,)`` labels (None: only ``all``);
        sampled_*: the rendered cloud sampled to N; full_*: the rendered cropped cloud."""
        d = np.asarray(data_xyz, dtype=np.float64)
        dist = cKDTree(full_xyz).query(d)[0] if len(full_xyz) else np.full(len(d), np.nan)
        for g in GROUPS if data_label is not None else ("all",):
            m = group_mask(data_label, g) if data_label is not None else np.ones(len(d), bool)
            self.chamfer[g].append(chamfer_m(d[m], sampled_xyz[group_mask(sampled_label, g)]))
            self.accuracy[g].append(dist[m])

    def merge(self, other: FidelityAccumulator) -> None:
        for g, v in other.chamfer.items():
            self.chamfer[g].extend(v)
        for g, v in other.accuracy.items():
            self.accuracy[g].extend(v)

    def summary(self) -> dict:
        """``{chamfer_mm: {group: {median, p95, frames}}, accuracy_mm: {group: {median, p95, mean, points}}}``."""
        out: dict = {"chamfer_mm": {}, "accuracy_mm": {}}
        for g, v in self.chamfer.items():
            c = np.asarray(v, dtype=np.float64)
            c = c[np.isfinite(c)] * 1000.0
            out["chamfer_mm"][g] = _stats(c) | {"frames": int(len(c))}
        for g, v in self.accuracy.items():
            a = np.concatenate(v) * 1000.0 if v else np.zeros(0)
            a = a[np.isfinite(a)]
            out["accuracy_mm"][g] = _stats(a) | {"mean": _r(a.mean()) if len(a) else None, "points": int(len(a))}
        return out


def _r(x: float) -> float:
    return round(float(x), 3)


def _stats(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"median": None, "p95": None}
    return {"median": _r(np.median(x)), "p95": _r(np.percentile(x, 95))}


def error_stats_mm(err_m: np.ndarray) -> dict:
    """``{median, p95, max}`` in mm of errors given in metres ``(K,)``."""
    e = np.asarray(err_m, dtype=np.float64) * 1000.0
    return _stats(e) | {"max": _r(e.max()) if len(e) else None}
