"""Frame and rotation conventions, defined once for the whole project.

Conventions (every other module uses these functions instead of its own):

* One fixed **world** frame, z up. Lengths in metres, angles in radians.
* Homogeneous transforms are ``(..., 4, 4) float64`` matrices acting on
  **column** vectors: ``p_world = T_world_from_local @ p_local``. A name such
  as ``world_T_ee`` reads "pose of ee expressed in world".
* Quaternions are **scalar first**, ``wxyz``. A pose vector ``pose7`` is
  ``(..., 7)``: ``xyz`` then ``quat wxyz``.
* Euler angles follow scipy's sequence letters: lower case ``xyz`` is
  *extrinsic* (rotations about the fixed world axes x, then y, then z), upper
  case ``XYZ`` is *intrinsic*. ``rot6d`` is the first two **columns** of the
  rotation matrix, ``[r00, r10, r20, r01, r11, r21]`` (Zhou et al. 2019).
* A docking point (dock) is an SE(2) base pose ``(x, y, yaw)`` in the world,
  lifted to SE(3) as a rotation about world z plus a translation in the
  ground plane.
* Moving a base from dock ``p`` to dock ``p'`` is the rigid displacement
  ``D = SE2(p') @ inv(SE2(p))`` of the world.
* An object **placement** moves an object on the table by ``(dx, dy, dyaw)``
  about its own centre ``c``: ``M = Trans(c + (dx, dy, 0)) @ Rz(dyaw) @
  Trans(-c)`` (world, left-multiplied: ``world_T_object' = M @ world_T_object``).
* The per-frame observation edit is left-multiplied in the world frame:
  ``dT_t = a'_t @ inv(a_t)``; a point ``x`` that moves with the end effector
  becomes ``dT_t @ x`` and an end-effector state ``o_t`` becomes
  ``dT_t @ o_t``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: rotation code -> number of columns it takes in a state or action row
ROTATION_DIMS: dict[str, int] = {
    "quat_wxyz": 4,
    "quat_xyzw": 4,
    "rotvec": 3,
    "euler_xyz": 3,
    "euler_XYZ": 3,
    "rot6d": 6,
}


def check_rotation_code(code: str) -> str:
    """Return ``code`` if it is a known rotation code, else raise ValueError."""
    if code not in ROTATION_DIMS:
        raise ValueError(f"unknown rotation code {code!r} (known: {', '.join(ROTATION_DIMS)})")
    return code


def rotation_to_matrix(values: np.ndarray, code: str) -> np.ndarray:
    """Decode rotations.

    values: ``(..., k)`` float, k = ``ROTATION_DIMS[code]``, in the encoding ``code``.
    Returns ``(..., 3, 3) float64`` rotation matrices.
    """
    check_rotation_code(code)
    v = np.asarray(values, dtype=np.float64)
    lead = v.shape[:-1]
    flat = v.reshape(-1, v.shape[-1])
    if code == "quat_wxyz":
        R = Rotation.from_quat(flat, scalar_first=True).as_matrix()
    elif code == "quat_xyzw":
        R = Rotation.from_quat(flat).as_matrix()
    elif code == "rotvec":
        R = Rotation.from_rotvec(flat).as_matrix()
    elif code in ("euler_xyz", "euler_XYZ"):
        R = Rotation.from_euler(code[-3:], flat).as_matrix()
    else:  # rot6d: Gram-Schmidt on the two stored columns
        a, b = flat[:, 0:3], flat[:, 3:6]
        c0 = a / np.linalg.norm(a, axis=1, keepdims=True)
        b = b - np.sum(c0 * b, axis=1, keepdims=True) * c0
        c1 = b / np.linalg.norm(b, axis=1, keepdims=True)
        R = np.stack([c0, c1, np.cross(c0, c1)], axis=2)
    return R.reshape(*lead, 3, 3)


def matrix_to_rotation(R: np.ndarray, code: str, reference: np.ndarray | None = None) -> np.ndarray:
    """Encode rotation matrices ``(..., 3, 3)`` as ``(..., k) float64`` in ``code``.

    reference: optional ``(..., k)`` values in the same code; quaternion signs are
    chosen to agree with it and Euler/rotvec branches are unwrapped towards it, so
    that a round trip of recorded values gives back the recorded numbers.
    """
    check_rotation_code(code)
    M = np.asarray(R, dtype=np.float64)
    lead = M.shape[:-2]
    flat = M.reshape(-1, 3, 3)
    rot = Rotation.from_matrix(flat)
    if code == "quat_wxyz":
        out = rot.as_quat(scalar_first=True)
    elif code == "quat_xyzw":
        out = rot.as_quat()
    elif code == "rotvec":
        out = rot.as_rotvec()
    elif code in ("euler_xyz", "euler_XYZ"):
        out = rot.as_euler(code[-3:])
    else:
        out = np.concatenate([flat[:, :, 0], flat[:, :, 1]], axis=1)
    if reference is not None:
        ref = np.asarray(reference, dtype=np.float64).reshape(out.shape)
        if code.startswith("quat"):
            flip = np.sum(out * ref, axis=1) < 0
            out[flip] *= -1
        elif code.startswith("euler"):
            out = ref + (out - ref + np.pi) % (2 * np.pi) - np.pi
    return out.reshape(*lead, out.shape[-1])


def encode_rotations(R: np.ndarray, code: str) -> np.ndarray:
    """A sequence of rotations ``(T, 3, 3)`` -> ``(T, k) float64`` in ``code``, continuous along time.

    Quaternion signs follow the previous frame and Euler angles are unwrapped, so a
    policy never sees a jump where the rotation itself is smooth.
    """
    out = matrix_to_rotation(np.asarray(R, dtype=np.float64), code)
    if code.startswith("quat") and len(out) > 1:
        flips = np.sign(np.sum(out[1:] * out[:-1], axis=1))
        flips[flips == 0] = 1.0
        out[1:] *= np.cumprod(flips)[:, None]
    elif code.startswith("euler"):
        out = np.unwrap(out, axis=0)
    return out


def pose_matrix(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Build ``(..., 4, 4)`` transforms from ``(..., 3)`` positions and ``(..., 3, 3)`` rotations."""
    p = np.asarray(position, dtype=np.float64)
    T = np.zeros(p.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotation
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def pose7_to_matrix(pose7: np.ndarray) -> np.ndarray:
    """``(..., 7)`` xyz + quat wxyz -> ``(..., 4, 4)``."""
    p = np.asarray(pose7, dtype=np.float64)
    return pose_matrix(p[..., :3], rotation_to_matrix(p[..., 3:7], "quat_wxyz"))


def matrix_to_pose7(T: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` -> ``(..., 7)`` xyz + quat wxyz (w >= 0)."""
    T = np.asarray(T, dtype=np.float64)
    q = matrix_to_rotation(T[..., :3, :3], "quat_wxyz")
    q = np.where(q[..., :1] < 0, -q, q)
    return np.concatenate([T[..., :3, 3], q], axis=-1)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (cheaper and exacter than ``np.linalg.inv``)."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def se2_matrix(dock: np.ndarray) -> np.ndarray:
    """Lift docks ``(..., 3)`` (x m, y m, yaw rad) in the world to ``(..., 4, 4)`` SE(3) transforms."""
    d = np.asarray(dock, dtype=np.float64)
    c, s = np.cos(d[..., 2]), np.sin(d[..., 2])
    T = np.zeros(d.shape[:-1] + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = 1.0
    T[..., 0, 3], T[..., 1, 3] = d[..., 0], d[..., 1]
    T[..., 3, 3] = 1.0
    return T


def dock_displacement(source_dock: np.ndarray, target_dock: np.ndarray) -> np.ndarray:
    """World displacement ``D = SE2(target) @ inv(SE2(source))`` as ``(4, 4) float64``."""
    return se2_matrix(target_dock) @ invert(se2_matrix(source_dock))


def planar_motion_about(centre: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """Placement motion ``M`` ``(4, 4) float64`` (see the module doc).

    centre: ``(3,)`` world metres, the point the object turns about; displacement ``(3,)``:
    dx, dy metres (world), dyaw radians about world z.
    """
    c = np.asarray(centre, dtype=np.float64)
    dx, dy, dyaw = (float(v) for v in displacement)
    R = se2_matrix(np.array([0.0, 0.0, dyaw]))[:3, :3]
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = c + np.array([dx, dy, 0.0]) - R @ c
    return M


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply transforms to points.

    T: ``(4, 4)`` or ``(F, 4, 4)``; points: ``(N, 3)`` or ``(F, N, 3)`` (same F).
    Returns points of the same shape as ``points`` in T's target frame, float64.
    """
    T = np.asarray(T, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64)
    # matmul with the transposed rotation is several times faster than einsum here
    return P @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def pose_step_lengths(T: np.ndarray) -> np.ndarray:
    """Translation length of each consecutive step of ``(F, 4, 4)`` poses, ``(F-1,)`` metres."""
    p = np.asarray(T)[:, :3, 3]
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def rotation_angles_between(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotation matrices ``(..., 3, 3)`` pairwise."""
    M = np.einsum("...ji,...jk->...ik", Ra, Rb)
    tr = np.clip((np.trace(M, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    return np.arccos(tr)
