"""How faithful each robot-points mode is on its own source, measured at the source's own dock.

An output at its source's own dock should reproduce the source. For each robot-points mode the
source allows, the own dock's output (the actions the calibration checked there) is compared at
:data:`FIDELITY_FRAMES` frames spread over the episode with the source frame each stands for, per
label group (the robot, each object): the symmetric Chamfer distance between the output's points
and the source's own, in mm and as a multiple of the sampling floor, the Chamfer two samplings of
the same surfaces read (:func:`sampling_floor_m`), and the fraction of frames where the group is in
the source but not in the output.

Link-wise and rigid points at the own dock are the source's own points moved by (nearly) the
identity, so they read about 0. Rendered points are drawn anew from the robot model and the
dataset's camera, so they read about the floor where the model, the camera and the crop match the
recording, and more where they do not (another robot description, another camera). Rendered is
the only mode that shows links a new dock turns into view, so a request that names no mode gets
rendered where its robot group is within :data:`RENDERED_LIMIT` x the floor and never empty, and
otherwise link-wise; the report says which and why (:func:`choose_mode`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..dataset.clouds import fps_indices
from ..neighbours import chamfer_m
from ..report import GroupFidelity, SourceFidelity
from ..synthesis.observations import FIDELITY, SyntheticEpisode
from ..vocabulary import LABEL_ROBOT, RobotPoints

#: frames measured per source episode (spread evenly, first and last included)
FIDELITY_FRAMES = 12
#: rendered robot points are the default where they read at most this multiple of the sampling floor
RENDERED_LIMIT = 1.2
#: the farthest-point half of a sample against the other half reads 2.3-2.5x what two farthest-point
#: samplings of the same dense surface read at the sample's density (planes, spheres and cylinders of
#: 64-600 points, measured on synthetic surfaces: the two halves interleave, each at half the density)
FLOOR_SCALE = 2.4
#: fewer distinct points than this in a group's frame give no floor (farthest point sampling needs 32)
MIN_FLOOR_POINTS = 32


def measured_frames(num_frames: int, count: int = FIDELITY_FRAMES) -> np.ndarray:
    """``(min(count, T),) int64`` output frames spread evenly over ``num_frames``, first and last included."""
    return np.unique(np.linspace(0, num_frames - 1, min(count, num_frames)).round().astype(np.int64))


def sampling_floor_m(points: np.ndarray) -> float:
    """What two farthest-point samplings of the surfaces behind ``points`` ``(M, 3)`` (m), each of
    ``M`` points, read as a Chamfer distance (m), estimated from ``points`` alone: the Chamfer of their
    farthest-point half against the other half, over :data:`FLOOR_SCALE`. NaN under
    :data:`MIN_FLOOR_POINTS` distinct points."""
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(p) < MIN_FLOOR_POINTS:
        return float("nan")
    half = fps_indices(p, len(p) // 2)
    rest = np.setdiff1d(np.arange(len(p)), half)
    return chamfer_m(p[half], p[rest]) / FLOOR_SCALE


def group_fidelity(
    out_xyz: np.ndarray,
    out_labels: np.ndarray,
    src_xyz: np.ndarray,
    src_labels: np.ndarray,
    label: int,
    floor: np.ndarray,
) -> GroupFidelity:
    """One label group over the measured frames: output points ``out_xyz`` ``(F, N, 3)`` world m with
    ``out_labels`` ``(F, N)`` against the source's ``src_xyz`` ``(F, N', 3)`` / ``src_labels`` ``(F, N')``,
    frame by frame, with the group's sampling floor per frame ``floor`` ``(F,)`` m (see
    :class:`~dockanywhere.core.report.GroupFidelity`)."""
    chamfer, floors, empty, present = [], [], 0, 0
    for t in range(len(out_xyz)):
        s = src_xyz[t][src_labels[t] == label]
        o = out_xyz[t][out_labels[t] == label]
        if len(s) == 0:
            continue
        present += 1
        if len(o) == 0:
            empty += 1
            continue
        chamfer.append(chamfer_m(o, s))
        floors.append(floor[t])
    c = float(np.median(chamfer)) if chamfer else None
    fl = [f for f in floors if np.isfinite(f)]
    f = float(np.median(fl)) if fl else None
    ratio = None if c is None or f is None or f <= 0 else round(c / f, 3)
    return GroupFidelity(
        chamfer_mm=None if c is None else round(c * 1000, 3),
        floor_mm=None if f is None else round(f * 1000, 3),
        ratio=ratio,
        empty=round(empty / present, 4) if present else 0.0,
    )


class OwnDockReference:
    """The source's side of every mode's comparison, taken once per source episode: its points
    ``src_xyz`` ``(T, N, 3)`` world m and labels ``src_labels`` ``(T, N)`` at the source frames
    (``source_frame`` ``(T',)``) of the measured output ``frames``, the label groups (the robot, then
    ``objects``: name -> label) and each group's sampling floor per measured frame."""

    def __init__(
        self,
        src_xyz: np.ndarray,
        src_labels: np.ndarray,
        source_frame: np.ndarray,
        frames: np.ndarray,
        objects: Mapping[str, int],
    ) -> None:
        self.frames = frames
        self.xyz, self.labels = src_xyz[source_frame[frames]], src_labels[source_frame[frames]]
        self.groups = {"robot": LABEL_ROBOT, **objects}
        self.floors = {
            g: np.array([sampling_floor_m(x[lab == label]) for x, lab in zip(self.xyz, self.labels, strict=True)])
            for g, label in self.groups.items()
        }

    def compare(self, syn: SyntheticEpisode) -> dict[str, GroupFidelity]:
        """Every group of one mode's own-dock output ``syn`` at the measured frames; renders those of a
        rendered output that are not yet."""
        syn.render(self.frames)
        out_xyz, out_labels = syn.point_cloud[self.frames, :, :3], syn.point_label[self.frames]
        return {
            g: group_fidelity(out_xyz, out_labels, self.xyz, self.labels, label, self.floors[g])
            for g, label in self.groups.items()
        }


def choose_mode(
    modes: Mapping[RobotPoints, Mapping[str, GroupFidelity]], requested: RobotPoints | None
) -> tuple[RobotPoints, str]:
    """The mode a source episode's outputs use, and why: ``requested`` when given, else the most faithful
    of the measured ``modes`` (those the source allows): rendered within :data:`RENDERED_LIMIT` x the
    floor and never empty, else link-wise, else rigid."""
    if requested is not None:
        return requested, f"{requested.value}: asked for"
    best = max(modes, key=FIDELITY.index)
    if best != RobotPoints.RENDERED:
        return best, f"{best.value}: the most faithful mode the source allows"
    robot = modes[RobotPoints.RENDERED]["robot"]
    if robot.ratio is not None and robot.ratio <= RENDERED_LIMIT and robot.empty == 0:
        return best, (
            f"rendered: its robot points read {robot.ratio:.2f}x the sampling floor at the source's own dock "
            f"(limit {RENDERED_LIMIT}x)"
        )
    if robot.ratio is None:
        seen = "no robot point to compare"
    elif robot.empty:
        seen = f"no robot point in {robot.empty:.0%} of the frames where the source has some"
    else:
        seen = f"robot points {robot.ratio:.2f}x the sampling floor (limit {RENDERED_LIMIT}x)"
    return RobotPoints.LINKWISE, (
        f"linkwise: rendered gives {seen} at the source's own dock, so the robot description, camera or crop "
        "does not match this source; link-wise moves the source's own points with their links"
    )


def source_fidelity(
    frames: np.ndarray, modes: Mapping[RobotPoints, dict[str, GroupFidelity]], requested: RobotPoints | None
) -> SourceFidelity:
    """The report's ``fidelity`` block of one source episode from its measured ``modes``."""
    chosen, why = choose_mode(modes, requested)
    return SourceFidelity(
        frames=[int(f) for f in frames], modes=dict(modes), chosen=chosen, why=why, asked=requested is not None
    )


def fidelity_warning(fidelity: SourceFidelity) -> str | None:
    """A warning line where the measurement chose a less faithful mode than the source allows."""
    best = max(fidelity.modes, key=FIDELITY.index)
    if fidelity.asked or fidelity.chosen == best:
        return None
    return f"robot points {fidelity.why}"
