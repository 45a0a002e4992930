"""Task objects, camera and robot descriptions carried in the ``dockanywhere`` attribute."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from dockanywhere.core.frames import rotation_to_matrix

from .errors import DatasetError, floats, matrix, only_keys

BUILTIN_ROBOTS = ("panda",)


@dataclass(frozen=True)
class ObjectSpec:
    """A task object: either a point-label ``label`` (>= 2) or an axis-aligned world ``box``.

    box: ``((x0, y0, z0), (x1, y1, z1))`` metres, world frame, x0 < x1, y0 < y1, z0 < z1.
    """

    KEYS: ClassVar[tuple[str, ...]] = ("name", "label", "box")

    name: str
    label: int | None = None
    box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise DatasetError(f"name: must be a non-empty string, got {self.name!r}")
        if (self.label is None) == (self.box is None):
            raise DatasetError(f"label: object {self.name!r} needs exactly one of label or box")
        if self.label is not None:
            lab = self.label
            if isinstance(lab, bool) or not isinstance(lab, int | np.integer) or not 2 <= int(lab) <= 255:
                raise DatasetError(f"label: must be an integer 2..255 (0 scene, 1 robot), got {lab!r}")
            object.__setattr__(self, "label", int(lab))
        else:
            try:
                b = np.asarray(self.box, dtype=np.float64)
            except (TypeError, ValueError):
                raise DatasetError(f"box: need [[x0, y0, z0], [x1, y1, z1]], got {self.box!r}") from None
            if b.shape != (2, 3) or not np.isfinite(b).all():
                raise DatasetError(f"box: need finite [[x0, y0, z0], [x1, y1, z1]], got {self.box!r}")
            if np.any(b[1] <= b[0]):
                raise DatasetError(f"box: empty box {b.tolist()} (need x0 < x1, y0 < y1, z0 < z1)")
            object.__setattr__(self, "box", (tuple(b[0].tolist()), tuple(b[1].tolist())))

    def to_dict(self) -> dict[str, Any]:
        if self.label is not None or self.box is None:
            return {"name": self.name, "label": self.label}
        return {"name": self.name, "box": [list(self.box[0]), list(self.box[1])]}

    @classmethod
    def from_dict(cls, d: Any) -> ObjectSpec:
        d = only_keys(d, cls.KEYS, "")
        if "name" not in d:
            raise DatasetError("name: missing")
        return cls(name=d["name"], label=d.get("label"), box=d.get("box"))


@dataclass(frozen=True)
class CameraSpec:
    """Fixed camera calibrated into the world.

    extrinsic: world_from_camera ``(4, 4)`` (stored as nested tuples; :meth:`extrinsic_matrix`
    gives float64), camera frame OpenCV style (x right, y down, z forward), metres.
    intrinsic: ``(3, 3)`` pinhole K in pixels. width, height: image size in pixels.
    """

    KEYS: ClassVar[tuple[str, ...]] = ("extrinsic", "intrinsic", "width", "height")

    extrinsic: Any
    intrinsic: Any
    width: int
    height: int

    def __post_init__(self) -> None:
        ext = matrix(self.extrinsic, (4, 4), "extrinsic")
        E = np.asarray(ext)
        R = E[:3, :3]
        if (
            not np.allclose(E[3], [0, 0, 0, 1], atol=1e-9)
            or not np.allclose(R @ R.T, np.eye(3), atol=1e-4)
            or (np.linalg.det(R) < 0)
        ):
            raise DatasetError("extrinsic: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
        object.__setattr__(self, "extrinsic", ext)
        object.__setattr__(self, "intrinsic", matrix(self.intrinsic, (3, 3), "intrinsic"))
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v <= 0:
                raise DatasetError(f"{k}: must be a positive integer (pixels), got {v!r}")
            object.__setattr__(self, k, int(v))

    def extrinsic_matrix(self) -> np.ndarray:
        """world_from_camera ``(4, 4) float64``."""
        return np.asarray(self.extrinsic, dtype=np.float64)

    def intrinsic_matrix(self) -> np.ndarray:
        """K ``(3, 3) float64`` (pixels)."""
        return np.asarray(self.intrinsic, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return {
            "extrinsic": [list(r) for r in self.extrinsic],
            "intrinsic": [list(r) for r in self.intrinsic],
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, d: Any) -> CameraSpec:
        d = only_keys(d, cls.KEYS, "")
        for k in ("extrinsic", "intrinsic", "width", "height"):
            if k not in d:
                raise DatasetError(f"{k}: missing")
        return cls(**d)


_ROBOT_DEFAULT_MOUNT = (0.0,) * 6
_ROBOT_DEFAULT_EE_ROT = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotSpec:
    """Robot model.

    name: built-in robot (``"panda"``) or a label when ``urdf`` is given.
    urdf, ee_frame, base_frame: a URDF file and frame names in it (ee_frame required with urdf).
    mount: arm base in the robot-base (dock) frame: x, y, z m, then roll, pitch, yaw rad
    (extrinsic xyz).
    ee_rotation: quaternion wxyz of the dataset's end-effector frame relative to the URDF
    ee_frame: ``world_T_dataee = world_T_eeframe @ R(ee_rotation)``.
    """

    KEYS: ClassVar[tuple[str, ...]] = ("name", "urdf", "ee_frame", "base_frame", "mount", "ee_rotation")

    name: str = "panda"
    urdf: str | None = None
    ee_frame: str | None = None
    base_frame: str | None = None
    mount: tuple[float, ...] = _ROBOT_DEFAULT_MOUNT
    ee_rotation: tuple[float, ...] = _ROBOT_DEFAULT_EE_ROT

    def __post_init__(self) -> None:
        for k in ("name", "urdf", "ee_frame", "base_frame"):
            v = getattr(self, k)
            if v is not None and (not isinstance(v, str) or not v):
                raise DatasetError(f"{k}: must be a non-empty string, got {v!r}")
        if not self.name:
            raise DatasetError("name: must be a non-empty string")
        if self.urdf is None and self.name not in BUILTIN_ROBOTS:
            raise DatasetError(
                f"name: unknown built-in robot {self.name!r} (known: {', '.join(BUILTIN_ROBOTS)}; "
                "or give urdf and ee_frame)"
            )
        if self.urdf is not None and self.ee_frame is None:
            raise DatasetError("ee_frame: required when urdf is given")
        object.__setattr__(self, "mount", floats(self.mount, 6, "mount"))
        q = floats(self.ee_rotation, 4, "ee_rotation")
        if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
            raise DatasetError(f"ee_rotation: quaternion wxyz must have unit norm, got {list(q)}")
        object.__setattr__(self, "ee_rotation", q)

    @property
    def is_default(self) -> bool:
        return self == RobotSpec()

    def ee_rotation_matrix(self) -> np.ndarray:
        """R(ee_rotation) ``(3, 3) float64``."""
        return rotation_to_matrix(np.asarray(self.ee_rotation), "quat_wxyz")

    def to_dict(self) -> str | dict[str, Any]:
        if self.is_default:
            return "panda"
        out: dict[str, Any] = {"name": self.name}
        for k in ("urdf", "ee_frame", "base_frame"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        if self.mount != _ROBOT_DEFAULT_MOUNT:
            out["mount"] = list(self.mount)
        if self.ee_rotation != _ROBOT_DEFAULT_EE_ROT:
            out["ee_rotation"] = list(self.ee_rotation)
        return out

    @classmethod
    def from_dict(cls, d: Any) -> RobotSpec:
        if isinstance(d, RobotSpec):
            return d
        if isinstance(d, str):
            return cls(name=d)
        d = only_keys(d, cls.KEYS, "")
        return cls(**d)
