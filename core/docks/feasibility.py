"""Why a dock is refused, and the visibility test.

Reachability (IK for every skill pose) and collision-free replanning are
decided while the actions are generated (``synthesis.actions``); they raise
``Infeasible`` with the reasons listed here. Visibility is tested on the
synthesized point cloud: the target object's points must not be hidden from
the fixed camera by the relocated robot. ``placement`` refuses an object
placement that overlaps another object or leaves the table
(:mod:`dockanywhere.core.docks.placements`); ``simulation`` an output episode
that failed its task when replayed in ManiSkill (``validate: sim``,
:mod:`dockanywhere.core.sim.validate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import frames
from ..vocabulary import RefusalReason


def simulation_summary(task: str, succeeded: int, replayed: int) -> str:
    """The report's ``feasibility["simulation"]`` line (one place: a merge of parts rewrites it)."""
    return f"replayed in {task}: {succeeded} of {replayed} succeeded"


class Infeasible(Exception):
    """A dock cannot host this episode. reason: a :class:`RefusalReason` (or its word); detail: one line."""

    def __init__(self, reason: RefusalReason | str, detail: str):
        try:
            self.reason = RefusalReason(reason)
        except ValueError:
            raise ValueError(f"unknown rejection reason {reason!r}") from None
        super().__init__(f"{self.reason}: {detail}")
        self.detail = detail


@dataclass(frozen=True)
class VisibilityConfig:
    """An object point counts as hidden when a robot point projects within
    ``splat_px`` pixels of it and lies more than ``depth_margin_m`` nearer the
    camera. A dock is refused when the visible share of the target's points
    falls below ``min_visible_ratio`` of what the source shows."""

    splat_px: int = 2
    depth_margin_m: float = 0.01
    min_visible_ratio: float = 0.5

    def __post_init__(self) -> None:
        if self.splat_px < 0 or self.depth_margin_m < 0 or not 0 < self.min_visible_ratio <= 1:
            raise ValueError("visibility: splat_px >= 0, depth_margin_m >= 0, min_visible_ratio in (0, 1]")


def project(camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project world points ``(M, 3)`` metres; returns pixel u, v ``(M,) int`` and depth ``(M,)`` m."""
    cam = frames.transform_points(frames.invert(np.asarray(camera.extrinsic)), points)
    z = cam[:, 2]
    K = np.asarray(camera.intrinsic, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[:, 0] / z + K[0, 2]
        v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    return np.round(np.nan_to_num(u, nan=-1)).astype(np.int64), np.round(np.nan_to_num(v, nan=-1)).astype(np.int64), z


def visible_fraction(camera, target: np.ndarray, occluders: np.ndarray, cfg: VisibilityConfig) -> float:
    """Share of ``target`` points ``(M, 3)`` not hidden by ``occluders`` ``(K, 3)``, world metres."""
    if len(target) == 0:
        return 0.0
    W, H = int(camera.width), int(camera.height)
    tu, tv, tz = project(camera, target)
    in_view = (tz > 0) & (tu >= 0) & (tu < W) & (tv >= 0) & (tv < H)
    if len(occluders) == 0:
        return float(in_view.mean())
    ou, ov, oz = project(camera, occluders)
    zbuf = np.full((H, W), np.inf)
    ok = oz > 0
    r = cfg.splat_px
    for du in range(-r, r + 1):  # a (2r+1)^2 splat, vectorised over points
        for dv in range(-r, r + 1):
            uu, vv = ou + du, ov + dv
            m = ok & (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            np.minimum.at(zbuf, (vv[m], uu[m]), oz[m])
    depth_in_front = np.full(len(target), np.inf)
    depth_in_front[in_view] = zbuf[tv[in_view], tu[in_view]]
    hidden = depth_in_front < tz - cfg.depth_margin_m
    return float((in_view & ~hidden).mean())


def check_visibility(
    camera, target_pts: list[np.ndarray], src_occ: list[np.ndarray], new_occ: list[np.ndarray], cfg: VisibilityConfig
) -> dict:
    """Compare the target's visibility at checked frames, source vs new dock.

    Each list holds one ``(M, 3)`` / ``(K, 3)`` world array per checked frame.
    Returns ``{"source": f, "new": f}`` (minimum over frames); raises Infeasible.
    """
    src = min(visible_fraction(camera, t, o, cfg) for t, o in zip(target_pts, src_occ, strict=True))
    new = min(visible_fraction(camera, t, o, cfg) for t, o in zip(target_pts, new_occ, strict=True))
    if new < cfg.min_visible_ratio * src:
        raise Infeasible(
            RefusalReason.VISIBILITY, f"target visible {new:.0%} of its points vs {src:.0%} at the source dock"
        )
    return {"source": src, "new": new}
