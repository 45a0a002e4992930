"""Parse an uploaded dataset once (segments, objects), for ``GET /v1/datasets/{id}``."""

from __future__ import annotations

from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.inspection import inspect_dataset

from ..context import WorkerContext


def inspect(ctx: WorkerContext, dataset_id: str) -> None:
    """Store what ``dockanywhere inspect`` shows in the dataset's record."""
    path, desc = ctx.source_dataset(dataset_id)
    info = inspect_dataset(open_dataset(path, desc, **ctx.dataset_limits))
    info.pop("path", None)  # a worker's cache path means nothing to the user
    ctx.records.set_dataset_inspect(dataset_id, info, "ready")
