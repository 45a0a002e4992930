"""The augment report (``report.json``) as typed models, defined once.

The augmentation (:mod:`.augment`) builds an :class:`AugmentReport`, validation in the simulator and
the merge of a job's parts rewrite it, and the dock map, the episode viewer, the worker and the
service read it, each through these models. On disk and across processes a report travels as its JSON form,
:meth:`AugmentReport.to_json`: a field that was never set (an episode's ``placement`` when objects
stay, ``warnings``, ``simulation`` before validation) is left out rather than written as null.

Units: docks ``[x m, y m, yaw rad]`` world; frame spans ``[start, stop)``; ``*_ms`` milliseconds,
``timing`` seconds.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from .vocabulary import CheckOutcome, OwnDockCheck, RefusalReason, RobotPoints, SegmentKind

Span = tuple[int, int]
Dock = tuple[float, float, float]
#: object name -> ``[dx m, dy m, dyaw rad]`` about the object's centre
PlacementEntry = dict[str, tuple[float, float, float]]


class ReportModel(BaseModel):
    """A part of the report: unknown keys are refused, so writer and readers cannot drift apart."""

    model_config = ConfigDict(extra="forbid")

    def to_json(self) -> dict[str, Any]:
        """The JSON form (what ``report.json`` holds): plain values, fields never set left out."""
        return self.model_dump(mode="json", exclude_unset=True)


class SourceSegment(ReportModel):
    """A segment of a source episode: source frames ``[start, stop)``."""

    kind: SegmentKind
    source: Span


class OutputSegment(SourceSegment):
    """A segment of an output episode and the source frames it came from."""

    output: Span


class Visibility(ReportModel):
    """The target's visible fraction of points at the source dock and at the new one."""

    source: float
    new: float


class EpisodeChecks(ReportModel):
    """What was checked of one output episode: visibility (a score, or why it was skipped) and,
    after ``validate: sim``, the frame its task first succeeded."""

    visibility: Visibility | str
    simulation: str | None = None


class EpisodeReport(ReportModel):
    """One output episode, in output order."""

    source_episode: int
    dock: Dock
    frames: Span
    segments: list[OutputSegment]
    checks: EpisodeChecks
    robot_points: RobotPoints
    #: only when placements are on
    placement: PlacementEntry | None = None
    #: replanned end-effector path, world ``[x m, y m]`` per frame
    ee_path: list[tuple[float, float]]
    stages_ms: dict[str, float]
    wall_ms: float

    @property
    def num_frames(self) -> int:
        return self.frames[1] - self.frames[0]


class Refusal(ReportModel):
    """A dock (or one of its placements) that gave no episode; ``dock`` None: a whole source episode
    gave up (its proposals ran out, or it cannot be augmented)."""

    source_episode: int
    dock: Dock | None
    reason: RefusalReason
    detail: str
    placement: PlacementEntry | None = None


class SceneObject(ReportModel):
    name: str
    label: int
    #: world ``[x, y, z]`` m of its frame-0 points' mean
    centre: list[float]


class SourceCalibration(ReportModel):
    """A source episode replayed at its own dock before any dock was proposed
    (:mod:`.docks.calibration`): each check's outcome, the link pairs whose self-collision is not
    tested for this source, what was corrected, and the warnings (also in the report's ``warnings``)."""

    checks: dict[OwnDockCheck, CheckOutcome]
    allowed_pairs: list[tuple[str, str]]
    corrections: list[str]
    warnings: list[str]


class GroupFidelity(ReportModel):
    """One label group of an output at its source's own dock against the source's own points, over the
    measured frames: the median symmetric Chamfer (mm), the median sampling floor (mm, two samplings of
    the source's own points), their ratio, and the fraction of frames where the group is in the source
    but not in the output. None where the group had no points to compare in any measured frame."""

    chamfer_mm: float | None
    floor_mm: float | None
    ratio: float | None
    empty: float


