"""ManiSkill trajectory files -> contract zarr -> augment -> replay in ManiSkill.

The trajectory is recorded here with ManiSkill's own RecordEpisode wrapper (point-cloud
observations, ``pd_ee_pose``), driven by the project's scripted expert.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mani_skill")

import h5py  # noqa: E402
from dockanywhere.core import frames  # noqa: E402
from dockanywhere.core.augment import AugmentConfig, augment  # noqa: E402
from dockanywhere.core.dataset import open_dataset  # noqa: E402
from dockanywhere.core.docks.proposals import SampleSpec  # noqa: E402
from dockanywhere.core.sim.control import action_rows, pd_ee_pose_target, sim_action  # noqa: E402
from dockanywhere.core.sim.envs import OBS_RGB, base_pose, camera_params, make_env, reset  # noqa: E402
from dockanywhere.core.sim.expert import ScriptedExpert  # noqa: E402
from dockanywhere.core.sim.observe import contract_attrs  # noqa: E402
from dockanywhere.core.sim.replay import replay  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from dockanywhere.core.tasks import task_spec  # noqa: E402

pytestmark = pytest.mark.slow
TASK = "PickCube-v1"
# the independent checker lives outside the project, beside it when present
CHECKER = Path(__file__).resolve().parents[4] / "shared" / "tools" / "check_dataset.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dockanywhere.core.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One successful PickCube episode (seed 0) in RecordEpisode's .h5 + .json."""
    from mani_skill.utils.wrappers.record import RecordEpisode

    root = tmp_path_factory.mktemp("ms")
    env = RecordEpisode(
        make_env(TASK, obs_mode=OBS_RGB),
        str(root),
        save_trajectory=True,
        trajectory_name="pick",
        save_video=False,
        save_on_reset=True,
    )
    attrs = contract_attrs(task_spec(TASK), camera_params(env), "rot6d")
    try:
        reset(env, 0)
        expert = ScriptedExpert(env, TASK)
        for t in range(200):
            pose, grip = expert.next()
            row = action_rows(pose[None], np.array([grip]), attrs)[0]
            *_, info = env.step(sim_action(row, attrs, base_pose(env)))
            if bool(np.asarray(info["success"]).reshape(-1)[0]) and t > 5:
                break
    finally:
        env.close()
    return root / "pick.h5"


@pytest.fixture(scope="module")
def imported(recorded, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("zarr") / "pick.zarr"
    res = run("import", str(recorded), "--format", "maniskill", "--out", str(out), "--no-progress")
    assert res.returncode == 0, res.stderr
    return out


def test_import_maps_every_field(recorded, imported) -> None:
    ds = open_dataset(imported)
    meta = json.loads(recorded.with_suffix(".json").read_text())
    assert ds.num_episodes == 1 and ds.num_points == 1024 and ds.channels == 6
    np.testing.assert_array_equal(ds.env_seeds, [meta["episodes"][0]["episode_seed"]])
    np.testing.assert_allclose(ds.base_poses, [[-0.615, 0, 0]], atol=1e-6)
    assert [o.to_dict() for o in ds.attrs.objects] == [{"name": "cube", "label": 2}]
    assert ds.attrs.task == TASK and ds.attrs.camera is not None
    assert ds.attrs.extension_warning() is None  # the contract lists what the importer writes
    ep = ds.episode(0)
    with h5py.File(recorded) as f:
        g = f["traj_0"]
        T = len(g["actions"])
        tcp = frames.pose7_to_matrix(g["obs/extra/tcp_pose"][()].astype(np.float64))
        qpos = g["obs/agent/qpos"][()]
        actions = g["actions"][()].astype(np.float64)
        ext = g["obs/sensor_param/dock_camera/extrinsic_cv"][0]
    assert ep.num_frames == T
    np.testing.assert_allclose(ep.ee_poses(), tcp[:T], atol=1e-5)
    np.testing.assert_allclose(ep.joint_pos, qpos[:T, :7], atol=1e-7)
    # pd_ee_pose targets (base frame) carried to the world; ManiSkill's +1 open is the contract's -1
    world = pd_ee_pose_target(actions[:, :6], frames.se2_matrix(np.array([-0.615, 0.0, 0.0])))
    np.testing.assert_allclose(ds.attrs.action.poses(ep.action, ds.attrs.rotation), world, atol=1e-5)
    np.testing.assert_array_equal(ep.action[:, -1], -actions[:, -1])
    world_T_cam = frames.invert(np.vstack([ext, [0, 0, 0, 1]]))
    np.testing.assert_allclose(ds.attrs.camera.extrinsic_matrix(), world_T_cam, atol=1e-5)
    labels = set(np.unique(ep.point_label).tolist())
    assert {1, 2} <= labels and labels <= {0, 1, 2}
    if CHECKER.exists():
        res = subprocess.run([sys.executable, str(CHECKER), str(imported)], capture_output=True, text=True)
        assert res.returncode == 0 and res.stdout.strip().endswith("failed=0"), res.stdout[-2000:]


def test_round_trip_augment_and_replay(imported, tmp_path) -> None:
    src = open_dataset(imported)
    out = tmp_path / "aug.zarr"
    report = augment(
        src, out, AugmentConfig(sample=SampleSpec(count=2), actions=ActionConfig(scale_frames=True)), progress=False
    ).to_json()
    assert len(report["episodes"]) >= 1 and "warnings" not in report
    assert open_dataset(out).attrs.task == TASK
    rep = replay(out, TASK, tmp_path / "replay.json", reference=None)
    assert rep["overall"]["success"] == len(report["episodes"]), rep["overall"]


def assert_refused(res: subprocess.CompletedProcess, out: Path, *needles: str) -> None:
    assert res.returncode == 2, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("dockanywhere: error:") and "Traceback" not in res.stderr, res.stderr
    for n in needles:
        assert n in line, line
    assert not out.exists() and not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]


def _broken_copy(recorded: Path, tmp: Path, name: str, edit) -> Path:
    dst = tmp / f"{name}.h5"
    shutil.copy(recorded, dst)
    shutil.copy(recorded.with_suffix(".json"), dst.with_suffix(".json"))
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def test_broken_files(recorded, tmp_path) -> None:
    out = tmp_path / "out.zarr"

    def imp(path: Path) -> subprocess.CompletedProcess:
        return run("import", str(path), "--format", "maniskill", "--out", str(out), "--no-progress")

    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(recorded.read_bytes()[: recorded.stat().st_size // 2])
    shutil.copy(recorded.with_suffix(".json"), truncated.with_suffix(".json"))
    assert_refused(imp(truncated), out, "truncated.h5")

    def no_cloud(f):
        del f["traj_0/obs/pointcloud"]

    assert_refused(
        imp(_broken_copy(recorded, tmp_path, "nocloud", no_cloud)),
        out,
        "traj_0/obs/pointcloud/xyzw: missing",
        "obs_mode='pointcloud'",
    )

    def short_tcp(f):
        tcp = f["traj_0/obs/extra/tcp_pose"][()]
        del f["traj_0/obs/extra/tcp_pose"]
        f["traj_0/obs/extra/tcp_pose"] = tcp[:-2]

    n = len(h5py.File(recorded)["traj_0/obs/extra/tcp_pose"])
    assert_refused(
        imp(_broken_copy(recorded, tmp_path, "short", short_tcp)),
        out,
        f"traj_0/obs/extra/tcp_pose: shape ({n - 2}, 7), need ({n}, 7)",
    )
    no_json = tmp_path / "alone.h5"
    shutil.copy(recorded, no_json)
    assert_refused(imp(no_json), out, "alone.json: missing")
