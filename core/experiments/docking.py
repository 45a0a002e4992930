"""The paper's docking experiment, well posed: does DockAnywhere data make DP3 work at docks (and
object placements) it never saw?

Protocol (paper, "Implementation Details" and the ablation), per task:

1. record ``source_episodes`` expert demos at the nominal dock with the task's own scene
   randomisation (seeds ``seed ..``);
2. draw ``train_docks`` docks once (shared by every episode) and ``unseen_docks`` more from the same
   range with another seed;
3. build one training set per arm (:data:`ARMS`), each the source demos plus its augmentation:
   ``dp3`` nothing; ``dp3+translation`` DemoGen's space, the train docks without their yaw, objects
   fixed; ``dp3+dockanywhere`` the train docks; ``dp3+dockanywhere+placements`` the train docks x
   ``placements`` sampled object placements. Augmented episodes are replayed in ManiSkill and only
   the successes kept (``validate: sim``);
4. train the same DP3 with the same seed for the same number of **optimizer steps** on each;
5. evaluate every arm closed loop on new scenes (seeds never recorded) at the source dock, at the
   train docks and at the unseen docks (:data:`CONDITIONS`), ``eval_episodes`` episodes each,
   with a success every policy can decide from what it observes (:data:`TASK_SUCCESS`).

Outputs in ``out``: ``results.json`` (protocol + rows), ``results.md`` and ``success_vs_distance.png``
(:mod:`.report`), with the datasets and runs beside them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..policies.dp3.configuration import CPU_OVERRIDES
from .report import write_results

ARMS = ("dp3", "dp3+translation", "dp3+dockanywhere", "dp3+dockanywhere+placements")
CONDITIONS = ("source_dock", "train_docks", "unseen_docks")
#: what success means per task, decidable from the policy's observations (see core.sim.success):
#: PickCube's goal is hidden from the cameras and absent from the state, so its success is the
#: paper's pick-up (grasped and lifted >= 5 cm); StackCube and LiftPegUpright need only what is seen
TASK_SUCCESS = {"PickCube-v1": "lift", "StackCube-v1": "task", "LiftPegUpright-v1": "task"}

SCALES: dict[str, dict[str, Any]] = {
    # minutes on 2 CPU cores: exercises every step, says nothing about success rates
    "smoke": {
        "source_episodes": 2,
        "train_docks": 2,
        "unseen_docks": 1,
        "placements": 1,
        "eval_episodes": 1,
        "optimizer_steps": 20,
        "preset": "simple_dp3",
        "num_points": 128,
        "batch_size": 16,
        "eval_max_steps": 20,
        "overrides": {"down_dims": [32, 64], "diffusion_step_embed_dim": 32},
    },
    # the largest these 2-core machines finish in about two hours per task (less with the arms run as two
    # processes and merged): the paper's data and docks, a DP3 narrowed to what trains in minutes on a CPU
    "cpu": {
        "source_episodes": 10,
        "train_docks": 4,
        "unseen_docks": 5,
        "placements": 6,
        "eval_episodes": 20,
        "optimizer_steps": 6000,
        "preset": "simple_dp3",
        "num_points": 256,
        "batch_size": 32,
        "overrides": {**CPU_OVERRIDES, "lr_warmup_steps": 50},
    },
    # the paper's settings, for a GPU: 2000 epochs of the source demos' data, given to every arm as steps
    "paper": {
        "source_episodes": 10,
        "train_docks": 4,
        "unseen_docks": 5,
        "placements": 3,
        "eval_episodes": 20,
        "optimizer_steps": None,
        "epochs": 2000,
        "preset": "dp3",
        "num_points": 1024,
        "batch_size": 128,
        "overrides": {},
    },
}


@dataclass(frozen=True)
class DockingExperiment:
    """One task's experiment. optimizer_steps: updates per arm (None: ``epochs`` passes over the source
    demos' windows, the paper's budget, given to every arm); placements: sampled object placements per
    train dock in the placements arm (within ``placement_xy_m`` m and +-``placement_yaw_deg``);
    eval_max_steps: step cap per evaluation episode (None: the task's)."""

    task: str = "PickCube-v1"
    scale: str = "smoke"
    source_episodes: int = 2
    train_docks: int = 2
    unseen_docks: int = 1
    placements: int = 1
    placement_xy_m: float = 0.08
    placement_yaw_deg: float = 45.0
    eval_episodes: int = 1
    optimizer_steps: int | None = 20
    epochs: int = 1
    preset: str = "simple_dp3"
    num_points: int = 128
    batch_size: int = 32
    overrides: dict = field(default_factory=dict)
    eval_max_steps: int | None = None
    seed: int = 0
    device: str = "auto"
    arms: tuple[str, ...] = ARMS

    def __post_init__(self) -> None:
        if self.task not in TASK_SUCCESS:
            raise ValueError(f"task: one of {', '.join(TASK_SUCCESS)}, got {self.task!r}")
        for name in (
            "source_episodes",
            "train_docks",
            "unseen_docks",
            "placements",
            "eval_episodes",
            "epochs",
            "num_points",
            "batch_size",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if self.optimizer_steps is not None and self.optimizer_steps < 1:
            raise ValueError(f"optimizer_steps: must be >= 1 or None, got {self.optimizer_steps}")
        unknown = sorted(set(self.arms) - set(ARMS))
        if unknown or not self.arms:
            raise ValueError(f"arms: choose from {', '.join(ARMS)}, got {list(self.arms)}")

    @classmethod
    def at_scale(cls, scale: str, **changes: Any) -> DockingExperiment:
        if scale not in SCALES:
            raise ValueError(f"scale: one of {', '.join(SCALES)}, got {scale!r}")
        base = cls(scale=scale, **SCALES[scale])
        return replace(base, **{k: v for k, v in changes.items() if v is not None})

    @property
    def success(self) -> str:
        return TASK_SUCCESS[self.task]


def draw_docks(exp: DockingExperiment) -> tuple[list[tuple[float, ...]], list[tuple[float, ...]]]:
    """``(train docks, unseen docks)``: drawn once per task from the same range around the workspace
    centre (the augmentation's default ranges), with different seeds; an unseen dock is redrawn when it
    lies within 2 cm and 2 deg of a train dock."""
    from dockanywhere.core.docks.proposals import SampleSpec, sample_docks
    from dockanywhere.core.sim.envs import NOMINAL_DOCK

    def draw(n: int, seed: int, avoid: list) -> list[tuple[float, ...]]:
        out: list[tuple[float, ...]] = []
        for d in sample_docks(
            SampleSpec(count=n, seed=seed, budget=100 * n), np.asarray(NOMINAL_DOCK), np.zeros(2), episode=0
        ):
            if all(np.hypot(*(d[:2] - np.asarray(a)[:2])) > 0.02 or abs(d[2] - a[2]) > np.deg2rad(2) for a in avoid):
                out.append(tuple(round(float(v), 4) for v in d))
            if len(out) == n:
                return out
        raise ValueError(f"could not draw {n} distinct docks")

    train = draw(exp.train_docks, exp.seed + 101, [])
    return train, draw(exp.unseen_docks, exp.seed + 7919, train)


def _augment_arm(exp: DockingExperiment, arm: str, source: Path, train_docks, out: Path, progress: bool) -> dict:
    """The arm's augmented episodes (simulator-validated) at ``out``; returns its augment report."""
    from dockanywhere.core.dataset import open_dataset
    from dockanywhere.core.docks.placements import PlacementSpec
    from dockanywhere.core.pipeline import AugmentConfig, augment
    from dockanywhere.core.sim.envs import NOMINAL_DOCK
    from dockanywhere.core.sim.validate import keep_successes
    from dockanywhere.core.synthesis.actions import ActionConfig

    docks = [(d[0], d[1], NOMINAL_DOCK[2]) for d in train_docks] if arm == "dp3+translation" else train_docks
    placements = PlacementSpec()
    if arm == "dp3+dockanywhere+placements":
        placements = PlacementSpec(
            count=exp.placements, xy_m=exp.placement_xy_m, yaw_deg=exp.placement_yaw_deg, seed=exp.seed
        )
    cfg = AugmentConfig(
        docks=tuple((float(d[0]), float(d[1]), float(d[2])) for d in docks),
        placements=placements,
        actions=ActionConfig(scale_frames=True),
    )
    raw = out.with_name(out.stem + "_raw.zarr")
    report = augment(open_dataset(source), raw, cfg, overwrite=True, progress=progress, allow_empty=True)
    if report["output"] is None:
        return report
    return keep_successes(raw, report, exp.task, out, progress=progress, allow_empty=True, overwrite=True)


def _combine(source: Path, augmented: Path | None, out: Path) -> int:
    """Source episodes, then the augmented ones, in one dataset (what an augmented arm trains on)."""
    from dockanywhere.core.dataset import DatasetWriter, open_dataset

    a = open_dataset(source)
    b = open_dataset(augmented) if augmented is not None else None
    K = len(a.attrs.objects)
    with DatasetWriter(out, a.attrs, overwrite=True) as w:
        for i, ep in enumerate(a):
            w.add_episode(**ep.written(source_episode=i, object_transform=np.broadcast_to(np.eye(4), (K, 4, 4))))
        for ep in b or ():
            w.add_episode(
                **ep.written(
                    object_transform=ep.object_transform
                    if ep.object_transform is not None
                    else np.broadcast_to(np.eye(4), (K, 4, 4))
                )
            )
        return w.num_episodes


def steps_budget(exp: DockingExperiment, source: Path) -> int:
    """Optimizer steps every arm gets: the scale's, or ``epochs`` passes over the source's frames."""
    if exp.optimizer_steps is not None:
        return exp.optimizer_steps
    from dockanywhere.core.dataset import open_dataset

    return exp.epochs * math.ceil(open_dataset(source).num_frames / exp.batch_size)


def _eval_plan(exp: DockingExperiment, train_docks, unseen_docks) -> dict[str, dict[tuple, list[int]]]:
    """Condition -> {dock: env seeds}: ``eval_episodes`` new scenes per condition, spread over its docks
    (seeds from 1000 + seed on: the recorder uses seed, seed + 1, ... so these were never recorded)."""
    from dockanywhere.core.sim.envs import NOMINAL_DOCK

    seeds = list(range(1000 + exp.seed, 1000 + exp.seed + exp.eval_episodes))
    plan = {}
    for cond, docks in (
        ("source_dock", [tuple(NOMINAL_DOCK)]),
        ("train_docks", train_docks),
        ("unseen_docks", unseen_docks),
    ):
        per: dict[tuple, list[int]] = {tuple(float(v) for v in d): [] for d in docks}
        keys = list(per)
        for i, s in enumerate(seeds):
            per[keys[i % len(keys)]].append(s)
        plan[cond] = {k: v for k, v in per.items() if v}
    return plan


def run_experiment(exp: DockingExperiment, out: str | Path, progress: bool = True) -> dict:
    """Run every step into ``out``; returns the results dict (also written as ``results.json``,
    ``results.md`` and ``success_vs_distance.png``). Finished steps are reused when ``out`` already
    holds them (training resumes), so an interrupted run continues."""
    from dockanywhere.core.dataset import open_dataset
    from dockanywhere.core.sim.dp3_policy import dp3_factory
    from dockanywhere.core.sim.evaluate import evaluate
    from dockanywhere.core.sim.record import record
    from dockanywhere.core.training import train
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    source = out / "source.zarr"
    rec = record(exp.task, exp.source_episodes, exp.seed, source, overwrite=True)
    train_docks, unseen_docks = draw_docks(exp)
    steps = steps_budget(exp, source)
    plan = _eval_plan(exp, train_docks, unseen_docks)
    arms: dict[str, dict] = {}
    rows: list[dict] = []
    for arm in exp.arms:
        data = out / "data" / f"{arm}.zarr"
        aug = None
        if arm != "dp3":
            aug = _augment_arm(exp, arm, source, train_docks, out / "data" / f"{arm}_augmented.zarr", progress)
        kept = None if aug is None or aug["output"] is None else Path(aug["output"])
        n_eps = _combine(source, kept, data)
        run_dir = out / "runs" / arm.replace("+", "_")
        result = train(
            data,
            run_dir,
            preset=exp.preset,
            epochs=10**6,
            max_steps=steps,
            batch_size=exp.batch_size,
            device=exp.device,
            seed=exp.seed,
            progress=progress,
            resume=True,
            num_points=exp.num_points,
            config_overrides=exp.overrides or None,
            checkpoint_every=10**6,
        )
        factory, attrs, n = dp3_factory(run_dir, device="cpu" if exp.device == "auto" else exp.device)
        arms[arm] = {
            "train": {
                "episodes": n_eps,
                "frames": open_dataset(data).num_frames,
                "optimizer_steps": result.global_step,
                "final_loss": result.final_train_loss,
                "samples_per_s": result.samples_per_s,
            },
            "augment": None if aug is None else _augment_summary(aug),
        }
        for cond, cases in plan.items():
            with tqdm(
                total=sum(len(v) for v in cases.values()), unit="ep", desc=f"eval {arm} {cond}", disable=not progress
            ) as bar:
                table = evaluate(
                    factory,
                    exp.task,
                    [],
                    0,
                    0,
                    attrs=attrs,
                    num_points=n,
                    cases=cases,
                    success=exp.success,
                    max_steps=exp.eval_max_steps,
                    on_episode=functools.partial(_advance, bar),
                )
            ok = table["overall"]["success"]
            rows.append(
                {
                    "task": exp.task,
                    "arm": arm,
                    "condition": cond,
                    "episodes": table["overall"]["episodes"],
                    "successes": ok,
                    "success_rate": round(ok / table["overall"]["episodes"], 4),
                    "per_dock": [{k: r[k] for k in ("dock", "success", "episodes")} for r in table["docks"]],
                }
            )
    results = {
        "protocol": {
            "task": exp.task,
            "scale": exp.scale,
            "device": exp.device,
            "eval_scenes": "new",
            "success": exp.success,
            "optimizer_steps": {a: arms[a]["train"]["optimizer_steps"] for a in arms},
            "train_docks": [list(d) for d in train_docks],
            "unseen_docks": [list(d) for d in unseen_docks],
            "source_dock": list(plan["source_dock"])[0],
            "seeds": {
                "recorded": rec["seeds"],
                "eval": sorted({s for c in plan.values() for v in c.values() for s in v}),
            },
            "experiment": asdict(exp),
        },
        "rows": rows,
        "arms": arms,
    }
    write_results(results, out)
    return results


def _advance(bar, done: int, total: int) -> None:
    bar.update(done - bar.n)


def _augment_summary(report: dict) -> dict:
    refused: dict[str, int] = {}
    for r in report["rejected"]:
        refused[r["reason"]] = refused.get(r["reason"], 0) + 1
    return {"kept": len(report["episodes"]), "refused": refused, "simulation": report.get("simulation")}
