"""The robot's z-buffer as one compiled pass per frame (numba): project every front-facing surface
sample of the links that reach into the crop, then of the links outside it that could hide them,
keeping per pixel the nearest.

Fused into one loop, a sample costs a few nanoseconds; as whole-array numpy steps (transform, facing,
projection, pixel, key, ``minimum.at``) each walks every sample again: for the Panda at 128 x 128,
0.7 ms a frame against 0.3 ms here, over samples in the order of ``robot_points._drawing_order``
(neighbours face the same way and land on nearby pixels; unordered, 0.75 ms).

A pixel's winner is the minimum of an int64 key of quantised depth (high bits) and sample index
(low bits), so ties break by index and the result does not depend on the drawing order.
"""

from __future__ import annotations

import numba
import numpy as np

#: metres; robot samples are never farther from the camera than this
DEPTH_SPAN = 16.0
EMPTY = np.iinfo(np.int64).max  # a pixel no sample drew


def depth_scale(bits: int) -> np.float32:
    """Quantisation of depth (per metre) that leaves ``bits`` low bits of an int64 key free."""
    return np.float32(2 ** (62 - bits) / DEPTH_SPAN)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _draw(best, T, eye, points, normals, offsets, start, stop, width, height, bits, scale):  # pragma: no cover
    """One link's samples ``start .. stop`` posed by ``T`` ``(3, 4)`` (image from link), seen from
    ``eye`` ``(3,)`` (the camera in the link's frame), into one frame's ``best`` ``(H * W,)``."""
    span = np.float32(DEPTH_SPAN)
    half = np.float32(0.5)
    wmax, hmax = np.float32(width) - half, np.float32(height) - half
    # locals, not array reads: the stores into best could alias the arrays, so the compiler would
    # read them again for every sample
    t00, t01, t02, t03 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    t10, t11, t12, t13 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    t20, t21, t22, t23 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    ex, ey, ez = eye[0], eye[1], eye[2]
    for p in range(start, stop):
        # a surface turned away sits behind one facing the camera on a closed mesh
        if ex * normals[p, 0] + ey * normals[p, 1] + ez * normals[p, 2] < offsets[p]:
            continue
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        z = t20 * px + t21 * py + t22 * pz + t23
        u = (t00 * px + t01 * py + t02 * pz + t03) / z
        v = (t10 * px + t11 * py + t12 * pz + t13) / z
        # the pixel is the rounded projection: u in [-0.5, W - 0.5) rounds into the image
        ok = (z > 0) & (z < span) & (u >= -half) & (u < wmax) & (v >= -half) & (v < hmax)
        pix = np.int64(np.rint(v)) * width + np.int64(np.rint(u)) if ok else 0
        key = (np.int64(z * scale) << bits) | p if ok else EMPTY
        best[pix] = min(best[pix], key)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _may_occlude(best, corners, width, height, bits, scale):  # pragma: no cover
    """Whether a link with ``corners`` ``(8, 3)`` (its sample box as ``K @ p_cam``) could hide a
    sample drawn into ``best`` ``(H * W,)``: not when every drawn pixel its projection covers is
    nearer than its nearest corner (depth is affine, so no sample of the box is nearer)."""
    zmin = corners[0, 2]
    for c in range(8):
        if corners[c, 2] <= 0:
            return True
        zmin = min(zmin, corners[c, 2])
    umin = umax = corners[0, 0] / corners[0, 2]
    vmin = vmax = corners[0, 1] / corners[0, 2]
    for c in range(1, 8):
        u, v = corners[c, 0] / corners[c, 2], corners[c, 1] / corners[c, 2]
        umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
    u0, u1 = max(int(np.floor(umin)), 0), min(int(np.ceil(umax)), width - 1)
    v0, v1 = max(int(np.floor(vmin)), 0), min(int(np.ceil(vmax)), height - 1)
    near = np.int64(zmin * scale)
    for v in range(v0, v1 + 1):
        for u in range(u0, u1 + 1):
            k = best[v * width + u]
            if k != EMPTY and (k >> bits) >= near:
                return True
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy")
def zbuffer(
    best, img_T_link, eye, img_corners, touches, points, normals, offsets, runs, width, height, bits, scale
):  # pragma: no cover
    """Draw every frame of a batch into ``best`` ``(B, H * W) int64`` (filled with ``EMPTY``).

    img_T_link ``(B, L, 3, 4) float32`` image from link (intrinsics times camera from link, so a
    point gives pixel coordinates times depth, depth last); eye ``(B, L, 3) float32`` the camera in
    each link's frame, m; img_corners ``(B, L', 8, 3) float64`` the corners of each sampled link's
    box through ``img_T_link``; touches ``(B, L') bool`` links whose box reaches into the crop;
    points and normals ``(P, 3) float32`` link frame (m; unit, outward), offsets ``(P,) float32``
    ``normal . point``; runs ``(R, 3) int64`` ``(link, start, stop)`` per run of one link's samples;
    scale: ``depth_scale(bits)``.
    """
    for j in range(best.shape[0]):
        # links outside the crop last, and only where they could hide what the others drew
        for outside in (False, True):
            for r in range(runs.shape[0]):
                k, start, stop = runs[r, 0], runs[r, 1], runs[r, 2]
                if touches[j, k] == outside:
                    continue
                if outside and not _may_occlude(best[j], img_corners[j, k], width, height, bits, scale):
                    continue
                _draw(
                    best[j],
                    img_T_link[j, k],
                    eye[j, k],
                    points,
                    normals,
                    offsets,
                    start,
                    stop,
                    width,
                    height,
                    bits,
                    scale,
                )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def visible_points(best, at, links, link, points, low, high, bits):  # pragma: no cover
    """The world points of the drawn pixels ``at`` ``(M,) int64`` (flat indices into ``best``
    ``(B * H * W,)``, ascending) and which of them lie in the crop box ``low``, ``high`` ``(3,)``
    world m: ``((M, 3) float64, (M,) bool)``.

    links ``(B, L, 4, 4) float64`` world from link per frame of the batch; link ``(P,) int`` and
    points ``(P, 3) float64`` m each sample's link and place in it.
    """
    hw = best.shape[0] // links.shape[0]
    mask = (np.int64(1) << bits) - 1
    world = np.empty((len(at), 3))
    inside = np.empty(len(at), dtype=np.bool_)
    for m in range(len(at)):
        p = best[at[m]] & mask
        T = links[at[m] // hw, link[p]]
        ok = True
        for i in range(3):
            w = T[i, 0] * points[p, 0] + T[i, 1] * points[p, 1] + T[i, 2] * points[p, 2] + T[i, 3]
            world[m, i] = w
            ok &= (w >= low[i]) & (w <= high[i])
        inside[m] = ok
    return world, inside
