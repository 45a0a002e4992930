"""One set of sampling and parsing defaults: the CLI's flags, the request parser, the core's specs and the
service's request schema give the same augmentation when a field is left out."""

from __future__ import annotations

import pytest
from dockanywhere.core.cli import augment_request, build_parser
from dockanywhere.core.docks.placements import PlacementSpec
from dockanywhere.core.docks.proposals import SampleSpec
from dockanywhere.core.parsing.segments import SegmentConfig
from dockanywhere.core.request import AugmentRequest
from dockanywhere.core.synthesis.actions import ActionConfig
from dockanywhere.core.vocabulary import Anchor, Planner
from dockanywhere.service.schemas.jobs import AugmentJobCreate

SAMPLED = ("distance_ratio", "bearing_deg", "yaw_deg", "seed", "budget")
PLACED = ("xy_m", "yaw_deg", "seed", "budget")


def _config(body: dict):
    return AugmentRequest.model_validate(body).to_config()


def _cli_args(*flags: str):
    return build_parser().parse_args(["augment", "src.zarr", "--out", "o.zarr", *flags])


def test_sampling_defaults_agree_everywhere():
    core = SampleSpec(count=3)
    cli = augment_request(_cli_args("--docks", "3")).to_config().sample
    bare = _config({"sample": {"count": 3}}).sample
    api_body = AugmentJobCreate.model_validate({"dataset_id": "D", "sample": {"count": 3}}).request_json()
    api = _config(api_body).sample
    for name in SAMPLED:
        assert getattr(cli, name) == getattr(bare, name) == getattr(api, name) == getattr(core, name), name
    assert cli.tries == core.tries == 3 * 25


def test_placement_defaults_agree_everywhere():
    core = PlacementSpec(count=2)
    cli = augment_request(_cli_args("--docks", "1", "--placements", "2")).to_config().placements
    bare = _config({"sample": {"count": 1}, "placements": {"count": 2}}).placements
    body = {"dataset_id": "D", "sample": {"count": 1}, "placements": {"count": 2}}
    api = _config(AugmentJobCreate.model_validate(body).request_json()).placements
    for name in PLACED:
        assert getattr(cli, name) == getattr(bare, name) == getattr(api, name) == getattr(core, name), name


def test_parse_defaults_agree_everywhere():
    core = SegmentConfig()
    cli = augment_request(_cli_args("--docks", "1")).to_config().parse.segments
    bare = _config({"sample": {"count": 1}}).parse.segments
    api_body = AugmentJobCreate.model_validate({"dataset_id": "D", "sample": {"count": 1}}).request_json()
    api = _config(api_body).parse.segments
    assert cli == bare == api == core
    assert core.anchor is Anchor.CONTACT and core.threshold == 0.1 and core.fine_motion
    for anchor in Anchor:  # every anchor the core knows is offered by the CLI and the API
        assert augment_request(_cli_args("--docks", "1", "--anchor", anchor)).options.anchor == anchor
        body = {"dataset_id": "D", "sample": {"count": 1}, "options": {"anchor": anchor}}
        assert AugmentJobCreate.model_validate(body).request_json()["options"]["anchor"] == anchor


def test_planner_default_agrees_everywhere():
    cli = augment_request(_cli_args("--docks", "1")).to_config().actions.planner.planner
    api_body = AugmentJobCreate.model_validate({"dataset_id": "D", "sample": {"count": 1}}).request_json()
    api = _config(api_body).actions.planner.planner
    assert cli == api == Planner.RRT_CONNECT
    with pytest.raises(SystemExit):  # the CLI offers the planners the core accepts, no other
        _cli_args("--docks", "1", "--planner", "magic")


def test_frame_count_defaults_agree_everywhere():
    core = ActionConfig()
    cli = augment_request(_cli_args("--docks", "1")).to_config().actions
    bare = _config({"sample": {"count": 1}}).actions
    api_body = AugmentJobCreate.model_validate({"dataset_id": "D", "sample": {"count": 1}}).request_json()
    api = _config(api_body).actions
    for name in ("scale_frames", "grow_frames", "max_step_factor"):
        assert getattr(cli, name) == getattr(bare, name) == getattr(api, name) == getattr(core, name), name
    assert core.grow_frames and not core.scale_frames
    strict = augment_request(_cli_args("--docks", "1", "--no-grow-frames")).to_config().actions
    assert not strict.grow_frames
