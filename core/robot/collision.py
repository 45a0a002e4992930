"""Cheap collision geometry for planning: a sphere model of the arm and a point-cloud scene.

* :func:`sphere_model` fits a few spheres per link to the URDF collision geometry (once per
  model, cached). Sphere centres are stored in the frame of the link's **parent joint**
  (pinocchio ``oMi``), so one forward-kinematics pass places them all.
* Self-collision pairs are links that are neither rigidly attached nor joined by one joint,
  minus pairs the robot's SRDF disables (found at ``<urdf dir>/../srdf/<urdf stem>.srdf``) and
  pairs whose spheres already touch at ``model.neutral``.
* :class:`SceneObstacles` is a voxel-downsampled world point cloud in a ``cKDTree``.
* :class:`CollisionChecker` tests joint configurations at one dock. Spheres on the base link
  (parent joint 0, i.e. fixed to the dock) are not tested against the scene during planning:
  :meth:`CollisionChecker.base_in_collision` tests them once (a dock inside an obstacle).
  A checker may leave out link pairs a source episode showed touching (``allowed_pairs``, learned
  at the source's own dock by :mod:`dockanywhere.core.docks.calibration`).

The caller must remove the robot's own points from the scene cloud.
"""

from __future__ import annotations

import dataclasses
import functools
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .. import frames
from ..neighbours import Grid
from .model import RobotModel


@dataclasses.dataclass(frozen=True)
class SphereModel:
    """Spheres of one robot (S spheres, P self-collision pairs).

    joint: (S,) int, pinocchio parent joint of each sphere (0 = fixed to the arm base).
    link: (S,) int, index into ``link_names``; center: (S, 3) float64 m in the joint frame;
    radius: (S,) float64 m; pairs: (P, 2) int sphere indices tested for self-collision.
    """

    link_names: tuple[str, ...]
    joint: np.ndarray
    link: np.ndarray
    center: np.ndarray
    radius: np.ndarray
    pairs: np.ndarray

    @property
    def moving(self) -> np.ndarray:
        """(S,) bool: spheres that move with the joints (tested against the scene)."""
        return self.joint > 0


def _shape_points(geom) -> np.ndarray:
    """Surface points (N, 3) of one coal shape in its own frame: vertices + triangle centroids."""
    name = type(geom).__name__
    if name.startswith("BVH") or name.startswith("Convex"):
        v = np.asarray(geom.vertices(), dtype=np.float64)
        tri = np.array([[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))])
        return np.concatenate([v, v[tri].mean(axis=1)]) if len(tri) else v
    g = np.stack(np.meshgrid(*[np.linspace(-1, 1, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.abs(g).max(axis=1) == 1.0]  # cube surface grid
    if name == "Box":
        return g * np.asarray(geom.halfSide)
    if name == "Sphere":
        return geom.radius * g / np.linalg.norm(g, axis=1, keepdims=True)
    if name in ("Cylinder", "Capsule"):
        r, h = geom.radius, geom.halfLength
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)], 1)
        z = np.linspace(-h - (r if name == "Capsule" else 0), h + (r if name == "Capsule" else 0), 7)
        return np.concatenate([ring + [0, 0, zi] for zi in z])
    raise ValueError(f"unsupported collision shape {name}")


