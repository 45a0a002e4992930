"""Scripted experts: world-frame TCP waypoints computed from the task's object poses.

No motion planner (mplib segfaults under numpy 2): each task is a generator of
:class:`Waypoint` s. A generator runs up to its next ``yield`` only when the previous waypoint
has been fully commanded, so later waypoints are computed from the scene *as it is then*
(e.g. where the cube sits in the gripper after the grasp). :class:`ScriptedExpert`
interpolates between waypoints (bounded translation and rotation per 20 Hz control step)
and emits one world-frame TCP target plus gripper command per step.

Grasps point the TCP z axis down (``R = Rz(psi) @ Rx(pi)``) with ``psi`` the object's yaw
modulo its symmetry, taken nearest the TCP's current yaw (keeps joint 7 in range at any dock).
Gripper values are the contract's: -1 open, +1 closed.

Three approach styles (:data:`STYLES`), so the engine is tried on demonstrations it was
not tuned on: ``stepwise`` (turn in place, level transport, vertical descent: how the
DemoGen samples were teleoperated), ``continuous`` (one move that descends, turns and
translates at once, straight to 5 cm above the grasp) and ``teleop`` (stepwise with
hand-like jitter on every step and pauses while transporting).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from dockanywhere.core import frames
from dockanywhere.core.tasks import task_spec
from scipy.spatial.transform import Rotation, Slerp

from .envs import _np, base_pose, object_pose, tcp_pose

OPEN, CLOSED = -1.0, 1.0
STEPWISE, CONTINUOUS, TELEOP = "stepwise", "continuous", "teleop"
STYLES = (STEPWISE, CONTINUOUS, TELEOP)


@dataclass
class Waypoint:
    """A TCP target: pose ``(4, 4)`` world (m), gripper (contract value), ``step`` max metres and
    ``rot_step`` max radians per control step on the way there, ``hold`` extra steps once there."""

    pose: np.ndarray
    gripper: float
    step: float = 0.012
    rot_step: float = 0.06
    hold: int = 0


def interpolate(start: np.ndarray, wp: Waypoint) -> list[np.ndarray]:
    """Targets ``(4, 4)`` from ``start`` (excluded) to ``wp.pose`` (included), then ``wp.hold`` repeats."""
    p0, p1 = start[:3, 3], wp.pose[:3, 3]
    angle = float(frames.rotation_angles_between(start[:3, :3], wp.pose[:3, :3]))
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / wp.step)), int(np.ceil(angle / wp.rot_step)), 1)
    s = np.arange(1, n + 1) / n
    rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], wp.pose[:3, :3]])))(s).as_matrix()
    poses = frames.pose_matrix(p0 + s[:, None] * (p1 - p0), rots)
    return list(poses) + [wp.pose] * wp.hold


def down(yaw: float) -> np.ndarray:
    """``(3, 3)``: TCP approach (z) pointing down, TCP x axis at ``yaw`` about world z."""
    return Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])


def yaw_of(R: np.ndarray) -> float:
    """Yaw (rad) of the x axis of ``R`` ``(3, 3)`` in the world ground plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def nearest_yaw(yaw: float, reference: float, period: float) -> float:
    """``yaw + k * period`` closest to ``reference``."""
    return float(reference + frames.wrap_angle((yaw - reference) * 2 * np.pi / period) * period / (2 * np.pi))


def at(p, R) -> np.ndarray:
    return frames.pose_matrix(np.asarray(p, dtype=np.float64), R)


class Scene:
    """Read-only view of the simulated scene for the experts (world frame, float64)."""

    def __init__(self, env, style: str = STEPWISE) -> None:
        self.env = env
        self.u = env.unwrapped
        self.style = style

    def tcp(self) -> np.ndarray:
        return tcp_pose(self.env)

    def base(self) -> np.ndarray:
        return base_pose(self.env)

    def pose(self, name: str) -> np.ndarray:
        return object_pose(self.env, name)

    def pos(self, name: str) -> np.ndarray:
        return self.pose(name)[:3, 3]

    def grasp_yaw(self, name: str, period: float = np.pi / 2) -> float:
        return nearest_yaw(yaw_of(self.pose(name)[:3, :3]), yaw_of(self.tcp()[:3, :3]), period)

    def attr_pos(self, attr: str) -> np.ndarray:
        return _np(getattr(self.u, attr).pose.p)[0]


