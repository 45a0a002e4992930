"""Three scripted experts that approach differently; the default parse follows the threshold rule
on every one, and the continuous-approach expert's demos augment to the requested docks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.augment import AugmentConfig, augment  # noqa: E402
from dockanywhere.core.dataset import open_dataset  # noqa: E402
from dockanywhere.core.docks.proposals import SampleSpec  # noqa: E402
from dockanywhere.core.parsing.parse import ParseConfig, parse_episode  # noqa: E402
from dockanywhere.core.parsing.segments import gripper_events  # noqa: E402
from dockanywhere.core.sim.envs import make_env  # noqa: E402
from dockanywhere.core.sim.expert import STYLES  # noqa: E402
from dockanywhere.core.sim.record import record  # noqa: E402
from dockanywhere.core.synthesis.actions import ActionConfig  # noqa: E402
from dockanywhere.core.vocabulary import SegmentKind  # noqa: E402

pytestmark = pytest.mark.slow
TASKS = ("PickCube-v1", "StackCube-v1")
EPISODES = 3


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = make_env(request.param)
    yield request.param, e
    e.close()


@pytest.fixture(scope="module")
def recorded(env, tmp_path_factory):
    task, e = env
    tmp = tmp_path_factory.mktemp(task)
    out = {}
    for style in STYLES:
        out[style] = tmp / f"{style}.zarr"
        assert record(task, EPISODES, 0, out[style], env=e, expert=style)["complete"]
    return task, out


def _rule_start(ep, threshold: float = 0.1) -> int:
    """The paper's rule, computed here from scratch: the first frame whose commanded TCP is within
    ``threshold`` of where the gripper first closes."""
    pos = ep.action_poses()[:, :3, 3]
    grasp = pos[gripper_events(ep.gripper_action())[0]]
    return int(np.argmax(np.linalg.norm(pos - grasp, axis=1) < threshold))


@pytest.mark.parametrize("style", STYLES)
def test_first_skill_within_three_frames_of_the_threshold_rule(recorded, style):
    _, out = recorded
    src = open_dataset(out[style])
    for i in range(src.num_episodes):
        ep = src.episode(i)
        parsed = parse_episode(ep, src.attrs, ParseConfig())
        first = next(s for s in parsed.segments if s.kind == SegmentKind.SKILL)
        assert first.start > 0
        assert abs(first.start - _rule_start(ep)) <= 3, (style, i, first.start, _rule_start(ep))


def test_continuous_approach_refinement_is_overruled_in_the_summary(recorded):
    """The old fine-motion extension took the whole turning descent; the summary says it was refused."""
    _, out = recorded
    src = open_dataset(out["continuous"])
    notes = [
        parse_episode(src.episode(i), src.attrs, ParseConfig()).summary()["parse_notes"]
        for i in range(src.num_episodes)
    ]
    assert all(any("overruled for frames 1.." in n for n in ns) for ns in notes), notes


def test_continuous_approach_augments_to_the_requested_docks(recorded, tmp_path):
    _, out = recorded
    src = open_dataset(out["continuous"])
    cfg = AugmentConfig(sample=SampleSpec(count=8, seed=0))
    report = augment(src, tmp_path / "aug.zarr", cfg, progress=False).to_json()
    requested = 8 * src.num_episodes
    assert len(report["episodes"]) >= 0.95 * requested, report["rejected"][:5]


@pytest.mark.parametrize("style", STYLES)
def test_every_style_augments_with_scaled_frames(recorded, style, tmp_path):
    """With scaled motion frame counts no dock is refused for a jump of the state (the source's
    tracking lag squeezed into one step), on every expert's demos of both tasks, and an output as
    long as its source is frame-aligned with it (same gripper commands)."""
    task, out = recorded
    src = open_dataset(out[style])
    cfg = AugmentConfig(sample=SampleSpec(count=4, seed=0), actions=ActionConfig(scale_frames=True))
    out_path = tmp_path / "aug.zarr"
    report = augment(src, out_path, cfg, progress=False, allow_empty=True).to_json()
    jumps = [r["detail"] for r in report["rejected"] if "would jump" in r["detail"]]
    assert not jumps, (task, style, jumps[:3])
    whole = {r["source_episode"] for r in report["rejected"] if r["dock"] is None}
    assert len(report["episodes"]) >= 0.9 * 4 * (src.num_episodes - len(whole)), report["rejected"][:5]
    aug = open_dataset(out_path)
    for k, ep in enumerate(report["episodes"]):
        source, made = src.episode(ep["source_episode"]), aug.episode(k)
        if len(made.state) == len(source.state):
            assert np.array_equal(made.gripper_action(), source.gripper_action()), (task, style, k)


def test_visibility_compares_the_same_source_frame_at_both_docks(tmp_path):
    """StackCube seed 7, teleop expert: the arm uncovers the target cube between the frame before
    the stacking skill and the skill's first frame (0 % of it visible, then 19 %). The check once
    measured the source at the skill's first frame and the new dock at the frame before, and refused
    every dock ("6 % vs 19 %"); measured at the same frame at both docks, the docks are accepted."""
    env = make_env("StackCube-v1")
    try:
        assert record("StackCube-v1", 1, 7, tmp_path / "src.zarr", env=env, expert="teleop")["seeds"] == [7]
    finally:
        env.close()
    src = open_dataset(tmp_path / "src.zarr")
    cfg = AugmentConfig(sample=SampleSpec(count=2, seed=0, budget=20), actions=ActionConfig(scale_frames=True))
    report = augment(src, tmp_path / "aug.zarr", cfg, progress=False, allow_empty=True).to_json()
    assert len(report["episodes"]) == 2, [r["detail"] for r in report["rejected"]][:5]
    for ep in report["episodes"]:
        vis = ep["checks"]["visibility"]
        assert vis["new"] >= 0.5 * vis["source"], vis
