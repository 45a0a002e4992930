"""The paper's docking experiment, well posed: does DockAnywhere data make DP3 work at docks it never
saw, on the scenes it was shown and on new ones?

Protocol per task (:mod:`.protocol` holds the constants, the scales and the dock geometry):

1. record ``source_episodes`` expert demos at the nominal (source) dock with the task's own scene
   randomisation (seeds ``seed ..``; seeds solved at their reset are passed over, the kept ones are
   the *demo* scenes);
2. draw the train docks once, stratified over both sides of the source and both yaw signs, and the
   unseen docks of the seed range: ``near_docks`` inside the trained docks' span, ``far_docks`` 15-25 %
   of its width beyond it (:class:`~.protocol.DockPlan`);
3. build one training set per arm (:data:`~.protocol.ARMS`), each the source demos plus its
   augmentation, simulator-validated (only replayed successes kept): ``dp3`` nothing;
   ``dp3+translation`` the train docks without their yaw (DemoGen's space); ``dp3+dockanywhere`` the
   train docks; ``dp3+placements`` the source dock with ``train_docks x placements`` object placements
   (the control: as many episodes as the next arm asks, no new dock); ``dp3+dockanywhere+placements``
   the train docks x ``placements`` placements;
4. train the same DP3 for the same number of optimizer steps on each, once per train seed;
5. evaluate every model closed loop at the source dock and every unseen dock, each on every scene:
   ``demo`` (the recorded seeds: exactly a demo's layout), ``new`` (fresh seeds of the seed range,
   ``dev`` or ``final``) and optionally ``near`` (a demo layout with every object moved within 2 cm and
   15 deg); success as the task's registry entry says
   (:attr:`~dockanywhere.core.tasks.TaskSpec.observed_success`).

Outputs in ``out``: ``results.json`` (protocol, one row per episode, cells with Wilson intervals, the
endpoints E1 and E2 with bootstrap intervals), ``results.md`` and ``success_vs_distance.png``
(:mod:`.report`), with the datasets, runs and per-model evaluations beside them. Finished steps are
reused when ``out`` already holds them for the same settings: the recording, each arm's data, each
model (training resumes from its last checkpoint) and each model's evaluation; an arm whose data are
rebuilt loses its models and evaluations.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_json_atomic
from ..report import AugmentReport
from .protocol import (
    ARMS,
    NEAREST_KEYS,
    RECORD_POINTS,
    DockingExperiment,
    DockPlan,
    near_moves,
    nearest_distances,
    new_scene_seeds,
)
from .report import summarise, write_results

__all__ = ["ARMS", "DockingExperiment", "run_experiment", "steps_budget"]


@dataclass(frozen=True)
class Scene:
    """One evaluation scene: its name (``demo``, ``new`` or ``near``), the env seed that builds it and,
    for ``near``, the objects moved after the reset (``{name: M (4, 4) world}``) and the move itself."""

    scene: str
    env_seed: int
    objects: dict[str, np.ndarray] | None = None
    move: dict[str, list[float]] | None = None


def _cached(path: Path, key: Any) -> Any | None:
    """The ``value`` stored at ``path`` when it was stored under the same ``key`` (JSON-equal), else None."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc.get("value") if doc.get("key") == json.loads(json.dumps(key, default=str)) else None


def _store(path: Path, key: Any, value: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"key": json.loads(json.dumps(key, default=str)), "value": value}, indent=1)


def _record_source(exp: DockingExperiment, out: Path, env) -> tuple[Path, dict]:
    """The source demos at ``out/source.zarr`` and the recorder's summary (seeds kept, failed and
    solved at reset), reused when recorded with the same settings."""
    from dockanywhere.core.sim.record import record

    source = out / "source.zarr"
    key = {"task": exp.task, "episodes": exp.source_episodes, "seed": exp.seed, "num_points": RECORD_POINTS}
    rec = _cached(out / "source.json", key)
    if rec is None or not source.exists():
        rec = record(exp.task, exp.source_episodes, exp.seed, source, num_points=RECORD_POINTS, overwrite=True, env=env)
        rec = {k: rec[k] for k in ("seeds", "failed_seeds", "solved_at_reset_seeds", "frames", "complete")}
        _store(out / "source.json", key, rec)
    return source, rec


def _scenes(exp: DockingExperiment, rec: dict, env) -> list[Scene]:
    """The evaluation scenes, in order: demo, new, then near (the demo seeds with objects moved)."""
    from dockanywhere.core import frames
    from dockanywhere.core.sim.envs import NOMINAL_DOCK, object_pose, reset
    from dockanywhere.core.tasks import task_spec

    demo = [int(s) for s in rec["seeds"][: exp.demo_scenes]]
    new = new_scene_seeds(exp)
    tried = set(rec["seeds"]) | set(rec["failed_seeds"]) | set(rec["solved_at_reset_seeds"])
    if tried & set(new):
        raise ValueError(f"new scenes {sorted(tried & set(new))} were tried by the recorder")
    out = [Scene("demo", s) for s in demo] + [Scene("new", s) for s in new]
    if "near" in exp.scenes:
        names = [n for n, _ in task_spec(exp.task).objects]
        for s, move in zip(demo, near_moves(exp, demo, names), strict=True):
            reset(env, s, NOMINAL_DOCK)
            objects = {
                n: frames.planar_motion_about(
                    object_pose(env, n)[:3, 3], np.array([move[n][0], move[n][1], np.deg2rad(move[n][2])])
                )
                for n in names
            }
            out.append(Scene("near", s, objects, move))
    return out