Plan = Iterator[Waypoint]


def approach(s: Scene, target: np.ndarray, R: np.ndarray, grip: float = OPEN, clearance: float = 0.14) -> Plan:
    """Teleoperator-style approach to above ``target`` ``(3,)``: turn in place, rise if needed,
    then a level transport at least ``clearance`` m above the target.

    Turning in place and level transport are what core's segmenter counts as free-space
    motion; the descent that follows is the skill (:mod:`dockanywhere.core.parsing.segments`).
    The continuous style goes in one move to 5 cm above ``target``, turning on the way.
    """
    p = s.tcp()[:3, 3]
    if s.style == CONTINUOUS:
        yield Waypoint(at(target + [0, 0, 0.05], R), grip, step=0.01, rot_step=0.04)
        return
    yield Waypoint(at(p, R), grip)
    z = max(p[2], target[2] + clearance)
    if z > p[2] + 1e-3:
        yield Waypoint(at([p[0], p[1], z], R), grip, step=0.012)
    yield Waypoint(at([target[0], target[1], z], R), grip, step=0.015)


def descend(target: np.ndarray, R: np.ndarray, grip: float = OPEN) -> Plan:
    """Straight down to ``target``, slowing over the last 5 cm."""
    yield Waypoint(at(target + [0, 0, 0.05], R), grip, step=0.012)
    yield Waypoint(at(target, R), grip, step=0.006, hold=2)


def grasp_at(s: Scene, target: np.ndarray, R: np.ndarray):
    """Approach, descend to ``target`` and close."""
    yield from approach(s, target, R)
    yield from descend(target, R)
    yield Waypoint(at(target, R), CLOSED, hold=6)


def pick_cube(s: Scene) -> Plan:
    R = down(s.grasp_yaw("cube"))
    yield from grasp_at(s, s.pos("cube"), R)
    held = s.pos("cube") - s.tcp()[:3, 3]  # where the cube sits relative to the TCP, world axes
    yield Waypoint(at(s.tcp()[:3, 3] + [0, 0, 0.05], R), CLOSED, step=0.01)
    goal = s.attr_pos("goal_site")
    yield Waypoint(at(goal - held, R), CLOSED, step=0.012, hold=4)
    yield Waypoint(at(goal - (s.pos("cube") - s.tcp()[:3, 3]), R), CLOSED, step=0.005, hold=12)


def stack_cube(s: Scene) -> Plan:
    R = down(s.grasp_yaw("cubeA"))
    yield from grasp_at(s, s.pos("cubeA"), R)
    # lift clear of the grasp (> 0.1 m) so the carry is free-space motion for the segmenter
    yield Waypoint(at(s.tcp()[:3, 3] + [0, 0, 0.13], R), CLOSED, step=0.01)
    held = s.pos("cubeA") - s.tcp()[:3, 3]
    b = s.pos("cubeB")
    z = s.tcp()[2, 3] if s.style != CONTINUOUS else b[2] + 0.043 - held[2] + 0.05
    yield Waypoint(at([b[0] - held[0], b[1] - held[1], z], R), CLOSED, step=0.015, hold=2)
    held = s.pos("cubeA") - s.tcp()[:3, 3]
    yield from descend(b + [0, 0, 0.043] - held, R, CLOSED)
    place = b + [0, 0, 0.043] - held
    yield Waypoint(at(place, R), OPEN, hold=5)
    yield Waypoint(at(place + [0, 0, 0.08], R), OPEN, step=0.01, hold=8)


