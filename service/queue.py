"""Task names, queues and the Celery configuration both the API and the workers use.

The API sends tasks *by name* (``send_task``) and never imports worker code; the
worker's Celery app is built from the same :func:`celery_config`, so the two
always agree on broker, routing and delivery guarantees.

Delivery: ``acks_late`` with ``task_reject_on_worker_lost`` and prefetch 1, so a
worker that dies mid-task leaves its message to be redelivered (on Redis after
``broker_visibility_timeout_s``); every task is idempotent, so a redelivery
rewrites the same artifacts. No result backend: job state lives in the records.

Brokers: ``DOCKANYWHERE_REDIS_URL`` when set (the distributed set-up); otherwise
a filesystem transport under ``{data_dir}/broker`` (:mod:`.embedded_broker`), an
embedded broker that lets one machine run the API and a worker with nothing else
installed (it removes a message when it is delivered, so it does not redeliver
after a crash: the reaper re-sends).
"""

from __future__ import annotations

import base64
import json
import logging
from pathlib import Path
from typing import Any

from celery import Celery

from . import embedded_broker
from .settings import Settings
from .vocabulary import JobKind

log = logging.getLogger(__name__)

QUEUE_AUGMENT = "augment"
QUEUE_TRAIN = "train"
QUEUE_SIM = "sim"
QUEUES = (QUEUE_AUGMENT, QUEUE_TRAIN, QUEUE_SIM)

TASK_INSPECT = "dockanywhere.datasets.inspect"
TASK_AUGMENT_START = "dockanywhere.augment.start"
TASK_AUGMENT_PART = "dockanywhere.augment.part"
TASK_AUGMENT_ASSEMBLE = "dockanywhere.augment.assemble"
TASK_TRAIN = "dockanywhere.train"
TASK_EVALUATE = "dockanywhere.evaluate"
TASK_VIEWER = "dockanywhere.viewer.render"  # an episode viewer asked for after the job (see worker/jobs/viewer.py)

# the task that starts a job of each kind
FIRST_TASK = {JobKind.AUGMENT: TASK_AUGMENT_START, JobKind.TRAIN: TASK_TRAIN, JobKind.EVALUATE: TASK_EVALUATE}

# Steps a worker leases (see worker.steps): a train or evaluate job is one step, an augment job a start,
# one step per part and an assemble.
STEP_RUN = "run"
STEP_START = "start"
STEP_ASSEMBLE = "assemble"
_PART = "part:"


def part_step(part: int) -> str:
    return f"{_PART}{part:05d}"


def step_part(step: str) -> int | None:
    """The part number of a part step, None for any other step."""
    return int(step[len(_PART) :]) if step.startswith(_PART) else None


def step_message(kind: str, job_id: str, step: str) -> tuple[str, tuple[Any, ...]]:
    """The task and arguments that (re)do ``step`` of a ``kind`` job."""
    part = step_part(step)
    if part is not None:
        return TASK_AUGMENT_PART, (job_id, part)
    if step == STEP_ASSEMBLE:
        return TASK_AUGMENT_ASSEMBLE, (job_id,)
    return FIRST_TASK[JobKind(kind)], (job_id,)


ROUTES = {
    TASK_INSPECT: QUEUE_AUGMENT,
    TASK_AUGMENT_START: QUEUE_AUGMENT,
    TASK_AUGMENT_PART: QUEUE_AUGMENT,
    TASK_AUGMENT_ASSEMBLE: QUEUE_AUGMENT,
    TASK_TRAIN: QUEUE_TRAIN,
    TASK_EVALUATE: QUEUE_SIM,
    TASK_VIEWER: QUEUE_AUGMENT,
}


def embedded_broker_dir(settings: Settings) -> Path:
    """Folder of the embedded (filesystem) broker."""
    return settings.data_dir / "broker"


