"""Conversions the importer applies: delta actions to absolute targets, base frame to world.

All arrays here are one episode. Rotation codes and transform conventions are those
of :mod:`dockanywhere.core.frames` (column vectors, quaternions wxyz, scipy Euler letters).

Delta semantics (``delta_from``; ``(+)`` is the composition chosen by ``rot_delta``):

* ``previous_state``: ``target_t = state_{t-1} (+) delta_t`` for t >= 1 and
  ``target_0 = state_0`` (``state_{-1}`` is defined as ``state_0 (-) delta_0``).
* ``state``: ``target_t = state_t (+) delta_t``.
* ``previous_target``: cumulative, ``target_t = target_{t-1} (+) delta_t`` with
  ``target_{-1} = state_0``.

``rot_delta`` says how the rotation composes (the position delta is always added,
in the frame the positions are stored in):

* ``additive``: position and the rotation code's components are added
  (``code = code_ref + code_delta``).
* ``world``: ``R = dR @ R_ref`` (dR decoded from the delta columns with the same code).
* ``local``: ``R = R_ref @ dR``.

Columns outside the action's pos/rot ranges (gripper, extras) are copied unchanged.
"""

from __future__ import annotations

import numpy as np
from dockanywhere.core.frames import (
    matrix_to_rotation,
    rotation_to_matrix,
    se2_matrix,
    transform_points,
)

from .contract import ColumnLayout, DatasetAttrs, DatasetError

DELTA_FROM = ("previous_state", "state", "previous_target")
ROT_DELTA = ("additive", "world", "local")


def _compose(
    ref_pos: np.ndarray, ref_rot: np.ndarray, d_pos: np.ndarray, d_rot: np.ndarray, code: str, rot_delta: str
) -> tuple[np.ndarray, np.ndarray]:
    """Compose ``(F, 3)`` positions and ``(F, k)`` codes with deltas; returns float64 (pos, code)."""
    pos = ref_pos + d_pos
    if rot_delta == "additive":
        return pos, ref_rot + d_rot
    R_ref = rotation_to_matrix(ref_rot, code)
    dR = rotation_to_matrix(d_rot, code)
    R = dR @ R_ref if rot_delta == "world" else R_ref @ dR
    return pos, matrix_to_rotation(R, code, reference=ref_rot)


def delta_to_absolute(
    state: np.ndarray,
    action: np.ndarray,
    attrs: DatasetAttrs,
    delta_from: str = "previous_state",
    rot_delta: str = "additive",
) -> np.ndarray:
    """Absolute target rows from delta action rows (one episode, stored frame).

    state: ``(T, Ds)``; action: ``(T, Da)`` with pos/rot columns holding deltas (metres, and
    the rotation code ``attrs.rotation``). Returns ``(T, Da) float64`` rows whose pos/rot
    columns are absolute target poses in the frame the states are stored in.
    """
    if delta_from not in DELTA_FROM:
        raise DatasetError(f"delta_from: unknown {delta_from!r} (known: {', '.join(DELTA_FROM)})")
    if rot_delta not in ROT_DELTA:
        raise DatasetError(f"rot_delta: unknown {rot_delta!r} (known: {', '.join(ROT_DELTA)})")
    S = np.asarray(state, dtype=np.float64)
    A = np.array(action, dtype=np.float64, copy=True)
    code, sl, al = attrs.rotation, attrs.state, attrs.action
    sp, sr = S[:, sl.pos[0] : sl.pos[1]], S[:, sl.rot[0] : sl.rot[1]]
    dp, dr = A[:, al.pos[0] : al.pos[1]], A[:, al.rot[0] : al.rot[1]]
    T = S.shape[0]
    if T == 0:
        return A
    if delta_from == "state":
        pos, rot = _compose(sp, sr, dp, dr, code, rot_delta)
    elif delta_from == "previous_state":
        pos, rot = np.empty_like(dp), np.empty_like(dr)
        pos[0], rot[0] = sp[0], sr[0]
        pos[1:], rot[1:] = _compose(sp[:-1], sr[:-1], dp[1:], dr[1:], code, rot_delta)
    elif rot_delta == "additive":  # previous_target, closed form
        pos = sp[0] + np.cumsum(dp, axis=0)
        rot = sr[0] + np.cumsum(dr, axis=0)
    else:  # previous_target, sequential composition
        pos, rot = np.empty_like(dp), np.empty_like(dr)
        p, r = sp[:1], sr[:1]
        for t in range(T):
            p, r = _compose(p, r, dp[t : t + 1], dr[t : t + 1], code, rot_delta)
            pos[t], rot[t] = p[0], r[0]
    A[:, al.pos[0] : al.pos[1]] = pos
    A[:, al.rot[0] : al.rot[1]] = rot
    return A


def lift_rows(rows: np.ndarray, layout: ColumnLayout, rotation: str, world_T_base: np.ndarray) -> np.ndarray:
    """Rows ``(T, D)`` with base-frame poses -> ``(T, D) float64`` with world-frame poses.

    world_T_base: ``(4, 4)``; pose_world = world_T_base @ pose_base; the rotation is encoded
    with the old codes as reference. Non-pose columns unchanged.
    """
    poses = layout.poses(rows, rotation)
    return layout.with_poses64(rows, np.asarray(world_T_base) @ poses, rotation)


def lift_points(point_cloud: np.ndarray, world_T_base: np.ndarray) -> np.ndarray:
    """Point cloud ``(T, N, C)`` (xyz metres in the base frame [+ rgb]) -> same shape float32 in the world."""
    out = np.array(point_cloud, dtype=np.float32, copy=True)
    out[..., :3] = transform_points(world_T_base, out[..., :3])
    return out


def base_to_world(base_pose: np.ndarray) -> np.ndarray | None:
    """``se2_matrix(base_pose)`` as ``(4, 4) float64``, or None when it is the identity."""
    bp = np.asarray(base_pose, dtype=np.float64)
    if not np.any(bp):
        return None
    return se2_matrix(bp)
