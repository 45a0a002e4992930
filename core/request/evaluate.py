"""The evaluation request: a checkpoint's closed loop in ManiSkill at given docks, shared by
``submit-evaluate`` and ``POST /v1/jobs/evaluate``."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .fields import NO_TEXT, Dock, Seed, SimTask

# A closed-loop episode takes about 5-20 s on a CPU worker (simulation plus DP3 inference): 200 of them
# fit the default hour of DOCKANYWHERE_JOB_SOFT_TIME_LIMIT_S.
MAX_EVAL_DOCKS = 20
MAX_EVAL_EPISODES = 50
MAX_EVAL_RUNS = 200


class EvaluateRequest(BaseModel):
    """``episodes`` seeded scenes per dock from ``seed`` at ``docks`` (world ``[x m, y m, yaw rad]`` base
    poses) in ``task``."""

    model_config = ConfigDict(extra="forbid")
    task: SimTask = Field("PickCube-v1", description="the ManiSkill task")
    docks: Annotated[list[Dock], Field(min_length=1, max_length=MAX_EVAL_DOCKS)]
    episodes: Annotated[int, Field(ge=1, le=MAX_EVAL_EPISODES), NO_TEXT] = Field(
        10, description="seeded scenes per dock"
    )
    seed: Seed = Field(0, description="the first scene's seed")

    @model_validator(mode="after")
    def _cpu_sized(self) -> EvaluateRequest:
        total = len(self.docks) * self.episodes
        if total > MAX_EVAL_RUNS:
            raise ValueError(
                f"episodes: {len(self.docks)} docks x {self.episodes} episodes is {total} closed-loop "
                f"runs; at most {MAX_EVAL_RUNS} fit one job's time limit on a CPU worker"
            )
        return self
