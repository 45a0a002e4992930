"""Observations from the dock env in the dataset contract's terms.

Per step, the fixed camera's point cloud (``obs["pointcloud"]``, world frame) is reduced to
the valid pixels inside a world-frame workspace box (the *full* cloud), then to ``N`` points
by farthest point sampling (fpsample, deterministic start at the first kept pixel). Every
point carries a label from the simulator segmentation: 0 scene (table, ground, goal
markers), 1 robot (any Panda link), 2, 3, ... the task objects in ``TaskSpec.objects``
order. Depth is rendered in millimetres, so positions are quantised to ~1 mm.

State rows (DP3's ``agent_pos``) are the TCP pose in the world plus two gripper columns:
the last gripper command (contract values, -1 open, +1 closed) and the measured finger
opening (m, both fingers together, 0..0.08).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from dockanywhere.core.dataset import ActionLayout, ColumnLayout, DatasetAttrs, ObjectSpec, RobotSpec
from dockanywhere.core.dataset.clouds import Workspace, fps_indices
from dockanywhere.core.frames import ROTATION_DIMS
from dockanywhere.core.tasks import ARM_DOF, TaskSpec
from dockanywhere.core.vocabulary import LABEL_ROBOT

from .envs import CAMERA_UID, _np, tcp_pose


def contract_attrs(
    spec: TaskSpec, camera: dict, rotation: str = "rot6d", workspace: Workspace | None = None
) -> DatasetAttrs:
    """The ``dockanywhere`` attribute of a recorded dataset.

    State ``(3 + k + 2)``: TCP xyz, rotation (``k`` columns of ``rotation``), gripper command,
    finger opening. Action ``(3 + k + 1)``: absolute world TCP target, gripper command.
    Robot: the built-in Panda with a zero mount (the dock is the ``panda_link0`` pose).
    The attribute's ``task`` is the task's env id; ``workspace_box`` the crop box the clouds were made
    with (given ``workspace``), which outputs carry, so a replay crops its reference render the same way.
    """
    k = ROTATION_DIMS[rotation]
    return DatasetAttrs(
        rotation=rotation,
        state=ColumnLayout(pos=(0, 3), rot=(3, 3 + k), gripper=(3 + k, 5 + k)),
        action=ActionLayout(pos=(0, 3), rot=(3, 3 + k), gripper=(3 + k, 4 + k), mode="absolute"),
        robot=RobotSpec(),
        objects=tuple(ObjectSpec(name=n, label=lab) for n, lab in spec.object_labels().items()),
        camera=_camera_spec(camera),
        extensions={"task": spec.name} | ({"workspace_box": workspace.to_dict()} if workspace else {}),
    )


def _camera_spec(camera: dict):
    from dockanywhere.core.dataset import CameraSpec

    return CameraSpec.from_dict(camera)


def label_lut(env) -> np.ndarray:
    """``(max_id + 1,) uint8``: simulator per-scene segmentation id -> contract label."""
    u = env.unwrapped
    ids: dict[int, int] = {}
    for link in u.agent.robot.links:
        for i in _np(link.per_scene_id).astype(int).ravel():
            ids[int(i)] = LABEL_ROBOT
    for lab, (_, attr) in enumerate(u.task_spec.objects, start=2):
        for i in _np(getattr(u, attr).per_scene_id).astype(int).ravel():
            ids[int(i)] = lab
    lut = np.zeros(max(max(ids), max(u.segmentation_id_map, default=0)) + 1, dtype=np.uint8)
    lut[list(ids)] = list(ids.values())
    return lut


@dataclass
class Cloud:
    """One frame's cropped cloud: xyz ``(M, 3) float64`` world m, rgb ``(M, 3) uint8``, label ``(M,) uint8``."""

    xyz: np.ndarray
    rgb: np.ndarray
    label: np.ndarray


