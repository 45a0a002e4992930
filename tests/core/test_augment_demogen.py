"""Acceptance on real data: augment the three real DemoGen datasets and check every invariant."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr
from dockanywhere.core import frames
from dockanywhere.core.augment import robot_config_from_attrs
from dockanywhere.core.cli import main
from dockanywhere.core.dataset import load_description, open_dataset
from dockanywhere.core.robot import RobotModel

ROOT = Path(__file__).resolve().parents[2]
DEMOGEN = ROOT / "data" / "demogen"
# the independent checker lives outside the project, beside it when present
CHECKER = Path(os.environ.get("DOCKANYWHERE_SHARED", ROOT.parent / "shared")) / "tools" / "check_dataset.py"
# DemoGen's hand-made motion/skill boundaries (data/demogen/README.md)
HAND_MADE = {"mug": [0, 5, 39, 46], "flower": [0, 6, 68, 83], "egg": [0, 7]}


@pytest.fixture(scope="module", params=["mug", "flower", "egg"])
def augmented(request, demogen_augmented):
    aug = demogen_augmented(request.param)
    src = open_dataset(aug.source, load_description(aug.spec))
    return aug.name, src, aug.out, aug.report, aug.report_path


def dp3_load(path: Path) -> dict:
    """What DP3's ReplayBuffer.copy_from_path does with zarr 2: plain group reads."""
    root = zarr.open(str(path), mode="r")
    data = {k: root["data"][k][:] for k in ("state", "action", "point_cloud")}
    data["episode_ends"] = root["meta"]["episode_ends"][:]
    return data


def test_twelve_episodes_dp3_readable(augmented):
    _, _, out, report, _ = augmented
    d = dp3_load(out)
    assert len(d["episode_ends"]) == 12 == len(report["episodes"])
    assert d["point_cloud"].dtype == np.float32 and d["point_cloud"].shape[1:] == (1024, 6)
    assert d["episode_ends"][-1] == len(d["state"]) == len(d["action"])
    assert (zarr.open(str(out), "r")["data/point_cloud"].chunks[0]) == 100


def test_skill_frames_equal_source_and_gripper_copied(augmented):
    _, src, out, report, _ = augmented
    d = dp3_load(out)
    raw = zarr.open(str(out), "r")
    for ep in report["episodes"]:
        sep = src.episode(ep["source_episode"])
        o0, o1 = ep["frames"]
        assert o1 - o0 == sep.num_frames
        np.testing.assert_array_equal(d["action"][o0:o1, 6], sep.action[:, 6])
        n_skill = 0
        for seg in ep["segments"]:
            if seg["kind"] != "skill":
                continue
            a, b = seg["output"]
            s0, s1 = seg["source"]
            n_skill += b - a
            np.testing.assert_array_equal(d["action"][o0 + a : o0 + b], sep.action[s0:s1])
            np.testing.assert_array_equal(d["state"][o0 + a : o0 + b], sep.state[s0:s1])
            np.testing.assert_array_equal(d["point_cloud"][o0 + a : o0 + b], sep.point_cloud[s0:s1])
        assert n_skill > 0
        # the motion frames did change: the robot was moved somewhere else
        assert not np.allclose(d["point_cloud"][o0], sep.point_cloud[0])
    assert raw.attrs["dockanywhere"]["action"]["mode"] == "absolute"


def test_steps_start_pose_and_reachability(augmented):
    _, src, out, report, _ = augmented
    d = dp3_load(out)
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    base_pose = zarr.open(str(out), "r")["meta/base_pose"][:]
    for i, ep in enumerate(report["episodes"]):
        sep = src.episode(ep["source_episode"])
        o0, o1 = ep["frames"]
        src_step = np.linalg.norm(np.diff(sep.state[:, :3], axis=0), axis=1).max()
        out_step = np.linalg.norm(np.diff(d["state"][o0:o1, :3], axis=0), axis=1).max()
        assert out_step <= 2 * src_step + 1e-6
        D = frames.dock_displacement(sep.base_pose, base_pose[i])
        want = frames.transform_points(D, sep.state[0, :3].astype(np.float64)[None])[0]
        np.testing.assert_allclose(d["state"][o0, :3], want, atol=1e-5)
        poses = src.attrs.action.poses(d["action"][o0:o1], src.attrs.rotation)
        q0 = robot.ik(poses[0], base_pose[i], robot.neutral)
        q, ok = robot.ik_trajectory(poses, base_pose[i], q0.q)
        assert ok.all(), f"episode {i}: frames {np.nonzero(~ok)[0]} unreachable from {base_pose[i]}"


def test_outputs_match_their_report_and_source(augmented):
    """Each output episode is where the report says, from the source episode and at the dock it
    names (not the source's), and its segments cover it; where the independent checker is beside
    the project, it passes too."""
    name, src, out, report, rep = augmented
    meta = zarr.open(str(out), "r")["meta"]
    ends = meta["episode_ends"][:]
    starts = np.r_[0, ends[:-1]]
    assert len(report["episodes"]) == len(ends)
    for i, ep in enumerate(report["episodes"]):
        assert tuple(ep["frames"]) == (starts[i], ends[i])
        assert int(meta["source_episode"][i]) == ep["source_episode"]
        np.testing.assert_allclose(meta["base_pose"][i], ep["dock"], atol=1e-6)
        moved = meta["base_pose"][i] - src.episode(ep["source_episode"]).base_pose
        assert np.hypot(*moved[:2]) > 0.01 or abs(moved[2]) > np.deg2rad(1)
        assert sum(b - a for a, b in (s["output"] for s in ep["segments"])) == ends[i] - starts[i]
    if CHECKER.exists():
        res = subprocess.run(
            [sys.executable, str(CHECKER), str(out), "--source", str(DEMOGEN / f"{name}.zarr"), "--report", str(rep)],
            capture_output=True,
            text=True,
        )
        assert res.returncode == 0, res.stdout[-2000:]
        assert res.stdout.strip().splitlines()[-1].endswith("failed=0")


def test_automatic_boundaries_match_hand_made(augmented):
    name, _, _, report, _ = augmented
    for src_ep in report["source_episodes"]:
        got = [s["source"][0] for s in src_ep["segments"]]
        want = HAND_MADE[name]
        assert len(got) == len(want), (got, want)
        assert np.abs(np.subtract(got, want)).max() <= 3, (got, want)


def test_dock_map_plot(augmented, tmp_path):
    _, _, _, _, rep = augmented
    png = tmp_path / "map.png"
    assert main(["plot", str(rep), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
