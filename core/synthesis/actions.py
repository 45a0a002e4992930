"""Action generation for a new dock (the paper's TAMP-based transformation).

* skill segments keep their world-frame target poses, carried by the motion
  ``M`` of the skill's target object when a placement moved it (``M @ a_t``:
  the pose relative to the object is preserved); each must have an IK
  solution from the new dock (warm-started along the segment);
* motion segments are replanned in joint space (OMPL) from the previous
  skill's last configuration - or, for a leading motion, the source start
  configuration carried rigidly with the base - to the next skill's first
  configuration, then sampled so the end effector moves at uniform speed;
* gripper commands are copied by the caller (they are invariant).

Frames: all poses ``(4, 4)`` world (see ``frames``); joints in radians.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .. import frames
from ..docks.feasibility import Infeasible
from ..parsing.parse import ParsedEpisode
from ..planning import PlannerConfig, PlanningError, UniformTiming, plan_joint_path, scaled_frame_count
from ..report import OutputSegment
from ..robot import CollisionChecker, RobotModel
from ..vocabulary import RefusalReason, SegmentKind
from . import defaults as frame_defaults
from .contacts import check_skill_collisions, target_labels


@dataclass(frozen=True)
class ActionConfig:
    """scale_frames: scale each motion segment's frame count with its path length
    instead of keeping the source's; grow_frames: a motion whose frame count (the source's, or
    the scaled one) would make the end effector jump at this dock gets the fewest more frames
    that keep every step within the limit, instead of the dock being refused (a short
    approach cannot cross a large base move in its few frames); max_step_factor: largest
    end-effector step allowed, as a multiple of the source's largest step."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    scale_frames: bool = frame_defaults.SCALE_FRAMES
    grow_frames: bool = frame_defaults.GROW_FRAMES
    max_step_factor: float = frame_defaults.MAX_STEP_FACTOR

    def __post_init__(self) -> None:
        if self.max_step_factor <= 0:
            raise ValueError(f"max_step_factor must be positive, got {self.max_step_factor}")


@dataclass
class GeneratedActions:
    """poses ``(T', 4, 4)`` world targets; joints ``(T', dof)`` rad; source_frame
    ``(T',) int`` the source frame each output frame stands for (skills map
    one to one; a motion frame maps into its source motion segment);
    segments: each output segment's kind, source frames and output frames (the report's type)."""

    poses: np.ndarray
    joints: np.ndarray
    source_frame: np.ndarray
    segments: list[OutputSegment]


#: the engine's IK tolerance (position m, rotation rad), where a calibration did not relax it
IK_TOL = (1e-3, 1e-2)


@dataclass(frozen=True)
class SourceFit:
    """How one source episode's IK runs at every dock, as its calibration at its own dock
    (:mod:`dockanywhere.core.docks.calibration`) set it; the default is the engine's own choice.

    start: ``(dof,)`` rad the carried start configuration (None: the recorded joints, else IK of the
    first target from ``neutral``); seeds: skill start frame -> ``(dof,)`` rad seed of that skill's
    IK at every dock (else the previous skill's last configuration); pos_tol m, rot_tol rad: the IK
    tolerance; joints: ``(T, dof)`` rad the source's own configuration per frame at its own dock, or
    None. With joints, the source's own dock (no object moved) replays the source instead of
    replanning it: the demonstration is what happened there.
    """

    start: np.ndarray | None = None
    seeds: Mapping[int, np.ndarray] = field(default_factory=dict)
    pos_tol: float = IK_TOL[0]
    rot_tol: float = IK_TOL[1]
    joints: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (self.pos_tol > 0 and self.rot_tol > 0):
            raise ValueError(f"IK tolerance must be positive, got {self.pos_tol}, {self.rot_tol}")
        if self.joints is not None and np.asarray(self.joints).ndim != 2:
            raise ValueError(f"joints: expected (T, dof), got shape {np.shape(self.joints)}")
        dof = None if self.joints is None else np.shape(self.joints)[1]
        for name, q in [("start", self.start), *((f"seed {k}", v) for k, v in self.seeds.items())]:
            if q is not None and (np.ndim(q) != 1 or (dof is not None and len(q) != dof)):
                raise ValueError(f"{name}: expected a (dof,) configuration, got shape {np.shape(q)}")

    @property
    def tol(self) -> tuple[float, float]:
        return self.pos_tol, self.rot_tol

    def replays(self, source_dock, dock) -> bool:
        """True at the source's own dock when the source's joints are known."""
        return self.joints is not None and bool(np.array_equal(np.asarray(source_dock), np.asarray(dock)))


