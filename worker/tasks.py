"""Thin Celery tasks: ids in, one step of ``worker.jobs`` out.

Errors are sorted once, in :func:`_run_step`:
- a transient storage error is retried with backoff (the only retry); the step's computed
  result waits in the worker's cache, so a retry only uploads it;
- a cancelled or already finished job ends the task quietly and removes its parts;
- a step another live worker holds ends the task quietly (the reaper re-sends it if that worker dies);
- a broker that cannot take the next step's message ends the task quietly (the reaper sends it);
- a user error (bad data, impossible request) fails the job with its one-line message;
- anything else fails the job as an internal error and is re-raised for the logs.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
from collections.abc import Callable
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from dockanywhere.core.dataset import DatasetError
from dockanywhere.core.errors import AugmentError
from dockanywhere.service import keys
from dockanywhere.service.queue import (
    ROUTES,
    TASK_AUGMENT_ASSEMBLE,
    TASK_AUGMENT_PART,
    TASK_AUGMENT_START,
    TASK_EVALUATE,
    TASK_INSPECT,
    TASK_TRAIN,
    TASK_VIEWER,
)
from dockanywhere.service.storage import StorageError, TransientStorageError
from dockanywhere.service.uploads import UploadError
from kombu.exceptions import OperationalError as BrokerError

from .app import app
from .context import DatasetGone, JobCancelled, get_context
from .jobs import augment as augment_job
from .jobs import evaluate as evaluate_job
from .jobs import inspect as inspect_job
from .jobs import train as train_job
from .jobs import viewer as viewer_job
from .steps import StepBusy

log = logging.getLogger(__name__)
# with the backoff below: about 10 minutes of storage outage before the job fails
MAX_RETRIES = 24
USER_ERRORS = (AugmentError, DatasetError, UploadError, ValueError)


def _send(task: str, *args: Any) -> None:
    app.send_task(task, args=list(args), queue=ROUTES[task])


def _backoff(retries: int) -> float:
    return min(2.0**retries, 30.0)


def _run_step(task, job_id: str, step: Callable[[], Any]) -> Any:
    ctx = get_context()
    try:
        return step()
    except JobCancelled as e:
        log.info("job %s: %s", job_id, e)
        _drop_parts(ctx, job_id)
    except StepBusy as e:
        log.info("job %s: %s; this message is dropped", job_id, e)
    except BrokerError as e:  # the step's work is stored; the reaper sends the next step once the job idles
        log.warning("job %s: could not queue its next step (%s); the reaper will", job_id, e)
    except TransientStorageError as e:
        if task.request.retries >= MAX_RETRIES:
            ctx.records.mark_failed(job_id, f"storage unavailable after {MAX_RETRIES} retries: {e}")
            return None
        # progress never goes back, so 0 keeps what the job reached and only the stage changes
        ctx.records.update_progress(job_id, 0.0, f"waiting for storage (retry {task.request.retries + 1})")
        raise task.retry(countdown=_backoff(task.request.retries), exc=e) from None
    except SoftTimeLimitExceeded:
        ctx.records.mark_failed(
            job_id, f"time limit of {task.soft_time_limit or app.conf.task_soft_time_limit} s reached"
        )
    except USER_ERRORS as e:
        ctx.records.mark_failed(job_id, str(e).splitlines()[0] if str(e) else type(e).__name__)
    except Exception as e:
        ctx.records.mark_failed(job_id, f"internal error: {type(e).__name__}: {e}")
        raise
    return None


def _drop_parts(ctx, job_id: str) -> None:
    """A stopped job keeps no parts: neither in the store nor in this worker's cache."""
    shutil.rmtree(ctx.cache_dir / augment_job.part_cache(job_id), ignore_errors=True)
    with contextlib.suppress(StorageError):
        ctx.store.delete_prefix(keys.parts_prefix(job_id))


@app.task(name=TASK_AUGMENT_START, bind=True, max_retries=MAX_RETRIES)
def augment_start(self, job_id: str) -> Any:
    return _run_step(self, job_id, lambda: augment_job.start(get_context(), job_id, _send))


@app.task(name=TASK_AUGMENT_PART, bind=True, max_retries=MAX_RETRIES)
def augment_part(self, job_id: str, part: int) -> Any:
    return _run_step(self, job_id, lambda: augment_job.run_part(get_context(), job_id, part, _send))


@app.task(name=TASK_AUGMENT_ASSEMBLE, bind=True, max_retries=MAX_RETRIES)
def augment_assemble(self, job_id: str) -> Any:
    return _run_step(self, job_id, lambda: augment_job.assemble(get_context(), job_id))


@app.task(name=TASK_TRAIN, bind=True, max_retries=MAX_RETRIES)
def train(self, job_id: str) -> Any:
    return _run_step(self, job_id, lambda: train_job.run(get_context(), job_id))


@app.task(name=TASK_EVALUATE, bind=True, max_retries=MAX_RETRIES)
def evaluate(self, job_id: str) -> Any:
    return _run_step(self, job_id, lambda: evaluate_job.run(get_context(), job_id))


@app.task(name=TASK_VIEWER, bind=True, max_retries=MAX_RETRIES)
def render_viewer(self, job_id: str, episode: int) -> Any:
    # The job has succeeded already: a failure here is logged, never recorded on the job.
    try:
        return viewer_job.render(get_context(), job_id, episode)
    except TransientStorageError as e:
        raise self.retry(countdown=_backoff(self.request.retries), exc=e) from None


@app.task(name=TASK_INSPECT, bind=True, max_retries=MAX_RETRIES)
def inspect_dataset(self, dataset_id: str) -> None:
    ctx = get_context()
    try:
        inspect_job.inspect(ctx, dataset_id)
    except DatasetGone as e:
        log.info("%s; its inspection is dropped", e)
    except TransientStorageError as e:
        raise self.retry(countdown=_backoff(self.request.retries), exc=e) from None
    except USER_ERRORS as e:
        ctx.records.set_dataset_inspect(dataset_id, {"error": str(e).splitlines()[0]}, "failed")
