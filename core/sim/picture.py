"""One frame three ways: the source cloud, the synthesized cloud at a new dock, and what the
simulator renders there after replaying the augmented actions (``dockanywhere sim picture``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.dataset.clouds import Workspace
from dockanywhere.core.report import EpisodeReport, OutputSegment

from .control import sim_action
from .envs import CameraSetup, base_pose, make_env, placement_of, reset
from .observe import Observer


def rendered_cloud(dataset, index: int, frame: int, task: str) -> np.ndarray:
    """Replay episode ``index`` of ``dataset`` open loop up to ``frame``; the full rendered cloud ``(M, 3)``."""
    src = open_dataset(dataset)
    ep = src.episode(index)
    if ep.env_seed is None or src.attrs.camera is None:
        raise ValueError(
            f"{src.path}: rendering needs a dataset recorded in the simulator (meta/env_seed and a camera attribute)"
        )
    env = make_env(task, camera=CameraSetup.from_spec(src.attrs.camera))
    try:
        obs, _ = reset(env, ep.env_seed, ep.base_pose, placement_of(ep.attrs.objects, ep.object_transform))
        observer = Observer(env, src.attrs, src.num_points, Workspace(), False)
        for t in range(frame):
            obs, *_ = env.step(sim_action(ep.action[t], src.attrs, base_pose(env)))
        return np.asarray(observer.cloud(obs).xyz)
    finally:
        env.close()


def _source_frame(segments: list[OutputSegment], frame: int) -> int:
    """The source frame an output frame stands for (exact in skills, proportional in motions)."""
    for seg in segments:
        (o0, o1), (s0, s1) = seg.output, seg.source
        if o0 <= frame < o1:
            return s0 + round((frame - o0) * (s1 - s0) / max(o1 - o0, 1))
    raise ValueError(f"frame {frame} is outside the episode")


def plot_three(source, augmented, index: int, entry: EpisodeReport, frame: int, task: str, out: str | Path) -> Path:
    """Source frame, synthesized frame and rendered frame side by side (side view, x-z), of output
    episode ``index`` of ``augmented`` (``entry``: its augment report entry)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aug = open_dataset(augmented)
    src = open_dataset(source).episode(entry.source_episode)
    out_ep = aug.episode(index)
    src_frame = _source_frame(entry.segments, frame)
    clouds = {
        "source (source dock)": src.point_cloud[src_frame, :, :3],
        f"synthesized (dock {np.round(entry.dock, 3).tolist()})": out_ep.point_cloud[frame, :, :3],
        "rendered by ManiSkill after replay": rendered_cloud(augmented, index, frame, task),
    }
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), dpi=100, sharex=True, sharey=True)
    for ax, (title, pts) in zip(axes, clouds.items(), strict=True):
        ax.scatter(pts[:, 0], pts[:, 2], s=2, c=pts[:, 1], cmap="viridis")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("world x (m)")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("world z (m)")
    fig.suptitle(f"{task}, output episode {index}, frame {frame} (colour: world y)")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)
