"""``validate: sim``: keep only the augmented episodes whose task succeeds when replayed in ManiSkill.

Each episode is replayed open loop as :func:`.replay.replay_episode` does it (scene rebuilt from
``meta/env_seed``, base at ``meta/base_pose``, each frame's action executed as a world target
converted to the base frame), but with ``obs_mode="state"``: success needs no camera, so nothing
is rendered (~4 ms a step on a CPU instead of ~0.1 s). An episode passes when the task's own
``success`` holds at any step, the ``success`` of :func:`.replay.replay`; its replay stops there.

Passing episodes are copied unchanged into a new dataset (written under a hidden name and
renamed on close, :class:`~dockanywhere.core.dataset.DatasetWriter`); the augment report is
updated to match: kept entries renumbered, failures moved to ``rejected`` with reason
``simulation``, ``feasibility["simulation"]`` and ``simulation`` counts added.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from typing import Any

from dockanywhere.core.dataset import DatasetError, DatasetWriter, Episode, SourceDataset, open_dataset
from dockanywhere.core.docks.feasibility import simulation_summary
from dockanywhere.core.errors import AugmentError
from dockanywhere.core.report import AugmentReport, EpisodeReport, Refusal, SimulationCounts, parse_report
from dockanywhere.core.tasks import task_spec
from dockanywhere.core.vocabulary import RefusalReason

from .control import sim_action
from .envs import base_pose, make_env, placement_of, reset
from .record import _success

#: the observation mode of validation: success only, no camera rendered
OBS_STATE = "state"


def first_success(env, ep: Episode, attrs) -> int | None:
    """Replay ``ep`` open loop in ``env``; the first frame whose action made the task succeed, or None.

    attrs: the dataset's DatasetAttrs (``ep.action`` rows ``(T, Da)`` are absolute world targets).
    """
    if ep.env_seed is None:
        raise ValueError(f"episode {ep.index} has no meta/env_seed: only episodes recorded in the simulator replay")
    reset(env, ep.env_seed, ep.base_pose, placement_of(attrs.objects, ep.object_transform))
    for t in range(ep.num_frames):
        _, _, _, _, info = env.step(sim_action(ep.action[t], attrs, base_pose(env)))
        if _success(info):
            return t
    return None


def _check(src: SourceDataset, report: AugmentReport) -> None:
    """ValueError unless every episode has a seed and the report's entries are the dataset's episodes."""
    if src.env_seeds is None:
        raise ValueError(
            f"episode 0 of {src.path} has no meta/env_seed: validate: sim replays only datasets "
            "recorded in the simulator (dockanywhere sim record)"
        )
    entries = report.episodes
    if len(entries) != src.num_episodes:
        raise ValueError(f"the report lists {len(entries)} episodes, {src.path} has {src.num_episodes}")
    for i, e in enumerate(entries):
        if tuple(e.frames) != tuple(src.frames(i)):
            raise ValueError(f"report episode {i}: frames {list(e.frames)}, the dataset has {list(src.frames(i))}")


def require_simulator() -> None:
    """ValueError (one line) unless ManiSkill is installed; cheap: nothing is imported.

    Callers check before augmenting, so a missing simulator costs no wasted minutes.
    """
    import importlib.util

    if importlib.util.find_spec("mani_skill") is None:  # an optional install
        raise ValueError("validate: sim needs the simulator (mani-skill is not installed; run scripts/setup_sim.sh)")


def _own_env(task: str):
    require_simulator()
    return make_env(task, obs_mode=OBS_STATE)


def _updated(
    report: AugmentReport,
    kept: list[tuple[EpisodeReport, int]],
    failed: list[Refusal],
    task: str,
    seconds: float,
    output: str | None,
) -> AugmentReport:
    """The report with ``kept`` (entry, first success frame) renumbered and ``failed`` rejected."""
    episodes, cursor = [], 0
    for entry, t in kept:
        n = entry.num_frames
        checks = entry.checks.model_copy(update={"simulation": f"succeeded at frame {t}"})
        episodes.append(entry.model_copy(update={"frames": (cursor, cursor + n), "checks": checks}))
        cursor += n
    n_all = len(kept) + len(failed)
    timing = dict(report.timing)
    timing[RefusalReason.SIMULATION] = round(seconds, 4)
    if "total" in timing:
        timing["total"] = round(timing["total"] + seconds, 4)
    feasibility = report.feasibility | {RefusalReason.SIMULATION: simulation_summary(task, len(kept), n_all)}
    return report.model_copy(
        update={
            "episodes": episodes,
            "rejected": report.rejected + failed,
            "timing": timing,
            "feasibility": feasibility,
            "simulation": SimulationCounts(task=task, replayed=n_all, succeeded=len(kept)),
            "output": output,
        }
    )


def keep_successes(
    dataset_path: str | os.PathLike,
    report: AugmentReport | Mapping[str, Any],
    task: str,
    out_path: str | os.PathLike,
    *,
    env=None,
    progress: bool = True,
    allow_empty: bool = False,
    overwrite: bool = False,
    on_progress: Callable[[float, str], None] | None = None,
) -> dict[str, Any]:
    """Replay every episode of the augmented dataset at ``dataset_path`` in ``task`` and write the
    ones that succeed to ``out_path``; returns the updated copy of ``report`` (its augment report, as
    an :class:`~dockanywhere.core.report.AugmentReport` or its JSON form), in its JSON form.

    env: reuse a dock env of ``task`` (any observation mode; default: a new ``state`` env, closed
    after). allow_empty: when no episode succeeds, return the report (``"output": None``, nothing
    written) instead of raising AugmentError; a part of a service job uses it. on_progress(fraction,
    "simulate") after each episode; an exception it raises aborts and nothing is written.
    Raises ValueError when an episode has no ``meta/env_seed`` or the report does not list the
    dataset's episodes.
    """
    t0 = time.perf_counter()
    task_spec(task)
    src = open_dataset(dataset_path)
    report = parse_report(report)
    _check(src, report)
    if env is not None and env.unwrapped.task_spec.name != task:
        raise ValueError(f"validate: the env runs {env.unwrapped.task_spec.name}, not {task}")
    own = env is None
    try:
        env = _own_env(task) if own else env
        level = src.compression_level  # the kept episodes are stored as augment stored them
        with DatasetWriter(out_path, src.attrs, overwrite=overwrite, compression_level=level) as writer:
            kept, failed = _replay_all(env, src, report.episodes, task, writer, progress, on_progress)
            if not kept:
                if not allow_empty:
                    raise AugmentError(_nothing_succeeded(task, failed))
                writer.abort()
    except DatasetError as e:
        raise AugmentError(str(e)) from None
    finally:
        if own and env is not None:
            env.close()
    seconds = time.perf_counter() - t0
    return _updated(report, kept, failed, task, seconds, str(out_path) if kept else None).to_json()


def _replay_all(
    env,
    src: SourceDataset,
    entries: list[EpisodeReport],
    task: str,
    writer: DatasetWriter,
    progress: bool,
    on_progress: Callable[[float, str], None] | None,
) -> tuple[list[tuple[EpisodeReport, int]], list[Refusal]]:
    """Replay each episode, copying the successes into ``writer``; returns (kept entries with their
    first success frame, refusals)."""
    from tqdm import tqdm

    kept: list[tuple[EpisodeReport, int]] = []
    failed: list[Refusal] = []
    for i, entry in enumerate(tqdm(entries, unit="ep", desc="simulate", disable=not progress)):
        ep = src.episode(i)
        t = first_success(env, ep, src.attrs)
        if t is None:
            failed.append(
                Refusal(
                    source_episode=entry.source_episode,
                    dock=entry.dock,
                    reason=RefusalReason.SIMULATION,
                    detail=f"replayed in {task} at its dock: the task did not succeed in {ep.num_frames} frames",
                )
            )
        else:
            writer.add_episode(**ep.written())
            kept.append((entry, t))
        if on_progress:
            on_progress((i + 1) / len(entries), "simulate")
    return kept, failed


def _nothing_succeeded(task: str, failed: list[Refusal]) -> str:
    first = f"; first: {failed[0].detail}" if failed else ""
    return f"no episode succeeded in simulation ({simulation_summary(task, 0, len(failed))}){first}"
