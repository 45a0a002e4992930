"""DP3 in the simulator's closed loop, end to end on CPU: a tiny model that has memorised one
recorded PickCube episode must pick the cube when it plays that episode's scene itself.

This checks the wiring the docking experiment relies on (observation history, point subsampling,
action chunks, world targets to the robot's base frame) independently of how well a policy
generalises: if any of it were wrong, the memorised actions would not reach the cube.
"""

from __future__ import annotations

import pytest

pytest.importorskip("mani_skill")

from dockanywhere.core.dataset import open_dataset  # noqa: E402
from dockanywhere.core.policies.dp3.configuration import CPU_OVERRIDES  # noqa: E402
from dockanywhere.core.sim.dp3_policy import dp3_factory  # noqa: E402
from dockanywhere.core.sim.envs import NOMINAL_DOCK, make_env  # noqa: E402
from dockanywhere.core.sim.evaluate import EvalPlan, ObsSpec, evaluate  # noqa: E402
from dockanywhere.core.sim.record import record  # noqa: E402
from dockanywhere.core.training import train  # noqa: E402

pytestmark = pytest.mark.slow
TASK = "PickCube-v1"


def test_memorised_episode_succeeds_closed_loop(tmp_path):
    env = make_env(TASK)
    try:
        record(TASK, 1, 0, tmp_path / "one.zarr", env=env)
        src = open_dataset(tmp_path / "one.zarr")
        seed = int(src.episode(0).env_seed)
        overrides = CPU_OVERRIDES
        train(
            tmp_path / "one.zarr",
            tmp_path / "run",
            epochs=150,
            batch_size=32,
            device="cpu",
            seed=0,
            progress=False,
            num_points=256,
            checkpoint_every=150,
            config_overrides=overrides,
        )
        factory, attrs, n = dp3_factory(tmp_path / "run")
        plan = EvalPlan.at_docks(TASK, [NOMINAL_DOCK], 1, seed)
        table = evaluate(factory, plan, ObsSpec(attrs, num_points=n), env=env)
    finally:
        env.close()
    assert n == src.num_points == 1024  # observed as recorded; the policy draws its 256 itself
    assert table.overall.success == 1, table
