"""World-frame end-effector targets <-> ManiSkill ``pd_ee_pose`` actions, and contract rows.

``pd_ee_pose`` (Panda, ``use_delta=False``, ``normalize_action=False`` for the arm) takes
one ``(7,)`` row per step: the target pose of ``panda_hand_tcp`` in the robot **root
(base) frame** as xyz (m) then *intrinsic* XYZ Euler angles (rad; scipy ``"XYZ"`` =
pytorch3d ``euler_angles_to_matrix(.., "XYZ")`` = ``Rx @ Ry @ Rz``), then the gripper,
normalised: ``+1`` open (fingers 0.04 m), ``-1`` closed (-0.01 m, to squeeze thin objects).

The exact conversion of a world target is ``base_T_target = inv(world_T_base) @ world_T_target``
(``robot.pose.inv() * T_world``), with ``world_T_base`` the root link's *actual* pose. It
differs from ManiSkill's own trajectory converter, which only subtracts the base position and
is wrong for a rotated base.

Dataset actions (contract v1, :class:`~dockanywhere.core.dataset.DatasetAttrs`) are absolute
world targets with the contract's gripper values (default open -1, closed +1); the gripper is
mapped linearly so that a policy's continuous output keeps its meaning.
"""

from __future__ import annotations

import warnings

import numpy as np
from dockanywhere.core import frames

SIM_OPEN, SIM_CLOSED = 1.0, -1.0


def world_to_base(world_T_target: np.ndarray, world_T_base: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` world targets -> ``(..., 4, 4) float64`` targets in the base frame."""
    return frames.invert(world_T_base) @ np.asarray(world_T_target, dtype=np.float64)


def base_to_world(base_T_target: np.ndarray, world_T_base: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` base-frame targets -> ``(..., 4, 4) float64`` world targets."""
    return np.asarray(world_T_base, dtype=np.float64) @ np.asarray(base_T_target, dtype=np.float64)


def gripper_to_sim(values: np.ndarray, gripper_open: float = -1.0, gripper_closed: float = 1.0) -> np.ndarray:
    """Contract gripper values ``(...,)`` -> ManiSkill's ``(...,) float64`` (+1 open, -1 closed), clipped."""
    v = (np.asarray(values, dtype=np.float64) - gripper_open) / (gripper_closed - gripper_open)
    return np.clip(SIM_OPEN + v * (SIM_CLOSED - SIM_OPEN), -1.0, 1.0)


def gripper_from_sim(values: np.ndarray, gripper_open: float = -1.0, gripper_closed: float = 1.0) -> np.ndarray:
    """ManiSkill gripper values ``(...,)`` (+1 open, -1 closed) -> contract values ``(...,) float64``."""
    v = (np.asarray(values, dtype=np.float64) - SIM_OPEN) / (SIM_CLOSED - SIM_OPEN)
    return gripper_open + v * (gripper_closed - gripper_open)


def pd_ee_pose_action(
    world_T_target: np.ndarray,
    gripper: np.ndarray,
    world_T_base: np.ndarray,
    gripper_open: float = -1.0,
    gripper_closed: float = 1.0,
) -> np.ndarray:
    """ManiSkill ``pd_ee_pose`` rows for world targets.

    world_T_target: ``(..., 4, 4)`` TCP targets, world, m; gripper: ``(...,)`` contract values;
    world_T_base: ``(4, 4)`` root link pose. Returns ``(..., 7) float32``: base-frame xyz,
    intrinsic XYZ Euler (rad), gripper (+1 open, -1 closed).
    """
    B = world_to_base(world_T_target, world_T_base)
    with warnings.catch_warnings():
        # at pitch +-90 deg scipy warns of gimbal lock; the angles it returns still give the same matrix
        warnings.simplefilter("ignore", UserWarning)
        euler = frames.matrix_to_rotation(B[..., :3, :3], "euler_XYZ")
    g = gripper_to_sim(gripper, gripper_open, gripper_closed)
    return np.concatenate([B[..., :3, 3], euler, np.asarray(g)[..., None]], axis=-1).astype(np.float32)


def pd_ee_pose_target(action: np.ndarray, world_T_base: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pd_ee_pose_action` for the pose: ``(..., 7)`` rows -> ``(..., 4, 4)`` world targets."""
    a = np.asarray(action, dtype=np.float64)
    B = frames.pose_matrix(a[..., :3], frames.rotation_to_matrix(a[..., 3:6], "euler_XYZ"))
    return base_to_world(B, world_T_base)


def action_rows(world_T_target: np.ndarray, gripper: np.ndarray, attrs) -> np.ndarray:
    """Contract action rows ``(T, Da) float32`` from world targets ``(T, 4, 4)`` and gripper ``(T,)``.

    attrs: the dataset's DatasetAttrs (absolute actions); Da = ``attrs.action.width``.
    """
    return attrs.action.rows(world_T_target, gripper, attrs.rotation)


def sim_action(rows: np.ndarray, attrs, world_T_base: np.ndarray) -> np.ndarray:
    """Contract action rows ``(..., Da)`` (world) -> ``pd_ee_pose`` rows ``(..., 7) float32`` (base frame)."""
    r = np.asarray(rows, dtype=np.float64)
    poses, grip = attrs.action.poses(r, attrs.rotation), attrs.action.gripper_values(r)
    return pd_ee_pose_action(poses, grip, world_T_base, attrs.gripper_open, attrs.gripper_closed)
