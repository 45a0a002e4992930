"""The embedded broker: kombu's filesystem transport, safe for concurrent producers and consumers.

kombu's own filesystem transport creates a message file and then writes it, and its consumer takes a
file by moving it away without the writer's lock. A consumer that lists the folder between the two
reads an empty file, and the Celery worker stops with "Unrecoverable error: JSONDecodeError": on the
one-machine stack its only worker, so every later job stayed queued. Here:

- a message is written under a hidden temporary name and renamed into place (atomic in one folder),
  so a consumer only ever sees whole messages;
- a consumer claims a message by renaming it into ``claimed/`` beside the queue; exactly one rename
  wins, so two consumers never both run it;
- a file that does not parse as a message is moved to ``rejected/`` with a warning; the worker goes on.

Selected with the URL ``dockanywhere-fs://`` (see :func:`dockanywhere.service.queue.broker`).
"""

from __future__ import annotations

import functools
import logging
import os
import uuid
from pathlib import Path
from queue import Empty
from time import monotonic
from typing import Any

from dockanywhere.core.atomic import write_bytes_atomic
from kombu.transport import TRANSPORT_ALIASES, filesystem
from kombu.utils.json import dumps, loads

log = logging.getLogger(__name__)

SCHEME = "dockanywhere-fs"
CLAIMED = "claimed"
REJECTED = "rejected"


def message_name(queue: str) -> str:
    """A new message's file name: ordered by time of sending, unique, ending ``.{queue}.msg``."""
    return f"{round(monotonic() * 1000):015d}_{uuid.uuid4()}.{queue}.msg"


def is_message_of(filename: str, queue: str) -> bool:
    return filename.partition(".")[2] == f"{queue}.msg"


class Channel(filesystem.Channel):
    # kombu's two base classes disagree on this signature; this is the filesystem channel's
    def _put(self, queue: str, payload: Any, **kwargs: Any) -> None:  # type: ignore[override]
        write_bytes_atomic(Path(self.data_folder_out) / message_name(queue), dumps(payload).encode())

    @functools.cached_property
    def _claimed(self) -> Path:
        claimed = Path(self.data_folder_in) / CLAIMED
        claimed.mkdir(exist_ok=True)
        return claimed

    def _get(self, queue: str, timeout: float | None = None) -> Any:
        folder, claimed = Path(self.data_folder_in), self._claimed
        for name in sorted(os.listdir(folder)):
            if not is_message_of(name, queue):
                continue
            mine = claimed / f"{os.getpid()}-{name}"
            try:
                os.rename(folder / name, mine)
            except FileNotFoundError:  # another consumer claimed it first
                continue
            payload = mine.read_bytes()
            try:
                message = loads(payload.decode())
            except ValueError:
                _reject(mine, folder / REJECTED)
                continue
            mine.unlink()
            return message
        raise Empty()


def _reject(path: Path, rejected: Path) -> None:
    rejected.mkdir(exist_ok=True)
    os.replace(path, rejected / path.name)
    log.warning("broker: %s is not a message; moved to %s", path.name, rejected)


class Transport(filesystem.Transport):
    Channel = Channel
    global_state = filesystem.virtual.BrokerState()
    driver_type = SCHEME
    driver_name = SCHEME


TRANSPORT_ALIASES[SCHEME] = f"{__name__}:Transport"
