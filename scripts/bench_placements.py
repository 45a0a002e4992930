#!/usr/bin/env python
"""What a placement costs: the same docks with and without moving the objects, interleaved in one run.

    .venv/bin/python scripts/bench_placements.py SOURCE.zarr [--placement cube=0.03,-0.02,0.3] [--rounds 3]

SOURCE must name its objects (a ``sim record`` dataset does). Each round runs ``dockanywhere bench``'s
measurement (``core.bench.run_bench``) once dock-only and once with the placement, so both see the same
machine load; prints the medians of the per-output wall time and their ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
from dockanywhere.core.augment import AugmentConfig
from dockanywhere.core.bench import run_bench
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.docks.placements import PlacementSpec, parse_placement
from dockanywhere.core.synthesis.actions import ActionConfig

DOCKS = ((-0.58, 0.06, 0.12), (-0.64, -0.05, -0.1), (-0.6, 0.1, 0.2), (-0.56, -0.08, -0.15))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("--placement", default="cube=0.03,-0.02,0.3")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    src = open_dataset(a.source)
    base = AugmentConfig(docks=DOCKS, actions=ActionConfig(scale_frames=True))
    placed = dataclasses.replace(base, placements=PlacementSpec(explicit=(parse_placement(a.placement),)))
    runs: dict[str, list] = {"dock_only": [], "with_placement": []}
    for _ in range(a.rounds):
        for name, cfg in (("dock_only", base), ("with_placement", placed)):
            runs[name].append(run_bench(src, cfg, repeat=1))
    med = {k: float(np.median([r["per_episode_ms"]["median"] for r in v])) for k, v in runs.items()}
    print(
        json.dumps(
            {
                "source": a.source,
                "rounds": a.rounds,
                "placement": a.placement,
                "per_output_ms": med,
                "ratio": round(med["with_placement"] / med["dock_only"], 3),
                "accepted": {k: [r["accepted_episodes"] for r in v] for k, v in runs.items()},
                "copy_ms": {k: [r["copy_per_episode_ms"]["median"] for r in v] for k, v in runs.items()},
                "stages_ms_with_placement": runs["with_placement"][-1]["stages_ms"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