def _ik_start(
    robot: RobotModel, parsed: ParsedEpisode, source_dock, dock, joint_pos, tol: tuple[float, float] = IK_TOL
) -> np.ndarray:
    """Configuration for the carried start pose (same joints as the source, rigidly carried)."""
    if joint_pos is not None:
        return np.asarray(joint_pos[0], dtype=np.float64)
    res = robot.ik(parsed.action_poses[0], source_dock, robot.neutral, pos_tol=tol[0], rot_tol=tol[1])
    if not res.ok:
        D = frames.dock_displacement(source_dock, dock)
        res = robot.ik(D @ parsed.action_poses[0], dock, robot.neutral, pos_tol=tol[0], rot_tol=tol[1])
    if not res.ok:
        raise Infeasible(
            RefusalReason.REACHABILITY, f"start pose has no IK solution (off by {res.pos_err * 1000:.1f} mm)"
        )
    return res.q


def skill_track(
    robot: RobotModel, poses: np.ndarray, dock, seed: np.ndarray, tol: tuple[float, float] = IK_TOL
) -> tuple[np.ndarray, np.ndarray, float]:
    """The engine's IK of one skill's ``poses`` ``(L, 4, 4)`` world at ``dock``: the first frame from
    ``seed`` ``(dof,)`` rad (random restarts if that fails), the rest warm-started along the skill.
    Returns joints ``(L, dof)`` rad, ``ok`` ``(L,)`` bool and the first frame's position error (m)."""
    first = robot.ik(poses[0], dock, seed, pos_tol=tol[0], rot_tol=tol[1])
    if not first.ok:
        return np.repeat(first.q[None], len(poses), axis=0), np.zeros(len(poses), dtype=bool), first.pos_err
    q, ok = robot.ik_trajectory(poses, dock, first.q, pos_tol=tol[0], rot_tol=tol[1])
    return q, ok, first.pos_err


def _skill_joints(
    robot: RobotModel, poses: np.ndarray, dock, q_prev: np.ndarray, seg, tol: tuple[float, float] = IK_TOL
) -> np.ndarray:
    q, ok, first_err = skill_track(robot, poses, dock, q_prev, tol)
    if not ok[0]:
        raise Infeasible(
            RefusalReason.REACHABILITY,
            f"skill {seg.start}-{seg.stop}: frame {seg.start} has no IK solution "
            f"from this dock (off by {first_err * 1000:.0f} mm)",
        )
    if not ok.all():
        bad = seg.start + int(np.nonzero(~ok)[0][0])
        raise Infeasible(
            RefusalReason.REACHABILITY, f"skill {seg.start}-{seg.stop}: frame {bad} has no IK solution from this dock"
        )
    return q


def _configurations(robot, parsed, source_dock, dock, joint_pos, fit: SourceFit, skill_poses, replay: bool):
    """The carried start configuration ``(dof,)`` and each skill's joints ``{start: (L, dof)}`` rad at
    ``dock``: the source's own where it is replayed, else IK as ``fit`` says (raises reachability)."""
    if replay:
        q = np.asarray(fit.joints, dtype=np.float64)
        return q[0], {seg.start: q[seg.start : seg.stop] for seg in parsed.skills}
    q_start = fit.start if fit.start is not None else _ik_start(robot, parsed, source_dock, dock, joint_pos, fit.tol)
    skill_q, q_prev = {}, q_start
    for seg in parsed.skills:
        seed = fit.seeds.get(seg.start, q_prev)
        skill_q[seg.start] = _skill_joints(robot, skill_poses(seg), dock, seed, seg, fit.tol)
        q_prev = skill_q[seg.start][-1]
    return q_start, skill_q


