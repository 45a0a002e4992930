"""Write episodes on a background thread while the caller makes the next one.

Compression (Blosc) and file writes release the GIL, so on a machine with a
spare core the writing of episode k overlaps the planning and synthesis of
episode k+1. The queue is bounded: memory holds at most ``max_pending``
episodes besides the writer's own chunk buffer, whatever the dataset's size.
An error in the writer thread is raised in the caller at its next call, and
the partial output is dropped exactly as :class:`DatasetWriter` drops it.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

from .writer import DatasetWriter

_STOP = object()


class BackgroundWriter:
    """Wraps a :class:`DatasetWriter`; same ``add_episode`` / ``close`` / ``abort``.

    ``write_seconds`` holds, per episode in order, the time the writer thread
    spent on it (it overlaps the caller's work, so it is not wall time).
    """

    def __init__(self, writer: DatasetWriter, max_pending: int = 2) -> None:
        self.writer = writer
        self.write_seconds: list[float] = []
        self._queue: queue.Queue = queue.Queue(maxsize=max_pending)
        self._error: BaseException | None = None
        self._closed = False
        self._handed = 0
        self._thread = threading.Thread(target=self._run, name="dataset-writer", daemon=True)
        self._thread.start()

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()

    @property
    def num_episodes(self) -> int:
        """Episodes handed over so far (written or waiting)."""
        return self._handed

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._error is not None:
                continue  # drain: the caller will see the error and abort
            args, kwargs = item
            t0 = time.perf_counter()
            try:
                self.writer.add_episode(*args, **kwargs)
            except BaseException as e:  # handed to the caller's thread
                self._error = e
            self.write_seconds.append(time.perf_counter() - t0)

    def _raise_pending(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def add_episode(self, *args: Any, **kwargs: Any) -> None:
        """Queue one episode (arguments as :meth:`DatasetWriter.add_episode`).

        The arrays must not be modified by the caller afterwards.
        """
        if self._closed:
            raise RuntimeError("writer: already closed")
        self._raise_pending()
        self._queue.put((args, kwargs))
        self._handed += 1

    def _join(self) -> None:
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()

    def close(self) -> None:
        """Wait for queued episodes, then close (publish) the dataset."""
        if self._closed:
            return
        self._closed = True
        try:
            self._join()
            self._raise_pending()
        except BaseException:
            self.writer.abort()
            raise
        self.writer.close()

    def abort(self) -> None:
        """Stop writing and drop everything; the final path is left untouched."""
        self._closed = True
        self._error = self._error or RuntimeError("aborted")
        self._join()
        self._error = None
        self.writer.abort()
