"""The augmentation job: every selected source episode through :class:`.episode.EpisodeAugmenter`,
the accepted episodes written as they come, and the report of what was accepted, refused and why.

Two ways to run it give the same dataset: :func:`run_streamed` augments one source episode after
another in this process; :func:`run_pooled` augments several at once in forked processes
(``core.parallel``). Either hands each result to a :class:`ResultSink`, which writes and reports it.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import numpy as np

from ..dataset import BackgroundWriter, DatasetError, DatasetWriter, SourceDataset
from ..docks.placements import placement_report
from ..docks.visibility import NO_CAMERA
from ..errors import AugmentError
from ..parallel import OrderedPool, WorkerDied
from ..report import AugmentReport, EpisodeReport, Refusal, SourceEpisodeReport, nothing_accepted, parse_report
from ..robot import RobotModel
from ..synthesis.observations import robot_points_mode
from ..timing import Timer
from ..vocabulary import RefusalReason
from .config import AugmentConfig, check_placement_names, robot_config_from_attrs
from .episode import Accepted, Result, rounded_dock, run_source_episode
from .fidelity import fidelity_warning

# "write" runs on the writer thread, overlapping the next episode's work; the
# main thread only waits ("write_wait") when the writer falls behind.
STAGES = ("read", "parse", "calibrate", "fidelity", "replan", "synthesize", "visibility", "write_wait", "write")

#: ``on_progress(fraction, stage)``: the share of the job done, and the step it is in
Progress = Callable[[float, str], None]


class ResultSink:
    """Takes the job's results in output order: an accepted episode goes to the dataset (on the
    writer thread) and into the report, a refusal into the report; the progress bar and
    ``on_progress`` count the proposals done.

    timer: the job's seconds per stage; per_episode: outputs asked of each of ``episodes`` source
    episodes (a source episode given up counts as all of its outputs done).
    """

    def __init__(
        self, timer: Timer, per_episode: int, episodes: int, *, progress: bool, on_progress: Progress | None
    ) -> None:
        from tqdm import tqdm

        self.timer, self.per_episode, self.on_progress = timer, per_episode, on_progress
        self.total = episodes * per_episode
        self.episodes: list[EpisodeReport] = []
        self.rejected: list[Refusal] = []
        self.summaries: list[SourceEpisodeReport] = []
        self.writer: BackgroundWriter | None = None
        #: seconds the dataset took to close (publish) after the last episode
        self.close_s = 0.0
        self._bar = tqdm(total=self.total, unit="ep", desc="augment", disable=not progress)
        self._cursor = 0  # the next output episode's first frame
        self._finished = 0  # a disabled tqdm counts nothing, so progress keeps its own count
        self._t_prev = time.perf_counter()

    @contextmanager
    def writing(
        self, out_path: str | os.PathLike, attrs, cfg: AugmentConfig, *, overwrite: bool, allow_empty: bool
    ) -> Iterator[None]:
        """The output dataset open for the block, published at its end: AugmentError when nothing was
        accepted, unless ``allow_empty`` (then nothing is written). An error in the block drops it."""
        writer = DatasetWriter(out_path, attrs, overwrite=overwrite, compression_level=cfg.compression_level)
        self.writer = BackgroundWriter(writer)
        with self.writer:
            self._t_prev = time.perf_counter()
            yield
            if not self.episodes:
                if not allow_empty:
                    raise AugmentError(nothing_accepted(self.rejected))
                self.writer.abort()
            t_close = time.perf_counter()
        self.close_s = time.perf_counter() - t_close
        for ep, w in zip(self.episodes, self.writer.write_seconds, strict=True):
            ep.stages_ms["write"] = round(w * 1000, 3)
            self.timer.total["write"] += w

    def __call__(self, res: Result) -> None:
        if isinstance(res, Accepted):
            self._write(res)
        else:
            self.rejected.append(res)
            if res.dock is None:  # a whole source episode given up (budget spent, or not augmentable)
                done = sum(1 for x in self.episodes if x.source_episode == res.source_episode)
                self._advance(self.per_episode - done)
        if self.on_progress:
            self.on_progress(min(self._finished / max(self.total, 1), 1.0), "augment")

    def _write(self, acc: Accepted) -> None:
        assert self.writer is not None  # results arrive once the writer is open
        e = acc.episode
        with self.timer("write_wait"):
            self.writer.add_episode(
                e.point_cloud,
                e.state,
                e.action,
                base_pose=acc.dock,
                source_episode=acc.source_episode,
                point_label=e.point_label,
                joint_pos=e.joint_pos,
                env_seed=acc.env_seed,
                object_transform=acc.object_transform,
            )
        self.episodes.append(_episode_report(acc, self._cursor, self.timer.last))
        self._cursor += len(e.state)
        self._advance(1)

    def _advance(self, n: int) -> None:
        self._bar.update(n)
        self._finished += n

    def summarise(self, summary: SourceEpisodeReport) -> None:
        """A source episode finished: its summary, with the main process's wall time since the previous
        one (with a pool: the interval between them)."""
        summary.interval_ms = round((time.perf_counter() - self._t_prev) * 1000, 3)
        self.summaries.append(summary)
        self._t_prev = time.perf_counter()

    def close(self) -> None:
        self._bar.close()


def _episode_report(acc: Accepted, start: int, wait_s: float) -> EpisodeReport:
    """The report entry of ``acc``, whose frames start at output frame ``start``."""
    n = len(acc.episode.state)
    own = acc.stages_s | {"write_wait": wait_s}
    return EpisodeReport.model_validate(
        {
            "source_episode": acc.source_episode,
            "dock": rounded_dock(acc.dock),
            "frames": [start, start + n],
            "segments": acc.actions.segments,
            "checks": acc.checks,
            "robot_points": acc.episode.robot_points,
            **({} if acc.placement is None else {"placement": placement_report(acc.placement)}),
            "ee_path": np.round(acc.actions.poses[:, :2, 3], 4).tolist(),
            "stages_ms": {k: round(v * 1000, 3) for k, v in own.items()},
            "wall_ms": round(sum(own.values()) * 1000, 3),
        }
    )


def run_streamed(
    source: SourceDataset,
    out_path: str | os.PathLike,
    cfg: AugmentConfig,
    robot: RobotModel,
    indices: list[int],
    sink: ResultSink,
    *,
    overwrite: bool = False,
    allow_empty: bool = False,
) -> None:
    """The source episodes ``indices`` one after another in this process: each dock's episode is
    written (and progress reported) as it is made."""
    with sink.writing(out_path, source.attrs, cfg, overwrite=overwrite, allow_empty=allow_empty):
        for i in indices:
            summary, _ = run_source_episode(source, i, cfg, robot, sink.timer, on_result=sink)
            sink.summarise(summary)


#: what a pool process returns for one source episode: its summary, results and stage seconds
ChildResult = tuple[SourceEpisodeReport, list[Result], dict[str, float]]


def _augment_in_child(source: SourceDataset, cfg: AugmentConfig, robot: RobotModel, index: int) -> ChildResult:
    """``(summary, results, stage seconds)`` of one source episode, in a pool process."""
    timer = Timer()
    summary, results = run_source_episode(source, index, cfg, robot, timer)
    return summary, results, dict(timer.total)


def run_pooled(
    source: SourceDataset,
    out_path: str | os.PathLike,
    cfg: AugmentConfig,
    robot: RobotModel,
    indices: list[int],
    workers: int,
    sink: ResultSink,
    *,
    overwrite: bool = False,
    allow_empty: bool = False,
) -> None:
    """The source episodes ``indices``, ``workers`` at once in forked processes: each one's results
    reach ``sink`` whole, in the order of ``indices``."""
    # the pool is forked before the writer thread exists (a fork copies no running thread)
    with (
        OrderedPool(partial(_augment_in_child, source, cfg, robot), indices, workers) as pool,
        sink.writing(out_path, source.attrs, cfg, overwrite=overwrite, allow_empty=allow_empty),
    ):
        for summary, results, child_totals in pool:
            for res in results:
                sink(res)
            for stage, v in child_totals.items():
                sink.timer.total[stage] += v
            sink.summarise(summary)


def _job_episodes(source: SourceDataset, cfg: AugmentConfig, workers: int) -> list[int]:
    """The source episodes to augment, in order; AugmentError, before any work, for a request the
    source cannot serve."""
    indices = list(cfg.episodes) if cfg.episodes is not None else list(range(source.num_episodes))
    for i in indices:
        if not 0 <= i < source.num_episodes:
            raise AugmentError(f"episode {i}: the source has {source.num_episodes} episodes")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise AugmentError(f"workers: need a positive integer, got {workers!r}")
    check_placement_names(cfg.placements, source.attrs)
    try:
        robot_points_mode(source.has_joint_pos, source.attrs.camera is not None, cfg.robot_points)
    except ValueError as e:
        raise AugmentError(str(e)) from None
    return indices


def augment(
    source: SourceDataset,
    out_path: str | os.PathLike,
    cfg: AugmentConfig,
    *,
    overwrite: bool = False,
    progress: bool = True,
    on_progress: Progress | None = None,
    allow_empty: bool = False,
    workers: int = 1,
) -> AugmentReport:
    """Augment ``source`` into a new dataset at ``out_path``; returns the report (on disk as
    :meth:`.report.AugmentReport.to_json`).

    workers > 1 augments that many source episodes at once in forked processes
    (:func:`run_pooled`): the same dataset, sooner on a machine with spare cores;
    progress then arrives once per source episode.
    on_progress(fraction, "augment") is called after every proposal; an exception it
    raises (a cancelled job) aborts the run and nothing is written. allow_empty:
    when no dock is accepted, return the report (``output`` None) instead of
    raising; a job split into parts uses it, since one part may accept nothing.
    """
    t_job = time.perf_counter()
    robot = RobotModel.from_config(robot_config_from_attrs(source.attrs))
    indices = _job_episodes(source, cfg, workers)
    workers = min(workers, len(indices))
    sink = ResultSink(Timer(), cfg.outputs_per_episode, len(indices), progress=progress, on_progress=on_progress)
    try:
        if workers > 1:
            run_pooled(
                source, out_path, cfg, robot, indices, workers, sink, overwrite=overwrite, allow_empty=allow_empty
            )
        else:
            run_streamed(source, out_path, cfg, robot, indices, sink, overwrite=overwrite, allow_empty=allow_empty)
    except (DatasetError, WorkerDied) as e:
        raise AugmentError(str(e)) from None
    finally:
        sink.close()
    return _report(source, out_path, sink, workers, time.perf_counter() - t_job)


def _report(
    source: SourceDataset, out_path: str | os.PathLike, sink: ResultSink, workers: int, total_s: float
) -> AugmentReport:
    """The report of a finished job whose results went to ``sink``; ``total_s``: its wall seconds."""
    attrs = source.attrs
    timing = {"close": round(sink.close_s, 4)}
    timing |= {k: round(v, 4) for k, v in sink.timer.total.items()} | {"total": round(total_s, 4)}
    report = AugmentReport(
        source=str(source.path),
        episodes=sink.episodes,
        rejected=sink.rejected,
        source_episodes=sink.summaries,
        timing=timing,
        workers=workers,
        feasibility={
            RefusalReason.VISIBILITY: "checked" if attrs.camera is not None else NO_CAMERA,
            RefusalReason.REACHABILITY: "IK for every skill frame",
            RefusalReason.COLLISION: "replanned with OMPL",
        },
        output=str(out_path) if sink.episodes else None,
    )
    if warnings := _warnings(attrs, sink.summaries):  # set only when there are some: unset fields are left out
        report.warnings = warnings
    return report


def _warnings(attrs, summaries: list[SourceEpisodeReport]) -> list[str]:
    """The report's warnings: the attribute's extension keys, then each source episode's own dock's."""
    own = [f"source episode {s.episode}: {w}" for s in summaries if s.calibration for w in s.calibration.warnings]
    points = [(s.episode, fidelity_warning(s.fidelity)) for s in summaries if s.fidelity is not None]
    own += [f"source episode {i}: {w}" for i, w in points if w]
    return [w for w in [attrs.extension_warning()] if w] + own


def augment_validated(
    source: SourceDataset,
    out: str | os.PathLike,
    cfg: AugmentConfig,
    task: str,
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
    allow_empty: bool = False,
    on_progress: Progress | None = None,
) -> AugmentReport:
    """Augment ``source``, then write to ``out`` only the episodes that succeed when replayed in the
    simulator's ``task`` (:func:`..sim.validate.keep_successes`); returns the report, updated to match.

    The augmentation goes to a hidden folder beside ``out``, removed after: unvalidated data never
    appears under the final name. allow_empty: when nothing is accepted or nothing succeeds, return
    the report (``output`` None) instead of raising AugmentError. on_progress(fraction, stage): the
    augmentation's share done (stage ``"augment"``), then the replay's (``"simulate"``). Raises
    ValueError when the simulator is not installed and FileExistsError when ``out`` exists and not
    ``overwrite``, both before any work.
    """
    from ..sim.validate import keep_successes, require_simulator  # the simulator loads only to replay

    require_simulator()
    final = Path(out).expanduser().absolute()
    if (final.exists() or final.is_symlink()) and not overwrite:  # before the augmentation's minutes, not after
        raise FileExistsError(f"{final} already exists (pass --overwrite to replace it)")
    final.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=final.parent, prefix=f".{final.name}.unvalidated-") as tmp:
        unvalidated = Path(tmp) / "augmented.zarr"
        report = augment(
            source,
            unvalidated,
            cfg,
            progress=progress,
            on_progress=on_progress,
            allow_empty=allow_empty,
            workers=workers,
        )
        if report.output is None:
            return report
        validated = keep_successes(
            unvalidated,
            report,
            task,
            out,
            progress=progress,
            allow_empty=allow_empty,
            overwrite=overwrite,
            on_progress=on_progress,
        )
    return parse_report(validated)
