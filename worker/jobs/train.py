"""A train job: DP3 on an uploaded dataset or on an augment job's output.

Artifacts: ``checkpoint.zip`` (the last checkpoint: safetensors + JSON, no
pickle), ``loss.png`` and, last, ``run.json``. The run folder lives in the
worker's cache under the job id, so a redelivered job resumes from its last
checkpoint instead of starting again (``train(resume=True)``).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from dockanywhere.core.training import train
from dockanywhere.service import keys
from dockanywhere.service.uploads import zip_directory

from ..context import Throttle, WorkerContext, active_job, claim

ARTIFACT_CHECKPOINT = "checkpoint.zip"
ARTIFACT_LOSS = "loss.png"
ARTIFACT_RUN = "run.json"
TRAIN_ARTIFACTS = (ARTIFACT_CHECKPOINT, ARTIFACT_LOSS, ARTIFACT_RUN)


def _training_data(ctx: WorkerContext, params: dict) -> tuple[Path, Path | None]:
    if params.get("dataset_id"):
        return ctx.source_dataset(params["dataset_id"])
    job_id = params["augment_job_id"]

    def build(stage: Path) -> None:
        stage.mkdir()
        ctx.download_zip(keys.artifact(job_id, keys.ARTIFACT_DATASET), stage / "dataset.zarr", zarr_group=True)

    return ctx.cached(f"augmented/{job_id}", build) / "dataset.zarr", None


def run(ctx: WorkerContext, job_id: str) -> dict:
    """Train, upload the artifacts, mark the job succeeded; returns its result."""
    job = active_job(ctx, job_id)
    run_key = keys.artifact(job_id, ARTIFACT_RUN)
    if not ctx.store.exists(run_key):
        claim(ctx, job_id)
        p = job.params
        data, describe = _training_data(ctx, p)
        run_dir = ctx.cache_dir / "runs" / job_id
        progress = Throttle(lambda f, stage: ctx.records.update_progress(job_id, 0.98 * f, f"train: {stage}"), job_id)
        result = train(data, run_dir, preset=p["preset"], epochs=p["epochs"], batch_size=p["batch_size"],
                       device="auto", seed=p["seed"], describe=describe, progress=False, on_progress=progress,
                       resume=True, num_points=p.get("num_points"))
        with ctx.scratch() as tmp:
            tmp = Path(tmp)
            ckpt = tmp / "checkpoint"
            shutil.copytree(result.checkpoint, ckpt)
            shutil.copy2(run_dir / ARTIFACT_RUN, ckpt / ARTIFACT_RUN)
            zip_directory(ckpt, tmp / ARTIFACT_CHECKPOINT)
            ctx.store.put_file(keys.artifact(job_id, ARTIFACT_CHECKPOINT), tmp / ARTIFACT_CHECKPOINT)
            ctx.store.put_file(keys.artifact(job_id, ARTIFACT_LOSS), run_dir / ARTIFACT_LOSS)
            ctx.store.put_file(run_key, run_dir / ARTIFACT_RUN)
        shutil.rmtree(run_dir, ignore_errors=True)
        outcome = {"epochs": result.epochs, "steps": result.global_step, "samples_per_s": result.samples_per_s,
                   "final_train_loss": result.final_train_loss, "artifacts": list(TRAIN_ARTIFACTS)}
        ctx.records.mark_succeeded(job_id, outcome)
        return outcome
    return {}
