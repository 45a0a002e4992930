"""The ``validate`` / ``sim_task`` and ``robot_points`` augment options without the simulator:
the request model, the CLI flags, the service's request body, and the merge of validated parts' reports."""

from __future__ import annotations

from pathlib import Path

import pytest
from dockanywhere.core.cli import augment_request, build_parser, main
from dockanywhere.core.merge import merge_reports
from dockanywhere.core.request import AugmentRequest, SimValidation
from dockanywhere.core.tasks import TASKS
from dockanywhere.core.vocabulary import RobotPoints
from dockanywhere.service.schemas.jobs import AugmentJobCreate
from pydantic import ValidationError

ROOT = Path(__file__).resolve().parents[3]
MUG = ROOT / "data" / "demogen" / "mug.zarr"
MUG_YAML = ROOT / "tests" / "data" / "demogen" / "mug.yaml"


def _req(**options) -> AugmentRequest:
    return AugmentRequest.model_validate({"sample": {"count": 1}, "options": options})


def test_no_validation_by_default():
    assert AugmentRequest.model_validate({"sample": {"count": 1}}).validation(MUG) is None
    assert _req(validate=None, sim_task="PickCube-v1").validation(MUG) is None


def test_unknown_validate_value_names_the_option():
    with pytest.raises(ValidationError, match=r"options\.validate\n  Input should be 'sim'"):
        _req(validate="bogus")


def test_unknown_task_names_sim_task():
    with pytest.raises(ValidationError, match=r"options\.sim_task\n  Input should be 'PickCube-v1'"):
        _req(validate="sim", sim_task="Doom-v1")
    with pytest.raises(ValueError, match="sim_task"):
        SimValidation("PickCube")


def test_a_source_not_recorded_in_the_simulator_needs_sim_task():
    with pytest.raises(ValueError, match="give options.sim_task") as e:
        _req(validate="sim").validation(MUG)
    assert "\n" not in str(e.value)
    assert _req(validate="sim", sim_task="StackCube-v1").validation(MUG) == SimValidation("StackCube-v1")


def test_cli_refuses_before_augmenting(tmp_path, capsys):
    rc = main(
        [
            "augment",
            str(MUG),
            "--describe",
            str(MUG_YAML),
            "--docks",
            "1",
            "--validate",
            "sim",
            "--out",
            str(tmp_path / "out.zarr"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--sim-task" in err, err
    assert list(tmp_path.iterdir()) == []


def test_submit_sends_the_options():
    parser = build_parser()
    args = parser.parse_args(
        ["submit", "x.zip", "--server", "http://h", "--docks", "2", "--validate", "sim", "--sim-task", "PickCube-v1"]
    )
    req = augment_request(args).request_json()
    assert req["options"]["validate"] == "sim" and req["options"]["sim_task"] == "PickCube-v1"
    body = AugmentJobCreate.model_validate({"dataset_id": "d"} | req)
    assert body.request_json() == req  # what the server keeps is what the CLI sent
    assert AugmentRequest.model_validate(body.request_json()).validation(MUG) == SimValidation("PickCube-v1")
    plain = augment_request(parser.parse_args(["submit", "x.zip", "--server", "http://h", "--docks", "2"]))
    assert AugmentJobCreate.model_validate({"dataset_id": "d"} | plain.request_json()).validation(MUG) is None


def test_robot_points_go_from_the_flags_to_the_config_and_a_source_that_cannot_give_them_is_refused(tmp_path, capsys):
    parser = build_parser()
    args = parser.parse_args(["submit", "x.zip", "--server", "http://h", "--docks", "2", "--robot-points", "linkwise"])
    body = AugmentJobCreate.model_validate({"dataset_id": "d"} | augment_request(args).request_json())
    assert AugmentRequest.model_validate(body.request_json()).to_config().robot_points is RobotPoints.LINKWISE
    assert _req().to_config().robot_points is None
    with pytest.raises(ValidationError, match=r"options\.robot_points\n  Input should be 'rendered', 'linkwise' or"):
        _req(robot_points="mesh")
    with pytest.raises(SystemExit):  # the CLI offers the modes the core knows, no other
        parser.parse_args(["submit", "x.zip", "--server", "http://h", "--docks", "2", "--robot-points", "mesh"])
    capsys.readouterr()
    out = tmp_path / "out.zarr"
    argv = ["augment", str(MUG), "--describe", str(MUG_YAML), "--docks", "1", "--out", str(out), "--no-progress"]
    rc = main([*argv, "--robot-points", "linkwise"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "the source has no joint positions (it allows rigid)" in err, err
    assert list(tmp_path.iterdir()) == []


def test_the_schema_lists_the_registrys_tasks():
    from dockanywhere.core.request.evaluate import EvaluateRequest

    schema = EvaluateRequest.model_json_schema()["properties"]["task"]
    assert schema["enum"] == list(TASKS) and schema["default"] == "PickCube-v1"
    with pytest.raises(ValidationError, match="Input should be 'PickCube-v1'"):
        EvaluateRequest.model_validate({"task": "Doom-v1", "docks": [[0, 0, 0]]})


def _part(source_episode: int, frames: list[int], succeeded: int, replayed: int) -> dict:
    entry = {"segments": [], "checks": {"visibility": "checked"}, "robot_points": "rigid", "ee_path": []}
    timed = {"stages_ms": {}, "wall_ms": 1.0}
    eps = [{"source_episode": source_episode, "dock": [0.0, 0.0, 0.0], "frames": f} | entry | timed for f in frames]
    return {
        "source": "s",
        "episodes": eps,
        "rejected": [],
        "source_episodes": [],
        "output": f"part {source_episode}",
        "timing": {"simulation": 1.0},
        "feasibility": {
            "visibility": "checked",
            "simulation": f"replayed in PickCube-v1: {succeeded} of {replayed} succeeded",
        },
        "simulation": {"task": "PickCube-v1", "replayed": replayed, "succeeded": succeeded},
    }


def test_merged_parts_add_up_their_simulation_counts():
    merged = merge_reports([_part(0, [[0, 10]], 1, 2), _part(1, [[0, 5], [5, 12]], 2, 2)], "out")
    assert merged["simulation"] == {"task": "PickCube-v1", "replayed": 4, "succeeded": 3}
    assert merged["feasibility"] == {"visibility": "checked", "simulation": "replayed in PickCube-v1: 3 of 4 succeeded"}
    assert [e["frames"] for e in merged["episodes"]] == [[0, 10], [10, 15], [15, 22]]
    assert merged["timing"]["simulation"] == 2.0
