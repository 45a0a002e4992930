"""Assemble an augmentation that ran in parts (one per source episode) into one dataset.

A job split over several workers runs :func:`.augment.augment` once per part
with ``cfg.episodes`` set to that part's source episodes. Dock sampling is
seeded by (seed, source episode) and planning by its own seed, so the parts
concatenated in order are the same dataset, episode for episode and byte for
byte in every array, as one run over all episodes; the merged report is the
same as that run's, but for timings. Parts validated in simulation (``validate: sim``) each
carry their own counts; the merged report adds them up.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .dataset import DatasetWriter, open_dataset
from .docks.feasibility import simulation_summary
from .errors import AugmentError
from .report import AugmentReport, ReportLike, SimulationCounts, nothing_accepted, parse_report
from .vocabulary import RefusalReason


def merge_reports(reports: Sequence[ReportLike], output: str | None) -> dict[str, Any]:
    """One report (its JSON form) from the parts' reports, in part order; output frames are renumbered."""
    parts = [parse_report(r) for r in reports]
    first = parts[0]
    merged = AugmentReport(
        source=first.source,
        episodes=[],
        rejected=[],
        source_episodes=[],
        timing={},
        feasibility=dict(first.feasibility),
        output=output,
    )
    cursor = 0
    for rep in parts:
        for ep in rep.episodes:
            n = ep.num_frames
            merged.episodes.append(ep.model_copy(update={"frames": (cursor, cursor + n)}))
            cursor += n
        merged.rejected += rep.rejected
        merged.source_episodes += rep.source_episodes
        for k, v in rep.timing.items():
            merged.timing[k] = round(merged.timing.get(k, 0.0) + v, 4)
    # about the source (the same in every part) or one of its episodes (in that episode's part):
    # in part order, each once, as one run over all episodes lists them
    warnings = list(dict.fromkeys(w for rep in parts for w in rep.warnings or []))
    if warnings:
        merged.warnings = warnings
    sims = [rep.simulation for rep in parts if rep.simulation]
    if sims:  # each part validated its own episodes (core.sim.validate): the counts add up
        sim = SimulationCounts(
            task=sims[0].task,
            replayed=sum(s.replayed for s in sims),
            succeeded=sum(s.succeeded for s in sims),
        )
        merged.simulation = sim
        merged.feasibility[RefusalReason.SIMULATION] = simulation_summary(sim.task, sim.succeeded, sim.replayed)
    return merged.to_json()


def merge_parts(
    parts: Sequence[tuple[str | os.PathLike | None, ReportLike]],
    out_path: str | os.PathLike,
    *,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Concatenate part datasets into ``out_path`` and return the merged report (its JSON form).

    parts: ``(dataset path or None when the part accepted nothing, its report)`` in
    source-episode order. Raises AugmentError when no part accepted a dock.
    """
    if not parts:
        raise AugmentError("nothing to merge: no parts")
    reports = [parse_report(rep) for _, rep in parts]
    paths = [Path(p) for (p, _), rep in zip(parts, reports, strict=True) if p is not None and rep.episodes]
    if not paths:
        raise AugmentError(nothing_accepted([r for rep in reports for r in rep.rejected]))
    first = open_dataset(paths[0])
    level = first.compression_level  # the parts were written with the request's level
    with DatasetWriter(out_path, first.attrs, overwrite=overwrite, compression_level=level) as w:
        for path in paths:
            ds = open_dataset(path)
            if ds.attrs.to_dict() != first.attrs.to_dict():
                raise AugmentError(f"{path}: its dataset attribute differs from the first part's")
            for ep in ds:
                w.add_episode(**ep.written())
    return merge_reports(reports, str(out_path))
