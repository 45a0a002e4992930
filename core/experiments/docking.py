"""The paper's docking experiment: does DockAnywhere data make DP3 generalise to new docks?

record source demos at the nominal dock -> augment them to ``train_docks`` sampled docks
-> train DP3 on the source only and on source + augmented -> evaluate both closed loop at
the source dock and at ``test_docks`` docks drawn with another seed (never seen in
training) -> a table (markdown + JSON) and a plot of success against dock distance.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

SCALES: dict[str, dict[str, Any]] = {
    # minutes on 2 CPU cores: exercises every step, says nothing about success rates
    "smoke": {"source_episodes": 2, "train_docks": 2, "test_docks": 1, "eval_episodes": 1, "epochs": 2,
              "preset": "simple_dp3", "num_points": 128, "batch_size": 32,
              "overrides": {"down_dims": [32, 64], "diffusion_step_embed_dim": 32}},
    # the largest these 2-core machines finish in about an hour: the paper's data and docks, a DP3
    # shrunk to what trains in minutes (the point encoder and UNet narrowed, a higher constant rate:
    # the settings under which one episode is memorised well enough to succeed closed loop)
    "cpu": {"source_episodes": 10, "train_docks": 4, "test_docks": 5, "eval_episodes": 3, "epochs": 60,
            "preset": "simple_dp3", "num_points": 256, "batch_size": 32,
            "overrides": {"down_dims": [64, 128], "diffusion_step_embed_dim": 32, "pointnet_channels": [32, 64, 128],
                          "optimizer_lr": 3e-3, "lr_warmup_steps": 50, "lr_scheduler": "constant_with_warmup"}},
    # the paper's settings, for a GPU
    "paper": {"source_episodes": 10, "train_docks": 4, "test_docks": 5, "eval_episodes": 20, "epochs": 3000,
              "preset": "dp3", "num_points": 1024, "batch_size": 128, "overrides": {}},
}


EVAL_SCENES = ("new", "train")


@dataclass(frozen=True)
class DockingExperiment:
    task: str = "PickCube-v1"
    scale: str = "smoke"
    source_episodes: int = 2
    train_docks: int = 2
    test_docks: int = 1
    eval_episodes: int = 1
    epochs: int = 2
    preset: str = "simple_dp3"
    num_points: int = 128
    batch_size: int = 32
    overrides: dict = field(default_factory=dict)
    seed: int = 0
    device: str = "auto"
    #: which scenes each dock is evaluated on: "new" (seeds never recorded, as the paper does: the policy
    #: must also generalise over object placements) or "train" (the source demos' own seeds: only the
    #: dock changes, the axis DockAnywhere addresses, and what a small CPU-trained policy can be asked)
    eval_scenes: str = "new"

    def __post_init__(self) -> None:
        if self.eval_scenes not in EVAL_SCENES:
            raise ValueError(f"eval_scenes: one of {', '.join(EVAL_SCENES)}, got {self.eval_scenes!r}")
        for name in ("source_episodes", "train_docks", "test_docks", "eval_episodes", "epochs", "num_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")

    @classmethod
    def at_scale(cls, scale: str, **changes: Any) -> DockingExperiment:
        if scale not in SCALES:
            raise ValueError(f"scale: one of {', '.join(SCALES)}, got {scale!r}")
        base = cls(scale=scale, **SCALES[scale])
        return replace(base, **{k: v for k, v in changes.items() if v is not None})


def evaluation_docks(exp: DockingExperiment) -> list[tuple[float, float, float]]:
    """The source dock and ``test_docks`` docks around the workspace centre, drawn with a seed the
    augmentation never uses (so they are docks never seen in training)."""
    from dockanywhere.core.docks.proposals import SampleSpec, sample_docks
    from dockanywhere.core.sim.envs import NOMINAL_DOCK

    spec = SampleSpec(count=exp.test_docks, seed=exp.seed + 7919)
    draws = sample_docks(spec, np.asarray(NOMINAL_DOCK), np.zeros(2), episode=0)
    docks = [tuple(round(float(v), 4) for v in next(draws)) for _ in range(exp.test_docks)]
    return [tuple(NOMINAL_DOCK), *docks]


def _combine(source: Path, augmented: Path, out: Path) -> int:
    """Source episodes then augmented ones, in one dataset (what "source + DockAnywhere" trains on)."""
    from dockanywhere.core.dataset import DatasetWriter, open_dataset

    a, b = open_dataset(source), open_dataset(augmented)
    with DatasetWriter(out, a.attrs, overwrite=True) as w:
        for i, ep in enumerate(a):
            w.add_episode(**ep.written(source_episode=i))
        for ep in b:
            w.add_episode(**ep.written())
        return w.num_episodes


def run_experiment(exp: DockingExperiment, out: str | Path, progress: bool = True) -> dict:
    """Run every step into ``out`` and return the results dict (also ``results.json``, ``results.md``,
    ``success_vs_distance.png``)."""
    from dockanywhere.core.dataset import open_dataset
    from dockanywhere.core.docks.proposals import SampleSpec
    from dockanywhere.core.pipeline import AugmentConfig, augment
    from dockanywhere.core.sim.dp3_policy import dp3_factory
    from dockanywhere.core.sim.evaluate import evaluate
    from dockanywhere.core.sim.record import record
    from dockanywhere.core.training import train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = record(exp.task, exp.source_episodes, exp.seed, out / "source.zarr", overwrite=True)
    aug_report = augment(open_dataset(out / "source.zarr"), out / "augmented.zarr",
                         AugmentConfig(sample=SampleSpec(count=exp.train_docks, seed=exp.seed)), overwrite=True,
                         progress=progress)
    _combine(out / "source.zarr", out / "augmented.zarr", out / "source_plus_augmented.zarr")
    docks = evaluation_docks(exp)
    scenes = None if exp.eval_scenes == "new" else rec["seeds"][:exp.eval_episodes]
    arms: dict[str, dict] = {}
    for name, data in (("DP3", "source.zarr"), ("DP3 + DockAnywhere", "source_plus_augmented.zarr")):
        run_dir = out / "runs" / ("source" if name == "DP3" else "dockanywhere")
        result = train(out / data, run_dir, preset=exp.preset, epochs=exp.epochs, batch_size=exp.batch_size,
                       device=exp.device, seed=exp.seed, progress=progress, resume=True, num_points=exp.num_points,
                       config_overrides=exp.overrides or None)
        factory, attrs, n = dp3_factory(run_dir, device="cpu" if exp.device == "auto" else exp.device)
        table = evaluate(factory, exp.task, docks, exp.eval_episodes, seed=1000 + exp.seed, attrs=attrs,
                         num_points=n, env_seeds=scenes)
        arms[name] = {"train": {"episodes": len(open_dataset(out / data).episode_ends),
                                "samples_per_s": result.samples_per_s, "final_loss": result.final_train_loss},
                      "eval": table}
    results = {"experiment": asdict(exp), "recorded": rec, "augment": {
        "episodes": len(aug_report["episodes"]),
        "refused": sum(1 for r in aug_report["rejected"] if r["reason"] != "budget")},
        "docks": [list(d) for d in docks], "arms": arms}
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    (out / "results.md").write_text(markdown_table(results))
    plot_success(results, out / "success_vs_distance.png")
    return results


def _distance(dock, source) -> float:
    return float(np.hypot(dock[0] - source[0], dock[1] - source[1]))


def markdown_table(results: dict) -> str:
    """Per-dock success of both arms, then the overall and shifted-dock rates."""
    docks = results["docks"]
    names = list(results["arms"])
    rows = ["| dock (x, y, yaw) | shift (m) | " + " | ".join(names) + " |",
            "|---|---|" + "---|" * len(names)]
    for i, d in enumerate(docks):
        cells = []
        for n in names:
            r = results["arms"][n]["eval"]["docks"][i]
            cells.append(f"{r['success']}/{r['episodes']}")
        tag = " (source)" if i == 0 else ""
        rows.append(f"| {d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}{tag} | {_distance(d, docks[0]):.3f} | "
                    + " | ".join(cells) + " |")
    overall = [results["arms"][n]["eval"]["overall"] for n in names]
    rows.append("| **all docks** | | " + " | ".join(f"**{100 * o['rate']:.1f}%**" for o in overall) + " |")
    shifted = []
    for n in names:
        rs = results["arms"][n]["eval"]["docks"][1:]
        ok, tot = sum(r["success"] for r in rs), sum(r["episodes"] for r in rs)
        shifted.append(f"{100 * ok / max(tot, 1):.1f}%")
    rows.append("| shifted docks only | | " + " | ".join(shifted) + " |")
    e = results["experiment"]
    head = (f"{e['task']}, scale {e['scale']}: {e['source_episodes']} source demos, {e['train_docks']} train "
            f"docks per demo, {e['eval_episodes']} evaluation episodes per dock, {e['preset']} {e['epochs']} "
            f"epochs, {e['num_points']} points, evaluated on {e.get('eval_scenes', 'new')} scenes (seeds "
            f"{results['arms'][names[0]]['eval']['seeds']})\n\n")
    return head + "\n".join(rows) + "\n"


def plot_success(results: dict, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docks = results["docks"]
    dist = [_distance(d, docks[0]) for d in docks]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for name, marker in zip(results["arms"], ("o", "s"), strict=False):
        rates = [r["rate"] for r in results["arms"][name]["eval"]["docks"]]
        ax.scatter(dist, rates, label=name, marker=marker, s=50, alpha=0.8)
    ax.set_xlabel("dock distance from the source dock (m)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{results['experiment']['task']}: success against dock distance")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
