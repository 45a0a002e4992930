"""Time closed-loop evaluation episodes of a DP3 policy, rendering every step vs only the read ones.

    .venv/bin/python scripts/bench_eval.py [--run RUN_DIR] [--task PickCube-v1] [--episodes 3]

Each seed's episode is played once per capture mode (``every``: the sensors render on every step;
``read``: only on the steps whose observation DP3 stacks), interleaved, on one env after a
warm-up episode. Without ``--run`` the policy is an untrained DP3 of the experiment's ``--scale
cpu`` size (``simple_dp3`` with ``CPU_OVERRIDES``; ``--full-size`` drops them) with fixed weights:
its inference costs what a trained one's does, and it picks nothing, so every episode runs to the
step cap. Prints the median seconds per episode of each mode, the sensor captures
per episode and the speed-up; the two modes' success tables must match.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch
from dockanywhere.core.policies.dp3.configuration import CPU_OVERRIDES
from dockanywhere.core.sim.dp3_policy import DP3SimPolicy, dp3_factory, untrained_dp3
from dockanywhere.core.sim.envs import NOMINAL_DOCK, camera_params, make_env, task_spec
from dockanywhere.core.sim.evaluate import CAPTURE_EVERY, CAPTURE_READ, EvalPlan, ObsSpec, evaluate
from dockanywhere.core.sim.observe import contract_attrs

MODES = (CAPTURE_EVERY, CAPTURE_READ)


def untrained_factory(attrs, preset: str, model_points: int, overrides: dict):
    """A fixed-weight DP3 of the given size (what a trained one costs)."""
    model = untrained_dp3(attrs, preset, **overrides)
    return lambda ctx: DP3SimPolicy(model, model_points, seed=ctx.env_seed)


def count_captures(env) -> list[int]:
    """A one-element counter of the env's sensor captures (wraps ``capture_sensor_data``)."""
    u, n = env.unwrapped, [0]
    capture = u.capture_sensor_data

    def counting() -> None:
        n[0] += 1
        capture()

    u.capture_sensor_data = counting
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", help="a DP3 training run (default: an untrained simple_dp3)")
    ap.add_argument("--task", default="PickCube-v1")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=None, help="step cap (default: the task's)")
    ap.add_argument("--preset", default="simple_dp3")
    ap.add_argument("--full-size", action="store_true", help="the preset's own size, not CPU_OVERRIDES")
    ap.add_argument("--points", type=int, default=1024, help="points observed per frame (untrained policy)")
    ap.add_argument("--model-points", type=int, default=256, help="points the untrained policy draws")
    args = ap.parse_args()
    env = make_env(args.task)
    try:
        if args.run:
            factory, attrs, points = dp3_factory(args.run)
        else:
            attrs = contract_attrs(task_spec(args.task), camera_params(env))
            overrides = {} if args.full_size else CPU_OVERRIDES
            factory, points = untrained_factory(attrs, args.preset, args.model_points, overrides), args.points
        captures = count_captures(env)
        obs = ObsSpec(attrs, num_points=points)
        evaluate(factory, EvalPlan.at_docks(args.task, [NOMINAL_DOCK], 1, 999, max_steps=16), obs, env=env)  # warm-up
        secs: dict[str, list[float]] = {m: [] for m in MODES}
        caps: dict[str, list[int]] = {m: [] for m in MODES}
        tables: dict[str, list] = {m: [] for m in MODES}
        for seed in range(args.episodes):
            plan = EvalPlan.at_docks(args.task, [NOMINAL_DOCK], 1, seed, max_steps=args.max_steps)
            for mode in MODES:
                captures[0] = 0
                t0 = time.perf_counter()
                table = evaluate(factory, plan, dataclasses.replace(obs, capture=mode), env=env)
                secs[mode].append(time.perf_counter() - t0)
                caps[mode].append(captures[0])
                tables[mode].append(table.docks)
    finally:
        env.close()
    steps = [d[0].steps[0] for d in tables[CAPTURE_READ]]
    print(f"{args.task}, {args.episodes} episodes of {steps} steps, {torch.get_num_threads()} torch threads")
    for mode in MODES:
        med = statistics.median(secs[mode])
        per_step = statistics.median(s / n for s, n in zip(secs[mode], steps, strict=True))
        print(
            f"  capture={mode:5s}: median {med:.2f} s an episode ({1000 * per_step:.1f} ms a step),"
            f" {statistics.median(caps[mode]):.0f} sensor captures an episode"
        )
    speedup = statistics.median(secs[CAPTURE_EVERY]) / statistics.median(secs[CAPTURE_READ])
    print(f"  speed-up {speedup:.2f}x; success tables equal: {tables[CAPTURE_EVERY] == tables[CAPTURE_READ]}")


if __name__ == "__main__":
    main()