def generate_actions(
    parsed: ParsedEpisode,
    robot: RobotModel,
    checker: CollisionChecker,
    source_dock: np.ndarray,
    dock: np.ndarray,
    cfg: ActionConfig,
    joint_pos: np.ndarray | None = None,
    skill_motion: dict[int, np.ndarray] | None = None,
    fit: SourceFit | None = None,
) -> GeneratedActions:
    """Replan one parsed episode for ``dock``; raises ``Infeasible`` with its reason.

    skill_motion: per skill segment (keyed by its source start frame) the world motion ``(4, 4)``
    of its target object; its poses become ``M @ a_t``. Missing keys (or None): the object stays.
    A motion held to its source frame count (neither ``scale_frames`` nor ``grow_frames``) that
    cannot cover its way in them without a step ``check_steps`` refuses is refused before planning
    is paid for (after reachability and collision, so that a dock keeps the reason that comes first).
    fit: the source episode's calibrated IK (:class:`SourceFit`; None: the engine's defaults); at
    the source's own dock with no object moved, its ``joints`` replay the source, every check made.
    """
    skill_motion = skill_motion or {}
    fit = fit or SourceFit()

    def skill_poses(seg) -> np.ndarray:
        src = parsed.action_poses[seg.start : seg.stop]
        M = skill_motion.get(seg.start)
        return src if M is None else M @ src

    if checker.base_in_collision():
        raise Infeasible(
            RefusalReason.COLLISION, "the base at this dock overlaps scene points (dock inside an obstacle)"
        )
    replay = fit.replays(source_dock, dock) and not skill_motion
    q_start, skill_q = _configurations(robot, parsed, source_dock, dock, joint_pos, fit, skill_poses, replay)
    endpoints = [q_start] + [q[0] for q in skill_q.values()] + [q[-1] for q in skill_q.values()]
    checker.allow_contacts(endpoints, labels=target_labels(parsed))
    if not checker.is_valid(q_start):
        raise Infeasible(
            RefusalReason.COLLISION,
            f"the carried start configuration collides at this dock ({checker.why_invalid(q_start)})",
        )
    check_skill_collisions(checker, parsed, skill_q)
    if replay:
        assert fit.joints is not None  # replays() says so
        return _replayed(parsed, checker, np.asarray(fit.joints, dtype=np.float64))
    return _assembled(parsed, robot, checker, source_dock, dock, cfg, skill_motion, skill_poses, q_start, skill_q)


def _replayed(parsed: ParsedEpisode, checker: CollisionChecker, joints: np.ndarray) -> GeneratedActions:
    """The source itself at its own dock: its targets and ``joints`` ``(T, dof)`` rad, every motion
    frame checked as a planned one would be; raises ``Infeasible`` naming a colliding frame."""
    segs = []
    for seg in parsed.segments:
        if seg.kind == SegmentKind.MOTION:
            ok = checker.valid_batch(joints[seg.start : seg.stop])
            if not ok.all():
                bad = seg.start + int(np.flatnonzero(~ok)[0])
                raise Infeasible(
                    RefusalReason.COLLISION,
                    f"motion {seg.start}-{seg.stop}: frame {bad} collides at the source's own dock "
                    f"({checker.why_invalid(joints[bad])})",
                )
        segs.append(OutputSegment(kind=seg.kind, source=(seg.start, seg.stop), output=(seg.start, seg.stop)))
    frames_ = np.arange(len(parsed.action_poses))
    return GeneratedActions(parsed.action_poses.copy(), joints.copy(), frames_, segs)


