"""``dockanywhere bench``: time augmentation per stage against a plain copy.

Both are measured in the same run on the same machine: the augmentation of
every (episode, dock) pair, and a copy of the same source episodes through the
same reader and writer. A source episode's read and parse are shared by all
of its docks, so each output episode carries an equal share of them.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .dataset import DatasetWriter, SourceDataset
from .pipeline import AugmentConfig, augment


def _copy_times(source: SourceDataset, out: Path, episodes: list[int]) -> list[float]:
    times = []
    with DatasetWriter(out, source.attrs) as w:
        for i in episodes:
            t0 = time.perf_counter()
            ep = source.episode(i)
            w.add_episode(ep.point_cloud, ep.state, ep.action, base_pose=ep.base_pose, source_episode=i,
                          point_label=ep.point_label, joint_pos=ep.joint_pos, env_seed=ep.env_seed)
            times.append(time.perf_counter() - t0)
    return times


def _per_output(report: dict) -> tuple[list[float], dict[str, list[float]]]:
    shares: dict[int, dict[str, float]] = {}
    outputs: dict[int, int] = {}
    for ep in report["episodes"]:
        outputs[ep["source_episode"]] = outputs.get(ep["source_episode"], 0) + 1
    for src in report["source_episodes"]:
        n = max(outputs.get(src["episode"], 0), 1)
        shares[src["episode"]] = {k: v / n for k, v in src["stages_ms"].items()}
    totals, stages = [], {}
    for ep in report["episodes"]:
        st = ep["stages_ms"] | shares[ep["source_episode"]]
        totals.append(sum(st.values()))
        for k, v in st.items():
            stages.setdefault(k, []).append(v)
    return totals, stages


def run_bench(source: SourceDataset, cfg: AugmentConfig, repeat: int = 3) -> dict:
    """Run augmentation and the copy ``repeat`` times; return medians (milliseconds)."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    totals, copies, stages, rejected, accepted = [], [], {}, 0, 0
    episodes = list(cfg.episodes) if cfg.episodes is not None else list(range(source.num_episodes))
    with tempfile.TemporaryDirectory(prefix="dockanywhere-bench-") as tmp:
        for r in range(repeat):
            report = augment(source, Path(tmp) / f"aug{r}.zarr", cfg, progress=False)
            t, s = _per_output(report)
            totals += t
            for k, v in s.items():
                stages.setdefault(k, []).extend(v)
            accepted += len(report["episodes"])
            rejected += sum(1 for x in report["rejected"] if x["reason"] != "budget")
            copies += _copy_times(source, Path(tmp) / f"copy{r}.zarr", episodes)
    ms = np.asarray(totals)
    copy_ms = np.asarray(copies) * 1000
    return {
        "source": str(source.path),
        "repeat": repeat,
        "frames_per_source_episode": float(np.mean(np.diff(np.concatenate([[0], source.episode_ends])))),
        "points_per_frame": source.num_points,
        "accepted_episodes": accepted,
        "refused_docks": rejected,
        "per_episode_ms": {"median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3)},
        "copy_per_episode_ms": {"median": round(float(np.median(copy_ms)), 3)},
        "ratio_to_copy": round(float(np.median(ms) / np.median(copy_ms)), 2),
        "stages_ms": {k: round(float(np.median(v)), 3) for k, v in sorted(stages.items())},
    }
