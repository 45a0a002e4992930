"""Levenberg-Marquardt IK of a serial chain, compiled (numba): the solver of :class:`RobotModel`.

The solver is the one the model describes (:meth:`RobotModel._solve`): the error is the SE(3) log of
``current^-1 @ target`` in the end-effector frame (linear part first, as pinocchio's ``log6``), the
step ``J^T (J J^T + lam I)^-1 err`` with ``lam = 1e-5 + 1e-3 |err|^2``, an optional null-space pull
towards a reference configuration, steps capped at 0.4 rad and joint limits clipped. Run in Python
through pinocchio, each iteration is a dozen interpreter round trips, and a skill's IK at every
dock is thousands of them; here a whole trajectory is one call.

Joints are revolute or prismatic about a unit axis (:class:`~.batch_fk.BatchFK`'s kinds), indexed
0..J-1 in pinocchio's order (a parent before its children); ``parents[j] == -1`` is the model
origin. Poses are ``(4, 4)`` float64 in the model frame.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .batch_fk import joint_poses_into as _joint_poses
from .batch_fk import mul4 as _mul


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _log3(R):
    """Rotation vector ``(3,)`` of rotation matrix ``R``."""
    vx, vy, vz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    c = min(max(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0), -1.0), 1.0)
    theta = math.atan2(s, c)
    out = np.empty(3)
    if theta < 1e-4:
        f = 0.5 * (1.0 + theta * theta / 6.0)  # theta / (2 sin theta)
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
        return out
    if theta < math.pi - 1e-3:
        f = theta / (2.0 * s)
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
        return out
    # near pi the antisymmetric part vanishes: the axis from R = c I + (1 - c) a a^T + s [a]x
    a = np.empty(3)
    k = 0
    for i in range(3):
        a[i] = math.sqrt(max((R[i, i] - c) / (1.0 - c), 0.0))
        if a[i] > a[k]:
            k = i
    for i in range(3):
        if i != k:
            a[i] = (R[k, i] + R[i, k]) / (2.0 * (1.0 - c) * a[k])
    if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
        a = -a
    return theta * a


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _log6(R, p):
    """SE(3) log ``(6,)`` (linear, angular) of rotation ``R (3, 3)`` and translation ``p (3,)``."""
    w = _log3(R)
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(t2)
    if theta < 1e-4:
        alpha, beta = 1.0 - t2 / 12.0, 1.0 / 12.0 + t2 / 720.0
    else:
        st, ct = math.sin(theta), math.cos(theta)
        alpha = theta * st / (2.0 * (1.0 - ct))
        beta = 1.0 / t2 - st / (2.0 * theta * (1.0 - ct))
    wp = w[0] * p[0] + w[1] * p[1] + w[2] * p[2]
    out = np.empty(6)
    out[0] = alpha * p[0] - 0.5 * (w[1] * p[2] - w[2] * p[1]) + beta * wp * w[0]
    out[1] = alpha * p[1] - 0.5 * (w[2] * p[0] - w[0] * p[2]) + beta * wp * w[1]
    out[2] = alpha * p[2] - 0.5 * (w[0] * p[1] - w[1] * p[0]) + beta * wp * w[2]
    out[3:] = w
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cho_solve6(A, b):
    """``x`` with ``A x = b`` for a symmetric positive definite ``A (6, 6)`` (Cholesky, as ``dposv``)."""
    L = np.zeros((6, 6))
    for i in range(6):
        for k in range(i + 1):
            s = A[i, k]
            for m in range(k):
                s -= L[i, m] * L[k, m]
            L[i, k] = math.sqrt(s) if i == k else s / L[k, k]
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for m in range(i):
            s -= L[i, m] * y[m]
        y[i] = s / L[i, i]
    x = np.empty(6)
    for i in range(5, -1, -1):
        s = y[i]
        for m in range(i + 1, 6):
            s -= L[m, i] * x[m]
        x[i] = s / L[i, i]
    return x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _jacobian(H, cur, axes, revolute, idx_q, on_chain, Jac):
    """Frame Jacobian ``Jac (6, nq)`` at the end effector ``cur (4, 4)``, in its own frame (pinocchio's
    LOCAL; linear rows first): world columns ``(a x (p_ee - p_j), a)`` rotated by ``R_ee^T``."""
    Jac[:, :] = 0.0
    for j in range(len(on_chain)):
        if not on_chain[j]:
            continue
        a = np.empty(3)
        for r in range(3):
            a[r] = H[j, r, 0] * axes[j, 0] + H[j, r, 1] * axes[j, 1] + H[j, r, 2] * axes[j, 2]
        if revolute[j]:
            d0, d1, d2 = cur[0, 3] - H[j, 0, 3], cur[1, 3] - H[j, 1, 3], cur[2, 3] - H[j, 2, 3]
            lin = (a[1] * d2 - a[2] * d1, a[2] * d0 - a[0] * d2, a[0] * d1 - a[1] * d0)
            ang = (a[0], a[1], a[2])
        else:
            lin, ang = (a[0], a[1], a[2]), (0.0, 0.0, 0.0)
        col = idx_q[j]
        for r in range(3):
            Jac[r, col] = cur[0, r] * lin[0] + cur[1, r] * lin[1] + cur[2, r] * lin[2]
            Jac[3 + r, col] = cur[0, r] * ang[0] + cur[1, r] * ang[1] + cur[2, r] * ang[2]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _lm_step(Jac, err, lam, q, pull, neutral):
    """``J^T (J J^T + lam I)^-1 err``, plus the null-space pull ``pull (neutral - q)`` when pull > 0."""
    nq = len(q)
    A = Jac @ Jac.T
    for i in range(6):
        A[i, i] += lam
    dq = Jac.T @ _cho_solve6(A, err)
    if pull > 0.0:
        z = pull * (neutral - q)
        dq += z - Jac.T @ _cho_solve6(A, Jac @ z)
    step = 0.0
    for i in range(nq):
        step = max(step, abs(dq[i]))
    if step > 0.4:
        dq *= 0.4 / step
    return dq


@numba.njit(cache=True, nogil=True, error_model="numpy")
def solve(chain, target, q, iters, ptol, rtol, pull, neutral):
    """Levenberg-Marquardt from ``q (nq,)`` towards ``target (4, 4)`` (model frame, the ee frame);
    returns ``(q, pos_err m, rot_err rad, ok)``. ``chain``: see :func:`pack`."""
    parents, placements, revolute, axes, idx_q, on_chain, ee_joint, ee_local, lo, hi = chain
    H = np.empty((len(parents), 4, 4))
    cur = np.empty((4, 4))
    Rrel = np.empty((3, 3))
    prel = np.empty(3)
    Jac = np.zeros((6, len(q)))
    q = q.copy()
    pe = re = math.inf
    for _ in range(iters + 1):
        _joint_poses(q, parents, placements, revolute, axes, idx_q, H)
        _mul(H[ee_joint], ee_local, cur)
        for r in range(3):  # current^-1 @ target
            prel[r] = 0.0
            for m in range(3):
                prel[r] += cur[m, r] * (target[m, 3] - cur[m, 3])
                Rrel[r, m] = cur[0, r] * target[0, m] + cur[1, r] * target[1, m] + cur[2, r] * target[2, m]
        pe = math.sqrt(prel[0] * prel[0] + prel[1] * prel[1] + prel[2] * prel[2])
        err = _log6(Rrel, prel)
        re = math.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5])
        if pe <= ptol and re <= rtol:
            return q, pe, re, True
        _jacobian(H, cur, axes, revolute, idx_q, on_chain, Jac)
        dq = _lm_step(Jac, err, 1e-5 + 1e-3 * (pe * pe + re * re), q, pull, neutral)
        q = np.minimum(np.maximum(q + dq, lo), hi)
    return q, pe, re, False


@numba.njit(cache=True, nogil=True, error_model="numpy")
def track_trajectory(chain, targets, q_first, ok_first, iters, ptol, rtol, neutral):
    """Frames 1.. of a trajectory ``targets (F, 4, 4)`` from frame 0's solution ``q_first (nq,)``:
    each frame starts from the previous one's (extrapolated to first order when the two before it
    were solved) and falls back to 100 iterations with a light pull from the previous solution.
    Returns ``q (F, nq)`` and ``ok (F,)`` with frame 0 as given."""
    lo, hi = chain[8], chain[9]
    F = targets.shape[0]
    qs = np.empty((F, len(q_first)))
    ok = np.zeros(F, dtype=np.bool_)
    qs[0] = q_first
    ok[0] = ok_first
    for t in range(1, F):
        guess = qs[t - 1].copy()
        if t >= 2 and ok[t - 1] and ok[t - 2]:
            guess = np.minimum(np.maximum(2.0 * qs[t - 1] - qs[t - 2], lo), hi)
        q, _, _, good = solve(chain, targets[t], guess, iters, ptol, rtol, 0.0, neutral)
        if not good:
            q, _, _, good = solve(chain, targets[t], qs[t - 1], 100, ptol, rtol, 0.02, neutral)
        qs[t] = q
        ok[t] = good
    return qs, ok


@numba.njit(cache=True, nogil=True, error_model="numpy")
def follow(chain, targets, q0, iters, ptol, rtol, neutral):
    """Each frame of ``targets (F, 4, 4)`` from the last solved frame's solution (``q0 (nq,)``
    before any), with no pull and no restarts. Returns ``q (F, nq)`` (each frame's last iterate,
    solved or not) and ``ok (F,)``."""
    F = targets.shape[0]
    qs = np.empty((F, len(q0)))
    ok = np.zeros(F, dtype=np.bool_)
    q = q0.copy()
    for t in range(F):
        qt, _, _, good = solve(chain, targets[t], q, iters, ptol, rtol, 0.0, neutral)
        qs[t] = qt
        ok[t] = good
        if good:
            q = qt
    return qs, ok


def pack(batch, ee_joint: int, ee_local: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple:
    """The chain as the kernels take it, from a :class:`~.batch_fk.BatchFK` (joints 1.. of the model)
    and the end-effector frame's parent joint (model index) and placement in it ``(4, 4)``."""
    if ee_joint < 1:
        raise ValueError("the end-effector frame must move with a joint")
    parents = batch.parent_idx
    on_chain = np.zeros(len(parents), dtype=np.bool_)
    j = ee_joint - 1
    while j >= 0:
        on_chain[j] = True
        j = parents[j]
    return (
        parents,
        batch.placements,
        batch.revolute,
        batch.axes,
        batch.idx_q,
        on_chain,
        np.int64(ee_joint - 1),
        np.ascontiguousarray(ee_local, dtype=np.float64),
        np.ascontiguousarray(lower, dtype=np.float64),
        np.ascontiguousarray(upper, dtype=np.float64),
    )
