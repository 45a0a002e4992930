"""Object placements: where the listed objects stand in an output episode, and whether they may.

A placement moves named objects on the table by an SE(2) displacement ``(dx m, dy m, dyaw rad)``
about each object's own centre (its frame-0 points' mean), as the world-frame motion
``M = frames.planar_motion_about(centre, (dx, dy, dyaw))``: ``world_T_object' = M @ world_T_object``.
An output episode is one dock x one placement; the identity placement (``{}``) keeps every object
where the source had it.

Placements are explicit (``--placement cube=0.05,-0.02,0.3``, several objects joined by ``;``) or
sampled per dock: every object named in the dataset attribute moves uniformly within a disc of
radius ``xy_m`` and turns uniformly within ``+-yaw_deg``. A placement is refused with reason
``placement`` when a moved object would overlap another object or the scene standing on the table,
or leave the table area the source shows around it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from .. import frames
from ..vocabulary import RefusalReason
from . import defaults
from .feasibility import Infeasible

#: an object moved by nothing: how a placement names "stays"
Placement = Mapping[str, tuple[float, float, float]]


@dataclass(frozen=True)
class PlacementSpec:
    """Which object placements each dock gets.

    explicit: placements applied at every dock (one output each), or None. count: sampled placements
    per dock (0 with no explicit list: objects stay, one output per dock). xy_m: radius of the disc
    the sampled displacement lies in (m); yaw_deg: sampled turn within +-yaw_deg. budget: draws per
    dock before giving up (default ``DRAWS_PER_PLACEMENT`` x count). clearance_m: the gap a moved
    object keeps to other objects and to what stands on the table. Defaults: :mod:`.defaults`.
    """

    count: int = 0
    xy_m: float = defaults.PLACEMENT_XY_M
    yaw_deg: float = defaults.PLACEMENT_YAW_DEG
    explicit: tuple[dict[str, tuple[float, float, float]], ...] | None = None
    seed: int = defaults.SEED
    budget: int | None = None
    clearance_m: float = 0.005

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"placements: count must be >= 0, got {self.count}")
        if self.explicit is not None and self.count:
            raise ValueError("placements: give explicit placements or a sampled count, not both")
        if self.explicit is not None and not self.explicit:
            raise ValueError("placements: the explicit list is empty")
        if not (np.isfinite(self.xy_m) and self.xy_m >= 0 and np.isfinite(self.yaw_deg) and 0 <= self.yaw_deg <= 180):
            raise ValueError("placements: xy_m must be >= 0 m and yaw_deg within [0, 180]")
        if self.budget is not None and self.budget < max(self.count, 1):
            raise ValueError(f"placements: budget {self.budget} is smaller than count {self.count}")
        if self.clearance_m < 0:
            raise ValueError("placements: clearance_m must be >= 0")
        for p in self.explicit or ():
            for name, d in p.items():
                if len(d) != 3 or not np.isfinite(np.asarray(d, dtype=np.float64)).all():
                    raise ValueError(f"placement {name}: expected three finite numbers dx, dy, dyaw")

    @property
    def active(self) -> bool:
        """Whether objects move at all (outputs then carry ``meta/object_transform``)."""
        return self.explicit is not None or self.count > 0

    @property
    def per_dock(self) -> int:
        """Outputs wanted per dock."""
        if self.explicit is not None:
            return len(self.explicit)
        return max(self.count, 1)

    @property
    def tries(self) -> int:
        if self.explicit is not None:
            return len(self.explicit)
        if self.count == 0:
            return 1
        return self.budget if self.budget is not None else defaults.DRAWS_PER_PLACEMENT * self.count


def parse_placement(text: str) -> dict[str, tuple[float, float, float]]:
    """``"cube=0.05,-0.02,0.3;cubeB=0,0.03,0"`` -> ``{name: (dx m, dy m, dyaw rad)}``; ValueError naming
    the part that is wrong."""
    out: dict[str, tuple[float, float, float]] = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, eq, values = part.partition("=")
        name = name.strip()
        if not eq or not name:
            raise ValueError(f"placement {part!r}: expected name=dx,dy,dyaw")
        nums = values.replace(" ", "").split(",")
        try:
            d = tuple(float(v) for v in nums)
        except ValueError:
            raise ValueError(f"placement {part!r}: dx,dy,dyaw must be numbers") from None
        if len(d) != 3 or not np.isfinite(d).all():
            raise ValueError(f"placement {part!r}: expected three finite numbers dx,dy,dyaw")
        if name in out:
            raise ValueError(f"placement {text!r}: object {name!r} given twice")
        out[name] = (d[0], d[1], d[2])
    if not out:
        raise ValueError(f"placement {text!r}: names no object")
    return out


def placement_proposals(spec: PlacementSpec, names: list[str], episode: int, dock_index: int) -> Iterator[dict]:
    """The placements to try at one dock, in order: the identity, the explicit list, or seeded draws
    (seeded by the spec's seed, the source episode and the dock's proposal index, so parts of a job
    split per source episode draw what one run draws)."""
    if spec.explicit is not None:
        yield from (dict(p) for p in spec.explicit)
        return
    if spec.count == 0:
        yield {}
        return
    rng = np.random.default_rng([spec.seed, episode, dock_index, 0x9C1])
    for _ in range(spec.tries):
        r = spec.xy_m * np.sqrt(rng.uniform(0.0, 1.0, len(names)))
        phi = rng.uniform(-np.pi, np.pi, len(names))
        yaw = np.deg2rad(rng.uniform(-spec.yaw_deg, spec.yaw_deg, len(names)))
        yield {
            n: (round(float(r[i] * np.cos(phi[i])), 6), round(float(r[i] * np.sin(phi[i])), 6), round(float(yaw[i]), 6))
            for i, n in enumerate(names)
        }


def object_motions(placement: Placement, names: list[str], centres: np.ndarray) -> np.ndarray:
    """Motion of each object ``(K, 4, 4) float64`` world (identity where the placement omits it).

    names: K object names; centres ``(K, 3)`` world metres, frame 0. ValueError for a name that is
    not one of ``names``.
    """
    unknown = sorted(set(placement) - set(names))
    if unknown:
        raise ValueError(f"placement: unknown object {unknown[0]!r} (objects: {', '.join(names) or 'none'})")
    M = np.broadcast_to(np.eye(4), (len(names), 4, 4)).copy()
    for k, n in enumerate(names):
        if n in placement:
            M[k] = frames.planar_motion_about(centres[k], np.asarray(placement[n], dtype=np.float64))
    return M


def is_identity(M: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` -> ``(...) bool``: exactly the identity (an object that stays)."""
    return np.all(np.eye(4) == M, axis=(-2, -1))