def full_cloud(obs: dict, lut: np.ndarray, workspace: Workspace, uid: str = CAMERA_UID) -> Cloud:
    """The valid points of camera ``uid`` inside ``workspace`` (pixel order kept).

    Reads ``obs["pointcloud"]`` (obs mode ``pointcloud``: world xyzw, rgb, segmentation) or,
    without it, the camera's raw ``position`` (OpenGL camera frame, mm) and ``segmentation``
    textures (obs mode ``position+segmentation``, which skips the colour pass: ~45 ms a step
    cheaper on lavapipe), transformed to the world exactly as ManiSkill's own conversion does.
    """
    if "pointcloud" in obs:
        if uid != CAMERA_UID:
            raise ValueError(f"camera {uid}: pointcloud observations merge every camera, read position textures")
        pc = obs["pointcloud"]
        xyzw = _np(pc["xyzw"])[0]
        seg = _np(pc["segmentation"])[0, :, 0].astype(np.int64)
        rgb = np.asarray(_np(pc["rgb"])[0], dtype=np.uint8)
    else:
        img = obs["sensor_data"][uid]
        pos = _np(img["position"])[0]
        pos = pos.reshape(-1, pos.shape[-1])
        seg = _np(img["segmentation"])[0].reshape(-1).astype(np.int64)
        gl = _np(obs["sensor_param"][uid]["cam2world_gl"])[0]
        xyzw = np.concatenate([pos[:, :3] / 1000.0, (seg != 0)[:, None]], axis=1) @ gl.T
        rgb = np.zeros((len(seg), 3), dtype=np.uint8)
    keep = (xyzw[:, 3] > 0.5) & workspace.mask(xyzw[:, :3])
    return Cloud(xyzw[keep, :3], rgb[keep], lut[np.clip(seg[keep], 0, len(lut) - 1)])


def sample_cloud(cloud: Cloud, n: int, rgb: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 3|6) float32`` points (xyz [+ rgb 0-255]) and ``(N,) uint8`` labels."""
    idx = fps_indices(cloud.xyz, n)
    pts = cloud.xyz[idx]
    if rgb:
        pts = np.concatenate([pts, cloud.rgb[idx].astype(np.float64)], axis=1)
    return pts.astype(np.float32), cloud.label[idx]


def finger_opening(env) -> float:
    """Measured opening of the Panda fingers, m (sum of the two finger joints)."""
    q = _np(env.unwrapped.agent.robot.get_qpos())[0]
    return float(q[ARM_DOF:].sum())


def joint_positions(env) -> np.ndarray:
    """``(7,) float64`` arm joint positions, rad (``panda_joint1..7``)."""
    return _np(env.unwrapped.agent.robot.get_qpos())[0, :ARM_DOF]


def state_row(env, attrs: DatasetAttrs, last_command: float) -> np.ndarray:
    """``(Ds,) float32`` state: world TCP pose per ``attrs.state``, last gripper command, opening."""
    grip = np.array([[last_command, finger_opening(env)]])
    return attrs.state.rows(tcp_pose(env)[None], grip, attrs.rotation)[0]


@dataclass
class Observer:
    """Turns a simulator observation into contract frames.

    num_points: N; workspace: crop box; rgb: store xyz + rgb (C = 6) instead of xyz (C = 3).
    """

    env: object
    attrs: DatasetAttrs
    num_points: int = 1024
    workspace: Workspace = Workspace()
    rgb: bool = False

    def __post_init__(self) -> None:
        self.lut = label_lut(self.env)

    def cloud(self, obs: dict, uid: str = CAMERA_UID) -> Cloud:
        return full_cloud(obs, self.lut, self.workspace, uid)

    def frame(self, obs: dict, last_command: float) -> dict:
        """``{point_cloud (N, C) f32, point_label (N,) u8, state (Ds,) f32, joint_pos (7,) f32, cloud: Cloud}``."""
        cloud = self.cloud(obs)
        pts, lab = sample_cloud(cloud, self.num_points, self.rgb)
        return {
            "point_cloud": pts,
            "point_label": lab,
            "state": state_row(self.env, self.attrs, last_command),
            "joint_pos": joint_positions(self.env).astype(np.float32),
            "cloud": cloud,
        }
