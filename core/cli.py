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

from .request.flags import ints
from .vocabulary import RefusalReason

USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    PermissionError,
)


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


def _add_augment_args(p: argparse.ArgumentParser, *, export: bool = False) -> None:
    """The augmentation request's flags (built from ``core.request``'s models) plus ``--workers``;
    ``export``: also the output-format option, for commands whose server publishes it."""
    from .request import AugmentOptions, AugmentRequest, PlacementSample, SampleSpec
    from .request.flags import add_model_flags

    g = p.add_argument_group("docks")
    g.add_argument(
        "--dock",
        action="append",
        metavar="X,Y,YAW",
        help="explicit dock (m, m, rad); repeatable; write --dock=-0.1,0,0 for negative x",
    )
    flags = add_model_flags(g, SampleSpec, ("sample",))
    flags += add_model_flags(g, AugmentRequest, only=("seed",))
    g = p.add_argument_group("object placements (each dock x each placement is one output)")
    g.add_argument(
        "--placement",
        action="append",
        metavar="NAME=DX,DY,DYAW[;NAME=...]",
        help="move objects by (dx m, dy m, dyaw rad) about their centres; repeatable, one output each",
    )
    flags += add_model_flags(g, PlacementSample, ("placements",))
    g = p.add_argument_group("method, validation and output")
    flags += add_model_flags(g, AugmentOptions, ("options",), exclude=() if export else ("export",))
    flags += add_model_flags(g, AugmentRequest, only=("episodes",))
    g.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="source episodes augmented at once in forked processes (default: one per CPU core; "
        "the output is the same for any number)",
    )
    p.set_defaults(augment_flags=flags)


Handler = Callable[[argparse.Namespace], int]


class Parser(argparse.ArgumentParser):
    """The CLI's parser and the handler of each command."""

    handlers: dict[str, Handler]


#: entry-point group through which other packages add commands (the service adds serve, submit, jobs, ...)
COMMAND_GROUP = "dockanywhere.commands"


def build_parser() -> Parser:
    """The parser. Every command comes from one rule: a ``register(subparsers) -> {command: handler}``
    function, the core's own (:data:`CORE_REGISTRARS`) then those of the installed packages' entry points
    in :data:`COMMAND_GROUP`; the handlers are recorded in ``parser.handlers``."""
    from importlib import import_module
    from importlib.metadata import entry_points

    parser = Parser(
        prog="dockanywhere",
        description=(
            "Turn demonstrations recorded at one docking point into physically consistent demonstrations "
            "from many docking points (DockAnywhere)."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True)
    parser.handlers = {}
    registrars = [import_module(m, __package__).register for m in CORE_REGISTRARS]
    registrars += [ep.load() for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda ep: ep.name)]
    for register in registrars:
        parser.handlers |= register(sub)
    return parser


def register(sub) -> dict[str, Handler]:
    """``inspect``, ``augment``, ``fidelity``, ``plot`` and ``bench``."""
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
    p = sub.add_parser(
        "fidelity",
        help="each source episode at its own dock in every robot-points mode, against the source's own points",
    )
    _add_source_args(p)
    p.add_argument("--episodes", type=ints, metavar="I,J,...", help="source episodes to measure (default: all)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--report", help="also write the JSON here")
    p.add_argument("--no-progress", action="store_true")
    p = sub.add_parser("plot", help="draw a report's dock map")
    p.add_argument("report")
    p.add_argument("--out", required=True, help="PNG path")
    p = sub.add_parser("bench", help="time augmentation per stage against a plain copy")
    _add_source_args(p)
    _add_augment_args(p)
    p.add_argument("--repeat", type=int, default=3)
    handlers = {"inspect": cmd_inspect, "augment": cmd_augment, "fidelity": cmd_fidelity}
    return handlers | {"plot": cmd_plot, "bench": cmd_bench}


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


