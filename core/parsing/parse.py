"""Parse one source episode: segments, objects, stage targets, moving points."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import frames
from ..vocabulary import Anchor, SegmentKind
from .objects import MotionMasks, ObjectConfig, SceneObjects, find_objects, held_intervals, motion_masks
from .segments import Segment, SegmentConfig, contact_anchors, segment_trajectory, segments_from_boundaries


class ParseError(ValueError):
    """A source episode cannot be parsed; the message is one line naming why."""


@dataclass(frozen=True)
class ParseConfig:
    """Settings for parsing. boundaries: manual DemoGen-style segment starts
    (one list used for every episode) overriding the automatic segmenter."""

    segments: SegmentConfig = field(default_factory=SegmentConfig)
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    boundaries: tuple[int, ...] | None = None


@dataclass
class ParsedEpisode:
    """What the augmenter needs to know about one source episode.

    ee_poses / action_poses: ``(T, 4, 4)`` world. segments cover ``[0, T)``.
    anchors: ``(S, 3)`` stage targets, world metres; stage_objects: per stage
    the index into ``objects`` of its target (or None). held: grasp intervals
    ``(start, stop, object index or None)``. masks: per-frame point roles.
    """

    index: int
    ee_poses: np.ndarray
    action_poses: np.ndarray
    segments: list[Segment]
    anchors: np.ndarray
    stage_objects: list[int | None]
    objects: SceneObjects
    held: list[tuple[int, int, int | None]]
    masks: MotionMasks
    notes: list[str] = field(default_factory=list)

    @property
    def skills(self) -> list[Segment]:
        return [s for s in self.segments if s.kind == SegmentKind.SKILL]

    def skill_target(self, seg: Segment, points0: np.ndarray) -> int | None:
        """Index into ``objects`` of what skill ``seg`` acts on (None when unknown).

        A skill that starts with an object in the gripper places it: its target is the object,
        other than the held one, nearest where the gripper opens (the container; stage anchors can
        merge a pick and a place that lie within one threshold sphere). Any other skill targets its
        stage's object. points0: ``(N, 3)`` frame-0 points, world metres.
        """
        held = next(((b, k) for a, b, k in self.held if k is not None and a < seg.start < b), None)
        if held is not None:
            release = min(max(held[0], seg.start), seg.stop - 1)
            p = self.action_poses[release, :3, 3]
            best, best_d = None, np.inf
            for k, lab in enumerate(self.objects.labels):
                pts = points0[self.objects.labels0 == lab]
                if k != held[1] and len(pts):
                    d = float(np.min(np.linalg.norm(pts - p, axis=1)))
                    if d < best_d:
                        best, best_d = k, d
            return best
        if not self.stage_objects:
            return None
        return self.stage_objects[min(seg.stage or 0, len(self.stage_objects) - 1)]

    def summary(self) -> dict:
        return {
            "episode": self.index,
            "frames": int(len(self.ee_poses)),
            "segments": [s.to_dict() for s in self.segments],
            "objects": [
                {"name": n, "label": int(lab), "centre": np.round(c, 4).tolist()}
                for n, lab, c in zip(self.objects.names, self.objects.labels, self.objects.centres, strict=True)
            ],
            "stage_targets": [self.objects.names[k] if k is not None else None for k in self.stage_objects],
            "object_method": self.objects.method,
            "parse_notes": list(self.notes),
        }


def _step_rotation(poses: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of the step arriving at each frame, ``(T,)``."""
    R = poses[:, :3, :3]
    return np.concatenate([[0.0], frames.rotation_angles_between(R[1:], R[:-1])])


def parse_episode(episode, attrs, cfg: ParseConfig) -> ParsedEpisode:
    """Parse a ``dataset.Episode`` read with ``attrs`` (a ``DatasetAttrs``)."""
    ee = episode.ee_poses()
    act = episode.action_poses()
    grip = episode.gripper_action()
    T = episode.num_frames
    label0 = None if episode.point_label is None else episode.point_label[0]
    xyz0 = episode.point_cloud[0, :, :3].astype(np.float64)
    try:
        objects = find_objects(xyz0, ee[0, :3, 3], point_label0=label0, object_specs=attrs.objects, cfg=cfg.objects)
    except ValueError as e:
        raise ParseError(f"episode {episode.index}: {e}") from None
    seg_cfg = cfg.segments
    anchors = contact_anchors(act[:, :3, 3], grip, seg_cfg.threshold)
    stage_objects = [objects.nearest(a, xyz0) for a in anchors]
    if seg_cfg.anchor == Anchor.OBJECT:
        if any(k is None for k in stage_objects):
            raise ParseError(f"episode {episode.index}: segment anchor 'object' needs an object per stage")
        anchors = objects.centres[[k for k in stage_objects if k is not None]]
    notes: list[str] = []
    if cfg.boundaries is not None:
        try:
            segments = segments_from_boundaries(list(cfg.boundaries), T)
        except ValueError as e:
            raise ParseError(f"episode {episode.index}: {e}") from None
    else:
        split = segment_trajectory(act[:, :3, 3], _step_rotation(act), grip, anchors, seg_cfg)
        segments, notes = split.segments, split.notes
    if not any(s.kind == SegmentKind.SKILL for s in segments):
        raise ParseError(
            f"episode {episode.index}: no skill segment (the end effector never comes within "
            f"{seg_cfg.threshold} m of a target); give manual boundaries"
        )
    held = []
    for a, b in held_intervals(grip, attrs.gripper_closed):
        k = objects.nearest(act[a, :3, 3], xyz0) if a > 0 else None
        held.append((a, b, k))
    masks = motion_masks(episode.point_cloud, ee, grip, objects, held, episode.point_label, cfg.objects)
    return ParsedEpisode(episode.index, ee, act, segments, anchors, stage_objects, objects, held, masks, notes)