def _arm_config(exp: DockingExperiment, arm: str, plan: DockPlan):
    """The augmentation an arm's data come from (None for ``dp3``)."""
    from dockanywhere.core.augment import AugmentConfig
    from dockanywhere.core.docks.placements import PlacementSpec
    from dockanywhere.core.synthesis.actions import ActionConfig

    if arm == "dp3":
        return None
    train = [tuple(float(v) for v in d) for d in plan.train]
    docks = {
        "dp3+translation": [(d[0], d[1], plan.source[2]) for d in train],
        "dp3+placements": [plan.source],
    }.get(arm, train)
    count = {"dp3+placements": exp.train_docks * exp.placements, "dp3+dockanywhere+placements": exp.placements}
    placements = PlacementSpec()
    if arm in count:
        placements = PlacementSpec(
            count=count[arm], xy_m=exp.placement_xy_m, yaw_deg=exp.placement_yaw_deg, seed=exp.seed
        )
    return AugmentConfig(
        docks=tuple((float(d[0]), float(d[1]), float(d[2])) for d in docks),
        placements=placements,
        actions=ActionConfig(scale_frames=True),
    )


def _arm_data(exp: DockingExperiment, arm: str, source: Path, plan: DockPlan, out: Path, progress: bool) -> dict:
    """Build (or reuse) ``out/data/<arm>.zarr``, the source demos plus the arm's simulator-validated
    augmentation; returns its summary (episodes, frames, what the augmentation asked and kept)."""
    from dockanywhere.core.augment import augment_validated
    from dockanywhere.core.dataset import open_dataset

    cfg = _arm_config(exp, arm, plan)
    data = out / "data" / f"{arm}.zarr"
    key = {
        "source": json.loads((out / "source.json").read_text())["key"],
        "config": None if cfg is None else asdict(cfg),
    }
    summary = _cached(out / "data" / f"{arm}.json", key)
    if summary is not None and data.exists():
        return summary
    tag = _tag(arm)
    shutil.rmtree(out / "runs" / tag, ignore_errors=True)  # models of other data
    for f in (out / "evals").glob(f"{tag}_seed*.json"):
        f.unlink()
    kept, aug = None, None
    if cfg is not None:
        src = open_dataset(source)
        kept_path = data.with_name(f"{arm}_kept.zarr")
        report = augment_validated(src, kept_path, cfg, exp.task, overwrite=True, progress=progress, allow_empty=True)
        kept = None if report.output is None else Path(report.output)
        aug = {"requested": src.num_episodes * cfg.outputs_per_episode, **_augment_summary(report)}
    episodes = _combine(source, kept, data)
    summary = {"episodes": episodes, "frames": open_dataset(data).num_frames, "augment": aug}
    _store(out / "data" / f"{arm}.json", key, summary)
    return summary


def _tag(arm: str) -> str:
    return arm.replace("+", "_")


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
            moved = ep.object_transform if ep.object_transform is not None else np.broadcast_to(np.eye(4), (K, 4, 4))
            w.add_episode(**ep.written(object_transform=moved))
        return w.num_episodes


def steps_budget(exp: DockingExperiment, source: Path) -> int:
    """Optimizer steps every model gets: the scale's, or ``epochs`` passes over the source's frames."""
    if exp.optimizer_steps is not None:
        return exp.optimizer_steps
    from dockanywhere.core.dataset import open_dataset

    return exp.epochs * math.ceil(open_dataset(source).num_frames / exp.batch_size)