class SourceFidelity(ReportModel):
    """How faithful each robot-points mode the source allows is at the source's own dock
    (:mod:`.augment.fidelity`): per mode, per label group (``robot``, then each object by name); the
    mode this source episode's outputs use and why."""

    frames: list[int]
    modes: dict[RobotPoints, dict[str, GroupFidelity]]
    chosen: RobotPoints
    why: str
    #: the request named the mode (else it was chosen by this measurement)
    asked: bool = False


class SourceEpisodeReport(ReportModel):
    """What parsing found in one source episode, and what it cost."""

    episode: int
    frames: int
    segments: list[SourceSegment]
    objects: list[SceneObject]
    #: the object each stage (skill) acts on, by name
    stage_targets: list[str | None]
    object_method: str
    parse_notes: list[str]
    dock: Dock
    #: absent from reports written before the source's own dock was checked
    calibration: SourceCalibration | None = None
    #: absent from reports written before fidelity was measured, and where the own dock has no actions
    fidelity: SourceFidelity | None = None
    stages_ms: dict[str, float]
    wall_ms: float
    #: the main process's wall time for this source episode (with a pool: the interval between them)
    interval_ms: float | None = None


class SimulationCounts(ReportModel):
    task: str
    replayed: int
    succeeded: int


class AugmentReport(ReportModel):
    """The report of one augmentation (or of a job's parts merged)."""

    source: str
    warnings: list[str] | None = None
    episodes: list[EpisodeReport]
    rejected: list[Refusal]
    source_episodes: list[SourceEpisodeReport]
    timing: dict[str, float]
    #: processes that augmented at once (a merge of parts leaves it out)
    workers: int | None = None
    #: how each kind of check was made
    feasibility: dict[RefusalReason, str]
    simulation: SimulationCounts | None = None
    output: str | None

    def summary(self) -> AugmentSummary:
        return AugmentSummary(
            episodes=len(self.episodes),
            frames=self.episodes[-1].frames[1] if self.episodes else 0,
            rejected=sum(1 for r in self.rejected if r.reason != RefusalReason.BUDGET),
        )

    def refusals(self, *reasons: RefusalReason) -> int:
        """How many refusals have one of ``reasons``."""
        return sum(1 for r in self.rejected if r.reason in reasons)


class AugmentSummary(ReportModel):
    """An augmentation in three numbers: output episodes, output frames, and refusals (of docks,
    placements or in simulation; a source episode's spent budget is not counted)."""

    episodes: int
    frames: int
    rejected: int


#: a report, or its JSON form
ReportLike = AugmentReport | Mapping[str, Any]


def parse_report(report: ReportLike | str | os.PathLike[str], what: str = "report") -> AugmentReport:
    """A report from its JSON form, from a ``report.json`` path, or the report itself.

    A file that is missing, not JSON or not an augment report raises FileNotFoundError or ValueError
    with one line naming ``what``, and for a wrong report the first field that is wrong.
    """
    if isinstance(report, AugmentReport):
        return report
    if not isinstance(report, Mapping):
        path = Path(report)
        try:
            report = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileNotFoundError(f"{what} {path}: no such file") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{what} {path}: not a JSON report ({e.msg} at line {e.lineno})") from None
    try:
        return AugmentReport.model_validate(report)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "the top level"
        raise ValueError(f"{what}: {where}: {err['msg']} (is it an augment report?)") from None


def nothing_accepted(rejected: Sequence[Refusal]) -> str:
    """Why an augmentation gave no episode, in one line: the refusals counted by reason, and the first
    one that is not a spent budget."""
    counts: dict[str, int] = defaultdict(int)
    for r in rejected:
        counts[r.reason] += 1
    first = next((r for r in rejected if r.reason != RefusalReason.BUDGET), rejected[0] if rejected else None)
    why = ", ".join(f"{n} {k}" for k, n in counts.items())
    detail = f"; first: {first.reason}: {first.detail}" if first else ""
    return f"no dock was accepted ({why}){detail}"
