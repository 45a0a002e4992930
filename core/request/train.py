"""The training request: DP3 preset and budget, shared by ``dockanywhere train``, ``submit-train`` and
``POST /v1/jobs/train``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from .fields import NO_TEXT, Seed


class TrainRequest(BaseModel):
    """How DP3 is trained; what it is trained on is named by the caller (a path or a job's inputs)."""

    model_config = ConfigDict(extra="forbid")
    preset: Literal["dp3", "simple_dp3"] = Field(
        "simple_dp3", description="dp3: the paper's model; simple_dp3: DP3's lighter variant"
    )
    epochs: Annotated[int, Field(ge=1, le=100_000), NO_TEXT] = Field(100, description="passes over the dataset")
    batch_size: Annotated[int, Field(ge=1, le=4096), NO_TEXT] = Field(128, description="windows per step (DP3: 128)")
    num_points: Annotated[int, Field(ge=16, le=100_000), NO_TEXT] | None = Field(
        None, description="subsample each frame's cloud to this many points (default: as stored)"
    )
    seed: Seed = Field(0, description="seed of initialisation, batching and noise")
