"""The ManiSkill tasks the project supports, one registry entry each, and the agent they use.

Everything here is plain data, so the formats, the request models (the API's schema) and the
experiment read a task's facts without importing the simulator; :mod:`dockanywhere.core.sim`
builds the envs, the experts and the success checks from the same entries.
"""

from __future__ import annotations

from dataclasses import dataclass

#: ManiSkill's Panda agent: its uid, and its ``qpos`` layout (the arm's joints, then two fingers)
ROBOT_UID = "panda"
ARM_DOF = 7

#: success modes (:mod:`dockanywhere.core.sim.success`): the task's own ``info["success"]``, or the
#: paper's pick-up (the first object grasped and lifted)
TASK, LIFT = "task", "lift"
SUCCESS_MODES = (TASK, LIFT)


@dataclass(frozen=True)
class TaskSpec:
    """One supported task.

    name: ManiSkill env id; base: ``module:Class`` of the task; objects: ``(name, env
    attribute)`` per task object, labelled 2, 3, ... in this order; expert: the scripted expert's
    function in :mod:`dockanywhere.core.sim.expert`; max_steps: step cap for experts and evaluation
    (20 Hz control); reconfigure: the scene's geometry is drawn from the seed when it is built
    (PegInsertionSide's peg and hole sizes), so every seeded reset must rebuild it. goals: ``(env
    attribute, object name)`` per task goal that belongs to an object: when a placement moves the
    object, the goal moves with it (PickCube's goal site is where the demonstration carries the cube,
    PushCube's target where it pushes it). observed_success: the success mode a point-cloud policy can
    be judged by, since everything it depends on is in the observations (StackCube's own success:
    both cubes are seen; PickCube's needs a goal ManiSkill hides from every camera, so the pick-up),
    or None where nobody has checked; the docking experiment runs the tasks that have one.
    """

    name: str
    base: str
    objects: tuple[tuple[str, str], ...]
    expert: str
    max_steps: int = 200
    reconfigure: bool = False
    goals: tuple[tuple[str, str], ...] = ()
    observed_success: str | None = None

    def __post_init__(self) -> None:
        if self.observed_success is not None and self.observed_success not in SUCCESS_MODES:
            raise ValueError(f"{self.name}: observed_success: one of {', '.join(SUCCESS_MODES)}")

    @property
    def dock_env_id(self) -> str:
        stem, version = self.name.rsplit("-", 1)
        return f"{stem}Dock-{version}"

    def object_labels(self) -> dict[str, int]:
        """Object name -> point label (2, 3, ...)."""
        return {name: 2 + i for i, (name, _) in enumerate(self.objects)}


_TT = "mani_skill.envs.tasks.tabletop"
TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec(
            "PickCube-v1",
            f"{_TT}.pick_cube:PickCubeEnv",
            (("cube", "cube"),),
            "pick_cube",
            160,
            goals=(("goal_site", "cube"),),
            observed_success=LIFT,
        ),
        TaskSpec(
            "StackCube-v1",
            f"{_TT}.stack_cube:StackCubeEnv",
            (("cubeA", "cubeA"), ("cubeB", "cubeB")),
            "stack_cube",
            220,
            observed_success=TASK,
        ),
        TaskSpec(
            "PushCube-v1",
            f"{_TT}.push_cube:PushCubeEnv",
            (("cube", "obj"),),
            "push_cube",
            160,
            goals=(("goal_region", "cube"),),
        ),
        TaskSpec(
            "PullCube-v1",
            f"{_TT}.pull_cube:PullCubeEnv",
            (("cube", "obj"),),
            "pull_cube",
            160,
            goals=(("goal_region", "cube"),),
        ),
        TaskSpec(
            "LiftPegUpright-v1",
            f"{_TT}.lift_peg_upright:LiftPegUprightEnv",
            (("peg", "peg"),),
            "lift_peg_upright",
            220,
            observed_success=TASK,
        ),
        TaskSpec(
            "PegInsertionSide-v1",
            f"{_TT}.peg_insertion_side:PegInsertionSideEnv",
            (("peg", "peg"), ("box", "box")),
            "peg_insertion_side",
            260,
            reconfigure=True,
        ),
    )
}


def task_spec(task: str) -> TaskSpec:
    """The TaskSpec of ``task`` (a ManiSkill id such as ``PickCube-v1``); ValueError if unknown."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (known: {', '.join(TASKS)})")
    return TASKS[task]


def task_of_env(env_id: str) -> str:
    """The task a dock env id stands for (``PickCubeDock-v1`` -> ``PickCube-v1``), else the id itself."""
    return next((t for t, s in TASKS.items() if s.dock_env_id == env_id), env_id)


def observed_tasks() -> list[str]:
    """The tasks whose success a point-cloud policy can be judged by (``observed_success`` set)."""
    return [t for t, s in TASKS.items() if s.observed_success is not None]
