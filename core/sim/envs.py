"""ManiSkill docking environments: a task with the robot base placed at a dock and one
third-person camera fixed in the world.

Frames (conventions of :mod:`dockanywhere.core.frames`):

* A dock ``(x m, y m, yaw rad)`` is the pose of the Panda's root link ``panda_link0`` in
  the world (ManiSkill's nominal placement ``(-0.615, 0, 0)`` for every task here), so
  the dataset's robot entry is the built-in ``panda`` with a zero ``mount``: core's
  pinocchio FK from the dock equals ManiSkill's ``panda_hand_tcp`` pose (measured: < 1e-6 m,
  < 1e-4 deg on random joint configurations, float32 round-off).
* The camera is described by ``world_T_cam`` ``(4, 4) float64``, **OpenCV** axes
  (x right, y down, z forward), metres, and a pinhole ``K`` ``(3, 3)`` in pixels. SAPIEN
  poses cameras with (x forward, y left, z up); :func:`sapien_from_cv` converts.

The dock variant of task ``PickCube-v1`` is registered as ``PickCubeDock-v1`` (and so on,
:data:`~dockanywhere.core.tasks.TASKS`). It places the base after the task's own ``_initialize_episode``, so the
task's randomisation (object poses, joint noise) is that of the original task for a seed,
whatever the dock; ``reset(options={"dock": (x, y, yaw)})`` moves it per episode.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from dockanywhere.core import frames
from dockanywhere.core.dataset import CameraSpec
from dockanywhere.core.tasks import TASKS, TaskSpec, task_spec

#: ManiSkill's own base placement for the Panda in the table-top tasks (x, y m, yaw rad)
NOMINAL_DOCK = (-0.615, 0.0, 0.0)
CAMERA_UID = "dock_camera"
#: a denser twin of the dataset camera (same pose and field of view), rendered only for replay's
#: accuracy: at 128 x 128 neighbouring pixels land ~11 mm apart on the table, which would be the
#: "error" of a perfectly placed point that falls between the camera's rays
REFERENCE_UID = "dock_camera_reference"

# OpenCV camera axes expressed in SAPIEN's camera frame (x forward, y left, z up):
# cv x (right) = -y_s, cv y (down) = -z_s, cv z (forward) = +x_s.
_S_R_CV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def sapien_from_cv(world_T_cv: np.ndarray) -> np.ndarray:
    """OpenCV camera pose ``(4, 4)`` -> SAPIEN camera pose ``(4, 4)`` (x fwd, y left, z up)."""
    T = np.array(world_T_cv, dtype=np.float64)
    T[:3, :3] = T[:3, :3] @ _S_R_CV.T
    return T


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV ``world_T_cam`` ``(4, 4) float64`` of a camera at ``eye`` looking at ``target`` (world m)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    return frames.pose_matrix(eye, np.stack([x, y, z], axis=1))


def pinhole(width: int, height: int, fov_y: float) -> np.ndarray:
    """``(3, 3)`` K (pixels) for a vertical field of view ``fov_y`` rad, principal point at the centre."""
    f = 0.5 * height / np.tan(0.5 * fov_y)
    return np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraSetup:
    """The fixed third-person camera.

    world_T_cam: ``(4, 4)`` OpenCV pose in the world (m); intrinsic: ``(3, 3)`` K in pixels;
    width, height: pixels. The default (128 x 128, 65 deg vertical field of view) looks at
    the table from the front-left (+x, +y) and a little above, so that the arm, the objects
    and the table edge stay in view for docks within ~0.2 m / 30 deg of the nominal one.
    """

    world_T_cam: np.ndarray = field(default_factory=lambda: look_at((0.45, 0.6, 0.75), (-0.2, 0.0, 0.1)))
    intrinsic: np.ndarray = field(default_factory=lambda: pinhole(128, 128, np.deg2rad(65.0)))
    width: int = 128
    height: int = 128

    @classmethod
    def looking_at(cls, eye, target, width: int = 128, height: int = 128, fov_deg: float = 70.0) -> CameraSetup:
        return cls(look_at(eye, target), pinhole(width, height, np.deg2rad(fov_deg)), int(width), int(height))

    @classmethod
    def from_spec(cls, spec: CameraSpec) -> CameraSetup:
        """The camera a dataset's ``camera`` attribute describes."""
        return cls(spec.extrinsic_matrix(), spec.intrinsic_matrix(), spec.width, spec.height)

    def spec(self) -> CameraSpec:
        """The dataset attribute ``camera``: world_from_camera (OpenCV), K, width, height."""
        return CameraSpec(
            extrinsic=np.asarray(self.world_T_cam).tolist(),
            intrinsic=np.asarray(self.intrinsic).tolist(),
            width=self.width,
            height=self.height,
        )

    def scaled(self, factor: int) -> CameraSetup:
        """The same camera with ``factor`` times as many pixels along each axis (same pose and view)."""
        if int(factor) < 1:
            raise ValueError(f"camera scale must be a positive integer, got {factor}")
        k = int(factor)
        K = np.asarray(self.intrinsic, dtype=np.float64).copy()
        K[:2] *= k  # fx, fy, cx, cy (pixel units) scale with the pixel count; the field of view does not
        return CameraSetup(np.asarray(self.world_T_cam), K, self.width * k, self.height * k)

    def config(self, uid: str = CAMERA_UID):
        """ManiSkill ``CameraConfig`` with no mount (fixed in the world)."""
        import sapien
        from mani_skill.sensors.camera import CameraConfig

        pose7 = frames.matrix_to_pose7(sapien_from_cv(self.world_T_cam))
        return CameraConfig(
            uid,
            sapien.Pose(p=pose7[:3], q=pose7[3:]),
            self.width,
            self.height,
            intrinsic=np.asarray(self.intrinsic, dtype=np.float32),
            near=0.01,
            far=10.0,
        )


