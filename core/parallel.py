"""Run one function over source episodes on a pool of processes; results return in episode order.

Each source episode is independent (docks are sampled with (seed, episode),
planning and IK are seeded per call), so a pool gives exactly the dataset a
single process gives. The pool is forked before the writer thread starts and
after the robot model is cached, so children inherit the parsed URDF and the
opened source instead of rebuilding them: the function is handed to the
children by the fork, never pickled. A child returns one source episode's
accepted episodes at a time: memory is bounded by (workers + 1) x docks per
source episode, not by the dataset's size.

This module knows nothing of the augmentation (the pipeline passes it the
function), so the two do not import each other.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from multiprocessing.pool import Pool
from typing import Any

_STATE: dict[str, Callable[[int], Any]] = {}


def _init(run: Callable[[int], Any]) -> None:
    _STATE["run"] = run


def run_in_child(index: int) -> Any:
    """The pool's function applied to source episode ``index``, in a pool process."""
    return _STATE["run"](index)


def open_pool(run: Callable[[int], Any], workers: int) -> Pool:
    """A forked pool whose processes hold ``run``; map :func:`run_in_child` over source episode
    indices with it."""
    return mp.get_context("fork").Pool(workers, initializer=_init, initargs=(run,))
