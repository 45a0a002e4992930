"""``dockanywhere experiment docking``: the paper's comparison, end to end."""

from __future__ import annotations


def register(subparsers) -> dict:
    p = subparsers.add_parser("experiment", help="run the paper's docking experiment (record, augment, train, eval)")
    sub = p.add_subparsers(dest="experiment", required=True)
    d = sub.add_parser("docking", help="DP3 on source demos vs DockAnywhere-augmented data, at seen and unseen docks")
    d.add_argument("--task", default="PickCube-v1", help="PickCube-v1, StackCube-v1 or LiftPegUpright-v1")
    d.add_argument(
        "--scale",
        choices=["smoke", "cpu", "paper"],
        default="smoke",
        help="smoke: minutes on 2 CPU cores; cpu: one to two hours per task here; paper: the paper's settings (GPU)",
    )
    d.add_argument(
        "--arms",
        help="comma-separated subset of dp3, dp3+translation, dp3+dockanywhere, "
        "dp3+dockanywhere+placements (default: all)",
    )
    for flag in (
        "--source-episodes",
        "--train-docks",
        "--unseen-docks",
        "--placements",
        "--eval-episodes",
        "--optimizer-steps",
        "--eval-max-steps",
    ):
        d.add_argument(flag, type=int)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--device", default="auto")
    d.add_argument("--out", required=True, help="output folder (datasets, runs, results.md/json, plot)")
    d.add_argument("--no-progress", action="store_true")
    m = sub.add_parser(
        "merge", help="one table from docking runs that split the arms between them (same task, docks, seeds)"
    )
    m.add_argument("results", nargs="+", help="results.json of each run")
    m.add_argument("--out", required=True, help="folder for the merged results.json, results.md and plot")
    return {"experiment": run}


def run(args) -> int:
    from pathlib import Path

    if args.experiment == "merge":
        return _merge(args)
    from .docking import DockingExperiment, run_experiment

    exp = DockingExperiment.at_scale(
        args.scale,
        task=args.task,
        source_episodes=args.source_episodes,
        train_docks=args.train_docks,
        unseen_docks=args.unseen_docks,
        placements=args.placements,
        eval_episodes=args.eval_episodes,
        optimizer_steps=args.optimizer_steps,
        eval_max_steps=args.eval_max_steps,
        seed=args.seed,
        device=args.device,
        arms=tuple(a.strip() for a in args.arms.split(",")) if args.arms else None,
    )
    run_experiment(exp, args.out, progress=not args.no_progress)
    print(Path(args.out, "results.md").read_text())
    return 0


def _merge(args) -> int:
    import json
    from pathlib import Path

    from .docking import ARMS
    from .report import merge_results, write_results

    parts = []
    for f in args.results:
        try:
            parts.append(json.loads(Path(f).read_text()))
        except (OSError, ValueError) as e:
            raise ValueError(f"{f}: not a readable results.json ({e})") from None
    merged = merge_results(parts, ARMS)
    write_results(merged, args.out)
    print(Path(args.out, "results.md").read_text())
    return 0
