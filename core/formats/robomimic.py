"""Import robomimic / MimicGen HDF5 (``data/demo_<i>/{actions, obs/*, states}``, ``data.attrs["env_args"]``).

Per demo of ``T`` steps, frame ``t`` is observation ``t``:

* ``data/state``: the end-effector pose from ``robot0_eef_pos`` (m) and ``robot0_eef_quat``
  (robosuite order x, y, z, w), then the last gripper command and the finger opening
  (``robot0_gripper_qpos`` left minus right, m), the layout of ``sim record``;
* ``data/action``: absolute targets. robosuite's OSC controllers (and MimicGen's data) take
  deltas, so the target of step ``t`` is the pose reached at frame ``t + 1`` (the last frame
  holds its pose); the gripper column is robosuite's -1 open / +1 closed, the contract's
  default values;
* ``data/joint_pos``: ``robot0_joint_pos`` when present;
* points, from the first of: a point-cloud observation (``point_cloud``, ``pointcloud`` or
  ``<name>_point_cloud``: ``(T, P, 3 | 6)`` world xyz [+ rgb 0-255]); or a metric depth
  image ``<camera>_depth`` ``(T, H, W[, 1])`` in metres with that camera's parameters,
  ``<camera>_intrinsic`` ``(3, 3)`` pixels and ``<camera>_extrinsic`` ``(4, 4)``
  world_from_camera in OpenCV axes (x right, y down, z forward), as observations (one per
  frame, or one for all) or as attributes of the demo group. robosuite's own depth is
  normalised to [0, 1]: convert it with ``robosuite.utils.camera_utils.get_real_depth_map``
  first. Cropped to the workspace box and sampled to N like ``sim record``.

Positions are in robosuite's world frame; the robot base's dock is not in the file, so it
is given (``dock``, default 0, 0, 0) and the robot is the built-in Panda.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from dockanywhere.core import frames
from dockanywhere.core.dataset import DatasetAttrs, DatasetError, DatasetWriter, RobotSpec
from tqdm import tqdm

from .clouds import sample_frames
from .config import ImportConfig, sim_layout
from .hdf5 import attr_text, group_keys, open_h5, read, require_group

EEF_POS, EEF_QUAT = "robot0_eef_pos", "robot0_eef_quat"
GRIPPER_QPOS, JOINT_POS = "robot0_gripper_qpos", "robot0_joint_pos"
CLOUD_KEYS = ("point_cloud", "pointcloud")
CLOUD_SUFFIXES = ("_point_cloud", "_pointcloud")


def _cloud_key(obs_keys: Sequence[str]) -> str | None:
    return next((k for k in obs_keys if k in CLOUD_KEYS or k.endswith(CLOUD_SUFFIXES)), None)


def _camera_param(f, demo: str, name: str, shape: tuple[int, int], T: int) -> np.ndarray | None:
    """``(T, *shape) float64`` camera parameter from ``obs/<name>`` (per frame or one) or a demo attribute."""
    obs = f[f"{demo}/obs"]
    if name in obs:
        a = np.asarray(obs[name][()], dtype=np.float64)
    elif name in f[demo].attrs:
        a = np.asarray(f[demo].attrs[name], dtype=np.float64)
    else:
        return None
    if a.shape == shape:
        a = np.broadcast_to(a, (T, *shape))
    if a.shape != (T, *shape):
        raise DatasetError(f"{Path(f.filename).name}: {demo}: {name}: shape {a.shape}, need {shape} or (T, *{shape})")
    return a


def depth_points(depth: np.ndarray, K: np.ndarray, world_T_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project metric depth ``(T, H, W)`` (m) with pinhole ``K (T, 3, 3)`` and ``world_T_cam (T, 4, 4)``
    (OpenCV axes) -> world points ``(T, H*W, 3) float64`` and ``(T, H*W) bool`` valid (finite, > 0)."""
    T, H, W = depth.shape
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    z = depth.reshape(T, -1).astype(np.float64)
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    cam = np.stack([(u.ravel() - cx) / fx * z, (v.ravel() - cy) / fy * z, z], axis=-1)
    world = np.einsum("tij,tpj->tpi", world_T_cam[:, :3, :3], cam) + world_T_cam[:, None, :3, 3]
    return world, np.isfinite(z) & (z > 0)


