"""Motion / skill segmentation of one source trajectory.

The paper's rule: a frame belongs to a *skill* when the end effector is within
``threshold`` (0.1 m) of the stage's target, otherwise to a *motion* segment.
The target of a stage is its **anchor** point, world frame, metres:

* ``anchor="contact"`` (default): where the end effector was when the gripper
  changed state (grasp or release) - the point of contact with the object.
  A trajectory whose gripper never changes (already holding) has one stage
  anchored where the end effector dwells last (its final position).
* ``anchor="object"``: the geometric centre of the stage's target object
  (needs an object segmentation; the paper's literal wording).

The threshold rule is the default boundary. With ``fine_motion=True`` (default)
a bounded refinement may move a skill's boundary outwards over a teleoperator's
*alignment above the target*: a contiguous run of frames whose incoming steps
are vertical or in place, whose end effector stays within ``threshold`` of the
anchor horizontally and within ``refine_radius * threshold`` of it in 3-D, and
which contains a turn in place (the gripper reoriented over the target). A step
with horizontal translation is approach, whatever it does besides (descend,
turn), and never joins a skill; a plain vertical descent or a pause without
such a turn moves the boundary by at most ``refine_frames`` frames. On
DemoGen's sample data this puts every boundary within 1-2 frames of the
hand-made ones (the rule alone is up to 21 frames off there); on scripted
experts that descend, turn and pause in other ways it stays within
``refine_frames`` of the rule's boundary. Where the older, unbounded extension (every step that is not
level transport) would have taken in more frames, the segmentation carries a
note naming the refused frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vocabulary import Anchor, SegmentKind
from . import defaults


@dataclass(frozen=True)
class Segment:
    """Frames ``[start, stop)`` of one episode, of kind motion or skill."""

    kind: SegmentKind
    start: int
    stop: int
    stage: int | None = None  # index of the stage (anchor) a skill belongs to

    def __post_init__(self) -> None:
        if self.kind not in tuple(SegmentKind):
            raise ValueError(f"segment kind must be motion or skill, got {self.kind!r}")
        if not 0 <= self.start < self.stop:
            raise ValueError(f"segment frames [{self.start}, {self.stop}) are empty or negative")

    @property
    def length(self) -> int:
        return self.stop - self.start

    def to_dict(self) -> dict:
        return {"kind": self.kind, "source": [self.start, self.stop]}


@dataclass(frozen=True)
class SegmentConfig:
    """How to split a trajectory into motion and skill segments."""

    threshold: float = defaults.THRESHOLD_M
    anchor: Anchor = defaults.ANCHOR
    fine_motion: bool = defaults.FINE_MOTION
    horizontal_ratio: float = 0.7
    vertical_ratio: float = 0.3
    refine_radius: float = 3.0
    refine_frames: int = 2
    still_m: float = 1e-4
    rotation_rad: float = 1e-3

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 2.0:
            raise ValueError(f"segment threshold must be in (0, 2) m, got {self.threshold}")
        if self.anchor not in tuple(Anchor):
            raise ValueError(f"segment anchor must be one of {', '.join(Anchor)}, got {self.anchor!r}")
        object.__setattr__(self, "anchor", Anchor(self.anchor))
        if not 0.0 < self.horizontal_ratio <= 1.0:
            raise ValueError(f"horizontal_ratio must be in (0, 1], got {self.horizontal_ratio}")
        if not 0.0 <= self.vertical_ratio < 1.0:
            raise ValueError(f"vertical_ratio must be in [0, 1), got {self.vertical_ratio}")
        if not 1.0 <= self.refine_radius <= 5.0:
            raise ValueError(f"refine_radius must be in [1, 5] thresholds, got {self.refine_radius}")
        if not 0 <= self.refine_frames <= 10:
            raise ValueError(f"refine_frames must be in [0, 10], got {self.refine_frames}")


def gripper_events(gripper: np.ndarray) -> np.ndarray:
    """Frames where the gripper command changes, ``(K,) int64``; gripper is ``(T,)``."""
    g = np.asarray(gripper)
    return (np.nonzero(g[1:] != g[:-1])[0] + 1).astype(np.int64)


def contact_anchors(ee_pos: np.ndarray, gripper: np.ndarray, threshold: float) -> np.ndarray:
    """Stage anchors from gripper events, ``(S, 3)`` world metres.

    ee_pos: ``(T, 3)`` end-effector positions, world, metres; gripper: ``(T,)``.
    Events closer than ``threshold`` to the previous anchor (a regrasp) merge
    into its stage. Without events the single anchor is the final position.
    """
    events = gripper_events(gripper)
    if len(events) == 0:
        return ee_pos[-1:].astype(np.float64)
    anchors: list[np.ndarray] = []
    for t in events:
        p = ee_pos[t].astype(np.float64)
        if not anchors or np.linalg.norm(p - anchors[-1]) >= threshold:
            anchors.append(p)
    return np.stack(anchors)


def transport_steps(ee_pos: np.ndarray, rot_angle: np.ndarray, gripper: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """Whether the step *arriving* at each frame is free-space transport, ``(T,) bool``.

    ee_pos ``(T, 3)`` world metres; rot_angle ``(T,)`` rad, the rotation of the
    step arriving at each frame (frame 0: 0); gripper ``(T,)``. Frame 0 has no
    incoming step and counts as transport.
    """
    d = np.diff(ee_pos, axis=0)
    length = np.linalg.norm(d, axis=1)
    horizontal = np.linalg.norm(d[:, :2], axis=1)
    moving = length > cfg.still_m
    flat = horizontal >= cfg.horizontal_ratio * np.maximum(length, 1e-12)
    steady = (rot_angle[1:] < cfg.rotation_rad) & (gripper[1:] == gripper[:-1])
    return np.concatenate([[True], moving & flat & steady])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` runs of True in a ``(T,) bool`` mask."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return list(zip(np.nonzero(edges == 1)[0].tolist(), np.nonzero(edges == -1)[0].tolist(), strict=True))


def hover_steps(ee_pos: np.ndarray, gripper: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """Whether the step arriving at each frame is vertical or in place, ``(T,) bool``.

    ee_pos ``(T, 3)`` world metres; gripper ``(T,)``. A step is in place when it
    translates at most ``still_m``, vertical when its horizontal part is at most
    ``vertical_ratio`` of its length; a gripper change counts too. Frame 0: False.
    """
    d = np.diff(ee_pos, axis=0)
    length = np.linalg.norm(d, axis=1)
    horizontal = np.linalg.norm(d[:, :2], axis=1)
    hover = (length <= cfg.still_m) | (horizontal <= cfg.vertical_ratio * length) | (gripper[1:] != gripper[:-1])
    return np.concatenate([[False], hover])


@dataclass(frozen=True)
class Segmentation:
    """Segments covering ``[0, T)`` and one line per refinement that was refused."""

    segments: list[Segment]
    notes: list[str]


def _skill_runs(candidate: np.ndarray, near: np.ndarray) -> list[tuple[int, int]]:
    return [(a, b) for a, b in _runs(candidate) if near[a:b].any()]


def _overruled(skills: list[tuple[int, int]], legacy: list[tuple[int, int]], cfg: SegmentConfig) -> list[str]:
    """Lines for skills the unbounded extension would have widened beyond the bounded one."""
    notes = []
    for a, b in skills:
        la, lb = next(((x, y) for x, y in legacy if x <= a and b <= y), (a, b))
        if la < a or lb > b:
            refused = ", ".join(f"{x}..{y - 1}" for x, y in ((la, a), (b, lb)) if y > x)
            notes.append(
                f"skill [{a}, {b}): fine-motion refinement overruled for frames {refused} (no turn in "
                f"place above the target within {cfg.refine_radius * cfg.threshold:.2f} m); "
                f"the threshold rule's boundary stands"
            )
    return notes


def _aligned_runs(near: np.ndarray, hover: np.ndarray, turn: np.ndarray, frames: int) -> list[tuple[int, int]]:
    """Skill runs: each run of ``near | hover`` holding a near frame, trimmed on either side to
    ``frames`` beyond the near frames unless that side's hover frames hold a turn in place.
    All masks ``(T,) bool``."""
    out = []
    for a, b in _skill_runs(near | hover, near):
        idx = np.nonzero(near[a:b])[0] + a
        first, last = int(idx[0]), int(idx[-1]) + 1
        start = a if turn[a : first + 1].any() else max(a, first - frames)
        stop = b if turn[last:b].any() else min(b, last + frames)
        out.append((start, stop))
    return out


def segment_trajectory(
    ee_pos: np.ndarray, rot_angle: np.ndarray, gripper: np.ndarray, anchors: np.ndarray, cfg: SegmentConfig
) -> Segmentation:
    """Split one trajectory into alternating motion / skill segments.

    ee_pos: ``(T, 3)`` float, world, metres. rot_angle: ``(T,)`` rad, rotation of
    each frame's incoming step. gripper: ``(T,)`` commands. anchors: ``(S, 3)``
    stage targets, world, metres. Returns segments covering ``[0, T)`` and notes.
    """
    T = len(ee_pos)
    dist = np.linalg.norm(ee_pos[:, None, :] - anchors[None, :, :], axis=2)  # (T, S)
    near = dist.min(axis=1) < cfg.threshold
    # A gripper event is contact by definition, even with a distant anchor.
    near[gripper_events(gripper)] = True
    notes: list[str] = []
    if cfg.fine_motion:
        horizontal = np.linalg.norm(ee_pos[:, None, :2] - anchors[None, :, :2], axis=2)
        above = ((horizontal < cfg.threshold) & (dist < cfg.refine_radius * cfg.threshold)).any(axis=1)
        step = np.concatenate([[0.0], np.linalg.norm(np.diff(ee_pos, axis=0), axis=1)])
        turn = (step <= cfg.still_m) & (rot_angle >= cfg.rotation_rad)
        skills = _aligned_runs(near, hover_steps(ee_pos, gripper, cfg) & above, turn, cfg.refine_frames)
        legacy = _skill_runs(near | ~transport_steps(ee_pos, rot_angle, gripper, cfg), near)
        notes = _overruled(skills, legacy, cfg)
    else:
        skills = _skill_runs(near, near)
    if skills and skills[0][0] == 0 and skills[0][1] > 1:
        # A new dock carries the start pose with the base while a skill keeps its world poses, so
        # an episode must begin with motion: the first frame becomes a one-frame approach (its
        # frame count grows with the way the new dock needs, see ``ActionConfig.grow_frames``).
        skills[0] = (1, skills[0][1])
        notes.append(
            f"skill [0, {skills[0][1]}): the episode starts within the threshold of its target; frame 0 is "
            "a one-frame leading motion, so that the start can be carried with the base"
        )
    segments: list[Segment] = []
    cursor = 0
    for a, b in skills:
        if a > cursor:
            segments.append(Segment(SegmentKind.MOTION, cursor, a))
        in_run = np.nonzero(near[a:b])[0] + a
        stage = int(np.argmin(dist[in_run].min(axis=0)))
        segments.append(Segment(SegmentKind.SKILL, a, b, stage))
        cursor = b
    if cursor < T:
        if segments:
            # After the last stage there is no target to plan towards: the
            # retreat stays with the last skill, in the world frame.
            last = segments.pop()
            segments.append(Segment(SegmentKind.SKILL, last.start, T, last.stage))
        else:
            segments.append(Segment(SegmentKind.MOTION, cursor, T))
    return Segmentation(segments, notes)


def segments_from_boundaries(boundaries: list[int], num_frames: int) -> list[Segment]:
    """Manual override: DemoGen-style start frames of alternating segments.

    ``[0, 5, 39, 46]`` means motion from 0, skill from 5, motion from 39,
    skill from 46 to the end. Raises ValueError naming the problem.
    """
    b = [int(x) for x in boundaries]
    if not b or b[0] != 0:
        raise ValueError(f"boundaries must start at frame 0, got {b}")
    if any(y <= x for x, y in zip(b, b[1:], strict=False)):
        raise ValueError(f"boundaries must be strictly increasing, got {b}")
    if b[-1] >= num_frames:
        raise ValueError(f"boundary {b[-1]} is beyond the episode's {num_frames} frames")
    stops = b[1:] + [num_frames]
    out = []
    for i, (a, z) in enumerate(zip(b, stops, strict=True)):
        kind = SegmentKind.MOTION if i % 2 == 0 else SegmentKind.SKILL
        out.append(Segment(kind, a, z, i // 2 if kind == SegmentKind.SKILL else None))
    return out
