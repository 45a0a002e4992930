"""An augmentation request as plain JSON, the one mapping to :class:`AugmentConfig`.

The CLI's flags and the service's ``POST /v1/jobs/augment`` body both become
this dict, so the same request gives the same dataset wherever it runs::

    {"docks": [[x, y, yaw], ...]}            # explicit world docks, m and rad
    | {"sample": {"count": 4, "distance_ratio": [0.85, 1.15], "bearing_deg": [-20, 20],
                  "yaw_deg": [-15, 15], "budget": null}},
    "seed": 0, "episodes": null | [0, 2],
    "placements": null | {"count": 2, "xy_m": 0.05, "yaw_deg": 30, "budget": null}
                  | [{"cube": [dx, dy, dyaw]}, ...],       # m, m, rad; per dock
    "options": {"threshold": 0.1, "anchor": "contact", "fine_motion": true,
                "boundaries": null | [0, 5, 39, 46], "scale_frames": false, "grow_frames": true,
                "planner": "RRTConnect", "robot_points": null | "rendered" | "linkwise" | "rigid",
                "validate": null | "sim", "sim_task": null | "PickCube-v1"}

``validate: "sim"`` keeps only the output episodes whose task succeeds when replayed in
ManiSkill (:func:`validation_from_request`, :mod:`dockanywhere.core.sim.validate`); it is not
part of the AugmentConfig, since it runs on the augmented dataset after ``augment``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .docks import defaults
from .docks.placements import PlacementSpec, parse_placement
from .docks.proposals import SampleSpec, parse_dock
from .parsing import defaults as parse_defaults
from .parsing.parse import ParseConfig
from .parsing.segments import SegmentConfig
from .pipeline import AugmentConfig
from .planning import PlannerConfig
from .sim.envs import TASKS
from .synthesis import defaults as frame_defaults
from .synthesis.actions import ActionConfig
from .vocabulary import Planner, RobotPoints

OPTION_DEFAULTS: dict[str, Any] = {
    "threshold": parse_defaults.THRESHOLD_M,
    "anchor": parse_defaults.ANCHOR,
    "fine_motion": parse_defaults.FINE_MOTION,
    "boundaries": None,
    "scale_frames": frame_defaults.SCALE_FRAMES,
    "grow_frames": frame_defaults.GROW_FRAMES,
    "planner": Planner.RRT_CONNECT,
    "robot_points": None,
    "validate": None,
    "sim_task": None,
    "export": None,
}
#: values of ``options.export``: an extra artifact of the output in another format (core.formats)
EXPORT_OPTIONS = (None, "lerobot")
#: values of ``options.validate``: None (keep every generated episode) or "sim"
VALIDATE_MODES = (None, "sim")
PLACEMENT_DEFAULTS: dict[str, Any] = {
    "xy_m": defaults.PLACEMENT_XY_M,
    "yaw_deg": defaults.PLACEMENT_YAW_DEG,
    "budget": None,
}
SAMPLE_DEFAULTS: dict[str, Any] = {
    "distance_ratio": defaults.DISTANCE_RATIO,
    "bearing_deg": defaults.BEARING_DEG,
    "yaw_deg": defaults.YAW_DEG,
    "budget": None,
}


def _pair(name: str, v: Any) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ValueError(f"sample.{name}: expected [lo, hi], got {v!r}")
    return float(v[0]), float(v[1])


def _sample(spec: Mapping[str, Any], seed: int) -> SampleSpec:
    unknown = set(spec) - set(SAMPLE_DEFAULTS) - {"count"}
    if unknown:
        raise ValueError(f"sample: unknown field {sorted(unknown)[0]!r}")
    s = SAMPLE_DEFAULTS | dict(spec)
    if "count" not in spec:
        raise ValueError("sample: 'count' is required")
    return SampleSpec(
        count=int(s["count"]),
        distance_ratio=_pair("distance_ratio", s["distance_ratio"]),
        bearing_deg=_pair("bearing_deg", s["bearing_deg"]),
        yaw_deg=_pair("yaw_deg", s["yaw_deg"]),
        seed=seed,
        budget=None if s["budget"] is None else int(s["budget"]),
    )


def _dock(d: Any) -> tuple[float, float, float]:
    if isinstance(d, str):
        return tuple(parse_dock(d).tolist())
    if not isinstance(d, list | tuple) or len(d) != 3 or any(isinstance(v, bool | str) for v in d):
        raise ValueError(f"dock {d!r}: expected [x, y, yaw] (three numbers)")
    return tuple(parse_dock(",".join(repr(float(v)) for v in d)).tolist())


def _explicit_placement(i: int, p: Any) -> dict[str, tuple[float, float, float]]:
    if isinstance(p, str):
        return parse_placement(p)
    if not isinstance(p, Mapping) or not p:
        raise ValueError(f"placements[{i}]: expected {{name: [dx, dy, dyaw]}}, got {p!r}")
    out = {}
    for name, d in p.items():
        if not isinstance(d, list | tuple) or len(d) != 3 or any(isinstance(v, bool | str) for v in d):
            raise ValueError(f"placements[{i}].{name}: expected [dx, dy, dyaw] (three numbers)")
        out[str(name)] = (float(d[0]), float(d[1]), float(d[2]))
    return out


def placements_from_request(p: Any, seed: int) -> PlacementSpec:
    """The request's ``placements`` entry -> PlacementSpec; ValueError names the bad field."""
    if p is None:
        return PlacementSpec()
    if isinstance(p, list | tuple):
        return PlacementSpec(explicit=tuple(_explicit_placement(i, x) for i, x in enumerate(p)), seed=seed)
    if not isinstance(p, Mapping):
        raise ValueError(f"placements: expected {{count, xy_m, yaw_deg}} or a list, got {p!r}")
    unknown = set(p) - set(PLACEMENT_DEFAULTS) - {"count"}
    if unknown:
        raise ValueError(f"placements: unknown field {sorted(unknown)[0]!r}")
    if "count" not in p:
        raise ValueError("placements: 'count' is required")
    q = PLACEMENT_DEFAULTS | dict(p)
    return PlacementSpec(
        count=int(q["count"]),
        xy_m=float(q["xy_m"]),
        yaw_deg=float(q["yaw_deg"]),
        seed=seed,
        budget=None if q["budget"] is None else int(q["budget"]),
    )


