"""Fixed-radius neighbour queries on a uniform grid (compiled, numba): exact, as a kd-tree answers.

Parsing asks, for every point of every frame (about 10^5 points), whether a static frame-0 point
lies within a few millimetres and which one is nearest; collision checking asks, for every sphere
of every configuration, whether any scene point lies inside it. A kd-tree answers one query at a
time through its traversal and Python collects the answers; with the largest radius known, a grid
of cells that wide bounds each query's candidates to its cell's 27-cell neighbourhood, gathered
once per grid, which is a few distance computations per query.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
from scipy.spatial import cKDTree

#: beyond this many cells (a scene metres wide at a millimetre radius) the grid's memory outweighs
#: its speed, and the kd-tree answers instead
MAX_CELLS = 1 << 22


@numba.njit(cache=True, nogil=True)
def _cells(ref: np.ndarray, lo: np.ndarray, radius: float, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference indices sorted by cell ``(R,)`` and each cell's first position ``(C + 1,)``."""
    n = ref.shape[0]
    key = np.empty(n, np.int64)
    for i in range(n):
        c0 = int((ref[i, 0] - lo[0]) / radius)
        c1 = int((ref[i, 1] - lo[1]) / radius)
        c2 = int((ref[i, 2] - lo[2]) / radius)
        key[i] = (c0 * dims[1] + c1) * dims[2] + c2
    order = np.argsort(key, kind="mergesort")
    start = np.zeros(dims[0] * dims[1] * dims[2] + 1, np.int64)
    for i in range(n):
        start[key[i] + 1] += 1
    for c in range(len(start) - 1):
        start[c + 1] += start[c]
    return order, start


@numba.njit(cache=True, nogil=True)
def _neighbourhoods(ref, dims, order, start):
    """Per cell, the reference points of its 27 neighbouring cells: first position ``(C + 1,)``,
    their indices and their coordinates (gathered so that a query reads them in a row)."""
    ncell = dims[0] * dims[1] * dims[2]
    count = np.zeros(ncell + 1, np.int64)
    for a in range(dims[0]):
        for b in range(dims[1]):
            for c in range(dims[2]):
                n = 0
                for u in range(max(a - 1, 0), min(a + 2, dims[0])):
                    for v in range(max(b - 1, 0), min(b + 2, dims[1])):
                        row = (u * dims[1] + v) * dims[2]
                        n += start[row + min(c + 2, dims[2])] - start[row + max(c - 1, 0)]
                count[(a * dims[1] + b) * dims[2] + c + 1] = n
    for i in range(ncell):
        count[i + 1] += count[i]
    idx = np.empty(count[ncell], np.int64)
    xyz = np.empty((count[ncell], 3))
    for a in range(dims[0]):
        for b in range(dims[1]):
            for c in range(dims[2]):
                k = count[(a * dims[1] + b) * dims[2] + c]
                for u in range(max(a - 1, 0), min(a + 2, dims[0])):
                    for v in range(max(b - 1, 0), min(b + 2, dims[1])):
                        row = (u * dims[1] + v) * dims[2]
                        for m in range(start[row + max(c - 1, 0)], start[row + min(c + 2, dims[2])]):
                            idx[k] = order[m]
                            xyz[k] = ref[order[m]]
                            k += 1
    return count, idx, xyz


@numba.njit(cache=True, nogil=True)
def _cell(x, y, z, lo, radius, dims) -> int:
    """The cell of point ``(x, y, z)``, or -1 outside the padded box (or not finite)."""
    f0, f1, f2 = (x - lo[0]) / radius, (y - lo[1]) / radius, (z - lo[2]) / radius
    if not (f0 >= 0 and f1 >= 0 and f2 >= 0 and f0 < dims[0] and f1 < dims[1] and f2 < dims[2]):
        return -1
    return (int(f0) * dims[1] + int(f1)) * dims[2] + int(f2)


@numba.njit(cache=True, nogil=True)
def _query(query, n_ref, lo, radius, dims, first, cand_idx, cand_xyz) -> tuple[np.ndarray, np.ndarray]:
    m = query.shape[0]
    dist = np.full(m, np.inf)
    idx = np.full(m, n_ref, np.int64)
    r2 = radius * radius
    for j in range(m):
        x, y, z = query[j, 0], query[j, 1], query[j, 2]
        cell = _cell(x, y, z, lo, radius, dims)
        if cell < 0:
            continue  # nothing within the radius
        best, bi = r2, n_ref
        for k in range(first[cell], first[cell + 1]):
            dx, dy, dz = cand_xyz[k, 0] - x, cand_xyz[k, 1] - y, cand_xyz[k, 2] - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best or (d2 == best and cand_idx[k] < bi):
                best, bi = d2, cand_idx[k]
        if bi < n_ref:
            dist[j], idx[j] = np.sqrt(best), bi
    return dist, idx


