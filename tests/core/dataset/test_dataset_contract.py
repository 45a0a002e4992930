"""Contract dataclasses: validation, attribute layout, pose decoding/encoding."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr
from dataset_paths import source
from dockanywhere.core.dataset import (
    ActionLayout,
    CameraSpec,
    ColumnLayout,
    DatasetAttrs,
    DatasetError,
    ObjectSpec,
    RobotSpec,
    description_from_flags,
)
from dockanywhere.core.frames import pose_matrix, rotation_to_matrix

COLS = ColumnLayout(pos=(0, 3), rot=(3, 6), gripper=(6, 7))


def _attrs(**kw) -> DatasetAttrs:
    base = dict(rotation="euler_xyz", state=COLS, action=ActionLayout((0, 3), (3, 6), (6, 7), "absolute"))
    return DatasetAttrs(**{**base, **kw})


def test_attribute_layout_round_trip() -> None:
    cam = CameraSpec(extrinsic=np.eye(4), intrinsic=[[500, 0, 320], [0, 500, 240], [0, 0, 1]], width=640, height=480)
    attrs = _attrs(
        objects=(ObjectSpec("mug", label=2), ObjectSpec("rack", box=((0, 0, 0), (0.1, 0.2, 0.3)))),
        camera=cam,
        robot=RobotSpec(urdf="/x/robot.urdf", ee_frame="tool0", base_frame="base_link", name="ur5"),
    )
    d = attrs.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["state"] == {"pos": [0, 3], "rot": [3, 6], "gripper": [6, 7]}
    assert d["action"]["mode"] == "absolute"
    assert d["gripper"] == {"open": -1.0, "closed": 1.0}
    assert d["objects"] == [{"name": "mug", "label": 2}, {"name": "rack", "box": [[0, 0, 0], [0.1, 0.2, 0.3]]}]
    assert d["robot"] == {"name": "ur5", "urdf": "/x/robot.urdf", "ee_frame": "tool0", "base_frame": "base_link"}
    assert DatasetAttrs.from_dict(d) == attrs
    np.testing.assert_array_equal(DatasetAttrs.from_dict(d).camera.extrinsic_matrix(), np.eye(4))


def test_robot_serialisation() -> None:
    assert RobotSpec().to_dict() == "panda"
    assert RobotSpec.from_dict("panda") == RobotSpec()
    r = RobotSpec(ee_rotation=(0, 1, 0, 0), mount=(0.1, 0, 0.3, 0, 0, 0.5))
    assert r.to_dict() == {"name": "panda", "mount": [0.1, 0, 0.3, 0, 0, 0.5], "ee_rotation": [0, 1, 0, 0]}
    assert RobotSpec.from_dict(r.to_dict()) == r
    np.testing.assert_allclose(r.ee_rotation_matrix(), np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    with pytest.raises(DatasetError, match="ee_rotation: quaternion wxyz must have unit norm"):
        RobotSpec(ee_rotation=(1, 1, 0, 0))
    with pytest.raises(DatasetError, match="mount: need 6 numbers"):
        RobotSpec(mount=(0, 0, 0))


def test_validation_messages() -> None:
    with pytest.raises(DatasetError, match="rotation: unknown code 'euler_zzz'"):
        _attrs(rotation="euler_zzz")
    with pytest.raises(DatasetError, match="state.rot: columns \\[3, 6\\] are 3 wide, rotation 'rot6d' needs 6"):
        _attrs(rotation="rot6d")
    with pytest.raises(DatasetError, match="version: unsupported contract version 2"):
        _attrs(version=2)
    with pytest.raises(DatasetError, match="pos: needs 3 columns"):
        ColumnLayout((0, 2), (2, 5), (5, 6))
    with pytest.raises(DatasetError, match="mode: unknown action mode 'relative'"):
        ActionLayout((0, 3), (3, 6), (6, 7), "relative")
    with pytest.raises(DatasetError, match="box: empty box"):
        ObjectSpec("mug", box=((0, 0, 0), (1, -1, 1)))
    with pytest.raises(DatasetError, match="label: object 'mug' needs exactly one of label or box"):
        ObjectSpec("mug", label=2, box=((0, 0, 0), (1, 1, 1)))
    with pytest.raises(DatasetError, match="label: must be an integer 2..255"):
        ObjectSpec("mug", label=1)
    with pytest.raises(DatasetError, match="extrinsic: not a rigid transform"):
        CameraSpec(extrinsic=np.eye(4) * 2, intrinsic=np.eye(3), width=4, height=4)
    with pytest.raises(DatasetError, match="objects\\[1\\].name: duplicate object name 'mug'"):
        _attrs(objects=(ObjectSpec("mug", label=2), ObjectSpec("mug", label=3)))
    with pytest.raises(DatasetError, match="rotaion: unknown key; did you mean 'rotation'"):
        DatasetAttrs.from_dict({**_attrs().to_dict(), "rotaion": "quat_wxyz"})
    assert DatasetAttrs.from_dict({**_attrs().to_dict(), "foo": 1}).extension_keys == ["foo"]


def test_replace_is_validated() -> None:
    a = _attrs()
    assert a.replace(gripper_open=0.0, gripper_closed=0.08).gripper_closed == 0.08
    with pytest.raises(DatasetError, match="gripper: open and closed values are equal"):
        a.replace(gripper_closed=-1.0)
    np.testing.assert_array_equal(a.gripper_closed_mask([-1.0, 0.9, 0.1, -0.2]), [False, True, True, False])


def test_poses_and_with_poses_on_real_states() -> None:
    state = zarr.open_group(str(source("flower")), mode="r")["data/state"][:]
    P = COLS.poses(state, "euler_xyz")
    assert P.shape == (len(state), 4, 4) and P.dtype == np.float64
    want = pose_matrix(state[:, :3], rotation_to_matrix(state[:, 3:6], "euler_xyz"))
    np.testing.assert_array_equal(P, want)
    back = COLS.with_poses(state, P, "euler_xyz")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, state)  # unchanged poses give back identical numbers
    np.testing.assert_array_equal(COLS.gripper_values(state), state[:, 6])
    moved = P.copy()
    moved[:, :3, 3] += 0.5
    out = COLS.with_poses(state, moved, "euler_xyz")
    np.testing.assert_allclose(out[:, :3], state[:, :3] + 0.5, atol=1e-6)
    np.testing.assert_array_equal(out[:, 3:], state[:, 3:])
    # half the rows turned: those are encoded again, the others keep their recorded numbers; the
    # rows' rotations given as decoded already change nothing
    turned = moved.copy()
    turned[::2, :3, :3] = turned[::2, :3, :3] @ rotation_to_matrix(np.array([0.0, 0.0, 0.3]), "rotvec")
    out = COLS.with_poses(state, turned, "euler_xyz")
    np.testing.assert_array_equal(out, COLS.with_poses(state, turned, "euler_xyz", decoded=P[:, :3, :3]))
    np.testing.assert_array_equal(out[1::2, 3:], state[1::2, 3:])
    np.testing.assert_allclose(COLS.poses(out, "euler_xyz")[::2, :3, :3], turned[::2, :3, :3], atol=1e-6)


def test_quaternion_sign_kept() -> None:
    layout = ColumnLayout((0, 3), (3, 7), (7, 8))
    rows = np.zeros((2, 8), dtype=np.float32)
    rows[0, 3:7] = [-0.5, -0.5, -0.5, -0.5]  # w < 0 on purpose
    rows[1, 3:7] = [0.0, 1.0, 0.0, 0.0]
    back = layout.with_poses(rows, layout.poses(rows, "quat_wxyz"), "quat_wxyz")
    np.testing.assert_allclose(back, rows, atol=1e-7)
    with pytest.raises(DatasetError, match="data/state: rot columns \\[3, 7\\] are 4 wide, rotation 'rotvec' needs 3"):
        layout.validate_width(8, "rotvec", "data/state")


def test_flags() -> None:
    d = description_from_flags(
        "quat_xyzw",
        state_cols="pos=0:3,rot=3:7,gripper=7:8",
        action_cols={"pos": [0, 3], "rot": [3, 7], "gripper": [7, 9]},
        action_mode="delta",
        delta_from="state",
        rot_delta="world",
        frame="base",
        gripper_open=0.04,
        gripper_closed=0.0,
        objects=["mug=2", "rack=0,0,0,0.1,0.1,0.2"],
    )
    assert d.frame == "base" and d.delta_from == "state" and d.rot_delta == "world" and d.is_delta
    assert d.attrs.state.rot == (3, 7) and d.attrs.action.gripper == (7, 9)
    assert d.attrs.objects[1].box == ((0, 0, 0), (0.1, 0.1, 0.2))
    with pytest.raises(DatasetError, match="state_cols: cannot parse 'pos0:3'"):
        description_from_flags("euler_xyz", state_cols="pos0:3")
    with pytest.raises(DatasetError, match="objects\\[0\\].box: empty box"):
        description_from_flags("euler_xyz", objects=["mug=0,0,0,0,1,1"])
    with pytest.raises(DatasetError, match="frame: unknown frame 'camera'"):
        description_from_flags("euler_xyz", frame="camera")
