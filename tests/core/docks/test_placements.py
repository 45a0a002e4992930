"""Object placements: parsing, the motion about an object's centre, sampling, and refusals."""

from __future__ import annotations

import re

import numpy as np
import pytest
from dockanywhere.core import frames
from dockanywhere.core.docks.feasibility import Infeasible
from dockanywhere.core.docks.placements import (
    PlacementSpec,
    check_placement,
    object_motions,
    parse_placement,
    placement_proposals,
)
from dockanywhere.core.request import AugmentRequest, one_line
from dockanywhere.core.vocabulary import RefusalReason
from pydantic import ValidationError


def test_parse_placement_reads_several_objects():
    assert parse_placement("cube=0.05,-0.02,0.3;cubeB=0,0.03,0") == {
        "cube": (0.05, -0.02, 0.3),
        "cubeB": (0.0, 0.03, 0.0),
    }


@pytest.mark.parametrize(
    "text, match",
    [
        ("cube", "name=dx,dy,dyaw"),
        ("cube=1,2", "three finite"),
        ("cube=a,b,c", "numbers"),
        ("cube=0,0,0;cube=1,1,1", "twice"),
        ("cube=nan,0,0", "finite"),
        (";", "names no object"),
    ],
)
def test_parse_placement_names_what_is_wrong(text, match):
    with pytest.raises(ValueError, match=match):
        parse_placement(text)


def test_motion_turns_about_the_centre_and_shifts_it():
    c = np.array([0.1, -0.2, 0.02])
    M = frames.planar_motion_about(c, (0.05, -0.02, np.pi / 2))
    np.testing.assert_allclose(M @ np.r_[c, 1.0], np.r_[c + [0.05, -0.02, 0.0], 1.0], atol=1e-12)
    # a point 1 cm along +x of the centre ends 1 cm along +y of the new centre (quarter turn about z)
    np.testing.assert_allclose(M @ np.r_[c + [0.01, 0, 0], 1.0], np.r_[c + [0.05, -0.01, 0.0], 1.0], atol=1e-12)


def test_object_motions_refuse_unknown_names_and_leave_others_alone():
    M = object_motions({"cube": (0.1, 0.0, 0.0)}, ["cube", "cubeB"], np.zeros((2, 3)))
    np.testing.assert_allclose(M[0, :3, 3], [0.1, 0.0, 0.0])
    assert np.array_equal(M[1], np.eye(4))
    with pytest.raises(ValueError, match="unknown object 'mug'"):
        object_motions({"mug": (0, 0, 0)}, ["cube"], np.zeros((1, 3)))


def test_sampled_placements_are_seeded_and_within_bounds():
    spec = PlacementSpec(count=3, xy_m=0.05, yaw_deg=20.0, seed=4)
    a = list(placement_proposals(spec, ["cube", "cubeB"], episode=2, dock_index=1))
    b = list(placement_proposals(spec, ["cube", "cubeB"], episode=2, dock_index=1))
    c = list(placement_proposals(spec, ["cube", "cubeB"], episode=2, dock_index=2))
    assert a == b and a != c and len(a) == spec.tries == 30
    d = np.array([v for p in a for v in p.values()])
    assert np.hypot(d[:, 0], d[:, 1]).max() <= 0.05 + 1e-9 and np.abs(d[:, 2]).max() <= np.deg2rad(20.0) + 1e-9
    assert list(placement_proposals(PlacementSpec(), ["cube"], 0, 0)) == [{}]  # objects stay


def _table_and_two_boxes():
    """A 1 m x 1 m table at z = 0 (label 0) and two 4 cm cubes on it (labels 2, 3), 10 cm apart."""
    g = np.linspace(-0.5, 0.5, 60)
    tx, ty = np.meshgrid(g, g)
    table = np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], axis=1)
    s = np.linspace(-0.02, 0.02, 6)
    cube = np.stack(np.meshgrid(s, s, s + 0.021), axis=-1).reshape(-1, 3)
    pts = np.concatenate([table, cube, cube + [0.1, 0.0, 0.0]])
    labels = np.r_[np.zeros(len(table)), np.full(len(cube), 2), np.full(len(cube), 3)].astype(np.uint8)
    return pts, labels


def test_placement_onto_another_object_is_refused_with_a_reason():
    pts, labels = _table_and_two_boxes()
    names, centres = ["cubeA", "cubeB"], np.array([[0, 0, 0.021], [0.1, 0, 0.021]])
    ok = object_motions({"cubeA": (-0.1, 0.05, 0.3)}, names, centres)
    check_placement(pts, labels, [2, 3], names, ok, 0.005)  # free table: accepted
    onto = object_motions({"cubeA": (0.08, 0.0, 0.0)}, names, centres)
    with pytest.raises(Infeasible, match="cubeA would overlap cubeB") as e:
        check_placement(pts, labels, [2, 3], names, onto, 0.005)
    assert e.value.reason == RefusalReason.PLACEMENT
    off = object_motions({"cubeB": (0.45, 0.0, 0.0)}, names, centres)
    with pytest.raises(Infeasible, match="cubeB would leave the table"):
        check_placement(pts, labels, [2, 3], names, off, 0.005)


def _placements(p, seed: int = 0):
    return AugmentRequest.model_validate({"sample": {"count": 1}, "seed": seed, "placements": p}).to_config().placements


def test_request_placements_name_the_bad_field():
    assert _placements(None).active is False
    spec = _placements({"count": 2, "xy_m": 0.1}, 3)
    assert (spec.count, spec.xy_m, spec.seed) == (2, 0.1, 3)
    assert _placements([{"cube": [0.01, 0, 0]}, {"cube": [0, 0.02, 0]}]).explicit == (
        {"cube": (0.01, 0.0, 0.0)},
        {"cube": (0.0, 0.02, 0.0)},
    )
    for bad, match in (
        ({"xy_m": 0.1}, "placements.sampled.count: Field required"),
        ({"count": 1, "radius": 1}, "placements.sampled.radius: Extra inputs"),
        ([{"cube": [1, 2]}], r"placements\.explicit\.0\.cube"),
        ({"count": 1, "yaw_deg": 400}, "placements.sampled.yaw_deg: Input should be less than or equal to 180"),
        ([], "placements.explicit: List should have at least 1 item"),
    ):
        with pytest.raises(ValidationError) as e:
            _placements(bad)
        assert re.match(match, one_line(e.value)), one_line(e.value)
