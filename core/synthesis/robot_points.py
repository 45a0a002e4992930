"""The robot's points rendered from its model: what the dataset camera would see of the arm at
the output joints.

Per output frame: every link's visual mesh (URDF, through pinocchio/coal) is sampled densely
once (``spacing`` m, area-weighted, cached per robot), posed by forward kinematics of the output
joints (all frames in one FK pass), projected with the dataset camera (``core.docks.feasibility
.project``, OpenCV pinhole) and z-buffered: the nearest sample per pixel is a visible robot
point. Those points, cropped with the source's workspace (the box of the source episode's
points), fill the slots of the source's robot points (farthest-point sampled to their count with
fpsample, the sampler the recorder uses); every scene and object point keeps its index and value,
since the method keeps the static scene and the objects as recorded.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import fpsample
import numpy as np

from .. import frames
from ..parsing.objects import LABEL_ROBOT

#: what each output episode's robot points came from (reported per output episode)
RENDERED, LINKWISE, RIGID = "rendered", "linkwise", "rigid"
#: metres; robot samples are never farther from the camera than this
_DEPTH_SPAN = 16.0
#: samples z-buffered at once (frames x samples per frame): small enough to stay in cache
_CHUNK_SAMPLES = 250_000


@dataclass(frozen=True)
class SurfaceSamples:
    """link ``(P,) int`` index into ``robot.link_names``; points ``(P, 3) float64`` m in that link's frame."""

    link: np.ndarray
    points: np.ndarray

    @functools.cached_property
    def points_t(self) -> np.ndarray:
        """``(3, P) float32`` the points as columns, for one matrix product per link and frame."""
        return np.ascontiguousarray(self.points.T, dtype=np.float32)

    @functools.cached_property
    def runs(self) -> list[tuple[int, tuple[int, int]]]:
        """``(link, (start, stop))`` of each run of samples on one link."""
        cut = np.flatnonzero(np.diff(self.link)) + 1
        starts, stops = np.r_[0, cut], np.r_[cut, len(self.link)]
        return [(int(self.link[a]), (int(a), int(b))) for a, b in zip(starts, stops, strict=True)]


