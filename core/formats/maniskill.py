"""Import ManiSkill 3 trajectories (``RecordEpisode`` / ``replay_trajectory`` ``.h5`` + ``.json``).

The files must hold point-cloud observations (``obs_mode="pointcloud"``). Per episode
``traj_<id>`` with ``T`` actions and ``T + 1`` observations, frame ``t`` of the dataset is
observation ``t``:

* points: ``obs/pointcloud/xyzw`` (world, m) and ``rgb``, cropped to the workspace box and
  farthest-point sampled to N like ``sim record``; labels from ``obs/pointcloud/segmentation``:
  robot links 1, each dynamic actor (the task's objects) 2, 3, ... in segmentation-id order,
  everything else (table, ground, markers) 0;
* ``data/joint_pos``: ``obs/agent/qpos`` arm joints; ``data/state``: ``obs/extra/tcp_pose``
  (world) per the layout of ``sim record`` (pose, last gripper command, finger opening);
* ``data/action``: absolute world TCP targets. ``pd_ee_pose`` rows (base frame) are carried to
  the world with the robot root pose; for delta or joint control modes the target is the pose
  reached at the next frame. The gripper column maps ManiSkill's +1 open / -1 closed to the
  contract's values;
* ``meta/base_pose``: the root pose of the robot (``env_states/articulations/panda``);
  ``meta/env_seed``: the JSON's episode seeds; the camera from ``obs/sensor_param`` when there
  is one camera; the task (``env_id``) in the attribute.

The segmentation ids name links and actors only in the scene they were rendered in, so the
env of ``env_info`` is built once (no rendering) to read its id map: mani-skill is needed.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from dockanywhere.core import frames
from dockanywhere.core.dataset import (
    CameraSpec,
    DatasetAttrs,
    DatasetError,
    DatasetWriter,
    ObjectSpec,
    RobotSpec,
)
from dockanywhere.core.sim.control import gripper_from_sim, pd_ee_pose_target
from dockanywhere.core.tasks import ARM_DOF, ROBOT_UID, task_of_env
from dockanywhere.core.vocabulary import LABEL_ROBOT
from tqdm import tqdm

from .clouds import sample_frames
from .config import ImportConfig, sim_layout
from .hdf5 import group_keys, open_h5, read

ABSOLUTE_EE_MODE = "pd_ee_pose"
POINTCLOUD_HINT = "(record with obs_mode='pointcloud')"


@dataclass
class Scene:
    """What the rebuilt env says about the recorded scene."""

    lut: np.ndarray  # (max_id + 1,) uint8: segmentation id -> contract label
    objects: tuple[ObjectSpec, ...]
    camera_sizes: dict[str, tuple[int, int]]  # sensor uid -> (width, height) pixels


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise DatasetError(f"{path}: missing (RecordEpisode writes the .json beside the .h5)")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({' '.join(str(e).split())})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("env_info"), dict) or "env_id" not in meta["env_info"]:
        raise DatasetError(f"{path}: env_info.env_id: missing")
    if not isinstance(meta.get("episodes"), list) or not meta["episodes"]:
        raise DatasetError(f"{path}: episodes: missing or empty")
    return meta


def episode_seed(ep: dict, json_path: Path) -> int:
    seed = ep.get("episode_seed", (ep.get("reset_kwargs") or {}).get("seed"))
    if isinstance(seed, list) and len(seed) == 1:
        seed = seed[0]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise DatasetError(f"{json_path}: episodes[{ep.get('episode_id')}].episode_seed: missing or not an integer")
    return seed


def rebuild_scene(env_info: dict) -> Scene:
    """Build ``env_info``'s env without rendering and read its segmentation ids and cameras."""
    try:
        import gymnasium as gym
        from mani_skill.utils.structs import Actor
    except ImportError:
        raise DatasetError("maniskill: importing needs mani-skill (scripts/setup_sim.sh installs it)") from None
    from dockanywhere.core.sim.envs import register_dock_envs

    register_dock_envs()
    kwargs = dict(env_info.get("env_kwargs") or {})
    kwargs.update(obs_mode="state_dict", render_backend="cpu", sim_backend="cpu", num_envs=1)
    try:
        env = gym.make(env_info["env_id"], **kwargs)
    except gym.error.Error as e:
        raise DatasetError(f"env_info.env_id: cannot build {env_info['env_id']!r} ({e})") from None
    try:
        u: Any = env.unwrapped  # ManiSkill's env, which gymnasium's stubs do not describe
        u.reset(seed=0)
        robot = u.agent.robot
        if robot.name != ROBOT_UID:
            raise DatasetError(f"env_info: robot {robot.name!r}; only the Panda ({ROBOT_UID!r}) is supported")
        ids: dict[int, int] = {}
        for link in robot.links:
            for i in np.asarray(link.per_scene_id).astype(int).ravel():
                ids[int(i)] = LABEL_ROBOT
        objects: list[ObjectSpec] = []
        for sid, obj in sorted(u.segmentation_id_map.items()):
            if isinstance(obj, Actor) and obj.px_body_type == "dynamic":
                label = 2 + len(objects)
                objects.append(ObjectSpec(name=obj.name, label=label))
                ids[int(sid)] = label
        lut = np.zeros(max([*ids, *u.segmentation_id_map, 0]) + 1, dtype=np.uint8)
        lut[list(ids)] = list(ids.values())
        sizes = {uid: (int(s.config.width), int(s.config.height)) for uid, s in u._sensors.items()}
        return Scene(lut, tuple(objects), sizes)
    finally:
        env.close()


