"""Job resource schemas. Field names and defaults mirror ``core.request``."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from dockanywhere.core.docks import defaults
from dockanywhere.core.parsing import defaults as parse_defaults
from dockanywhere.core.report import AugmentSummary
from dockanywhere.core.synthesis import defaults as frame_defaults
from dockanywhere.core.vocabulary import Anchor, Planner, RobotPoints
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from ..vocabulary import JobKind, JobState

# Strict: "0.1" (a string) is refused rather than coerced; NaN and inf are refused.
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]


def _no_text(v):
    # JSON Schema counts 2.0 as an integer, so 2.0 passes; "2" and true are refused, never coerced
    if isinstance(v, str | bool):
        raise ValueError("must be a number, not a string or boolean")
    return v


# Integers refuse strings and booleans: Annotated[int, Field(ge=0), NO_TEXT]. The bounds come before the
# validator: after a BeforeValidator pydantic publishes them as unknown `ge`/`le` keys of the JSON Schema
# instead of `minimum`/`maximum`, and clients never see them.
NO_TEXT = BeforeValidator(_no_text)


def _range(v: tuple[float, float], name: str) -> tuple[float, float]:
    if v[0] > v[1]:
        raise ValueError(f"{name}: lo {v[0]} is above hi {v[1]}")
    return v


class SampleSpec(BaseModel):
    """Sample ``count`` feasible docks per source episode around the target object."""

    model_config = ConfigDict(extra="forbid")
    count: Annotated[int, Field(ge=1, le=1000), NO_TEXT]
    distance_ratio: tuple[Number, Number] = defaults.DISTANCE_RATIO
    bearing_deg: tuple[Number, Number] = defaults.BEARING_DEG
    yaw_deg: tuple[Number, Number] = defaults.YAW_DEG
    budget: Annotated[int, Field(ge=1, le=100_000), NO_TEXT] | None = None

    @model_validator(mode="after")
    def _ranges(self) -> SampleSpec:
        _range(self.distance_ratio, "distance_ratio")
        _range(self.bearing_deg, "bearing_deg")
        _range(self.yaw_deg, "yaw_deg")
        for name in ("bearing_deg", "yaw_deg"):
            if any(abs(v) > 180 for v in getattr(self, name)):
                raise ValueError(f"{name}: angles must lie in [-180, 180] degrees, got {list(getattr(self, name))}")
        if self.distance_ratio[0] <= 0:
            raise ValueError("distance_ratio: must be positive")
        return self


class PlacementSample(BaseModel):
    """Sample ``count`` object placements per dock: every object the dataset names moves within a
    disc of ``xy_m`` metres and turns within +-``yaw_deg`` about its own centre."""

    model_config = ConfigDict(extra="forbid")
    count: Annotated[int, Field(ge=1, le=100), NO_TEXT]
    xy_m: Annotated[float, Field(strict=True, ge=0, le=1, allow_inf_nan=False)] = defaults.PLACEMENT_XY_M
    yaw_deg: Annotated[float, Field(strict=True, ge=0, le=180, allow_inf_nan=False)] = defaults.PLACEMENT_YAW_DEG
    budget: Annotated[int, Field(ge=1, le=10_000), NO_TEXT] | None = None


#: one explicit placement: object name -> [dx m, dy m, dyaw rad] (world, about the object's centre)
ExplicitPlacement = Annotated[
    dict[Annotated[str, Field(min_length=1, max_length=64)], tuple[Number, Number, Number]],
    Field(min_length=1, max_length=16),
]


# core.sim.envs.TASKS, spelt out: the API does not import the core
SimTask = Literal[
    "PickCube-v1", "StackCube-v1", "PushCube-v1", "PullCube-v1", "LiftPegUpright-v1", "PegInsertionSide-v1"
]


class AugmentOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    threshold: Annotated[float, Field(strict=True, gt=0, lt=2, allow_inf_nan=False)] = parse_defaults.THRESHOLD_M
    anchor: Anchor = parse_defaults.ANCHOR
    fine_motion: bool = parse_defaults.FINE_MOTION
    boundaries: list[Annotated[int, Field(ge=0), NO_TEXT]] | None = None
    scale_frames: bool = frame_defaults.SCALE_FRAMES
    grow_frames: bool = frame_defaults.GROW_FRAMES
    planner: Planner = Planner.RRT_CONNECT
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


class AugmentJobCreate(BaseModel):
    """``docks`` (explicit world docks ``[x m, y m, yaw rad]``) or ``sample``, not both."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"oneOf": [{"required": ["docks"]}, {"required": ["sample"]}]}
    )
    dataset_id: Annotated[str, Field(min_length=1, max_length=64)]
    # Not nullable: leave a field out instead (the schema's oneOf says which one must be there).
    docks: Annotated[list[tuple[Number, Number, Number]], Field(min_length=1, max_length=1000)] = None  # type: ignore[assignment]
    sample: SampleSpec = None  # type: ignore[assignment]
    seed: Annotated[int, Field(ge=0, le=2**31 - 1), NO_TEXT] = defaults.SEED
    episodes: (
        Annotated[
            list[Annotated[int, Field(ge=0), NO_TEXT]],
            Field(
                min_length=1,
                max_length=10_000,
                json_schema_extra={"uniqueItems": True},
                description="source episodes to augment, in this order (default, or null: all)",
            ),
        ]
        | None
    ) = None
    placements: PlacementSample | Annotated[list[ExplicitPlacement], Field(min_length=1, max_length=100)] | None = (
        Field(
            None,
            description="object placements per dock (each dock x each placement is one output): sampled "
            "({count, xy_m, yaw_deg}) or explicit ([{name: [dx, dy, dyaw]}, ...]); "
            "default: objects stay",
        )
    )
    options: AugmentOptions = Field(default_factory=AugmentOptions)  # type: ignore[arg-type]

    @model_validator(mode="after")
    def _one_of(self) -> AugmentJobCreate:
        if (self.docks is None) == (self.sample is None):
            raise ValueError("give either 'docks' (a list of [x, y, yaw]) or 'sample' ({count, ...}), not both")
        if self.docks and any(not math.isfinite(v) for d in self.docks for v in d):
            raise ValueError("docks: values must be finite")
        if self.episodes is not None and len(set(self.episodes)) != len(self.episodes):
            twice = next(e for e in self.episodes if self.episodes.count(e) > 1)
            raise ValueError(f"episodes: {twice} is listed twice (each source episode is augmented once)")
        return self

    def core_request(self) -> dict[str, Any]:
        """The ``core.request`` dict a worker turns into its AugmentConfig."""
        body = self.model_dump(mode="json", exclude={"dataset_id"}, by_alias=True)
        if self.docks is None:
            body.pop("docks")
        else:
            body.pop("sample")
        return body


