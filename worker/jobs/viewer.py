"""Episode viewers of an augment job: ``viewer/episode_<i>.html`` artifacts (``core.viz``).

assemble writes them for the first ``settings.viewer_episodes`` output episodes; any other
episode's viewer is made by :func:`render` when the API is first asked for it. Both are
idempotent: a viewer that exists is left alone.
"""

from __future__ import annotations

import json
from pathlib import Path

from dockanywhere.core.report import AugmentReport
from dockanywhere.core.viz.episode_view import view_episode
from dockanywhere.service import keys
from dockanywhere.service.schemas.jobs import AugmentJobResult
from dockanywhere.service.vocabulary import JobKind, JobState

from ..context import WorkerContext


def write_viewers(ctx: WorkerContext, job, dataset: Path, report: AugmentReport, out_dir: Path) -> list[str]:
    """Write the viewers of the first ``settings.viewer_episodes`` episodes of ``dataset`` (the merged
    output, with its ``report``) under ``out_dir``; returns their artifact names."""
    src_path, desc = ctx.source_dataset(job.params["dataset_id"])
    names = []
    for i in range(min(ctx.settings.viewer_episodes, len(report.episodes))):
        name = keys.viewer_artifact(i)
        view_episode(dataset, i, out_dir / name, source=src_path, describe=desc, report=report)
        names.append(name)
    return names


def _augmented(ctx: WorkerContext, job_id: str) -> Path:
    """The job's output dataset, unpacked once into the worker's cache (shared with train jobs)."""

    def build(stage: Path) -> None:
        stage.mkdir()
        ctx.download_zip(keys.artifact(job_id, keys.ARTIFACT_DATASET), stage / "dataset.zarr", zarr_group=True)

    return ctx.cached(f"augmented/{job_id}", build) / "dataset.zarr"


def render(ctx: WorkerContext, job_id: str, episode: int) -> str | None:
    """Make ``viewer/episode_<episode>.html`` of a succeeded augment job if it is not there; returns its
    artifact name (None when the job is not a succeeded augment job or has no such episode)."""
    job = ctx.records.get_job_any(job_id)
    if job is None or job.kind != JobKind.AUGMENT or job.state != JobState.SUCCEEDED or job.result is None:
        return None
    if not 0 <= episode < AugmentJobResult.model_validate(job.result).episodes:
        return None
    name = keys.viewer_artifact(episode)
    key = keys.artifact(job_id, name)
    if ctx.store.exists(key):
        return name
    with ctx.store.open_read(keys.artifact(job_id, keys.ARTIFACT_REPORT)) as f:
        report = json.loads(f.read())
    src_path, desc = ctx.source_dataset(job.params["dataset_id"])
    with ctx.scratch() as tmp:
        out = Path(tmp) / "viewer.html"
        view_episode(_augmented(ctx, job_id), episode, out, source=src_path, describe=desc, report=report)
        ctx.store.put_file(key, out)
    return name
