"""``dockanywhere import`` and ``dockanywhere export``: the formats users bring and take."""

from __future__ import annotations

import argparse

from . import EXPORT_FORMATS, IMPORT_FORMATS


def _floats(n: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(x) for x in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}") from None
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return vals

    return parse


def register(sub) -> dict:
    """Add ``import`` and ``export`` to the CLI's subparsers; returns their handlers."""
    p = sub.add_parser("import", help="convert a ManiSkill or robomimic HDF5 file into a contract-v1 zarr dataset")
    p.add_argument("file", help="the .h5 / .hdf5 file")
    p.add_argument("--format", required=True, choices=IMPORT_FORMATS)
    p.add_argument("--out", required=True, help="output zarr directory")
    p.add_argument("--json", help="maniskill: the episode metadata (default: FILE with suffix .json)")
    p.add_argument("--num-points", type=int, default=1024, help="points per frame after cropping (FPS)")
    p.add_argument("--rotation", default="rot6d", help="rotation code of the state/action rot columns")
    p.add_argument("--no-rgb", action="store_true", help="keep xyz only (C = 3)")
    p.add_argument(
        "--workspace",
        type=_floats(6),
        metavar="X0,Y0,Z0,X1,Y1,Z1",
        help="world crop box in metres (default: the one sim record uses)",
    )
    p.add_argument(
        "--dock",
        type=_floats(3),
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,YAW",
        help="robomimic: the robot base's dock in the file's world frame (m, m, rad); "
        "write --dock=-0.5,0,0 for negative x",
    )
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p = sub.add_parser("export", help="write a contract-v1 zarr dataset as a LeRobot v3 dataset folder")
    p.add_argument("dataset", help="zarr directory (with the 'dockanywhere' attribute, e.g. an augment output)")
    p.add_argument("--format", required=True, choices=EXPORT_FORMATS)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--repo-id", default="local/dockanywhere", help="the dataset's name, owner/name")
    p.add_argument("--fps", type=int, default=20, help="frames per second (timestamps)")
    p.add_argument("--task", help="task string of every episode (default: the attribute's task, else the name)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    return {"import": cmd_import, "export": cmd_export}


def import_config(args):
    from dockanywhere.core.dataset.clouds import Workspace

    from .config import ImportConfig

    ws = Workspace(tuple(args.workspace[:3]), tuple(args.workspace[3:])) if args.workspace else Workspace()
    return ImportConfig(num_points=args.num_points, workspace=ws, rotation=args.rotation, rgb=not args.no_rgb)


def cmd_import(args) -> int:
    cfg = import_config(args)
    if args.format == "maniskill":
        from .maniskill import import_maniskill

        summary = import_maniskill(
            args.file, args.out, json_path=args.json, cfg=cfg, overwrite=args.overwrite, progress=not args.no_progress
        )
    else:
        from .robomimic import import_robomimic

        summary = import_robomimic(
            args.file, args.out, cfg=cfg, dock=args.dock, overwrite=args.overwrite, progress=not args.no_progress
        )
    print(f"wrote {summary['out']}: {summary['episodes']} episodes from {args.format} ({summary['task'] or 'no task'})")
    return 0


def cmd_export(args) -> int:
    from .lerobot import export_lerobot

    if "/" not in args.repo_id or args.repo_id.startswith("/") or args.repo_id.endswith("/"):
        raise ValueError(f"--repo-id: need owner/name, got {args.repo_id!r}")
    s = export_lerobot(
        args.dataset,
        args.out,
        repo_id=args.repo_id,
        fps=args.fps,
        task=args.task,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    print(f"wrote {s['out']}: LeRobot {s['repo_id']}, {s['episodes']} episodes, {s['frames']} frames")
    return 0