def _assembled(
    parsed, robot, checker, source_dock, dock, cfg: ActionConfig, skill_motion, skill_poses, q_start, skill_q
) -> GeneratedActions:
    """The episode at ``dock``: skills at their (checked) joints ``skill_q``, motions replanned
    between them from ``q_start`` (see :func:`generate_actions`)."""
    segs = parsed.segments
    # the largest state step allowed (m), as check_steps reckons it
    limit = cfg.max_step_factor * float(
        np.linalg.norm(np.diff(parsed.ee_poses[:, :3, 3], axis=0), axis=1).max(initial=0)
    )
    carry = frames.dock_displacement(source_dock, dock)
    # the carried start state: the recorded joints, whose pose is the state, not the commanded action
    start_state = frames.transform_points(carry, parsed.ee_poses[:1, :3, 3])[0]
    if not (cfg.scale_frames or cfg.grow_frames):  # each motion keeps its source frame count
        _check_motion_reach(parsed, start_state, limit, cfg.max_step_factor, skill_motion)
    # the source's action -> observed-state offset per frame: the output state is the new action
    # times the offset of the source frame it stands for
    offsets = frames.invert(parsed.action_poses) @ parsed.ee_poses
    poses, joints, src_frames, out_segs = [], [], [], []
    cursor, q_prev = 0, q_start
    for i, seg in enumerate(segs):
        if seg.kind == SegmentKind.SKILL:
            q = skill_q[seg.start]
            poses.append(skill_poses(seg))
            src_frames.append(np.arange(seg.start, seg.stop))
        else:
            nxt = segs[i + 1] if i + 1 < len(segs) else None
            if nxt is None:  # the parser never ends on motion; a manual split might
                raise Infeasible(
                    RefusalReason.PLANNING, f"motion {seg.start}-{seg.stop} has no following skill to plan towards"
                )
            q_goal = skill_q[nxt.start][0]
            ends = StateEnds(
                before=(poses[-1][-1] @ offsets[src_frames[-1][-1]])[:3, 3] if poses else None,
                after=(skill_poses(nxt)[0] @ offsets[nxt.start])[:3, 3],
                offsets=offsets,
                limit=limit,
                avoid=_misaligned_count(segs, i, cursor),
                first=None if i else start_state,
            )
            q = _plan(robot, checker, parsed, seg, q_prev, q_goal, dock, include_start=(i == 0), cfg=cfg, ends=ends)
            poses.append(robot.fk(q, dock))
            src_frames.append(motion_source_frames(seg, len(q)))
        joints.append(q)
        out_segs.append(OutputSegment(kind=seg.kind, source=(seg.start, seg.stop), output=(cursor, cursor + len(q))))
        cursor += len(q)
        q_prev = q[-1]
    path = np.concatenate(poses)
    if segs[0].kind == SegmentKind.MOTION:
        # exactly the carried start pose, not its IK solution's FK (within IK tolerance)
        path[0] = carry @ parsed.action_poses[0]
    return GeneratedActions(path, np.concatenate(joints), np.concatenate(src_frames), out_segs)


def _check_motion_reach(
    parsed: ParsedEpisode, start: np.ndarray, limit: float, factor: float, skill_motion: dict[int, np.ndarray]
) -> None:
    """Refuse, before planning, a dock where some motion segment cannot cover the way
    between the states it joins in its frames without a step ``check_steps`` refuses.

    A motion joins the carried start (or the previous skill's last state) to the next skill's
    first state, all fixed by the dock and the skills' motions alone (``skill_motion``: per skill's
    source start frame, its world motion ``(4, 4)``; a skill's state is ``M @ o_t``). Its steps sum
    to at least the straight distance, so the largest is at least that over their count: over the
    limit, every plan is refused after paying for it. start: the carried start state ``(3,)`` world
    m; limit: the largest state step allowed (m), ``factor`` times the source's largest.
    """
    segs = parsed.segments
    ee = parsed.ee_poses[:, :3, 3]

    def state(frame: int, seg) -> np.ndarray:
        M = skill_motion.get(seg.start)
        return ee[frame] if M is None else frames.transform_points(M, ee[frame][None])[0]

    for i, seg in enumerate(segs):
        nxt = segs[i + 1] if i + 1 < len(segs) else None
        if seg.kind != SegmentKind.MOTION or nxt is None or nxt.kind != SegmentKind.SKILL:
            continue
        if i == 0:  # the start is carried with the base; the motion's frames include it
            a, steps = start, seg.length
        elif segs[i - 1].kind == SegmentKind.SKILL:
            a, steps = state(segs[i - 1].stop - 1, segs[i - 1]), seg.length + 1
        else:
            continue
        gap = float(np.linalg.norm(state(nxt.start, nxt) - a))
        if gap > (limit + 1e-6) * steps:
            raise Infeasible(
                RefusalReason.PLANNING,
                f"end effector would jump at least {gap / steps * 1000:.0f} mm a frame in motion "
                f"{seg.start}-{seg.stop}: {steps} steps for {gap * 1000:.0f} mm (limit {factor:g} x the "
                f"source's largest step, {limit / factor * 1000:.0f} mm)",
            )


