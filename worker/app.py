"""The one Celery app of the workers: ``celery -A dockanywhere.worker.app worker -Q augment,train,sim``.

Configured from the same settings and :func:`service.queue.celery_config` as the
API's client, so routing and delivery guarantees are defined once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

from celery.signals import worker_ready, worker_shutdown
from dockanywhere.core.atomic import write_text_atomic
from dockanywhere.service.queue import make_celery
from dockanywhere.service.settings import get_settings

app = make_celery(get_settings(), "dockanywhere-worker")
app.conf.include = ["dockanywhere.worker.tasks"]
# `dockanywhere serve` sets this for the worker it starts: the pid whose death ends the worker
PARENT_ENV = "DOCKANYWHERE_WORKER_PARENT_PID"
PARENT_POLL_S = 0.5


def _end_with_parent(parent: int, grace_s: float) -> None:
    """Once ``parent`` is gone, give the running task ``grace_s``, then SIGKILL this worker's process group.

    The kernel's parent-death signal (SIGTERM) starts Celery's warm shutdown, which waits for the task:
    up to an hour for a train step, all the while writing for a ``serve`` that no longer exists. The
    killed task was never acknowledged; its step goes stale and the next ``serve``'s reaper sends it again.
    """
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    time.sleep(grace_s)
    os.killpg(os.getpgrp(), signal.SIGKILL)


@worker_ready.connect
def _announce_ready(**_) -> None:
    """Create the ready file ``dockanywhere serve`` asked for: the tasks (and the engine they import)
    are loaded and the pool consumes, so a job queued now starts at once."""
    settings = get_settings()
    parent = os.environ.get(PARENT_ENV)
    if parent:
        threading.Thread(
            target=_end_with_parent, args=(int(parent), settings.embedded_worker_grace_s), daemon=True
        ).start()
    if settings.worker_ready_file is not None:
        write_text_atomic(settings.worker_ready_file, str(os.getpid()))


@worker_shutdown.connect
def _withdraw_ready(**_) -> None:
    path = get_settings().worker_ready_file
    if path is not None:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
