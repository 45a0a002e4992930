"""The words of an augmentation, defined once: segment kinds, refusal reasons, parse anchors, motion
planners, where an output's robot points came from, the checks of a source's own dock, the
contract's point labels and the written datasets' compression level.

StrEnum members compare and serialise as their plain strings, so reports, requests, CLI choices and
the service's schema all carry the same words. Only the standard library is imported here: the CLI's
parser and the API read these names without the method's dependencies.
"""

from __future__ import annotations

from enum import StrEnum

#: Blosc zstd level of written datasets' chunks. Level 1: six times faster to encode than level 3 for ~6%
#: more bytes on point clouds (measured on flower: 4.9 vs 30 ms per 100 frames, ratio 1.47 vs 1.57).
COMPRESSION_LEVEL = 1

#: point labels of the contract's ``data/point_label``: the scene, the robot (any link); the task's objects
#: are 2, 3, ... in the order the dataset lists them
LABEL_SCENE, LABEL_ROBOT = 0, 1


class SegmentKind(StrEnum):
    """A stretch of an episode: free motion (replanned at a new dock) or a skill (kept on the object)."""

    MOTION = "motion"
    SKILL = "skill"


class RefusalReason(StrEnum):
    """Why a dock (or placement, or a whole source episode) gave no output episode."""

    VISIBILITY = "visibility"
    REACHABILITY = "reachability"
    COLLISION = "collision"
    PLANNING = "planning"
    #: the proposals of a source episode ran out before its count was met
    BUDGET = "budget"
    SIMULATION = "simulation"
    PLACEMENT = "placement"


class Anchor(StrEnum):
    """Where a stage's skill is centred when parsing: the end effector at the gripper event, or the
    geometric centre of the stage's target object."""

    CONTACT = "contact"
    OBJECT = "object"


class Planner(StrEnum):
    """Planners of ``ompl.geometric`` that the replanning accepts (when the installed OMPL has them)."""

    RRT_CONNECT = "RRTConnect"
    RRT_STAR = "RRTstar"
    AORRTC = "AORRTC"
    RRT = "RRT"
    INFORMED_RRT_STAR = "InformedRRTstar"


class RobotPoints(StrEnum):
    """Where an output episode's robot points came from (reported per output episode)."""

    #: rendered from the robot model at the output joints, seen from the dataset's camera
    RENDERED = "rendered"
    #: each source robot point moved with its link (joints, no camera)
    LINKWISE = "linkwise"
    #: the source's robot points moved with the end effector (no joints)
    RIGID = "rigid"


class OwnDockCheck(StrEnum):
    """A check a source episode is replayed through at its own dock before any dock is proposed
    (:mod:`dockanywhere.core.docks.calibration`)."""

    #: IK of every frame, and the engine's own IK branch for the start and each skill
    REACHABILITY = "reachability"
    SELF_COLLISION = "self_collision"
    #: the arm at every frame and the base against the scene's points
    SCENE_COLLISION = "scene_collision"
    #: the whole per-dock pipeline at the source's own dock (replayed motions, steps)
    PLANNING = "planning"
    VISIBILITY = "visibility"


class CheckOutcome(StrEnum):
    """How a check went at a source episode's own dock."""

    PASSED = "passed"
    #: the source refuted the model, and the model was corrected from the source for that source
    CORRECTED = "corrected"
    #: the check refused the source and could not be corrected: it is loosened (a wider IK tolerance)
    #: or not made (visibility) for that source
    RELAXED = "relaxed"
    #: refused at the source's own dock and not correctable (a warning says why)
    FAILED = "failed"
    #: not made (visibility of a source without a camera)
    SKIPPED = "skipped"
