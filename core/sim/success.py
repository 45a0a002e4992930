"""What counts as success in a closed-loop episode.

* ``task``: the ManiSkill task's own ``info["success"]``. Decidable from the observations only when
  everything it depends on is visible (StackCube: both cubes; LiftPegUpright: the peg).
* ``lift``: the paper's *pick-up*: the task's first object is grasped and at least ``LIFT_M`` above
  where the episode's reset put it. PickCube's own success needs the cube at a random goal that
  ManiSkill hides from every camera (``_hidden_objects``) and that no state column carries, so no
  point-cloud policy can decide it; the pick-up is what such a policy can be asked.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from dockanywhere.core.tasks import LIFT, SUCCESS_MODES, TASK

from .envs import object_pose

#: height gain of a lifted object, metres (the paper's pick-up tasks)
LIFT_M = 0.05


class SuccessCheck:
    """Call :meth:`start` right after the reset, then the check on every step's ``info``."""

    def __init__(self, mode: str = TASK) -> None:
        if mode not in SUCCESS_MODES:
            raise ValueError(f"success: one of {', '.join(SUCCESS_MODES)}, got {mode!r}")
        self.mode = mode
        self._z0 = 0.0
        self._env: Any = None

    def start(self, env) -> None:
        self._env = env
        if self.mode == LIFT:
            self._object = env.unwrapped.task_spec.objects[0][0]
            self._z0 = float(object_pose(env, self._object)[2, 3])

    def __call__(self, info: dict) -> bool:
        if self.mode == TASK:
            return bool(np.asarray(info["success"]).reshape(-1)[0])
        u = self._env.unwrapped
        actor = getattr(u, dict(u.task_spec.objects)[self._object])
        grasped = bool(np.asarray(u.agent.is_grasping(actor)).reshape(-1)[0])
        return grasped and float(object_pose(self._env, self._object)[2, 3]) - self._z0 >= LIFT_M
