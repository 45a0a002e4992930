"""Open-loop replay of a dataset in the simulator, with point-cloud fidelity per frame.

For every episode: rebuild the scene from ``meta/env_seed``, put the base at
``meta/base_pose``, then for each frame render the fixed camera (the dataset's ``camera``
attribute), crop it with the dataset's own crop box (:func:`source_crop`) and sample it to the
dataset's N with the recorder's FPS, so that the unmodified source reads a Chamfer of ~0,
compare the dataset's cloud with the rendered one (:mod:`.metrics`), compare the
dataset's EE state with the simulated TCP, and execute the frame's action (world target ->
base frame, :func:`.control.sim_action`). Success is the task's own ``success`` at any step
(``success``) and at the last step (``success_at_end``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.dataset import SourceDataset, open_dataset
from dockanywhere.core.dataset.clouds import Workspace
from dockanywhere.core.dataset.simulated import sim_attrs
from dockanywhere.core.tasks import task_spec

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
    tcp_pose,
)
from .metrics import FidelityAccumulator, Rendered, error_stats_deg, error_stats_mm
from .observe import Observer, joint_positions, sample_cloud
from .record import _success

#: the margin (m) around the dataset's own points when they are the only bound of its crop: wide
#: enough for depth quantisation (~1 mm), narrow enough to leave out the table top below the
#: recorder's 5 mm floor
BOUNDS_MARGIN_M = 0.002


def _box(value) -> Workspace | None:
    """A crop box from ``{low, high}`` or ``[low, high]`` (each 3 values, m), else None."""
    if isinstance(value, dict) and {"low", "high"} <= set(value):
        low, high = value["low"], value["high"]
    elif isinstance(value, list | tuple) and len(value) == 2:
        low, high = value
    else:
        return None
    try:
        return Workspace(_xyz(low), _xyz(high))
    except (TypeError, ValueError):
        return None


def _xyz(values) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def points_bounds(src: SourceDataset, margin: float = BOUNDS_MARGIN_M) -> Workspace:
    """The axis-aligned box of every episode's points (world m), grown by ``margin`` on each side;
    read one episode at a time."""
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for i in range(src.num_episodes):
        xyz = src.episode(i).point_cloud[..., :3].reshape(-1, 3)
        low, high = np.minimum(low, xyz.min(0)), np.maximum(high, xyz.max(0))
    return Workspace(tuple(low - margin), tuple(high + margin))


def source_crop(src: SourceDataset, workspace: Workspace | None = None) -> tuple[Workspace, str]:
    """The crop box the dataset's clouds were made with, and where it comes from.

    In order: ``workspace`` (``"argument"``); the ``dockanywhere_sim`` attribute's box, written by
    the recorder and the importers (``"dockanywhere_sim"``); the ``dockanywhere`` attribute's
    extension ``workspace_box`` (``"workspace_box"``); else the box of the dataset's own points
    with :data:`BOUNDS_MARGIN_M` (``"points"``).
    """
    if workspace is not None:
        return workspace, "argument"
    box = _box((sim_attrs(src.path) or {}).get("workspace"))
    if box is not None:
        return box, "dockanywhere_sim"
    box = _box((src.attrs.extensions or {}).get("workspace_box"))
    if box is not None:
        return box, "workspace_box"
    return points_bounds(src), "points"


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


class _Progress:
    """One update per replayed episode on stderr: a tqdm bar on a terminal, else a plain line."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.done = total, enabled, 0
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="ep", desc="replay", file=sys.stderr, disable=False)

    def episode(self, rep: dict, seconds: float) -> None:
        self.done += 1
        if not self.enabled:
            return
        chamfer = rep.get("chamfer_mm", {}).get("all", {}).get("median")
        if self.bar is not None:
            self.bar.set_postfix(success=rep["success"], chamfer_mm=chamfer, refresh=False)
            self.bar.update(1)
            return
        print(
            f"replay: episode {rep['episode']} ({self.done}/{self.total}): success {rep['success']}, "
            f"{rep['frames']} frames, Chamfer median {chamfer} mm, {seconds:.1f} s",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def replay(
    dataset: str | Path | SourceDataset,
    task: str,
    report: str | Path | None = None,
    *,
    workspace: Workspace | None = None,
    episodes: list[int] | None = None,
    env=None,
    reference: int | None = REFERENCE_SCALE,
    progress: bool = True,
) -> dict:
    """Replay ``dataset`` (a path or an opened SourceDataset) in ``task`` open loop.

    The reference render is the dataset's own: its ``camera`` attribute (without one, the default
    :class:`CameraSetup`, and the report's ``camera`` says ``default``), cropped with
    :func:`source_crop` and sampled to the dataset's N with the recorder's FPS. workspace: overrides
    the crop. episodes: indices (default all). env: reuse a dock env of ``task`` built with the
    same camera (saves ~10 s of start-up; its own reference camera, if any, is used). reference:
    the reference camera's scale for accuracy (None: accuracy against the dataset camera's render).
    progress: one update per episode on stderr. Memory does not grow with episodes: each keeps
    its summary only. Returns the report dict (``episodes``: per-episode success, Chamfer, accuracy,
    EE error; ``overall``) and writes it as JSON to ``report`` when given.
    """
    t0 = time.perf_counter()
    src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
    task_spec(task)
    spec = src.attrs.camera
    has_camera = spec is not None
    camera = CameraSetup.from_spec(spec) if spec is not None else CameraSetup()
    crop, crop_from = source_crop(src, workspace)
    own = env is None
    if own:
        # xyz only: the metrics need no colour, and pointcloud mode would merge the reference camera
        env = make_env(task, camera=camera, obs_mode=OBS_XYZ, reference_scale=reference)
    elif not _same_camera(env, camera):
        raise ValueError("replay: the env's camera differs from the dataset's camera attribute")
    indices = [int(i) for i in (episodes if episodes is not None else range(src.num_episodes))]
    bar = _Progress(len(indices), progress)
    try:
        observer = Observer(env, src.attrs, src.num_points, crop, src.channels == 6)
        scale = reference_scale(env)
        total, reps = FidelityAccumulator(), []
        for i in indices:
            t_ep = time.perf_counter()
            rep, acc = replay_episode(env, src, i, observer)
            reps.append(rep)
            total.merge(acc)
            bar.episode(rep, time.perf_counter() - t_ep)
    finally:
        bar.close()
        if own:
            env.close()
    n_ok = sum(r["success"] for r in reps)
    out = {
        "dataset": str(src.path),
        "task": task,
        "camera": "dataset" if has_camera else "default (the dataset has no camera attribute)",
        "camera_size": [camera.width, camera.height],
        "workspace": crop.to_dict(),
        "workspace_from": crop_from,
        "num_points": src.num_points,
        "reference_scale": scale,
        "episodes": reps,
        "overall": {"episodes": len(reps), "success": n_ok, "success_rate": n_ok / max(len(reps), 1)} | total.summary(),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    if report is not None:
        write_json_atomic(report, out, indent=1)
    return out