def _push(s: Scene, direction: float) -> Plan:
    """Push (direction +1) or pull (-1) the cube along world x by ~0.17 m with closed fingers."""
    c = s.pos("cube")
    R = down(nearest_yaw(0.0, yaw_of(s.tcp()[:3, :3]), np.pi / 2))
    behind = np.array([c[0] - direction * (0.02 + 0.045), c[1], 0.02])
    yield Waypoint(at(s.tcp()[:3, 3], R), CLOSED, hold=4)
    yield from approach(s, behind, R, CLOSED)
    yield from descend(behind, R, CLOSED)
    yield Waypoint(at(behind + [direction * 0.19, 0, 0], R), CLOSED, step=0.006, hold=6)


def push_cube(s: Scene) -> Plan:
    yield from _push(s, 1.0)


def pull_cube(s: Scene) -> Plan:
    yield from _push(s, -1.0)


def lift_peg_upright(s: Scene) -> Plan:
    """Grasp near the end facing the robot, lift, turn the approach towards the robot so
    the peg hangs down, stand it on the table, let go, back off.

    Turning the approach away from the robot instead would need joint 6 past its limit.
    """
    half_len = float(s.u.peg_half_length)
    P = s.pose("peg")
    base = s.base()[:3, 3]
    axis = P[:3, 0] * (1.0 if np.dot(P[:2, 0], P[:2, 3] - base[:2]) >= 0 else -1.0)  # peg axis, away from base
    grip_off = half_len - 0.035
    g = P[:3, 3] - grip_off * axis
    frame = np.stack([axis, np.cross([0, 0, 1.0], axis), [0, 0, 1.0]], 1)
    R = down(nearest_yaw(yaw_of(frame), yaw_of(s.tcp()[:3, :3]), np.pi))
    yield from grasp_at(s, g, R)
    yield Waypoint(at(g + [0, 0, 0.12], R), CLOSED, step=0.01)
    # a horizontal approach is only reachable well inside the arm's reach: come closer first
    reach = g[:2] - base[:2]
    xy = base[:2] + reach * min(1.0, 0.42 / np.linalg.norm(reach))
    lift = np.array([xy[0], xy[1], half_len + grip_off + 0.09])
    yield Waypoint(at(lift, R), CLOSED, step=0.01)
    # turn about the horizontal axis perpendicular to the peg: the far part swings down
    R2 = Rotation.from_rotvec(np.pi / 2 * np.cross([0, 0, 1.0], axis)).as_matrix() @ R
    yield Waypoint(at(lift, R2), CLOSED, rot_step=0.05, hold=4)
    below = s.pos("peg") - s.tcp()[:3, 3]
    stand = np.array([lift[0], lift[1], half_len + 0.004]) - below
    yield Waypoint(at([stand[0], stand[1], stand[2] + 0.03], R2), CLOSED, step=0.008)
    yield Waypoint(at(stand, R2), CLOSED, step=0.004, hold=3)
    yield Waypoint(at(stand, R2), OPEN, hold=5)
    yield Waypoint(at(stand - 0.08 * R2[:3, 2], R2), OPEN, step=0.008, hold=8)


def peg_insertion_side(s: Scene) -> Plan:
    """Grasp the peg behind its middle, carry it in front of the hole, align, push it in."""
    u = s.u
    half_len = float(_np(u.peg_half_sizes)[0, 0])
    P = s.pose("peg")
    axis = P[:3, 0]
    R = down(nearest_yaw(yaw_of(P[:3, :3]), yaw_of(s.tcp()[:3, :3]), np.pi))
    g = P[:3, 3] - max(0.05, half_len / 2 + 0.01) * axis
    yield from grasp_at(s, g, R)
    yield Waypoint(at(g + [0, 0, 0.12], R), CLOSED, step=0.01)
    goal = frames.pose7_to_matrix(_np(u.goal_pose.raw_pose)[0])  # peg pose when inserted

    def tcp_for(peg_target: np.ndarray) -> np.ndarray:
        tcp_T_peg = frames.invert(s.tcp()) @ s.pose("peg")  # the grasp as it really is
        return peg_target @ frames.invert(tcp_T_peg)

    back = np.eye(4)
    for d, step, hold in ((0.12, 0.012, 4), (0.08, 0.006, 4), (0.08, 0.004, 4)):
        back[0, 3] = -d
        yield Waypoint(tcp_for(goal @ back), CLOSED, step=step, hold=hold)
    back[0, 3] = 0.01
    yield Waypoint(tcp_for(goal @ back), CLOSED, step=0.003, hold=6)


