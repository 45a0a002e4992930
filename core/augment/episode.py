"""One source episode augmented: what every dock shares (parse, obstacles, the source's own dock),
then each proposal (a dock, and a placement of the objects) tried in turn.

A dock's steps, in :meth:`EpisodeAugmenter.try_dock`: move the objects (a placement), replan the
actions at the dock, synthesize the observations, check the target's visibility, render the rest.
Any step raises ``Infeasible`` to refuse the proposal.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import numpy as np

from .. import frames
from ..dataset import SourceDataset
from ..dataset.simulated import recorded_crop
from ..docks.calibration import Calibration, CalibrationConfig, calibrate
from ..docks.feasibility import Infeasible
from ..docks.placements import check_placement, is_identity, object_motions, placement_proposals, placement_report
from ..docks.proposals import sample_docks
from ..docks.visibility import episode_visibility
from ..parsing.parse import ParsedEpisode, parse_episode
from ..report import Refusal, SourceEpisodeReport, SourceFidelity
from ..robot import CollisionChecker, RobotModel, SceneObstacles
from ..robot.collision import points_in_spheres
from ..synthesis.actions import GeneratedActions, check_steps, generate_actions
from ..synthesis.observations import FIDELITY, Synthesizer, SyntheticEpisode, robot_points_mode
from ..timing import Timer
from ..vocabulary import OwnDockCheck, RefusalReason, SegmentKind
from .config import AugmentConfig
from .fidelity import OwnDockReference, measured_frames, source_fidelity

#: a dock is given up after this many refusals in a row for reasons of its own (not its placements'):
#: more placements would only be refused again
DOCK_REFUSALS = 3


@dataclass
class Accepted:
    """One output episode before writing."""

    source_episode: int
    dock: np.ndarray
    episode: SyntheticEpisode
    actions: GeneratedActions
    checks: dict
    stages_s: dict
    env_seed: int | None = None
    #: ``{name: (dx, dy, dyaw)}`` when placements are on, else None
    placement: dict | None = None
    #: ``(K, 4, 4)`` world motion of each attribute object (composed with the source's), or None
    object_transform: np.ndarray | None = None


#: what one proposal gives: an output episode, or why not
Result = Accepted | Refusal


@dataclass(frozen=True)
class Placed:
    """The objects of one placement: ``motions`` ``(K, 4, 4)`` world per parsed object, each moved skill's
    target-object motion by the skill's source start frame, and the obstacles moved with them."""

    motions: np.ndarray
    skill_motion: dict[int, np.ndarray]
    scene: SceneObstacles


def rounded_dock(dock) -> tuple[float, float, float]:
    """A dock ``(3,)`` as the report writes it: ``(x m, y m, yaw rad)`` to 6 decimals."""
    x, y, yaw = (round(float(v), 6) for v in dock)
    return x, y, yaw


