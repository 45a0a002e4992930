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

* **Completeness** (per rendered point): each point of the dense render (the reference camera's,
  else the camera's full cloud) to the nearest dataset point: a surface the dataset misses
  costs here, where accuracy is blind to it. ``completeness_floor_mm`` is the same for the
  camera's own N-point sample, what a perfect dataset of N points reads.

Per-frame values are kept as they are (one float a frame); per-point distances go into a
fixed log-spaced histogram (:class:`DistanceHistogram`, bins 0.1 % wide), so an accumulator's
memory does not grow with the frames or points it has seen and its medians and p95s are exact to
0.1 %.

All are also given per label group: ``robot`` (label 1) and ``object`` (labels >= 2), each
within the group: dataset points of the group against the rendered points of the group.
A frame where a group is empty in the dataset or in the render has no value for that group;
it is counted (``empty``: frames empty in the dataset, in the render, in both), not dropped.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from dockanywhere.core.neighbours import chamfer_m
from scipy.spatial import cKDTree

GROUPS = ("all", "robot", "object")


def group_mask(labels: np.ndarray, group: str) -> np.ndarray:
    """``(...,) bool`` points of ``group`` (``all``, ``robot`` = label 1, ``object`` = label >= 2)."""
    lab = np.asarray(labels)
    if group == "all":
        return np.ones(lab.shape, dtype=bool)
    return lab == 1 if group == "robot" else lab >= 2


@dataclass
class Rendered:
    """What the simulator rendered for one frame, world metres.

    sampled_*: the camera's cloud sampled to N like the dataset ``(N, 3)``, ``(N,)``;
    full_*: the camera's cropped cloud ``(M, 3)``, ``(M,)`` labels; dense_*: the reference
    camera's ``(M', 3)``, ``(M',)``; dense_sampled_*: the reference cloud sampled to N the same
    way (for the Chamfer floor). Labels None: every point counts for every group.
    """

    sampled_xyz: np.ndarray
    sampled_label: np.ndarray
    full_xyz: np.ndarray
    full_label: np.ndarray | None = None
    dense_xyz: np.ndarray | None = None
    dense_label: np.ndarray | None = None
    dense_sampled_xyz: np.ndarray | None = None
    dense_sampled_label: np.ndarray | None = None


def _nearest(d: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    return cKDTree(cloud).query(d)[0] if len(cloud) else np.full(len(d), np.nan)


def _of(xyz: np.ndarray, label: np.ndarray | None, g: str) -> np.ndarray:
    return xyz if label is None else xyz[group_mask(label, g)]


#: report keys with one value per frame (Chamfer) and one per point (accuracy: dataset points,
#: completeness: rendered points), metres
PER_FRAME = ("chamfer_mm", "chamfer_floor_mm")
PER_POINT = ("accuracy_mm", "accuracy_camera_mm", "completeness_mm", "completeness_floor_mm")
EMPTY_SIDES = ("dataset", "render", "both")

#: histogram of distances: bin 0 holds [0, LOW), bin k >= 1 [LOW R^(k-1), LOW R^k), the last bin
#: everything from HIGH on (metres)
_LOW_M, _HIGH_M, _RATIO = 1e-7, 10.0, 1.001
_NBINS = int(np.ceil(np.log(_HIGH_M / _LOW_M) / np.log(_RATIO))) + 2
_EDGES = np.concatenate([[0.0], _LOW_M * _RATIO ** np.arange(_NBINS - 1), [np.inf]])


class DistanceHistogram:
    """Counts of non-negative distances (metres) in :data:`_NBINS` log-spaced bins, with their exact
    count and sum: a fixed ~150 kB whatever the number of values; quantiles exact to 0.1 %."""

    def __init__(self) -> None:
        self.counts = np.zeros(_NBINS, dtype=np.int64)
        self.n = 0
        self.total = 0.0

    def add(self, values_m: np.ndarray) -> None:
        """``(K,)`` distances, m; non-finite values are left out."""
        v = np.asarray(values_m, dtype=np.float64).ravel()
        v = v[np.isfinite(v)]
        if len(v) == 0:
            return
        with np.errstate(divide="ignore"):
            k = np.floor(np.log(np.maximum(v, 0.0) / _LOW_M) / np.log(_RATIO)) + 1
        idx = np.clip(np.nan_to_num(k, neginf=0.0), 0, _NBINS - 1).astype(np.int64)
        self.counts += np.bincount(idx, minlength=_NBINS)
        self.n += len(v)
        self.total += float(v.sum())

    def merge(self, other: DistanceHistogram) -> None:
        self.counts += other.counts
        self.n += other.n
        self.total += other.total

    def quantile(self, q: float) -> float:
        """The ``q`` (0..1) quantile, m: rank ``q (n - 1)`` interpolated linearly within its bin."""
        if self.n == 0:
            return float("nan")
        cum = np.cumsum(self.counts)
        rank = q * (self.n - 1)
        b = int(np.searchsorted(cum, rank, side="right"))
        lo, hi = _EDGES[b], _EDGES[b + 1]
        if not np.isfinite(hi):
            return float(lo)
        frac = (rank - (cum[b] - self.counts[b]) + 0.5) / self.counts[b]
        return float(lo + min(max(frac, 0.0), 1.0) * (hi - lo))

    def summary_mm(self) -> dict:
        """``{median, p95, mean, points}``, mm (None when empty)."""
        if self.n == 0:
            return {"median": None, "p95": None, "mean": None, "points": 0}
        mm = {k: _r(1000.0 * self.quantile(q)) for k, q in (("median", 0.5), ("p95", 0.95))}
        return mm | {"mean": _r(1000.0 * self.total / self.n), "points": int(self.n)}


class FidelityAccumulator:
    """Collects per-frame Chamfer (floats), per-point accuracy and completeness (histograms, metres),
    and empty-group frame counts, for one or more episodes; its size does not grow with points."""

    def __init__(self) -> None:
        # report key -> label group -> per-frame floats (PER_FRAME)
        self.values: dict[str, dict[str, list]] = {k: defaultdict(list) for k in PER_FRAME}
        # report key -> label group -> histogram of per-point distances (PER_POINT)
        self.points: dict[str, dict[str, DistanceHistogram]] = {k: defaultdict(DistanceHistogram) for k in PER_POINT}
        self.empty: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(EMPTY_SIDES, 0))
        self.frames = 0

    def add_frame(self, data_xyz: np.ndarray, data_label: np.ndarray | None, r: Rendered) -> None:
        """data_*: the dataset's ``(N, 3)`` world points and ``(N,)`` labels (None: only ``all``)."""
        d = np.asarray(data_xyz, dtype=np.float64)
        self.frames += 1
        dense_xyz, dense_label = (r.full_xyz, r.full_label) if r.dense_xyz is None else (r.dense_xyz, r.dense_label)
        v, p = self.values, self.points
        for g in GROUPS if data_label is not None else ("all",):
            dg = d if data_label is None else d[group_mask(data_label, g)]
            rendered = _of(r.sampled_xyz, r.sampled_label, g)
            dense = _of(dense_xyz, dense_label, g)
            if len(dg) == 0 or len(rendered) == 0:
                side = "both" if len(dg) == len(rendered) == 0 else "dataset" if len(dg) == 0 else "render"
                self.empty[g][side] += 1
                continue
            v["chamfer_mm"][g].append(chamfer_m(dg, rendered))
            p["accuracy_mm"][g].add(_nearest(dg, dense))
            p["accuracy_camera_mm"][g].add(_nearest(dg, _of(r.full_xyz, r.full_label, g)))
            p["completeness_mm"][g].add(_nearest(dense, dg))
            p["completeness_floor_mm"][g].add(_nearest(dense, rendered))
            if r.dense_sampled_xyz is not None:
                other = _of(r.dense_sampled_xyz, r.dense_sampled_label, g)
                v["chamfer_floor_mm"][g].append(chamfer_m(rendered, other))

    def merge(self, other: FidelityAccumulator) -> None:
        for key, per_group in other.values.items():
            for g, vals in per_group.items():
                self.values[key][g].extend(vals)
        for key, hists in other.points.items():
            for g, h in hists.items():
                self.points[key][g].merge(h)
        for g, sides in other.empty.items():
            for side, n in sides.items():
                self.empty[g][side] += n
        self.frames += other.frames

    def summary(self) -> dict:
        """``{chamfer_mm | chamfer_floor_mm: {group: {median, p95, frames}},
        accuracy_mm | accuracy_camera_mm | completeness_mm | completeness_floor_mm: {group: {median, p95,
        mean, points}}, empty_frames: {group: {dataset, render, both}}, frames}``."""
        out = {key: {g: _frame_summary(v) for g, v in per_group.items()} for key, per_group in self.values.items()}
        out |= {key: {g: h.summary_mm() for g, h in hists.items()} for key, hists in self.points.items()}
        seen = set(self.empty) | {g for per_group in self.values.values() for g in per_group}
        seen |= {g for hists in self.points.values() for g in hists}
        groups = sorted(seen, key=GROUPS.index)
        return out | {"empty_frames": {g: dict(self.empty[g]) for g in groups}, "frames": self.frames}


def _frame_summary(values: list[float]) -> dict:
    c = np.asarray(values, dtype=np.float64)
    c = c[np.isfinite(c)] * 1000.0
    return _stats(c) | {"frames": int(len(c))}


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
