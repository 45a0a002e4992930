"""Dataset contract, version 1: key names and the ``dockanywhere`` root attribute.

A dataset is a zarr format 2 group (Blosc zstd, chunks of 100 frames along time);
episodes are concatenated along axis 0 (``T`` frames in all, ``E`` episodes):

=========================  =======  ================  =========================================
key                        dtype    shape             meaning
=========================  =======  ================  =========================================
``data/point_cloud``       float32  (T, N, 3 or 6)    world xyz in metres [+ rgb 0-255]
``data/state``             float32  (T, Ds)           proprioception (DP3's agent_pos)
``data/agent_pos``         float32  (T, Ds)           read as ``data/state`` when that is absent (DP3)
``data/action``            float32  (T, Da)           commands (outputs: absolute world targets)
``meta/episode_ends``      int64    (E,)              cumulative exclusive ends, last == T
``data/point_label``       uint8    (T, N)            0 scene, 1 robot, k >= 2 object label k
``data/joint_pos``         float32  (T, dof)          arm joint positions (rad or m)
``meta/base_pose``         float64  (E, 3)            robot base dock in the world: x, y m, yaw rad
``meta/source_episode``    int64    (E,)              outputs: source episode of each episode
``meta/env_seed``          int64    (E,)              simulator sources: scene seed
``meta/object_transform``  float64  (E, K, 4, 4)      outputs with moved objects: world-frame rigid
                                                      motion M of each attribute object (in order),
                                                      world_T_object' = M @ world_T_object
=========================  =======  ================  =========================================

The root attribute ``dockanywhere`` (JSON) is the :class:`DatasetAttrs` below; its
``to_dict`` gives its exact JSON layout. Besides the validated keys it lists ``task``
(optional, a string: what the episodes do, e.g. ManiSkill's ``PickCube-v1`` or robomimic's
``Lift``) and ``workspace_box`` (optional, ``{low, high}`` world m: the box the clouds were cropped
to), which importers and ``sim record`` write and outputs carry unchanged. Rotation codes and all frame
conventions are those of :mod:`dockanywhere.core.frames`.

Every error a user can cause is a :class:`DatasetError` with a one-line message
that starts with the offending key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from dockanywhere.core.frames import (
    ROTATION_DIMS,
    encode_rotations,
    matrix_to_rotation,
    pose_matrix,
    rotation_to_matrix,
)

from .errors import DatasetError, check_rotation, column_range, floats, key_prefix, only_keys
from .extensions import CARRIED, extension_paths, merge_extensions, split_extensions
from .specs import BUILTIN_ROBOTS, CameraSpec, ObjectSpec, RobotSpec

__all__ = [
    "ACTION_MODES",
    "ATTR_NAME",
    "BUILTIN_ROBOTS",
    "CONTRACT_VERSION",
    "KEY_ACTION",
    "KEY_BASE_POSE",
    "KEY_ENV_SEED",
    "KEY_EPISODE_ENDS",
    "KEY_JOINT_POS",
    "KEY_OBJECT_TRANSFORM",
    "KEY_POINT_CLOUD",
    "KEY_POINT_LABEL",
    "KEY_SOURCE_EPISODE",
    "KEY_STATE",
    "KEY_AGENT_POS",
    "STATE_KEYS",
    "ActionLayout",
    "CameraSpec",
    "ColumnLayout",
    "DatasetAttrs",
    "DatasetError",
    "ObjectSpec",
    "RobotSpec",
    "key_prefix",
]

KEY_POINT_CLOUD = "data/point_cloud"
KEY_STATE = "data/state"
KEY_ACTION = "data/action"
# DP3's own writer and DemoGen's samples store the state rows under this name
KEY_AGENT_POS = "data/agent_pos"
STATE_KEYS = (KEY_STATE, KEY_AGENT_POS)
KEY_EPISODE_ENDS = "meta/episode_ends"
KEY_POINT_LABEL = "data/point_label"
KEY_JOINT_POS = "data/joint_pos"
KEY_BASE_POSE = "meta/base_pose"
KEY_SOURCE_EPISODE = "meta/source_episode"
KEY_ENV_SEED = "meta/env_seed"
KEY_OBJECT_TRANSFORM = "meta/object_transform"
ATTR_NAME = "dockanywhere"
CONTRACT_VERSION = 1

ACTION_MODES = ("absolute", "delta")


@dataclass(frozen=True)
class ColumnLayout:
    """Where the end-effector pose and the gripper sit in a ``(T, D)`` state or action row.

    pos, rot, gripper: column ranges ``[start, stop)``; pos is 3 columns (x, y, z in
    metres, world frame), rot takes ``ROTATION_DIMS[rotation]`` columns, gripper one
    or more (the first is the command/opening value).
    """

    KEYS: ClassVar[tuple[str, ...]] = ("pos", "rot", "gripper")

    pos: tuple[int, int]
    rot: tuple[int, int]
    gripper: tuple[int, int]

    def __post_init__(self) -> None:
        ranges = {}
        for name in ("pos", "rot", "gripper"):
            ranges[name] = column_range(getattr(self, name), name)
            object.__setattr__(self, name, ranges[name])
        if ranges["pos"][1] - ranges["pos"][0] != 3:
            raise DatasetError(f"pos: needs 3 columns, got {list(ranges['pos'])}")
        names = list(ranges)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                (a0, a1), (b0, b1) = ranges[a], ranges[b]
                if a0 < b1 and b0 < a1:
                    raise DatasetError(f"{b}: columns {list(ranges[b])} overlap {a} {list(ranges[a])}")

    @property
    def width(self) -> int:
        """Smallest row width D that holds every range."""
        return max(self.pos[1], self.rot[1], self.gripper[1])

    def validate_width(self, D: int, rotation: str, key: str) -> None:
        """Raise DatasetError (naming ``key``) unless rows of width ``D`` fit this layout and code."""
        check_rotation(rotation)
        k = ROTATION_DIMS[rotation]
        if self.rot[1] - self.rot[0] != k:
            raise DatasetError(
                f"{key}: rot columns {list(self.rot)} are {self.rot[1] - self.rot[0]} wide, "
                f"rotation {rotation!r} needs {k}"
            )
        for name in ("pos", "rot", "gripper"):
            r = getattr(self, name)
            if r[1] > D:
                raise DatasetError(f"{key}: {name} columns {list(r)} exceed the row width {D}")

    def poses(self, rows: np.ndarray, rotation: str) -> np.ndarray:
        """End-effector poses from rows ``(..., D)`` -> ``(..., 4, 4) float64`` (world_T_ee, metres)."""
        r = np.asarray(rows, dtype=np.float64)
        R = rotation_to_matrix(r[..., self.rot[0] : self.rot[1]], rotation)
        return pose_matrix(r[..., self.pos[0] : self.pos[1]], R)

    def with_poses64(
        self, rows: np.ndarray, poses: np.ndarray, rotation: str, decoded: np.ndarray | None = None
    ) -> np.ndarray:
        """Like :meth:`with_poses` but returns ``(..., D) float64``."""
        out = np.array(rows, dtype=np.float64, copy=True)
        P = np.asarray(poses, dtype=np.float64)
        if P.shape != out.shape[:-1] + (4, 4):
            raise DatasetError(f"poses: shape {P.shape} does not match rows {out.shape} (need (..., 4, 4))")
        rot = out[..., self.rot[0] : self.rot[1]]
        old = rotation_to_matrix(rot, rotation) if decoded is None else np.asarray(decoded, dtype=np.float64)
        # rows whose rotation did not change (to 1e-12) keep their recorded numbers exactly
        changed = ~(np.abs(old - P[..., :3, :3]).max(axis=(-2, -1)) <= 1e-12)
        if changed.any():
            rot[changed] = matrix_to_rotation(P[changed][..., :3, :3], rotation, reference=rot[changed])
        out[..., self.pos[0] : self.pos[1]] = P[..., :3, 3]
        return out

    def with_poses(
        self, rows: np.ndarray, poses: np.ndarray, rotation: str, decoded: np.ndarray | None = None
    ) -> np.ndarray:
        """Copy of rows ``(..., D)`` with pos/rot replaced by ``poses (..., 4, 4)``; ``float32``.

        The rotation is encoded with the rows' old rot columns as reference
        (quaternion sign, Euler unwrapping), so unchanged poses give back the same numbers.
        Other columns (gripper, extras) are copied unchanged. decoded: the rows' own rotations
        ``(..., 3, 3)`` (``poses(rows)[..., :3, :3]``) when the caller has them, to save decoding.
        """
        return self.with_poses64(rows, poses, rotation, decoded).astype(np.float32)

    def rows(self, world_T_ee: np.ndarray, gripper: np.ndarray, rotation: str) -> np.ndarray:
        """Rows ``(T, width) float32`` from end-effector poses ``(T, 4, 4)`` (world, m) and the gripper
        columns ``(T,)`` or ``(T, G)``; rotations in ``rotation``, continuous along time
        (:func:`~dockanywhere.core.frames.encode_rotations`), other columns zero."""
        P = np.asarray(world_T_ee, dtype=np.float64)
        out = np.zeros((len(P), self.width))
        out[:, self.pos[0] : self.pos[1]] = P[:, :3, 3]
        out[:, self.rot[0] : self.rot[1]] = encode_rotations(P[:, :3, :3], rotation)
        out[:, self.gripper[0] : self.gripper[1]] = np.asarray(gripper, dtype=np.float64).reshape(len(P), -1)
        return out.astype(np.float32)

    def gripper_values(self, rows: np.ndarray) -> np.ndarray:
        """First gripper column of rows ``(..., D)`` -> ``(...,)`` (same dtype as rows)."""
        return np.asarray(rows)[..., self.gripper[0]]

    def to_dict(self) -> dict[str, Any]:
        return {"pos": list(self.pos), "rot": list(self.rot), "gripper": list(self.gripper)}

    @classmethod
    def from_dict(cls, d: Any) -> ColumnLayout:
        d = only_keys(d, ColumnLayout.KEYS, "")
        for k in ("pos", "rot", "gripper"):
            if k not in d:
                raise DatasetError(f"{k}: missing (need pos, rot, gripper column ranges)")
        return cls(pos=d["pos"], rot=d["rot"], gripper=d["gripper"])


@dataclass(frozen=True)
class ActionLayout(ColumnLayout):
    """Action columns plus ``mode``: ``"absolute"`` (target poses) or ``"delta"`` (see describe.py)."""

    KEYS: ClassVar[tuple[str, ...]] = ("pos", "rot", "gripper", "mode")

    mode: str = "absolute"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in ACTION_MODES:
            raise DatasetError(f"mode: unknown action mode {self.mode!r} (known: {', '.join(ACTION_MODES)})")

    def to_dict(self) -> dict[str, Any]:
        return {**super().to_dict(), "mode": self.mode}

    @classmethod
    def from_dict(cls, d: Any) -> ActionLayout:
        d = only_keys(d, cls.KEYS, "")
        if "mode" not in d:
            raise DatasetError("mode: missing (absolute or delta)")
        base = ColumnLayout.from_dict({k: v for k, v in d.items() if k != "mode"})
        return cls(pos=base.pos, rot=base.rot, gripper=base.gripper, mode=d["mode"])


@dataclass(frozen=True, kw_only=True)
class DatasetAttrs:
    """The ``dockanywhere`` root attribute (contract version 1).

    rotation: rotation code of the state/action rot columns (see frames.ROTATION_DIMS).
    state, action: column layouts; gripper_open / gripper_closed: gripper column values.
    objects: task objects; camera: optional calibrated camera.
    extensions: the attribute's keys the contract does not validate (``core.dataset.extensions``): the
    listed :attr:`CARRIED_KEYS` (``task``, ``workspace_box``) and any it does not list, carried to :meth:`to_dict`
    unchanged; not part of equality. Only the unlisted ones are named in :meth:`extension_warning`.
    state_key: where the state rows are stored, ``data/state`` or DP3's ``data/agent_pos`` (the
    reader sets the source's; writers store them there); not in the JSON attribute, not part of equality.
    """

    KEYS: ClassVar[tuple[str, ...]] = (
        "version",
        "rotation",
        "state",
        "action",
        "gripper",
        "robot",
        "objects",
        "camera",
    )
    #: listed keys kept as they are, in ``extensions``: ``task`` (a string, what the episodes do) and
    #: ``workspace_box`` (``{low: [x, y, z], high: [x, y, z]}`` world m, the crop the clouds were made with)
    CARRIED_KEYS: ClassVar[tuple[str, ...]] = ("task", "workspace_box")

    version: int = CONTRACT_VERSION
    rotation: str
    state: ColumnLayout
    action: ActionLayout
    gripper_open: float = -1.0
    gripper_closed: float = 1.0
    robot: RobotSpec = field(default_factory=RobotSpec)
    objects: tuple[ObjectSpec, ...] = ()
    camera: CameraSpec | None = None
    extensions: dict[str, Any] | None = field(default=None, compare=False)
    state_key: str = field(default=KEY_STATE, compare=False)

    def __post_init__(self) -> None:
        if self.version != CONTRACT_VERSION:
            raise DatasetError(f"version: unsupported contract version {self.version!r} (this reader knows 1)")
        check_rotation(self.rotation)
        if not isinstance(self.state, ColumnLayout) or isinstance(self.state, ActionLayout):
            object.__setattr__(self, "state", ColumnLayout(self.state.pos, self.state.rot, self.state.gripper))
        if not isinstance(self.action, ActionLayout):
            raise DatasetError("action: must be an ActionLayout")
        k = ROTATION_DIMS[self.rotation]
        for side in ("state", "action"):
            r = getattr(self, side).rot
            if r[1] - r[0] != k:
                raise DatasetError(
                    f"{side}.rot: columns {list(r)} are {r[1] - r[0]} wide, rotation {self.rotation!r} needs {k}"
                )
        g = floats((self.gripper_open, self.gripper_closed), 2, "gripper")
        if g[0] == g[1]:
            raise DatasetError(f"gripper: open and closed values are equal ({g[0]})")
        object.__setattr__(self, "gripper_open", g[0])
        object.__setattr__(self, "gripper_closed", g[1])
        if not isinstance(self.robot, RobotSpec):
            raise DatasetError("robot: must be a RobotSpec")
        objs = tuple(self.objects)
        for i, o in enumerate(objs):
            if not isinstance(o, ObjectSpec):
                raise DatasetError(f"objects[{i}]: must be an ObjectSpec")
        names = [o.name for o in objs]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise DatasetError(f"objects[{i}].name: duplicate object name {n!r}")
        labels = [o.label for o in objs if o.label is not None]
        if len(set(labels)) != len(labels):
            raise DatasetError("objects: two objects share a label")
        object.__setattr__(self, "objects", objs)
        if self.camera is not None and not isinstance(self.camera, CameraSpec):
            raise DatasetError("camera: must be a CameraSpec")
        if self.state_key not in STATE_KEYS:
            raise DatasetError(f"state_key: unknown {self.state_key!r} (known: {', '.join(STATE_KEYS)})")
        task = (self.extensions or {}).get("task")
        if task is not None and (not isinstance(task, str) or not task.strip()):
            raise DatasetError(f"task: must be a non-empty string, got {task!r}")

    @property
    def task(self) -> str | None:
        """The listed ``task`` key (what the episodes do), or None."""
        return (self.extensions or {}).get("task")

    def replace(self, **changes: Any) -> DatasetAttrs:
        """Copy with fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def gripper_closed_mask(self, values: np.ndarray) -> np.ndarray:
        """``(...,) bool``: True where a gripper value is nearer ``gripper_closed`` than ``gripper_open``."""
        v = np.asarray(values, dtype=np.float64)
        return np.abs(v - self.gripper_closed) < np.abs(v - self.gripper_open)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able attribute in the contract's layout."""
        out: dict[str, Any] = {
            "version": self.version,
            "rotation": self.rotation,
            "state": self.state.to_dict(),
            "action": self.action.to_dict(),
            "gripper": {"open": self.gripper_open, "closed": self.gripper_closed},
            "robot": self.robot.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
        }
        if self.camera is not None:
            out["camera"] = self.camera.to_dict()
        if self.extensions and isinstance(self.extensions.get("robot"), dict) and isinstance(out["robot"], str):
            out["robot"] = {"name": out["robot"]}  # the short form has nowhere to keep the robot's extensions
        return merge_extensions(out, self.extensions)

    @property
    def extension_keys(self) -> list[str]:
        """Dotted paths of the extension keys this attribute carries, e.g. ``["camera.convention"]``."""
        return extension_paths(self.extensions, attribute_schema())

    def extension_warning(self) -> str | None:
        """One line naming the unlisted extension keys (kept, not validated, carried to outputs), or None.

        The line carries no prefix: whoever prints it adds ``dockanywhere: warning: `` once.
        """
        keys = self.extension_keys
        if not keys:
            return None
        listed = ", ".join(keys)
        return f"keys of the '{ATTR_NAME}' attribute that the contract does not list are kept and carried: {listed}"

    @classmethod
    def from_dict(cls, d: Any) -> DatasetAttrs:
        """Parse the attribute layout; errors name the key path (``state.rot: ...``).

        Unknown keys at any level are kept as ``extensions``; a near miss of a known key is an error.
        """
        d, extensions = split_extensions(d, attribute_schema())
        d = only_keys(d, cls.KEYS, "")
        for k in ("version", "rotation", "state", "action"):
            if k not in d:
                raise DatasetError(f"{k}: missing (required)")
        rotation = check_rotation(d["rotation"])
        with key_prefix("state."):
            state = ColumnLayout.from_dict(d["state"])
        with key_prefix("action."):
            action = ActionLayout.from_dict(d["action"])
        gripper = only_keys(d.get("gripper", {}), ("open", "closed"), "gripper")
        kw: dict[str, Any] = {}
        if "open" in gripper:
            kw["gripper_open"] = floats([gripper["open"]], 1, "gripper.open")[0]
        if "closed" in gripper:
            kw["gripper_closed"] = floats([gripper["closed"]], 1, "gripper.closed")[0]
        with key_prefix("robot."):
            robot = RobotSpec.from_dict(d.get("robot", "panda"))
        objs_in = d.get("objects") or []
        if not isinstance(objs_in, list | tuple):
            raise DatasetError("objects: must be a list")
        objects = []
        for i, o in enumerate(objs_in):
            with key_prefix(f"objects[{i}]."):
                objects.append(ObjectSpec.from_dict(o))
        camera = None
        if d.get("camera") is not None:
            with key_prefix("camera."):
                camera = CameraSpec.from_dict(d["camera"])
        version = d["version"]
        if isinstance(version, bool) or not isinstance(version, int):
            raise DatasetError(f"version: must be the integer 1, got {version!r}")
        return cls(
            version=version,
            rotation=rotation,
            state=state,
            action=action,
            robot=robot,
            objects=tuple(objects),
            camera=camera,
            extensions=extensions,
            **kw,
        )


def attribute_schema() -> dict[str, Any]:
    """The known keys of the attribute, level by level (``core.dataset.extensions`` schema)."""
    leaves = dict.fromkeys
    return {
        **leaves(DatasetAttrs.KEYS),
        **dict.fromkeys(DatasetAttrs.CARRIED_KEYS, CARRIED),
        "state": leaves(ColumnLayout.KEYS),
        "action": leaves(ActionLayout.KEYS),
        "gripper": leaves(("open", "closed")),
        "robot": leaves(RobotSpec.KEYS),
        "objects": [leaves(ObjectSpec.KEYS)],
        "camera": leaves(CameraSpec.KEYS),
    }
