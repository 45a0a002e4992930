"""Observation synthesis: edit the source point clouds and states for a new dock.

Per output frame i standing for source frame t (``GeneratedActions.source_frame``):
``dT_i = a'_i @ inv(a_t)`` (world, left-multiplied, see ``frames``). Robot
points and held-object points move by ``dT_i``; scene and free objects stay;
colours and the point count are kept; the end-effector state becomes
``dT_i @ o_t``; gripper columns are copied. Frames inside skill segments are
copied verbatim (their ``dT`` is the identity by construction) unless a
placement moved the skill's target object: then ``dT_i`` is that object's
motion ``M``. A moved object's points move by its ``M`` until grasped, with
the end effector while held, and by the release frame's ``dT`` after it is
put down.

Link-wise mode, when the source records joint positions: each robot point
moves with the arm link it belongs to, by ``L'_l(i) @ inv(L_l(t))`` where
``L_l`` are that link's world poses along the source and replanned joint
paths, in every frame, skills included (the base moved, so the arm stands
elsewhere even where the hand repeats the source); held objects still follow
the end effector.

Rendered mode, when the source also has a camera: the robot's points are rendered from its
model at the output joints instead (:mod:`.robot_points`), in every frame; ``robot_points``
on the result says which of rendered, linkwise or rigid an output used. A request may ask for a
less faithful mode than the source allows (:func:`robot_points_mode`): link-wise editing costs a
fraction of rendering.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from .. import frames
from ..dataset.contract import DatasetAttrs
from ..dataset.reader import Episode
from ..parsing.parse import ParsedEpisode
from ..robot import RobotModel
from ..vocabulary import LABEL_ROBOT, RobotPoints, SegmentKind
from .actions import GeneratedActions
from .point_moves import move_points, move_points_by_link, nearest_sphere_links
from .robot_points import render_robot_points

#: the robot-points modes from the least to the most faithful
FIDELITY = (RobotPoints.RIGID, RobotPoints.LINKWISE, RobotPoints.RENDERED)


def robot_points_mode(has_joints: bool, has_camera: bool, requested: RobotPoints | None = None) -> RobotPoints:
    """The robot-points mode of an output: the most faithful the source allows (rendered with joint
    positions and a camera, link-wise with joint positions, rigid otherwise), or ``requested`` when
    the source allows it. ValueError names what the source lacks for a mode it does not allow."""
    best = FIDELITY[has_joints + (has_joints and has_camera)]
    if requested is None:
        return best
    if FIDELITY.index(requested) > FIDELITY.index(best):
        lacks = "joint positions" if not has_joints else "camera"
        allowed = ", ".join(m.value for m in FIDELITY[: FIDELITY.index(best) + 1])
        raise ValueError(f"robot_points {requested.value!r}: the source has no {lacks} (it allows {allowed})")
    return requested


@dataclass
class SyntheticEpisode:
    """Arrays ready for the writer: point_cloud ``(T', N, C) float32`` world;
    state ``(T', Ds) float32``; action ``(T', Da) float32`` absolute world;
    point_label ``(T', N) uint8``; joint_pos ``(T', dof) float32`` rad or None (in rendered mode a
    frame holds its observed joints once rendered, the planned ones until then)."""

    point_cloud: np.ndarray
    state: np.ndarray
    action: np.ndarray
    point_label: np.ndarray
    joint_pos: np.ndarray | None
    robot_points: RobotPoints = RobotPoints.RIGID
    #: seconds spent rendering so far, by part: ``observed_joints``, ``zbuffer``, ``sampling``
    render_s: dict[str, float] = field(default_factory=dict)
    #: renders the robot's points of the given frames in place (rendered mode, until ``render``)
    _render: Callable[[np.ndarray], None] | None = field(default=None, repr=False)
    _unrendered: np.ndarray | None = field(default=None, repr=False)

    def render(self, frames: Iterable[int] | None = None) -> None:
        """Render the robot's points of ``frames`` (every frame left when None) that are not yet.

        A frame's points do not depend on the others, so a check that needs a few frames can
        refuse an output before the rest are paid for."""
        if self._render is None or self._unrendered is None:
            return
        want = self._unrendered.copy() if frames is None else np.isin(np.arange(len(self._unrendered)), list(frames))
        todo = np.flatnonzero(want & self._unrendered)
        if len(todo):
            self._render(todo)
            self._unrendered[todo] = False
        if not self._unrendered.any():  # done: drop the robot model, the episode may be pickled
            self._render = self._unrendered = None


class ArmLinks:
    """A source episode's arm as the link-wise edit needs it, found once (on first use) and shared
    by the episode's docks, since every output frame repeats a source frame.

    episode: the source ``dataset.Episode`` (with joint positions); parsed: its parse; robot at
    ``source_dock`` ``(3,)``.
    """

    def __init__(self, robot, episode, parsed: ParsedEpisode, source_dock) -> None:
        self.robot, self.episode, self.parsed, self.source_dock = robot, episode, parsed, source_dock

    @functools.cached_property
    def _joints(self) -> np.ndarray:
        return np.asarray(self.episode.joint_pos, dtype=np.float64)

    @functools.cached_property
    def point_links(self) -> np.ndarray:
        """``(T, N) int16`` the link of each arm point (-1: not an arm point): the link of its
        nearest collision sphere at the recorded joints."""
        from ..robot.collision import CollisionChecker

        masks = self.parsed.masks
        arm = masks.moving & (masks.labels == LABEL_ROBOT)
        checker = CollisionChecker(self.robot, self.source_dock)
        spheres = checker.spheres
        centres = checker.sphere_centers(self._joints)
        return nearest_sphere_links(self.episode.point_cloud, arm, centres, spheres.radius, spheres.link)

    @functools.cached_property
    def links_inverse(self) -> np.ndarray:
        """``(T, L, 4, 4)`` the inverse world poses of the links at the recorded joints."""
        return frames.invert(self.robot.link_poses(self._joints, self.source_dock))


class ObservedJoints:
    """The arm as the new observations show it, solved into ``out`` ``(T', dof)`` rad (the planned
    joints until then): per frame, the configuration nearest the previous frame's that reaches the
    new end-effector *state* ``new_ee`` ``(T', 4, 4)`` world, from ``q0`` ``(dof,)`` (the recorded
    joints of the first output frame, which the carried start keeps).

    The state is where the arm was (it lags the commanded target), so it is the pose to solve for.
    Following it frame by frame without a pull towards a neutral posture is what the simulator's
    pose controller does from the arm's current joints, so the elbow drifts as the replayed arm's
    does (seeding each frame with the recorded joints of its source frame instead put the dataset's
    arm 2.5-3.4 deg from the replayed one on StackCube). Call with the frames needed: the chain is
    solved up to the last of them once; frames without a solution keep the planned joints.
    """

    def __init__(self, robot, new_ee: np.ndarray, dock, q0: np.ndarray, out: np.ndarray) -> None:
        self.robot, self.new_ee, self.dock, self.out = robot, new_ee, dock, out
        self._q = np.asarray(q0, dtype=np.float64)
        self._next = 0

    def __call__(self, frames: np.ndarray) -> None:
        last = int(np.max(frames)) if len(frames) else -1
        if last < self._next:
            return
        qs, ok = self.robot.track_path(self.new_ee[self._next : last + 1], self.dock, self._q)
        solved = np.flatnonzero(ok)
        self.out[self._next + solved] = qs[solved]
        if len(solved):
            self._q = qs[solved[-1]]
        self._next = last + 1


def _observe_and_render(
    observe, render, joints: np.ndarray, joints_out: np.ndarray, times: dict[str, float], frames: np.ndarray
) -> None:
    """Solve the observed joints of ``frames`` ``(F,) int`` into ``joints`` ``(T', dof) float64`` rad
    and ``joints_out`` (its float32 copy, the episode's), then render those frames' robot points:
    a check that needs a few frames refuses an output before the rest are solved and rendered.
    Seconds are added to ``times`` by part (see ``SyntheticEpisode.render_s``)."""
    t0 = time.perf_counter()
    observe(frames)
    times["observed_joints"] = times.get("observed_joints", 0.0) + time.perf_counter() - t0
    joints_out[frames] = joints[frames]
    render(frames, times=times)


def _object_paths(
    parsed: ParsedEpisode, src: np.ndarray, dT: np.ndarray, fixed: np.ndarray, object_motion: np.ndarray
) -> np.ndarray:
    """World motion of each object's resting points per output frame, ``(K, T', 4, 4)``.

    src ``(T',)`` source frame per output frame; dT ``(T', 4, 4)`` the edit per frame; fixed
    ``(T',) bool`` frames copied verbatim; object_motion ``(K, 4, 4)`` the placement. An object
    sits where the placement put it until grasped, follows the gripper while held and stays where
    the new gripper released it.
    """
    out = np.repeat(object_motion[:, None], len(src), axis=1)
    for a, b, k in parsed.held:
        if k is None:
            continue
        idx = np.nonzero((src >= a) & (src < b))[0]
        if not len(idx):
            continue
        out[k, idx] = np.where(fixed[idx, None, None], np.eye(4), dT[idx])
        out[k, idx[-1] + 1 :] = np.eye(4) if fixed[idx[-1]] else dT[idx[-1]]
    return out


def _verbatim_frames(gen: GeneratedActions, moved_skills: frozenset[int]) -> np.ndarray:
    """``(T',) bool`` the output frames that repeat their source frame verbatim: those of skill
    segments, unless a placement moved the skill's object (its source start is in ``moved_skills``)."""
    fixed = np.zeros(len(gen.source_frame), dtype=bool)
    for seg in gen.segments:
        if seg.kind == SegmentKind.SKILL:
            fixed[seg.output[0] : seg.output[1]] = seg.source[0] not in moved_skills
    return fixed


def _move_by_link(
    pc: np.ndarray, moving: np.ndarray, dT: np.ndarray, arm_links: ArmLinks, src: np.ndarray, observed: ObservedJoints
) -> None:
    """Link-wise mode: move each arm point of ``pc`` ``(T', N, C)`` with its link, the other
    ``moving`` ``(T', N) bool`` points (held objects) by the hand's ``dT`` ``(T', 4, 4)`` world.

    At a new dock the arm's links stand elsewhere even while the hand repeats a skill, so arm points
    move with their links in every frame (the hand's own motion is ~0 in skills). The links are posed
    at ``observed``'s joints, solved here for every frame.
    """
    links = arm_links.point_links[src]
    arm = links >= 0
    observed(np.arange(len(src)))
    move_points(pc, moving & ~arm, dT)
    link_poses = observed.robot.link_poses(observed.out, observed.dock)
    move_points_by_link(pc, links, link_poses @ arm_links.links_inverse[src])


def _move_placed_objects(
    pc: np.ndarray,
    parsed: ParsedEpisode,
    labels: np.ndarray,
    src: np.ndarray,
    dT: np.ndarray,
    fixed: np.ndarray,
    object_motion: np.ndarray,
) -> None:
    """Move the resting points of each object of ``pc`` ``(T', N, C)`` (``labels`` ``(T', N)``)
    along its path under the placement ``object_motion`` ``(K, 4, 4)`` world (:func:`_object_paths`)."""
    paths = _object_paths(parsed, src, dT, fixed, object_motion)
    resting = ~parsed.masks.moving[src]
    for k, lab in enumerate(parsed.objects.labels):
        if np.all(paths[k] == np.eye(4)):
            continue
        move_points(pc, resting & (labels == lab), paths[k])


def _edited_rows(
    episode, parsed: ParsedEpisode, gen: GeneratedActions, attrs, new_ee: np.ndarray, fixed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The new episode's state ``(T', Ds) float32`` (end effector at ``new_ee`` ``(T', 4, 4)`` world)
    and action ``(T', Da) float32`` (the generated poses); other columns are copied."""
    src = gen.source_frame
    state_src, src_action = episode.state[src], episode.action[src]
    # the parse decoded the source rows' rotations: the edit does not decode them again
    state = attrs.state.with_poses(state_src, new_ee, attrs.rotation, parsed.ee_poses[src, :3, :3])
    action = attrs.action.with_poses(src_action, gen.poses, attrs.rotation, parsed.action_poses[src, :3, :3])
    # Skill frames' actions and states are the source's, bit for bit (unless a placement moved the
    # skill's object); so are their points in rigid mode (in link-wise mode only the arm's points moved).
    state[fixed] = state_src[fixed]
    action[fixed] = src_action[fixed]
    return state.astype(np.float32), action.astype(np.float32)


def _robot_renderer(
    robot,
    camera,
    episode,
    pc: np.ndarray,
    labels: np.ndarray,
    crop: tuple[np.ndarray, np.ndarray] | None,
    observed: ObservedJoints,
    joint_out: np.ndarray,
    times: dict[str, float],
) -> Callable[[np.ndarray], None]:
    """Rendered mode: what renders the robot's points of the given output frames into ``pc``
    ``(T', N, C)`` (``labels`` ``(T', N)``) in place, at the joints ``observed`` solves for them
    first (copied into ``joint_out`` ``(T', dof) float32``). crop: as :class:`Synthesizer` takes it;
    times: see :func:`_observe_and_render`."""
    xyz_src = episode.point_cloud[..., :3].reshape(-1, 3)
    box = crop if crop is not None else (xyz_src.min(axis=0), xyz_src.max(axis=0))
    draw = functools.partial(render_robot_points, robot, camera, observed.out, observed.dock, pc, labels, box)
    return functools.partial(_observe_and_render, observed, draw, observed.out, joint_out, times)


@dataclass
class Synthesizer:
    """What one source episode's new observations are made from, fixed once per source episode;
    called once per output (:meth:`__call__`).

    episode: the source ``dataset.Episode``; parsed: its parse; attrs: the dataset's attributes;
    robot: the robot model (None: the source's robot points move rigidly with the end effector);
    source_dock: ``(3,)`` the source's dock ``(x m, y m, yaw rad)`` world, needed with ``robot``;
    crop: the source's crop box ``(low (3,), high (3,))`` world m for rendered robot points (None:
    the box of the source episode's points, which can be smaller: a new dock may show the arm
    where the source never had it); robot_points: the mode asked for (None: the most faithful the
    source allows, :func:`robot_points_mode`, which refuses a mode the source cannot give); arm_links:
    the source episode's :class:`ArmLinks` (link-wise mode; made here when None and needed).
    """

    episode: Episode
    parsed: ParsedEpisode
    attrs: DatasetAttrs
    robot: RobotModel | None = None
    source_dock: np.ndarray | None = None
    crop: tuple[np.ndarray, np.ndarray] | None = None
    robot_points: RobotPoints | None = None
    arm_links: ArmLinks | None = None
    #: the robot-point mode every output of this episode gets (resolved from ``robot_points``)
    mode: RobotPoints = field(init=False)

    def __post_init__(self) -> None:
        self.has_joints = self.episode.joint_pos is not None and self.robot is not None
        self.mode = robot_points_mode(self.has_joints, self.attrs.camera is not None, self.robot_points)
        if self.has_joints and self.source_dock is None:
            raise ValueError("source_dock: needed with a robot model (link-wise and rendered robot points)")
        if self.mode == RobotPoints.LINKWISE and self.arm_links is None:
            self.arm_links = ArmLinks(self.robot, self.episode, self.parsed, self.source_dock)

    def __call__(
        self,
        gen: GeneratedActions,
        dock=None,
        *,
        object_motion: np.ndarray | None = None,
        moved_skills: frozenset[int] = frozenset(),
        defer_render: bool = False,
    ) -> SyntheticEpisode:
        """The new episode's observations and actions for the generated actions ``gen`` at ``dock``
        ``(3,)`` world (needed with a robot model). object_motion: ``(K, 4, 4)`` world motion of each
        parsed object (a placement), or None when no object moves; moved_skills: source start frames
        of the skills whose poses it carried; defer_render: in rendered mode, leave the robot's points
        to :meth:`SyntheticEpisode.render`."""
        episode, parsed, mode = self.episode, self.parsed, self.mode
        src = gen.source_frame
        fixed = _verbatim_frames(gen, moved_skills)
        dT = gen.poses @ frames.invert(parsed.action_poses[src])  # (T', 4, 4)
        pc = episode.point_cloud[src]  # fancy indexing copies: the source stays untouched
        moving = parsed.masks.moving[src] & ~fixed[:, None]
        labels = parsed.masks.labels[src]
        new_ee = dT @ parsed.ee_poses[src]
        joint_pos = np.array(gen.joints, dtype=np.float64) if self.has_joints else None
        # the arm as the new observations show it, solved from the planned joints (link-wise, rendered)
        observed = None
        if joint_pos is not None:
            assert episode.joint_pos is not None  # has_joints
            observed = ObservedJoints(self.robot, new_ee, dock, episode.joint_pos[src[0]], joint_pos)
        if mode == RobotPoints.LINKWISE:
            assert observed is not None and self.arm_links is not None  # link-wise mode has joints
            _move_by_link(pc, moving, dT, self.arm_links, src, observed)
        else:
            move_points(pc, moving, dT)
        if object_motion is not None:
            _move_placed_objects(pc, parsed, labels, src, dT, fixed, object_motion)
        state, action = _edited_rows(episode, parsed, gen, self.attrs, new_ee, fixed)
        # without a robot model the planned joints are the best estimate of the observed ones
        joint_out = (
            None if episode.joint_pos is None else (gen.joints if joint_pos is None else joint_pos).astype(np.float32)
        )
        render = unrendered = None
        times: dict[str, float] = {}
        if mode == RobotPoints.RENDERED:
            assert observed is not None and joint_out is not None  # rendered mode has joints
            render = _robot_renderer(
                self.robot, self.attrs.camera, episode, pc, labels, self.crop, observed, joint_out, times
            )
            unrendered = np.ones(len(pc), dtype=bool)
        syn = SyntheticEpisode(pc, state, action, labels, joint_out, mode, times, render, unrendered)
        if not defer_render:
            syn.render()
        return syn
