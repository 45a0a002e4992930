"""``dockanywhere``: inspect, augment, plot and benchmark from the command line.

A user error prints one line, ``dockanywhere: error: <what is wrong>``, and
exits 2; a traceback is a bug (``DOCKANYWHERE_DEBUG=1`` shows it anyway).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable

from .docks import defaults
from .parsing import defaults as parse_defaults
from .synthesis import defaults as frame_defaults
from .vocabulary import Anchor, Planner, RefusalReason, RobotPoints

USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    PermissionError,
)


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected lo,hi, got {text!r}") from None
    return lo, hi


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _add_source_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="source dataset (zarr directory)")
    g = p.add_argument_group("describing a source without the 'dockanywhere' attribute")
    g.add_argument("--describe", metavar="SPEC.yaml", help="description file (see tests/data/demogen/*.yaml)")
    g.add_argument("--rotation", help="rotation code: quat_wxyz, quat_xyzw, rotvec, euler_xyz, euler_XYZ, rot6d")
    g.add_argument("--state-cols", help="e.g. pos=0:3,rot=3:6,gripper=6:7")
    g.add_argument("--action-cols", help="e.g. pos=0:3,rot=3:6,gripper=6:7")
    g.add_argument("--action-mode", choices=["absolute", "delta"], default="absolute")
    g.add_argument("--delta-from", choices=["previous_state", "state", "previous_target"], default="previous_state")
    g.add_argument("--rot-delta", choices=["additive", "world", "local"], default="additive")
    g.add_argument("--frame", choices=["world", "base"], default="world")
    g.add_argument("--gripper-open", type=float, default=-1.0)
    g.add_argument("--gripper-closed", type=float, default=1.0)


def _add_augment_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("docks")
    g.add_argument("--docks", type=int, metavar="N", help="sample N feasible docks per source episode")
    g.add_argument(
        "--dock",
        action="append",
        metavar="X,Y,YAW",
        help="explicit dock (m, m, rad); repeatable; write --dock=-0.1,0,0 for negative x",
    )
    g.add_argument("--seed", type=int, default=defaults.SEED)
    g.add_argument("--distance-ratio", type=_pair, default=defaults.DISTANCE_RATIO, metavar="LO,HI")
    g.add_argument("--bearing-deg", type=_pair, default=defaults.BEARING_DEG, metavar="LO,HI")
    g.add_argument("--yaw-deg", type=_pair, default=defaults.YAW_DEG, metavar="LO,HI")
    g.add_argument(
        "--budget", type=int, help=f"proposals per source episode (default {defaults.PROPOSALS_PER_DOCK} x N)"
    )
    g = p.add_argument_group("object placements (each dock x each placement is one output)")
    g.add_argument(
        "--placement",
        action="append",
        metavar="NAME=DX,DY,DYAW[;NAME=...]",
        help="move objects by (dx m, dy m, dyaw rad) about their centres; repeatable, one output each",
    )
    g.add_argument("--placements", type=int, metavar="M", help="sample M placements per dock (default 0: objects stay)")
    g.add_argument(
        "--placement-xy-m",
        type=float,
        default=defaults.PLACEMENT_XY_M,
        metavar="R",
        help="sampled shift within a disc (m)",
    )
    g.add_argument(
        "--placement-yaw-deg",
        type=float,
        default=defaults.PLACEMENT_YAW_DEG,
        metavar="Y",
        help="sampled turn within +-Y deg",
    )
    g = p.add_argument_group("method")
    g.add_argument("--threshold", type=float, default=parse_defaults.THRESHOLD_M, help="skill distance threshold (m)")
    g.add_argument("--anchor", choices=list(Anchor), default=parse_defaults.ANCHOR)
    g.add_argument("--no-fine-motion", action="store_true", help="skills are only the near-target frames")
    g.add_argument("--boundaries", type=_ints, metavar="0,S1,M2,S2", help="manual segment starts")
    g.add_argument(
        "--scale-frames",
        action=argparse.BooleanOptionalAction,
        default=frame_defaults.SCALE_FRAMES,
        help="scale motion frame counts with path length",
    )
    g.add_argument(
        "--grow-frames",
        action=argparse.BooleanOptionalAction,
        default=frame_defaults.GROW_FRAMES,
        help="give a motion that would jump at its frame count the fewest more frames that do not "
        "(--no-grow-frames: refuse the dock)",
    )
    g.add_argument("--planner", choices=list(Planner), default=Planner.RRT_CONNECT, help="OMPL planner of the motions")
    g.add_argument(
        "--robot-points",
        choices=list(RobotPoints),
        help="how the robot's points are built (default: the most faithful the source allows: rendered from "
        "the robot model with joint positions and a camera, moved link by link with joint positions, moved "
        "with the end effector otherwise); linkwise costs a fraction of rendering",
    )
    g.add_argument("--episodes", type=_ints, help="only these source episodes")
    g.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="source episodes augmented at once in forked processes (default: one per CPU core; "
        "the output is the same for any number)",
    )
    g = p.add_argument_group("validation")
    g.add_argument(
        "--validate",
        choices=["sim"],
        help="sim: replay every output episode in ManiSkill and keep only those whose task succeeds "
        "(needs a dataset recorded in the simulator, with meta/env_seed)",
    )
    g.add_argument(
        "--sim-task",
        metavar="TASK",
        help="the ManiSkill task to replay in, e.g. PickCube-v1 (default: the one the source was recorded in)",
    )


Handler = Callable[[argparse.Namespace], int]


class Parser(argparse.ArgumentParser):
    """The CLI's parser and the handler of each command."""

    handlers: dict[str, Handler]


