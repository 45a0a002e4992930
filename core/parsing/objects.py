"""Which points are robot, which are objects, which move with the gripper.

Three sources, in order of preference:

* ``data/point_label`` recorded with the data (0 scene, 1 robot, k >= 2 object k);
* ``objects[].box`` in the dataset attribute (object points are the frame-0
  points inside each box, world frame);
* automatic: DBSCAN clustering (open3d) of the first frame; the cluster that
  holds the point nearest to the end effector is the robot (with whatever it
  already holds), every other cluster is an object candidate.

Per frame, the points that the observation edit must move (``moving``) are the
robot's and those of an object while it is held. Without labels they are the
frame-t points farther than ``static_tol`` from every static frame-0 point (a
real camera samples a new cloud every frame, so points cannot be tracked by
index).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .. import frames
from ..neighbours import nearest_within
from ..vocabulary import LABEL_ROBOT, LABEL_SCENE
from .segments import gripper_events


@dataclass(frozen=True)
class ObjectConfig:
    """Object segmentation settings (metres)."""

    cluster_eps: float = 0.02
    cluster_min_points: int = 5
    static_tol: float = 0.015
    min_object_points: int = 10

    def __post_init__(self) -> None:
        if self.cluster_eps <= 0 or self.static_tol <= 0:
            raise ValueError("cluster_eps and static_tol must be positive metres")
        if self.cluster_min_points < 1 or self.min_object_points < 1:
            raise ValueError("cluster_min_points and min_object_points must be >= 1")


@dataclass
class SceneObjects:
    """Objects found in an episode's first frame.

    names: K object names; labels: K point labels (>= 2); centres ``(K, 3)``
    and boxes ``(K, 2, 3)`` (min corner, max corner): world metres, frame 0.
    labels0: ``(N,) uint8`` label of every frame-0 point. method: how found.
    """

    names: list[str]
    labels: list[int]
    centres: np.ndarray
    boxes: np.ndarray
    labels0: np.ndarray
    method: str

    def nearest(self, point: np.ndarray, points0: np.ndarray) -> int | None:
        """Index of the object whose frame-0 points come closest to ``point`` ``(3,)``."""
        best, best_d = None, np.inf
        for k, lab in enumerate(self.labels):
            pts = points0[self.labels0 == lab]
            if len(pts):
                d = float(np.min(np.linalg.norm(pts - point, axis=1)))
                if d < best_d:
                    best, best_d = k, d
        return best


def _box_mask(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    return np.all((points >= box[0]) & (points <= box[1]), axis=-1)


def _summarise(
    points0: np.ndarray, labels0: np.ndarray, names: list[str], labels: list[int], method: str
) -> SceneObjects:
    centres, boxes = [], []
    for lab in labels:
        pts = points0[labels0 == lab]
        centres.append(pts.mean(axis=0))
        boxes.append(np.stack([pts.min(axis=0), pts.max(axis=0)]))
    return SceneObjects(
        names, labels, np.reshape(centres, (-1, 3)), np.reshape(boxes, (-1, 2, 3)), labels0.astype(np.uint8), method
    )


def robot_cluster(points0: np.ndarray, ee0: np.ndarray, cfg: ObjectConfig) -> tuple[np.ndarray, np.ndarray]:
    """DBSCAN the first frame; return (cluster id per point ``(N,)``, robot mask ``(N,)``).

    points0 ``(N, 3)`` world metres; ee0 ``(3,)`` end-effector position at frame 0.
    """
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points0.astype(np.float64)))
    cid = np.asarray(pcd.cluster_dbscan(eps=cfg.cluster_eps, min_points=cfg.cluster_min_points))
    nearest = int(np.argmin(np.linalg.norm(points0 - ee0, axis=1)))
    if cid[nearest] < 0:
        return cid, np.linalg.norm(points0 - ee0, axis=1) < 2 * cfg.cluster_eps
    return cid, cid == cid[nearest]


def find_objects(
    points0: np.ndarray, ee0: np.ndarray, *, point_label0: np.ndarray | None, object_specs: tuple, cfg: ObjectConfig
) -> SceneObjects:
    """Segment the first frame.

    points0 ``(N, 3)`` world metres; ee0 ``(3,)``; point_label0 ``(N,) uint8`` or None;
    object_specs: the attribute's ``objects`` (names with a label or a box).
    Raises ValueError naming the object when a box or label holds no point.
    """
    if point_label0 is not None:
        labels = sorted(int(v) for v in np.unique(point_label0) if v >= 2)
        by_label = {s.label: s.name for s in object_specs if s.label is not None}
        names = [by_label.get(lab, f"object_{lab}") for lab in labels]
        return _summarise(points0, np.asarray(point_label0), names, labels, "point_label")
    cid, robot = robot_cluster(points0, ee0, cfg)
    labels0 = np.where(robot, LABEL_ROBOT, LABEL_SCENE).astype(np.uint8)
    boxes = [s for s in object_specs if s.box is not None]
    if boxes:
        names, labels = [], []
        for i, spec in enumerate(boxes):
            inside = _box_mask(points0, np.asarray(spec.box, dtype=np.float64)) & ~robot
            if not inside.any():
                raise ValueError(f"objects[{i}].box ({spec.name}): no first-frame point lies inside it")
            labels0[inside] = 2 + i
            names.append(spec.name)
            labels.append(2 + i)
        return _summarise(points0, labels0, names, labels, "box")
    names, labels = [], []
    for c in sorted(set(cid[(~robot) & (cid >= 0)].tolist())):
        mask = cid == c
        if mask.sum() >= cfg.min_object_points:
            lab = 2 + len(labels)
            labels0[mask] = lab
            labels.append(lab)
            names.append(f"object_{len(labels)}")
    return _summarise(points0, labels0, names, labels, "auto")


def held_intervals(gripper: np.ndarray, closed_value: float) -> list[tuple[int, int]]:
    """``[start, stop)`` frame ranges during which the gripper is closed; gripper ``(T,)``."""
    closed = np.isclose(np.asarray(gripper, dtype=np.float64), closed_value)
    events = gripper_events(closed)
    bounds = np.concatenate([[0], events, [len(closed)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if closed[a]]


@dataclass
class MotionMasks:
    """Per-frame point roles. moving: ``(T, N) bool`` (robot or held object);
    labels: ``(T, N) uint8`` (0 scene, 1 robot, k object k)."""

    moving: np.ndarray
    labels: np.ndarray


def motion_masks(
    point_cloud: np.ndarray,
    ee_poses: np.ndarray,
    gripper: np.ndarray,
    objects: SceneObjects,
    held: list[tuple[int, int, int | None]],
    point_label: np.ndarray | None,
    cfg: ObjectConfig,
) -> MotionMasks:
    """Find the points each frame's edit must move.

    point_cloud ``(T, N, 3+)`` world metres; ee_poses ``(T, 4, 4)`` world;
    held: ``(start, stop, object index or None)`` grasp intervals, the object
    moving rigidly with the end effector inside them. point_label ``(T, N)`` or None.
    """
    xyz = point_cloud[..., :3]
    T, N = xyz.shape[:2]
    if point_label is not None:
        labels = np.asarray(point_label, dtype=np.uint8)
        moving = labels == LABEL_ROBOT
        for a, b, k in held:
            if k is not None:
                moving[a:b] |= labels[a:b] == objects.labels[k]
        return MotionMasks(moving, labels)
    points0 = xyz[0].astype(np.float64)
    static0 = objects.labels0 != LABEL_ROBOT
    d, idx = nearest_within(points0[static0], xyz.reshape(-1, 3), cfg.static_tol)
    d, idx = d.reshape(T, N), idx.reshape(T, N)
    moving = ~np.isfinite(d)
    static_labels = objects.labels0[static0]
    labels = np.where(moving, LABEL_ROBOT, static_labels[np.minimum(idx, len(static_labels) - 1)])
    for a, b, k in held:
        if k is None:
            continue
        obj0 = points0[objects.labels0 == objects.labels[k]]
        carry = ee_poses[a:b] @ frames.invert(ee_poses[a])  # frame a -> frame t, world
        back = frames.transform_points(frames.invert(carry), xyz[a:b])
        dd, _ = nearest_within(obj0, back.reshape(-1, 3), cfg.static_tol)
        on_obj = np.isfinite(dd).reshape(b - a, N) & moving[a:b]
        labels[a:b][on_obj] = objects.labels[k]
    return MotionMasks(moving, labels.astype(np.uint8))
