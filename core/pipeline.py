"""The augmentation job: read -> parse -> propose docks -> feasibility / replan ->
synthesize -> write, with a report of what was accepted, refused and why.

``augment`` runs a whole dataset in one process; ``EpisodeAugmenter`` does one
source episode, so a queue can fan a job out per episode and assemble after.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from . import frames
from .dataset import BackgroundWriter, DatasetError, DatasetWriter, SourceDataset
from .docks.calibration import Calibration, CalibrationConfig, calibrate
from .docks.feasibility import Infeasible, VisibilityConfig
from .docks.placements import (
    PlacementSpec,
    check_placement,
    is_identity,
    object_motions,
    placement_proposals,
    placement_report,
)
from .docks.proposals import SampleSpec, sample_docks
from .docks.visibility import episode_visibility
from .parallel import OrderedPool, WorkerDied
from .parsing.parse import ParseConfig, ParsedEpisode, parse_episode
from .report import AugmentReport, EpisodeReport, Refusal, SourceEpisodeReport, nothing_accepted
from .robot import CollisionChecker, RobotConfig, RobotModel, SceneObstacles
from .robot.collision import points_in_spheres
from .synthesis.actions import ActionConfig, GeneratedActions, check_steps, generate_actions
from .synthesis.observations import ArmLinks, SyntheticEpisode, robot_points_mode, synthesize
from .timing import Timer
from .vocabulary import OwnDockCheck, RefusalReason, RobotPoints, SegmentKind

#: the visibility check of a source without a camera attribute
NO_CAMERA = "skipped: the source has no camera attribute"
#: the visibility check of a source whose own dock it refused (its calibration relaxed it)
RELAXED = "relaxed: the check refused the source at its own dock"
# "write" runs on the writer thread, overlapping the next episode's work; the
# main thread only waits ("write_wait") when the writer falls behind.
STAGES = ("read", "parse", "calibrate", "replan", "synthesize", "visibility", "write_wait", "write")


class AugmentError(ValueError):
    """The job cannot produce a dataset; the message is one line naming why."""


@dataclass(frozen=True)
class AugmentConfig:
    """Either explicit ``docks`` (each ``(x, y, yaw)`` world, applied to every
    source episode) or a ``sample`` spec (count docks per source episode); ``placements``:
    the object placements each dock gets (default: objects stay, one output per dock)."""

    docks: tuple[tuple[float, float, float], ...] | None = None
    sample: SampleSpec | None = None
    parse: ParseConfig = field(default_factory=ParseConfig)
    actions: ActionConfig = field(default_factory=ActionConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    # The fitted spheres cover the link meshes with ~1 cm to spare and real depth
    # points are noisy: allow that much penetration of the spheres.
    collision_margin: float = -0.01
    scene_voxel: float = 0.01
    robot_clearance: float = 0.02
    episodes: tuple[int, ...] | None = None
    placements: PlacementSpec = field(default_factory=PlacementSpec)
    #: None: the most faithful robot points the source allows (``synthesis.observations.robot_points_mode``)
    robot_points: RobotPoints | None = None

    def __post_init__(self) -> None:
        if self.robot_points is not None:
            try:
                object.__setattr__(self, "robot_points", RobotPoints(self.robot_points))
            except ValueError:
                modes = ", ".join(m.value for m in RobotPoints)
                raise ValueError(f"robot_points: expected one of {modes}, got {self.robot_points!r}") from None
        if (self.docks is None) == (self.sample is None):
            raise ValueError("give either explicit docks or a sampling spec, not both or neither")
        if self.docks is not None:
            if len(self.docks) == 0:
                raise ValueError("docks: the list is empty")
            for d in self.docks:
                if len(d) != 3 or not np.isfinite(np.asarray(d, dtype=np.float64)).all():
                    raise ValueError(f"dock {list(d)}: expected three finite numbers x, y, yaw")
        if self.collision_margin < -0.05 or self.scene_voxel < 0:
            raise ValueError("collision_margin must be >= -0.05 m and scene_voxel >= 0")


def robot_config_from_attrs(attrs) -> RobotConfig:
    """The planning robot described by a dataset attribute's ``robot`` entry."""
    spec = attrs.robot
    kw: dict[str, Any] = {"mount": tuple(spec.mount), "ee_rotation": tuple(spec.ee_rotation)}
    if spec.urdf:
        kw["urdf"] = spec.urdf
        kw["name"] = spec.name or "custom"
    if spec.ee_frame:
        kw["ee_frame"] = spec.ee_frame
    if spec.base_frame:
        kw["base_frame"] = spec.base_frame
    return RobotConfig(**kw)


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
        self.arm_links = ArmLinks(robot, self.episode, self.parsed, self.source_dock)
        with timer("calibrate"):
            self.calibration = self._calibrate()
        self.setup_s = timer.lap()

    def _calibrate(self) -> Calibration:
        """The source replayed at its own dock through every check, the model corrected where it
        refuses the source (:mod:`.docks.calibration`), then that dock through ``try_dock``."""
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
            self.try_dock(dock, render=False)
        except Infeasible as e:
            refusal = e
        finally:
            self.timer = main
        return self.calibration.at_own_dock(refusal, self.attrs.camera is not None)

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

    def _moved_scene(self, motions: np.ndarray) -> SceneObstacles:
        """The obstacles with each object's points moved by its placement ``motions (K, 4, 4)``."""
        xyz = self._scene_xyz.copy()
        for k, lab in enumerate(self.parsed.objects.labels):
            on = self._scene_labels == lab
            xyz[on] = frames.transform_points(motions[k], xyz[on])
        return SceneObstacles.from_points(xyz, voxel=self.cfg.scene_voxel, labels=self._scene_labels)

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
        motions, skill_motion, scene = None, {}, self.scene
        if placement:
            with self.timer("placement"):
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
                skill_motion = self._skill_motion(motions)
                scene = self._moved_scene(motions)
        with self.timer("replan"):
            checker = CollisionChecker(
                self.robot, dock, scene, margin=self.cfg.collision_margin, allowed_pairs=self.calibration.allowed_pairs
            )
            gen = generate_actions(
                self.parsed,
                self.robot,
                checker,
                self.source_dock,
                dock,
                self.cfg.actions,
                joint_pos=self.episode.joint_pos,
                skill_motion=skill_motion,
                # an object placed elsewhere is not the source: its own dock is replanned then
                fit=replace(self.calibration.fit, joints=None) if placement else self.calibration.fit,
            )
            # the state the edit will produce, dT @ o_t, checked before paying for synthesis
            src = gen.source_frame
            new_ee = gen.poses @ frames.invert(self.parsed.action_poses[src]) @ self.parsed.ee_poses[src]
            check_steps(new_ee[:, :3, 3], self.source_state_pos, self.cfg.actions.max_step_factor)
        with self.timer("synthesize"):
            syn = synthesize(
                self.episode,
                self.parsed,
                gen,
                self.attrs,
                robot=self.robot,
                source_dock=self.source_dock,
                dock=dock,
                object_motion=motions,
                moved_skills=frozenset(skill_motion),
                crop=self.crop,
                defer_render=True,
                robot_points=self.cfg.robot_points,
                arm_links=self.arm_links,
            )
        with self.timer("visibility"):
            checks = {RefusalReason.VISIBILITY: self._visibility(syn, gen)}
        with self.timer("synthesize"):
            if render:
                syn.render()  # the rest of the frames, once the check passed
        placed = objT = None
        if self.cfg.placements.active:
            placed = dict(placement or {})
            K = len(self.parsed.objects.names)
            objT = self._attr_transform(motions if motions is not None else np.broadcast_to(np.eye(4), (K, 4, 4)))
        return Accepted(
            self.index,
            np.asarray(dock, dtype=np.float64),
            syn,
            gen,
            checks,
            self.timer.lap() | {f"render_{k}": v for k, v in syn.render_s.items()},
            self.episode.env_seed,
            placement=placed,
            object_transform=objT,
        )

    def _visibility(self, syn: SyntheticEpisode, gen: GeneratedActions) -> dict | str:
        if self.attrs.camera is None:
            return NO_CAMERA
        if self.calibration.relaxed(OwnDockCheck.VISIBILITY):
            return RELAXED
        return episode_visibility(self.attrs.camera, self.episode, self.parsed, syn, gen, self.cfg.visibility)

    def proposals(self) -> Iterable[np.ndarray]:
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

    def run(self, on_result: Callable[[Accepted | Refusal], None]) -> None:
        """Try proposals (docks x placements) until the count is met (sampling) or the list ends
        (explicit)."""
        spec = self.cfg.placements
        want = self.cfg.sample.count * spec.per_dock if self.cfg.sample is not None else None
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

    def _run_dock(
        self, d: int, dock: np.ndarray, on_result: Callable[[Accepted | Refusal], None], room: int | None
    ) -> int:
        """Try this dock's placements; returns how many outputs it accepted. A dock that refuses three
        placements in a row for reasons of its own (not the placement's) is given up."""
        spec = self.cfg.placements
        got = dock_refusals = 0
        for placement in placement_proposals(spec, self.attr_objects, self.index, d):
            try:
                on_result(self.try_dock(dock, placement))
                got += 1
            except Infeasible as e:
                self.timer.lap()
                res = Refusal(source_episode=self.index, dock=_r(dock), reason=e.reason, detail=e.detail)
                if spec.active:
                    res.placement = placement_report(placement)
                on_result(res)
                dock_refusals = 0 if e.reason == RefusalReason.PLACEMENT or got else dock_refusals + 1
                if dock_refusals >= 3:
                    break
            if got >= spec.per_dock or (room is not None and got >= room):
                break
        return got