def _misaligned_count(segs, i: int, cursor: int) -> int | None:
    """The frame count that would give the last motion ``segs[i]`` an output exactly as long as the
    source while earlier motions changed length (output frame ``cursor`` is source frame
    ``segs[i].start`` only when none did). An output of the source's length reads as frame-aligned
    with it (the contract's checks compare such an output's gripper commands frame by frame), so a
    misaligned one of that length is avoided; None when it cannot arise."""
    if any(s.kind == SegmentKind.MOTION for s in segs[i + 1 :]) or cursor == segs[i].start:
        return None
    return segs[-1].stop - segs[0].start - cursor - sum(s.length for s in segs[i + 1 :])


def motion_source_frames(seg, n: int) -> np.ndarray:
    """``(n,) int64`` the source frame each of a replanned motion's ``n`` output frames stands for."""
    return np.round(np.linspace(seg.start, seg.stop - 1, n)).astype(np.int64)


@dataclass(frozen=True)
class StateEnds:
    """What a motion's output states must join: the state positions ``(3,)`` world m of the output
    frame before it (None for a leading motion) and of the next skill's first frame; offsets
    ``(T, 4, 4)`` the source's action-to-state transform per frame; limit: the largest state step
    allowed (m)."""

    before: np.ndarray | None
    after: np.ndarray
    offsets: np.ndarray
    limit: float
    #: a frame count not to give this motion (see :func:`_misaligned_count`)
    avoid: int | None = None
    #: a leading motion's first state ``(3,)`` world m: the source's, carried with the base (its
    #: joints are the recorded ones, whose pose is the state, not the commanded action)
    first: np.ndarray | None = None

    def largest_step(self, robot: RobotModel, dock, seg, q: np.ndarray) -> float:
        """The largest state step (m) from ``before`` through the motion ``q`` ``(n, dof)`` to ``after``."""
        pos = (robot.fk(q, dock) @ self.offsets[motion_source_frames(seg, len(q))])[:, :3, 3]
        if self.first is not None and len(pos):
            pos[0] = self.first
        chain = np.vstack([pos if self.before is None else np.vstack([self.before, pos]), self.after])
        return float(np.linalg.norm(np.diff(chain, axis=0), axis=1).max(initial=0.0))