def _points(f, demo: str, T: int, cfg: ImportConfig) -> np.ndarray:
    """``(T, N, C) float32`` world points of one demo (see the module docstring), or a one-line refusal."""
    name = Path(f.filename).name
    obs_keys = list(require_group(f, f"{demo}/obs"))
    key = _cloud_key(obs_keys)
    if key is not None:
        cloud = read(f, f"{demo}/obs/{key}", (T, None, None)).astype(np.float64)
        if cloud.shape[2] not in (3, 6):
            raise DatasetError(f"{name}: {demo}/obs/{key}: shape {cloud.shape}, need (T, P, 3) or (T, P, 6)")
        rgb = cloud[..., 3:6] if cloud.shape[2] == 6 and cfg.rgb else None
        xyz = cloud[..., :3]
        pts, _ = sample_frames(
            xyz,
            np.asarray(np.isfinite(xyz).all(axis=-1)),
            cfg.workspace,
            cfg.num_points,
            rgb=rgb,
            key=f"{demo}/obs/{key}",
        )
        return pts
    depth_keys = [k for k in obs_keys if k.endswith("_depth")]
    if not depth_keys:
        raise DatasetError(
            f"{name}: {demo}/obs: no point cloud or depth observation "
            f"(need 'point_cloud' (T, P, 3|6) or '<camera>_depth' with the camera's parameters)"
        )
    cam = depth_keys[0][: -len("_depth")]
    depth = read(
        f,
        f"{demo}/obs/{depth_keys[0]}",
        (T, None, None) if f[f"{demo}/obs/{depth_keys[0]}"].ndim == 3 else (T, None, None, 1),
    )
    K = _camera_param(f, demo, f"{cam}_intrinsic", (3, 3), T)
    ext = _camera_param(f, demo, f"{cam}_extrinsic", (4, 4), T)
    missing = [n for n, a in ((f"{cam}_intrinsic", K), (f"{cam}_extrinsic", ext)) if a is None]
    if missing:
        raise DatasetError(
            f"{name}: {demo}: depth '{depth_keys[0]}' needs the camera's parameters: {' and '.join(missing)} missing"
        )
    assert K is not None and ext is not None  # both present: checked above
    xyz, valid = depth_points(depth.reshape(depth.shape[:3]), K, ext)
    rgb = None
    if cfg.rgb and f"{cam}_image" in f[f"{demo}/obs"]:
        img = read(f, f"{demo}/obs/{cam}_image", (T, depth.shape[1], depth.shape[2], 3))
        rgb = img.reshape(T, -1, 3)
    pts, _ = sample_frames(xyz, valid, cfg.workspace, cfg.num_points, rgb=rgb, key=f"{demo}/obs/{depth_keys[0]}")
    return pts


def _demo(f, demo: str, cfg: ImportConfig, layouts) -> dict:
    actions = read(f, f"{demo}/actions", (None, None)).astype(np.float64)
    T = len(actions)
    if T == 0:
        raise DatasetError(f"{Path(f.filename).name}: {demo}/actions: empty")
    require_group(f, f"{demo}/obs")
    pos = read(f, f"{demo}/obs/{EEF_POS}", (T, 3)).astype(np.float64)
    quat_xyzw = read(f, f"{demo}/obs/{EEF_QUAT}", (T, 4)).astype(np.float64)
    fingers = read(f, f"{demo}/obs/{GRIPPER_QPOS}", (T, None)).astype(np.float64)
    joints = read(f, f"{demo}/obs/{JOINT_POS}", (T, None)) if JOINT_POS in f[f"{demo}/obs"] else None
    ee = frames.pose_matrix(pos, frames.rotation_to_matrix(quat_xyzw, "quat_xyzw"))
    command = actions[:, -1]
    last = np.concatenate([[-1.0], command[:-1]])  # frame 0: open
    opening = fingers[:, 0] - fingers[:, -1] if fingers.shape[1] > 1 else fingers[:, 0]
    state_layout, action_layout = layouts
    state = state_layout.rows(ee, np.stack([last, opening], axis=1), cfg.rotation)
    targets = np.concatenate([ee[1:], ee[-1:]], axis=0)
    action = action_layout.rows(targets, command, cfg.rotation)
    return {
        "point_cloud": _points(f, demo, T, cfg),
        "state": state,
        "action": action,
        "joint_pos": None if joints is None else joints.astype(np.float32),
    }


def _env_args(f) -> dict:
    text = attr_text(require_group(f, "data"), "env_args")
    if text is None:
        return {}
    try:
        args = json.loads(text)
    except json.JSONDecodeError:
        raise DatasetError(f"{Path(f.filename).name}: data.attrs['env_args']: not valid JSON") from None
    return args if isinstance(args, dict) else {}


def import_robomimic(
    path: str | os.PathLike,
    out: str | os.PathLike,
    *,
    cfg: ImportConfig | None = None,
    dock: Sequence[float] = (0.0, 0.0, 0.0),
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Convert a robomimic / MimicGen HDF5 file into a contract-v1 dataset at ``out``; returns a summary.

    dock: the robot base's ``(x m, y m, yaw rad)`` in the file's world frame, for every demo.
    Nothing is written under ``out`` unless every demo converts.
    """
    cfg = cfg or ImportConfig()
    base = np.asarray(dock, dtype=np.float64)
    if base.shape != (3,) or not np.isfinite(base).all():
        raise DatasetError(f"dock: need three finite numbers x, y, yaw, got {base.tolist()}")
    layouts = sim_layout(cfg.rotation)
    with open_h5(path) as f:
        demos = group_keys(f, "data", "demo_")
        if not demos:
            raise DatasetError(f"{Path(path).name}: data: no demo_<i> groups")
        env_args = _env_args(f)
        task = env_args.get("env_name")
        attrs = DatasetAttrs(
            rotation=cfg.rotation,
            state=layouts[0],
            action=layouts[1],
            robot=RobotSpec(),
            extensions={"task": task} if task else None,
        )
        with DatasetWriter(out, attrs, overwrite=overwrite) as writer:
            for demo in tqdm(demos, desc="import", unit="demo", disable=not progress):
                e = _demo(f, f"data/{demo}", cfg, layouts)
                writer.add_episode(e["point_cloud"], e["state"], e["action"], base_pose=base, joint_pos=e["joint_pos"])
    return {"format": "robomimic", "out": str(out), "task": task, "episodes": len(demos)}
