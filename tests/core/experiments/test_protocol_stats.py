"""The experiment's pure parts, without the simulator: Wilson intervals, the paired bootstrap, the
stratified dock draw, near/far classification, seed ranges and the scales' episode counts."""

from __future__ import annotations

import numpy as np
import pytest
from dockanywhere.core.experiments.protocol import (
    SEED_RANGES,
    DockingExperiment,
    DockPlan,
    classify_dock,
    default_ranges,
    dock_coords,
    docks_from_coords,
    near_moves,
    nearest_distances,
    new_scene_seeds,
    span_of,
    stratified_coords,
)
from dockanywhere.core.experiments.stats import paired_bootstrap, paired_difference, wilson

SOURCE, CENTRE = np.array([-0.615, 0.0, 0.0]), np.zeros(2)


def test_wilson_matches_the_closed_form_and_known_values():
    # 0 of 1 and 5 of 10: the textbook values
    assert wilson(0, 1) == pytest.approx((0.0, 0.7935), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    for k, n in ((0, 20), (7, 20), (20, 20), (13, 50)):
        p, z = k / n, 1.959963984540054
        c, h = (
            (p + z * z / (2 * n)) / (1 + z * z / n),
            z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n),
        )
        lo, hi = wilson(k, n)
        assert (lo, hi) == pytest.approx((max(c - h, 0), min(c + h, 1)))
        assert lo <= p <= hi
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_paired_bootstrap_is_seeded_and_brackets_the_mean():
    rng = np.random.default_rng(3)
    d = rng.choice([-1.0, 0.0, 0.0, 1.0, 1.0], size=80)
    lo, hi = paired_bootstrap(d, 10_000, seed=0)
    assert (lo, hi) == paired_bootstrap(d, 10_000, seed=0)
    assert lo < d.mean() < hi
    # about +-1.96 standard errors for a mean of 80 values
    se = d.std(ddof=1) / np.sqrt(len(d))
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.15)
    assert paired_bootstrap(np.full(5, 0.4)) == pytest.approx((0.4, 0.4))


def _rows(arm, seed, successes, docks=((0.1, 0.2, 0.3), (0.4, 0.5, 0.6)), scene="demo"):
    k = iter(successes)
    return [
        {
            "arm": arm,
            "train_seed": seed,
            "dock": list(d),
            "dock_condition": "unseen_near",
            "scene": scene,
            "env_seed": s,
            "success": bool(next(k)),
        }
        for d in docks
        for s in (0, 1)
    ]


def test_paired_difference_averages_train_seeds_per_case_then_bootstraps_the_cases():
    rows = _rows("a", 0, [1, 1, 0, 1]) + _rows("a", 1, [1, 0, 0, 1]) + _rows("b", 0, [0, 1, 0, 0])
    rows += _rows("b", 1, [0, 0, 0, 1]) + _rows("a", 0, [0, 0, 0, 0], scene="new")  # another scene: not paired
    e = paired_difference(rows, "a", "b", ("unseen_near",), "demo", 2000, 0)
    per_case = np.array([1, 0.5, 0, 1]) - np.array([0, 0.5, 0, 0.5])
    assert e["cases"] == 4 and e["difference"] == pytest.approx(per_case.mean())
    assert e["bootstrap95"] == pytest.approx(paired_bootstrap(per_case, 2000, 0), abs=1e-4)
    assert e["per_train_seed"] == {"0": pytest.approx(0.5), "1": pytest.approx(0.25)}
    assert paired_difference(rows, "a", "c", ("unseen_near",), "demo") is None


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_train_docks_are_stratified_over_sides_yaw_signs_and_distance(n):
    c = stratified_coords(n, np.random.default_rng(n), default_ranges())
    lo, hi = default_ranges()
    assert np.all((c >= lo) & (c <= hi))
    # distance ratio: one dock per stratum
    strata = np.floor((c[:, 0] - lo[0]) / (hi[0] - lo[0]) * n).astype(int)
    assert sorted(strata) == list(range(n))
    if n >= 2:
        docks = docks_from_coords(c, SOURCE, CENTRE)
        assert {np.sign(b) for b in c[:, 1]} == {-1, 1} and {np.sign(y) for y in c[:, 2]} == {-1, 1}
        # both sides of the source and both headings
        assert np.sign(docks[:, 1]).min() < 0 < np.sign(docks[:, 1]).max()
        assert docks[:, 2].min() < 0 < docks[:, 2].max()
    with pytest.raises(ValueError):
        stratified_coords(2, np.random.default_rng(0), np.array([[0.9, 0.0, 0.0], [1.1, 20.0, 15.0]]))


def test_dock_coordinates_invert_the_augmentations_dock_sampling():
    c = np.array([[1.0, 0.0, 0.0], [0.9, 12.5, -7.0], [1.12, -19.0, 14.0]])
    back = dock_coords(docks_from_coords(c, SOURCE, CENTRE), SOURCE, CENTRE)
    np.testing.assert_allclose(back, c, atol=0.02)
    np.testing.assert_allclose(docks_from_coords(c[:1], SOURCE, CENTRE)[0], SOURCE)


