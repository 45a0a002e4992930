"""``dockanywhere sim record|replay|eval``: wire with :func:`register` and :func:`run`.

In ``core/cli.py``: ``from .sim.cli import register as register_sim, run as run_sim``, call
``register_sim(sub)`` in ``build_parser`` and add ``"sim": run_sim`` to ``COMMANDS``. Building
the parser imports nothing heavy; the simulator loads when a command runs.
"""

from __future__ import annotations

import argparse
import json

from ..request.flags import ints
from ..tasks import TASKS
from ..vocabulary import SegmentKind


def _dock(text: str) -> tuple[float, float, float]:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,yaw (m, m, rad), got {text!r}") from None
    return x, y, yaw


TASK_HELP = f"the ManiSkill task: {', '.join(TASKS)}"


def register(subparsers) -> dict:
    """Add the ``sim`` command (with ``record``, ``replay``, ``eval``); returns its handler."""
    p = subparsers.add_parser("sim", help="ManiSkill: record expert demos, replay datasets, evaluate policies")
    sub = p.add_subparsers(dest="sim_command", required=True)
    r = sub.add_parser("record", help="record scripted-expert demonstrations at one dock")
    r.add_argument("--task", required=True, choices=TASKS, metavar="TASK", help=TASK_HELP)
    r.add_argument("--episodes", type=int, default=10)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", required=True, help="output zarr directory")
    r.add_argument("--num-points", type=int, default=1024)
    r.add_argument("--dock", type=_dock, metavar="X,Y,YAW", help="base pose (default ManiSkill's -0.615,0,0)")
    r.add_argument("--rotation", default="rot6d", help="rotation code of state/action rows")
    r.add_argument("--rgb", action="store_true", help="store xyz + rgb (N, 6)")
    r.add_argument(
        "--expert",
        choices=["stepwise", "continuous", "teleop"],
        default="stepwise",
        help="approach style: stepwise (turn, level transport, descend), continuous (descend and turn "
        "in one move), teleop (stepwise with jitter and pauses)",
    )
    r.add_argument("--overwrite", action="store_true")
    r = sub.add_parser("replay", help="replay a dataset open loop: success, Chamfer and accuracy per episode")
    r.add_argument("dataset")
    r.add_argument("--task", required=True, choices=TASKS, metavar="TASK", help=TASK_HELP)
    r.add_argument("--report", help="write the JSON report here")
    r.add_argument("--episodes", type=ints, metavar="I,J,...")
    r.add_argument(
        "--reference-scale",
        type=int,
        default=4,
        metavar="K",
        help="measure accuracy against the camera rendered with K x K times its pixels (0: the "
        "dataset camera itself, whose pixels lie ~1 cm apart at 128 px)",
    )
    r.add_argument("--no-progress", action="store_true", help="no per-episode progress on stderr")
    r = sub.add_parser("eval", help="success table of a policy at docking points")
    r.add_argument("--task", required=True, choices=TASKS, metavar="TASK", help=TASK_HELP)
    r.add_argument("checkpoint", nargs="?", help="a DP3 run directory (or unpacked checkpoint.zip): --policy dp3")
    r.add_argument(
        "--policy",
        choices=["scripted", "replay", "dp3"],
        default=None,
        help="default: dp3 when a checkpoint is given, else scripted",
    )
    r.add_argument("--device", default="cpu", help="dp3: torch device")
    r.add_argument("--dataset", help="replay policy: the dataset to replay (its docks and seeds by default)")
    r.add_argument(
        "--dock",
        type=_dock,
        action="append",
        metavar="X,Y,YAW",
        help="repeatable; write --dock=-0.6,0,0 for negative x",
    )
    r.add_argument("--episodes", type=int, default=5)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--report", help="write the JSON table here")
    r = sub.add_parser("picture", help="one frame: source vs synthesized vs rendered cloud (PNG)")
    r.add_argument("source")
    r.add_argument("augmented")
    r.add_argument("report", help="the augment report")
    r.add_argument("--task", required=True, choices=TASKS, metavar="TASK", help=TASK_HELP)
    r.add_argument("--episode", type=int, default=0, help="output episode")
    r.add_argument("--frame", type=int, help="output frame (default: the middle of its first skill)")
    r.add_argument("--out", required=True)
    p.set_defaults(command="sim")
    return {"sim": run}


def _record(args) -> dict:
    from .envs import NOMINAL_DOCK
    from .record import record

    return record(
        args.task,
        args.episodes,
        args.seed,
        args.out,
        num_points=args.num_points,
        dock=args.dock or NOMINAL_DOCK,
        rotation=args.rotation,
        rgb=args.rgb,
        overwrite=args.overwrite,
        expert=args.expert,
    )


def _replay(args) -> dict:
    from .replay import replay

    if args.reference_scale < 0:
        raise ValueError(f"--reference-scale must be 0 or more, got {args.reference_scale}")
    rep = replay(
        args.dataset,
        args.task,
        args.report,
        episodes=args.episodes,
        reference=args.reference_scale or None,
        progress=not args.no_progress,
    )
    keys = ("camera", "workspace", "workspace_from", "overall")
    return {k: rep[k] for k in keys} | {"per_episode_success": [e["success"] for e in rep["episodes"]]}


def _eval(args) -> dict:
    from .envs import NOMINAL_DOCK
    from .evaluate import EvalPlan, ObsSpec, ReplayPolicy, ScriptedPolicy, evaluate

    def at_docks() -> EvalPlan:
        return EvalPlan.at_docks(args.task, args.dock or [NOMINAL_DOCK], args.episodes, args.seed)

    policy = args.policy or ("dp3" if args.checkpoint else "scripted")
    if policy == "dp3":
        if not args.checkpoint:
            raise ValueError("--policy dp3 needs a CHECKPOINT (a training run directory)")
        from .dp3_policy import dp3_factory

        factory, attrs, n = dp3_factory(args.checkpoint, args.device)
        table = evaluate(factory, at_docks(), ObsSpec(attrs, num_points=n), report=args.report)
    elif policy == "scripted":
        table = evaluate(ScriptedPolicy, at_docks(), report=args.report)
    elif not args.dataset:
        raise ValueError("--policy replay needs --dataset")
    else:
        from dockanywhere.core.dataset import open_dataset

        src = open_dataset(args.dataset)
        plan = EvalPlan.from_dataset(args.task, src)
        table = evaluate(ReplayPolicy.factory(src), plan, ObsSpec.of_dataset(src), report=args.report)
    return table.model_dump(mode="json")


def _picture(args) -> dict:
    from ..report import parse_report  # pydantic: the parser itself imports nothing beyond the standard library
    from .picture import plot_three

    report = parse_report(args.report)
    if not 0 <= args.episode < len(report.episodes):
        raise ValueError(f"--episode: the report has {len(report.episodes)} episodes")
    ep = report.episodes[args.episode]
    skill = next(s for s in ep.segments if s.kind == SegmentKind.SKILL)
    frame = args.frame if args.frame is not None else sum(skill.output) // 2
    picture = plot_three(args.source, args.augmented, args.episode, ep, frame, args.task, args.out)
    return {"picture": str(picture), "frame": frame}


def run(args) -> int:
    """Handler for ``dockanywhere sim ...``: prints a JSON summary, returns the exit code."""
    out = {"record": _record, "replay": _replay, "eval": _eval, "picture": _picture}[args.sim_command](args)
    print(json.dumps(out, indent=1))
    return 0
