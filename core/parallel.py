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
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

_STATE: dict[str, Any] = {}


def run_source_episode(source, index: int, cfg, robot, timer, *, on_result: Callable | None = None,
                       on_summary: Callable | None = None) -> tuple[dict, list]:
    """Augment one source episode.

    Results (``Accepted`` episodes and refusal dicts) go to ``on_result`` as they
    are made, or are collected and returned; the summary (``wall_ms`` added at the
    end) goes to ``on_summary`` before the first result.
    """
    from .pipeline import EpisodeAugmenter, _r

    t0 = time.perf_counter()
    aug = EpisodeAugmenter(source, index, cfg, robot, timer)
    summary = aug.parsed.summary() | {
        "dock": _r(aug.source_dock), "env_seed": aug.episode.env_seed,
        "stages_ms": {k: round(v * 1000, 3) for k, v in aug.setup_s.items()}}
    if on_summary is not None:
        on_summary(summary)
    results: list = []
    aug.run(on_result or results.append)
    summary["wall_ms"] = round((time.perf_counter() - t0) * 1000, 3)
    return summary, results


def _init(source, cfg, robot) -> None:
    _STATE.update(source=source, cfg=cfg, robot=robot)


def _child(index: int) -> tuple[dict, list, dict[str, float]]:
    from .pipeline import Timer

    timer = Timer()
    summary, results = run_source_episode(_STATE["source"], index, _STATE["cfg"], _STATE["robot"], timer)
    return summary, results, dict(timer.total)


def pooled_results(source, cfg, robot, indices: Sequence[int], workers: int) -> Iterator[tuple[dict, list, dict]]:
    """``(summary, results, stage seconds)`` per source episode, in the order of ``indices``."""
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_init, initargs=(source, cfg, robot)) as pool:
        yield from pool.imap(_child, indices)
