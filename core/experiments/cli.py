"""``dockanywhere experiment docking``: the paper's comparison, end to end."""

from __future__ import annotations


def register(subparsers) -> dict:
    p = subparsers.add_parser("experiment", help="run the paper's docking experiment (record, augment, train, eval)")
    sub = p.add_subparsers(dest="experiment", required=True)
    d = sub.add_parser("docking", help="DP3 vs DP3 + DockAnywhere data at seen and unseen docks")
    d.add_argument("--task", default="PickCube-v1")
    d.add_argument("--scale", choices=["smoke", "cpu", "paper"], default="smoke",
                   help="smoke: minutes on 2 CPU cores; cpu: about an hour here; paper: the paper's settings (GPU)")
    d.add_argument("--source-episodes", type=int)
    d.add_argument("--train-docks", type=int)
    d.add_argument("--test-docks", type=int)
    d.add_argument("--eval-episodes", type=int)
    d.add_argument("--epochs", type=int)
    d.add_argument("--eval-scenes", choices=["new", "train"], default="new",
                   help="new: unseen object placements (the paper); train: the source demos' own scenes, so only "
                        "the dock changes")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--device", default="auto")
    d.add_argument("--out", required=True, help="output folder (datasets, runs, results.md/json, plot)")
    d.add_argument("--no-progress", action="store_true")
    return {"experiment": run}


def run(args) -> int:
    from .docking import DockingExperiment, run_experiment

    exp = DockingExperiment.at_scale(args.scale, task=args.task, source_episodes=args.source_episodes,
                                     train_docks=args.train_docks, test_docks=args.test_docks,
                                     eval_episodes=args.eval_episodes, epochs=args.epochs, seed=args.seed,
                                     device=args.device, eval_scenes=args.eval_scenes)
    from pathlib import Path

    run_experiment(exp, args.out, progress=not args.no_progress)
    print(Path(args.out, "results.md").read_text())
    return 0
