"""``dockanywhere experiment docking`` (the paper's comparison, end to end) and ``experiment merge``."""

from __future__ import annotations

from ..tasks import observed_tasks

_COUNTS = (
    "--source-episodes",
    "--train-docks",
    "--near-docks",
    "--far-docks",
    "--placements",
    "--demo-scenes",
    "--new-scenes",
    "--optimizer-steps",
    "--eval-max-steps",
)


def register(subparsers) -> dict:
    p = subparsers.add_parser("experiment", help="run the paper's docking experiment (record, augment, train, eval)")
    sub = p.add_subparsers(dest="experiment", required=True)
    d = sub.add_parser(
        "docking", help="DP3 with and without DockAnywhere data, at unseen docks, on demo and new scenes"
    )
    tasks = observed_tasks()
    d.add_argument(
        "--task",
        default=tasks[0],
        choices=tasks,
        metavar="TASK",
        help=f"{', '.join(tasks)}: the tasks whose success a point-cloud policy can be judged by",
    )
    d.add_argument(
        "--scale",
        choices=["smoke", "cpu", "paper"],
        default="smoke",
        help="smoke: the whole protocol in minutes, 1 episode per cell; cpu: 50 episodes per unseen-dock cell, "
        "a narrowed DP3; paper: the paper's DP3 and budget (GPU)",
    )
    d.add_argument(
        "--arms",
        help="comma-separated subset of dp3, dp3+translation, dp3+dockanywhere, dp3+placements, "
        "dp3+dockanywhere+placements (default: all)",
    )
    d.add_argument("--train-seeds", help="comma-separated train seeds (default: the scale's)")
    d.add_argument("--scenes", help="comma-separated: demo,new and optionally near (default: the scale's)")
    d.add_argument(
        "--seed-range",
        choices=["dev", "final"],
        default="dev",
        help="which held-out range of new-scene seeds and unseen docks to evaluate on (default dev)",
    )
    for flag in _COUNTS:
        d.add_argument(flag, type=int)
    d.add_argument("--seed", type=int, default=0, help="recording, dock and placement seed")
    d.add_argument("--device", default="auto")
    d.add_argument("--out", required=True, help="output folder (datasets, runs, evaluations, results)")
    d.add_argument("--no-progress", action="store_true")
    m = sub.add_parser(
        "merge", help="one table from docking runs that split the arms or train seeds between them (same protocol)"
    )
    m.add_argument("results", nargs="+", help="results.json of each run")
    m.add_argument("--out", required=True, help="folder for the merged results.json, results.md and plot")
    return {"experiment": run}


def _split(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def run(args) -> int:
    from pathlib import Path

    if args.experiment == "merge":
        return _merge(args)
    from .docking import run_experiment
    from .protocol import DockingExperiment

    seeds = _split(args.train_seeds)
    try:
        train_seeds = None if seeds is None else tuple(int(s) for s in seeds)
    except ValueError:
        raise ValueError(f"--train-seeds: comma-separated integers, got {args.train_seeds!r}") from None
    arms, scenes = _split(args.arms), _split(args.scenes)
    exp = DockingExperiment.at_scale(
        args.scale,
        task=args.task,
        **{
            f.removeprefix("--").replace("-", "_"): getattr(args, f.removeprefix("--").replace("-", "_"))
            for f in _COUNTS
        },
        seed_range=args.seed_range,
        seed=args.seed,
        device=args.device,
        arms=None if arms is None else tuple(arms),
        scenes=None if scenes is None else tuple(scenes),
        train_seeds=train_seeds,
    )
    run_experiment(exp, args.out, progress=not args.no_progress)
    print(Path(args.out, "results.md").read_text())
    return 0


def _merge(args) -> int:
    import json
    from pathlib import Path

    from .report import merge_results, write_results

    parts = []
    for f in args.results:
        try:
            parts.append(json.loads(Path(f).read_text()))
        except (OSError, ValueError) as e:
            raise ValueError(f"{f}: not a readable results.json ({e})") from None
        if not isinstance(parts[-1], dict) or "episodes" not in parts[-1] or "protocol" not in parts[-1]:
            raise ValueError(f"{f}: not a docking experiment's results.json (no protocol and episodes)")
    merged = merge_results(parts)
    write_results(merged, args.out)
    print(Path(args.out, "results.md").read_text())
    return 0