def dock_pose(dock) -> Any:
    """``sapien.Pose`` of the robot root at ``dock`` ``(3,)`` (x, y m, yaw rad), z = 0."""
    import sapien

    pose7 = frames.matrix_to_pose7(frames.se2_matrix(np.asarray(dock, dtype=np.float64)))
    return sapien.Pose(p=pose7[:3], q=pose7[3:])


def _dock_class(spec: TaskSpec):
    module, name = spec.base.split(":")
    base: Any = getattr(importlib.import_module(module), name)

    class DockEnv(base):
        """``base`` with the robot root at a dock and one fixed world camera (see module doc)."""

        task_spec = spec

        def __init__(
            self,
            *args,
            dock=NOMINAL_DOCK,
            camera: CameraSetup | None = None,
            reference_scale: int | None = None,
            **kwargs,
        ):
            # read by _default_sensor_configs during BaseEnv.__init__, so set first
            self.dock = np.asarray(dock, dtype=np.float64)
            self.camera_setup = camera if camera is not None else CameraSetup()
            self.reference_scale = reference_scale
            super().__init__(*args, **kwargs)

        @property
        def _default_sensor_configs(self):
            configs = [self.camera_setup.config()]
            if self.reference_scale:
                configs.append(self.camera_setup.scaled(self.reference_scale).config(REFERENCE_UID))
            return configs

        def _initialize_episode(self, env_idx, options: dict):
            super()._initialize_episode(env_idx, options)
            if options.get("dock") is not None:
                self.dock = np.asarray(options["dock"], dtype=np.float64)
            # after the task placed (and noised) the arm: only the root moves
            self.agent.robot.set_pose(dock_pose(self.dock))
            moves = options.get("object_transform") or {}
            actors = dict(spec.objects)
            for attr, follows in ((actors[n], n) for n in moves if n in actors):
                _move_actor(getattr(self, attr), moves[follows])
            for attr, follows in spec.goals:
                if follows in moves:
                    _move_actor(getattr(self, attr), moves[follows])

    DockEnv.__name__ = DockEnv.__qualname__ = f"{name}Dock"
    return DockEnv


_REGISTERED: dict[str, type] = {}


def register_dock_envs() -> dict[str, type]:
    """Register every ``<Task>Dock-v1`` env with ManiSkill/gymnasium (idempotent); env id -> class."""
    if _REGISTERED:
        return _REGISTERED
    import mani_skill.envs  # noqa: F401  (registers the base tasks)
    from mani_skill.utils.registration import register_env

    for spec in TASKS.values():
        # the expert / evaluation loops impose their own step caps
        cls = register_env(spec.dock_env_id, max_episode_steps=100_000)(_dock_class(spec))
        _REGISTERED[spec.dock_env_id] = cls
    return _REGISTERED


#: observation modes: world points with colour, or the cheaper position + segmentation textures
OBS_RGB, OBS_XYZ = "pointcloud", "position+segmentation"


