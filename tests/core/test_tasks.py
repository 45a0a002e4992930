"""The task registry: every entry names an expert that exists and a dock env that maps back to it."""

from __future__ import annotations

import pytest
from dockanywhere.core import tasks
from dockanywhere.core.tasks import TASKS, TaskSpec, observed_tasks, task_of_env, task_spec


def test_every_task_names_an_expert_of_the_simulator():
    from dockanywhere.core.sim import expert

    for spec in TASKS.values():
        assert callable(getattr(expert, spec.expert, None)), f"{spec.name}: no expert {spec.expert!r}"


def test_dock_envs_map_back_to_their_task():
    for name, spec in TASKS.items():
        assert task_of_env(spec.dock_env_id) == name
    assert task_of_env("Foreign-v1") == "Foreign-v1"


def test_the_experiment_runs_the_tasks_whose_success_is_observed():
    assert observed_tasks() == ["PickCube-v1", "StackCube-v1", "LiftPegUpright-v1"]
    assert TASKS["PickCube-v1"].observed_success == tasks.LIFT  # its goal is hidden from every camera


def test_bad_entries_and_names_are_refused():
    with pytest.raises(ValueError, match="observed_success"):
        TaskSpec("X-v1", "m:C", (("a", "a"),), "pick_cube", observed_success="sometimes")
    with pytest.raises(ValueError, match="unknown task 'Doom-v1'"):
        task_spec("Doom-v1")
