"""What one augmentation is asked to do (:class:`AugmentConfig`) and the robot it plans for."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..docks.feasibility import VisibilityConfig
from ..docks.placements import PlacementSpec
from ..docks.proposals import SampleSpec
from ..errors import AugmentError
from ..parsing.parse import ParseConfig
from ..robot import RobotConfig
from ..synthesis.actions import ActionConfig
from ..vocabulary import COMPRESSION_LEVEL, RobotPoints


@dataclass(frozen=True)
class AugmentConfig:
    """Either explicit ``docks`` (each ``(x, y, yaw)`` world, applied to every
    source episode) or a ``sample`` spec (count docks per source episode); ``placements``:
    the object placements each dock gets (default: objects stay, one output per dock)."""

    docks: tuple[tuple[float, float, float], ...] | None = None
    sample: SampleSpec | None = None
    parse: ParseConfig = field(default_factory=ParseConfig)
    actions: ActionConfig = field(default_factory=ActionConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    # The fitted spheres cover the link meshes with ~1 cm to spare and real depth
    # points are noisy: allow that much penetration of the spheres.
    collision_margin: float = -0.01
    scene_voxel: float = 0.01
    robot_clearance: float = 0.02
    episodes: tuple[int, ...] | None = None
    placements: PlacementSpec = field(default_factory=PlacementSpec)
    #: None: the most faithful robot points the source allows (``synthesis.observations.robot_points_mode``)
    robot_points: RobotPoints | None = None
    #: Blosc zstd level of the output's chunks, 0..9 (``dataset.writer.compressor``)
    compression_level: int = COMPRESSION_LEVEL

    def __post_init__(self) -> None:
        if self.robot_points is not None:
            try:
                object.__setattr__(self, "robot_points", RobotPoints(self.robot_points))
            except ValueError:
                modes = ", ".join(m.value for m in RobotPoints)
                raise ValueError(f"robot_points: expected one of {modes}, got {self.robot_points!r}") from None
        if (self.docks is None) == (self.sample is None):
            raise ValueError("give either explicit docks or a sampling spec, not both or neither")
        if self.docks is not None:
            if len(self.docks) == 0:
                raise ValueError("docks: the list is empty")
            for d in self.docks:
                if len(d) != 3 or not np.isfinite(np.asarray(d, dtype=np.float64)).all():
                    raise ValueError(f"dock {list(d)}: expected three finite numbers x, y, yaw")
        if self.collision_margin < -0.05 or self.scene_voxel < 0:
            raise ValueError("collision_margin must be >= -0.05 m and scene_voxel >= 0")

    @property
    def outputs_per_episode(self) -> int:
        """Output episodes asked of each source episode: docks (sampled or listed) x placements per dock."""
        docks = self.sample.count if self.sample is not None else len(self.docks or ())
        return docks * self.placements.per_dock


def robot_config_from_attrs(attrs) -> RobotConfig:
    """The planning robot described by a dataset attribute's ``robot`` entry."""
    spec = attrs.robot
    kw: dict[str, Any] = {"mount": tuple(spec.mount), "ee_rotation": tuple(spec.ee_rotation)}
    if spec.urdf:
        kw["urdf"] = spec.urdf
        kw["name"] = spec.name or "custom"
    if spec.ee_frame:
        kw["ee_frame"] = spec.ee_frame
    if spec.base_frame:
        kw["base_frame"] = spec.base_frame
    return RobotConfig(**kw)


def check_placement_names(spec: PlacementSpec, attrs) -> None:
    """Placements move the objects the dataset attribute names; AugmentError otherwise."""
    if not spec.active:
        return
    names = [o.name for o in attrs.objects]
    if not names:
        raise AugmentError(
            "placements: the dataset attribute names no objects (list them under 'objects' with a "
            "label or a box, e.g. in the --describe file)"
        )
    for p in spec.explicit or ():
        unknown = sorted(set(p) - set(names))
        if unknown:
            raise AugmentError(f"placement: unknown object {unknown[0]!r} (objects: {', '.join(names)})")