Result = Accepted | Refusal


def recorded_crop(path) -> tuple[np.ndarray, np.ndarray] | None:
    """The workspace box ``(low (3,), high (3,))`` world m a simulator recording was cropped with,
    or None when the dataset does not say (its episodes' points then bound the crop)."""
    from .sim.record import sim_attrs  # the simulator itself is not imported

    ws = (sim_attrs(path) or {}).get("workspace")
    return None if ws is None else (np.asarray(ws["low"], dtype=np.float64), np.asarray(ws["high"], dtype=np.float64))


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
            "dock": _r(aug.source_dock),
            "calibration": aug.calibration.report(),
            "stages_ms": {k: round(v * 1000, 3) for k, v in aug.setup_s.items()},
            "wall_ms": round((time.perf_counter() - t0) * 1000, 3),
        }
    )
    return summary, results


#: what a pool process returns for one source episode: its summary, results and stage seconds
ChildResult = tuple[SourceEpisodeReport, list[Result], dict[str, float]]


def _augment_in_child(source: SourceDataset, cfg: AugmentConfig, robot: RobotModel, index: int) -> ChildResult:
    """``(summary, results, stage seconds)`` of one source episode, in a pool process."""
    timer = Timer()
    summary, results = run_source_episode(source, index, cfg, robot, timer)
    return summary, results, dict(timer.total)


