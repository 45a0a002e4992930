"""Placements in the augment request: the API's schema and the core's request parser agree."""

from __future__ import annotations

import pytest
from dockanywhere.core.request import AugmentRequest
from dockanywhere.service.schemas.jobs import AugmentJobCreate
from pydantic import ValidationError


@pytest.mark.parametrize(
    "placements",
    [
        {"count": 2, "xy_m": 0.1, "yaw_deg": 20},
        [{"cube": [0.05, -0.02, 0.3]}, {"cube": [0, 0.03, 0], "cubeB": [0, 0, 1]}],
    ],
)
def test_the_core_reads_what_the_api_accepts(placements):
    body = AugmentJobCreate(dataset_id="d", sample={"count": 2}, placements=placements)
    cfg = _config(body.request_json())
    assert cfg.placements.active
    if isinstance(placements, dict):
        assert (cfg.placements.count, cfg.placements.xy_m, cfg.placements.yaw_deg) == (2, 0.1, 20.0)
    else:
        assert cfg.placements.explicit[1] == {"cube": (0.0, 0.03, 0.0), "cubeB": (0.0, 0.0, 1.0)}


def _config(body: dict):
    return AugmentRequest.model_validate(body).to_config()


def test_no_placements_means_objects_stay():
    cfg = _config(AugmentJobCreate(dataset_id="d", docks=[[0, 0, 0.1]]).request_json())
    assert not cfg.placements.active and cfg.placements.per_dock == 1


@pytest.mark.parametrize(
    "placements, field",
    [
        ({"count": 0}, "count"),
        ({"count": 1, "xy_m": -1}, "xy_m"),
        ({"count": 1, "spin": 3}, "spin"),
        ([], "placements"),
        ([{"cube": [1, 2]}], "cube"),
        ([{}], "placements"),
    ],
)
def test_bad_placements_are_refused_naming_the_field(placements, field):
    with pytest.raises(ValidationError, match=field):
        AugmentJobCreate(dataset_id="d", sample={"count": 1}, placements=placements)