class EpisodeAugmenter:
    """Everything about one source episode that every dock shares."""

    def __init__(self, source: SourceDataset, index: int, cfg: AugmentConfig, robot: RobotModel, timer: Timer) -> None:
        self.cfg, self.robot, self.timer, self.attrs = cfg, robot, timer, source.attrs
        timer.lap()
        with timer("read"):
            self.episode = source.episode(index)
            self.crop = recorded_crop(source.path)
        with timer("parse"):
            self.parsed: ParsedEpisode = parse_episode(self.episode, source.attrs, cfg.parse)
            self.source_dock = np.asarray(self.episode.base_pose, dtype=np.float64)
            self._scene_xyz, self._scene_labels = self._scene_points()
            self.scene = SceneObstacles.from_points(self._scene_xyz, voxel=cfg.scene_voxel, labels=self._scene_labels)
        self.index = index
        self.attr_objects = [o.name for o in source.attrs.objects]
        self.target_xy = self.parsed.anchors[0, :2]
        self.source_state_pos = self.parsed.ee_poses[:, :3, 3]
        self.synthesizer = Synthesizer(
            self.episode,
            self.parsed,
            self.attrs,
            robot=robot,
            source_dock=self.source_dock,
            crop=self.crop,
            robot_points=cfg.robot_points,
        )
        self._own: Accepted | None = None
        with timer("calibrate"):
            self.calibration = self._calibrate()
        with timer("fidelity"):
            self.fidelity = self._fidelity()
        if self.fidelity is not None and self.fidelity.chosen != self.synthesizer.mode:
            self.synthesizer = replace(self.synthesizer, robot_points=self.fidelity.chosen)
        self.setup_s = timer.lap()

    def _calibrate(self) -> Calibration:
        """The source replayed at its own dock through every check, the model corrected where it
        refuses the source (:mod:`..docks.calibration`), then that dock through ``try_dock``."""
        cfg = CalibrationConfig(margin=self.cfg.collision_margin, voxel=self.cfg.scene_voxel)
        xyz, labels, dock = self._scene_xyz, self._scene_labels, self.source_dock
        self.calibration = calibrate(self.robot, self.parsed, self.episode.joint_pos, dock, xyz, labels, cfg)
        keep = self.calibration.keep
        if keep is not None:  # points the source's own arm or base stands in
            self._scene_xyz, self._scene_labels = xyz[keep], labels[keep]
            self.scene = SceneObstacles.from_points(xyz[keep], voxel=self.cfg.scene_voxel, labels=labels[keep])
        refusal, main = None, self.timer
        self.timer = Timer()  # the own dock's stages are the calibration's
        try:
            self._own = self.try_dock(dock, render=False)
        except Infeasible as e:
            refusal = e
        finally:
            self.timer = main
        return self.calibration.at_own_dock(refusal, self.attrs.camera is not None)

    def _fidelity(self) -> SourceFidelity | None:
        """Each robot-points mode the source allows, measured at the source's own dock against the source
        (:mod:`.fidelity`), from the actions the calibration checked there; None where the own dock has
        no actions (its replanning is refused)."""
        own, self._own = self._own, None
        dock = self.source_dock
        try:
            gen = own.actions if own is not None else self._replan(dock, None)
        except Infeasible:
            return None
        best = robot_points_mode(self.synthesizer.has_joints, self.attrs.camera is not None)
        frames = measured_frames(len(gen.source_frame))
        objects = dict(zip(self.parsed.objects.names, (int(v) for v in self.parsed.objects.labels), strict=True))
        reference = OwnDockReference(
            self.episode.point_cloud[..., :3], self.parsed.masks.labels, gen.source_frame, frames, objects
        )
        modes = {}
        for mode in FIDELITY[: FIDELITY.index(best) + 1]:
            if own is not None and own.episode.robot_points == mode:
                syn = own.episode
            else:
                syn = replace(self.synthesizer, robot_points=mode)(gen, dock, defer_render=True)
            modes[mode] = reference.compare(syn)
        return source_fidelity(frames, modes, self.cfg.robot_points)

    def _scene_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle points ``(P, 3)`` world m and their labels ``(P,)``: frame-0 points without the
        robot, what it holds, and the space the source arm swept.

        The demonstration certifies its own swept volume as free: a frame-0 point
        inside the source robot's collision spheres at any frame is the robot seen
        apart from its cluster, an object it later moved away (a grasped mug's
        resting place), or depth noise, never an obstacle the real arm went through.
        """
        masks, objs = self.parsed.masks, self.parsed.objects
        xyz = self.episode.point_cloud[0, :, :3].astype(np.float64)
        keep = ~(masks.moving[0] | (objs.labels0 == 1))
        q_src = self._source_joints()
        if len(q_src):
            own = CollisionChecker(self.robot, self.source_dock)
            keep &= ~points_in_spheres(xyz, own.sphere_centers(q_src), own.spheres.radius + self.cfg.robot_clearance)
        return xyz[keep], masks.labels[0][keep]

    def _source_joints(self) -> np.ndarray:
        """The source arm's joints per frame ``(F, dof)``: recorded, else IK of the targets at the source dock
        (frames without a solution are left out)."""
        if self.episode.joint_pos is not None:
            return np.asarray(self.episode.joint_pos, dtype=np.float64)
        # every other frame (and the last): neighbouring frames' spheres overlap, the clearance
        # covers the gap, and IK is most of the cost of parsing
        take = np.unique(np.r_[np.arange(0, len(self.parsed.action_poses), 2), len(self.parsed.action_poses) - 1])
        q, ok = self.robot.ik_trajectory(self.parsed.action_poses[take], self.source_dock, self.robot.neutral)
        return q[ok]

    def try_dock(self, dock: np.ndarray, placement: dict | None = None, render: bool = True) -> Accepted:
        """Generate the episode at ``dock`` ``(3,)`` with the objects at ``placement``
        (``{name: (dx, dy, dyaw)}``, None or empty: they stay); raises ``Infeasible``. render: False
        leaves rendered robot points unrendered past the frames the checks need (only checking)."""
        self.timer.lap()
        placed = None
        if placement:
            with self.timer("placement"):
                placed = self._place(placement)
        with self.timer("replan"):
            gen = self._replan(dock, placed)
        with self.timer("synthesize"):
            syn = self._synthesize(dock, gen, placed)
        with self.timer("visibility"):
            relaxed = self.calibration.relaxed(OwnDockCheck.VISIBILITY)
            visibility = episode_visibility(
                self.attrs.camera, self.episode, self.parsed, syn, gen, self.cfg.visibility, relaxed=relaxed
            )
        with self.timer("synthesize"):
            if render:
                syn.render()  # the rest of the frames, once the check passed
        return self._accepted(dock, syn, gen, {RefusalReason.VISIBILITY: visibility}, placement, placed)

    def _place(self, placement: dict) -> Placed:
        """The objects moved by ``placement``; raises ``Infeasible`` (placement) where one would overlap
        another or leave the table."""
        motions = self._placement_motions(placement)
        objs = self.parsed.objects
        check_placement(
            self.episode.point_cloud[0, :, :3].astype(np.float64),
            objs.labels0,
            list(objs.labels),
            list(objs.names),
            motions,
            self.cfg.placements.clearance_m,
        )
        return Placed(motions, self._skill_motion(motions), self._moved_scene(motions))

    def _placement_motions(self, placement: dict) -> np.ndarray:
        """``(K, 4, 4)`` per parsed object; an object of the attribute missing from this episode stays."""
        objs = self.parsed.objects
        present = {n: d for n, d in placement.items() if n in objs.names}
        return object_motions(present, list(objs.names), objs.centres)

    def _skill_motion(self, motions: np.ndarray) -> dict[int, np.ndarray]:
        """Each moved skill's target-object motion, keyed by the skill's source start frame (a place
        skill's target is the container it places on)."""
        out = {}
        points0 = self.episode.point_cloud[0, :, :3].astype(np.float64)
        for seg in self.parsed.skills:
            k = self.parsed.skill_target(seg, points0)
            if k is not None and not is_identity(motions[k]):
                out[seg.start] = motions[k]
        return out

    def _moved_scene(self, motions: np.ndarray) -> SceneObstacles:
        """The obstacles with each object's points moved by its placement ``motions (K, 4, 4)``."""
        xyz = self._scene_xyz.copy()
        for k, lab in enumerate(self.parsed.objects.labels):
            on = self._scene_labels == lab
            xyz[on] = frames.transform_points(motions[k], xyz[on])
        return SceneObstacles.from_points(xyz, voxel=self.cfg.scene_voxel, labels=self._scene_labels)

    def _replan(self, dock: np.ndarray, placed: Placed | None) -> GeneratedActions:
        """The actions at ``dock`` around the objects where ``placed`` put them (None: where they are);
        raises ``Infeasible`` (reachability, collision, planning, steps)."""
        checker = CollisionChecker(
            self.robot,
            dock,
            self.scene if placed is None else placed.scene,
            margin=self.cfg.collision_margin,
            allowed_pairs=self.calibration.allowed_pairs,
        )
        gen = generate_actions(
            self.parsed,
            self.robot,
            checker,
            self.source_dock,
            dock,
            self.cfg.actions,
            joint_pos=self.episode.joint_pos,
            skill_motion={} if placed is None else placed.skill_motion,
            # an object placed elsewhere is not the source: its own dock is replanned then
            fit=self.calibration.fit if placed is None else replace(self.calibration.fit, joints=None),
        )
        # the state the edit will produce, dT @ o_t, checked before paying for synthesis
        src = gen.source_frame
        new_ee = gen.poses @ frames.invert(self.parsed.action_poses[src]) @ self.parsed.ee_poses[src]
        check_steps(new_ee[:, :3, 3], self.source_state_pos, self.cfg.actions.max_step_factor)
        return gen

    def _synthesize(self, dock: np.ndarray, gen: GeneratedActions, placed: Placed | None) -> SyntheticEpisode:
        """The observations of ``gen`` at ``dock``, the robot's points left to render
        (:meth:`SyntheticEpisode.render`)."""
        return self.synthesizer(
            gen,
            dock,
            object_motion=None if placed is None else placed.motions,
            moved_skills=frozenset() if placed is None else frozenset(placed.skill_motion),
            defer_render=True,
        )

    def _accepted(
        self,
        dock: np.ndarray,
        syn: SyntheticEpisode,
        gen: GeneratedActions,
        checks: dict,
        placement: dict | None,
        placed: Placed | None,
    ) -> Accepted:
        """The output episode, with its placement and object motions when placements are on."""
        entry = object_transform = None
        if self.cfg.placements.active:
            entry = dict(placement or {})
            K = len(self.parsed.objects.names)
            motions = np.broadcast_to(np.eye(4), (K, 4, 4)) if placed is None else placed.motions
            object_transform = self._attr_transform(motions)
        return Accepted(
            self.index,
            np.asarray(dock, dtype=np.float64),
            syn,
            gen,
            checks,
            self.timer.lap() | {f"render_{k}": v for k, v in syn.render_s.items()},
            self.episode.env_seed,
            placement=entry,
            object_transform=object_transform,
        )

    def _attr_transform(self, motions: np.ndarray) -> np.ndarray:
        """``(K_attr, 4, 4)`` over the attribute's objects, composed with the source's own transforms."""
        names = list(self.parsed.objects.names)
        out = (
            np.stack([motions[names.index(n)] if n in names else np.eye(4) for n in self.attr_objects])
            if self.attr_objects
            else np.zeros((0, 4, 4))
        )
        if self.episode.object_transform is not None:
            out = out @ self.episode.object_transform
        return out

    def proposals(self) -> Iterable[np.ndarray]:
        """The docks to try, each ``(3,)`` world: the config's list, or sampled around the target."""
        if self.cfg.docks is not None:
            return (np.asarray(d, dtype=np.float64) for d in self.cfg.docks)
        assert self.cfg.sample is not None  # AugmentConfig holds one of the two
        return sample_docks(self.cfg.sample, self.source_dock, self.target_xy, self.index)

    def _whole_episode_refusal(self) -> tuple[RefusalReason, str] | None:
        """Why no proposal of this episode can be accepted, if that is known before trying one."""
        if self.parsed.segments[0].kind == SegmentKind.SKILL:
            # the start pose must be carried with the base, yet a skill keeps its world poses
            return RefusalReason.PLANNING, (
                "the episode starts inside a skill segment: there is no leading motion to "
                "carry the start pose with the base (try a smaller --threshold)"
            )
        hidden = [n for n in self.attr_objects if n not in self.parsed.objects.names]
        if self.cfg.placements.active and hidden:
            # its points and the skills that handle it cannot be found, so a placement would move the
            # simulated object and leave the dataset's where they were (or follow another object)
            return RefusalReason.PLACEMENT, (
                f"object {hidden[0]} is not in the first frame's points (hidden), so a placement cannot "
                "move it and its skills consistently"
            )
        return None

    def run(self, on_result: Callable[[Result], None]) -> None:
        """Try proposals (docks x placements) until the count is met (sampling) or the list ends
        (explicit)."""
        want = self.cfg.sample.count * self.cfg.placements.per_dock if self.cfg.sample is not None else None
        refusal = self._whole_episode_refusal()
        if refusal is not None:
            on_result(Refusal(source_episode=self.index, dock=None, reason=refusal[0], detail=refusal[1]))
            return
        got = tried = 0
        for d, dock in enumerate(self.proposals()):
            tried += 1
            got += self._run_dock(d, dock, on_result, None if want is None else want - got)
            if want is not None and got >= want:
                return
        if want is not None:
            on_result(
                Refusal(
                    source_episode=self.index,
                    dock=None,
                    reason=RefusalReason.BUDGET,
                    detail=f"accepted {got} of {want} outputs after {tried} dock proposals (budget {tried})",
                )
            )

    def _run_dock(self, d: int, dock: np.ndarray, on_result: Callable[[Result], None], room: int | None) -> int:
        """Try this dock's placements; returns how many outputs it accepted. A dock that refuses
        ``DOCK_REFUSALS`` placements in a row for reasons of its own (not the placement's) is given up."""
        spec = self.cfg.placements
        got = dock_refusals = 0
        for placement in placement_proposals(spec, self.attr_objects, self.index, d):
            try:
                on_result(self.try_dock(dock, placement))
                got += 1
            except Infeasible as e:
                self.timer.lap()
                res = Refusal(source_episode=self.index, dock=rounded_dock(dock), reason=e.reason, detail=e.detail)
                if spec.active:
                    res.placement = placement_report(placement)
                on_result(res)
                dock_refusals = 0 if e.reason == RefusalReason.PLACEMENT or got else dock_refusals + 1
                if dock_refusals >= DOCK_REFUSALS:
                    break
            if got >= spec.per_dock or (room is not None and got >= room):
                break
        return got


def run_source_episode(
    source: SourceDataset,
    index: int,
    cfg: AugmentConfig,
    robot: RobotModel,
    timer: Timer,
    *,
    on_result: Callable[[Result], None] | None = None,
) -> tuple[SourceEpisodeReport, list[Result]]:
    """Augment one source episode: its summary (``wall_ms`` included) and, unless ``on_result``
    takes them as they are made, its results in order (``Accepted`` episodes and refusals)."""
    t0 = time.perf_counter()
    aug = EpisodeAugmenter(source, index, cfg, robot, timer)
    results: list[Result] = []
    aug.run(on_result or results.append)
    summary = SourceEpisodeReport.model_validate(
        aug.parsed.summary()
        | {
            "dock": rounded_dock(aug.source_dock),
            "calibration": aug.calibration.report(),
            "fidelity": aug.fidelity,
            "stages_ms": {k: round(v * 1000, 3) for k, v in aug.setup_s.items()},
            "wall_ms": round((time.perf_counter() - t0) * 1000, 3),
        }
    )
    return summary, results
