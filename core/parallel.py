"""Run one function over source episodes on a pool of processes; results return in episode order.

Each source episode is independent (docks are sampled with (seed, episode),
planning and IK are seeded per call), so a pool gives exactly the dataset a
single process gives. The pool is forked before the writer thread starts and
after the robot model is cached, so children inherit the parsed URDF and the
opened source instead of rebuilding them: the function is handed to the
children by the fork, never pickled. At most ``workers + 1`` source episodes
are in flight, so memory is bounded by that many episodes' accepted outputs,
however slow the consumer is.

A child that dies (the OOM killer, a crash in a native library) stops the run
with :class:`WorkerDied` naming the episode, instead of leaving the consumer
waiting for a result that never comes.

This module knows nothing of the augmentation (:mod:`.augment.run` passes it the
function), so the two do not import each other.
"""

from __future__ import annotations

import multiprocessing as mp
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

_STATE: dict[str, Callable[[int], Any]] = {}


class WorkerDied(RuntimeError):
    """A pool process ended without returning its source episode's result."""


def _init(run: Callable[[int], Any]) -> None:
    _STATE["run"] = run


def _run_in_child(index: int) -> Any:
    return _STATE["run"](index)


class OrderedPool:
    """``run`` over ``indices`` in forked processes; iterate for the results in the order of ``indices``.

    The processes are forked here, in the constructor (call it before starting any thread); use it
    as a context manager so that they are stopped when the consumer stops early.
    """

    def __init__(self, run: Callable[[int], Any], indices: Sequence[int], workers: int) -> None:
        self._executor = ProcessPoolExecutor(
            workers, mp_context=mp.get_context("fork"), initializer=_init, initargs=(run,)
        )
        self._todo = deque(indices)
        self._window = workers + 1
        self._flight: deque[tuple[int, Future]] = deque()
        self._fill()

    def _fill(self) -> None:
        while self._todo and len(self._flight) < self._window:
            i = self._todo.popleft()
            self._flight.append((i, self._executor.submit(_run_in_child, i)))

    def __iter__(self) -> Iterator[Any]:
        while self._flight:
            i, future = self._flight.popleft()
            try:
                result = future.result()
            except BrokenProcessPool:
                raise WorkerDied(
                    f"a worker process died while augmenting source episode {i} (killed, or out of memory?)"
                ) from None
            self._fill()
            yield result

    def close(self) -> None:
        """Stop the processes now; results not yet taken are dropped."""
        for _, future in self._flight:
            future.cancel()
        for proc in list(getattr(self._executor, "_processes", {}).values()):
            proc.terminate()
        self._executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> OrderedPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
