"""The evaluation's typed API: an EvalPlan says what is played, an EvalReport is the success table.

The table's JSON (``EvalReport.model_dump(mode="json")``, and the file ``evaluate(report=...)``
writes) is the format the experiments, the worker's ``results.json`` and the scripts read: the
same keys in the same order, ``rollout`` only when one was recorded.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.sim.envs import NOMINAL_DOCK
from dockanywhere.core.sim.evaluate import DockCases, EvalPlan, EvalReport, ObsSpec, ScriptedPolicy, evaluate

TASK = "PickCube-v1"
ASIDE = (-0.58, -0.08, -0.3)
#: the table of the scripted expert on ``PLAN`` (lift success, 53 steps at most), as the dict-returning
#: evaluation wrote it before the typed API; ``seconds`` and the rollout's ``path`` vary by run
TABLE = {
    "task": TASK,
    "success_mode": "lift",
    "seeds": [5, 6],
    "docks": [
        {"dock": [-0.58, -0.08, -0.3], "success": 1, "episodes": 1, "rate": 1.0, "per_episode": [True], "steps": [51]},
        {
            "dock": [-0.615, 0.0, 0.0],
            "success": 1,
            "episodes": 2,
            "rate": 0.5,
            "per_episode": [True, False],
            "steps": [39, 53],
        },
    ],
    "overall": {"success": 2, "episodes": 3, "rate": 2 / 3},
    "seconds": 26.74,
    "rollout": {"dock": [-0.58, -0.08, -0.3], "seed": 5, "success": True, "steps": 51, "path": "rollout.zarr"},
}


def plan() -> EvalPlan:
    return EvalPlan.from_cases(TASK, {ASIDE: [5], NOMINAL_DOCK: [6, 5]}, max_steps=53, success="lift")


def test_at_docks_plays_every_dock_once_on_the_same_seeds():
    p = EvalPlan.at_docks(TASK, [ASIDE, NOMINAL_DOCK, list(ASIDE)], 2, 7, max_steps=9, success="lift")
    assert p.cases == (DockCases(ASIDE, (7, 8), (None, None)), DockCases(NOMINAL_DOCK, (7, 8), (None, None)))
    assert (p.seeds, p.episodes, p.max_steps, p.success) == ([7, 8], 4, 9, "lift")


def test_from_cases_keeps_each_docks_seeds_and_object_moves():
    moved = {"cubeA": np.eye(4)}
    p = EvalPlan.from_cases(TASK, {ASIDE: [5], NOMINAL_DOCK: [6, 5]}, {NOMINAL_DOCK: [moved, None]})
    assert [(c.dock, c.seeds) for c in p.cases] == [(ASIDE, (5,)), (NOMINAL_DOCK, (6, 5))]
    assert p.cases[0].objects == (None,) and p.cases[1].objects[0] is moved and p.cases[1].objects[1] is None
    assert (p.seeds, p.episodes, p.max_steps, p.success) == ([5, 6], 3, None, "task")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: EvalPlan.at_docks("Doom-v0", [NOMINAL_DOCK], 1), "unknown task"),
        (lambda: EvalPlan.at_docks(TASK, [NOMINAL_DOCK], 1, success="most"), "success: one of"),
        (lambda: EvalPlan.at_docks(TASK, [NOMINAL_DOCK], 0), "at least one dock and one episode"),
        (lambda: EvalPlan.from_cases(TASK, {}), "at least one dock and one episode"),
        (lambda: EvalPlan.from_cases(TASK, {NOMINAL_DOCK: [1, 2]}, {NOMINAL_DOCK: [None]}), "2 seeds but 1"),
        (lambda: ObsSpec(capture="sometimes"), "capture: one of"),
    ],
)
def test_a_plan_or_spec_that_cannot_run_is_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_the_report_round_trips_the_table_format():
    assert json.dumps(EvalReport.model_validate(TABLE).model_dump(mode="json")) == json.dumps(TABLE)
    without = {k: v for k, v in TABLE.items() if k != "rollout"}
    assert json.dumps(EvalReport.model_validate(without).model_dump(mode="json")) == json.dumps(without)
    # what the worker publishes: the rollout without its scratch path
    rollout = EvalReport.model_validate(TABLE).model_dump(mode="json", exclude={"rollout": {"path"}})["rollout"]
    assert rollout == {"dock": [-0.58, -0.08, -0.3], "seed": 5, "success": True, "steps": 51}


@pytest.mark.slow
def test_a_short_evaluation_writes_the_table_as_before(tmp_path):
    pytest.importorskip("mani_skill")
    progress: list[tuple[int, int]] = []
    table = evaluate(
        ScriptedPolicy,
        plan(),
        ObsSpec(),
        report=tmp_path / "table.json",
        on_episode=lambda done, total: progress.append((done, total)),
        record_rollout=tmp_path / "rollout.zarr",
    )
    assert progress == [(1, 3), (2, 3), (3, 3)]
    assert table.rollout is not None and table.rollout.path == str(tmp_path / "rollout.zarr")
    want = {**TABLE, "seconds": table.seconds, "rollout": {**TABLE["rollout"], "path": table.rollout.path}}
    assert json.dumps(table.model_dump(mode="json")) == json.dumps(want)
    write_json_atomic(tmp_path / "want.json", want, indent=1)
    assert (tmp_path / "table.json").read_bytes() == (tmp_path / "want.json").read_bytes()