def _camera(f, key: str, scene: Scene) -> CameraSpec | None:
    """The one camera of the recording (frame 0), or None with several (their clouds are merged)."""
    node = f.get(f"{key}/obs/sensor_param")
    uids = list(node) if node is not None else []
    if len(uids) != 1 or uids[0] not in scene.camera_sizes:
        return None
    uid = uids[0]
    ext = read(f, f"{key}/obs/sensor_param/{uid}/extrinsic_cv", (None, 3, 4))[0].astype(np.float64)
    K = read(f, f"{key}/obs/sensor_param/{uid}/intrinsic_cv", (None, 3, 3))[0].astype(np.float64)
    cam_T_world = np.vstack([ext, [0.0, 0.0, 0.0, 1.0]])
    w, h = scene.camera_sizes[uid]
    return CameraSpec(extrinsic=frames.invert(cam_T_world), intrinsic=K, width=w, height=h)


def _episode(f, key: str, control_mode: str, scene: Scene, cfg: ImportConfig, layouts) -> dict:
    """One trajectory group as contract frames (see the module docstring)."""
    actions = read(f, f"{key}/actions", (None, None)).astype(np.float64)
    T = len(actions)
    if T == 0:
        raise DatasetError(f"{Path(f.filename).name}: {key}/actions: empty")
    n = T + 1
    xyzw = read(f, f"{key}/obs/pointcloud/xyzw", (n, None, 4), POINTCLOUD_HINT)[:T]
    P = xyzw.shape[1]
    seg = read(f, f"{key}/obs/pointcloud/segmentation", (n, P, 1), POINTCLOUD_HINT)[:T, :, 0].astype(np.int64)
    rgb = read(f, f"{key}/obs/pointcloud/rgb", (n, P, 3), POINTCLOUD_HINT)[:T] if cfg.rgb else None
    qpos = read(f, f"{key}/obs/agent/qpos", (n, ARM_DOF + 2)).astype(np.float64)
    tcp7 = read(f, f"{key}/obs/extra/tcp_pose", (n, 7)).astype(np.float64)
    root = read(f, f"{key}/env_states/articulations/{ROBOT_UID}", (n, None)).astype(np.float64)
    if root.shape[1] < 7:
        raise DatasetError(
            f"{Path(f.filename).name}: {key}/env_states/articulations/{ROBOT_UID}: "
            f"{root.shape[1]} columns, need the root pose first (7)"
        )
    labels = scene.lut[np.clip(seg, 0, len(scene.lut) - 1)]
    points, point_label = sample_frames(
        xyzw[..., :3].astype(np.float64),
        xyzw[..., 3] > 0.5,
        cfg.workspace,
        cfg.num_points,
        rgb=rgb,
        labels=labels,
        key=f"{key}/obs/pointcloud",
    )
    state_layout, action_layout = layouts
    tcp = frames.pose7_to_matrix(tcp7)
    world_T_base = frames.pose7_to_matrix(root[0, :7])
    command = gripper_from_sim(actions[:, -1])  # contract values, default -1 open, +1 closed
    last = np.concatenate([[gripper_from_sim(np.array(1.0))], command[:-1]])  # frame 0: open
    opening = qpos[:T, ARM_DOF:].sum(axis=1)
    state = state_layout.rows(tcp[:T], np.stack([last, opening], axis=1), cfg.rotation)
    targets = pd_ee_pose_target(actions[:, :6], world_T_base) if control_mode == ABSOLUTE_EE_MODE else tcp[1:]
    action = action_layout.rows(targets, command, cfg.rotation)
    yaw = float(np.arctan2(world_T_base[1, 0], world_T_base[0, 0]))
    return {
        "point_cloud": points,
        "point_label": point_label,
        "state": state,
        "action": action,
        "joint_pos": qpos[:T, :ARM_DOF].astype(np.float32),
        "base_pose": np.array([world_T_base[0, 3], world_T_base[1, 3], yaw]),
    }


