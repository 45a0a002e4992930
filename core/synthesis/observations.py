"""Observation synthesis: edit the source point clouds and states for a new dock.

Per output frame i standing for source frame t (``GeneratedActions.source_frame``):
``dT_i = a'_i @ inv(a_t)`` (world, left-multiplied, see ``frames``). Robot
points and held-object points move by ``dT_i``; scene and free objects stay;
colours and the point count are kept; the end-effector state becomes
``dT_i @ o_t``; gripper columns are copied. Frames inside skill segments are
copied verbatim (their ``dT`` is the identity by construction).

Link-wise mode, when the source records joint positions: each robot point
moves with the arm link it belongs to, by ``L'_l(i) @ inv(L_l(t))`` where
``L_l`` are that link's world poses along the source and replanned joint
paths; held objects still follow the end effector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import frames
from ..parsing.objects import LABEL_ROBOT
from ..parsing.parse import ParsedEpisode
from .actions import GeneratedActions


@dataclass
class SyntheticEpisode:
    """Arrays ready for the writer: point_cloud ``(T', N, C) float32`` world;
    state ``(T', Ds) float32``; action ``(T', Da) float32`` absolute world;
    point_label ``(T', N) uint8``; joint_pos ``(T', dof) float32`` or None."""

    point_cloud: np.ndarray
    state: np.ndarray
    action: np.ndarray
    point_label: np.ndarray
    joint_pos: np.ndarray | None


def _robot_link_of_points(robot, joints_src: np.ndarray, source_dock, xyz: np.ndarray) -> np.ndarray:
    """Index of the nearest arm link (by its collision spheres) for every point.

    joints_src ``(F, dof)`` source joints; xyz ``(F, N, 3)`` world. Returns ``(F, N) int``
    indices into ``robot.link_names``.
    """
    from ..robot.collision import CollisionChecker

    checker = CollisionChecker(robot, source_dock)
    centres = checker.sphere_centers(joints_src)  # (F, S, 3)
    radius = checker.spheres.radius
    d = np.linalg.norm(xyz[:, :, None, :] - centres[:, None, :, :], axis=3) - radius[None, None, :]
    return checker.spheres.link[np.argmin(d, axis=2)]


def _linkwise_transforms(robot, joint_src, joint_new, source_dock, dock, link_idx) -> np.ndarray:
    """Per-point transforms ``(F, N, 4, 4)`` moving each point with its link."""
    L_src = robot.link_poses(joint_src, source_dock)  # (F, L, 4, 4)
    L_new = robot.link_poses(joint_new, dock)
    per_link = L_new @ frames.invert(L_src)
    F = len(link_idx)
    return per_link[np.arange(F)[:, None], link_idx]


def synthesize(episode, parsed: ParsedEpisode, gen: GeneratedActions, attrs, *, robot=None,
               source_dock=None, dock=None) -> SyntheticEpisode:
    """Build the new episode's observations and actions.

    episode: the source ``dataset.Episode``; gen: the generated actions.
    ``robot``, ``source_dock`` and ``dock`` are needed for link-wise editing only.
    """
    src = gen.source_frame
    skill = np.zeros(len(src), dtype=bool)
    for seg in gen.segments:
        if seg["kind"] == "skill":
            skill[seg["output"][0]:seg["output"][1]] = True
    dT = gen.poses @ frames.invert(parsed.action_poses[src])  # (T', 4, 4)
    src_pc = episode.point_cloud[src]  # fancy indexing already copies
    src_action = episode.action[src]
    pc = src_pc.copy()
    moving = parsed.masks.moving[src] & ~skill[:, None]
    labels = parsed.masks.labels[src]
    xyz = pc[..., :3].astype(np.float64)
    moved = frames.transform_points(dT, xyz)
    if episode.joint_pos is not None and robot is not None:
        arm = moving & (labels == LABEL_ROBOT)
        rows = np.nonzero(arm.any(axis=1))[0]
        if len(rows):
            link_idx = _robot_link_of_points(robot, episode.joint_pos[src[rows]], source_dock, xyz[rows])
            Tl = _linkwise_transforms(robot, episode.joint_pos[src[rows]], gen.joints[rows], source_dock, dock,
                                      link_idx)
            linked = np.einsum("fnij,fnj->fni", Tl[..., :3, :3], xyz[rows]) + Tl[..., :3, 3]
            moved[rows] = np.where(arm[rows, :, None], linked, moved[rows])
    pc[..., :3] = np.where(moving[..., None], moved, xyz).astype(np.float32)
    state_src = episode.state[src]
    new_ee = dT @ parsed.ee_poses[src]
    state = attrs.state.with_poses(state_src, new_ee, attrs.rotation)
    action = attrs.action.with_poses(src_action, gen.poses, attrs.rotation)
    # Skill frames are the source's, bit for bit.
    state[skill] = state_src[skill]
    action[skill] = src_action[skill]
    pc[skill] = src_pc[skill]
    joint_pos = gen.joints.astype(np.float32) if episode.joint_pos is not None else None
    return SyntheticEpisode(pc, state.astype(np.float32), action.astype(np.float32), labels, joint_pos)