class TrainJobCreate(BaseModel):
    """Train DP3 on an uploaded dataset (``dataset_id``) or an augment job's output (``augment_job_id``)."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"oneOf": [{"required": ["dataset_id"]}, {"required": ["augment_job_id"]}]}
    )
    dataset_id: Annotated[str, Field(min_length=1, max_length=64)] = None  # type: ignore[assignment]
    augment_job_id: Annotated[str, Field(min_length=1, max_length=64)] = None  # type: ignore[assignment]
    preset: Literal["dp3", "simple_dp3"] = "simple_dp3"
    epochs: Annotated[int, Field(ge=1, le=100_000), NO_TEXT] = 100
    batch_size: Annotated[int, Field(ge=1, le=4096), NO_TEXT] = 128
    num_points: Annotated[int, Field(ge=16, le=100_000), NO_TEXT] | None = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1), NO_TEXT] = 0

    @model_validator(mode="after")
    def _one_source(self) -> TrainJobCreate:
        if (self.dataset_id is None) == (self.augment_job_id is None):
            raise ValueError("give either 'dataset_id' or 'augment_job_id', not both")
        return self


# A closed-loop episode takes about 5-20 s on a CPU worker (simulation plus DP3 inference): 200 of them
# fit the default hour of DOCKANYWHERE_JOB_SOFT_TIME_LIMIT_S.
MAX_EVAL_DOCKS = 20
MAX_EVAL_EPISODES = 50
MAX_EVAL_RUNS = 200


class EvaluateJobCreate(BaseModel):
    """Evaluate a succeeded train job's checkpoint closed loop in ManiSkill at ``docks`` (world
    ``[x m, y m, yaw rad]`` base poses), ``episodes`` seeded scenes per dock from ``seed``."""

    model_config = ConfigDict(extra="forbid")
    checkpoint_job_id: Annotated[str, Field(min_length=1, max_length=64)]
    task: SimTask = "PickCube-v1"
    docks: Annotated[list[tuple[Number, Number, Number]], Field(min_length=1, max_length=MAX_EVAL_DOCKS)]
    episodes: Annotated[int, Field(ge=1, le=MAX_EVAL_EPISODES), NO_TEXT] = 10
    seed: Annotated[int, Field(ge=0, le=2**31 - 1), NO_TEXT] = 0

    @model_validator(mode="after")
    def _cpu_sized(self) -> EvaluateJobCreate:
        total = len(self.docks) * self.episodes
        if total > MAX_EVAL_RUNS:
            raise ValueError(
                f"episodes: {len(self.docks)} docks x {self.episodes} episodes is {total} closed-loop "
                f"runs; at most {MAX_EVAL_RUNS} fit one job's time limit on a CPU worker"
            )
        return self


class AugmentJobResult(AugmentSummary):
    """A succeeded augment job: its report's summary (``core.report``) and the artifacts to download."""

    artifacts: list[str]


class JobAccepted(BaseModel):
    id: str
    state: JobState


class JobPublic(BaseModel):
    id: str
    kind: JobKind
    state: JobState
    progress: float = Field(ge=0, le=1)
    stage: str
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    params: dict[str, Any]
    #: an augment job's is an AugmentJobResult; a train or evaluate job's names its own numbers
    result: AugmentJobResult | dict[str, Any] | None


class JobList(BaseModel):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int


class ArtifactPublic(BaseModel):
    name: str
    size_bytes: int
    media_type: str
    href: str = Field(description="download path on this API (redirects to a presigned URL on S3)")


class ArtifactList(BaseModel):
    items: list[ArtifactPublic]
