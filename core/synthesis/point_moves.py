"""Moving a point cloud's selected points by rigid transforms, in place (numba).

The observation edit moves the robot's and the held objects' points of every output frame by that
frame's ``dT`` (about a third of 10^5 points). Gathering them, transforming the gathered copy and
scattering it back costs three passes and two temporaries; one compiled pass reads and writes each
point once, in the same arithmetic (float64, then rounded to the cloud's float32).

The link-wise edit moves each arm point with the link of its nearest collision sphere: the nearest
sphere is found in one pass with no (points x spheres) distance table (at 10^5 points and ~60
spheres that table was most of the edit's time), once per source frame, and the move is a second
pass per output.
"""

from __future__ import annotations

import numba
import numpy as np


def move_points(cloud: np.ndarray, mask: np.ndarray, transforms: np.ndarray) -> None:
    """Move, in place, the points ``mask`` selects by their frame's transform.

    cloud ``(T, N, C) float32`` world m (xyz first; other channels untouched); mask ``(T, N) bool``;
    transforms ``(T, 4, 4)`` world, left-multiplied (``p' = M @ p``).
    """
    # one "link" per frame: the link-wise pass with every selected point on it
    link = np.where(np.asarray(mask, dtype=bool), 0, -1).astype(np.int16)
    move_points_by_link(cloud, link, np.asarray(transforms, dtype=np.float64)[:, None])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_links(cloud, mask, centres, radius, sphere_link, out):
    for t in range(cloud.shape[0]):
        for n in range(cloud.shape[1]):
            if not mask[t, n]:
                continue
            x, y, z = np.float64(cloud[t, n, 0]), np.float64(cloud[t, n, 1]), np.float64(cloud[t, n, 2])
            best, nearest = np.inf, 0
            for s in range(centres.shape[1]):
                dx, dy, dz = x - centres[t, s, 0], y - centres[t, s, 1], z - centres[t, s, 2]
                gap = np.sqrt(dx * dx + dy * dy + dz * dz) - radius[s]
                if gap < best:
                    best, nearest = gap, s
            out[t, n] = sphere_link[nearest]


def nearest_sphere_links(
    cloud: np.ndarray, mask: np.ndarray, centres: np.ndarray, radius: np.ndarray, sphere_link: np.ndarray
) -> np.ndarray:
    """``(T, N) int16`` the link of each selected point's nearest sphere (smallest distance to the
    centre minus the radius; the first such sphere on a tie), -1 where ``mask`` is False.

    cloud ``(T, N, C) float32`` world m (xyz first); mask ``(T, N) bool``; centres ``(T, S, 3)``
    world m, each frame's spheres; radius ``(S,)`` m; sphere_link ``(S,) int`` each sphere's link.
    """
    out = np.full(mask.shape, -1, dtype=np.int16)
    _nearest_links(
        np.ascontiguousarray(cloud, dtype=np.float32),
        np.ascontiguousarray(mask, dtype=np.bool_),
        np.ascontiguousarray(centres, dtype=np.float64),
        np.ascontiguousarray(radius, dtype=np.float64),
        np.ascontiguousarray(sphere_link, dtype=np.int16),
        out,
    )
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _move_by_link(cloud, link, link_motion):
    for t in range(cloud.shape[0]):
        for n in range(cloud.shape[1]):
            k = link[t, n]
            if k < 0:
                continue
            T = link_motion[t, k]
            x, y, z = np.float64(cloud[t, n, 0]), np.float64(cloud[t, n, 1]), np.float64(cloud[t, n, 2])
            cloud[t, n, 0] = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
            cloud[t, n, 1] = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
            cloud[t, n, 2] = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]


def move_points_by_link(cloud: np.ndarray, link: np.ndarray, link_motion: np.ndarray) -> None:
    """Move, in place, each point with its link's motion in its frame.

    cloud ``(T, N, C) float32`` world m (xyz first); link ``(T, N) int`` each point's link (-1: the
    point stays), as :func:`nearest_sphere_links` gives; link_motion ``(T, L, 4, 4)`` world,
    left-multiplied (``p' = M @ p``).
    """
    if cloud.dtype != np.float32 or not cloud.flags.c_contiguous:
        raise ValueError("cloud must be a C-contiguous float32 array")
    link = np.ascontiguousarray(link, dtype=np.int16)
    _move_by_link(cloud, link, np.ascontiguousarray(link_motion, dtype=np.float64))
