"""``dockanywhere bench``: time augmentation per stage against a plain copy.

Both are measured in the same run on the same machine: the augmentation of
every (episode, dock) pair, and a copy of the same source episodes through the
same reader and writer. A source episode's read and parse are shared by all
of its docks, so each output episode carries an equal share of them.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .augment import AugmentConfig, augment
from .dataset import BackgroundWriter, DatasetWriter, SourceDataset
from .report import AugmentReport, EpisodeReport


def _copy_time(source: SourceDataset, out: Path, episodes: list[int]) -> float:
    """Wall seconds per copied episode through the same reader and background writer."""
    t0 = time.perf_counter()
    with BackgroundWriter(DatasetWriter(out, source.attrs)) as w:
        for i in episodes:
            ep = source.episode(i)
            w.add_episode(**ep.written(source_episode=i))
    return (time.perf_counter() - t0) / len(episodes)


def _per_output(report: AugmentReport) -> tuple[list[float], dict[str, list[float]]]:
    """Main-thread wall milliseconds per output episode, and stage times per episode.

    An output's wall time is its own (replan, synthesize, visibility, waiting for
    the writer) plus an equal share of what its source episode cost besides its
    outputs (read, parse, refused docks) and of the job's final flush. The writer
    thread's "write" time overlaps this and is reported as a stage only.
    """
    outputs: dict[int, list[EpisodeReport]] = {}
    for ep in report.episodes:
        outputs.setdefault(ep.source_episode, []).append(ep)
    close_ms = report.timing.get("close", 0.0) * 1000 / max(len(report.episodes), 1)
    totals: list[float] = []
    stages: dict[str, list[float]] = {}
    for src in report.source_episodes:
        eps = outputs.get(src.episode, [])
        if not eps:
            continue
        share = {k: v / len(eps) for k, v in src.stages_ms.items()}
        interval = src.interval_ms
        assert interval is not None  # augment times every source episode it ran
        if (report.workers or 1) > 1:  # children overlap: only the parent's interval is wall time
            own = [interval / len(eps)] * len(eps)
        else:
            overhead = (interval - sum(e.wall_ms for e in eps)) / len(eps)
            own = [e.wall_ms + overhead for e in eps]
        for ep, t in zip(eps, own, strict=True):
            totals.append(t + close_ms)
            for k, v in (ep.stages_ms | share).items():
                stages.setdefault(k, []).append(v)
    return totals, stages


def run_bench(source: SourceDataset, cfg: AugmentConfig, repeat: int = 3, workers: int = 1) -> dict:
    """Run augmentation and the copy ``repeat`` times; return medians (milliseconds)."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    totals: list[float] = []
    copies: list[float] = []
    stages: dict[str, list[float]] = {}
    rejected = accepted = 0
    episodes = list(cfg.episodes) if cfg.episodes is not None else list(range(source.num_episodes))
    with tempfile.TemporaryDirectory(prefix="dockanywhere-bench-") as tmp:
        for r in range(repeat):
            report = augment(source, Path(tmp) / f"aug{r}.zarr", cfg, progress=False, workers=workers)
            t, s = _per_output(report)
            totals += t
            for k, v in s.items():
                stages.setdefault(k, []).extend(v)
            summary = report.summary()
            accepted += summary.episodes
            rejected += summary.rejected
            copies.append(_copy_time(source, Path(tmp) / f"copy{r}.zarr", episodes))
    ms = np.asarray(totals)
    copy_ms = np.asarray(copies) * 1000
    return {
        "source": str(source.path),
        "repeat": repeat,
        "workers": workers,
        "frames_per_source_episode": float(np.mean(np.diff(np.concatenate([[0], source.episode_ends])))),
        "points_per_frame": source.num_points,
        "accepted_episodes": accepted,
        "refused_docks": rejected,
        "per_episode_ms": {"median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3)},
        "copy_per_episode_ms": {"median": round(float(np.median(copy_ms)), 3)},
        "ratio_to_copy": round(float(np.median(ms) / np.median(copy_ms)), 2),
        "stages_ms": {k: round(float(np.median(v)), 3) for k, v in sorted(stages.items())},
        "note": "per_episode_ms is main-thread wall time including refused docks and an equal share of read, "
        "parse and the final flush; stage 'write' runs on the writer thread, overlapping the others; "
        "stages 'render_*' (rendered robot points: observed-joint IK, z-buffer, farthest-point sampling) "
        "are parts of 'synthesize' and 'visibility'",
    }
