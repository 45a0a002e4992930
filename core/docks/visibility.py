"""The visibility check of one synthesized episode: each skill's target object, one frame before the
skill, as the fixed camera sees it past the robot at the source dock and at the new one
(:func:`.feasibility.check_visibility`), or why it is not made."""

from __future__ import annotations

import numpy as np

from ..parsing.parse import ParsedEpisode
from ..synthesis.actions import GeneratedActions
from ..synthesis.observations import SyntheticEpisode
from ..vocabulary import SegmentKind
from .feasibility import VisibilityConfig, check_visibility

#: the visibility check of a source without a camera attribute
NO_CAMERA = "skipped: the source has no camera attribute"
#: the visibility check of a source whose own dock it refused (its calibration relaxed it)
RELAXED = "relaxed: the check refused the source at its own dock"


def episode_visibility(
    camera,
    episode,
    parsed: ParsedEpisode,
    syn: SyntheticEpisode,
    gen: GeneratedActions,
    cfg: VisibilityConfig,
    *,
    relaxed: bool = False,
) -> dict | str:
    """``{"source": f, "new": f}`` for the output ``syn`` of ``gen`` from the source ``episode``, or why it
    was skipped (``camera`` None: the source has none; ``relaxed``: the source's calibration relaxed the
    check); raises ``Infeasible`` (visibility). Renders the robot of the frames it needs only."""
    if camera is None:
        return NO_CAMERA
    if relaxed:
        return RELAXED
    objs, masks = parsed.objects, parsed.masks
    syn.render(max(seg.output[0] - 1, 0) for seg in gen.segments if seg.kind == SegmentKind.SKILL)
    targets, src_occ, new_occ = [], [], []
    for seg in gen.segments:
        if seg.kind != SegmentKind.SKILL:
            continue
        o = seg.output[0]
        t = int(gen.source_frame[o])
        stage = next((s.stage for s in parsed.skills if s.start == seg.source[0]), 0) or 0
        k = parsed.stage_objects[min(stage, len(parsed.stage_objects) - 1)]
        if k is None:
            continue
        on = (masks.labels[t] == objs.labels[k]) & ~masks.moving[t]
        targets.append(syn.point_cloud[o, on, :3])  # where the placement put the object
        # the robot as it stands one frame before the skill, at the source dock and at the new
        # one (the same source frame: the arm moves between frames, a pause or not); the new
        # one by label, since a rendered robot reorders the points
        prev = max(o - 1, 0)
        sp = gen.source_frame[prev]
        src_occ.append(episode.point_cloud[sp, masks.moving[sp], :3])
        mover = np.isin(syn.point_label[prev], np.unique(masks.labels[sp][masks.moving[sp]]))
        new_occ.append(syn.point_cloud[prev, mover, :3])
    if not targets:
        return "skipped: no segmented target object"
    return check_visibility(camera, targets, src_occ, new_occ, cfg)
