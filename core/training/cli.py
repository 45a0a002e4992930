"""``dockanywhere train`` and ``dockanywhere train-bench``: wire with :func:`register`.

:func:`register` follows ``core.cli.build_parser``'s extension protocol: it adds the subcommands to
a subparsers object and returns ``{command: handler}``; a handler takes the parsed args and returns
the exit code. Building the parser imports nothing heavy; torch loads when a command runs. User
errors are ``ValueError`` (the core CLI prints them as one line and exits 2).
"""

from __future__ import annotations

import json

from ..request.flags import add_model_flags, ints, validated, values_from_args
from ..request.train import TrainRequest


def register(subparsers) -> dict:
    """Add ``train`` and ``train-bench``; returns their handlers."""
    p = subparsers.add_parser("train", help="train DP3 on a contract dataset (checkpoints, loss curve, run.json)")
    p.add_argument("dataset", help="contract dataset (zarr directory)")
    p.add_argument("--out", required=True, help="run directory")
    p.set_defaults(request_flags=add_model_flags(p, TrainRequest))
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--describe", metavar="SPEC.yaml", help="description of a source without the attribute")
    p.add_argument("--val-ratio", type=float, default=0.0, help="fraction of episodes held out for validation")
    p.add_argument("--episodes", type=ints, metavar="I,J,...", help="train on these episodes only")
    p.add_argument("--checkpoint-every", type=int, metavar="EPOCHS", help="default: about 10 per run")
    p.add_argument("--keep-checkpoints", type=int, default=2)
    p.add_argument("--resume", action="store_true", help="continue from the run directory's latest checkpoint")
    p.add_argument("--no-progress", action="store_true")
    b = subparsers.add_parser("train-bench", help="DP3 training throughput and inference latency")
    b.add_argument("--preset", choices=["simple_dp3", "dp3"], action="append", help="repeatable (default: both)")
    b.add_argument("--device", default="auto")
    b.add_argument("--steps", type=int, default=5)
    b.add_argument("--batch-size", type=int, default=8)
    b.add_argument("--num-points", type=int, default=1024)
    b.add_argument("--dataset", help="time on this dataset's windows instead of synthetic tensors")
    b.add_argument("--describe", metavar="SPEC.yaml")
    return {"train": cmd_train, "train-bench": cmd_train_bench}


def cmd_train(args) -> int:
    from .trainer import train

    req = validated(TrainRequest, values_from_args(args, args.request_flags), args.request_flags)
    r = train(
        args.dataset,
        args.out,
        preset=req.preset,
        epochs=req.epochs,
        batch_size=req.batch_size,
        device=args.device,
        seed=req.seed,
        describe=args.describe,
        progress=not args.no_progress,
        resume=args.resume,
        val_ratio=args.val_ratio,
        num_points=req.num_points,
        episodes=args.episodes,
        checkpoint_every=args.checkpoint_every,
        keep_checkpoints=args.keep_checkpoints,
    )
    print(
        json.dumps(
            {
                "run_dir": str(r.run_dir),
                "checkpoint": str(r.checkpoint),
                "tensorboard": str(r.tensorboard_dir),
                "epochs": r.epochs,
                "steps": r.global_step,
                "samples_per_s": round(r.samples_per_s, 2),
                "final_train_loss": r.final_train_loss,
                "final_val_loss": r.final_val_loss,
            },
            indent=1,
        )
    )
    return 0


def cmd_train_bench(args) -> int:
    from .bench import bench_training

    rows = [
        bench_training(
            preset,
            args.device,
            steps=args.steps,
            batch_size=args.batch_size,
            num_points=args.num_points,
            dataset_path=args.dataset,
            describe=args.describe,
        )
        for preset in (args.preset or ["simple_dp3", "dp3"])
    ]
    print(json.dumps(rows, indent=1))
    return 0