def _r(dock) -> tuple[float, float, float]:
    x, y, yaw = (round(float(v), 6) for v in dock)
    return x, y, yaw


def _episode_report(acc: Accepted, start: int, wait_s: float) -> EpisodeReport:
    n = len(acc.episode.state)
    own = acc.stages_s | {"write_wait": wait_s}
    return EpisodeReport.model_validate(
        {
            "source_episode": acc.source_episode,
            "dock": _r(acc.dock),
            "frames": [start, start + n],
            "segments": acc.actions.segments,
            "checks": acc.checks,
            "robot_points": acc.episode.robot_points,
            **({} if acc.placement is None else {"placement": placement_report(acc.placement)}),
            "ee_path": np.round(acc.actions.poses[:, :2, 3], 4).tolist(),
            "stages_ms": {k: round(v * 1000, 3) for k, v in own.items()},
            "wall_ms": round(sum(own.values()) * 1000, 3),
        }
    )


def augment(
    source: SourceDataset,
    out_path: str | os.PathLike,
    cfg: AugmentConfig,
    *,
    overwrite: bool = False,
    progress: bool = True,
    on_progress: Callable[[float, str], None] | None = None,
    allow_empty: bool = False,
    workers: int = 1,
) -> dict:
    """Augment ``source`` into a new dataset at ``out_path``; returns the report's JSON form
    (:meth:`.report.AugmentReport.to_json`).

    workers > 1 augments that many source episodes at once in forked processes
    (``core.parallel``): the same dataset, sooner on a machine with spare cores;
    progress then arrives once per source episode.
    on_progress(fraction, stage) is called after every proposal; an exception it
    raises (a cancelled job) aborts the run and nothing is written. allow_empty:
    when no dock is accepted, return the report (``"output": None``) instead of
    raising; a job split into parts uses it, since one part may accept nothing.
    """
    from tqdm import tqdm

    t_job = time.perf_counter()
    timer = Timer()
    robot = RobotModel.from_config(robot_config_from_attrs(source.attrs))
    indices = list(cfg.episodes) if cfg.episodes is not None else list(range(source.num_episodes))
    for i in indices:
        if not 0 <= i < source.num_episodes:
            raise AugmentError(f"episode {i}: the source has {source.num_episodes} episodes")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise AugmentError(f"workers: need a positive integer, got {workers!r}")
    check_placement_names(cfg.placements, source.attrs)
    try:
        robot_points_mode(source.has_joint_pos, source.attrs.camera is not None, cfg.robot_points)
    except ValueError as e:
        raise AugmentError(str(e)) from None
    per_ep = (cfg.sample.count if cfg.sample is not None else len(cfg.docks or ())) * cfg.placements.per_dock
    episodes: list[EpisodeReport] = []
    rejected: list[Refusal] = []
    summaries: list[SourceEpisodeReport] = []
    bar = tqdm(total=len(indices) * per_ep, unit="ep", desc="augment", disable=not progress)
    attrs = source.attrs
    writer: BackgroundWriter | None = None
    cursor = 0

    finished = 0  # a disabled tqdm counts nothing, so progress keeps its own count

    def on_result(res: Result) -> None:
        nonlocal cursor, finished
        if isinstance(res, Accepted):
            assert writer is not None  # results arrive once the writer is open
            with timer("write_wait"):
                e = res.episode
                writer.add_episode(
                    e.point_cloud,
                    e.state,
                    e.action,
                    base_pose=res.dock,
                    source_episode=res.source_episode,
                    point_label=e.point_label,
                    joint_pos=e.joint_pos,
                    env_seed=res.env_seed,
                    object_transform=res.object_transform,
                )
            episodes.append(_episode_report(res, cursor, timer.last))
            cursor += len(e.state)
            bar.update(1)
            finished += 1
        else:
            rejected.append(res)
            if res.dock is None:  # a whole source episode given up (budget spent, or not augmentable)
                skipped = per_ep - sum(1 for x in episodes if x.source_episode == res.source_episode)
                bar.update(skipped)
                finished += skipped
        done = min(finished / max(len(indices) * per_ep, 1), 1.0)
        if on_progress:
            on_progress(done, "augment")

    pooled = workers > 1 and len(indices) > 1
    # the pool is forked before the writer thread exists (a fork copies no running thread)
    pool = (
        OrderedPool(partial(_augment_in_child, source, cfg, robot), indices, min(workers, len(indices)))
        if pooled
        else None
    )
    try:
        batches: Iterator[ChildResult] = iter(pool) if pool is not None else iter(())
        writer = BackgroundWriter(DatasetWriter(out_path, attrs, overwrite=overwrite))
        with writer:
            t_prev = time.perf_counter()
            for i in indices:
                if pooled:
                    summary, outputs, child_totals = next(batches)
                    for res in outputs:
                        on_result(res)
                    for stage, v in child_totals.items():
                        timer.total[stage] += v
                else:  # streamed: each dock's episode is written (and progress reported) as it is made
                    summary, _ = run_source_episode(source, i, cfg, robot, timer, on_result=on_result)
                # the main thread's wall time per source episode (with a pool: the interval between them)
                summary.interval_ms = round((time.perf_counter() - t_prev) * 1000, 3)
                summaries.append(summary)
                t_prev = time.perf_counter()
            if not episodes:
                if not allow_empty:
                    raise AugmentError(nothing_accepted(rejected))
                writer.abort()
            t_close = time.perf_counter()
        timing = {"close": round(time.perf_counter() - t_close, 4)}
    except (DatasetError, WorkerDied) as e:
        raise AugmentError(str(e)) from None
    finally:
        bar.close()
        if pool is not None:
            pool.close()
    for ep, w in zip(episodes, writer.write_seconds, strict=True):
        ep.stages_ms["write"] = round(w * 1000, 3)
        timer.total["write"] += w
    timing |= {k: round(v, 4) for k, v in timer.total.items()} | {"total": round(time.perf_counter() - t_job, 4)}
    report = AugmentReport(
        source=str(source.path),
        episodes=episodes,
        rejected=rejected,
        source_episodes=summaries,
        timing=timing,
        workers=min(workers, len(indices)),
        feasibility={
            RefusalReason.VISIBILITY: "checked" if attrs.camera is not None else NO_CAMERA,
            RefusalReason.REACHABILITY: "IK for every skill frame",
            RefusalReason.COLLISION: "replanned with OMPL",
        },
        output=str(out_path) if episodes else None,
    )
    if warnings := _warnings(attrs, summaries):  # set only when there are some: unset fields are left out
        report.warnings = warnings
    return report.to_json()


def _warnings(attrs, summaries: list[SourceEpisodeReport]) -> list[str]:
    """The report's warnings: the attribute's extension keys, then each source episode's own dock's."""
    own = [f"source episode {s.episode}: {w}" for s in summaries if s.calibration for w in s.calibration.warnings]
    return [w for w in [attrs.extension_warning()] if w] + own


def check_placement_names(spec: PlacementSpec, attrs) -> None:
    """Placements move the objects the dataset attribute names; AugmentError otherwise."""
    if not spec.active:
        return
    names = [o.name for o in attrs.objects]
    if not names:
        raise AugmentError(
            "placements: the dataset attribute names no objects (list them under 'objects' with a "
            "label or a box, e.g. in the --describe file)"
        )
    for p in spec.explicit or ():
        unknown = sorted(set(p) - set(names))
        if unknown:
            raise AugmentError(f"placement: unknown object {unknown[0]!r} (objects: {', '.join(names)})")


# END
