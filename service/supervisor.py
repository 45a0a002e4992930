"""The worker that ``serve`` runs beside the API on one machine, kept alive.

On the one-machine stack it is the only worker: if it died (the kernel's OOM killer, a crash in a
native library) every later job would wait for good. The supervisor starts it again, with a growing
pause when it keeps dying right after start; the steps it held go stale and the reaper sends them again.
"""

from __future__ import annotations

import logging
import os
import subprocess
import threading
import time
from collections.abc import Callable, Sequence

log = logging.getLogger(__name__)

MIN_PAUSE_S = 1.0
MAX_PAUSE_S = 60.0
HEALTHY_AFTER_S = 60.0  # a worker that ran this long before dying is restarted at once


class WorkerSupervisor:
    """Runs ``command`` in a child process and starts it again whenever it exits, until :meth:`stop`."""

    def __init__(
        self,
        command: Sequence[str],
        env: dict[str, str],
        preexec_fn: Callable[[], None] | None = None,
        on_exit: Callable[[], None] | None = None,
    ) -> None:
        self.command = list(command)
        self.env = env
        self.preexec_fn = preexec_fn
        self.on_exit = on_exit
        self.restarts = 0
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._thread = threading.Thread(target=self._watch, name="dockanywhere-worker-supervisor", daemon=True)

    @property
    def pid(self) -> int | None:
        with self._lock:
            return self._proc.pid if self._proc is not None else None

    def start(self) -> WorkerSupervisor:
        self._spawn()
        self._thread.start()
        return self

    def _spawn(self) -> None:
        with self._lock:
            if not self._stopping.is_set():
                self._proc = subprocess.Popen(self.command, env=self.env, preexec_fn=self.preexec_fn)  # noqa: PLW1509

    def _watch(self) -> None:
        pause = MIN_PAUSE_S
        while not self._stopping.is_set():
            started = time.monotonic()
            proc = self._proc
            assert proc is not None
            rc = proc.wait()
            if self.on_exit is not None:
                self.on_exit()
            if self._stopping.is_set():
                return
            pause = MIN_PAUSE_S if time.monotonic() - started > HEALTHY_AFTER_S else min(2 * pause, MAX_PAUSE_S)
            log.warning("the worker (pid %d) exited with %s; starting another in %.0f s", proc.pid, rc, pause)
            if self._stopping.wait(pause):
                return
            self.restarts += 1
            self._spawn()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the worker (SIGTERM: it finishes or gives back its task) and the watching."""
        self._stopping.set()
        with self._lock:
            proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, 9)
                proc.wait()
        self._thread.join(timeout=5)
