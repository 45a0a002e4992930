"""The robot's points rendered from its model: what the dataset camera would see of the arm at
the output joints.

Per output frame: every link's visual mesh (URDF, through pinocchio/coal) is sampled densely
once (``spacing`` m, area-weighted, with the triangles' outward normals, cached per robot), posed
by forward kinematics of the output joints (all frames in one FK pass), projected with the
dataset camera (OpenCV pinhole, the rounding of ``core.docks.feasibility.project``) and
z-buffered: the nearest sample per pixel is a visible robot point. Those points, cropped with
the source's workspace (the recorded box, else the box of the source episode's points), fill the
slots of the source's robot points (farthest-point sampled to their count with fpsample, the
sampler the recorder uses); every scene and object point keeps its index and value, since the
method keeps the static scene and the objects as recorded.

What the z-buffer skips: samples whose surface faces away from the camera (the meshes are closed, so
such a sample only shows through a gap between front samples: skipping them moves a cloud by a
fraction of a millimetre), and links wholly outside the crop box unless their image box overlaps a
drawn pixel farther than their nearest corner (they could hide it; skipping the others is exact). The
z-buffer itself is one compiled pass per frame (``zbuffer``), over a key of depth and sample index.

The 4 mm spacing leaves about 3 samples per pixel where the arm comes nearest the simulator's
128 x 128 camera (fx 100 px, 0.66 m): a pixel there spans 6.6 mm. Sparser samples leave pixels of a
front surface empty, and a surface behind it shows through.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import fpsample
import numpy as np

from .. import frames
from ..vocabulary import LABEL_ROBOT
from . import zbuffer

#: pixels z-buffered at once (frames x image): 2 MB of buffer, which stays in cache from its
#: filling to its reading
_CHUNK_PIXELS = 1 << 18


@dataclass(frozen=True)
class SurfaceSamples:
    """link ``(P,) int`` index into ``robot.link_names``; points ``(P, 3) float64`` m and normals
    ``(P, 3)`` (unit, outward: the meshes wind their triangles consistently) in that link's frame."""

    link: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @functools.cached_property
    def normals_f32(self) -> np.ndarray:
        """``(P, 3) float32`` the normals, as the z-buffer reads them."""
        return np.ascontiguousarray(self.normals, dtype=np.float32)

    @functools.cached_property
    def offsets(self) -> np.ndarray:
        """``(P,) float32`` each sample's ``normal . point``: it faces a camera at ``c`` (link
        frame) when ``normal . c`` is larger."""
        return np.einsum("ij,ij->i", self.normals, self.points).astype(np.float32)

    @functools.cached_property
    def points_f32(self) -> np.ndarray:
        """``(P, 3) float32`` m the points, as the z-buffer reads them."""
        return np.ascontiguousarray(self.points, dtype=np.float32)

    @functools.cached_property
    def corners(self) -> np.ndarray:
        """``(L, 8, 3)`` corners of each link's sample box in its own frame (``L`` = links sampled:
        ``link.max() + 1``)."""
        out = np.zeros((int(self.link.max()) + 1, 8, 3))
        for k, (a, b) in self.runs:
            lo, hi = self.points[a:b].min(axis=0), self.points[a:b].max(axis=0)
            out[k] = [[(lo, hi)[i >> j & 1][j] for j in range(3)] for i in range(8)]
        return out

    @functools.cached_property
    def runs(self) -> list[tuple[int, tuple[int, int]]]:
        """``(link, (start, stop))`` of each run of samples on one link."""
        cut = np.flatnonzero(np.diff(self.link)) + 1
        starts, stops = np.r_[0, cut], np.r_[cut, len(self.link)]
        return [(int(self.link[a]), (int(a), int(b))) for a, b in zip(starts, stops, strict=True)]

    @functools.cached_property
    def run_table(self) -> np.ndarray:
        """``(R, 3) int64`` the runs as rows ``(link, start, stop)``."""
        return np.array([(k, a, b) for k, (a, b) in self.runs], dtype=np.int64).reshape(-1, 3)


