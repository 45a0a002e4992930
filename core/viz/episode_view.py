"""What the episode viewer shows for one output episode: its frames, its source's, segment kinds,
object names, the replay's verdict; then :mod:`.viewer` draws it.

Segments and object names come from the augmentation report when one is given (exact: the
replanned spans with their source spans); otherwise the source episode is segmented as the
augmenter segments it (``core.parsing.segments``) when it has the output's length, else the
episode itself, and the page says the segments are estimated.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .. import frames
from ..report import AugmentReport, EpisodeReport, parse_report
from .viewer import (
    ViewerConfig,
    ViewerResult,
    build_figure,
    colour_mode,
    frame_kinds,
    make_side,
    source_frames,
    write_html,
)


def _load_json(path_or_dict, what: str) -> dict | None:
    if path_or_dict is None or isinstance(path_or_dict, dict):
        return path_or_dict
    try:
        return json.loads(Path(path_or_dict).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {path_or_dict}: no such file") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{what} {path_or_dict}: not JSON ({e.msg} at line {e.lineno})") from None


def _open(dataset, describe=None):
    from ..dataset import SourceDataset, load_description, open_dataset

    if isinstance(dataset, SourceDataset):
        return dataset
    return open_dataset(dataset, load_description(describe) if describe else None)


def _report_entry(report: AugmentReport, index: int, ep) -> EpisodeReport:
    eps = report.episodes
    if index >= len(eps):
        raise ValueError(f"report: it lists {len(eps)} episodes, not episode {index} (is it this dataset's report?)")
    entry = eps[index]
    if ep.source_episode is not None and entry.source_episode != ep.source_episode:
        raise ValueError(
            f"report: episode {index} came from source episode {entry.source_episode} there, "
            f"{ep.source_episode} in the dataset (is it this dataset's report?)"
        )
    if entry.num_frames != ep.num_frames:
        raise ValueError(
            f"report: episode {index} has {entry.num_frames} frames there, "
            f"{ep.num_frames} in the dataset (is it this dataset's report?)"
        )
    return entry


def _segments(ep) -> list[dict]:
    """Motion / skill segments of an episode as the augmenter splits a source by default (contact
    anchors from the gripper events), without the object and moving-point parse it does not need:
    ``{kind, source: [start, stop)}`` dicts."""
    from ..parsing.segments import SegmentConfig, contact_anchors, segment_trajectory

    act, grip, cfg = ep.action_poses(), ep.gripper_action(), SegmentConfig()
    R = act[:, :3, :3]
    step_rot = np.concatenate([[0.0], frames.rotation_angles_between(R[1:], R[:-1])])
    anchors = contact_anchors(act[:, :3, 3], grip, cfg.threshold)
    return [s.to_dict() for s in segment_trajectory(act[:, :3, 3], step_rot, grip, anchors, cfg).segments]


def _label_names(attrs, report: AugmentReport | None, entry: EpisodeReport | None) -> dict[int, str]:
    names = {int(o.label): o.name for o in attrs.objects if getattr(o, "label", None) is not None}
    if report is not None and entry is not None:
        for src in report.source_episodes:
            if src.episode == entry.source_episode:
                names |= {o.label: o.name for o in src.objects}
    return names


def _estimated_segments(ep, src_ep) -> tuple[list[dict], str]:
    """Segments without the report, and a remark for the heading. The augmenter keeps every segment's
    length unless it retimes motion, so a source of the same length lends its own segmentation
    (the reliable one: an output's replanned motion does not look like a demonstrator's)."""
    if src_ep is not None and src_ep.num_frames == ep.num_frames:
        return [{"kind": s["kind"], "output": s["source"], "source": s["source"]} for s in _segments(src_ep)], ""
    own = [{"kind": s["kind"], "output": s["source"]} for s in _segments(ep)]
    return own, " · segments estimated from this episode's path (give the report for the augmenter's)"


def _replay_notes(render: dict, index: int, num: int) -> tuple[list[str], str]:
    """Per-frame remarks and a one-line summary from a ``sim replay`` report of this dataset."""
    entry = next((e for e in render.get("episodes", []) if e.get("episode") == index), None)
    if entry is None:
        raise ValueError(f"render: the replay report has no episode {index}")
    first = entry.get("first_success_frame")
    notes = [" · <b>task succeeded</b> (replay)" if first is not None and t >= first else "" for t in range(num)]
    ch = (entry.get("chamfer_mm") or {}).get("all", {}).get("median")
    verdict = f"success at frame {first}" if first is not None else "no success"
    summary = f"replay in {render.get('task', 'the simulator')}: {verdict}" + (
        f", Chamfer median {ch:.1f} mm" if ch is not None else ""
    )
    return notes, summary


def _dock_text(dock) -> str:
    x, y, yaw = (float(v) for v in dock)
    return f"({x:+.3f} m, {y:+.3f} m, {np.degrees(yaw):+.1f}°)"


def view_episode(
    dataset,
    index: int,
    out_path: str | os.PathLike,
    *,
    source=None,
    describe: str | os.PathLike | None = None,
    report=None,
    render=None,
    config: ViewerConfig | None = None,
) -> ViewerResult:
    """Write the viewer of ``dataset``'s episode ``index`` to ``out_path`` (HTML) and return its size and time.

    dataset / source: zarr paths or opened ``SourceDataset``s (source: the dataset the output was
    augmented from, read with ``describe`` when it has no attribute); report: the augmentation report
    (path or dict); render: a ``sim replay`` report of ``dataset`` (path or dict).
    """
    t0 = time.perf_counter()
    config = config or ViewerConfig()
    ds = _open(dataset)
    ep = ds.episode(index)
    aug = parse_report(report) if report is not None else None
    render = _load_json(render, "render")
    entry = _report_entry(aug, index, ep) if aug is not None else None
    src_ds = _open(source, describe) if source is not None else None
    src_ep = None
    if src_ds is not None:
        j = ep.source_episode if ep.source_episode is not None else (entry.source_episode if entry else None)
        if j is None:
            raise ValueError(f"episode {index} has no meta/source_episode: cannot tell which source episode to show")
        src_ep = src_ds.episode(int(j))
    segments, remark = (
        ([s.to_json() for s in entry.segments], "") if entry is not None else _estimated_segments(ep, src_ep)
    )
    T = ep.num_frames
    kinds = frame_kinds(segments, T, "output")
    z = ep.point_cloud[..., 2] * 1000.0
    z_range = (float(np.percentile(z, 1)), float(np.percentile(z, 99)))
    mode = colour_mode(config, ep)
    what = "synthesized" if ep.source_episode is not None else "episode"
    title = f"episode {index} at dock {_dock_text(ep.base_pose)}"
    out_side = make_side(
        ep, f"synthesized: {title}" if ep.source_episode is not None else title, mode, np.arange(T), z_range
    )
    src_side = None
    if src_ep is not None:
        src_mode = mode if mode != "label" or src_ep.point_label is not None else colour_mode(ViewerConfig(), src_ep)
        src_side = make_side(
            src_ep,
            f"source: episode {src_ep.index} at dock {_dock_text(src_ep.base_pose)}",
            src_mode,
            source_frames(segments, T, src_ep.num_frames),
            z_range,
        )
    notes, heading = None, f"DockAnywhere · {Path(str(ds.path)).name} · episode {index}{remark}"
    if render is not None:
        notes, summary = _replay_notes(render, index, T)
        heading += f" · {summary}"
    camera = ds.attrs.camera or (src_ds.attrs.camera if src_ds is not None else None)
    fig = build_figure(
        out_side,
        kinds,
        source=src_side,
        tag=what,
        label_names=_label_names(ds.attrs, aug, entry),
        camera=camera,
        heading=heading,
        notes=notes,
    )
    path = write_html(fig, out_path)
    return ViewerResult(path=path, bytes=path.stat().st_size, seconds=time.perf_counter() - t0, frames=T)
