"""Dataset resource schemas."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field


class DatasetSummary(BaseModel):
    """What the upload check found (the core reader validated every key)."""

    episodes: int
    frames: int
    points_per_frame: int
    channels: int
    episode_lengths: list[int]
    has_joint_pos: bool
    has_point_label: bool
    attrs: dict[str, Any] = Field(description="the dataset's `dockanywhere` attribute (contract v1)")


class DatasetPublic(BaseModel):
    id: str
    name: str
    created_at: datetime
    size_bytes: int
    summary: DatasetSummary
    inspect_state: Literal["pending", "running", "ready", "failed"]
    inspect: dict[str, Any] | None = Field(
        None, description="what `dockanywhere inspect` shows (segments, objects, docks) once parsed by a worker")


class DatasetList(BaseModel):
    items: list[DatasetPublic]
    total: int
    limit: int
    offset: int
