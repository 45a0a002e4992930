"""A train job: DP3 on an uploaded dataset or on an augment job's output.

Artifacts: ``checkpoint.zip`` (the last checkpoint: safetensors + JSON, no
pickle), ``loss.png``, ``tensorboard.zip`` (the run's TensorBoard event files)
and, last, ``run.json``. The run folder lives in the
worker's cache under the job id, so a redelivered job resumes from its last
checkpoint instead of starting again (``train(resume=True)``). A job whose
``run.json`` is stored only reads it back and is marked succeeded.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.training import train
from dockanywhere.core.training.scalars import TENSORBOARD_DIR
from dockanywhere.service import keys
from dockanywhere.service.queue import STEP_RUN
from dockanywhere.service.uploads import zip_directory

from ..context import Throttle, WorkerContext, active_job, claim
from ..steps import Lease, run_step


def _training_data(ctx: WorkerContext, params: dict) -> tuple[Path, Path | None]:
    if params.get("dataset_id"):
        return ctx.source_dataset(params["dataset_id"])
    job_id = params["augment_job_id"]

    def build(stage: Path) -> None:
        stage.mkdir()
        ctx.download_zip(keys.artifact(job_id, keys.ARTIFACT_DATASET), stage / "dataset.zarr", zarr_group=True)

    return ctx.cached(f"augmented/{job_id}", build) / "dataset.zarr", None


def _public_run(run_file: Path, data: Path, params: dict, private: Path, out: Path) -> Path:
    """``run.json`` as a client may see it: the training data named by its id, and no other path of this
    worker (anything under ``private``) beyond its file name."""
    reference = (
        f"dataset {params['dataset_id']}" if params.get("dataset_id") else f"augment job {params['augment_job_id']}"
    )

    def scrub(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: scrub(v) for k, v in value.items()}
        if isinstance(value, list):
            return [scrub(v) for v in value]
        if isinstance(value, str) and value.startswith(str(private)):
            return reference if Path(value) == data else Path(value).name
        return value

    return write_json_atomic(out, scrub(json.loads(run_file.read_text())), indent=2)


def _compute(ctx: WorkerContext, job, lease: Lease) -> None:
    claim(ctx, job.id)
    p = job.params
    data, describe = _training_data(ctx, p)
    run_dir = ctx.cache_dir / "runs" / job.id

    def report(fraction: float, stage: str) -> bool:
        lease.progress = fraction
        return ctx.records.update_progress(job.id, 0.98 * fraction, f"train: {stage}")

    result = train(
        data,
        run_dir,
        preset=p["preset"],
        epochs=p["epochs"],
        batch_size=p["batch_size"],
        device="auto",
        seed=p["seed"],
        describe=describe,
        progress=False,
        on_progress=Throttle(report, job.id, lease),
        resume=True,
        num_points=p.get("num_points"),
    )
    with ctx.scratch() as tmp:
        tmp = Path(tmp)
        ckpt = tmp / "checkpoint"
        shutil.copytree(result.checkpoint, ckpt)
        for doc in ckpt.glob("*.json"):  # the checkpoint's own metadata names the data too
            _public_run(doc, data, p, ctx.settings.data_dir, doc)
        run_file = _public_run(run_dir / keys.ARTIFACT_RUN, data, p, ctx.settings.data_dir, tmp / keys.ARTIFACT_RUN)
        shutil.copy2(run_file, ckpt / keys.ARTIFACT_RUN)
        zip_directory(ckpt, tmp / keys.ARTIFACT_CHECKPOINT)
        result.tensorboard_dir.mkdir(parents=True, exist_ok=True)  # a run finished before it kept scalars
        zip_directory(result.tensorboard_dir, tmp / keys.ARTIFACT_TENSORBOARD, root=TENSORBOARD_DIR)
        ctx.store.put_file(keys.artifact(job.id, keys.ARTIFACT_CHECKPOINT), tmp / keys.ARTIFACT_CHECKPOINT)
        ctx.store.put_file(keys.artifact(job.id, keys.ARTIFACT_LOSS), run_dir / keys.ARTIFACT_LOSS)
        ctx.store.put_file(keys.artifact(job.id, keys.ARTIFACT_TENSORBOARD), tmp / keys.ARTIFACT_TENSORBOARD)
        ctx.store.put_file(keys.artifact(job.id, keys.ARTIFACT_RUN), run_file)  # last: the set is complete
    shutil.rmtree(run_dir, ignore_errors=True)


def outcome(run: dict) -> dict:
    """The job's result, from its stored ``run.json``."""
    training = run.get("metadata", {}).get("training", {})
    return {
        "epochs": training.get("epochs_done"),
        "steps": training.get("global_step"),
        "samples_per_s": training.get("samples_per_s"),
        "final_train_loss": training.get("final_train_loss"),
        "artifacts": list(keys.TRAIN_ARTIFACTS),
    }


def run(ctx: WorkerContext, job_id: str) -> dict:
    """Train (unless the artifacts are stored), mark the job succeeded; returns its result."""
    job = active_job(ctx, job_id)
    run_key = keys.artifact(job_id, keys.ARTIFACT_RUN)
    run_step(
        ctx, job_id, STEP_RUN, done=lambda: ctx.store.exists(run_key), compute=lambda lease: _compute(ctx, job, lease)
    )
    with ctx.store.open_read(run_key) as f:
        result = outcome(json.loads(f.read()))
    ctx.records.mark_succeeded(job_id, result)
    return result