def expert_plan(task: str, scene: Scene) -> Plan:
    """The scripted plan of ``task`` (its registry entry names the function here) in ``scene``."""
    plan: Callable[[Scene], Plan] = globals()[task_spec(task).expert]
    return plan(scene)


class Jitter:
    """Teleop-like imperfection: a smooth random offset on every commanded pose and pauses.

    The offset is an AR(1) process (std ``sigma_m`` m, ``sigma_rad`` rad) that fades out
    over the last steps into each waypoint, so grasps and releases still land where the
    plan put them; a transport leg (step >= 12 mm) pauses ``pause`` steps with
    probability ``pause_p`` at a random point of its middle.
    """

    def __init__(
        self,
        seed: int,
        sigma_m: float = 0.002,
        sigma_rad: float = 0.02,
        pause_p: float = 0.5,
        pause: tuple[int, int] = (3, 8),
    ) -> None:
        self.rng = np.random.default_rng(seed)
        self.sigma_m, self.sigma_rad, self.pause_p, self.pause = sigma_m, sigma_rad, pause_p, pause
        self.offset = np.zeros(6)

    def leg(self, poses: list[np.ndarray], wp: Waypoint) -> list[np.ndarray]:
        """``poses`` (each ``(4, 4)`` world) of one leg towards ``wp``, jittered, maybe with a pause."""
        n = len(poses) - wp.hold
        fade = np.clip((n - 1 - np.arange(len(poses))) / 3.0, 0.0, 1.0)  # 0 from the arrival on
        out = []
        for pose, f in zip(poses, fade, strict=True):
            self.offset = (
                0.8 * self.offset + 0.6 * self.rng.normal(size=6) * np.r_[[self.sigma_m] * 3, [self.sigma_rad] * 3]
            )
            q = pose.copy()
            q[:3, 3] += f * self.offset[:3]
            q[:3, :3] = Rotation.from_rotvec(f * self.offset[3:]).as_matrix() @ pose[:3, :3]
            out.append(q)
        if wp.step >= 0.012 and n >= 6 and self.rng.random() < self.pause_p:
            k = int(self.rng.integers(n // 3, 2 * n // 3))
            out[k:k] = [out[k]] * int(self.rng.integers(*self.pause, endpoint=True))
        return out


class ScriptedExpert:
    """Emits one world TCP target and gripper command per step for the env's current episode.

    Build it right after a reset; :meth:`next` returns ``(pose (4, 4), gripper)`` and keeps
    commanding the last target once the plan is exhausted (``done`` is then True).
    style: one of :data:`STYLES`; seed drives the teleop style's jitter and pauses.
    """

    def __init__(self, env, task: str, style: str = STEPWISE, seed: int = 0) -> None:
        if style not in STYLES:
            raise ValueError(f"expert style must be one of {', '.join(STYLES)}, got {style!r}")
        self.scene = Scene(env, CONTINUOUS if style == CONTINUOUS else STEPWISE)
        self.plan = expert_plan(task, self.scene)
        self.jitter = Jitter(seed) if style == TELEOP else None
        self.queue: deque[tuple[np.ndarray, float]] = deque()
        self.target = self.scene.tcp()
        self.gripper = OPEN
        self.done = False

    def next(self) -> tuple[np.ndarray, float]:
        while not self.queue and not self.done:
            try:
                wp = next(self.plan)
            except StopIteration:
                self.done = True
                break
            poses = interpolate(self.target, wp)
            if self.jitter is not None:
                poses = self.jitter.leg(poses, wp)
            self.queue.extend((p, wp.gripper) for p in poses)
        if self.queue:
            self.target, self.gripper = self.queue.popleft()
        return self.target, self.gripper