def make_env(
    task: str,
    *,
    dock=NOMINAL_DOCK,
    camera: CameraSetup | None = None,
    obs_mode: str = OBS_XYZ,
    reference_scale: int | None = None,
    **kwargs,
):
    """A CPU-simulated, CPU-rendered dock env of ``task`` with ``control_mode="pd_ee_pose"``.

    obs_mode: :data:`OBS_XYZ` (no colour pass) or :data:`OBS_RGB` (``pointcloud``, with rgb);
    :func:`dockanywhere.core.sim.observe.full_cloud` reads either. reference_scale: also render
    :data:`REFERENCE_UID`, the camera with that many times its pixels per axis (OBS_XYZ only:
    ``pointcloud`` mode would merge the two cameras' points). Returns the gymnasium env
    (wrappers included); ``env.unwrapped`` is the DockEnv.
    """
    import gymnasium as gym

    if reference_scale and obs_mode != OBS_XYZ:
        raise ValueError("a reference camera needs obs_mode position+segmentation")
    spec = task_spec(task)
    register_dock_envs()
    return gym.make(
        spec.dock_env_id,
        obs_mode=obs_mode,
        control_mode="pd_ee_pose",
        sim_backend="cpu",
        render_backend="cpu",
        dock=tuple(float(v) for v in dock),
        camera=camera,
        reference_scale=reference_scale,
        **kwargs,
    )


def reference_scale(env) -> int | None:
    """The env's reference camera scale, or None when it renders only the dataset camera."""
    return env.unwrapped.reference_scale


def _move_actor(actor, M: np.ndarray) -> None:
    """``world_T_actor' = M @ world_T_actor`` (M ``(4, 4)`` world, a placement)."""
    from mani_skill.utils.structs.pose import Pose

    T = M @ frames.pose7_to_matrix(_np(actor.pose.raw_pose)[0])
    pose7 = frames.matrix_to_pose7(T)
    actor.set_pose(Pose.create_from_pq(p=pose7[None, :3].astype(np.float32), q=pose7[None, 3:].astype(np.float32)))


def placement_of(objects, object_transform: np.ndarray | None) -> dict[str, np.ndarray] | None:
    """``{object name: M (4, 4)}`` from a dataset's attribute ``objects`` and an episode's
    ``meta/object_transform`` row ``(K, 4, 4)`` (identities left out); None when nothing moved."""
    if object_transform is None:
        return None
    out = {
        o.name: np.asarray(M)
        for o, M in zip(objects, object_transform, strict=True)
        if not np.allclose(M, np.eye(4), atol=1e-12)
    }
    return out or None


def reset(env, seed: int, dock=None, objects: dict[str, np.ndarray] | None = None):
    """Seeded reset at ``dock`` (None keeps the env's current dock); returns (obs, info).

    Tasks whose geometry comes from the seed (``TaskSpec.reconfigure``) are rebuilt, so that
    ``meta/env_seed`` alone reproduces the scene. objects: ``{task object name: M (4, 4) world}``
    moves those objects (and the goals that belong to them) after the task's own placement, as an
    output episode's ``meta/object_transform`` says (:func:`placement_of`).
    """
    u = env.unwrapped
    opts: dict[str, Any] = {
        "dock": None if dock is None else tuple(float(v) for v in dock),
        "object_transform": objects,
    }
    if u.task_spec.reconfigure:
        opts["reconfigure"] = True
    return env.reset(seed=int(seed), options=opts)


def camera_params(env) -> dict:
    """The fixed camera as the simulator reports it now.

    Returns ``{extrinsic: (4, 4) world_from_camera, OpenCV axes (x right, y down, z forward),
    metres; intrinsic: (3, 3) K pixels; width, height: pixels}`` as nested lists (the
    dataset's ``camera`` attribute).
    """
    u = env.unwrapped
    cam = u._sensors[CAMERA_UID]
    params = cam.get_params()
    ext = np.eye(4)
    ext[:3, :] = _np(params["extrinsic_cv"])[0]  # camera_from_world
    K = _np(params["intrinsic_cv"])[0]
    return {
        "extrinsic": frames.invert(ext).tolist(),
        "intrinsic": K.tolist(),
        "width": int(cam.config.width),
        "height": int(cam.config.height),
    }


def base_pose(env) -> np.ndarray:
    """``world_T_base`` ``(4, 4) float64``: the robot root link's pose in the world now."""
    return frames.pose7_to_matrix(_np(env.unwrapped.agent.robot.pose.raw_pose)[0])


def tcp_pose(env) -> np.ndarray:
    """``world_T_tcp`` ``(4, 4) float64``: ``panda_hand_tcp`` in the world now (the dataset EE)."""
    return frames.pose7_to_matrix(_np(env.unwrapped.agent.tcp.pose.raw_pose)[0])


def object_pose(env, name: str) -> np.ndarray:
    """``world_T_object`` ``(4, 4) float64`` of the task object ``name`` (TaskSpec.objects)."""
    u = env.unwrapped
    attr = dict(u.task_spec.objects)[name]
    return frames.pose7_to_matrix(_np(getattr(u, attr).pose.raw_pose)[0])


def _np(x) -> np.ndarray:
    """torch tensor or array -> float64 numpy."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)
