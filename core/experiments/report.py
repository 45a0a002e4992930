"""The docking experiment's table (markdown, beside the paper's) and its plot of success against
dock distance, both from ``results.json``'s dict; merging runs that split the arms between them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import write_text_atomic

#: the protocol fields that may differ between runs of one experiment that split its arms
_PER_ARM = ("optimizer_steps",)

#: the paper's Table (five ManiSkill tasks, five docking points, overall success rate %)
PAPER_OVERALL = {"dp3": "DP3 17.8%", "dp3+translation": "DP3+DemoGen 74.2%", "dp3+dockanywhere": "DockAnywhere 78.9%"}


def _cell(row: dict) -> str:
    return f"{100 * row['success_rate']:.0f}% ({row['successes']}/{row['episodes']})"


def markdown_table(results: dict) -> str:
    """Success per arm (rows) and condition (columns), then what the paper reports."""
    p = results["protocol"]
    conds = ("source_dock", "train_docks", "unseen_docks")
    by = {(r["arm"], r["condition"]): r for r in results["rows"]}
    arms = list(dict.fromkeys(r["arm"] for r in results["rows"]))
    lines = [
        "| arm | optimizer steps | source dock | train docks | unseen docks | paper (5 docks, overall) |",
        "|---|---|---|---|---|---|",
    ]
    for a in arms:
        cells = [_cell(by[(a, c)]) if (a, c) in by else "-" for c in conds]
        lines.append(f"| {a} | {p['optimizer_steps'][a]} | " + " | ".join(cells) + f" | {PAPER_OVERALL.get(a, '-')} |")
    e = p["experiment"]
    success = (
        "pick-up: the cube grasped and lifted >= 5 cm (the task's own goal is hidden from the cameras)"
        if p["success"] == "lift"
        else "the task's own success"
    )
    head = (
        f"**{p['task']}**, scale `{p['scale']}`, device {p['device']}. {e['source_episodes']} source demos at "
        f"the nominal dock; {len(p['train_docks'])} train docks (shared by all episodes); "
        f"{len(p['unseen_docks'])} unseen docks; placements arm: {e['placements']} sampled placements per "
        f"train dock (within {e['placement_xy_m']} m, +-{e['placement_yaw_deg']} deg). Evaluation on new "
        f"scenes (seeds {p['seeds']['eval'][0]}-{p['seeds']['eval'][-1]}, never recorded), "
        f"{e['eval_episodes']} episodes per arm and condition. Success: {success}. Same model "
        f"({e['preset']}, {e['num_points']} points), seed and optimizer steps for every arm.\n\n"
    )
    return head + "\n".join(lines) + "\n"


def _distance(dock, source) -> float:
    return float(np.hypot(dock[0] - source[0], dock[1] - source[1]))


def plot_success(results: dict, path: str | Path) -> Path:
    """Success rate per evaluated dock against its distance from the source dock, one series per arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = results["protocol"]
    src = p["source_dock"]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    markers = ("o", "s", "^", "D")
    arms = list(dict.fromkeys(r["arm"] for r in results["rows"]))
    for k, arm in enumerate(arms):
        pts = [
            (_distance(d["dock"], src), d["success"] / d["episodes"], r["condition"])
            for r in results["rows"]
            if r["arm"] == arm
            for d in r["per_dock"]
        ]
        x = np.array([q[0] for q in pts]) + (k - 1.5) * 0.002  # a small offset keeps equal points apart
        y = np.array([q[1] for q in pts])
        filled = [q[2] != "unseen_docks" for q in pts]
        ax.scatter(
            x[filled], y[filled], marker=markers[k % 4], s=45, alpha=0.85, label=f"{arm} (seen docks)", color=f"C{k}"
        )
        ax.scatter(
            x[~np.array(filled)],
            y[~np.array(filled)],
            marker=markers[k % 4],
            s=45,
            facecolors="none",
            edgecolors=f"C{k}",
            label=f"{arm} (unseen docks)",
        )
    ax.set_xlabel("dock distance from the source dock (m)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{p['task']}: success against dock distance (new scenes)")
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def write_results(results: dict, out: str | Path) -> None:
    """``results.json``, ``results.md`` and ``success_vs_distance.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=1, default=str))
    write_text_atomic(out / "results.md", markdown_table(results))
    plot_success(results, out / "success_vs_distance.png")


def merge_results(parts: list[dict], arm_order: tuple[str, ...] = ()) -> dict:
    """One results dict from runs of the same experiment that each ran some of its arms (e.g. on two
    machines at once). The protocols must be equal apart from the arms; an arm may appear in one run
    only. Rows and arms follow ``arm_order`` (then the runs' order)."""
    if not parts:
        raise ValueError("merge: no results given")

    def common(p: dict) -> dict:
        proto = {k: v for k, v in p["protocol"].items() if k not in _PER_ARM}
        proto["experiment"] = {k: v for k, v in proto["experiment"].items() if k != "arms"}
        return proto

    first = common(parts[0])
    for i, p in enumerate(parts[1:], start=2):
        if common(p) != first:
            diff = sorted(k for k in first if first[k] != common(p).get(k))
            raise ValueError(f"merge: results {i} is another experiment (protocol differs in {', '.join(diff)})")
    arms: dict[str, dict] = {}
    for i, p in enumerate(parts, start=1):
        for arm, summary in p["arms"].items():
            if arm in arms:
                raise ValueError(f"merge: arm {arm!r} is in more than one of the results (again in {i})")
            arms[arm] = summary
    order = [a for a in arm_order if a in arms] + [a for a in arms if a not in arm_order]
    rows = sorted((r for p in parts for r in p["rows"]), key=lambda r: order.index(r["arm"]))
    protocol = {**parts[0]["protocol"]}
    steps = {a: n for p in parts for a, n in p["protocol"]["optimizer_steps"].items()}
    protocol["optimizer_steps"] = {a: steps[a] for a in order}
    protocol["experiment"] = {**protocol["experiment"], "arms": order}
    return {"protocol": protocol, "rows": rows, "arms": {a: arms[a] for a in order}}