@functools.cache
def surface_samples(robot, spacing: float = 0.004) -> SurfaceSamples:
    """Area-weighted samples of every link's visual mesh, about one per ``spacing`` m squared."""
    fid_to_link = {f: i for i, f in enumerate(robot.link_fids)}
    rng = np.random.default_rng(0)
    links, pts, normals = [], [], []
    for go in robot.visual_model.geometryObjects:
        link = fid_to_link.get(go.parentFrame)
        g = go.geometry
        if link is None or not hasattr(g, "tri_indices"):
            continue
        v = np.asarray(g.vertices(), dtype=np.float64) * np.asarray(go.meshScale)
        tri = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))])
        a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
        cross = np.cross(b - a, c - a)
        area = 0.5 * np.linalg.norm(cross, axis=1)
        n = max(int(area.sum() / spacing**2), 1)
        k = rng.choice(len(tri), size=n, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
        p = (1 - r1) * a[k] + r1 * (1 - r2) * b[k] + r1 * r2 * c[k]
        # a geometry's placement is relative to its parent joint; the link frame sits on that joint too
        link_T_geom = robot.pin_model.frames[go.parentFrame].placement.inverse() * go.placement
        pts.append(frames.transform_points(link_T_geom.homogeneous, p))
        normals.append((cross[k] / (2 * area[k, None])) @ link_T_geom.rotation.T)
        links.append(np.full(n, link))
    link_ids, pts_all, normals_all = np.concatenate(links), np.concatenate(pts), np.concatenate(normals)
    order = _drawing_order(link_ids, pts_all, normals_all)
    return SurfaceSamples(link_ids[order], pts_all[order], normals_all[order])


def _drawing_order(link: np.ndarray, points: np.ndarray, normals: np.ndarray, cell: float = 0.01) -> np.ndarray:
    """``(P,) int64`` an order of the samples that keeps one run per link, and within a link groups
    them by the direction of their normal (24 cones: a cube face, then its quadrant) and then by
    place (Morton order of ``cell`` m cubes).

    link ``(P,) int``; points ``(P, 3)`` m and normals ``(P, 3)`` unit, each in its link's frame.
    Neighbours in this order mostly all face the camera or all face away, and land on nearby
    pixels, which is what lets the z-buffer's loop predict its branch and stay in cache.
    """
    axis = np.argmax(np.abs(normals), axis=1)
    rows = np.arange(len(normals))
    cone = (
        axis * 8
        + (normals[rows, axis] > 0) * 4
        + (normals[rows, (axis + 1) % 3] > 0) * 2
        + (normals[rows, (axis + 2) % 3] > 0)
    )
    q = np.floor(points / cell).astype(np.int64)
    q -= q.min(axis=0)
    morton = np.zeros(len(q), dtype=np.int64)
    for bit in range(int(q.max(initial=0)).bit_length()):
        for d in range(3):
            morton |= ((q[:, d] >> bit) & 1) << (3 * bit + d)
    return np.lexsort((morton, cone, link))


def fps(xyz: np.ndarray, n: int) -> np.ndarray:
    """``(n,) int64`` farthest-point sample of ``xyz`` ``(M, 3)`` from index 0 (padded by repeating
    when ``M < n``), with the recorder's sampler (fpsample's bucket FPS).

    Its kd-tree is as deep as gives leaves of about 128 points: for the ~1000 points of a robot
    rendered at 128 x 128 that is 3 levels, a quarter faster than the recorder's 5, and as close
    to exact FPS (the largest and the mean distance to the sample are the same to 1 um).
    """
    if len(xyz) <= n:
        return np.resize(np.arange(len(xyz)), n)
    h = int(np.clip(round(np.log2(len(xyz) / 128)), 3, 9))
    return np.asarray(
        fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(xyz, dtype=np.float32), n, h=h, start_idx=0),
        dtype=np.int64,
    )


@dataclass(frozen=True)
class _PosedLinks:
    """The robot's links at the ``F`` frames to render, as the z-buffer reads them.

    img_T_link ``(F, L, 3, 4) float32``: intrinsics times camera-from-link, so a link-frame point gives
    pixel coordinates times depth; eye ``(F, L, 3) float32``: the camera in each link's frame (for the
    samples' facing); img_corners ``(F, L', 8, 3)`` and touches ``(F, L') bool``: each sampled link's
    box (:attr:`SurfaceSamples.corners`) in the image, and whether it meets the crop box in the world.
    """

    img_T_link: np.ndarray
    eye: np.ndarray
    img_corners: np.ndarray
    touches: np.ndarray

    @classmethod
    def at(cls, links: np.ndarray, camera, corners: np.ndarray, low: np.ndarray, high: np.ndarray) -> _PosedLinks:
        """links ``(F, L, 4, 4)`` world poses; camera: the dataset's; corners ``(L', 8, 3)`` in each
        link's frame; ``low``, ``high`` ``(3,)`` world m the crop box."""
        K = np.asarray(camera.intrinsic, dtype=np.float64)
        img_T_link = (K @ frames.invert(np.asarray(camera.extrinsic, dtype=np.float64))[:3] @ links).astype(np.float32)
        link_T_cam = frames.invert(links) @ np.asarray(camera.extrinsic, dtype=np.float64)
        eye = link_T_cam[..., :3, 3].astype(np.float32)
        sampled = links[:, : len(corners)]
        world_corners = np.einsum("tlij,lcj->tlci", sampled[..., :3, :3], corners) + sampled[:, :, None, :3, 3]
        touches = np.all(world_corners.max(axis=2) >= low, axis=2) & np.all(world_corners.min(axis=2) <= high, axis=2)
        img_corners = (
            np.einsum("tlij,lcj->tlci", img_T_link[:, : len(corners), :, :3], corners)
            + img_T_link[:, : len(corners), None, :, 3]
        )
        return cls(img_T_link, eye, img_corners, touches)