def import_maniskill(
    h5_path: str | os.PathLike,
    out: str | os.PathLike,
    *,
    json_path: str | os.PathLike | None = None,
    cfg: ImportConfig | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Convert a ManiSkill trajectory file into a contract-v1 dataset at ``out``; returns a summary dict.

    json_path: the episode metadata (default: the ``.h5`` with suffix ``.json``). Nothing is
    written under ``out`` unless every episode converts.
    """
    cfg = cfg or ImportConfig()
    h5_path = Path(h5_path)
    json_path = Path(json_path) if json_path is not None else h5_path.with_suffix(".json")
    if not h5_path.is_file():
        raise DatasetError(f"{h5_path}: no such file")
    meta = _read_json(json_path)
    env_info = meta["env_info"]
    default_mode = (env_info.get("env_kwargs") or {}).get("control_mode", ABSOLUTE_EE_MODE)
    with open_h5(h5_path) as f:
        groups = set(group_keys(f, "", "traj_"))
        episodes = meta["episodes"]
        for ep in episodes:
            if f"traj_{ep.get('episode_id')}" not in groups:
                raise DatasetError(f"{h5_path.name}: traj_{ep.get('episode_id')}: missing (listed in {json_path.name})")
        seeds = [episode_seed(ep, json_path) for ep in episodes]
        scene = rebuild_scene(env_info)
        layouts = sim_layout(cfg.rotation)
        first = f"traj_{episodes[0]['episode_id']}"
        task = task_of_env(env_info["env_id"])
        attrs = DatasetAttrs(
            rotation=cfg.rotation,
            state=layouts[0],
            action=layouts[1],
            robot=RobotSpec(),
            objects=scene.objects,
            camera=_camera(f, first, scene),
            extensions={"task": task, "workspace_box": cfg.workspace.to_dict()},
        )
        with DatasetWriter(out, attrs, overwrite=overwrite) as writer:
            for ep, seed in tqdm(
                list(zip(episodes, seeds, strict=True)), desc="import", unit="ep", disable=not progress
            ):
                mode = ep.get("control_mode", default_mode)
                e = _episode(f, f"traj_{ep['episode_id']}", mode, scene, cfg, layouts)
                writer.add_episode(
                    e["point_cloud"],
                    e["state"],
                    e["action"],
                    base_pose=e["base_pose"],
                    point_label=e["point_label"],
                    joint_pos=e["joint_pos"],
                    env_seed=seed,
                )
    _mark_simulated(out, task, env_info, cfg)
    return {"format": "maniskill", "out": str(out), "task": task, "episodes": len(episodes), "seeds": seeds}


def _mark_simulated(out, task: str, env_info: dict, cfg: ImportConfig) -> None:
    """The ``dockanywhere_sim`` attribute ``sim record`` writes, so replay and ``validate: sim`` find the
    task and the crop box."""
    import zarr
    from dockanywhere.core.dataset.simulated import SIM_ATTR

    sim = {
        "task": task,
        "env_id": env_info["env_id"],
        "workspace": cfg.workspace.to_dict(),
        "num_points": cfg.num_points,
        "rgb": cfg.rgb,
        "imported_from": "maniskill",
    }
    zarr.open_group(str(out), mode="r+").attrs[SIM_ATTR] = sim
