"""Job resource schemas: the core's request models (``core.request``) plus what names the job's inputs."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from dockanywhere.core.report import AugmentSummary
from dockanywhere.core.request.augment import AugmentRequest
from dockanywhere.core.request.evaluate import EvaluateRequest
from dockanywhere.core.request.train import TrainRequest
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..vocabulary import JobKind, JobState


class AugmentJobCreate(AugmentRequest):
    """``docks`` (explicit world docks ``[x m, y m, yaw rad]``) or ``sample``, not both, on the uploaded
    dataset ``dataset_id``."""

    dataset_id: Annotated[str, Field(min_length=1, max_length=64)]


class TrainJobCreate(TrainRequest):
    """Train DP3 on an uploaded dataset (``dataset_id``) or an augment job's output (``augment_job_id``)."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"oneOf": [{"required": ["dataset_id"]}, {"required": ["augment_job_id"]}]}
    )
    dataset_id: Annotated[str, Field(min_length=1, max_length=64)] = None  # type: ignore[assignment]
    augment_job_id: Annotated[str, Field(min_length=1, max_length=64)] = None  # type: ignore[assignment]

    @model_validator(mode="after")
    def _one_source(self) -> TrainJobCreate:
        if (self.dataset_id is None) == (self.augment_job_id is None):
            raise ValueError("give either 'dataset_id' or 'augment_job_id', not both")
        return self


class EvaluateJobCreate(EvaluateRequest):
    """Evaluate a succeeded train job's checkpoint closed loop in ManiSkill at ``docks`` (world
    ``[x m, y m, yaw rad]`` base poses), ``episodes`` seeded scenes per dock from ``seed``."""

    checkpoint_job_id: Annotated[str, Field(min_length=1, max_length=64)]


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