def build_parser(extensions=()) -> Parser:
    """The parser; each extension ``register(subparsers) -> {command: handler}`` adds its commands
    (the service adds ``serve`` and ``submit``), recorded in ``parser.handlers``."""
    parser = Parser(
        prog="dockanywhere",
        description=(
            "Turn demonstrations recorded at one docking point into physically consistent demonstrations "
            "from many docking points (DockAnywhere)."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("inspect", help="episodes, segments, objects and source docks of a dataset")
    _add_source_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument(
        "--no-calibrate",
        dest="calibrate",
        action="store_false",
        help="skip replaying each episode at its own dock through every check (saves loading the robot model)",
    )
    p = sub.add_parser("augment", help="augment a source dataset to new docking points")
    _add_source_args(p)
    _add_augment_args(p)
    p.add_argument("--out", required=True, help="output zarr directory")
    p.add_argument("--report", help="write the JSON report here")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--state-key",
        choices=["state", "agent_pos"],
        help="store the state rows as data/state or DP3's data/agent_pos (default: as the source)",
    )
    p = sub.add_parser("plot", help="draw a report's dock map")
    p.add_argument("report")
    p.add_argument("--out", required=True, help="PNG path")
    p = sub.add_parser("bench", help="time augmentation per stage against a plain copy")
    _add_source_args(p)
    _add_augment_args(p)
    p.add_argument("--repeat", type=int, default=3)
    parser.handlers = dict(COMMANDS)
    from .experiments.cli import register as register_experiment
    from .sim.cli import register as register_sim
    from .sim.cli import run as run_sim
    from .training.cli import register as register_training
    from .viz.cli import register as register_view

    parser.handlers |= register_training(sub)
    parser.handlers |= register_view(sub)
    from .formats.cli import register as register_formats

    parser.handlers |= register_formats(sub)
    parser.handlers |= register_experiment(sub)
    register_sim(sub)
    parser.handlers["sim"] = run_sim
    for register in extensions:
        parser.handlers |= register(sub)
    return parser


def load_source(args):
    """Open ``args.source`` with the description the flags or ``--describe`` give."""
    from .dataset import description_from_flags, load_description, open_dataset

    if args.describe:
        desc = load_description(args.describe)
    elif args.rotation:
        desc = description_from_flags(
            rotation=args.rotation,
            state_cols=args.state_cols,
            action_cols=args.action_cols,
            action_mode=args.action_mode,
            delta_from=args.delta_from,
            rot_delta=args.rot_delta,
            frame=args.frame,
            gripper_open=args.gripper_open,
            gripper_closed=args.gripper_closed,
        )
    else:
        desc = None
    return open_dataset(args.source, desc)


def augment_request(args) -> dict:
    """The JSON request (``core.request``) the flags describe: the same one the service takes."""
    if (args.docks is None) == (args.dock is None):
        raise ValueError("give --docks N or one or more --dock x,y,yaw")
    req: dict = {
        "seed": args.seed,
        "episodes": list(args.episodes) if args.episodes else None,
        "options": {
            "threshold": args.threshold,
            "anchor": args.anchor,
            "fine_motion": not args.no_fine_motion,
            "boundaries": list(args.boundaries) if args.boundaries else None,
            "scale_frames": args.scale_frames,
            "grow_frames": args.grow_frames,
            "planner": args.planner,
            "robot_points": args.robot_points,
            "validate": args.validate,
            "sim_task": args.sim_task,
        },
    }
    if args.docks is not None:
        req["sample"] = {
            "count": args.docks,
            "distance_ratio": list(args.distance_ratio),
            "bearing_deg": list(args.bearing_deg),
            "yaw_deg": list(args.yaw_deg),
            "budget": args.budget,
        }
    else:
        req["docks"] = list(args.dock)
    if args.placement and args.placements:
        raise ValueError("give --placement (explicit) or --placements M (sampled), not both")
    if args.placement:
        req["placements"] = list(args.placement)
    elif args.placements:
        req["placements"] = {"count": args.placements, "xy_m": args.placement_xy_m, "yaw_deg": args.placement_yaw_deg}
    return req


def augment_config(args):
    """An ``AugmentConfig`` from the parsed flags."""
    from .request import augment_config_from_request

    return augment_config_from_request(augment_request(args))


def cmd_inspect(args) -> int:
    from .inspect import format_inspection, inspect_dataset

    info = inspect_dataset(load_source(args), calibrate=args.calibrate)
    print(json.dumps(info, indent=1) if args.json else format_inspection(info))
    return 0


def cmd_augment(args) -> int:
    from .atomic import write_json_atomic
    from .pipeline import augment
    from .report import parse_report
    from .request import augment_config_from_request, validation_from_request

    req = augment_request(args)
    cfg = augment_config_from_request(req)
    source = load_source(args)
    if args.state_key:
        from .dataset import STATE_KEYS

        source.attrs = source.attrs.replace(state_key=next(k for k in STATE_KEYS if k.endswith("/" + args.state_key)))
    validation = validation_from_request(req, args.source)
    if validation is None:
        report = augment(
            source, args.out, cfg, overwrite=args.overwrite, progress=not args.no_progress, workers=args.workers
        )
    else:
        report = _augment_validated(source, cfg, validation.task, args)
    if args.report:
        write_json_atomic(args.report, report, indent=1)
    rep = parse_report(report)
    for warning in rep.warnings or []:
        print(f"dockanywhere: warning: {warning}", file=sys.stderr)
    n_sim = rep.refusals(RefusalReason.SIMULATION)
    n_rej = len(rep.rejected) - rep.refusals(RefusalReason.BUDGET, RefusalReason.SIMULATION)
    sim = f", {n_sim} failed in simulation" if validation is not None else ""
    print(f"wrote {args.out}: {len(rep.episodes)} episodes, {n_rej} docks refused{sim}, {rep.timing['total']:.2f} s")
    return 0


def _augment_validated(source, cfg, task: str, args) -> dict:
    """Augment into a hidden directory beside ``--out``, then write only the episodes that succeed in
    ``task`` to ``--out``: unvalidated data never appears under the final name."""
    import tempfile
    from pathlib import Path

    from .pipeline import augment
    from .sim.validate import keep_successes, require_simulator

    require_simulator()
    out = Path(args.out).expanduser().absolute()
    if (out.exists() or out.is_symlink()) and not args.overwrite:  # before the augmentation's minutes, not after
        raise FileExistsError(f"{out} already exists (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.unvalidated-") as tmp:
        unvalidated = Path(tmp) / "augmented.zarr"
        report = augment(source, unvalidated, cfg, progress=not args.no_progress, workers=args.workers)
        return keep_successes(
            unvalidated, report, task, args.out, progress=not args.no_progress, overwrite=args.overwrite
        )


def cmd_plot(args) -> int:
    from .report import parse_report
    from .viz.dock_map import plot_dock_map

    print(plot_dock_map(parse_report(args.report), args.out))
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    if args.validate:
        raise ValueError("bench times the augmentation alone: leave out --validate")
    print(
        json.dumps(
            run_bench(load_source(args), augment_config(args), repeat=args.repeat, workers=args.workers), indent=1
        )
    )
    return 0


COMMANDS = {"inspect": cmd_inspect, "augment": cmd_augment, "plot": cmd_plot, "bench": cmd_bench}


def main(argv: list[str] | None = None, extensions=()) -> int:
    parser = build_parser(extensions)
    args = parser.parse_args(argv)
    try:
        return parser.handlers[args.command](args)
    except USER_ERRORS as e:
        if os.environ.get("DOCKANYWHERE_DEBUG"):
            raise
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"dockanywhere: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dockanywhere: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
