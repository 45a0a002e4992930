"""The source's own dock, a test the engine runs on itself.

A demonstration happened where it was recorded, so it cannot be infeasible there. Before any dock
is proposed, each source episode is replayed at its own dock with its own poses through the
checks a dock must pass: IK of every frame, the arm's self-collision and its collision with the
scene at every frame, the base's footprint, and the engine's own IK for the start and each skill
(what every other dock starts from). Where a check refuses the source, the model is what is wrong,
and it is corrected from the source, for that source only:

* joints: the recorded ones where the source has them; otherwise, segment by segment, the
  engine's own IK branch, or, where that branch is unreachable or in self-collision, the branch
  among several seeds that is reachable and collision-free (fewest failing frames) and nearest
  the previous frame (:func:`source_joints`);
* reachability: frames the model cannot reach even so relax the IK tolerance of the source to
  what it needs at its own dock (``TOL_FACTOR`` times the largest error);
* self-collision: link pairs whose spheres overlap in the source's own frames are allowed for the
  source, as MoveIt learns its allowed-collision matrix from sampled poses: the fitted spheres are
  coarser than the links;
* scene collision: the points the arm sweeps through at its own dock, or the base stands on, are
  the robot seen apart from its cluster or noise, never obstacles: they leave the source's scene;
* the engine's IK: a skill whose default branch fails at the source's dock where the source's
  own joints pass is seeded from those joints at every dock (and the start takes the source's).

Each correction that changes what other docks see is one warning line naming the check and the
pair or frame (a branch chosen only for the source's own frames is listed, not warned about). The
pipeline then runs the source's own dock through every per-dock check, visibility included,
replaying the source (:meth:`Calibration.at_own_dock`): a check that still refuses it is relaxed
for that source, or, where it cannot be, named in a warning; one wrong model never silently
refuses a whole source.

Frames: docks ``(x m, y m, yaw rad)`` world; poses ``(4, 4)`` world; joints rad.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .. import frames
from ..parsing.parse import ParsedEpisode
from ..robot import CollisionChecker, RobotModel, SceneObstacles
from ..robot.collision import points_in_spheres
from ..synthesis.actions import IK_TOL, SourceFit, skill_track
from ..synthesis.contacts import skill_labels, target_labels
from ..vocabulary import CheckOutcome, OwnDockCheck, RefusalReason, SegmentKind
from .feasibility import Infeasible

#: a relaxed IK tolerance over the largest error the source needs at its own dock
TOL_FACTOR = 1.5
#: the check of a source's own dock that a per-dock refusal reason belongs to
CHECK_OF: dict[RefusalReason, OwnDockCheck] = {
    RefusalReason.REACHABILITY: OwnDockCheck.REACHABILITY,
    RefusalReason.COLLISION: OwnDockCheck.SCENE_COLLISION,
    RefusalReason.PLANNING: OwnDockCheck.PLANNING,
    RefusalReason.VISIBILITY: OwnDockCheck.VISIBILITY,
}


@dataclass(frozen=True)
class CalibrationConfig:
    """margin: the pipeline's collision margin (m); voxel: its scene voxel (m); seeds: random IK
    seeds tried for another branch where a segment's own fails; seed: their generator's seed."""

    margin: float = -0.01
    voxel: float = 0.01
    seeds: int = 12
    seed: int = 0

    def __post_init__(self) -> None:
        if self.seeds < 0 or self.voxel < 0:
            raise ValueError(f"calibration: seeds and voxel must be >= 0, got {self.seeds}, {self.voxel}")


@dataclass(frozen=True)
class Calibration:
    """What the source's own dock found for one source episode.

    checks: each :class:`OwnDockCheck`'s outcome; allowed_pairs: link-name pairs ``(a, b)`` whose
    self-collision is not tested for this source; corrections and warnings: one line each (the
    warnings go to the report's ``warnings``); fit: the IK every dock of this source uses (its
    ``joints`` ``(T, dof)`` rad are the source's own at its dock); keep: ``(M,) bool`` over the
    source's obstacle points before voxelising, False where dropped (None: none dropped).
    """

    episode: int
    checks: Mapping[OwnDockCheck, CheckOutcome]
    allowed_pairs: tuple[tuple[str, str], ...] = ()
    corrections: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    fit: SourceFit = field(default_factory=SourceFit)
    keep: np.ndarray | None = None

    def __post_init__(self) -> None:
        checks = {OwnDockCheck(k): CheckOutcome(v) for k, v in self.checks.items()}
        missing = [c.value for c in OwnDockCheck if c not in checks]
        if missing:
            raise ValueError(f"calibration: no outcome for {', '.join(missing)}")
        object.__setattr__(self, "checks", checks)
        for pair in self.allowed_pairs:
            if len(pair) != 2 or not all(isinstance(n, str) and n for n in pair):
                raise ValueError(f"calibration: an allowed pair is two link names, got {pair!r}")
        if self.keep is not None and (np.asarray(self.keep).dtype != bool or np.ndim(self.keep) != 1):
            raise ValueError("calibration: keep must be a (M,) bool mask")

    def relaxed(self, check: OwnDockCheck) -> bool:
        return self.checks[check] == CheckOutcome.RELAXED

    def at_own_dock(self, refusal: Infeasible | None, has_camera: bool) -> Calibration:
        """This calibration completed by the source's own dock run through every per-dock check
        (``refusal``: why it was refused, None when accepted). A visibility refusal relaxes that
        check for the source; any other is a model mismatch left standing, named in a warning."""
        checks = dict(self.checks)
        checks[OwnDockCheck.PLANNING] = CheckOutcome.PASSED
        checks[OwnDockCheck.VISIBILITY] = CheckOutcome.PASSED if has_camera else CheckOutcome.SKIPPED
        warnings = list(self.warnings)
        if refusal is not None:
            check = CHECK_OF.get(refusal.reason, OwnDockCheck.PLANNING)
            relax = check == OwnDockCheck.VISIBILITY
            checks[check] = CheckOutcome.RELAXED if relax else CheckOutcome.FAILED
            then = "the check is not made for this source" if relax else "docks of this source may be refused for it"
            warnings.append(f"{check}: the source's own dock is refused ({refusal.detail}): {then}")
        return Calibration(
            self.episode, checks, self.allowed_pairs, self.corrections, tuple(warnings), self.fit, self.keep
        )

    def report(self) -> dict:
        """The report's form (``report.SourceCalibration``)."""
        return {
            "checks": {k.value: v.value for k, v in self.checks.items()},
            "allowed_pairs": [list(p) for p in self.allowed_pairs],
            "corrections": list(self.corrections),
            "warnings": list(self.warnings),
        }


@dataclass
class _Notes:
    """What a calibration found so far: outcome per check, corrections and warnings."""

    checks: dict[OwnDockCheck, CheckOutcome] = field(
        default_factory=lambda: dict.fromkeys(OwnDockCheck, CheckOutcome.PASSED)
    )
    corrections: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def correct(self, check: OwnDockCheck, correction: str, warning: str | None = None) -> None:
        """Record a correction; ``warning``: the line for the report when it changes what other docks
        see (a branch chosen only for the source's own frames does not)."""
        if self.checks[check] == CheckOutcome.PASSED:
            self.checks[check] = CheckOutcome.CORRECTED
        self.corrections.append(correction)
        if warning is not None:
            self.warnings.append(f"{check}: {warning}")


def _seg_frames(seg) -> slice:
    return slice(seg.start, seg.stop)


def _branch(robot, poses, dock, prev, free, rng, n_seeds, tol) -> tuple[np.ndarray, np.ndarray, int]:
    """The IK track of ``poses`` ``(L, 4, 4)`` from several seeds (``prev`` ``(dof,)``, the neutral
    posture, ``n_seeds`` random) with the fewest unreachable or self-colliding frames, then the
    first configuration nearest ``prev``: joints ``(L, dof)``, ``ok`` ``(L,)`` and its failing count."""
    seeds = [prev, robot.neutral, *rng.uniform(robot.lower, robot.upper, (n_seeds, robot.dof))]
    best = None
    for s in seeds:
        q, ok = robot.ik_trajectory(poses, dock, s, pos_tol=tol[0], rot_tol=tol[1])
        bad = int((~ok | ~free.valid_batch(q)).sum())
        key = (bad, float(np.abs(q[0] - prev).max()))
        if best is None or key < best[0]:
            best = (key, q, ok)
    assert best is not None  # two seeds at least
    return best[1], best[2], best[0][0]


def source_joints(
    robot: RobotModel,
    parsed: ParsedEpisode,
    joint_pos: np.ndarray | None,
    dock,
    free: CollisionChecker,
    cfg: CalibrationConfig,
    tol: tuple[float, float] = IK_TOL,
) -> tuple[np.ndarray, np.ndarray, dict[int, tuple[OwnDockCheck, str]]]:
    """The source's own configuration per frame at its own ``dock``.

    Recorded ``joint_pos`` ``(T, dof)`` where given. Otherwise each segment takes the engine's own IK
    (the start from ``neutral``, a skill from the previous skill's last configuration, a motion on
    from the previous frame), or, where that has unreachable or self-colliding frames (``free``: a
    checker without scene), the best of several seeds' branches (:func:`_branch`). Returns joints
    ``(T, dof)`` rad, ``ok`` ``(T,)`` bool (reached within ``tol``) and, per segment start that took
    another branch, the check its own failed and why.
    """
    if joint_pos is not None:
        q = np.clip(np.asarray(joint_pos, dtype=np.float64), robot.lower, robot.upper)
        return q, np.ones(len(q), dtype=bool), {}
    P = parsed.action_poses
    q_all, ok_all = np.empty((len(P), robot.dof)), np.zeros(len(P), dtype=bool)
    rng = np.random.default_rng([cfg.seed, parsed.index])
    start = robot.ik(P[0], dock, robot.neutral, pos_tol=tol[0], rot_tol=tol[1]).q
    skill_prev, prev = start, start
    branches: dict[int, tuple[OwnDockCheck, str]] = {}
    for seg in parsed.segments:
        poses = P[_seg_frames(seg)]
        if seg.kind == SegmentKind.SKILL:
            q, ok, _ = skill_track(robot, poses, dock, skill_prev, tol)
        else:
            q, ok = robot.ik_trajectory(poses, dock, prev, pos_tol=tol[0], rot_tol=tol[1])
        valid = free.valid_batch(q)
        if not (ok & valid).all():
            alt, alt_ok, alt_bad = _branch(robot, poses, dock, prev, free, rng, cfg.seeds, tol)
            if alt_bad < int((~ok | ~valid).sum()):
                t = int(np.flatnonzero(~ok | ~valid)[0])
                check = OwnDockCheck.SELF_COLLISION if ok[t] else OwnDockCheck.REACHABILITY
                why = free.why_invalid(q[t]) if ok[t] else "no IK solution"
                branches[seg.start] = (check, f"frame {seg.start + t}: {why}")
                q, ok = alt, alt_ok
        q_all[_seg_frames(seg)], ok_all[_seg_frames(seg)] = q, ok
        prev = q[-1]
        if seg.kind == SegmentKind.SKILL:
            skill_prev = q[-1]
    return q_all, ok_all, branches


def _residuals(robot: RobotModel, poses: np.ndarray, q: np.ndarray, dock) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (rad) error ``(F,)`` of ``fk(q)`` against ``poses`` ``(F, 4, 4)``."""
    T = robot.fk(q, dock)
    pos = np.linalg.norm(T[:, :3, 3] - poses[:, :3, 3], axis=1)
    return pos, frames.rotation_angles_between(T[:, :3, :3], poses[:, :3, :3])


def _skills_reached(robot, parsed: ParsedEpisode, dock, q: np.ndarray, tol) -> tuple[np.ndarray, np.ndarray]:
    """IK of every skill's targets from the source's own joints ``q`` ``(T, dof)`` at its first frame:
    joints ``(T, dof)`` rad (``q`` outside skills) and ``ok`` ``(T,)`` bool."""
    out, ok = q.copy(), np.ones(len(q), dtype=bool)
    for seg in parsed.skills:
        out[_seg_frames(seg)], ok[_seg_frames(seg)], _ = skill_track(
            robot, parsed.action_poses[_seg_frames(seg)], dock, q[seg.start], tol
        )
    return out, ok


def _relaxed_tol(robot, parsed, q, ok, dock, notes: _Notes) -> tuple[float, float]:
    """The IK tolerance the source needs at its own dock, for the frames ``~ok`` ``(T,)`` that its
    best IK ``q`` ``(T, dof)`` rad does not reach."""
    bad = np.flatnonzero(~ok)
    pos, rot = _residuals(robot, parsed.action_poses[bad], q[bad], dock)
    tol = (max(IK_TOL[0], TOL_FACTOR * float(pos.max())), max(IK_TOL[1], TOL_FACTOR * float(rot.max())))
    t = int(bad[np.argmax(pos / IK_TOL[0] + rot / IK_TOL[1])])
    notes.checks[OwnDockCheck.REACHABILITY] = CheckOutcome.RELAXED
    notes.correct(
        OwnDockCheck.REACHABILITY,
        f"IK tolerance {tol[0] * 1000:.1f} mm / {tol[1]:.3f} rad",
        f"frame {t} and {len(bad) - 1} more are out of the model's reach at the source's own dock (up to "
        f"{pos.max() * 1000:.1f} mm / {rot.max():.3f} rad off): the IK tolerance is relaxed to "
        f"{tol[0] * 1000:.1f} mm / {tol[1]:.3f} rad for this source",
    )
    return tol


def _allowed_pairs(free: CollisionChecker, q: np.ndarray, notes: _Notes) -> tuple[tuple[str, str], ...]:
    """The link pairs touching in the source's own frames ``q`` ``(T, dof)``."""
    pairs = []
    for c in free.self_contacts(q):
        pairs.append(c.links)
        notes.correct(
            OwnDockCheck.SELF_COLLISION,
            f"allowed pair {c.describe()}",
            f"{c.describe()} overlap {c.depth * 1000:.0f} mm at frame {c.frame}, where the source was recorded: "
            "the pair is allowed for this source (the spheres are coarser than the links)",
        )
    return tuple(pairs)


def _endpoints(parsed: ParsedEpisode, q: np.ndarray) -> np.ndarray:
    """The configurations ``generate_actions`` lets touch target objects: the start, each skill's ends."""
    return np.stack([q[0]] + [q[i] for s in parsed.skills for i in (s.start, s.stop - 1)])


def _scene_keep(robot, parsed, dock, q, xyz, labels, pairs, cfg: CalibrationConfig, notes: _Notes):
    """``(M,) bool`` over the obstacle points ``xyz`` ``(M, 3)`` world (labels ``(M,)``): False where
    the base stands or the arm at the source's own joints ``q`` ``(T, dof)`` sweeps (None: none)."""
    scene = SceneObstacles.from_points(xyz, voxel=cfg.voxel, labels=labels)
    checker = CollisionChecker(robot, dock, scene, margin=cfg.margin, allowed_pairs=pairs)
    grow = np.sqrt(3.0) * cfg.voxel  # a voxel's centroid within reach: all its points go
    drop = np.zeros(len(xyz), dtype=bool)
    if checker.base_in_collision():
        drop |= checker.base_overlap(xyz, grow)
        notes.correct(
            OwnDockCheck.SCENE_COLLISION,
            f"dropped {int(drop.sum())} points under the base",
            f"{int(drop.sum())} scene points lie in the base at the source's own dock: they are the robot, "
            "dropped from this source's obstacles",
        )
    checker.allow_contacts(_endpoints(parsed, q), labels=target_labels(parsed))
    sp = checker.spheres
    for seg in parsed.segments:
        spare = skill_labels(parsed, seg) if seg.kind == SegmentKind.SKILL else set()
        own = checker.without_labels(spare) if spare else checker
        hit = np.flatnonzero(~own.scene_free(q[_seg_frames(seg)]))
        if not len(hit):
            continue
        centres = checker.sphere_centers(q[seg.start + hit])[:, sp.moving]
        inside = points_in_spheres(xyz, centres, sp.radius[sp.moving] + cfg.margin + grow)
        inside &= ~np.isin(labels, list(spare))
        drop |= inside
        t = seg.start + int(hit[0])
        notes.correct(
            OwnDockCheck.SCENE_COLLISION,
            f"dropped {int(inside.sum())} points in the arm's sweep",
            f"at frame {t} and {len(hit) - 1} more the arm meets scene points at its own dock "
            f"({own.why_invalid(q[t]) or 'scene collision'}): the {int(inside.sum())} points it sweeps through "
            "are dropped from this source's obstacles",
        )
    return ~drop if drop.any() else None


def _failure(robot, poses, dock, seed, tol, own: CollisionChecker, free: CollisionChecker):
    """The engine's IK of one skill from ``seed`` and its first failing frame at the source's own dock:
    ``(joints (L, dof), None)`` when it passes, else ``(joints, (frame offset, check, why))``."""
    qs, ok, _ = skill_track(robot, poses, dock, seed, tol)
    fails = ~ok | ~own.valid_batch(qs)
    if not fails.any():
        return qs, None
    t = int(np.flatnonzero(fails)[0])
    if not ok[t]:
        return qs, (t, OwnDockCheck.REACHABILITY, "no IK solution")
    check = OwnDockCheck.SCENE_COLLISION if free.is_valid(qs[t]) else OwnDockCheck.SELF_COLLISION
    return qs, (t, check, own.why_invalid(qs[t]))


def _engine_fit(robot, parsed, joint_pos, checkers, q, tol, notes: _Notes) -> SourceFit:
    """The IK every dock uses: the engine's own (start from ``neutral``, each skill from the previous
    skill's last configuration) wherever it passes at the source's own dock, elsewhere seeded from
    the source's own joints ``q`` (T, dof). checkers: the scene's there (contacts get allowed) and
    one without scene, both with the allowed pairs."""
    checker, free = checkers
    dock, start = checker.dock, None
    if joint_pos is None:
        own = robot.ik(parsed.action_poses[0], dock, robot.neutral, pos_tol=tol[0], rot_tol=tol[1]).q
        if not np.array_equal(own, q[0]):
            start = q[0]
            notes.correct(
                OwnDockCheck.REACHABILITY,
                "the carried start configuration from the source's branch",
                "frame 0: the engine's IK branch of the start fails at the source's own dock "
                f"({checker.why_invalid(own) or 'no IK solution'}): the carried start configuration is the source's",
            )
    checker.allow_contacts(_endpoints(parsed, q), labels=target_labels(parsed))
    seeds: dict[int, np.ndarray] = {}
    prev = q[0]
    for seg in parsed.skills:
        own = checker.without_labels(skill_labels(parsed, seg))
        poses = parsed.action_poses[_seg_frames(seg)]
        qs, failed = _failure(robot, poses, dock, prev, tol, own, free)
        if failed is not None:
            t, check, why = failed
            where = f"skill {seg.start}-{seg.stop}, frame {seg.start + t}: the engine's IK branch fails at the "
            where += f"source's own dock ({why})"
            seeded, still = _failure(robot, poses, dock, q[seg.start], tol, own, free)
            if still is None:
                seeds[seg.start], qs = q[seg.start], seeded
                notes.correct(
                    check,
                    f"IK of skill {seg.start}-{seg.stop} seeded from the source's joints",
                    f"{where}: that skill's IK is seeded from the source's own joints at every dock",
                )
            else:
                notes.checks[check] = CheckOutcome.FAILED
                then = "docks of this source may be refused for it"
                notes.warnings.append(f"{check}: {where}, and from the source's own joints too: {then}")
        prev = qs[-1]
    return SourceFit(start=start, seeds=seeds, pos_tol=tol[0], rot_tol=tol[1], joints=q)


def calibrate(
    robot: RobotModel,
    parsed: ParsedEpisode,
    joint_pos: np.ndarray | None,
    dock,
    xyz: np.ndarray,
    labels: np.ndarray,
    cfg: CalibrationConfig,
) -> Calibration:
    """Replay one source episode at its own ``dock`` ``(3,)`` and correct the model where it refuses it.

    parsed: the episode's parse; joint_pos: its recorded joints ``(T, dof)`` rad or None; xyz
    ``(M, 3)`` world m and labels ``(M,)``: its obstacle points before voxelising (the pipeline's
    scene). The per-dock pipeline run at the source's own dock completes it (:meth:`Calibration.at_own_dock`).
    """
    dock = np.asarray(dock, dtype=np.float64)
    notes = _Notes()
    free = CollisionChecker(robot, dock)
    q, ok, branches = source_joints(robot, parsed, joint_pos, dock, free, cfg)
    reached = (q, ok) if joint_pos is None else _skills_reached(robot, parsed, dock, q, IK_TOL)
    tol = IK_TOL
    if not reached[1].all():
        tol = _relaxed_tol(robot, parsed, *reached, dock, notes)
        q, ok, branches = source_joints(robot, parsed, joint_pos, dock, free, cfg, tol)
    for start, (check, why) in branches.items():
        seg = next(s for s in parsed.segments if s.start == start)
        notes.correct(check, f"the source's joints in {seg.kind} {seg.start}-{seg.stop} from another IK branch ({why})")
    pairs = _allowed_pairs(free, q, notes)
    keep = _scene_keep(robot, parsed, dock, q, xyz, labels, pairs, cfg, notes)
    kept = slice(None) if keep is None else keep
    scene = SceneObstacles.from_points(xyz[kept], voxel=cfg.voxel, labels=labels[kept])
    checker = CollisionChecker(robot, dock, scene, margin=cfg.margin, allowed_pairs=pairs)
    free = CollisionChecker(robot, dock, allowed_pairs=pairs)
    fit = _engine_fit(robot, parsed, joint_pos, (checker, free), q, tol, notes)
    return Calibration(parsed.index, notes.checks, pairs, tuple(notes.corrections), tuple(notes.warnings), fit, keep)
