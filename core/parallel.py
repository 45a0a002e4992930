"""Augment source episodes on a pool of processes; results return in episode order.

Each source episode is independent (docks are sampled with (seed, episode),
planning and IK are seeded per call), so a pool gives exactly the dataset a
single process gives. The pool is forked before the writer thread starts and
after the robot model is cached, so children inherit the parsed URDF and the
opened source instead of rebuilding them. A child returns one source episode's
accepted episodes at a time: memory is bounded by (workers + 1) x docks per
source episode, not by the dataset's size.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

_STATE: dict[str, Any] = {}


def _init(source, cfg, robot) -> None:
    _STATE.update(source=source, cfg=cfg, robot=robot)


def augment_in_child(index: int) -> tuple[dict, list, dict[str, float]]:
    """``(summary, results, stage seconds)`` of one source episode, in a pool process."""
    from .pipeline import Timer, run_source_episode

    timer = Timer()
    summary, results = run_source_episode(_STATE["source"], index, _STATE["cfg"], _STATE["robot"], timer)
    return summary, results, dict(timer.total)


def open_pool(source, cfg, robot, workers: int):
    """A forked pool whose processes hold ``source``, ``cfg`` and ``robot``; map
    :func:`augment_in_child` over source episode indices with it."""
    return mp.get_context("fork").Pool(workers, initializer=_init, initargs=(source, cfg, robot))
