"""The docking experiment's results: cells and endpoints recomputed from the episode rows, the
markdown table, the plot of success against the distance to the nearest trained dock, and the merge
of runs that split the arms or the train seeds between them.

``results.json`` holds ``protocol`` (what every run of the experiment shares), ``arms`` (each arm's
training data), ``models`` (one per arm and train seed), ``episodes`` (one row per evaluation
episode), ``cells`` (:func:`.stats.cell_rates`) and ``endpoints`` (:func:`.stats.paired_difference`
for each of :data:`.protocol.ENDPOINTS`, also split by dock condition).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import write_text_atomic
from .protocol import ARMS, DOCK_CONDITIONS, ENDPOINTS, SCENES, UNSEEN
from .stats import cell_rates, paired_difference

#: the paper's Table (five ManiSkill tasks, five docking points, overall success rate %)
PAPER_OVERALL = {"dp3": "DP3 17.8%", "dp3+translation": "DP3+DemoGen 74.2%", "dp3+dockanywhere": "DockAnywhere 78.9%"}


def summarise(results: dict) -> dict:
    """``results`` with ``cells`` and ``endpoints`` (re)computed from its ``episodes`` alone; models and
    episodes in :data:`.protocol.ARMS` order, then by train seed."""
    order = {a: i for i, a in enumerate(ARMS)}
    rows = sorted(results["episodes"], key=lambda r: (order.get(r["arm"], len(order)), r["train_seed"]))
    models = sorted(results["models"], key=lambda m: (order.get(m["arm"], len(order)), m["train_seed"]))
    boot = results["protocol"]["bootstrap"]
    endpoints = {}
    for name, (arm, baseline, scene) in ENDPOINTS.items():
        e = paired_difference(rows, arm, baseline, UNSEEN, scene, boot["resamples"], boot["seed"])
        if e is not None:
            e["by_condition"] = {
                c: paired_difference(rows, arm, baseline, (c,), scene, boot["resamples"], boot["seed"]) for c in UNSEEN
            }
        endpoints[name] = e
    arms = {a: results["arms"][a] for a in sorted(results["arms"], key=lambda a: order.get(a, len(order)))}
    return {
        "protocol": results["protocol"],
        "arms": arms,
        "models": models,
        "episodes": rows,
        "cells": cell_rates(rows, ARMS),
        "endpoints": endpoints,
    }


def _pct(x: float) -> str:
    return f"{100 * x:.0f}"


def _cell(c: dict) -> str:
    lo, hi = c["wilson95"]
    return f"{_pct(c['rate'])}% [{_pct(lo)}, {_pct(hi)}] ({c['successes']}/{c['episodes']})"


def _endpoint_line(name: str, e: dict | None) -> str:
    if e is None:
        arm, base, scene = ENDPOINTS[name]
        return f"- **{name}** (`{arm}` - `{base}`, unseen docks, {scene} scenes): not run (an arm is missing)."
    lo, hi = e["bootstrap95"]
    parts = [
        f"- **{name}**: `{e['arm']}` minus `{e['baseline']}` at the unseen docks on {e['scene']} scenes: "
        f"**{100 * e['difference']:+.1f} points** [95 % bootstrap {100 * lo:+.1f}, {100 * hi:+.1f}] "
        f"over {e['cases']} paired cases ({_pct(e['rate_arm'])}% vs {_pct(e['rate_baseline'])}%)"
    ]
    by = e.get("by_condition") or {}
    split = [f"{c.removeprefix('unseen_')} {100 * d['difference']:+.1f}" for c, d in by.items() if d is not None]
    if split:
        parts.append("; by dock condition: " + ", ".join(split))
    if e["per_train_seed"]:
        parts.append("; per train seed: " + ", ".join(f"{s}: {100 * v:+.1f}" for s, v in e["per_train_seed"].items()))
    return "".join(parts) + "."


def markdown_table(results: dict) -> str:
    """The head (what was run), one row per arm and a column per (dock condition, scene) cell with its
    Wilson 95 % interval, the endpoints, and the seed-range line."""
    p, e = results["protocol"], results["protocol"]["experiment"]
    by = {(c["arm"], c["dock_condition"], c["scene"]): c for c in results["cells"]}
    cols = [(d, s) for d in DOCK_CONDITIONS for s in SCENES if any(k[1:] == (d, s) for k in by)]
    arms = list(dict.fromkeys(c["arm"] for c in results["cells"]))
    seeds = {a: sorted({m["train_seed"] for m in results["models"] if m["arm"] == a}) for a in arms}
    head = (
        ["arm", "train seeds", "train episodes"]
        + [f"{d.replace('_', ' ')} / {s}" for d, s in cols]
        + ["paper (overall, 5 docks)"]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in arms:
        cells = [_cell(by[(a, d, s)]) if (a, d, s) in by else "-" for d, s in cols]
        info = [a, ",".join(map(str, seeds[a])), str(results["arms"][a]["episodes"])]
        lines.append("| " + " | ".join(info + cells + [PAPER_OVERALL.get(a, "-")]) + " |")
    success = (
        "pick-up (the cube grasped and lifted >= 5 cm; the task's own goal is hidden from the cameras)"
        if p["success"] == "lift"
        else "the task's own success"
    )
    n = {c: sum(1 for d in p["eval_docks"] if d["dock_condition"] == c) for c in DOCK_CONDITIONS}
    near = (
        ""
        if not p["scenes"]["near"]
        else (
            f", `near` (each demo layout with every object moved <= {e['near_xy_m'] * 100:.0f} cm and "
            f"+-{e['near_yaw_deg']:.0f} deg)"
        )
    )
    text = [
        f"**{p['task']}**, scale `{p['scale']}`. {e['source_episodes']} source demos at the source dock; "
        f"{len(p['train_docks'])} train docks (stratified: both sides of the source, both yaw signs); "
        f"unseen docks: {n['unseen_near']} inside the trained docks' span, {n['unseen_far']} "
        f"{100 * e['far_excess'][0]:.0f}-{100 * e['far_excess'][1]:.0f} % of its width beyond it. Scenes: "
        f"`demo` (the recorded seeds {p['scenes']['demo']}), `new` (seeds {p['scenes']['new'][0]}-"
        f"{p['scenes']['new'][-1]}){near}; every dock plays every scene. Success: {success}. Every model: "
        f"{e['preset']}, {e['num_points']} points, {p['optimizer_steps']} optimizer steps.",
        "",
        "Cells: success % [Wilson 95 %] (successes/episodes, pooled over the train seeds and the docks).",
        "",
        *lines,
        "",
        "Primary endpoints (paired over the same (dock, env seed) cases; each arm's success on a case is "
        "first averaged over its train seeds; bootstrap of the cases, "
        f"{p['bootstrap']['resamples']} resamples, seed {p['bootstrap']['seed']}):",
        "",
        *(_endpoint_line(k, results["endpoints"].get(k)) for k in ENDPOINTS),
        "",
        f"Seed range: `{p['seed_range']}` (new-scene seeds {p['scenes']['new'][0]}-{p['scenes']['new'][-1]} and "
        "unseen docks drawn for this range alone)"
        + (
            ": for development; the final range stays untouched until the protocol is frozen."
            if p["seed_range"] == "dev"
            else ". Nothing in the protocol or the code was changed after seeing final-range numbers."
        ),
    ]
    return "\n".join(text) + "\n"


def plot_success(results: dict, path: str | Path) -> Path:
    """Two panels: success per eval dock (all its scenes and train seeds) against the dock's xy
    distance and its yaw distance to the nearest trained dock, one series per arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110, sharey=True)
    arms = list(dict.fromkeys(r["arm"] for r in results["episodes"]))
    markers = {"source": "*", "unseen_near": "o", "unseen_far": "^"}
    for ax, key, label in (
        (axes[0], "nearest_dxy_m", "xy distance to the nearest trained dock (m)"),
        (axes[1], "nearest_dyaw_deg", "yaw distance to the nearest trained dock (deg)"),
    ):
        for k, arm in enumerate(arms):
            per: dict[tuple, list] = {}
            for r in results["episodes"]:
                if r["arm"] == arm:
                    per.setdefault((tuple(r["dock"]), r["dock_condition"], r[key]), []).append(r["success"])
            # a small offset per arm keeps equal points apart
            shift = (k - (len(arms) - 1) / 2) * (0.002 if key == "nearest_dxy_m" else 0.15)
            pts = sorted((x + shift, float(np.mean(v)), c) for (_, c, x), v in per.items())
            xs = np.array([q[0] for q in pts])
            ax.plot(xs, [q[1] for q in pts], color=f"C{k}", alpha=0.35, lw=1)
            for cond, m in markers.items():
                sel = [q for q in pts if q[2] == cond]
                ax.scatter(
                    [q[0] for q in sel],
                    [q[1] for q in sel],
                    marker=m,
                    color=f"C{k}",
                    s=40,
                    label=arm if cond == "source" and ax is axes[0] else None,
                )
        ax.set_xlabel(label)
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("success rate (all scenes, all train seeds)")
    fig.legend(fontsize=7, loc="lower center", ncol=len(arms), title="* source, o near, ^ far", title_fontsize=7)
    fig.suptitle(f"{results['protocol']['task']}: success per eval dock against its distance from training")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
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


