"""An augment job in three steps: start (fan out), one part per source episode, assemble.

start: queue one part per selected source episode (no waiting on subtasks).
part: augment that episode (``cfg.episodes = (i,)``), with ``validate: sim`` keep
only its outputs that succeed in the simulator, upload the part dataset and its
report; the part that completes the set queues assemble.
assemble: merge the parts in order (``core.merge``: equal to one whole run),
draw the dock map and the first episodes' viewers (``worker/jobs/viewer.py``), upload
them, ``dataset.zarr.zip``, ``dock_map.png`` and, last, ``report.json``; mark the job succeeded.

Every step is idempotent (:mod:`..steps`): outputs go to fixed keys, whole or
not at all (``ObjectStore`` writes are atomic), and a step whose output exists
only re-announces it. A redelivered message therefore rewrites nothing new, and
a part computed once is never computed again: it waits in the worker's cache
until its upload succeeds.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable
from pathlib import Path

from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.augment import augment, augment_validated
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.merge import merge_parts
from dockanywhere.core.report import parse_report
from dockanywhere.core.request import AugmentRequest
from dockanywhere.core.viz.dock_map import plot_dock_map
from dockanywhere.service import keys
from dockanywhere.service.queue import (
    STEP_ASSEMBLE,
    STEP_START,
    TASK_AUGMENT_ASSEMBLE,
    TASK_AUGMENT_PART,
    part_step,
    step_part,
)
from dockanywhere.service.schemas.jobs import AugmentJobResult
from dockanywhere.service.uploads import zip_directory

from ..context import Throttle, WorkerContext, active_job, claim
from ..steps import Lease, leased, run_step
from .viewer import write_viewers

log = logging.getLogger(__name__)

ASSEMBLE_SHARE = 0.05  # of the progress bar
# of a validated part: replaying in state mode (~0.5 s an episode) is quick next to planning
AUGMENT_SHARE = 0.8


def _episodes(job) -> list[int]:
    """Source episodes of the job in order; part i works on the i-th."""
    chosen = job.params["request"].get("episodes")
    return list(chosen) if chosen else list(range(job.parts_total))


def start(ctx: WorkerContext, job_id: str, send) -> int:
    """Mark the job running and queue its parts that are not done yet; returns how many were queued."""
    job = active_job(ctx, job_id)
    with leased(ctx, job_id, STEP_START):
        claim(ctx, job_id)
        done = ctx.records.parts_done(job_id)
        todo = [p for p in range(job.parts_total) if p not in done]
        ctx.records.update_progress(job_id, len(done) / job.parts_total * (1 - ASSEMBLE_SHARE), "augment")
        for p in todo:
            send(TASK_AUGMENT_PART, job_id, p)
        if not todo:
            send(TASK_AUGMENT_ASSEMBLE, job_id)
    return len(todo)


def _part_progress(
    ctx: WorkerContext, job, part: int, lease: Lease, share: tuple[float, float] = (0.0, 1.0)
) -> Throttle:
    """The core's progress within one part, as the job's overall progress: the parts done, plus what
    every live part did so far (each heartbeats its own fraction); ``share``: the (start, end) of this
    step within the part (augmentation, then validation)."""
    lo, hi = share
    mine = part_step(part)

    def report(fraction: float, stage: str) -> bool:
        lease.progress = lo + fraction * (hi - lo)
        done = ctx.records.parts_done(job.id)
        others = sum(
            f
            for s, f in ctx.records.live_steps(job.id, ctx.settings.heartbeat_stale_s).items()
            if s != mine and (p := step_part(s)) is not None and p not in done
        )
        overall = (len(done - {part}) + others + lease.progress) / job.parts_total * (1 - ASSEMBLE_SHARE)
        return ctx.records.update_progress(job.id, overall, f"{stage} part {part + 1}/{job.parts_total}")

    return Throttle(report, job.id, lease)


def run_part(ctx: WorkerContext, job_id: str, part: int, send) -> bool:
    """Augment one source episode (and, with ``validate: sim``, keep the outputs that succeed in the
    simulator); returns True when this part was computed (False: its stored result was reused)."""
    job = active_job(ctx, job_id)
    computed = run_step(
        ctx,
        job_id,
        part_step(part),
        done=lambda: ctx.store.exists(keys.part_report(job_id, part)),
        compute=lambda lease: _publish_part(ctx, job, part, lease),
    )
    if ctx.records.complete_part(job_id, part) >= job.parts_total:
        send(TASK_AUGMENT_ASSEMBLE, job_id)
    return computed


def part_cache(job_id: str, part: int | None = None) -> str:
    """The worker-cache folder of a job's computed parts (or of one part) not yet in the store."""
    return f"parts/{job_id}" if part is None else f"parts/{job_id}/{part:05d}"


def _publish_part(ctx: WorkerContext, job, part: int, lease: Lease) -> None:
    """Compute the part into the worker's cache (once), then upload it, its report last. A store outage
    during the upload retries the upload only: the computed part waits in the cache."""
    folder = ctx.cached(part_cache(job.id, part), lambda stage: _compute_part(ctx, job, part, lease, stage))
    if (folder / "part.zip").exists():
        ctx.store.put_file(keys.part_dataset(job.id, part), folder / "part.zip")
    ctx.store.put_file(keys.part_report(job.id, part), folder / "report.json")
    shutil.rmtree(folder, ignore_errors=True)