def broker(settings: Settings) -> tuple[str, dict[str, Any]]:
    """Broker URL and transport options for these settings."""
    if settings.redis_url:
        return settings.redis_url, {"visibility_timeout": settings.broker_visibility_timeout_s}
    root = embedded_broker_dir(settings)
    for sub in ("queue", "control"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    return f"{embedded_broker.SCHEME}://", {
        "data_folder_in": str(root / "queue"),
        "data_folder_out": str(root / "queue"),
        "control_folder": str(root / "control"),
        "store_processed": False,
        # kombu's default (1 s) would idle a second before every step of a job's chain
        "polling_interval": 0.1,
    }


def celery_config(settings: Settings) -> dict[str, Any]:
    """The Celery settings shared by the API's client app and the worker app."""
    url, options = broker(settings)
    return {
        "broker_url": url,
        "broker_transport_options": options,
        "broker_connection_retry_on_startup": True,
        "broker_connection_timeout": 5,
        "task_routes": {name: {"queue": q} for name, q in ROUTES.items()},
        "task_default_queue": QUEUE_AUGMENT,
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "task_acks_on_failure_or_timeout": True,
        "worker_prefetch_multiplier": 1,
        "task_ignore_result": True,
        "task_soft_time_limit": settings.job_soft_time_limit_s,
        "task_time_limit": settings.job_soft_time_limit_s + 60,
        "task_serializer": "json",
        "accept_content": ["json"],
        "worker_hijack_root_logger": False,
    }


def make_celery(settings: Settings, name: str) -> Celery:
    """A Celery app configured for these settings (no tasks registered)."""
    app = Celery(name)
    app.conf.update(celery_config(settings))
    return app


class Dispatcher:
    """Sends tasks by name; the API's only link to the workers."""

    def __init__(self, settings: Settings) -> None:
        self.app = make_celery(settings, "dockanywhere-api")

    def send(self, task: str, *args: Any) -> None:
        """Queue ``task`` on its queue with JSON arguments (ids only)."""
        self.app.send_task(task, args=list(args), queue=ROUTES[task])

    def pending_jobs(self) -> set[str]:
        """Ids of the jobs that have a message in the broker: waiting in a queue, or delivered and not yet
        acknowledged. A job with none left, and no worker on it, lost its messages (a broker restart).
        Raises when the broker is unreachable."""
        with self.app.connection_for_read() as conn:
            conn.ensure_connection(max_retries=1, timeout=2.0)
            channel = conn.default_channel
            if hasattr(channel, "client") and hasattr(channel, "unacked_key"):
                payloads = _redis_payloads(channel)
            else:
                payloads = _filesystem_payloads(channel)
        return {job for job in map(_job_of, payloads) if job is not None}

    def ping(self, timeout_s: float = 2.0) -> None:
        """Raise if the broker cannot be reached within ``timeout_s``."""
        with self.app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout_s)


def _redis_payloads(channel) -> list[bytes]:
    client = channel.client
    out: list[bytes] = []
    for queue in QUEUES:
        for pri in channel.priority_steps:
            out.extend(client.lrange(channel._q_for_pri(queue, pri), 0, -1))  # noqa: SLF001
    for raw in client.hvals(channel.unacked_key):
        with_route = json.loads(raw)  # [payload, exchange, routing_key]
        out.append(json.dumps(with_route[0]).encode())
    return out


def _filesystem_payloads(channel) -> list[bytes]:
    folder = Path(channel.data_folder_in)
    out = []
    for path in folder.glob("*.msg"):
        try:
            out.append(path.read_bytes())
        except OSError:  # consumed meanwhile
            continue
    return out


def _job_of(payload: bytes) -> str | None:
    """The job id (first argument) of a Celery message, None for anything else."""
    try:
        message = json.loads(payload)
        body = message["body"]
        if message.get("properties", {}).get("body_encoding") == "base64":
            body = base64.b64decode(body)
        args = json.loads(body)[0]
        task = message.get("headers", {}).get("task")
    except (ValueError, KeyError, IndexError, TypeError):
        log.warning("a broker message that is not a task message was left alone")
        return None
    if task == TASK_INSPECT or not args or not isinstance(args[0], str):
        return None
    return args[0]
