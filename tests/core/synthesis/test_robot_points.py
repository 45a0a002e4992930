"""Robot points rendered from the robot model, measured against ManiSkill's own render at the new dock."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

pytest.importorskip("mani_skill")

from dockanywhere.core import frames  # noqa: E402
from dockanywhere.core.augment import AugmentConfig, AugmentError, augment, robot_config_from_attrs  # noqa: E402
from dockanywhere.core.dataset import DatasetWriter, copy_dataset, open_dataset  # noqa: E402
from dockanywhere.core.docks.feasibility import project  # noqa: E402
from dockanywhere.core.docks.proposals import SampleSpec  # noqa: E402
from dockanywhere.core.robot.model import RobotModel  # noqa: E402
from dockanywhere.core.sim.envs import make_env  # noqa: E402
from dockanywhere.core.sim.replay import replay  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from dockanywhere.core.synthesis.robot_points import (  # noqa: E402
    fps,
    render_robot_points,
    surface_samples,
)
from dockanywhere.core.vocabulary import (
    LABEL_ROBOT,  # noqa: E402
    RobotPoints,
)

pytestmark = pytest.mark.slow
TASK = "PickCube-v1"
CFG = AugmentConfig(sample=SampleSpec(count=1, seed=3), actions=ActionConfig(scale_frames=True), episodes=(0,))


@pytest.fixture(scope="module")
def ref_env():
    e = make_env(TASK, reference_scale=4)
    yield e
    e.close()


@pytest.fixture(scope="module")
def sources(pick_cube, tmp_path_factory):
    """The recorded source (its first episode is the one augmented: ``CFG.episodes``), the same without
    its camera attribute, and without joints."""
    tmp = tmp_path_factory.mktemp("robot_points")
    full = open_dataset(pick_cube.path)
    with DatasetWriter(tmp / "nocam.zarr", dataclasses.replace(full.attrs, camera=None)) as w:
        for ep in full:
            w.add_episode(**ep.written())
    copy_dataset(full, tmp / "nojoints.zarr", change=lambda ep: {"joint_pos": None})
    return {
        RobotPoints.RENDERED: full,
        RobotPoints.LINKWISE: open_dataset(tmp / "nocam.zarr"),
        RobotPoints.RIGID: open_dataset(tmp / "nojoints.zarr"),
    }


def test_rendered_robot_points_match_the_simulators_render(sources, ref_env, tmp_path):
    figures = {}
    for mode, src in sources.items():
        out = tmp_path / f"{mode}.zarr"
        report = augment(src, out, CFG, progress=False).to_json()
        assert [e["robot_points"] for e in report["episodes"]] == [mode]
        # the rendering's parts are timed, inside the synthesis and visibility stages they belong to
        stages = report["episodes"][0]["stages_ms"]
        parts = sum(v for k, v in stages.items() if k.startswith("render_"))
        if mode == RobotPoints.RENDERED:
            assert {"render_observed_joints", "render_zbuffer", "render_sampling"} <= set(stages), stages
            assert 0 < parts <= stages["synthesize"] + stages["visibility"], stages
        else:
            assert parts == 0, stages
        rep = replay(out, TASK, env=ref_env)["overall"]
        assert rep["success"] == 1
        figures[mode] = {
            k: rep[k]["robot"]["median"] for k in ("chamfer_mm", "chamfer_floor_mm", "accuracy_mm", "completeness_mm")
        }
    rendered, linkwise = figures[RobotPoints.RENDERED], figures[RobotPoints.LINKWISE]
    assert rendered["accuracy_mm"] < 3.0, figures
    assert rendered["chamfer_mm"] < 1.25 * rendered["chamfer_floor_mm"], figures
    # the link-wise edit keeps the source's pixels (accurate points) but misses the surfaces the new
    # dock brings into view, which the symmetric Chamfer counts; the rigid edit misplaces the arm
    assert rendered["chamfer_mm"] < 0.8 * linkwise["chamfer_mm"] < 0.8 * figures[RobotPoints.RIGID]["chamfer_mm"], (
        figures
    )


def test_a_request_may_ask_for_less_faithful_robot_points(sources, tmp_path):
    """Link-wise on a source with a camera is the link-wise edit of the same source without one;
    rigid keeps the skill frames as recorded, where link-wise moves the arm's points with its links;
    a mode the source cannot give is refused in one line."""
    full = sources[RobotPoints.RENDERED]
    src = full.episode(0)
    outs = {}
    for mode in (RobotPoints.LINKWISE, RobotPoints.RIGID):
        report = augment(
            full, tmp_path / f"{mode}.zarr", dataclasses.replace(CFG, robot_points=mode), progress=False
        ).to_json()
        assert [e["robot_points"] for e in report["episodes"]] == [mode]
        skill = next(s for s in report["episodes"][0]["segments"] if s["kind"] == "skill")
        outs[mode] = open_dataset(tmp_path / f"{mode}.zarr").episode(0)
        got = outs[mode].point_cloud[slice(*skill["output"])]
        robot = outs[mode].point_label[slice(*skill["output"])] == LABEL_ROBOT
        recorded = src.point_cloud[slice(*skill["source"])]
        if mode == RobotPoints.RIGID:
            np.testing.assert_array_equal(got, recorded)
        else:
            assert np.median(np.linalg.norm(got[robot][:, :3] - recorded[robot][:, :3], axis=-1)) > 0.01
    augment(sources[RobotPoints.LINKWISE], tmp_path / "nocam.zarr", CFG, progress=False)
    plain = open_dataset(tmp_path / "nocam.zarr").episode(0)
    for key in ("base_pose", "action", "point_cloud", "joint_pos"):
        np.testing.assert_array_equal(getattr(outs[RobotPoints.LINKWISE], key), getattr(plain, key))
    cfg = dataclasses.replace(CFG, robot_points=RobotPoints.RENDERED)
    refusal = r"^robot_points 'rendered': the source has no camera \(it allows rigid, linkwise\)$"
    with pytest.raises(AugmentError, match=refusal):
        augment(sources[RobotPoints.LINKWISE], tmp_path / "no.zarr", cfg, progress=False)
    cfg = dataclasses.replace(CFG, robot_points="linkwise")
    with pytest.raises(AugmentError, match="the source has no joint positions"):
        augment(sources[RobotPoints.RIGID], tmp_path / "no.zarr", cfg, progress=False)
    assert not (tmp_path / "no.zarr").exists()
    with pytest.raises(ValueError, match="robot_points: expected one of rendered, linkwise, rigid, got 'mesh'"):
        dataclasses.replace(CFG, robot_points="mesh")


def _plain_render(robot, camera, joints, dock, slots: int, box) -> list[np.ndarray]:
    """Per frame, the visible cropped robot surface by the plainest z-buffer: every front-facing
    sample projected in float64, nearest per pixel by a two-key sort, FPS to ``slots``."""
    samples = surface_samples(robot)
    links = robot.link_poses(joints, dock)
    eye = frames.invert(links) @ np.asarray(camera.extrinsic)
    out = []
    for t in range(len(joints)):
        T, c = links[t, samples.link], eye[t, samples.link, :3, 3]
        world = np.einsum("pij,pj->pi", T[:, :3, :3], samples.points) + T[:, :3, 3]
        front = np.einsum("pi,pi->p", samples.normals, c - samples.points) >= 0
        u, v, z = project(camera, world)
        ok = np.flatnonzero(front & (z > 0) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height))
        pix = v[ok] * camera.width + u[ok]
        order = np.lexsort((z[ok], pix))
        first = ok[order[np.r_[True, pix[order][1:] != pix[order][:-1]]]]
        xyz = world[first]
        xyz = xyz[np.all((xyz >= box[0]) & (xyz <= box[1]), axis=1)]
        out.append(xyz[fps(xyz, slots)])
    return out


def test_rendering_culls_only_what_cannot_be_seen(sources):
    """The renderer's shortcuts (links outside the crop that cannot hide it skipped, a batched
    float32 z-buffer, frames rendered in any order) give the plain render's points."""
    src = sources[RobotPoints.RENDERED]
    robot = RobotModel.from_config(robot_config_from_attrs(src.attrs))
    ep = src.episode(0)
    dock = np.asarray(ep.base_pose) + [0.08, -0.1, 0.3]  # a new dock brings other links into view
    joints = ep.joint_pos[::6].astype(np.float64)
    n = 400
    pc = np.zeros((len(joints), n, 3), dtype=np.float32)
    labels = np.full((len(joints), n), LABEL_ROBOT, dtype=np.uint8)
    box = (np.array([-0.45, -0.5, 0.005]), np.array([0.45, 0.5, 0.8]))
    want = _plain_render(robot, src.attrs.camera, joints, dock, n, box)
    got = pc.copy()
    render_robot_points(robot, src.attrs.camera, joints, dock, got, labels, box)
    for t, (a, b) in enumerate(zip(want, got, strict=True)):
        # float32 projection can move a sample lying on a pixel's edge; FPS then picks other points
        gap = 0.5 * (cKDTree(a).query(b)[0].mean() + cKDTree(b).query(a)[0].mean())
        assert gap < 2e-4, (t, gap)
    late = pc.copy()
    render_robot_points(robot, src.attrs.camera, joints, dock, late, labels, box, which=np.array([3, 1]))
    render_robot_points(robot, src.attrs.camera, joints, dock, late, labels, box, which=np.array([0, 2, 4]))
    np.testing.assert_array_equal(late[:5], got[:5])