def _fit_bins(pts: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut ``pts`` (N, 3) into n slabs along its principal axis; one bounding sphere per slab."""
    mean = pts.mean(axis=0)
    axes = np.linalg.svd(pts - mean, full_matrices=False)[2]
    local = (pts - mean) @ axes.T
    t = local[:, 0]
    edges = np.linspace(t.min(), t.max() + 1e-12, n + 1)
    centers, radii = [], []
    for k in range(n):
        sel = local[(t >= edges[k]) & (t <= edges[k + 1])]
        if not len(sel):
            continue
        c = 0.5 * (sel.min(axis=0) + sel.max(axis=0))
        centers.append(mean + c @ axes)
        radii.append(np.linalg.norm(sel - c, axis=1).max())
    return np.array(centers), np.array(radii)


def fit_spheres(points: np.ndarray, max_spheres: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering ``points`` (N, 3): centres (n, 3) and radii (n,), same frame and units.

    Tries 1..max_spheres slabs along the principal axis and keeps the one with the smallest
    largest radius plus 5 mm per sphere (tight spheres, few of them)."""
    best = None
    for n in range(1, max_spheres + 1):
        c, r = _fit_bins(points, n)
        cost = float(r.max()) + 0.005 * len(r)
        if best is None or cost < best[0]:
            best = (cost, c, r)
    assert best is not None  # max_spheres >= 1
    return best[1], best[2]


def _link_points(model: RobotModel) -> dict[int, tuple[int, np.ndarray]]:
    """link index -> (parent joint, (N, 3) surface points in that joint's frame)."""
    fid_to_link = {f: i for i, f in enumerate(model.link_fids)}
    out: dict[int, tuple[int, list]] = {}
    for go in model.collision_model.geometryObjects:
        link = fid_to_link.get(go.parentFrame)
        if link is None:
            continue
        pts = frames.transform_points(go.placement.homogeneous, _shape_points(go.geometry))
        out.setdefault(link, (go.parentJoint, []))[1].append(pts)
    return {k: (j, np.concatenate(p)) for k, (j, p) in out.items()}


def _srdf_disabled(model: RobotModel) -> set[frozenset[str]]:
    urdf = Path(model.urdf_path)
    srdf = urdf.parent.parent / "srdf" / (urdf.stem + ".srdf")
    if not srdf.is_file():
        return set()
    root = ET.parse(srdf).getroot()
    return {frozenset((e.get("link1", ""), e.get("link2", ""))) for e in root.iter("disable_collisions")}


def _self_pairs(model: RobotModel, joint, link, center, radius) -> np.ndarray:
    """Sphere index pairs (P, 2) to test for self-collision (see the module docstring)."""
    parents = list(model.pin_model.parents)
    disabled = _srdf_disabled(model)
    world = model.joint_poses(model.neutral[None])[0]
    wc = np.einsum("sab,sb->sa", world[joint, :3, :3], center) + world[joint, :3, 3]
    pairs = []
    links = sorted(set(link.tolist()))
    for a in links:
        for b in links:
            ja, jb = int(joint[link == a][0]), int(joint[link == b][0])
            if b <= a or ja == jb or parents[ja] == jb or parents[jb] == ja:
                continue
            if frozenset((model.link_names[a], model.link_names[b])) in disabled:
                continue
            ia, ib = np.nonzero(link == a)[0], np.nonzero(link == b)[0]
            I, J = np.repeat(ia, len(ib)), np.tile(ib, len(ia))
            if np.any(np.linalg.norm(wc[I] - wc[J], axis=1) < radius[I] + radius[J]):
                continue  # touching at the home pose: not a meaningful pair for spheres
            pairs.append(np.stack([I, J], 1))
    return np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=int)


@functools.cache
def sphere_model(model: RobotModel) -> SphereModel:
    """Fit (once per model, cached) the sphere model of ``model``'s collision geometry."""
    joints: list[int] = []
    links: list[int] = []
    centers: list[np.ndarray] = []
    radii: list[np.ndarray] = []
    for li, (j, pts) in sorted(_link_points(model).items()):
        c, r = fit_spheres(pts)
        joints += [j] * len(r)
        links += [li] * len(r)
        centers.append(c)
        radii.append(r)
    joint, link = np.array(joints), np.array(links)
    center, radius = np.concatenate(centers), np.concatenate(radii)
    pairs = _self_pairs(model, joint, link, center, radius)
    return SphereModel(tuple(model.link_names), joint, link, center, radius, pairs)