def augment_config_from_request(req: Mapping[str, Any]) -> AugmentConfig:
    """Validate a request dict and build the config; ValueError names the bad field."""
    seed = req.get("seed", defaults.SEED)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: need a non-negative integer, got {seed!r}")
    if (req.get("docks") is None) == (req.get("sample") is None):
        raise ValueError("give either 'docks' (a list of [x, y, yaw]) or 'sample' ({count, ...}), not both")
    docks = sample = None
    if req.get("docks") is not None:
        docks = tuple(_dock(d) for d in req["docks"])
    else:
        sample = _sample(req["sample"], seed)
    opts = dict(req.get("options") or {})
    unknown = set(opts) - set(OPTION_DEFAULTS)
    if unknown:
        raise ValueError(f"options: unknown option {sorted(unknown)[0]!r}")
    o = OPTION_DEFAULTS | opts
    _check_validation(o)
    parse = ParseConfig(
        segments=SegmentConfig(threshold=float(o["threshold"]), anchor=o["anchor"], fine_motion=bool(o["fine_motion"])),
        boundaries=None if o["boundaries"] is None else tuple(int(b) for b in o["boundaries"]),
    )
    actions = ActionConfig(
        planner=PlannerConfig(planner=o["planner"], seed=seed),
        scale_frames=bool(o["scale_frames"]),
        grow_frames=bool(o["grow_frames"]),
    )
    episodes = req.get("episodes")
    return AugmentConfig(
        docks=docks,
        sample=sample,
        parse=parse,
        actions=actions,
        episodes=None if episodes is None else tuple(int(e) for e in episodes),
        placements=placements_from_request(req.get("placements"), seed),
        robot_points=o["robot_points"],
    )


@dataclass(frozen=True)
class SimValidation:
    """Replay the augmented episodes in ManiSkill task ``task`` (a :data:`TASKS` id) and keep the successes."""

    task: str

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"options.sim_task: unknown task {self.task!r} (known: {', '.join(TASKS)})")


def _check_validation(o: Mapping[str, Any]) -> None:
    if o["export"] not in EXPORT_OPTIONS:
        raise ValueError(f"options.export: expected null or 'lerobot', got {o['export']!r}")
    if o["robot_points"] is not None and o["robot_points"] not in set(RobotPoints):
        modes = ", ".join(m.value for m in RobotPoints)
        raise ValueError(f"options.robot_points: expected null or one of {modes}, got {o['robot_points']!r}")
    if o["validate"] not in VALIDATE_MODES:
        raise ValueError(f"options.validate: expected null or 'sim', got {o['validate']!r}")
    if o["sim_task"] is not None:
        SimValidation(o["sim_task"])


def validation_from_request(req: Mapping[str, Any], source_path: str | os.PathLike) -> SimValidation | None:
    """The request's ``validate`` option: None, or the task to replay in (``sim_task``, else the one
    the source dataset at ``source_path`` was recorded in). ValueError names the bad option."""
    o = OPTION_DEFAULTS | dict(req.get("options") or {})
    _check_validation(o)
    if o["validate"] is None:
        return None
    task = o["sim_task"]
    if task is None:
        from .sim.record import sim_attrs  # the simulator itself is not imported

        task = (sim_attrs(source_path) or {}).get("task")
    if task is None:
        raise ValueError(
            "options.validate: the source dataset does not say which simulator task it was recorded in "
            "(no 'dockanywhere_sim' attribute); give options.sim_task (--sim-task), e.g. PickCube-v1"
        )
    return SimValidation(task)