def _train_model(
    exp: DockingExperiment, arm: str, train_seed: int, out: Path, steps: int, frames: int, progress: bool
) -> dict:
    """Train (or resume) ``out/runs/<arm>/seed<k>`` on the arm's data (``frames`` frames), checkpointing
    about ten times; returns the model's summary."""
    from dockanywhere.core.training import train

    run_dir = out / "runs" / _tag(arm) / f"seed{train_seed}"
    epochs = math.ceil(steps / max(math.ceil(frames / exp.batch_size), 1))
    result = train(
        out / "data" / f"{arm}.zarr",
        run_dir,
        preset=exp.preset,
        epochs=10**6,
        max_steps=steps,
        batch_size=exp.batch_size,
        device=exp.device,
        seed=train_seed,
        progress=progress,
        resume=True,
        num_points=exp.num_points,
        config_overrides=exp.overrides or None,
        checkpoint_every=max(epochs // 10, 1),
    )
    return {
        "arm": arm,
        "train_seed": train_seed,
        "optimizer_steps": result.global_step,
        "final_loss": result.final_train_loss,
        "samples_per_s": result.samples_per_s,
        "run_dir": str(run_dir.relative_to(out)),
    }


def _eval_model(
    exp: DockingExperiment, model: dict, plan: DockPlan, scenes: list[Scene], out: Path, env, key: dict, progress: bool
) -> list[dict]:
    """One row per (eval dock, scene) episode of one model (reused from ``out/evals`` when the
    protocol and the model are the same); every dock plays every scene, in :func:`_scenes`' order."""
    from dockanywhere.core.sim.dp3_policy import dp3_factory
    from dockanywhere.core.sim.evaluate import EvalPlan, ObsSpec, evaluate
    from tqdm import tqdm

    arm, ts = model["arm"], model["train_seed"]
    path = out / "evals" / f"{_tag(arm)}_seed{ts}.json"
    key = {**key, "model": {k: model[k] for k in ("arm", "train_seed", "optimizer_steps", "final_loss")}}
    rows = _cached(path, key)
    if rows is not None:
        return rows
    factory, attrs, n = dp3_factory(out / model["run_dir"], device="cpu" if exp.device == "auto" else exp.device)
    docks = [d for d, _ in plan.eval]
    cases = {d: [s.env_seed for s in scenes] for d in docks}
    objects = {d: [s.objects for s in scenes] for d in docks}
    with tqdm(total=len(docks) * len(scenes), unit="ep", desc=f"eval {arm} seed {ts}", disable=not progress) as bar:
        table = evaluate(
            factory,
            EvalPlan.from_cases(exp.task, cases, objects, max_steps=exp.eval_max_steps, success=exp.success),
            ObsSpec(attrs, num_points=n),
            on_episode=functools.partial(_advance, bar),
            env=env,
        )
    near = nearest_distances(np.array(docks), plan.trained)
    rows = []
    for i, ((dock, cond), got) in enumerate(zip(plan.eval, table.docks, strict=True)):
        assert np.allclose(got.dock, dock)  # evaluate keeps the plan's order
        for scene, ok, steps in zip(scenes, got.per_episode, got.steps, strict=True):
            rows.append(
                {
                    "task": exp.task,
                    "arm": arm,
                    "train_seed": ts,
                    "dock": list(dock),
                    "dock_condition": cond,
                    "scene": scene.scene,
                    "env_seed": scene.env_seed,
                    "success": bool(ok),
                    "steps": int(steps),
                    **dict(zip(NEAREST_KEYS, near[i].round(4).tolist(), strict=True)),
                }
            )
    _store(path, key, rows)
    return rows


def _protocol(exp: DockingExperiment, rec: dict, plan: DockPlan, scenes: list[Scene], steps: int) -> dict:
    """What every run of the experiment shares (merged runs must agree on all of it)."""
    return {
        "task": exp.task,
        "scale": exp.scale,
        "seed_range": exp.seed_range,
        "success": exp.success,
        "optimizer_steps": steps,
        **plan.describe(),
        "scenes": {
            "demo": [s.env_seed for s in scenes if s.scene == "demo"],
            "new": [s.env_seed for s in scenes if s.scene == "new"],
            "near": [{"env_seed": s.env_seed, "move": s.move} for s in scenes if s.scene == "near"],
        },
        "recorder": {k: rec[k] for k in ("seeds", "failed_seeds", "solved_at_reset_seeds")},
        "bootstrap": {"resamples": exp.bootstrap_resamples, "seed": exp.bootstrap_seed},
        "experiment": exp.shared(),
    }


def run_experiment(exp: DockingExperiment, out: str | Path, progress: bool = True) -> dict:
    """Run every step into ``out`` (see the module doc); returns the results dict, also written as
    ``results.json``, ``results.md`` and ``success_vs_distance.png``."""
    from dockanywhere.core.sim.envs import make_env

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(exp.task)  # one rendering env records the demos and plays every evaluation
    try:
        source, rec = _record_source(exp, out, env)
        plan = DockPlan.draw(exp)
        scenes = _scenes(exp, rec, env)
        steps = steps_budget(exp, source)
        protocol = _protocol(exp, rec, plan, scenes, steps)
        arms: dict[str, dict] = {}
        models: list[dict] = []
        rows: list[dict] = []
        for arm in exp.arms:
            arms[arm] = _arm_data(exp, arm, source, plan, out, progress)
            for ts in exp.train_seeds:
                models.append(_train_model(exp, arm, ts, out, steps, arms[arm]["frames"], progress))
                rows += _eval_model(exp, models[-1], plan, scenes, out, env, {"protocol": protocol}, progress)
    finally:
        env.close()
    results = summarise({"protocol": protocol, "arms": arms, "models": models, "episodes": rows})
    write_results(results, out)
    return results


def _advance(bar, done: int, total: int) -> None:
    bar.update(done - bar.n)


def _augment_summary(report: AugmentReport) -> dict:
    refused: dict[str, int] = {}
    for r in report.rejected:
        refused[r.reason.value] = refused.get(r.reason.value, 0) + 1
    simulation = None if report.simulation is None else report.simulation.to_json()
    return {"kept": len(report.episodes), "refused": refused, "simulation": simulation}