@dataclasses.dataclass(frozen=True)
class Grid:
    """Reference points ``(R, 3)`` binned in cells ``radius`` wide (plus one empty cell of padding):
    per cell, its neighbourhood's points (``first (C + 1,)`` into ``cand_idx`` / ``cand_xyz``)."""

    n_ref: int
    lo: np.ndarray
    radius: float
    dims: np.ndarray
    first: np.ndarray
    cand_idx: np.ndarray
    cand_xyz: np.ndarray

    @classmethod
    def build(cls, ref: np.ndarray, radius: float) -> Grid | None:
        """The grid of ``ref`` ``(R, 3)`` for queries up to ``radius`` (> 0); None when it would need
        more than ``MAX_CELLS`` cells (or ref is empty): callers fall back to a kd-tree."""
        if radius <= 0:
            raise ValueError(f"radius must be positive, got {radius}")
        ref = np.ascontiguousarray(ref, dtype=np.float64).reshape(-1, 3)
        if not len(ref):
            return None
        lo = ref.min(axis=0) - radius
        dims = (np.floor((ref.max(axis=0) + radius - lo) / radius) + 1).astype(np.int64)
        if np.prod(dims.astype(np.float64)) > MAX_CELLS:
            return None
        order, start = _cells(ref, lo, float(radius), dims)
        first, cand_idx, cand_xyz = _neighbourhoods(ref, dims, order, start)
        return cls(len(ref), lo, float(radius), dims, first, cand_idx, cand_xyz)

    def nearest(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance ``(Q,)`` to and index ``(Q,)`` of the nearest reference point within the radius
        of each query point ``(Q, 3)`` (inf and ``R`` where none)."""
        q = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
        return _query(q, self.n_ref, self.lo, self.radius, self.dims, self.first, self.cand_idx, self.cand_xyz)

    def any_within(self, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """``(M,) bool``: some reference point lies at ``distance - radius <= 0`` from centre ``(M, 3)``,
        for radii ``(M,)`` no larger than the grid's radius."""
        # writable copies where needed: a read-only view (a broadcast radius) is another specialisation
        c = np.require(np.asarray(centres, dtype=np.float64).reshape(-1, 3), requirements=("C", "W"))
        r = np.require(np.asarray(radii, dtype=np.float64).reshape(-1), requirements=("C", "W"))
        return _any_within(c, r, self.lo, self.radius, self.dims, self.first, self.cand_xyz)


@numba.njit(cache=True, nogil=True)
def _any_within(centres, radii, lo, radius, dims, first, cand_xyz):
    out = np.zeros(len(centres), dtype=np.bool_)
    for j in range(len(centres)):
        x, y, z = centres[j, 0], centres[j, 1], centres[j, 2]
        cell = _cell(x, y, z, lo, radius, dims)
        if cell < 0:
            continue
        for k in range(first[cell], first[cell + 1]):
            dx, dy, dz = cand_xyz[k, 0] - x, cand_xyz[k, 1] - y, cand_xyz[k, 2] - z
            if np.sqrt(dx * dx + dy * dy + dz * dz) - radii[j] <= 0.0:
                out[j] = True
                break
    return out


def nearest_within(ref: np.ndarray, query: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query point, the nearest reference point no farther than ``radius``.

    ref ``(R, 3)`` and query ``(Q, 3)``: float, the same frame and units (m); radius > 0.
    Returns distance ``(Q,) float64`` (inf where none is within the radius, or the query point is not
    finite) and index ``(Q,) int64`` into ref (``R`` where none), as
    ``scipy.spatial.cKDTree.query(query, distance_upper_bound=radius)`` answers for finite points.
    """
    ref = np.ascontiguousarray(ref, dtype=np.float64).reshape(-1, 3)
    query = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
    grid = Grid.build(ref, radius)
    if grid is not None:
        return grid.nearest(query)
    d, i = np.full(len(query), np.inf), np.full(len(query), len(ref), np.int64)
    fin = np.isfinite(query).all(axis=1)
    if len(ref):
        d[fin], i[fin] = cKDTree(ref).query(query[fin], distance_upper_bound=radius)
    return d, i


def chamfer_m(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (m) between ``(Na, 3)`` and ``(Nb, 3)``; NaN if either is empty."""
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    da = cKDTree(b).query(a)[0]
    db = cKDTree(a).query(b)[0]
    return 0.5 * (float(da.mean()) + float(db.mean()))
