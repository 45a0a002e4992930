"""Point-cloud fidelity: a dataset frame against what the simulator renders for it.

* **Chamfer** (symmetric, per frame): ``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)``
  between the dataset's ``N`` points and the rendered cloud sampled the same way (crop +
  FPS to ``N``); reported in mm as the median and 95th percentile over frames.
* **Chamfer floor** (per frame): the same Chamfer between two samplings of the *same* rendered
  cloud, FPS from two different start points: what sampling alone costs. Replaying a source
  dataset, its Chamfer is ~0 because the replay re-renders the very frame the recorder sampled
  from the same start, so this floor, not that ~0, is what a synthesized cloud can be held to.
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
        self.floor: dict[str, list[float]] = defaultdict(list)
        self.accuracy: dict[str, list[np.ndarray]] = defaultdict(list)

    def add_frame(self, data_xyz: np.ndarray, data_label: np.ndarray | None, sampled_xyz: np.ndarray,
                  sampled_label: np.ndarray, full_xyz: np.ndarray, full_label: np.ndarray,
                  resampled_xyz: np.ndarray | None = None, resampled_label: np.ndarray | None = None) -> None:
        """data_*: the dataset's ``(N, 3)`` points and ``(N,)`` labels (None: only ``all``);
        sampled_*: the rendered cloud sampled to N; full_*: the rendered cropped cloud;
        resampled_*: the rendered cloud sampled to N from another start (for the floor)."""
        d = np.asarray(data_xyz, dtype=np.float64)
        dist = cKDTree(full_xyz).query(d)[0] if len(full_xyz) else np.full(len(d), np.nan)
        for g in GROUPS if data_label is not None else ("all",):
            m = group_mask(data_label, g) if data_label is not None else np.ones(len(d), bool)
            rendered = sampled_xyz[group_mask(sampled_label, g)]
            self.chamfer[g].append(chamfer_m(d[m], rendered))
            self.accuracy[g].append(dist[m])
            if resampled_xyz is not None:
                self.floor[g].append(chamfer_m(rendered, resampled_xyz[group_mask(resampled_label, g)]))

    def merge(self, other: FidelityAccumulator) -> None:
        for mine, theirs in ((self.chamfer, other.chamfer), (self.floor, other.floor),
                             (self.accuracy, other.accuracy)):
            for g, v in theirs.items():
                mine[g].extend(v)

    def summary(self) -> dict:
        """``{chamfer_mm | chamfer_floor_mm: {group: {median, p95, frames}},
        accuracy_mm: {group: {median, p95, mean, points}}}``."""
        out: dict = {"chamfer_mm": {}, "chamfer_floor_mm": {}, "accuracy_mm": {}}
        for key, per_group in (("chamfer_mm", self.chamfer), ("chamfer_floor_mm", self.floor)):
            for g, v in per_group.items():
                c = np.asarray(v, dtype=np.float64)
                c = c[np.isfinite(c)] * 1000.0
                out[key][g] = _stats(c) | {"frames": int(len(c))}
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


def _error_stats(e: np.ndarray) -> dict:
    return _stats(e) | {"max": _r(e.max()) if len(e) else None}


def error_stats_mm(err_m: np.ndarray) -> dict:
    """``{median, p95, max}`` in mm of errors given in metres ``(K,)``."""
    return _error_stats(np.asarray(err_m, dtype=np.float64) * 1000.0)


def error_stats_deg(err_rad: np.ndarray) -> dict:
    """``{median, p95, max}`` in degrees of errors given in radians ``(K,)``."""
    return _error_stats(np.degrees(np.asarray(err_rad, dtype=np.float64)))