def augment_request(args):
    """The ``AugmentRequest`` the flags describe: the same one the service takes."""
    from .docks.placements import parse_placement
    from .docks.proposals import parse_dock
    from .request import AugmentRequest
    from .request.flags import validated, values_from_args

    flags = {f.path: f.flag for f in args.augment_flags}
    body = values_from_args(args, args.augment_flags)
    sample, placements = body.pop("sample", {}), body.pop("placements", {})
    if args.dock is not None:
        if sample:
            raise ValueError(f"{flags['sample', next(iter(sample))]}: only with --docks N (sampled docks), not --dock")
        body["docks"] = [parse_dock(d).tolist() for d in args.dock]
    elif "count" not in sample:
        raise ValueError("give --docks N or one or more --dock x,y,yaw")
    else:
        body["sample"] = sample
    if placements.get("count") == 0:  # "--placements 0": objects stay
        placements.pop("count")
    if args.placement:
        if placements:
            raise ValueError("give --placement (explicit) or --placements M (sampled), not both")
        body["placements"] = [{n: list(d) for n, d in parse_placement(t).items()} for t in args.placement]
    elif placements:
        if "count" not in placements:
            raise ValueError(f"{flags['placements', next(iter(placements))]}: only with --placements M")
        body["placements"] = placements
    return validated(AugmentRequest, body, args.augment_flags)


def cmd_inspect(args) -> int:
    from .inspection import format_inspection, inspect_dataset

    info = inspect_dataset(load_source(args), calibrate=args.calibrate)
    print(json.dumps(info, indent=1) if args.json else format_inspection(info))
    return 0


def cmd_augment(args) -> int:
    from .atomic import write_json_atomic
    from .augment import augment, augment_validated

    req = augment_request(args)
    cfg = req.to_config()
    source = load_source(args)
    if args.state_key:
        from .dataset import STATE_KEYS

        source.attrs = source.attrs.replace(state_key=next(k for k in STATE_KEYS if k.endswith("/" + args.state_key)))
    validation = req.validation(args.source)
    progress = not args.no_progress
    if validation is None:
        rep = augment(source, args.out, cfg, overwrite=args.overwrite, progress=progress, workers=args.workers)
    else:
        task = validation.task
        rep = augment_validated(
            source, args.out, cfg, task, overwrite=args.overwrite, progress=progress, workers=args.workers
        )
    if args.report:
        write_json_atomic(args.report, rep.to_json(), indent=1)
    for warning in rep.warnings or []:
        print(f"dockanywhere: warning: {warning}", file=sys.stderr)
    n_sim = rep.refusals(RefusalReason.SIMULATION)
    n_rej = len(rep.rejected) - rep.refusals(RefusalReason.BUDGET, RefusalReason.SIMULATION)
    sim = f", {n_sim} failed in simulation" if validation is not None else ""
    print(f"wrote {args.out}: {len(rep.episodes)} episodes, {n_rej} docks refused{sim}, {rep.timing['total']:.2f} s")
    return 0


def cmd_fidelity(args) -> int:
    from .atomic import write_json_atomic
    from .augment.measure import format_fidelity, measure_fidelity

    result = measure_fidelity(load_source(args), episodes=args.episodes, progress=not args.no_progress)
    if args.report:
        write_json_atomic(args.report, result, indent=1)
    print(json.dumps(result, indent=1) if args.json else format_fidelity(result))
    return 0


def cmd_plot(args) -> int:
    from .report import parse_report
    from .viz.dock_map import plot_dock_map

    print(plot_dock_map(parse_report(args.report), args.out))
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    req = augment_request(args)
    if req.options.validate_mode:
        raise ValueError("bench times the augmentation alone: leave out --validate")
    print(json.dumps(run_bench(load_source(args), req.to_config(), repeat=args.repeat, workers=args.workers), indent=1))
    return 0


#: the core's modules with a ``register``, in the order of the help's command list
CORE_REGISTRARS = (
    __name__,
    ".training.cli",
    ".viz.cli",
    ".formats.cli",
    ".experiments.cli",
    ".sim.cli",
)


def main(argv: list[str] | None = None) -> int:
    """The ``dockanywhere`` command."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except argparse.ArgumentError as e:  # a subparser's own error, raised rather than printed
        print(f"dockanywhere: error: {e}", file=sys.stderr)
        return 2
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
