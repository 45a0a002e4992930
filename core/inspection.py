"""What ``dockanywhere inspect`` shows: episodes, segments, objects, source docks and, when asked,
each episode replayed at its own dock through every check (:mod:`.docks.calibration`)."""

from __future__ import annotations

from .dataset import SourceDataset
from .parsing.parse import ParseConfig, parse_episode


def _calibrated(source: SourceDataset, cfg: ParseConfig) -> list[dict]:
    """Each episode's parse summary with its own dock's calibration (``report.SourceCalibration`` form)."""
    from .augment import AugmentConfig, EpisodeAugmenter, robot_config_from_attrs
    from .robot import RobotModel
    from .timing import Timer

    robot = RobotModel.from_config(robot_config_from_attrs(source.attrs))
    # the augmenter of each episode replays it at its own dock; the dock listed here is not tried
    x, y, yaw = (float(v) for v in source.base_poses[0])
    aug_cfg = AugmentConfig(docks=((x, y, yaw),), parse=cfg)
    out = []
    for i in range(source.num_episodes):
        aug = EpisodeAugmenter(source, i, aug_cfg, robot, Timer())
        dock = [float(v) for v in aug.episode.base_pose]
        entry = aug.parsed.summary() | {"dock": dock, "calibration": aug.calibration.report()}
        if aug.fidelity is not None:
            entry["fidelity"] = aug.fidelity.to_json()
        out.append(entry)
    return out


def inspect_dataset(source: SourceDataset, cfg: ParseConfig | None = None, calibrate: bool = False) -> dict:
    """Summarise a dataset and parse each episode (JSON-able dict); ``calibrate``: also replay each
    episode at its own dock through every check (loads the robot model, ~0.1 s an episode)."""
    cfg = cfg or ParseConfig()
    attrs = source.attrs
    if calibrate:
        episodes = _calibrated(source, cfg)
    else:
        episodes = []
        for i in range(source.num_episodes):
            ep = source.episode(i)
            episodes.append(parse_episode(ep, attrs, cfg).summary() | {"dock": [float(v) for v in ep.base_pose]})
    return {
        "path": str(source.path),
        "episodes": source.num_episodes,
        "frames": int(source.episode_ends[-1]),
        "points_per_frame": source.num_points,
        "channels": source.channels,
        "has_joint_pos": source.has_joint_pos,
        "has_point_label": source.has_point_label,
        "attrs": attrs.to_dict(),
        "parsed": episodes,
    }


def _calibration_lines(cal: dict) -> list[str]:
    """``own dock: ...`` and its warnings, for one episode's calibration."""
    changed = [f"{k} {v}" for k, v in cal["checks"].items() if v not in ("passed", "skipped")]
    lines = [f"    own dock: {'; '.join(changed) if changed else 'every check passed'}"]
    if cal["allowed_pairs"]:
        lines.append("    allowed self-collision pairs: " + ", ".join(f"{a} / {b}" for a, b in cal["allowed_pairs"]))
    return lines + [f"    warning: {w}" for w in cal["warnings"]]


def format_inspection(info: dict) -> str:
    """Human-readable text for ``inspect_dataset``'s dict."""
    lines = [
        f"{info['path']}: {info['episodes']} episodes, {info['frames']} frames, "
        f"{info['points_per_frame']} points x {info['channels']} channels",
        f"rotation {info['attrs']['rotation']}, joint_pos: {info['has_joint_pos']}, "
        f"point_label: {info['has_point_label']}",
    ]
    for ep in info["parsed"]:
        segs = " ".join(f"{s['kind'][0]}[{s['source'][0]},{s['source'][1]})" for s in ep["segments"])
        objs = ", ".join(
            f"{o['name']}@({o['centre'][0]:.2f},{o['centre'][1]:.2f},{o['centre'][2]:.2f})" for o in ep["objects"]
        )
        lines.append(f"  episode {ep['episode']}: {ep['frames']} frames, dock {ep['dock']}, {segs}")
        lines.append(f"    objects ({ep['object_method']}): {objs}; stage targets: {ep['stage_targets']}")
        if "calibration" in ep:
            lines += _calibration_lines(ep["calibration"])
        if "fidelity" in ep:
            lines.append(f"    robot points: {ep['fidelity']['why']}")
    return "\n".join(lines)
