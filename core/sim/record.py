"""Record scripted-expert demonstrations at one dock into a contract-v1 dataset.

Each episode: seeded reset at the dock, then per 20 Hz step the observation (cropped and
farthest-point-sampled world point cloud with labels, state, joint positions) is stored with
the expert's action, an absolute world TCP target plus gripper command. The env executes
exactly the stored float32 row (converted to the base frame), so replaying the dataset
reproduces the recording. Episodes that do not reach the task's success are dropped; after
the first success frame ``tail`` more frames are kept (the arm holding still), so replays
of edited data do not hinge on the very last step.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr
from dockanywhere.core.dataset import DatasetWriter
from dockanywhere.core.dataset.clouds import Workspace
from dockanywhere.core.dataset.simulated import SIM_ATTR
from dockanywhere.core.tasks import task_spec

from .control import action_rows, sim_action
from .envs import NOMINAL_DOCK, OBS_RGB, OBS_XYZ, CameraSetup, base_pose, camera_params, make_env, reset
from .expert import OPEN, STEPWISE, ScriptedExpert
from .observe import Observer, contract_attrs

#: root attribute (beside ``dockanywhere``) describing how a sim dataset was made


def _success(info: dict) -> bool:
    return bool(np.asarray(info["success"]).reshape(-1)[0])


def run_expert_episode(
    env, task: str, observer: Observer, seed: int, dock, max_steps: int, tail: int = 5, expert: str = STEPWISE
) -> dict:
    """One expert episode. Returns ``{frames: {key: (T, ...) arrays}, success: bool, first_success: int | None,
    solved_at_reset: bool}``; a scene the task counts as solved at its reset is not played (no frames).

    frames keys: point_cloud ``(T, N, C) f32`` world, point_label ``(T, N) u8``, state
    ``(T, Ds) f32``, joint_pos ``(T, 7) f32``, action ``(T, Da) f32`` world targets.
    expert: the scripted expert's approach style (:data:`expert.STYLES`).
    """
    attrs = observer.attrs
    obs, info = reset(env, seed, dock)
    if _success(info):  # e.g. PickCube's goal drawn where the cube already lies: nothing to demonstrate
        return {"frames": {}, "success": False, "first_success": None, "solved_at_reset": True}
    scripted = ScriptedExpert(env, task, expert, seed)
    keys = ("point_cloud", "point_label", "state", "joint_pos", "action")
    rows: dict[str, list] = {k: [] for k in keys}
    last, first = OPEN, None
    for t in range(max_steps):
        fr = observer.frame(obs, last)
        pose, grip = scripted.next()
        row = action_rows(pose[None], np.array([grip]), attrs)[0]
        obs, _, _, _, info = env.step(sim_action(row, attrs, base_pose(env)))
        last = grip
        for k in keys[:-1]:
            rows[k].append(fr[k])
        rows["action"].append(row)
        if first is None and _success(info):
            first = t
        if first is not None and t >= first + tail:
            break
    frames = {k: np.stack(v) for k, v in rows.items()}
    return {"frames": frames, "success": first is not None, "first_success": first, "solved_at_reset": False}


@dataclass
class _Attempts:
    """The seeds tried so far, by outcome, and the frame count of each kept episode."""

    kept: list[int] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)
    solved_at_reset: list[int] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)


def _record_seeds(
    writer: DatasetWriter,
    env,
    task: str,
    observer: Observer,
    seeds: range,
    episodes: int,
    dock,
    *,
    tail: int,
    expert: str,
) -> _Attempts:
    """Play ``seeds`` in order at ``dock`` (x m, y m, yaw rad world) until ``episodes`` succeed, writing
    each success."""
    tried = _Attempts()
    for s in seeds:
        ep = run_expert_episode(env, task, observer, s, dock, task_spec(task).max_steps, tail, expert)
        if ep["solved_at_reset"]:
            tried.solved_at_reset.append(s)
            continue
        if not ep["success"]:
            tried.failed.append(s)
            continue
        f = ep["frames"]
        writer.add_episode(
            f["point_cloud"],
            f["state"],
            f["action"],
            base_pose=np.asarray(dock),
            point_label=f["point_label"],
            joint_pos=f["joint_pos"],
            env_seed=s,
        )
        tried.kept.append(s)
        tried.frames.append(len(f["action"]))
        if len(tried.kept) == episodes:
            break
    return tried


def _sim_attribute(task: str, workspace: Workspace, num_points: int, rgb: bool, tail: int, expert: str) -> dict:
    """The :data:`SIM_ATTR` attribute: how the episodes were recorded."""
    return {
        "task": task,
        "env_id": task_spec(task).dock_env_id,
        "control_mode": "pd_ee_pose",
        "workspace": workspace.to_dict(),
        "num_points": num_points,
        "rgb": rgb,
        "tail": tail,
        "expert": expert,
    }


def record(
    task: str,
    episodes: int,
    seed: int,
    out: str | Path,
    *,
    num_points: int = 1024,
    dock: Sequence[float] = NOMINAL_DOCK,
    camera: CameraSetup | None = None,
    workspace: Workspace | None = None,
    rotation: str = "rot6d",
    rgb: bool = False,
    max_attempts: int | None = None,
    tail: int = 5,
    overwrite: bool = False,
    env=None,
    expert: str = STEPWISE,
) -> dict:
    """Record ``episodes`` successful expert episodes of ``task`` at ``dock`` into ``out``.

    Seeds ``seed, seed + 1, ...`` are tried until ``episodes`` succeed (at most
    ``max_attempts``, default ``2 * episodes + 4``). ``meta/env_seed`` keeps each episode's
    seed, ``meta/base_pose`` the dock. env: reuse a dock env of ``task`` (its camera and
    observation mode then apply; ``camera`` and ``rgb`` must agree with them). expert: the
    scripted expert's style (stepwise, continuous, teleop). A seed whose scene is solved at its reset
    demonstrates nothing and is passed over. Returns a summary dict (seeds kept / failed / solved at
    reset, frames, seconds).
    """
    spec = task_spec(task)
    if episodes < 1 or num_points < 1:
        raise ValueError("episodes and num_points must be >= 1")
    dock = tuple(float(v) for v in dock)
    workspace = workspace or Workspace()
    t0 = time.perf_counter()
    own = env is None
    if own:
        env = make_env(task, dock=dock, camera=camera, obs_mode=OBS_RGB if rgb else OBS_XYZ)
    try:
        attrs = contract_attrs(spec, camera_params(env), rotation, workspace)
        observer = Observer(env, attrs, num_points, workspace, rgb)
        limit = max_attempts if max_attempts is not None else 2 * episodes + 4
        with DatasetWriter(out, attrs, overwrite=overwrite) as writer:
            seeds = range(seed, seed + limit)
            tried = _record_seeds(writer, env, task, observer, seeds, episodes, dock, tail=tail, expert=expert)
            if not tried.kept:
                raise RuntimeError(f"{task}: the expert succeeded in none of seeds {seed}..{seed + limit - 1}")
    finally:
        if own:
            env.close()
    sim = _sim_attribute(task, workspace, num_points, rgb, tail, expert)
    zarr.open_group(str(out), mode="r+").attrs[SIM_ATTR] = sim
    return {
        "task": task,
        "expert": expert,
        "out": str(out),
        "dock": list(dock),
        "seeds": tried.kept,
        "failed_seeds": tried.failed,
        "solved_at_reset_seeds": tried.solved_at_reset,
        "frames": tried.frames,
        "seconds": round(time.perf_counter() - t0, 2),
        "complete": len(tried.kept) == episodes,
    }