@functools.cache
def surface_samples(robot, spacing: float = 0.004) -> SurfaceSamples:
    """Area-weighted samples of every link's visual mesh, about one per ``spacing`` m squared."""
    fid_to_link = {f: i for i, f in enumerate(robot.link_fids)}
    rng = np.random.default_rng(0)
    links, pts = [], []
    for go in robot.visual_model.geometryObjects:
        link = fid_to_link.get(go.parentFrame)
        g = go.geometry
        if link is None or not hasattr(g, "tri_indices"):
            continue
        v = np.asarray(g.vertices(), dtype=np.float64) * np.asarray(go.meshScale)
        tri = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))])
        a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        n = max(int(area.sum() / spacing**2), 1)
        k = rng.choice(len(tri), size=n, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
        p = (1 - r1) * a[k] + r1 * (1 - r2) * b[k] + r1 * r2 * c[k]
        # a geometry's placement is relative to its parent joint; the link frame sits on that joint too
        link_T_geom = robot.pin_model.frames[go.parentFrame].placement.inverse() * go.placement
        pts.append(frames.transform_points(link_T_geom.homogeneous, p))
        links.append(np.full(n, link))
    link = np.concatenate(links)
    order = np.argsort(link, kind="stable")  # one run per link
    return SurfaceSamples(link[order], np.concatenate(pts)[order])


def _visible(camera, img: np.ndarray) -> np.ndarray:
    """Z-buffer of many frames at once: img ``(F, 3, P) float32``, samples as ``K @ p_cam`` (pixel
    coordinates times depth, depth last) of the dataset camera.

    Returns the flat indices ``f * P + p`` of the nearest sample of every covered pixel, in frame
    then pixel order. One ``minimum.at`` over a per-pixel key of quantised depth and sample index
    (the nearest sample wins; equal depths go to the lower index) replaces a sort per frame.
    """
    F, _, P = img.shape
    W, H = int(camera.width), int(camera.height)
    z = img[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / z
        u = img[:, 0] * inv
        v = img[:, 1] * inv
    # the pixel is the rounded projection: u in [-0.5, W - 0.5) rounds into the image
    ok = np.flatnonzero((z > 0) & (z < _DEPTH_SPAN) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5))
    pix = (ok // P) * (H * W) + np.rint(v.ravel()[ok]).astype(np.int64) * W + np.rint(u.ravel()[ok]).astype(np.int64)
    bits = max(int(F * P).bit_length(), 1)
    key = (z.ravel()[ok] * np.float32(2 ** (62 - bits) / _DEPTH_SPAN)).astype(np.int64) << bits | ok
    best = np.full(F * H * W, np.iinfo(np.int64).max)
    np.minimum.at(best, pix, key)
    return best[best != np.iinfo(np.int64).max] & ((1 << bits) - 1)


def fps(xyz: np.ndarray, n: int) -> np.ndarray:
    """``(n,) int64`` farthest-point sample of ``xyz`` ``(M, 3)`` from index 0 (padded by repeating
    when ``M < n``), as the recorder samples its clouds."""
    if len(xyz) <= n:
        return np.resize(np.arange(len(xyz)), n)
    return np.asarray(
        fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(xyz, dtype=np.float32), n, h=5, start_idx=0),
        dtype=np.int64,
    )


def render_robot_points(
    robot,
    camera,
    joints: np.ndarray,
    dock,
    point_cloud: np.ndarray,
    labels: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    spacing: float = 0.004,
) -> tuple[np.ndarray, np.ndarray]:
    """Replace the robot's points by those the camera sees of the robot model at ``joints``.

    joints ``(T', dof)`` rad at ``dock`` ``(3,)``; point_cloud ``(T', N, C) float32`` world m (C 3
    or 6, rgb 0-255), labels ``(T', N) uint8`` (robot = 1), both after the scene and held objects
    were placed for the new dock; box: ``(low (3,), high (3,))`` world m crop. Returns the new
    ``(T', N, C) float32`` cloud and ``(T', N) uint8`` labels (robot points labelled 1).

    Every other point keeps its index and value: the static scene and the objects stay as the source
    recorded them (the method's invariant, which skill frames are checked against). The robot's slots
    of each frame get a farthest-point sample of the model's visible, cropped surface; a frame where
    none of the model is visible keeps its edited robot points.
    """
    samples = surface_samples(robot, spacing)
    links = robot.link_poses(np.asarray(joints, dtype=np.float64), dock)  # (T', L, 4, 4), one FK pass
    # intrinsics times camera-from-link: one product per link gives pixel coordinates times depth
    K = np.asarray(camera.intrinsic, dtype=np.float64)
    img_T_link = (K @ frames.invert(np.asarray(camera.extrinsic, dtype=np.float64))[:3] @ links).astype(np.float32)
    low, high = (np.asarray(b, dtype=np.float64) for b in box)
    out_pc = point_cloud.copy()
    out_lab = labels.copy()
    slots = [np.nonzero(labels[t] == LABEL_ROBOT)[0] for t in range(len(point_cloud))]
    todo = np.array([t for t in range(len(point_cloud)) if len(slots[t])], dtype=np.int64)
    P = len(samples.link)
    for chunk in np.array_split(todo, -(-len(todo) * P // _CHUNK_SAMPLES)) if len(todo) else ():
        img = np.empty((len(chunk), 3, P), dtype=np.float32)
        for k, (a, b) in samples.runs:
            T = img_T_link[chunk, k]
            img[:, :, a:b] = T[:, :, :3] @ samples.points_t[:, a:b] + T[:, :, 3:]
        seen = _visible(camera, img)
        f, p = np.divmod(seen, P)
        T = links[chunk[f], samples.link[p]]
        world = np.einsum("mij,mj->mi", T[:, :3, :3], samples.points[p]) + T[:, :3, 3]
        inside = np.all((world >= low) & (world <= high), axis=1)
        f, world = f[inside], world[inside]
        ends = np.searchsorted(f, np.arange(len(chunk) + 1))
        for j, t in enumerate(chunk):
            robot_xyz = world[ends[j] : ends[j + 1]]
            if not len(robot_xyz):
                continue
            out_pc[t, slots[t], :3] = robot_xyz[fps(robot_xyz, len(slots[t]))].astype(np.float32)
    return out_pc, out_lab
