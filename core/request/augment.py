"""The augmentation request: one model for the CLI's flags, the service's ``POST /v1/jobs/augment``
body and the worker, so the same request gives the same dataset wherever it runs::

    {"docks": [[x, y, yaw], ...]}            # explicit world docks, m and rad
    | {"sample": {"count": 4, "distance_ratio": [0.85, 1.15], "bearing_deg": [-20, 20],
                  "yaw_deg": [-15, 15], "budget": null}},
    "seed": 0, "episodes": null | [0, 2],
    "placements": null | {"count": 2, "xy_m": 0.05, "yaw_deg": 30, "budget": null}
                  | [{"cube": [dx, dy, dyaw]}, ...],       # m, m, rad; per dock
    "options": {"threshold": 0.1, "anchor": "contact", ...}   # AugmentOptions

Each field's default, bounds and help live here once: :mod:`.flags` builds the CLI's flags from the
fields and the service publishes the models as its schema. :meth:`AugmentRequest.to_config` is the
one mapping to the engine's ``AugmentConfig``. ``validate: "sim"`` keeps only the output episodes whose
task succeeds when replayed in ManiSkill (:meth:`AugmentRequest.validation`); it is not part of the
AugmentConfig, since it runs on the augmented dataset after ``augment``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from ..docks import defaults
from ..parsing import defaults as parse_defaults
from ..synthesis import defaults as frame_defaults
from ..tasks import TASKS
from ..vocabulary import COMPRESSION_LEVEL, Anchor, Planner, RobotPoints
from .fields import NO_TEXT, Dock, Number, Seed, SimTask, check_range

if TYPE_CHECKING:
    from ..docks.placements import PlacementSpec
    from ..docks.proposals import SampleSpec as DockSampling


class SampleSpec(BaseModel):
    """Sample ``count`` feasible docks per source episode around the target object."""

    model_config = ConfigDict(extra="forbid")
    #: CLI flag names where they are not the field's own
    cli_names: ClassVar[dict[str, str]] = {"count": "docks"}
    count: Annotated[int, Field(ge=1, le=1000), NO_TEXT] = Field(
        description="feasible docks to sample per source episode"
    )
    distance_ratio: tuple[Number, Number] = Field(
        defaults.DISTANCE_RATIO, description="range of (new base-object distance) / (source distance)"
    )
    bearing_deg: tuple[Number, Number] = Field(
        defaults.BEARING_DEG, description="range of the base's rotation about the object (degrees)"
    )
    yaw_deg: tuple[Number, Number] = Field(
        defaults.YAW_DEG, description="range of the heading offset on top of the bearing rotation (degrees)"
    )
    budget: Annotated[int, Field(ge=1, le=100_000), NO_TEXT] | None = Field(
        None, description=f"proposals per source episode (default {defaults.PROPOSALS_PER_DOCK} x count)"
    )

    @model_validator(mode="after")
    def _ranges(self) -> SampleSpec:
        check_range(self.distance_ratio, "distance_ratio")
        check_range(self.bearing_deg, "bearing_deg")
        check_range(self.yaw_deg, "yaw_deg")
        for name in ("bearing_deg", "yaw_deg"):
            if any(abs(v) > 180 for v in getattr(self, name)):
                raise ValueError(f"{name}: angles must lie in [-180, 180] degrees, got {list(getattr(self, name))}")
        if self.distance_ratio[0] <= 0:
            raise ValueError("distance_ratio: must be positive")
        return self

    def to_spec(self, seed: int) -> DockSampling:
        from ..docks.proposals import SampleSpec as DockSampling

        return DockSampling(
            count=self.count,
            distance_ratio=(float(self.distance_ratio[0]), float(self.distance_ratio[1])),
            bearing_deg=(float(self.bearing_deg[0]), float(self.bearing_deg[1])),
            yaw_deg=(float(self.yaw_deg[0]), float(self.yaw_deg[1])),
            seed=seed,
            budget=self.budget,
        )


class PlacementSample(BaseModel):
    """Sample ``count`` object placements per dock: every object the dataset names moves within a
    disc of ``xy_m`` metres and turns within +-``yaw_deg`` about its own centre."""

    model_config = ConfigDict(extra="forbid")
    cli_names: ClassVar[dict[str, str]] = {"count": "placements", "xy_m": "placement_xy_m"}
    cli_prefix: ClassVar[str] = "placement_"
    count: Annotated[int, Field(ge=1, le=100), NO_TEXT] = Field(
        description="object placements to sample per dock (each dock x each placement is one output)"
    )
    xy_m: Annotated[float, Field(strict=True, ge=0, le=1, allow_inf_nan=False)] = Field(
        defaults.PLACEMENT_XY_M, description="a sampled shift lies within a disc of this radius (m)"
    )
    yaw_deg: Annotated[float, Field(strict=True, ge=0, le=180, allow_inf_nan=False)] = Field(
        defaults.PLACEMENT_YAW_DEG, description="a sampled turn lies within +- this many degrees"
    )
    budget: Annotated[int, Field(ge=1, le=10_000), NO_TEXT] | None = Field(
        None, description=f"placement draws per dock (default {defaults.DRAWS_PER_PLACEMENT} x count)"
    )


#: one explicit placement: object name -> [dx m, dy m, dyaw rad] (world, about the object's centre)
ExplicitPlacement = Annotated[
    dict[Annotated[str, Field(min_length=1, max_length=64)], tuple[Number, Number, Number]],
    Field(min_length=1, max_length=16),
]


def _placement_kind(v: Any) -> str:
    return "explicit" if isinstance(v, list) else "sampled"


# Told apart by the input's type, so that a refusal names the field of the form that was meant.
Placements = Annotated[
    Annotated[PlacementSample, Tag("sampled")]
    | Annotated[list[ExplicitPlacement], Field(min_length=1, max_length=100), Tag("explicit")],
    Discriminator(_placement_kind),
]


class AugmentOptions(BaseModel):
    """How the source is parsed, the motions replanned, the observations synthesized, the output
    checked and written."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    threshold: Annotated[float, Field(strict=True, gt=0, lt=2, allow_inf_nan=False)] = Field(
        parse_defaults.THRESHOLD_M, description="skill distance threshold (m)"
    )
    anchor: Anchor = Field(parse_defaults.ANCHOR, description="what a skill's distance is measured to")
    fine_motion: bool = Field(
        parse_defaults.FINE_MOTION,
        description="skills take in the fine motion above the target (off: only the near-target frames)",
    )
    boundaries: list[Annotated[int, Field(ge=0), NO_TEXT]] | None = Field(
        None, description="manual segment starts, e.g. 0,S1,M2,S2 (frame indices)"
    )
    scale_frames: bool = Field(frame_defaults.SCALE_FRAMES, description="scale motion frame counts with path length")
    grow_frames: bool = Field(
        frame_defaults.GROW_FRAMES,
        description="give a motion that would jump at its frame count the fewest more frames that do not "
        "(off: refuse the dock)",
    )
    planner: Planner = Field(Planner.RRT_CONNECT, description="OMPL planner of the motions")
    robot_points: RobotPoints | None = Field(
        None,
        description=(
            "how the robot's points are built: rendered (from the robot model, needs joint positions and a camera), "
            "linkwise (each point moved with its link, needs joint positions) or rigid (moved with the end effector); "
            "null: the most faithful the source allows"
        ),
    )
    # "validate" on the wire; the attribute may not shadow BaseModel.validate
    validate_mode: Literal["sim"] | None = Field(
        None,
        alias="validate",
        description=(
            "sim: replay every output episode in ManiSkill and keep only those whose task succeeds (a dataset "
            "recorded in the simulator, with meta/env_seed); failures are rejected with reason 'simulation'"
        ),
    )
    sim_task: SimTask | None = Field(
        None,
        description="the task to replay in (default: the one the dataset "
        "was recorded in, its 'dockanywhere_sim' attribute)",
    )
    compression_level: Annotated[int, Field(ge=0, le=9), NO_TEXT] = Field(
        COMPRESSION_LEVEL, description="Blosc zstd level of the output's chunks (0: stored uncompressed, 9: smallest)"
    )
    export: Literal["lerobot"] | None = Field(
        None,
        description=("lerobot: also publish the output as a LeRobot v3 dataset folder, zipped (artifact lerobot.zip)"),
    )

    @model_validator(mode="after")
    def _increasing(self) -> AugmentOptions:
        b = self.boundaries
        if b is not None and any(x >= y for x, y in zip(b, b[1:], strict=False)):
            raise ValueError(f"boundaries: frame indices must be strictly increasing, got {b}")
        return self