def check_placement(
    points0: np.ndarray,
    labels0: np.ndarray,
    object_labels: list[int],
    names: list[str],
    motions: np.ndarray,
    clearance: float,
) -> None:
    """Refuse a placement whose moved objects overlap something or leave the table.

    points0 ``(N, 3)`` world metres (frame 0); labels0 ``(N,)`` point labels (0 scene, 1 robot,
    k >= 2 objects); object_labels / names: K objects; motions ``(K, 4, 4)`` world. The table is the
    scene points within a band under each object's lowest point; a moved object's footprint must lie
    inside their convex hull (xy), and its points must stay ``clearance`` m from every other
    object's (moved) points and from scene points standing above the table. Raises Infeasible.
    """
    moved = ~is_identity(motions)
    if not moved.any():
        return
    pts = [frames.transform_points(motions[k], points0[labels0 == lab]) for k, lab in enumerate(object_labels)]
    scene = points0[labels0 == 0]
    for k in np.nonzero(moved)[0]:
        obj = pts[k]
        if not len(obj):
            continue
        bottom = float(points0[labels0 == object_labels[k], 2].min())
        band = scene[(scene[:, 2] > bottom - 0.03) & (scene[:, 2] < bottom + 0.01)]
        if len(band) >= 10:
            hull = Delaunay(band[:, :2])
            outside = hull.find_simplex(obj[:, :2]) < 0
            if outside.any():
                raise Infeasible(
                    RefusalReason.PLACEMENT,
                    f"{names[k]} would leave the table area the source shows "
                    f"({int(outside.sum())} of {len(obj)} points outside)",
                )
        standing = scene[scene[:, 2] >= bottom + 0.01]
        others = [(names[j], pts[j]) for j in range(len(pts)) if j != k and len(pts[j])]
        if len(standing):
            others.append(("the scene", standing))
        tree = cKDTree(obj)
        for other, q in others:
            d, _ = tree.query(q, distance_upper_bound=clearance + 1e-9)
            if np.isfinite(d).any():
                raise Infeasible(
                    RefusalReason.PLACEMENT, f"{names[k]} would overlap {other} (closer than {clearance * 1000:.0f} mm)"
                )


def placement_report(placement: Placement) -> dict[str, tuple[float, float, float]]:
    """The report's ``placement`` entry: ``{name: [dx m, dy m, dyaw rad]}``."""
    return {
        n: (round(float(dx), 6), round(float(dy), 6), round(float(dyaw), 6)) for n, (dx, dy, dyaw) in placement.items()
    }
