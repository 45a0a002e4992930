"""Descriptions of sources that lack the ``dockanywhere`` attribute (DP3 / DemoGen style).

A description is a YAML file (or dict) in the contract's attribute layout plus
import options::

    rotation: euler_xyz              # frames.ROTATION_DIMS code of the rot columns
    frame: world                     # world | base (see below)
    state:  {pos: [0, 3], rot: [3, 6], gripper: [6, 7]}
    action: {pos: [0, 3], rot: [3, 6], gripper: [6, 7], mode: delta,
             delta_from: previous_state, rot_delta: additive}    # the last two only with delta
    gripper: {open: -1.0, closed: 1.0}
    robot: panda                     # or {name, urdf, ee_frame, base_frame, mount, ee_rotation}
    objects: []                      # [{name, label} | {name, box: [[x0,y0,z0],[x1,y1,z1]]}]
    camera: {extrinsic, intrinsic, width, height}                # optional
    version: 1                       # optional

``frame: base`` means positions (point cloud xyz, state and action poses) are in the robot
base frame at each episode's dock ``meta/base_pose`` (default 0, 0, 0); the importer lifts
them into the world with ``frames.se2_matrix(base_pose)``. ``frame: world`` (default) takes
them as world-frame already. Delta semantics are documented in :mod:`.convert`.
Unknown keys are errors naming the key. A description may come from an upload, so its size is
bounded with YAML aliases counted at each use (see :func:`.audit.check_expanded_size`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from dockanywhere.core.frames import ROTATION_DIMS

from .audit import MAX_DESCRIBE_BYTES, check_expanded_size, check_file_size
from .contract import (
    ActionLayout,
    CameraSpec,
    ColumnLayout,
    DatasetAttrs,
    DatasetError,
    ObjectSpec,
    RobotSpec,
    key_prefix,
)
from .convert import DELTA_FROM, ROT_DELTA
from .errors import near_miss, unknown_key_error

FRAMES = ("world", "base")
_ACTION_OPTIONS = ("delta_from", "rot_delta")
_TOP_KEYS = ("version", "rotation", "frame", "state", "action", "gripper", "robot", "objects", "camera")


@dataclass(frozen=True)
class Description:
    """How to read a source without the attribute.

    attrs: the contract attribute the source would carry (action.mode may be ``delta``).
    frame: ``"world"`` or ``"base"``; delta_from / rot_delta: delta semantics (used only
    when ``attrs.action.mode == "delta"``).
    """

    attrs: DatasetAttrs
    frame: str = "world"
    delta_from: str = "previous_state"
    rot_delta: str = "additive"

    def __post_init__(self) -> None:
        if not isinstance(self.attrs, DatasetAttrs):
            raise DatasetError("describe: attrs must be a DatasetAttrs")
        if self.frame not in FRAMES:
            raise DatasetError(f"frame: unknown frame {self.frame!r} (known: {', '.join(FRAMES)})")
        if self.delta_from not in DELTA_FROM:
            raise DatasetError(f"action.delta_from: unknown {self.delta_from!r} (known: {', '.join(DELTA_FROM)})")
        if self.rot_delta not in ROT_DELTA:
            raise DatasetError(f"action.rot_delta: unknown {self.rot_delta!r} (known: {', '.join(ROT_DELTA)})")

    @property
    def is_delta(self) -> bool:
        return self.attrs.action.mode == "delta"

    def to_dict(self) -> dict[str, Any]:
        """YAML-able dict that :func:`load_description` reads back."""
        d = self.attrs.to_dict()
        d["frame"] = self.frame
        if self.is_delta:
            d["action"] = {**d["action"], "delta_from": self.delta_from, "rot_delta": self.rot_delta}
        return d


def _parse(d: Any) -> Description:
    if not isinstance(d, Mapping):
        raise DatasetError(f"describe: must be a mapping of keys, got {type(d).__name__}")
    # other keys are extensions of the attribute (kept); near misses of the description's own keys are typos
    for k in d:
        if k not in _TOP_KEYS and near_miss(k, _TOP_KEYS):
            raise unknown_key_error("", k, _TOP_KEYS)
    d = dict(d)
    frame = d.pop("frame", "world")
    d.setdefault("version", 1)
    opts: dict[str, Any] = {}
    action = d.get("action")
    if isinstance(action, Mapping):
        action = dict(action)
        action_keys = ActionLayout.KEYS + _ACTION_OPTIONS
        for k in action:
            if k not in action_keys and near_miss(k, action_keys):
                raise unknown_key_error("action", k, action_keys)
        for k in _ACTION_OPTIONS:
            if k in action:
                opts[k] = action.pop(k)
        if opts and action.get("mode") != "delta":
            k = next(iter(opts))
            raise DatasetError(f"action.{k}: only meaningful with action.mode delta")
        d["action"] = action
    attrs = DatasetAttrs.from_dict(d)
    return Description(attrs=attrs, frame=frame, **opts)


def load_description(
    source: str | Path | Mapping[str, Any] | Description, max_bytes: int = MAX_DESCRIBE_BYTES
) -> Description:
    """Read a description from a YAML file path, a dict, or pass a Description through.

    Checks that the file takes at most ``max_bytes`` and that the parsed value (file or dict) is at
    most ``max_bytes`` with YAML aliases expanded, before interpreting it."""
    if isinstance(source, Description):
        return source
    if isinstance(source, Mapping):
        check_expanded_size(source, max_bytes, "describe")
        return _parse(source)
    path = Path(source)
    if not path.is_file():
        raise DatasetError(f"describe: no such file {path}")
    data = _load_yaml(path, max_bytes)
    with key_prefix(f"{path}: "):
        return _parse(data if data is not None else {})


def _load_yaml(path: Path, max_bytes: int) -> Any:
    """The parsed YAML file, its size bounded before and after parsing (aliases counted at each use)."""
    check_file_size(path, max_bytes, str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, ValueError) as e:  # ValueError: bad UTF-8, an integer of thousands of digits
        first = " ".join(str(e).split())
        raise DatasetError(f"{path}: not valid YAML ({first})") from None
    except RecursionError:
        raise DatasetError(f"{path}: not valid YAML (nested too deeply)") from None
    check_expanded_size(data, max_bytes, str(path))
    return data


def _cols(value: Any, rotation: str, key: str) -> dict[str, Any]:
    """Column spec from a dict or a CLI string ``"pos=0:3,rot=3:6,gripper=6:7"``; None -> default."""
    if value is None:
        k = ROTATION_DIMS[rotation]
        return {"pos": [0, 3], "rot": [3, 3 + k], "gripper": [3 + k, 4 + k]}
    if isinstance(value, ColumnLayout):
        return {"pos": list(value.pos), "rot": list(value.rot), "gripper": list(value.gripper)}
    if isinstance(value, Mapping):
        return dict(value)
    out: dict[str, Any] = {}
    for part in str(value).split(","):
        name, sep, rng = part.strip().partition("=")
        a, sep2, b = rng.partition(":")
        if not sep or not sep2:
            raise DatasetError(f"{key}: cannot parse {part!r} (need e.g. pos=0:3,rot=3:6,gripper=6:7)")
        try:
            out[name.strip()] = [int(a), int(b)]
        except ValueError:
            raise DatasetError(f"{key}: cannot parse {part!r} (column numbers must be integers)") from None
    return out


def _object(value: Any, i: int) -> ObjectSpec:
    if isinstance(value, ObjectSpec):
        return value
    with key_prefix(f"objects[{i}]."):
        if isinstance(value, Mapping):
            return ObjectSpec.from_dict(value)
        name, sep, rest = str(value).partition("=")
        if not sep:
            raise DatasetError(f"name: cannot parse {value!r} (need name=label or name=x0,y0,z0,x1,y1,z1)")
        nums = [s for s in rest.split(",") if s.strip()]
        try:
            v = [float(s) for s in nums]
        except ValueError:
            v = []
        if len(v) == 1 and v[0] == int(v[0]):
            return ObjectSpec(name=name.strip(), label=int(v[0]))
        if len(v) == 6:
            return ObjectSpec(name=name.strip(), box=((v[0], v[1], v[2]), (v[3], v[4], v[5])))
        raise DatasetError(f"name: cannot parse {value!r} (need name=label or name=x0,y0,z0,x1,y1,z1)")


def description_from_flags(
    rotation: str,
    state_cols: str | Mapping[str, Any] | None = None,
    action_cols: str | Mapping[str, Any] | None = None,
    action_mode: str = "absolute",
    delta_from: str = "previous_state",
    rot_delta: str = "additive",
    frame: str = "world",
    gripper_open: float = -1.0,
    gripper_closed: float = 1.0,
    robot: str | Mapping[str, Any] | RobotSpec = "panda",
    objects: Iterable[str | Mapping[str, Any] | ObjectSpec] = (),
    camera: Mapping[str, Any] | CameraSpec | None = None,
) -> Description:
    """Build a Description from CLI-style flags.

    state_cols / action_cols: ``"pos=0:3,rot=3:6,gripper=6:7"`` or a dict; None gives
    pos 0:3, rot 3:3+k, gripper 3+k:4+k (k = ROTATION_DIMS[rotation]).
    objects: ``"mug=2"`` (label) or ``"mug=x0,y0,z0,x1,y1,z1"`` (world box, metres), or dicts.
    """
    if rotation not in ROTATION_DIMS:
        raise DatasetError(f"rotation: unknown code {rotation!r} (known: {', '.join(ROTATION_DIMS)})")
    with key_prefix("state."):
        state = ColumnLayout.from_dict(_cols(state_cols, rotation, "state_cols"))
    with key_prefix("action."):
        a = ColumnLayout.from_dict(_cols(action_cols, rotation, "action_cols"))
        action = ActionLayout(pos=a.pos, rot=a.rot, gripper=a.gripper, mode=action_mode)
    with key_prefix("robot."):
        robot_spec = RobotSpec.from_dict(robot)
    cam = camera
    if cam is not None and not isinstance(cam, CameraSpec):
        with key_prefix("camera."):
            cam = CameraSpec.from_dict(cam)
    attrs = DatasetAttrs(
        rotation=rotation,
        state=state,
        action=action,
        gripper_open=gripper_open,
        gripper_closed=gripper_closed,
        robot=robot_spec,
        objects=tuple(_object(o, i) for i, o in enumerate(objects)),
        camera=cam,
    )
    return Description(attrs=attrs, frame=frame, delta_from=delta_from, rot_delta=rot_delta)


def absolute_description(desc: Description) -> Description:
    """Same description with action mode ``absolute`` (what the importer produces)."""
    action = dataclasses.replace(desc.attrs.action, mode="absolute")
    return dataclasses.replace(desc, attrs=desc.attrs.replace(action=action))
