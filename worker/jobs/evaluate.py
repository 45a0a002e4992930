"""An evaluate job: a train job's DP3 checkpoint, closed loop in ManiSkill at the given docks.

Artifacts: ``viewer/rollout.html`` (the episode viewer of the first evaluated rollout, as the
policy saw and drove it) and, last, ``results.json`` (the success table: per dock, overall, the
seeds used). Progress is reported after every episode, and a cancel stops the job at the next one.
"""

from __future__ import annotations

import json
from pathlib import Path

from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.service import keys
from dockanywhere.service.queue import STEP_RUN

from ..context import Throttle, WorkerContext, active_job, claim
from ..steps import Lease, run_step

LOAD_SHARE = 0.1  # of the progress bar: loading the policy and the simulator


def _checkpoint(ctx: WorkerContext, train_job_id: str) -> Path:
    """The train job's unpacked checkpoint, cached."""
    key = keys.artifact(train_job_id, keys.ARTIFACT_CHECKPOINT)

    def build(stage: Path) -> None:
        ctx.download_zip(key, stage, zarr_group=False)

    return ctx.cached(f"checkpoints/{train_job_id}", build)


def _compute(ctx: WorkerContext, job, lease: Lease) -> None:
    from dockanywhere.core.sim.dp3_policy import dp3_factory  # the simulator loads only for evaluate jobs
    from dockanywhere.core.sim.evaluate import EvalPlan, ObsSpec, evaluate
    from dockanywhere.core.viz.episode_view import view_episode

    claim(ctx, job.id)
    p = job.params
    ctx.records.update_progress(job.id, 0.05, "loading the policy")
    factory, attrs, n = dp3_factory(_checkpoint(ctx, p["checkpoint_job_id"]), device="cpu")

    def report(fraction: float, stage: str) -> bool:
        lease.progress = fraction
        return ctx.records.update_progress(job.id, LOAD_SHARE + (1 - LOAD_SHARE) * fraction, stage)

    throttle = Throttle(report, job.id, lease)
    throttle(0.0, f"evaluating at {len(p['docks'])} docks")

    def on_episode(done: int, total: int) -> None:
        throttle(done / total, f"episode {done}/{total}")

    with ctx.scratch() as tmp:
        tmp = Path(tmp)
        table = evaluate(
            factory,
            EvalPlan.at_docks(p["task"], p["docks"], p["episodes"], p["seed"]),
            ObsSpec(attrs, num_points=n),
            on_episode=on_episode,
            record_rollout=tmp / "rollout.zarr",
        )
        view_episode(tmp / "rollout.zarr", 0, tmp / "rollout.html")
        ctx.store.put_file(keys.artifact(job.id, keys.VIEWER_ROLLOUT), tmp / "rollout.html")
        # the rollout's path is a scratch folder of the worker's
        results = table.model_dump(mode="json", exclude={"rollout": {"path"}})
        write_json_atomic(tmp / keys.ARTIFACT_RESULTS, results, indent=1)
        # results.json last: it marks the set complete
        ctx.store.put_file(keys.artifact(job.id, keys.ARTIFACT_RESULTS), tmp / keys.ARTIFACT_RESULTS)


def run(ctx: WorkerContext, job_id: str) -> dict:
    """Evaluate (unless the results are stored), mark the job succeeded; returns its result."""
    job = active_job(ctx, job_id)
    key = keys.artifact(job_id, keys.ARTIFACT_RESULTS)
    run_step(ctx, job_id, STEP_RUN, done=lambda: ctx.store.exists(key), compute=lambda lease: _compute(ctx, job, lease))
    with ctx.store.open_read(key) as f:
        table = json.loads(f.read())
    result = {
        "overall": table["overall"],
        "seeds": table["seeds"],
        "artifacts": [keys.VIEWER_ROLLOUT, *keys.EVALUATE_ARTIFACTS],
    }
    ctx.records.mark_succeeded(job_id, result)
    return result