def _visible_points(
    posed: _PosedLinks,
    chunk: np.ndarray,
    links: np.ndarray,
    samples: SurfaceSamples,
    camera,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The visible robot points inside the crop box ``low``, ``high`` ``(3,)`` world m of the frames
    ``chunk`` (indices into ``posed``'s and ``links``' ``(F, L, 4, 4)`` frames): ``(M, 3) float64``
    world m in frame order, and ``(len(chunk) + 1,)`` the bounds of each frame's run of them."""
    width, height = int(camera.width), int(camera.height)
    bits = len(samples.link).bit_length()
    best = np.full((len(chunk), width * height), zbuffer.EMPTY)
    zbuffer.zbuffer(
        best,
        posed.img_T_link[chunk],
        posed.eye[chunk],
        posed.img_corners[chunk],
        posed.touches[chunk],
        samples.points_f32,
        samples.normals_f32,
        samples.offsets,
        samples.run_table,
        width,
        height,
        bits,
        zbuffer.depth_scale(bits),
    )
    flat = best.ravel()
    at = np.flatnonzero(flat != zbuffer.EMPTY)
    world, inside = zbuffer.visible_points(flat, at, links[chunk], samples.link, samples.points, low, high, bits)
    f, world = at[inside] // (width * height), world[inside]
    return world, np.searchsorted(f, np.arange(len(chunk) + 1))


def render_robot_points(
    robot,
    camera,
    joints: np.ndarray,
    dock,
    point_cloud: np.ndarray,
    labels: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    which: np.ndarray | None = None,
    spacing: float = 0.004,
    times: dict[str, float] | None = None,
) -> None:
    """Replace, in place, the robot's points by those the camera sees of the robot model at ``joints``.

    joints ``(T', dof)`` rad at ``dock`` ``(3,)``; point_cloud ``(T', N, C) float32`` world m (C 3
    or 6, rgb 0-255), labels ``(T', N) uint8`` (robot = 1), both after the scene and held objects
    were placed for the new dock; box: ``(low (3,), high (3,))`` world m crop; which: the output
    frames to render (all when None; each frame is rendered on its own, so rendering some first
    and the rest later gives the same points).

    Every other point keeps its index and value: the static scene and the objects stay as the source
    recorded them (the method's invariant, which skill frames are checked against). The robot's slots
    of each frame get a farthest-point sample of the model's visible, cropped surface; a frame where
    none of the model is visible keeps its edited robot points. times: seconds are added to its
    ``"zbuffer"`` (posing, projecting, z-buffering) and ``"sampling"`` (the farthest-point sample).
    """
    t0 = time.perf_counter()
    sampling = 0.0
    samples = surface_samples(robot, spacing)
    slots = {t: np.nonzero(labels[t] == LABEL_ROBOT)[0] for t in (range(len(point_cloud)) if which is None else which)}
    todo = np.array([t for t, s in slots.items() if len(s)], dtype=np.int64)
    if not len(todo):
        return
    # only the frames asked for: the rest may be rendered by a later call
    links = robot.link_poses(np.asarray(joints, dtype=np.float64)[todo], dock)  # (F, L, 4, 4), one FK pass
    low, high = (np.asarray(b, dtype=np.float64) for b in box)
    posed = _PosedLinks.at(links, camera, samples.corners, low, high)
    HW = int(camera.width) * int(camera.height)
    for chunk in np.array_split(np.arange(len(todo)), -(-len(todo) * HW // _CHUNK_PIXELS)):
        world, ends = _visible_points(posed, chunk, links, samples, camera, low, high)
        t1 = time.perf_counter()
        for j, t in enumerate(todo[chunk]):
            robot_xyz = world[ends[j] : ends[j + 1]]
            if not len(robot_xyz):
                continue
            point_cloud[t, slots[t], :3] = robot_xyz[fps(robot_xyz, len(slots[t]))].astype(np.float32)
        sampling += time.perf_counter() - t1
    if times is not None:
        times["zbuffer"] = times.get("zbuffer", 0.0) + time.perf_counter() - t0 - sampling
        times["sampling"] = times.get("sampling", 0.0) + sampling