@dataclasses.dataclass(frozen=True)
class SceneObstacles:
    """Static obstacles: ``points`` (M, 3) float64 world m (voxel-downsampled), their kd-tree and,
    when known, each point's ``labels`` (M,) uint8 (0 scene, k >= 2 object k; voxels never mix labels)."""

    points: np.ndarray
    tree: cKDTree | None
    voxel: float
    labels: np.ndarray | None = None
    #: what is derived from this scene and asked for again by every dock of a source episode
    _derived: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def from_points(cls, points, voxel: float = 0.01, labels=None) -> SceneObstacles:
        """Build from world points (M, 3) m; one centroid per ``voxel`` (m) cube and label (0 = keep all).

        labels: optional (M,) integer label of each point."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lab = None if labels is None else np.asarray(labels, dtype=np.int64).reshape(-1)
        fin = np.isfinite(p).all(axis=1)
        p, lab = p[fin], (None if lab is None else lab[fin])
        if voxel > 0 and len(p):
            cell = np.floor(p / voxel).astype(np.int64)
            cell -= cell.min(axis=0)
            span = cell.max(axis=0) + 1
            key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]  # one int per voxel
            if lab is not None:
                key = key * 256 + lab
            _, first, inv, cnt = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
            p = np.stack([np.bincount(inv, p[:, i]) for i in range(3)], 1) / cnt[:, None]
            lab = None if lab is None else lab[first]
        return cls(p, cKDTree(p) if len(p) else None, float(voxel), None if lab is None else lab.astype(np.uint8))

    def without(self, mask) -> SceneObstacles:
        """A copy without the points where ``mask`` (M,) bool is True."""
        mask = np.asarray(mask, dtype=bool)
        keep = self.points[~mask]
        return SceneObstacles(
            keep, cKDTree(keep) if len(keep) else None, self.voxel, None if self.labels is None else self.labels[~mask]
        )

    def without_labels(self, labels) -> SceneObstacles:
        """This scene without the points carrying ``labels`` (the same object for the same labels)."""
        key = ("without", frozenset(int(k) for k in labels))
        if key not in self._derived:
            self._derived[key] = self.without(self.of_labels(labels))
        return self._derived[key]

    def grid(self, reach: float) -> Grid | None:
        """The neighbour grid of the points for queries up to ``reach`` m (None: no points, or too
        wide a scene for a grid); built once per reach."""
        key = ("grid", reach)
        if key not in self._derived:
            self._derived[key] = Grid.build(self.points, reach)
        return self._derived[key]

    def of_labels(self, labels) -> np.ndarray:
        """(M,) bool: points whose label is in ``labels`` (all False when labels are unknown)."""
        if self.labels is None:
            return np.zeros(len(self.points), dtype=bool)
        return np.isin(self.labels, np.asarray(list(labels), dtype=np.int64))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _centres(H, world, joint, centre):
    """``(K, S, 3)`` world sphere centres: ``world @ H[k, joint[s]] @ centre[s]`` (H: origin_T_joint)."""
    K, J, S = H.shape[0], H.shape[1], len(joint)
    out = np.empty((K, S, 3))
    A = np.empty((J, 3, 4))  # world_T_joint, rows 0-2
    for k in range(K):
        for j in range(J):
            for i in range(3):
                for m in range(4):
                    A[j, i, m] = world[i, 0] * H[k, j, 0, m] + world[i, 1] * H[k, j, 1, m] + world[i, 2] * H[k, j, 2, m]
                A[j, i, 3] += world[i, 3]
        for s in range(S):
            a = A[joint[s]]
            for i in range(3):
                out[k, s, i] = a[i, 0] * centre[s, 0] + a[i, 1] * centre[s, 1] + a[i, 2] * centre[s, 2] + a[i, 3]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pairs_clear(c, pi, pj, rsum):
    """``(K,) bool``: every paired sphere distance minus the radii sum is positive."""
    out = np.ones(c.shape[0], dtype=np.bool_)
    for k in range(c.shape[0]):
        for p in range(len(pi)):
            dx = c[k, pi[p], 0] - c[k, pj[p], 0]
            dy = c[k, pi[p], 1] - c[k, pj[p], 1]
            dz = c[k, pi[p], 2] - c[k, pj[p], 2]
            if not np.sqrt(dx * dx + dy * dy + dz * dz) - rsum[p] > 0.0:
                out[k] = False
                break
    return out


class _Broadphase:
    """Coarse occupancy grid of scene points dilated by ``reach`` m: a sphere centre in an empty
    cell cannot be within ``reach`` of any point, so only centres in full cells go to the kd-tree."""

    def __init__(self, points: np.ndarray, reach: float, cell: float = 0.04) -> None:
        w = int(np.ceil(reach / cell))
        self.cell = cell
        self.origin = points.min(axis=0) - (w + 1) * cell
        idx = np.floor((points - self.origin) / cell).astype(np.int64)
        self.dims = idx.max(axis=0) + w + 2
        grid = np.zeros(self.dims, dtype=bool)
        grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        self.grid = ndimage.maximum_filter(grid, size=2 * w + 1, mode="constant")  # separable cube dilation

    def candidates(self, centers: np.ndarray) -> np.ndarray:
        """(N,) bool for centres (N, 3): True where a scene point may be within ``reach``."""
        idx = np.floor((centers - self.origin) / self.cell).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.dims), axis=1)
        out = np.zeros(len(centers), dtype=bool)
        i = idx[inside]
        out[inside] = self.grid[i[:, 0], i[:, 1], i[:, 2]]
        return out


@dataclasses.dataclass(frozen=True)
class SelfContact:
    """Two links whose spheres overlap: their names (sphere-model order), the deepest overlap
    ``depth`` (m, > 0 touching) and the configuration index ``frame`` where it is deepest."""

    links: tuple[str, str]
    depth: float
    frame: int

    def describe(self) -> str:
        return f"{self.links[0]} / {self.links[1]}"


class CollisionChecker:
    """Validity of joint configurations (dof,) rad of ``model`` docked at ``dock`` (3,).

    margin: extra clearance (m) required between robot spheres and scene points.
    allowed_points_mask: optional (M,) bool over ``scene.points``; True points are ignored.
    allowed_pairs: link-name pairs ``(a, b)`` (either order) whose self-collision is not tested.
    """

    def __init__(
        self,
        model: RobotModel,
        dock,
        scene: SceneObstacles | None = None,
        margin: float = 0.0,
        allowed_points_mask=None,
        allowed_pairs: Iterable[tuple[str, str]] = (),
    ) -> None:
        self.model, self.dock, self.margin = model, np.asarray(dock, dtype=np.float64), float(margin)
        self.spheres = sphere_model(model)
        self.world_T_origin = model.world_T_origin(self.dock)
        if scene is not None and allowed_points_mask is not None:
            scene = scene.without(allowed_points_mask)
        self._set_scene(scene)
        sp = self.spheres
        self._mov = np.nonzero(sp.moving)[0]
        self.allowed_pairs: tuple[tuple[str, str], ...] = tuple(
            sorted({(min(a, b), max(a, b)) for a, b in allowed_pairs})
        )
        self._pairs = sp.pairs[~self._pair_allowed(self.allowed_pairs)]
        # contiguous copies: the compiled test sees one array layout whatever was left out
        self._pi, self._pj = np.ascontiguousarray(self._pairs[:, 0]), np.ascontiguousarray(self._pairs[:, 1])
        self._rsum = sp.radius[self._pi] + sp.radius[self._pj]

    def _pair_allowed(self, allowed) -> np.ndarray:
        """(P,) bool over ``spheres.pairs``: sphere pairs whose links are an allowed pair."""
        sp = self.spheres
        out = np.zeros(len(sp.pairs), dtype=bool)
        if not allowed:
            return out
        names = np.asarray(sp.link_names)
        a, b = names[sp.link[sp.pairs[:, 0]]], names[sp.link[sp.pairs[:, 1]]]
        for x, y in allowed:
            out |= ((a == x) & (b == y)) | ((a == y) & (b == x))
        return out

    def self_contacts(self, qs) -> list[SelfContact]:
        """The tested link pairs whose spheres overlap at any of ``qs`` (K, dof) rad, deepest first."""
        gap = self._self_gap(self.sphere_centers(qs))  # (K, P)
        if not gap.size or gap.min() > 0:
            return []
        sp, names = self.spheres, self.spheres.link_names
        la, lb = sp.link[self._pi], sp.link[self._pj]
        key = la * len(names) + lb
        out = []
        for k in np.unique(key[(gap <= 0).any(axis=0)]):
            cols = np.flatnonzero(key == k)
            sub = gap[:, cols]
            frame, col = np.unravel_index(int(np.argmin(sub)), sub.shape)
            links = (names[int(la[cols[0]])], names[int(lb[cols[0]])])
            out.append(SelfContact(links, float(-sub[frame, col]), int(frame)))
        return sorted(out, key=lambda c: -c.depth)

    def _set_scene(self, scene: SceneObstacles | None) -> None:
        self.scene = scene
        self._reach = float(self.spheres.radius[self.spheres.moving].max()) + self.margin + 1e-6
        self._grid: Grid | None = None
        self._broad: _Broadphase | None = None
        if scene is not None and scene.tree is not None:
            # valid_batch's compiled test; a scene too wide for a grid gets the broadphase and kd-tree
            self._grid = scene.grid(self._reach)
            if self._grid is None:
                self._broad = _Broadphase(scene.points, self._reach)

    def sphere_centers(self, qs) -> np.ndarray:
        """World sphere centres (K, S, 3) float64 m for configurations ``qs`` (K, dof) rad."""
        H = self.model.joint_poses(np.asarray(qs, dtype=np.float64).reshape(-1, self.model.dof))
        return _centres(H, self.world_T_origin, self.spheres.joint, self.spheres.center)

    def _scene_gap(self, c: np.ndarray, bound: float = np.inf) -> np.ndarray:
        """(K, S_moving) distance from moving spheres to the nearest scene point minus r + margin."""
        r = self.spheres.radius[self._mov] + self.margin
        cm = c[:, self._mov].reshape(-1, 3)
        d = np.full(len(cm), np.inf)
        if self.scene is not None and self.scene.tree is not None:
            # the broadphase prunes bounded queries (it exists where the scene has no grid)
            broad = self._broad
            near = broad.candidates(cm) if broad is not None and np.isfinite(bound) else np.ones(len(cm), dtype=bool)
            if near.any():
                d[near] = self.scene.tree.query(cm[near], k=1, distance_upper_bound=bound)[0]
        return d.reshape(len(c), -1) - r

    def _self_gap(self, c: np.ndarray) -> np.ndarray:
        """(K, P) distance between paired spheres minus the sum of their radii."""
        return np.linalg.norm(c[:, self._pi] - c[:, self._pj], axis=-1) - self._rsum

    def valid_batch(self, qs) -> np.ndarray:
        """(K,) bool: configurations ``qs`` (K, dof) within joint limits and collision-free."""
        qs = np.asarray(qs, dtype=np.float64).reshape(-1, self.model.dof)
        lim = np.all((qs >= self.model.lower - 1e-9) & (qs <= self.model.upper + 1e-9), axis=1)
        c = self.sphere_centers(qs)
        ok = lim & _pairs_clear(c, self._pi, self._pj, self._rsum)
        return ok & self._scene_free(c)

    def scene_free(self, qs) -> np.ndarray:
        """(K,) bool: the moving spheres at ``qs`` (K, dof) rad clear the scene (+ margin); limits and
        self-collision are not tested."""
        return self._scene_free(self.sphere_centers(np.asarray(qs, dtype=np.float64).reshape(-1, self.model.dof)))

    def _scene_free(self, c: np.ndarray) -> np.ndarray:
        """(K,) bool for sphere centres ``c`` (K, S, 3): the moving spheres clear the scene."""
        if self._grid is None:
            return np.all(self._scene_gap(c, self._reach) > 0.0, axis=1)
        r = np.broadcast_to(self.spheres.radius[self._mov] + self.margin, (len(c), len(self._mov)))
        hit = self._grid.any_within(c[:, self._mov].reshape(-1, 3), r.reshape(-1))
        return np.asarray(~hit.reshape(len(c), -1).any(axis=1))

    def is_valid(self, q) -> bool:
        """True when ``q`` (dof,) rad is within limits and collision-free."""
        return bool(self.valid_batch(q)[0])

    def why_invalid(self, q) -> str:
        """Human-readable reason why ``q`` (dof,) rad is invalid ("" when it is valid)."""
        q = np.asarray(q, dtype=np.float64).reshape(self.model.dof)
        bad = np.nonzero((q < self.model.lower - 1e-9) | (q > self.model.upper + 1e-9))[0]
        if len(bad):
            return "outside joint limits: " + ", ".join(self.model.joint_names[i] for i in bad)
        c = self.sphere_centers(q)
        reasons = []
        gap = self._self_gap(c)[0]
        if len(gap) and gap.min() <= 0:
            a, b = self._pairs[int(np.argmin(gap))]
            names = self.spheres.link_names
            reasons.append(
                f"self-collision {names[self.spheres.link[a]]} / {names[self.spheres.link[b]]} ({-gap.min():.3f} m)"
            )
        gap = self._scene_gap(c)[0]
        if len(gap) and gap.min() <= 0:
            link = self.spheres.link_names[self.spheres.link[self._mov[int(np.argmin(gap))]]]
            reasons.append(f"scene collision at {link} ({-gap.min():.3f} m deep incl. margin)")
        return "; ".join(reasons)

    def scene_clearance(self, q) -> float:
        """Smallest gap (m, negative = penetration) between moving spheres (+ margin) and the scene."""
        return float(self._scene_gap(self.sphere_centers(q)).min(initial=np.inf))

    def clearance(self, q) -> float:
        """Smallest gap (m, negative = penetration): scene (incl. margin) or between paired links."""
        c = self.sphere_centers(q)
        return float(min(self._scene_gap(c).min(initial=np.inf), self._self_gap(c).min(initial=np.inf)))

    def allow_contacts(self, q_list, inflate: float = 0.01, labels=None) -> int:
        """Drop scene points touched by the robot at configurations ``q_list`` (N, dof) rad.

        A point is dropped when it lies within a moving sphere's radius + margin + inflate (m)
        and, when ``labels`` is given, carries one of them (the objects the robot is meant to
        touch; nothing is dropped when the scene has no labels). Returns how many points were
        removed; the checker's scene is replaced in place."""
        if self.scene is None or self.scene.tree is None:
            return 0
        c = self.sphere_centers(q_list)[:, self._mov].reshape(-1, 3)
        r = np.tile(self.spheres.radius[self._mov], len(c) // len(self._mov)) + self.margin + inflate
        hits = self.scene.tree.query_ball_point(c, r)
        mask = np.zeros(len(self.scene.points), dtype=bool)
        mask[np.concatenate([np.asarray(h, dtype=int) for h in hits])] = True
        if labels is not None:
            mask &= self.scene.of_labels(labels)
        if mask.any():
            self._set_scene(self.scene.without(mask))
        return int(mask.sum())

    def without_labels(self, labels) -> CollisionChecker:
        """A checker at the same dock whose scene lacks the points carrying ``labels``."""
        if self.scene is None:
            return self
        out = CollisionChecker(self.model, self.dock, None, self.margin, allowed_pairs=self.allowed_pairs)
        out._set_scene(self.scene.without_labels(labels))
        return out

    def base_in_collision(self, floor_tol: float = 0.02) -> bool:
        """True when scene points lie inside the arm base (spheres fixed to the dock) or in the
        column under it down to the floor (world z = 0), ignoring points below ``floor_tol`` m."""
        if self.scene is None or self.scene.tree is None:
            return False
        return bool(self.base_overlap(self.scene.points, floor_tol=floor_tol).any())

    def base_overlap(self, points: np.ndarray, grow: float = 0.0, floor_tol: float = 0.02) -> np.ndarray:
        """``(M,) bool`` over world ``points`` (M, 3) m: inside the arm base's spheres (+ margin +
        ``grow`` m) or in the column under the base down to the floor, above ``floor_tol`` m."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        fixed = ~self.spheres.moving
        c = frames.transform_points(self.world_T_origin, self.spheres.center[fixed])
        r = self.spheres.radius[fixed] + self.margin
        above = p[:, 2] > floor_tol
        pos = r + grow > 0  # a sphere shrunk away by a negative margin holds nothing
        inside = points_in_spheres(p, c[None, pos], (r + grow)[pos]) if pos.any() else np.zeros(len(p), dtype=bool)
        base = self.model.arm_base(self.dock)[:3, 3]
        radius = float(np.max(np.linalg.norm((c - base)[:, :2], axis=1) + r)) if len(r) else 0.1
        col = (np.linalg.norm(p[:, :2] - base[:2], axis=1) < radius + grow) & (p[:, 2] < base[2])
        return above & (inside | col)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _in_spheres(points, centres, r2, lo, hi):
    inside = np.zeros(len(points), dtype=np.bool_)
    for i in range(len(points)):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if x < lo[0] or y < lo[1] or z < lo[2] or x > hi[0] or y > hi[1] or z > hi[2]:
            continue  # outside every sphere's box
        for k in range(len(centres)):
            dx, dy, dz = centres[k, 0] - x, centres[k, 1] - y, centres[k, 2] - z
            if dx * dx + dy * dy + dz * dz <= r2[k]:
                inside[i] = True
                break
    return inside


def points_in_spheres(points: np.ndarray, centres: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Which points lie inside any sphere of any frame.

    points ``(N, 3)``; centres ``(F, S, 3)`` world m; radius ``(S,)`` m. Returns ``(N,) bool``.
    One compiled pass over the points; those outside the spheres' common box are skipped unchecked.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(points) or not centres.size:
        return np.zeros(len(points), dtype=bool)
    c = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3)
    r = np.tile(np.asarray(radius, dtype=np.float64), len(c) // len(radius))
    return _in_spheres(points, c, r * r, (c - r[:, None]).min(axis=0), (c + r[:, None]).max(axis=0))
