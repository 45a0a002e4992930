"""Joint-space motion planning (OMPL 2.0) and end-effector-uniform retiming.

Paths are ``(K, dof) float64`` joint waypoints in radians (``RobotModel.joint_names`` order);
consecutive waypoints of a returned path differ by at most ``PlannerConfig.resolution`` rad in
every joint, and every waypoint was checked with ``CollisionChecker.valid_batch``.

OMPL is seeded with ``ompl.util.RNG.setSeed(cfg.seed + 1)`` (OMPL reads 0 as "random") right
before each planner is built, which makes the result a function of the inputs and the seed
(unless the time limit is hit).
The RNG seed and log level are process-global in OMPL: do not plan from several threads.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import frames
from ..robot.collision import CollisionChecker
from ..robot.model import RobotModel
from ..vocabulary import Planner, RefusalReason

#: Planners of ``ompl.geometric`` that :class:`PlannerConfig` accepts (when the module has them).
PLANNERS = tuple(Planner)
#: metres of end-effector motion counted per radian of end-effector rotation in retiming
ROT_WEIGHT_M_PER_RAD = 0.1
# A straight joint-space path is kept when its end-effector path is at most this
# many times the straight-line distance (+1 cm); otherwise the Cartesian line is tried.
CHORD_SLACK = 1.3


class PlanningError(RuntimeError):
    """No valid path: ``reason`` is collision (start/goal/base invalid) or planning."""

    def __init__(self, reason: RefusalReason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """planner: name in :data:`PLANNERS`; time_limit_s: OMPL solve time (s; optimizing planners
    use all of it); simplify: shorten the OMPL path with ``PathSimplifier.ropeShortcutPath``
    (``simplifyMax``'s B-spline smoothing costs ~5x more checks); resolution: largest joint step
    (rad) between checked states; seed: OMPL RNG seed."""

    planner: str = Planner.RRT_CONNECT
    time_limit_s: float = 0.5
    simplify: bool = True
    resolution: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        import ompl.geometric as og

        if self.planner not in PLANNERS or not hasattr(og, self.planner):
            have = [p for p in PLANNERS if hasattr(og, p)]
            raise ValueError(f"unknown planner {self.planner!r} (available: {', '.join(have)})")
        if not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s!r}")
        if not (math.isfinite(self.resolution) and 0 < self.resolution <= 0.5):
            raise ValueError(f"resolution must be in (0, 0.5] rad, got {self.resolution!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")


def densify(path, resolution: float) -> np.ndarray:
    """Insert joint-space points so no joint moves more than ``resolution`` rad per step.

    path: (K, dof) rad. Returns (K', dof) float64 that keeps every input waypoint exactly."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return path.copy()
    steps = np.maximum(1, np.ceil(np.abs(np.diff(path, axis=0)).max(axis=1) / resolution)).astype(np.int64)
    seg = np.repeat(np.arange(len(steps)), steps)  # the segment of each inserted point
    n = steps[seg]
    k = np.arange(len(seg)) - np.repeat(np.cumsum(steps) - steps, steps) + 1  # 1..n along its segment
    a = path[seg]
    out = np.concatenate([path[:1], a + (k / n)[:, None] * (path[seg + 1] - a)])
    out[np.cumsum(steps)] = path[1:]  # exact waypoints (no rounding drift)
    return out


def _check_endpoints(checker: CollisionChecker, q_start: np.ndarray, q_goal: np.ndarray) -> None:
    if checker.base_in_collision():
        raise PlanningError(RefusalReason.COLLISION, "the robot base at this dock is inside scene points")
    ok = checker.valid_batch(np.stack([q_start, q_goal]))
    for name, q, good in (("start", q_start, ok[0]), ("goal", q_goal, ok[1])):
        if not good:
            raise PlanningError(RefusalReason.COLLISION, f"{name} configuration is invalid: {checker.why_invalid(q)}")


def plan_joint_path(checker: CollisionChecker, q_start, q_goal, cfg: PlannerConfig | None = None) -> np.ndarray:
    """Collision-free joint path from ``q_start`` to ``q_goal`` ((dof,) rad each).

    Tries the straight joint-space segment first, then the straight Cartesian line
    (:func:`cartesian_path`), keeping the one with the shorter end-effector path;
    when both collide it plans with OMPL. Returns a
    (K, dof) float64 path with ``path[0] == q_start`` and ``path[-1] == q_goal`` exactly.
    Raises :class:`PlanningError`.
    """
    cfg = cfg or PlannerConfig()
    dof = checker.model.dof
    q_start = np.asarray(q_start, dtype=np.float64).reshape(dof)
    q_goal = np.asarray(q_goal, dtype=np.float64).reshape(dof)
    _check_endpoints(checker, q_start, q_goal)
    direct = densify(np.stack([q_start, q_goal]), cfg.resolution)
    model, dock = checker.model, checker.dock
    chord = float(np.linalg.norm(model.fk(q_goal, dock)[:3, 3] - model.fk(q_start, dock)[:3, 3]))
    candidates = []
    if checker.valid_batch(direct).all():
        # a joint-space line can swing the hand far off the chord; keep it only when it does not
        if ee_path_length(direct, model, dock) <= CHORD_SLACK * chord + 0.01:
            return direct
        candidates.append(direct)
    line = cartesian_path(checker, q_start, q_goal, cfg)
    if line is not None:
        candidates.append(line)
    if candidates:
        return min(candidates, key=lambda p: ee_path_length(p, model, dock))
    path = densify(_ompl_solve(checker, q_start, q_goal, cfg), cfg.resolution)
    path[0], path[-1] = q_start, q_goal
    if not checker.valid_batch(path).all():
        raise PlanningError(RefusalReason.PLANNING, "the OMPL path failed dense re-verification")
    return path


def cartesian_path(
    checker: CollisionChecker,
    q_start,
    q_goal,
    cfg: PlannerConfig,
    step_m: float = 0.01,
    step_rad: float = 0.05,
    max_joint_step: float = 0.2,
    line_tol_m: float = 0.01,
) -> np.ndarray | None:
    """The end effector on a straight line (and a slerp of its rotation) from
    ``fk(q_start)`` to ``fk(q_goal)``, by IK warm-started along it; None when IK
    fails, the hand leaves the line by more than ``line_tol_m``, the arm would change
    branch (a joint step over ``max_joint_step`` rad) or the path collides.
    Returns (K, dof) float64 rad, densified to ``cfg.resolution``.
    """
    from scipy.spatial.transform import Rotation, Slerp

    model, dock = checker.model, checker.dock
    Ta, Tb = model.fk(q_start, dock), model.fk(q_goal, dock)
    dist = float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3]))
    angle = float(frames.rotation_angles_between(Ta[:3, :3], Tb[:3, :3]))
    k = max(2, math.ceil(max(dist / step_m, angle / step_rad)))
    s = np.linspace(0.0, 1.0, k + 1)[1:-1]
    poses = np.repeat(np.eye(4)[None], len(s), axis=0)
    poses[:, :3, 3] = Ta[:3, 3] + s[:, None] * (Tb[:3, 3] - Ta[:3, 3])
    poses[:, :3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([Ta[:3, :3], Tb[:3, :3]])))(s).as_matrix()
    qs, ok = model.ik_trajectory(poses, dock, q_start)
    if not ok.all():
        return None
    # A redundant arm drifts in its null space along the line and arrives beside q_goal:
    # spread the remaining gap over the path (null-space motion barely moves the hand),
    # then make sure the hand still follows the line.
    qs = qs + s[:, None] * (q_goal - qs[-1])[None]
    off = model.fk(qs, dock)[:, :3, 3] - poses[:, :3, 3]
    if np.linalg.norm(off, axis=1).max() > line_tol_m:
        return None
    path = np.concatenate([q_start[None], qs, q_goal[None]])
    if np.abs(np.diff(path, axis=0)).max() > max_joint_step:
        return None
    path = densify(path, cfg.resolution)
    return path if checker.valid_batch(path).all() else None


