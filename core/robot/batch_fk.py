"""Forward kinematics of many configurations in one compiled call (numba), for a pinocchio model.

Pinocchio evaluates one configuration per call, so a trajectory of K frames costs K Python round
trips plus a 4x4 conversion per joint and frame. Here all K configurations are one call:
``origin_T_joint = origin_T_parent @ placement @ motion(q)`` joint by joint. Revolute and prismatic
joints (axis-aligned or not) are supported, which covers the serial arms planned for; a model with
any other joint type gets no batched kinematics (``BatchFK.of`` returns None) and the callers use
pinocchio frame by frame. The IK (:mod:`.chain_ik`) is built on the same kernel.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pinocchio as pin

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_kind(joint) -> tuple[str, np.ndarray] | None:
    """``("R" | "P", unit axis (3,))`` of a one-dof revolute or prismatic joint, else None."""
    name = joint.shortname()
    for kind, prefix in (("R", "JointModelR"), ("P", "JointModelP")):
        if name in (prefix + a for a in _AXES):
            return kind, np.asarray(_AXES[name[-1]])
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(joint.extract().axis, dtype=np.float64)
        return name[10], axis / np.linalg.norm(axis)
    return None


@numba.njit(cache=True, nogil=True, error_model="numpy")
def mul4(A, B, out):
    """``out = A @ B`` for (4, 4) matrices."""
    for i in range(4):
        for k in range(4):
            s = 0.0
            for m in range(4):
                s += A[i, m] * B[m, k]
            out[i, k] = s


@numba.njit(cache=True, nogil=True, error_model="numpy")
def joint_poses_into(q, parents, placements, revolute, axes, idx_q, H):
    """``H (J, 4, 4)``: origin_T_joint of joints 0..J-1 (the model's 1..J; ``parents[j] == -1``: the
    origin) for configuration ``q (nq,)``."""
    M = np.zeros((4, 4))
    local = np.zeros((4, 4))
    for j in range(len(parents)):
        v = q[idx_q[j]]
        x, y, z = axes[j, 0], axes[j, 1], axes[j, 2]
        M[:, :] = 0.0
        M[3, 3] = 1.0
        if revolute[j]:
            s, c1 = math.sin(v), 1.0 - math.cos(v)
            # Rodrigues: I + s [a]x + (1 - c) [a]x^2, with [a]x^2 = a a^T - I for a unit axis
            M[0, 0] = 1.0 + c1 * (x * x - 1.0)
            M[1, 1] = 1.0 + c1 * (y * y - 1.0)
            M[2, 2] = 1.0 + c1 * (z * z - 1.0)
            M[0, 1], M[1, 0] = -s * z + c1 * x * y, s * z + c1 * x * y
            M[0, 2], M[2, 0] = s * y + c1 * x * z, -s * y + c1 * x * z
            M[1, 2], M[2, 1] = -s * x + c1 * y * z, s * x + c1 * y * z
        else:
            M[0, 0] = M[1, 1] = M[2, 2] = 1.0
            M[0, 3], M[1, 3], M[2, 3] = v * x, v * y, v * z
        mul4(placements[j], M, local)
        if parents[j] < 0:
            H[j, :, :] = local
        else:
            mul4(H[parents[j]], local, H[j])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _batch(qs, parents, placements, revolute, axes, idx_q):
    H = np.empty((qs.shape[0], len(parents) + 1, 4, 4))
    for k in range(qs.shape[0]):
        H[k, 0] = np.eye(4)
        joint_poses_into(qs[k], parents, placements, revolute, axes, idx_q, H[k, 1:])
    return H


class BatchFK:
    """Joint placements of a pinocchio model, evaluated for ``(K, nq)`` configurations at once."""

    def __init__(self, model: pin.Model, kinds: list[tuple[str, np.ndarray]]) -> None:
        self.nq = model.nq
        #: joints 1.. indexed from 0, as the kernels take them (-1: the model origin)
        self.parent_idx = np.asarray([int(p) for p in model.parents][1:], dtype=np.int64) - 1
        self.idx_q = np.array([int(model.joints[j].idx_q) for j in range(1, model.njoints)], dtype=np.int64)
        self.placements = np.ascontiguousarray(
            np.stack([model.jointPlacements[j].homogeneous for j in range(1, model.njoints)])
        )
        self.revolute = np.array([k == "R" for k, _ in kinds], dtype=np.bool_)
        self.axes = np.ascontiguousarray(np.stack([a for _, a in kinds]), dtype=np.float64)  # (J, 3)

    @classmethod
    def of(cls, model: pin.Model) -> BatchFK | None:
        """The batched kinematics of ``model``, or None when a joint is of an unsupported type."""
        kinds = [_joint_kind(model.joints[j]) for j in range(1, model.njoints)]
        if any(k is None for k in kinds):
            return None
        return cls(model, kinds)  # type: ignore[arg-type]  # None excluded above

    def joint_poses(self, qs: np.ndarray) -> np.ndarray:
        """``(K, njoints, 4, 4)`` float64 ``origin_T_joint`` for ``qs`` ``(K, nq)`` (joint 0: identity)."""
        qs = np.ascontiguousarray(qs, dtype=np.float64).reshape(-1, self.nq)
        return _batch(qs, self.parent_idx, self.placements, self.revolute, self.axes, self.idx_q)