def _compute_part(ctx: WorkerContext, job, part: int, lease: Lease, stage: Path) -> None:
    src_path, desc = ctx.source_dataset(job.params["dataset_id"])
    source = open_dataset(src_path, desc, **ctx.dataset_limits)
    request = AugmentRequest.model_validate(job.params["request"] | {"episodes": [_episodes(job)[part]]})
    cfg = request.to_config()
    validation = request.validation(src_path)
    stage.mkdir(parents=True)
    with ctx.scratch() as tmp:
        out = Path(tmp) / "part.zarr"
        if validation is None:
            whole = _part_progress(ctx, job, part, lease)
            report = augment(source, out, cfg, progress=False, allow_empty=True, on_progress=whole)
        else:
            # each part replays its own episodes, so the workers validate in parallel and assemble merges
            split = _validated_progress(ctx, job, part, lease)
            report = augment_validated(
                source, out, cfg, validation.task, progress=False, allow_empty=True, on_progress=split
            )
        if report.output is not None:
            zip_directory(out, stage / "part.zip")
    write_json_atomic(stage / "report.json", report.to_json())
    log.info("job %s: augmented part %d", job.id, part)


def _validated_progress(ctx: WorkerContext, job, part: int, lease: Lease) -> Callable[[float, str], None]:
    """A validated part's progress: its augmentation the first ``AUGMENT_SHARE`` of the part, the replay
    in the simulator (stage ``"simulate"``) the rest."""
    augmenting = _part_progress(ctx, job, part, lease, (0.0, AUGMENT_SHARE))
    replaying = _part_progress(ctx, job, part, lease, (AUGMENT_SHARE, 1.0))
    return lambda fraction, stage: (replaying if stage == "simulate" else augmenting)(fraction, stage)


def _read_json(ctx: WorkerContext, key: str) -> dict:
    with ctx.store.open_read(key) as f:
        return json.loads(f.read())


def _artifacts(job) -> list[str]:
    extra = [keys.ARTIFACT_LEROBOT] if (job.params["request"].get("options") or {}).get("export") == "lerobot" else []
    return [*keys.AUGMENT_ARTIFACTS[:-1], *extra, keys.ARTIFACT_REPORT]  # report.json last


def _result(report: dict, job) -> dict:
    summary = parse_report(report).summary()
    return AugmentJobResult(**summary.model_dump(), artifacts=_artifacts(job)).model_dump(mode="json")


def assemble(ctx: WorkerContext, job_id: str) -> dict:
    """Merge the parts and publish the artifacts (unless they are stored already); mark the job
    succeeded and return its result."""
    job = active_job(ctx, job_id)
    report_key = keys.artifact(job_id, keys.ARTIFACT_REPORT)
    run_step(
        ctx, job_id, STEP_ASSEMBLE, done=lambda: ctx.store.exists(report_key), compute=lambda lease: _merge(ctx, job)
    )
    ctx.store.delete_prefix(keys.parts_prefix(job_id))
    result = _result(_read_json(ctx, report_key), job)
    ctx.records.mark_succeeded(job_id, result)
    return result


def _merge(ctx: WorkerContext, job) -> None:
    ctx.records.update_progress(job.id, 1 - ASSEMBLE_SHARE, "assemble")
    with ctx.scratch() as tmp:
        tmp = Path(tmp)
        parts = []
        for p in range(job.parts_total):
            report = parse_report(_read_json(ctx, keys.part_report(job.id, p)))
            path = None
            if report.output is not None:
                path = ctx.download_zip(keys.part_dataset(job.id, p), tmp / f"p{p}.zarr", zarr_group=True)
            parts.append((path, report))
        merged = parse_report(merge_parts(parts, tmp / "dataset.zarr")).model_copy(
            # the client's names for them, not this worker's paths
            update={"source": f"dataset {job.params['dataset_id']}", "output": keys.ARTIFACT_DATASET}
        )
        zip_directory(tmp / "dataset.zarr", tmp / keys.ARTIFACT_DATASET)
        plot_dock_map(merged, tmp / keys.ARTIFACT_DOCK_MAP)
        write_json_atomic(tmp / keys.ARTIFACT_REPORT, merged.to_json(), indent=1)
        viewers = write_viewers(ctx, job, tmp / "dataset.zarr", merged, tmp)
        if keys.ARTIFACT_LEROBOT in _artifacts(job):
            from dockanywhere.core.formats.lerobot import export_lerobot

            export_lerobot(tmp / "dataset.zarr", tmp / "lerobot", repo_id=f"local/{job.id}", progress=False)
            zip_directory(tmp / "lerobot", tmp / keys.ARTIFACT_LEROBOT)
        for name in (*viewers, *_artifacts(job)):  # report.json last: it marks the set complete
            ctx.store.put_file(keys.artifact(job.id, name), tmp / name)