def _make_motion_validator(ob, si, checker: CollisionChecker, resolution: float, dof: int):
    """An OMPL MotionValidator that checks a whole edge with one ``valid_batch`` call."""

    class BatchMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2, *_):  # noqa: N802 (OMPL's name)
            a = np.array([s1[i] for i in range(dof)])
            b = np.array([s2[i] for i in range(dof)])
            return bool(checker.valid_batch(densify(np.stack([a, b]), resolution)[1:]).all())

    return BatchMotionValidator(si)


def _ompl_solve(checker: CollisionChecker, q_start, q_goal, cfg: PlannerConfig) -> np.ndarray:
    """Waypoints (K, dof) of an OMPL solution, or PlanningError("planning")."""
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(cfg.seed + 1)  # OMPL treats seed 0 as "random"
    model, dof = checker.model, checker.model.dof
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for i in range(dof):
        bounds.setLow(i, float(model.lower[i]))
        bounds.setHigh(i, float(model.upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    ss.setStateValidityChecker(lambda s: checker.is_valid([s[i] for i in range(dof)]))
    validator = _make_motion_validator(ob, si, checker, cfg.resolution, dof)
    si.setMotionValidator(validator)
    start, goal = space.allocState(), space.allocState()
    for i in range(dof):
        start[i], goal[i] = float(q_start[i]), float(q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    ss.setPlanner(getattr(og, cfg.planner)(si))
    ss.solve(cfg.time_limit_s)
    if not ss.haveExactSolutionPath():
        raise PlanningError(RefusalReason.PLANNING, f"{cfg.planner} found no path within {cfg.time_limit_s} s")
    path = ss.getSolutionPath()
    if cfg.simplify:
        og.PathSimplifier(si).ropeShortcutPath(path)
    return np.array([[path.getState(k)[i] for i in range(dof)] for k in range(path.getStateCount())])


def _ee_arclength(path: np.ndarray, model: RobotModel, dock, rot_weight: float) -> np.ndarray:
    """(K,) cumulative EE path length (m + rot_weight * rad) along ``path`` (K, dof)."""
    T = model.fk(path, dock)
    step = frames.pose_step_lengths(T)
    if rot_weight:
        step = step + rot_weight * frames.rotation_angles_between(T[:-1, :3, :3], T[1:, :3, :3])
    return np.concatenate([[0.0], np.cumsum(step)])


class UniformTiming:
    """A joint path parametrised by its end-effector arc length, to be sampled at any frame count.

    The parameter s in [0, 1] is the cumulative EE translation (m) plus ``ROT_WEIGHT_M_PER_RAD`` x
    rotation (rad), from FK on the path densified to 0.01 rad (joint-space length when the EE does
    not move). Computed once per path: trying several frame counts costs only the interpolation.
    """

    def __init__(self, path, model: RobotModel, dock) -> None:
        self.dense = densify(np.asarray(path, dtype=np.float64), 0.01)
        s = _ee_arclength(self.dense, model, dock, ROT_WEIGHT_M_PER_RAD)
        if s[-1] < 1e-9:
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.dense, axis=0), axis=1))])
        self.s = s

    def sample(self, n_frames: int, *, include_start: bool) -> np.ndarray:
        """Frames at s_i = i / n_frames (include_start) or (i + 1) / (n_frames + 1) (i = 0..n_frames-1):
        the goal is never included. Returns (n_frames, dof) float64 rad."""
        if n_frames < 0:
            raise ValueError(f"n_frames must be >= 0, got {n_frames}")
        dense, s = self.dense, self.s
        if n_frames == 0:
            return np.zeros((0, dense.shape[1]))
        if s[-1] < 1e-12:
            return np.repeat(dense[:1], n_frames, axis=0)
        i = np.arange(n_frames)
        targets = s[-1] * (i / n_frames if include_start else (i + 1) / (n_frames + 1))
        idx = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(s) - 2)
        w = ((targets - s[idx]) / np.maximum(s[idx + 1] - s[idx], 1e-15))[:, None]
        return dense[idx] + np.clip(w, 0.0, 1.0) * (dense[idx + 1] - dense[idx])


