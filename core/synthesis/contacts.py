"""Which scene objects the arm may touch at a new dock, and the skill frames' collision check.

The arm is meant to touch a stage's target object (that is the skill) and whatever it holds;
every other scene point is an obstacle, at every frame: the carried start configuration, the
replanned motion and the skill frames (their world poses are the source's, the arm's other
links are not).
"""

from __future__ import annotations

import numpy as np

from ..docks.feasibility import Infeasible
from ..parsing.parse import ParsedEpisode
from ..parsing.segments import Segment
from ..robot import CollisionChecker
from ..vocabulary import RefusalReason


def target_labels(parsed: ParsedEpisode) -> set[int]:
    """Point labels of every stage's target object and every held object."""
    objs = parsed.objects
    ks = [k for k in parsed.stage_objects if k is not None] + [k for _, _, k in parsed.held if k is not None]
    return {int(objs.labels[k]) for k in ks}


def skill_labels(parsed: ParsedEpisode, seg: Segment) -> set[int]:
    """Point labels the arm may touch during skill ``seg``: its stage's target and what is held in it."""
    objs = parsed.objects
    ks = []
    if seg.stage is not None and seg.stage < len(parsed.stage_objects):
        ks.append(parsed.stage_objects[seg.stage])
    ks += [k for a, b, k in parsed.held if a < seg.stop and seg.start < b]
    return {int(objs.labels[k]) for k in ks if k is not None}


def check_skill_collisions(checker: CollisionChecker, parsed: ParsedEpisode, skill_q: dict[int, np.ndarray]) -> None:
    """Raise ``Infeasible(RefusalReason.COLLISION)`` naming the first skill frame whose configuration collides.

    skill_q: skill start frame -> ``(L, dof)`` joints (rad) of that skill's frames at the checker's dock.
    """
    for seg in parsed.skills:
        q = skill_q[seg.start]
        own = checker.without_labels(skill_labels(parsed, seg))
        ok = own.valid_batch(q)
        if not ok.all():
            bad = int(np.nonzero(~ok)[0][0])
            raise Infeasible(
                RefusalReason.COLLISION,
                f"skill {seg.start}-{seg.stop}: frame {seg.start + bad} collides at this "
                f"dock ({own.why_invalid(q[bad])})",
            )