def merge_results(parts: list[dict]) -> dict:
    """One results dict from runs of the same experiment that each ran some arms and/or train seeds
    (several processes or machines). Their protocols must be equal; a model (arm, train seed) may come
    from one run only; an arm in several runs must have the same data there. Cells and endpoints are
    recomputed from the merged episodes (:func:`summarise`)."""
    if not parts:
        raise ValueError("merge: no results given")
    first = parts[0]["protocol"]
    for i, p in enumerate(parts[1:], start=2):
        if p["protocol"] != first:
            diff = sorted(k for k in set(first) | set(p["protocol"]) if first.get(k) != p["protocol"].get(k))
            raise ValueError(f"merge: results {i} is another experiment (protocol differs in {', '.join(diff)})")
    arms: dict[str, dict] = {}
    seen: set[tuple[str, int]] = set()
    for i, p in enumerate(parts, start=1):
        for arm, summary in p["arms"].items():
            if arm in arms and arms[arm] != summary:
                raise ValueError(f"merge: arm {arm!r} was trained on other data in results {i}")
            arms[arm] = summary
        for m in p["models"]:
            if (m["arm"], m["train_seed"]) in seen:
                raise ValueError(
                    f"merge: model {m['arm']!r} seed {m['train_seed']} is in more than one of the results "
                    f"(again in {i})"
                )
            seen.add((m["arm"], m["train_seed"]))
    return summarise(
        {
            "protocol": first,
            "arms": arms,
            "models": [m for p in parts for m in p["models"]],
            "episodes": [r for p in parts for r in p["episodes"]],
        }
    )