def retime_uniform(path, model: RobotModel, dock, n_frames: int, *, include_start: bool) -> np.ndarray:
    """Sample ``path`` (K, dof) rad so that the end effector moves at uniform speed (see
    :class:`UniformTiming`). Returns (n_frames, dof) float64 rad."""
    return UniformTiming(path, model, dock).sample(n_frames, include_start=include_start)


def ee_path_length(path, model: RobotModel, dock) -> float:
    """End-effector translation length (m) along a joint path (K, dof) rad at ``dock`` (3,)."""
    return float(_ee_arclength(densify(path, 0.01), model, dock, 0.0)[-1])


def scaled_frame_count(
    path,
    model: RobotModel,
    dock,
    source_frames: int,
    source_length_m: float,
    *,
    min_frames: int = 1,
    max_frames: int | None = None,
) -> int:
    """Frame count of a motion segment scaled with its EE translation length.

    round(source_frames * length(path) / source_length_m), clipped to [min_frames, max_frames]
    (max default 4 x source_frames); source_frames when source_length_m is ~0."""
    if source_length_m <= 1e-6:
        n = source_frames
    else:
        n = round(source_frames * ee_path_length(path, model, dock) / source_length_m)
    hi = max_frames if max_frames is not None else max(min_frames, 4 * source_frames)
    return int(min(max(n, min_frames), hi))


def plan_segment(
    checker: CollisionChecker, q_start, q_goal, n_frames: int, *, include_start: bool, cfg: PlannerConfig | None = None
) -> np.ndarray:
    """Plan from q_start to q_goal ((dof,) rad) and retime: (n_frames, dof) float64 rad."""
    path = plan_joint_path(checker, q_start, q_goal, cfg)
    return retime_uniform(path, checker.model, checker.dock, n_frames, include_start=include_start)
