"""The CLI's flags are built from the request models: every field has one, a flag left out leaves the
model's default, and a bad value is refused in one line naming the flag."""

from __future__ import annotations

import pytest
from dockanywhere.core.cli import augment_request, build_parser
from dockanywhere.core.request import AugmentOptions, AugmentRequest, PlacementSample, SampleSpec
from dockanywhere.core.request.evaluate import EvaluateRequest
from dockanywhere.core.request.flags import DEST, values_from_args
from dockanywhere.core.request.train import TrainRequest


def _parser():
    return build_parser()


def _augment(*flags: str):
    return _parser().parse_args(["augment", "src.zarr", "--out", "o.zarr", *flags])


def _paths(args) -> set[tuple[str, ...]]:
    return {tuple(k.removeprefix(DEST).split(".")) for k in vars(args) if k.startswith(DEST)}


def test_every_request_field_has_a_flag():
    fields = {("sample", f) for f in SampleSpec.model_fields} | {
        ("placements", f) for f in PlacementSample.model_fields
    }
    fields |= {("options", i.alias or f) for f, i in AugmentOptions.model_fields.items()} | {("seed",), ("episodes",)}
    submit = _parser().parse_args(["submit", "x.zip", "--server", "http://h", "--docks", "1"])
    assert _paths(submit) == fields
    assert _paths(_augment("--docks", "1")) == fields - {("options", "export")}  # the local CLI writes zarr only
    train = _parser().parse_args(["train", "d.zarr", "--out", "run"])
    assert _paths(train) == {(f,) for f in TrainRequest.model_fields}
    evaluate = _parser().parse_args(["submit-evaluate", "J", "--server", "http://h", "--dock=0,0,0"])
    assert _paths(evaluate) == {(f,) for f in EvaluateRequest.model_fields} - {("docks",)}  # --dock, repeatable


def test_flags_left_out_leave_the_models_defaults():
    assert augment_request(_augment("--docks", "2")) == AugmentRequest(sample={"count": 2})
    train = _parser().parse_args(["train", "d.zarr", "--out", "run"])
    assert TrainRequest.model_validate(values_from_args(train, train.request_flags)) == TrainRequest()


def test_flags_give_the_request_the_json_gives():
    flags = [
        "--docks",
        "3",
        "--distance-ratio",
        "0.9,1.1",
        "--bearing-deg=-10,10",
        "--yaw-deg=-5,5",
        "--budget",
        "40",
        "--seed",
        "7",
        "--placements",
        "2",
        "--placement-xy-m",
        "0.02",
        "--placement-yaw-deg",
        "10",
        "--placement-budget",
        "30",
        "--threshold",
        "0.08",
        "--anchor",
        "object",
        "--no-fine-motion",
        "--boundaries",
        "0,5,9",
        "--scale-frames",
        "--no-grow-frames",
        "--planner",
        "RRTstar",
        "--robot-points",
        "linkwise",
        "--validate",
        "sim",
        "--sim-task",
        "StackCube-v1",
        "--episodes",
        "2,0",
    ]
    body = {
        "sample": {
            "count": 3,
            "distance_ratio": [0.9, 1.1],
            "bearing_deg": [-10, 10],
            "yaw_deg": [-5, 5],
            "budget": 40,
        },
        "seed": 7,
        "episodes": [2, 0],
        "placements": {"count": 2, "xy_m": 0.02, "yaw_deg": 10.0, "budget": 30},
        "options": {
            "threshold": 0.08,
            "anchor": "object",
            "fine_motion": False,
            "boundaries": [0, 5, 9],
            "scale_frames": True,
            "grow_frames": False,
            "planner": "RRTstar",
            "robot_points": "linkwise",
            "validate": "sim",
            "sim_task": "StackCube-v1",
        },
    }
    assert augment_request(_augment(*flags)) == AugmentRequest.model_validate(body)
    explicit = augment_request(_augment("--dock=0.1,-0.2,0.3", "--dock=0,0,0.1", "--placement", "cube=0.01,0,0"))
    assert explicit.docks == [(0.1, -0.2, 0.3), (0.0, 0.0, 0.1)] and explicit.sample is None
    assert explicit.placements == [{"cube": (0.01, 0.0, 0.0)}]


@pytest.mark.parametrize(
    "flags, message",
    [
        (("--docks", "2", "--threshold", "5"), "--threshold: Input should be less than 2"),
        (
            ("--docks", "2", "--distance-ratio", "1.2,0.9"),
            "sample: distance_ratio: lo 1.2 is above hi 0.9",
        ),
        (("--docks", "2", "--episodes", "1,1"), "episodes: 1 is listed twice"),
        (("--dock=0,0,0", "--budget", "9"), "--budget: only with --docks N"),
        (("--docks", "2", "--placement-xy-m", "0.1"), "--placement-xy-m: only with --placements M"),
        (("--docks", "2", "--placements", "2", "--placement", "cube=0,0,0"), "give --placement (explicit) or"),
        (("--seed", "1"), "give --docks N or one or more --dock"),
    ],
)
def test_a_bad_flag_is_refused_in_one_line_naming_it(flags, message):
    with pytest.raises(ValueError) as e:
        augment_request(_augment(*flags))
    assert str(e.value).startswith(message), str(e.value)
    assert "\n" not in str(e.value)
