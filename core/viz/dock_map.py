"""Top view of an augmentation report: objects (one marker and label each, over all source
episodes), source dock, accepted and refused docks (coloured by reason), replanned end-effector
paths. World x/y, metres."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from dockanywhere.core.atomic import atomic_path  # noqa: E402
from dockanywhere.core.report import AugmentReport, ReportLike, parse_report  # noqa: E402
from dockanywhere.core.vocabulary import RefusalReason  # noqa: E402

REASON_COLOURS = {
    RefusalReason.VISIBILITY: "tab:purple",
    RefusalReason.REACHABILITY: "tab:red",
    RefusalReason.COLLISION: "tab:orange",
    RefusalReason.PLANNING: "tab:brown",
    RefusalReason.BUDGET: "tab:gray",
    RefusalReason.SIMULATION: "tab:pink",
    RefusalReason.PLACEMENT: "tab:olive",
}

#: a dock is drawn as an arrow from its position along the base's heading (yaw)
ARROW_MEANING = "arrow: base position and heading (yaw)"
LABEL_SPACING = 0.09  # axes fraction between stacked object labels (more than a two-line label's height)


def _arrow(ax, dock, colour, size=0.05, **kw):
    x, y, yaw = dock
    return ax.arrow(
        x,
        y,
        size * np.cos(yaw),
        size * np.sin(yaw),
        head_width=size * 0.5,
        color=colour,
        length_includes_head=True,
        **kw,
    )


@dataclass
class MapObject:
    """One object of the scene over all source episodes. centre: ``(2,)`` mean world x, y (m);
    spread_m: the largest distance of an episode's centre from it; names: name -> source episodes."""

    title: str
    centre: np.ndarray
    spread_m: float
    names: dict[str, list[int]]


def scene_objects(report: ReportLike) -> list[MapObject]:
    """The report's objects, one per object rather than one per source episode.

    Automatic segmentation names objects per episode (``object_1`` may be the mug in one episode and
    the rack in the next), so an object that is the target of stage k is the same object in every
    episode; other objects are matched by name.
    """
    groups: dict[tuple, list[tuple[str, int, list[float]]]] = {}
    for src in parse_report(report).source_episodes:
        targets = src.stage_targets
        for obj in src.objects:
            key = ("stage", targets.index(obj.name)) if obj.name in targets else ("name", obj.name)
            groups.setdefault(key, []).append((obj.name, src.episode, obj.centre[:2]))
    out = []
    for (kind, which), members in sorted(groups.items(), key=lambda kv: (kv[0][0] != "stage", kv[0][1])):
        xy = np.asarray([m[2] for m in members], dtype=np.float64)
        centre = xy.mean(axis=0)
        names: dict[str, list[int]] = {}
        for name, ep, _ in members:
            names.setdefault(name, []).append(ep)
        title = f"stage {which + 1} object" if kind == "stage" else which
        out.append(MapObject(title, centre, float(np.linalg.norm(xy - centre, axis=1).max()), names))
    return out


def _label_text(obj: MapObject, episodes: int) -> str:
    if len(obj.names) == 1 and obj.title in obj.names:
        detail = f"{len(obj.names[obj.title])} of {episodes} episodes"
    else:
        detail = ", ".join(f"{n} in ep {','.join(map(str, eps))}" for n, eps in obj.names.items())
    return f"{obj.title}\n{detail}; spread {obj.spread_m * 100:.1f} cm"


def _draw_objects(ax, report: AugmentReport) -> list:
    """One marker per object and its label, stacked in a column right of the axes (sorted by y, so
    the leader lines do not cross and the labels cannot overlap)."""
    objs = scene_objects(report)
    if not objs:
        return []
    c = np.asarray([o.centre for o in objs])
    ax.scatter(
        c[:, 0],
        c[:, 1],
        s=90,
        marker="s",
        color="tab:cyan",
        edgecolor="k",
        zorder=5,
        label="objects (mean over source episodes)",
    )
    n_eps = len(report.source_episodes)
    texts = []
    order = np.argsort(-c[:, 1], kind="stable")
    top = 0.5 + LABEL_SPACING * (len(objs) - 1) / 2
    for rank, i in enumerate(order):
        texts.append(
            ax.annotate(
                _label_text(objs[i], n_eps),
                xy=tuple(c[i]),
                xycoords="data",
                xytext=(1.04, top - rank * LABEL_SPACING),
                textcoords="axes fraction",
                va="center",
                fontsize=8,
                gid=f"object-label-{rank}",
                bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.6"},
                arrowprops={"arrowstyle": "-", "color": "0.4", "lw": 0.8},
            )
        )
    return texts


def dock_map_figure(report: ReportLike, *, title: str | None = None):
    """The report's dock map as a matplotlib figure (see :func:`plot_dock_map`)."""
    report = parse_report(report)
    fig, ax = plt.subplots(figsize=(9, 7), dpi=110)
    _draw_objects(ax, report)
    source_docks = {src.dock for src in report.source_episodes}
    for k, dock in enumerate(sorted(source_docks)):
        _arrow(ax, dock, "k", size=0.07, width=0.006, label=f"source dock ({ARROW_MEANING})" if k == 0 else None)
        ax.scatter([dock[0]], [dock[1]], color="k", marker="o", s=40)
    for i, ep in enumerate(report.episodes):
        _arrow(ax, ep.dock, "tab:green", width=0.003, label=f"new dock ({ARROW_MEANING})" if i == 0 else None)
        path = np.asarray(ep.ee_path)
        if len(path):
            ax.plot(
                path[:, 0],
                path[:, 1],
                "-",
                color="tab:green",
                alpha=0.35,
                lw=1,
                label="replanned EE paths" if i == 0 else None,
            )
    if report.episodes:
        d = np.asarray([e.dock for e in report.episodes])
        ax.scatter(d[:, 0], d[:, 1], color="tab:green", s=25, label=f"accepted ({len(d)})", zorder=4)
    by_reason: dict[RefusalReason, list] = {}
    for r in report.rejected:
        if r.dock is not None:
            by_reason.setdefault(r.reason, []).append(r.dock)
    for reason, docks in by_reason.items():
        d = np.asarray(docks)
        ax.scatter(
            d[:, 0],
            d[:, 1],
            marker="x",
            s=40,
            color=REASON_COLOURS.get(reason, "k"),
            label=f"refused: {reason} ({len(d)})",
            zorder=4,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.grid(True, alpha=0.3)
    ax.set_title(
        title or f"dock map: {len(report.episodes)} accepted, {sum(len(v) for v in by_reason.values())} refused"
    )
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.1), fontsize=8, ncol=2)
    return fig


def plot_dock_map(report: ReportLike, out_path: str | os.PathLike, *, title: str | None = None) -> Path:
    """Draw the report's dock map into ``out_path`` (PNG) and return its path."""
    fig = dock_map_figure(report, title=title)
    out = Path(out_path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, bbox_inches="tight", format=out.suffix.lstrip(".") or "png")
    plt.close(fig)
    return out
