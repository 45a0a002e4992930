"""Docking-point proposals: explicit docks or seeded samples around the object.

A sampled dock is the source dock moved about the target object: its distance
to the object is the source distance times a ratio, its bearing (the direction
from the object to the base) turns by an angle, and its heading turns with the
bearing plus a yaw offset. Ratio 1, bearing 0 and yaw 0 give the source dock.
All angles in the spec are degrees; docks are ``(x m, y m, yaw rad)`` world.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .. import frames
from . import defaults


@dataclass(frozen=True)
class SampleSpec:
    """Sample ``count`` feasible docks per source episode.

    distance_ratio: range of (new base-object distance) / (source distance).
    bearing_deg: range of rotation of the base about the object (degrees).
    yaw_deg: range of heading offset on top of the bearing rotation (degrees).
    budget: proposals tried per source episode before giving up (default
    ``PROPOSALS_PER_DOCK`` x count). Defaults: :mod:`.defaults`.
    min_shift_m / min_turn_deg: a proposal this close to the source dock is
    redrawn (it would not be a new docking point).
    """

    count: int
    distance_ratio: tuple[float, float] = defaults.DISTANCE_RATIO
    bearing_deg: tuple[float, float] = defaults.BEARING_DEG
    yaw_deg: tuple[float, float] = defaults.YAW_DEG
    seed: int = defaults.SEED
    budget: int | None = None
    min_shift_m: float = 0.02
    min_turn_deg: float = 2.0

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"docks: count must be >= 1, got {self.count}")
        for name in ("distance_ratio", "bearing_deg", "yaw_deg"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"docks: {name} must be a finite range lo <= hi, got [{lo}, {hi}]")
        if self.distance_ratio[0] <= 0:
            raise ValueError(f"docks: distance_ratio must be positive, got {list(self.distance_ratio)}")
        if abs(self.bearing_deg[0]) > 180 or abs(self.bearing_deg[1]) > 180:
            raise ValueError("docks: bearing_deg must lie within [-180, 180]")
        if self.budget is not None and self.budget < self.count:
            raise ValueError(f"docks: budget {self.budget} is smaller than count {self.count}")

    @property
    def tries(self) -> int:
        return self.budget if self.budget is not None else defaults.PROPOSALS_PER_DOCK * self.count


def parse_dock(text: str) -> np.ndarray:
    """``"x,y,yaw"`` (metres, metres, radians) -> ``(3,) float64``; ValueError naming the problem."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 3:
        raise ValueError(f"dock {text!r}: expected x,y,yaw (three numbers)")
    try:
        dock = np.array([float(p) for p in parts])
    except ValueError:
        raise ValueError(f"dock {text!r}: not numbers") from None
    if not np.isfinite(dock).all():
        raise ValueError(f"dock {text!r}: values must be finite")
    return dock


def relative_dock(
    source_dock: np.ndarray, target_xy: np.ndarray, ratio: float, bearing: float, yaw: float
) -> np.ndarray:
    """The source dock moved about ``target_xy`` ``(2,)``: ratio, bearing rad, yaw rad -> ``(3,)``."""
    offset = (source_dock[:2] - target_xy) * ratio
    c, s = np.cos(bearing), np.sin(bearing)
    pos = target_xy + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
    return np.array([pos[0], pos[1], float(frames.wrap_angle(source_dock[2] + bearing + yaw))])


def sample_docks(
    spec: SampleSpec, source_dock: np.ndarray, target_xy: np.ndarray, episode: int
) -> Iterator[np.ndarray]:
    """Yield up to ``spec.tries`` proposals ``(3,)`` for one source episode.

    Deterministic in (spec.seed, episode), so episodes can be sampled on
    different workers and give the same docks.
    """
    rng = np.random.default_rng([spec.seed, episode])
    drawn = 0
    while drawn < spec.tries:
        ratio = rng.uniform(*spec.distance_ratio)
        bearing = np.deg2rad(rng.uniform(*spec.bearing_deg))
        yaw = np.deg2rad(rng.uniform(*spec.yaw_deg))
        dock = relative_dock(source_dock, target_xy, ratio, bearing, yaw)
        drawn += 1
        shift = np.linalg.norm(dock[:2] - source_dock[:2])
        turn = abs(float(frames.wrap_angle(dock[2] - source_dock[2])))
        if shift < spec.min_shift_m and turn < np.deg2rad(spec.min_turn_deg):
            continue
        yield dock