def _plan(
    robot, checker, parsed, seg, q_a, q_b, dock, *, include_start: bool, cfg: ActionConfig, ends: StateEnds
) -> np.ndarray:
    """The motion's ``(n, dof)`` joints: planned once, sampled at uniform end-effector speed.

    With ``scale_frames`` the frame count follows the path's length, but a motion is never sped up
    so far that its state jumps: the state carries the source's tracking lag frame by frame (the
    offset of the source frame each output frame stands for), and squeezing a motion skips source
    frames, so where the source's lag changed quickly (a stepwise expert stopping) the skipped
    change lands in one output step. The count then grows towards the source's until every step is
    within ``ends.limit``; the source's count reproduces the source's lag sequence. Past it (a base
    move longer than the source's approach), ``grow_frames`` grows the count further.
    """
    try:
        timing = UniformTiming(plan_joint_path(checker, q_a, q_b, cfg.planner), robot, dock)
    except PlanningError as e:
        reason = RefusalReason.COLLISION if e.reason == RefusalReason.COLLISION else RefusalReason.PLANNING
        raise Infeasible(reason, f"motion {seg.start}-{seg.stop}: {e.detail}") from None
    if not cfg.scale_frames:
        q = timing.sample(seg.length, include_start=include_start)
        return _grown(robot, dock, seg, timing, q, include_start, ends) if cfg.grow_frames else q
    src = parsed.action_poses[max(seg.start - 1, 0) : seg.stop + 1]
    n = scaled_frame_count(timing.dense, robot, dock, seg.length, float(frames.pose_step_lengths(src).sum()))
    counts = [m for m in range(n, max(n, seg.length) + 1) if m != ends.avoid] or [n + 1]
    for m in counts:
        q = timing.sample(m, include_start=include_start)
        if ends.largest_step(robot, dock, seg, q) <= ends.limit + 1e-6:
            return q
    return _grown(robot, dock, seg, timing, q, include_start, ends) if cfg.grow_frames else q


#: frame counts tried by ``_grown`` before it leaves the refusal to ``check_steps``
_GROW_TRIES = 12
#: the most frames ``_grown`` gives a motion, as a multiple of the count it was given: a step that
#: no count fixes (the path starts off the state it must join) is left to ``check_steps`` to refuse
_GROW_MAX = 20


def _grown(robot, dock, seg, timing: UniformTiming, q: np.ndarray, include_start: bool, ends: StateEnds) -> np.ndarray:
    """``q`` ``(n, dof)``, the motion at the count it was given (its source's, or the scaled one),
    when its state steps are within ``ends.limit``; else the same path at the fewest more frames that are.

    The path is sampled at uniform end-effector speed, so its steps shrink about as its frame count
    grows: each try scales the count by the largest step over the limit (at least one more frame),
    and a count that passes is then lowered while one fewer frame passes too. After ``_GROW_TRIES``,
    or at ``_GROW_MAX`` times the count it was given, the last try is returned and ``check_steps``
    refuses the dock.
    """

    def step(q: np.ndarray) -> float:
        return ends.largest_step(robot, dock, seg, q)

    over = step(q)
    if over <= ends.limit + 1e-6:
        return q
    start = m = len(q)
    for _ in range(_GROW_TRIES):
        if m >= _GROW_MAX * start:
            break
        m = min(_GROW_MAX * start, max(m + 1, int(np.ceil(m * over / ends.limit))))
        q = timing.sample(m, include_start=include_start)
        over = step(q)
        if over <= ends.limit + 1e-6 and m != ends.avoid:
            while m - 1 > start and m - 1 != ends.avoid:
                fewer = timing.sample(m - 1, include_start=include_start)
                if step(fewer) > ends.limit + 1e-6:
                    break
                m, q = m - 1, fewer
            return q
    return q


def check_steps(new_positions: np.ndarray, source_positions: np.ndarray, factor: float) -> None:
    """Refuse trajectories whose end effector jumps.

    new_positions ``(T', 3)`` and source_positions ``(T, 3)`` world metres (state).
    """
    src = np.linalg.norm(np.diff(source_positions, axis=0), axis=1).max(initial=0.0)
    new = np.linalg.norm(np.diff(new_positions, axis=0), axis=1)
    if len(new) and new.max() > factor * src + 1e-6:
        t = int(np.argmax(new))
        raise Infeasible(
            RefusalReason.PLANNING,
            f"end effector would jump {new.max() * 1000:.0f} mm at output frame {t + 1} "
            f"(limit {factor:g} x the source's largest step, {src * 1000:.0f} mm)",
        )


__all__ = [
    "IK_TOL",
    "ActionConfig",
    "GeneratedActions",
    "SourceFit",
    "StateEnds",
    "check_steps",
    "generate_actions",
    "motion_source_frames",
    "skill_track",
]