class AugmentRequest(BaseModel):
    """``docks`` (explicit world docks ``[x m, y m, yaw rad]``) or ``sample``, not both."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"oneOf": [{"required": ["docks"]}, {"required": ["sample"]}]}
    )
    # Not nullable: leave a field out instead (the schema's oneOf says which one must be there).
    docks: Annotated[list[Dock], Field(min_length=1, max_length=1000)] = None  # type: ignore[assignment]
    sample: SampleSpec = None  # type: ignore[assignment]
    seed: Seed = Field(defaults.SEED, description="seed of dock sampling, placement sampling and planning")
    episodes: (
        Annotated[
            list[Annotated[int, Field(ge=0), NO_TEXT]],
            Field(
                min_length=1,
                max_length=10_000,
                json_schema_extra={"uniqueItems": True},
            ),
        ]
        | None
    ) = Field(None, description="source episodes to augment, in this order (default, or null: all)")
    placements: Placements | None = Field(
        None,
        description="object placements per dock (each dock x each placement is one output): sampled "
        "({count, xy_m, yaw_deg}) or explicit ([{name: [dx, dy, dyaw]}, ...]); "
        "default: objects stay",
    )
    options: AugmentOptions = Field(default_factory=AugmentOptions)  # type: ignore[arg-type]

    @model_validator(mode="after")
    def _one_of(self) -> AugmentRequest:
        if (self.docks is None) == (self.sample is None):
            raise ValueError("give either 'docks' (a list of [x, y, yaw]) or 'sample' ({count, ...}), not both")
        if self.docks and any(not math.isfinite(v) for d in self.docks for v in d):
            raise ValueError("docks: values must be finite")
        if self.episodes is not None and len(set(self.episodes)) != len(self.episodes):
            twice = next(e for e in self.episodes if self.episodes.count(e) > 1)
            raise ValueError(f"episodes: {twice} is listed twice (each source episode is augmented once)")
        return self

    def request_json(self) -> dict[str, Any]:
        """The request as JSON (the one of ``docks`` and ``sample`` it uses): what a job keeps in its
        params and a worker validates again."""
        body = self.model_dump(mode="json", by_alias=True, include=set(AugmentRequest.model_fields))
        body.pop("sample" if self.docks is not None else "docks")
        return body

    def to_config(self):
        """The engine's ``AugmentConfig`` for this request."""
        from ..augment import AugmentConfig
        from ..parsing.parse import ParseConfig
        from ..parsing.segments import SegmentConfig
        from ..planning import PlannerConfig
        from ..synthesis.actions import ActionConfig

        o = self.options
        parse = ParseConfig(
            segments=SegmentConfig(threshold=o.threshold, anchor=o.anchor, fine_motion=o.fine_motion),
            boundaries=None if o.boundaries is None else tuple(o.boundaries),
        )
        actions = ActionConfig(
            planner=PlannerConfig(planner=o.planner, seed=self.seed),
            scale_frames=o.scale_frames,
            grow_frames=o.grow_frames,
        )
        return AugmentConfig(
            docks=None if self.docks is None else tuple((float(x), float(y), float(t)) for x, y, t in self.docks),
            sample=None if self.sample is None else self.sample.to_spec(self.seed),
            parse=parse,
            actions=actions,
            episodes=None if self.episodes is None else tuple(self.episodes),
            placements=self._placements(),
            robot_points=o.robot_points,
            compression_level=o.compression_level,
        )

    def _placements(self) -> PlacementSpec:
        from ..docks.placements import PlacementSpec

        p = self.placements
        if p is None:
            return PlacementSpec()
        if isinstance(p, list):
            explicit = tuple({n: (float(d[0]), float(d[1]), float(d[2])) for n, d in x.items()} for x in p)
            return PlacementSpec(explicit=explicit, seed=self.seed)
        return PlacementSpec(count=p.count, xy_m=p.xy_m, yaw_deg=p.yaw_deg, seed=self.seed, budget=p.budget)

    def validation(self, source_path: str | os.PathLike) -> SimValidation | None:
        """None, or the task to replay the outputs in (``sim_task``, else the one the source dataset at
        ``source_path`` was recorded in). ValueError names the option."""
        if self.options.validate_mode is None:
            return None
        task = self.options.sim_task
        if task is None:
            from ..dataset.simulated import sim_attrs

            task = (sim_attrs(source_path) or {}).get("task")
        if task is None:
            raise ValueError(
                "options.validate: the source dataset does not say which simulator task it was recorded in "
                "(no 'dockanywhere_sim' attribute); give options.sim_task (--sim-task), e.g. PickCube-v1"
            )
        return SimValidation(task)


@dataclass(frozen=True)
class SimValidation:
    """Replay the augmented episodes in ManiSkill task ``task`` (a :data:`~dockanywhere.core.tasks.TASKS` id)
    and keep the successes."""

    task: str

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"options.sim_task: unknown task {self.task!r} (known: {', '.join(TASKS)})")
