"""Open-loop replay of a dataset in the simulator, with point-cloud fidelity per frame.

For every episode: rebuild the scene from ``meta/env_seed``, put the base at
``meta/base_pose``, then for each frame render the fixed camera (the dataset's ``camera``
attribute), compare the dataset's cloud with the rendered one (:mod:`.metrics`), compare the
dataset's EE state with the simulated TCP, and execute the frame's action (world target ->
base frame, :func:`.control.sim_action`). Success is the task's own ``success`` at any step
(``success``) and at the last step (``success_at_end``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.dataset import SourceDataset, open_dataset

from .control import sim_action
from .envs import (
    OBS_XYZ,
    REFERENCE_UID,
    CameraSetup,
    base_pose,
    camera_params,
    make_env,
    placement_of,
    reference_scale,
    reset,
    task_spec,
    tcp_pose,
)
from .metrics import FidelityAccumulator, Rendered, error_stats_deg, error_stats_mm
from .observe import Observer, Workspace, joint_positions, sample_cloud
from .record import _success, sim_attrs


def _workspace(src: SourceDataset, workspace: Workspace | None) -> Workspace:
    if workspace is not None:
        return workspace
    sim = sim_attrs(src.path) or {}
    ws = sim.get("workspace")
    return Workspace(tuple(ws["low"]), tuple(ws["high"])) if ws else Workspace()


def _same_camera(env, camera: CameraSetup) -> bool:
    got = camera_params(env)
    return bool(
        np.allclose(got["extrinsic"], camera.world_T_cam, atol=1e-5)
        and np.allclose(got["intrinsic"], camera.intrinsic, atol=1e-4)
        and (got["width"], got["height"]) == (camera.width, camera.height)
    )


def replay_episode(env, src: SourceDataset, index: int, observer: Observer) -> tuple[dict, FidelityAccumulator]:
    """Replay episode ``index`` of ``src`` in ``env``; returns (episode report, its fidelity accumulator)."""
    ep = src.episode(index)
    if ep.env_seed is None:
        raise ValueError(f"episode {index}: no meta/env_seed, cannot rebuild the scene")
    obs, _ = reset(env, ep.env_seed, ep.base_pose, placement_of(src.attrs.objects, ep.object_transform))
    acc = FidelityAccumulator()
    n, dense_ref = src.num_points, reference_scale(env) is not None
    state_pos = ep.ee_poses()[:, :3, 3]
    pos_err = np.zeros(ep.num_frames)
    joint_err = np.full(ep.num_frames, np.nan)
    first, ok = None, False
    for t in range(ep.num_frames):
        cloud = observer.cloud(obs)
        pts, lab = sample_cloud(cloud, n)
        rendered = Rendered(pts, lab, cloud.xyz, cloud.label)
        if dense_ref:
            dense = observer.cloud(obs, REFERENCE_UID)
            rendered.dense_xyz, rendered.dense_label = dense.xyz, dense.label
            rendered.dense_sampled_xyz, rendered.dense_sampled_label = sample_cloud(dense, n)
        acc.add_frame(ep.point_cloud[t, :, :3], None if ep.point_label is None else ep.point_label[t], rendered)
        pos_err[t] = np.linalg.norm(tcp_pose(env)[:3, 3] - state_pos[t])
        if ep.joint_pos is not None:  # how far the dataset's arm is from the simulated one
            joint_err[t] = np.abs(joint_positions(env) - ep.joint_pos[t]).max()
        obs, _, _, _, info = env.step(sim_action(ep.action[t], src.attrs, base_pose(env)))
        ok = _success(info)
        if ok and first is None:
            first = t
    rep = {
        "episode": int(index),
        "env_seed": int(ep.env_seed),
        "dock": [round(float(v), 6) for v in ep.base_pose],
        "source_episode": ep.source_episode,
        "frames": int(ep.num_frames),
        "success": first is not None,
        "success_at_end": ok,
        "first_success_frame": first,
        "state_pos_err_mm": error_stats_mm(pos_err),
    }
    if ep.joint_pos is not None:
        rep["joint_err_deg"] = error_stats_deg(joint_err)
    return rep | acc.summary(), acc


#: the reference camera renders this many times the dataset camera's pixels per axis (see metrics)
REFERENCE_SCALE = 4


def replay(
    dataset: str | Path | SourceDataset,
    task: str,
    report: str | Path | None = None,
    *,
    workspace: Workspace | None = None,
    episodes: list[int] | None = None,
    env=None,
    reference: int | None = REFERENCE_SCALE,
) -> dict:
    """Replay ``dataset`` (a path or an opened SourceDataset) in ``task`` open loop.

    workspace: the crop box the dataset was made with (default: the dataset's
    ``dockanywhere_sim`` attribute, else :class:`Workspace`'s default; augmented outputs do
    not carry that attribute). episodes: indices (default all). env: reuse a dock env of
    ``task`` built with the same camera (saves ~10 s of start-up; its own reference camera, if
    any, is used). reference: the reference camera's scale for accuracy (None: accuracy against
    the dataset camera's render). Returns the report dict
    (``episodes``: per-episode success, Chamfer, accuracy, EE error; ``overall``) and writes
    it as JSON to ``report`` when given.
    """
    t0 = time.perf_counter()
    src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
    task_spec(task)
    camera = CameraSetup.from_spec(src.attrs.camera) if src.attrs.camera is not None else CameraSetup()
    own = env is None
    if own:
        # xyz only: the metrics need no colour, and pointcloud mode would merge the reference camera
        env = make_env(task, camera=camera, obs_mode=OBS_XYZ, reference_scale=reference)
    elif not _same_camera(env, camera):
        raise ValueError("replay: the env's camera differs from the dataset's camera attribute")
    try:
        observer = Observer(env, src.attrs, src.num_points, _workspace(src, workspace), src.channels == 6)
        scale = reference_scale(env)
        total, reps = FidelityAccumulator(), []
        for i in episodes if episodes is not None else range(src.num_episodes):
            rep, acc = replay_episode(env, src, int(i), observer)
            reps.append(rep)
            total.merge(acc)
    finally:
        if own:
            env.close()
    n_ok = sum(r["success"] for r in reps)
    out = {
        "dataset": str(src.path),
        "task": task,
        "workspace": observer.workspace.to_dict(),
        "reference_scale": scale,
        "episodes": reps,
        "overall": {"episodes": len(reps), "success": n_ok, "success_rate": n_ok / max(len(reps), 1)} | total.summary(),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    if report is not None:
        write_json_atomic(report, out, indent=1)
    return out