def test_near_and_far_are_classified_against_the_span():
    span = span_of(np.array([[0.9, -10.0, -5.0], [1.1, 10.0, 5.0]]))
    width = span[1] - span[0]
    inside = np.array([1.0, 0.0, 0.0])
    cases = {
        "unseen_near": [inside, span[0], span[1]],
        "unseen_far": [
            inside + [0.2 * width[0] + 0.1, 0, 0],
            np.array([1.0, -10.0 - 0.15 * width[1], 0.0]),
            np.array([0.9 - 0.25 * width[0], 0.0, 5.0 + 0.2 * width[2]]),
        ],
        None: [inside + [0.1 + 0.1 * width[0], 0, 0], inside + [0, 0, 5 + 0.3 * width[2]]],
    }
    for want, coords in cases.items():
        assert classify_dock(np.array(coords), span) == [want] * len(coords)
    with pytest.raises(ValueError, match="width"):
        span_of(np.array([[1.0, 0.0, 0.0], [1.0, 3.0, 2.0]]))


@pytest.mark.parametrize("scale", ["smoke", "cpu"])
def test_dock_plans_per_seed_range(scale):
    plans = {r: DockPlan.draw(DockingExperiment.at_scale(scale, seed_range=r)) for r in SEED_RANGES}
    exp = DockingExperiment.at_scale(scale)
    for plan in plans.values():
        conds = [c for _, c in plan.eval]
        assert conds == ["source"] + ["unseen_near"] * exp.near_docks + ["unseen_far"] * exp.far_docks
        unseen = np.array([d for d, c in plan.eval if c != "source"])
        coords = dock_coords(unseen, SOURCE, CENTRE)
        assert classify_dock(coords, plan.span, exp.far_excess) == conds[1:]
        # every unseen dock is at least 2 cm or 2 deg from every trained dock
        near = nearest_distances(unseen, plan.trained)
        shift = np.hypot(*(unseen[:, None, :2] - plan.trained[None, :, :2]).transpose(2, 0, 1))
        turn = np.rad2deg(np.abs(unseen[:, None, 2] - plan.trained[None, :, 2]))
        assert np.all((shift > 0.02) | (turn > 2))
        np.testing.assert_allclose(near[:, 2], shift.min(axis=1), atol=1e-9)
        np.testing.assert_allclose(near[:, 3], turn.min(axis=1), atol=1e-6)
    # the same train docks, other unseen docks in the final range
    np.testing.assert_array_equal(plans["dev"].train, plans["final"].train)
    assert not {d for d, _ in plans["dev"].eval[1:]} & {d for d, _ in plans["final"].eval[1:]}
    d = plans["dev"].describe()
    assert d["eval_docks"][0]["nearest_dxy_m"] == 0 and len(d["train_docks"]) == exp.train_docks


def test_seed_ranges_are_disjoint_from_each_other_and_the_recorder():
    dev, final = (new_scene_seeds(DockingExperiment.at_scale("cpu", seed_range=r)) for r in ("dev", "final"))
    exp = DockingExperiment.at_scale("cpu")
    recorder_tries = set(range(exp.seed, exp.seed + 2 * exp.source_episodes + 4))
    assert not set(dev) & set(final) and not (set(dev) | set(final)) & recorder_tries
    assert len(dev) == exp.new_scenes


def test_cpu_scale_has_the_episodes_and_train_seeds_the_protocol_needs():
    exp = DockingExperiment.at_scale("cpu")
    per = exp.cell_episodes()
    assert set(per) == {(c, s) for c in ("source", "unseen_near", "unseen_far") for s in ("demo", "new")}
    for (cond, _), n in per.items():
        assert n >= (20 if cond == "source" else 50)
    # 50 per train seed too, so the unseen cells do not rest on the seed count; two seeds per model
    assert min(n for (c, _), n in per.items() if c != "source") // len(exp.train_seeds) >= 50
    assert len(exp.train_seeds) >= 2 and exp.optimizer_steps is not None
    smoke = DockingExperiment.at_scale("smoke").cell_episodes()
    assert len(smoke) == 9 and set(smoke.values()) == {1}


def test_near_moves_stay_within_their_bounds():
    exp = DockingExperiment.at_scale("cpu", scenes=("demo", "new", "near"))
    moves = near_moves(exp, list(range(200)), ["cubeA", "cubeB"])
    m = np.array([[v for v in mv.values()] for mv in moves])  # (200, 2, 3)
    assert np.hypot(m[..., 0], m[..., 1]).max() <= 0.02 and np.abs(m[..., 2]).max() <= 15
    assert np.hypot(m[..., 0], m[..., 1]).max() > 0.015 and np.abs(m[..., 2]).max() > 12
    assert moves != near_moves(
        DockingExperiment.at_scale("cpu", seed_range="final"), list(range(200)), ["cubeA", "cubeB"]
    )


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"arms": ("dp3", "dp3+magic")}, "arms"),
        ({"task": "PushCube-v1"}, "task"),
        ({"scenes": ("demo",)}, "scenes"),
        ({"seed_range": "test"}, "seed_range"),
        ({"train_seeds": (0, 0)}, "train_seeds"),
        ({"demo_scenes": 3}, "demo_scenes"),
        ({"near_docks": 0}, "near_docks"),
        ({"seed": 9_997}, "seed"),
        ({"far_excess": (0.3, 0.2)}, "far_excess"),
    ],
)
def test_bad_settings_are_refused(change, match):
    with pytest.raises(ValueError, match=match):
        DockingExperiment.at_scale("smoke", **change)
