#!/usr/bin/env python
"""Evaluate a finished docking experiment's checkpoints again at its unseen docks on scenes it never used.

    .venv/bin/python scripts/heldout_eval.py RESULTS.json RUNS_DIR [RUNS_DIR ...] --out heldout.json
        [--arms dp3+dockanywhere+placements,dp3] [--first-seed 2000] [--episodes 20]

RUNS_DIR: an experiment's ``runs/`` folder (one per process when the arms were split). Why: when a
scale is chosen after seeing a table, its evaluation seeds are no longer held out; fresh seeds at the
same unseen docks say whether the result was fitted to them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.sim.dp3_policy import dp3_factory
from dockanywhere.core.sim.evaluate import EvalPlan, ObsSpec, evaluate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--arms", default="dp3+dockanywhere+placements,dp3")
    ap.add_argument("--first-seed", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=20)
    a = ap.parse_args()
    res = json.loads(Path(a.results).read_text())
    p = res["protocol"]
    used = set(p["seeds"]["eval"]) | set(p["seeds"]["recorded"])
    seeds = list(range(a.first_seed, a.first_seed + a.episodes))
    if used & set(seeds):
        raise SystemExit(f"seeds {sorted(used & set(seeds))} were used by the experiment: pick another --first-seed")
    unseen = [tuple(d) for d in p["unseen_docks"]]
    cases = {d: seeds[i :: len(unseen)] for i, d in enumerate(unseen) if seeds[i :: len(unseen)]}
    plan = EvalPlan.from_cases(p["task"], cases, success=p["success"])
    out = {"task": p["task"], "success": p["success"], "seeds": seeds, "unseen_docks": p["unseen_docks"], "arms": {}}
    for arm in a.arms.split(","):
        folders = [Path(r) / arm.replace("+", "_") for r in a.runs]
        run = next((f for f in folders if f.is_dir()), None)
        if run is None:
            raise SystemExit(f"no run of arm {arm!r} under {', '.join(a.runs)}")
        factory, attrs, n = dp3_factory(run, device="cpu")
        t = evaluate(factory, plan, ObsSpec(attrs, num_points=n)).model_dump(mode="json")
        out["arms"][arm] = {
            "overall": t["overall"],
            "per_dock": [{k: r[k] for k in ("dock", "success", "episodes")} for r in t["docks"]],
        }
        print(arm, t["overall"], flush=True)
    write_json_atomic(a.out, out, indent=1)


if __name__ == "__main__":
    main()
