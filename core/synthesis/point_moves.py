"""Moving a point cloud's selected points by one rigid transform per frame, in place (numba).

The observation edit moves the robot's and the held objects' points of every output frame by that
frame's ``dT`` (about a third of 10^5 points). Gathering them, transforming the gathered copy and
scattering it back costs three passes and two temporaries; one compiled pass reads and writes each
point once, in the same arithmetic (float64, then rounded to the cloud's float32).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _move(cloud, mask, transforms):
    for t in range(cloud.shape[0]):
        T = transforms[t]
        for n in range(cloud.shape[1]):
            if mask[t, n]:
                x, y, z = np.float64(cloud[t, n, 0]), np.float64(cloud[t, n, 1]), np.float64(cloud[t, n, 2])
                cloud[t, n, 0] = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
                cloud[t, n, 1] = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
                cloud[t, n, 2] = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]


def move_points(cloud: np.ndarray, mask: np.ndarray, transforms: np.ndarray) -> None:
    """Move, in place, the points ``mask`` selects by their frame's transform.

    cloud ``(T, N, C) float32`` world m (xyz first; other channels untouched); mask ``(T, N) bool``;
    transforms ``(T, 4, 4)`` world, left-multiplied (``p' = M @ p``).
    """
    if cloud.dtype != np.float32 or not cloud.flags.c_contiguous:
        raise ValueError("cloud must be a C-contiguous float32 array")
    _move(cloud, np.ascontiguousarray(mask, dtype=np.bool_), np.ascontiguousarray(transforms, dtype=np.float64))
