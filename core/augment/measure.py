"""``dockanywhere fidelity``: each source episode re-synthesized at its own dock in every robot-points
mode the source allows and compared with the source's own points (:mod:`.fidelity`), without
augmenting anything. The same block is in every augment report (``source_episodes[].fidelity``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from tqdm import tqdm

from ..dataset import SourceDataset
from ..docks.proposals import SampleSpec
from ..report import SourceFidelity
from ..robot import RobotModel
from ..timing import Timer
from .config import AugmentConfig, robot_config_from_attrs
from .episode import EpisodeAugmenter


def measure_fidelity(
    source: SourceDataset,
    cfg: AugmentConfig | None = None,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> dict:
    """``{"source", "episodes": [{episode, frames, fidelity}], "summary"}`` for ``episodes`` (default
    all) of ``source``, parsed and calibrated as ``cfg`` (default: the defaults) would augment them; only
    its parse, calibration and robot-points options matter. ``fidelity`` is None where
    the own dock has no actions. ``summary``: per mode and group, the median over episodes of the
    Chamfer (mm) and its multiple of the floor, and how many episodes chose each mode."""
    indices = list(range(source.num_episodes)) if episodes is None else list(episodes)
    for i in indices:
        if not 0 <= i < source.num_episodes:
            raise ValueError(f"episode {i}: the source has {source.num_episodes} episodes")
    cfg = cfg or AugmentConfig(sample=SampleSpec(count=1))
    robot = RobotModel(robot_config_from_attrs(source.attrs))
    rows, measured = [], []
    for i in tqdm(indices, unit="episode", desc="fidelity", disable=not progress):
        aug = EpisodeAugmenter(source, i, cfg, robot, Timer())
        f = aug.fidelity
        measured.append(f)
        rows.append({"episode": i, "frames": len(aug.episode.state), "fidelity": None if f is None else f.to_json()})
    return {"source": str(source.path), "episodes": rows, "summary": _summary(measured)}


def _summary(measured: list[SourceFidelity | None]) -> dict:
    out: dict = {"modes": {}, "chosen": {}}
    for b in (m for m in measured if m is not None):
        out["chosen"][b.chosen.value] = out["chosen"].get(b.chosen.value, 0) + 1
        for mode, groups in b.modes.items():
            for g, v in groups.items():
                cell = out["modes"].setdefault(mode.value, {}).setdefault(g, {"chamfer_mm": [], "ratio": []})
                cell["chamfer_mm"] += [] if v.chamfer_mm is None else [v.chamfer_mm]
                cell["ratio"] += [] if v.ratio is None else [v.ratio]
    for groups in out["modes"].values():
        for g, cell in groups.items():
            groups[g] = {k: (round(float(np.median(v)), 3) if v else None) for k, v in cell.items()}
    out["unmeasured"] = sum(m is None for m in measured)
    return out


def format_fidelity(result: dict) -> str:
    """The table ``dockanywhere fidelity`` prints: per episode and mode, each group's Chamfer to the
    source (mm), its multiple of the sampling floor and the share of frames it is missing."""
    lines = [f"{result['source']}: robot-points fidelity at each source episode's own dock"]
    for row in result["episodes"]:
        f = row["fidelity"]
        if f is None:
            lines.append(f"  episode {row['episode']}: not measured (the own dock has no actions)")
            continue
        lines.append(f"  episode {row['episode']} ({row['frames']} frames, {len(f['frames'])} measured): {f['why']}")
        for mode, groups in f["modes"].items():
            cells = [
                f"{g} {_mm(v['chamfer_mm'])} ({_x(v['ratio'])}, floor {_mm(v['floor_mm'])})" for g, v in groups.items()
            ]
            missing = [f"{g} missing in {v['empty']:.0%} of frames" for g, v in groups.items() if v["empty"]]
            lines.append(f"    {mode:9s} " + "; ".join(cells + missing))
    s = result["summary"]
    for mode, groups in s["modes"].items():
        cells = [f"{g} {_mm(v['chamfer_mm'])} ({_x(v['ratio'])})" for g, v in groups.items()]
        lines.append(f"  median over episodes, {mode}: " + "; ".join(cells))
    lines.append("  chosen: " + ", ".join(f"{m} x{n}" for m, n in s["chosen"].items()))
    return "\n".join(lines)


def _mm(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} mm"


def _x(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}x"
