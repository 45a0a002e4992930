"""Robot kinematics (pinocchio): forward kinematics, link poses and inverse kinematics.

Frames (see :mod:`dockanywhere.core.frames` for the conventions, used unchanged here):

* ``world_T_dock = se2_matrix(dock)``: the mobile base at a dock ``(x m, y m, yaw rad)``.
* ``world_T_armbase = world_T_dock @ mount``: the arm's base frame (``base_frame``, Panda:
  ``panda_link0``); ``mount`` is ``RobotConfig.mount`` = xyz (m) + roll/pitch/yaw (rad,
  extrinsic ``xyz``).
* ``world_T_ee = world_T_tcp @ R(ee_rotation)``: the *dataset's* end-effector frame is the
  URDF frame ``ee_frame`` (Panda: ``panda_hand_tcp``) composed with the fixed rotation
  ``ee_rotation`` (quat wxyz). Every pose this module takes or returns is ``world_T_ee``.

Joint vectors ``q`` are ``(dof,)`` or ``(F, dof)`` float64 radians, ordered as
``RobotModel.joint_names``. Joints not on the chain from the base to ``ee_frame`` (the Panda
fingers) are locked at ``gripper_opening`` (m), so Panda has ``dof == 7``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from .. import frames
from . import chain_ik
from .batch_fk import BatchFK

#: Panda "ready" pose (the SRDF's default group state), rad.
PANDA_HOME = (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398)


def _erd_share() -> Path:
    """``<site-packages>/cmeel.prefix/share`` of the installed example-robot-data."""
    from importlib.metadata import distribution

    return Path(str(distribution("example-robot-data").locate_file("cmeel.prefix/share")))


def _fvec(values, n: int, what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what} must be {n} finite numbers, got {values!r}")
    return out


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Which robot, how it is mounted on the mobile base and how the dataset's EE is defined.

    name: "panda" selects example-robot-data's Franka Panda when ``urdf`` is None.
    urdf: path of a URDF file (None = built-in ``name``); package_dirs: mesh search dirs.
    ee_frame / base_frame: URDF frame names of the tool centre point and the arm base.
    mount: ``(x, y, z, roll, pitch, yaw)`` of base_frame in the dock frame, m / rad (xyz extrinsic).
    ee_rotation: quat wxyz, ``tcp_R_ee`` (dataset EE = tcp @ R(ee_rotation)).
    gripper_opening: value (m) at which the locked finger joints are frozen.
    home: optional ``(dof,)`` home configuration, rad (None = Panda ready pose / mid-range).
    """

    name: str = "panda"
    urdf: str | None = None
    package_dirs: tuple[str, ...] = ()
    ee_frame: str = "panda_hand_tcp"
    base_frame: str = "panda_link0"
    mount: tuple[float, ...] = (0.0,) * 6
    ee_rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    gripper_opening: float = 0.04
    home: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        setattr_ = functools.partial(object.__setattr__, self)
        if self.urdf is None and self.name != "panda":
            raise ValueError(f"no built-in robot {self.name!r}: give urdf= (built-in: 'panda')")
        if self.urdf is not None:
            setattr_("urdf", str(self.urdf))
        setattr_("package_dirs", tuple(str(p) for p in self.package_dirs))
        setattr_("mount", _fvec(self.mount, 6, "mount"))
        quat = np.asarray(_fvec(self.ee_rotation, 4, "ee_rotation"))
        if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            raise ValueError(f"ee_rotation must be a unit quaternion (wxyz), got {self.ee_rotation!r}")
        setattr_("ee_rotation", tuple(float(v) for v in quat / np.linalg.norm(quat)))
        if not (math.isfinite(self.gripper_opening) and self.gripper_opening >= 0):
            raise ValueError(f"gripper_opening must be >= 0, got {self.gripper_opening!r}")
        if self.home is not None:
            setattr_("home", tuple(float(v) for v in self.home))
        if not self.ee_frame or not self.base_frame:
            raise ValueError("ee_frame and base_frame must be non-empty frame names")

    def resolve(self) -> tuple[str, list[str]]:
        """URDF path and package dirs to load (the built-in Panda when ``urdf`` is None)."""
        if self.urdf is not None:
            return self.urdf, list(self.package_dirs)
        share = _erd_share()
        urdf = share / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"
        return str(urdf), [str(share), *self.package_dirs]


@dataclasses.dataclass(frozen=True)
class IKResult:
    """IK outcome: ``q`` (dof,) float64 rad, ``ok`` within tolerance, ``pos_err`` m, ``rot_err`` rad."""

    q: np.ndarray
    ok: bool
    pos_err: float
    rot_err: float


def _locked_joints(model: pin.Model, ee_fid: int) -> list[int]:
    """Joint ids not on the chain from the root to the ee frame's parent joint."""
    chain, j = set(), model.frames[ee_fid].parentJoint
    while j > 0:
        chain.add(j)
        j = model.parents[j]
    return [j for j in range(1, model.njoints) if j not in chain]


class RobotModel:
    """Kinematics of one robot (build with :meth:`from_config`, cached per config).

    Attributes: ``dof``; ``lower``, ``upper``, ``neutral`` (dof,) float64 rad; ``joint_names``;
    ``link_names`` (body frames carrying geometry, order of :meth:`link_poses`);
    ``pin_model`` / ``collision_model`` / ``visual_model`` (reduced pinocchio models, model
    origin = URDF root).
    """

    def __init__(self, cfg: RobotConfig) -> None:
        self.config = cfg
        urdf, dirs = cfg.resolve()
        self.urdf_path = urdf
        full, coll, vis = pin.buildModelsFromUrdf(urdf, package_dirs=dirs)
        for fr in (cfg.ee_frame, cfg.base_frame):
            if not full.existFrame(fr):
                raise ValueError(f"frame {fr!r} not in {urdf}")
        locked = _locked_joints(full, full.getFrameId(cfg.ee_frame))
        q_ref = pin.neutral(full)
        for j in locked:
            i = full.joints[j].idx_q
            q_ref[i] = np.clip(cfg.gripper_opening, full.lowerPositionLimit[i], full.upperPositionLimit[i])
        model, (coll, vis) = pin.buildReducedModel(full, [coll, vis], locked, q_ref)
        if model.nq != model.nv:
            raise ValueError("only revolute/prismatic joints are supported")
        self.pin_model, self.collision_model, self.visual_model = model, coll, vis
        self.data = model.createData()
        self.dof = model.nq
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        self.lower = np.array(model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(model.upperPositionLimit, dtype=np.float64)
        self.neutral = self._home(cfg)
        self.ee_fid = model.getFrameId(cfg.ee_frame)
        base_fid = model.getFrameId(cfg.base_frame)
        if model.frames[base_fid].parentJoint != 0:
            raise ValueError(f"base_frame {cfg.base_frame!r} must be fixed to the URDF root")
        pin.framesForwardKinematics(model, self.data, self.neutral)
        #: (4, 4) model origin expressed in the arm base frame (inv of origin_T_base)
        self.base_T_origin = frames.invert(self.data.oMf[base_fid].homogeneous)
        mount = np.asarray(cfg.mount)
        rot = frames.rotation_to_matrix(mount[3:], "euler_xyz")
        #: (4, 4) dock_T_armbase
        self.mount = frames.pose_matrix(mount[:3], rot)
        #: (4, 4) tcp_T_ee (dataset end effector in the URDF ee frame)
        self.tcp_T_ee = frames.pose_matrix(
            np.zeros(3), frames.rotation_to_matrix(np.asarray(cfg.ee_rotation), "quat_wxyz")
        )
        self.ee_T_tcp = frames.invert(self.tcp_T_ee)
        geom_frames = {g.parentFrame for g in (*coll.geometryObjects, *vis.geometryObjects)}
        self.link_fids = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY and i in geom_frames]
        self.link_names = [model.frames[i].name for i in self.link_fids]
        self._ee_on_joint = self._frames_on_joints([self.ee_fid])
        self._links_on_joints = self._frames_on_joints(self.link_fids)
        self._batch = BatchFK.of(model)
        ee = model.frames[self.ee_fid]
        #: the compiled solver's chain (None: a joint type it lacks; pinocchio solves then)
        self._chain = (
            None
            if self._batch is None
            else chain_ik.pack(self._batch, ee.parentJoint, ee.placement.homogeneous, self.lower, self.upper)
        )

    def _home(self, cfg: RobotConfig) -> np.ndarray:
        if cfg.home is not None:
            home = np.asarray(cfg.home, dtype=np.float64)
            if home.shape != (self.dof,):
                raise ValueError(f"home must have {self.dof} values, got {home.shape}")
        elif cfg.urdf is None and cfg.name == "panda":
            home = np.asarray(PANDA_HOME)
        else:
            home = 0.5 * (self.lower + self.upper)
        return np.clip(home, self.lower, self.upper)

    @classmethod
    def from_config(cls, cfg: RobotConfig | None = None) -> RobotModel:
        """The (cached) model for ``cfg`` (default: the built-in Panda)."""
        return _cached_model(cfg if cfg is not None else RobotConfig())

    # ----------------------------------------------------------------- kinematics
    def arm_base(self, dock) -> np.ndarray:
        """``world_T_armbase`` (4, 4) float64 for a dock ``(3,)`` = se2_matrix(dock) @ mount."""
        return frames.se2_matrix(np.asarray(dock, dtype=np.float64)) @ self.mount

    def world_T_origin(self, dock) -> np.ndarray:
        """(4, 4) pose of the pinocchio model origin (URDF root) in the world at ``dock``."""
        return self.arm_base(dock) @ self.base_T_origin

    def _check_q(self, q) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        q2 = q[None] if single else q
        if q2.ndim != 2 or q2.shape[1] != self.dof:
            raise ValueError(f"q must be (dof,) or (F, dof) with dof={self.dof}, got {q.shape}")
        return q2, single

    def joint_poses(self, q) -> np.ndarray:
        """``origin_T_joint`` of every joint (index 0: the model origin).

        q: (F, dof) rad. Returns (F, njoints, 4, 4) float64 in the model frame (no dock).
        """
        q2, _ = self._check_q(q)
        if self._batch is not None:
            return self._batch.joint_poses(q2)
        m, d = self.pin_model, self.data
        mats = []
        for qi in q2:
            pin.forwardKinematics(m, d, qi)
            mats.extend([M.homogeneous for M in d.oMi.tolist()])
        return np.array(mats).reshape(len(q2), m.njoints, 4, 4)

    def _frames_on_joints(self, fids: list[int]) -> tuple[list[int], np.ndarray]:
        """Each frame's parent joint and its placement on it ``(len(fids), 4, 4)``."""
        m = self.pin_model
        return [m.frames[f].parentJoint for f in fids], np.stack([m.frames[f].placement.homogeneous for f in fids])

    def _frame_poses(self, q, frames_on_joints: tuple[list[int], np.ndarray], dock) -> tuple[np.ndarray, bool]:
        """World poses ``(F, n, 4, 4)`` of n frames (``_frames_on_joints``) for q (dof,) or (F, dof) rad."""
        q2, single = self._check_q(q)
        parent, local = frames_on_joints
        return self.world_T_origin(dock) @ (self.joint_poses(q2)[:, parent] @ local), single

    def fk(self, q, dock=(0.0, 0.0, 0.0)) -> np.ndarray:
        """World end-effector poses ``world_T_ee``.

        q: (dof,) or (F, dof) rad; dock: (3,). Returns (4, 4) or (F, 4, 4) float64.
        """
        out, single = self._frame_poses(q, self._ee_on_joint, dock)
        out = out[:, 0] @ self.tcp_T_ee
        return out[0] if single else out

    def link_poses(self, q, dock=(0.0, 0.0, 0.0)) -> np.ndarray:
        """World poses of every link in ``link_names`` order.

        q: (F, dof) or (dof,) rad. Returns (F, L, 4, 4) (or (L, 4, 4)) float64 ``world_T_link``.
        """
        out, single = self._frame_poses(q, self._links_on_joints, dock)
        return out[0] if single else out

    # ------------------------------------------------------------------------ IK
    def _model_targets(self, targets: np.ndarray, dock) -> np.ndarray:
        """World ``world_T_ee`` (..., 4, 4) -> ``origin_T_tcp`` (..., 4, 4) in the model frame."""
        return frames.invert(self.world_T_origin(dock)) @ np.asarray(targets, dtype=np.float64) @ self.ee_T_tcp

    def _solve(self, target: np.ndarray, q: np.ndarray, iters: int, tol: tuple[float, float], pull: float):
        """Levenberg-Marquardt on the local SE(3) log error towards ``target`` (4, 4) (model frame,
        ``origin_T_tcp``); returns (q, pos_err, rot_err, ok).

        ``pull`` > 0 adds a null-space pull towards ``neutral`` (cold solves). Compiled
        (:mod:`.chain_ik`) where the chain's joints allow, else the same steps through pinocchio."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        if self._chain is not None:
            qs, pe, re, ok = chain_ik.solve(
                self._chain, np.ascontiguousarray(target), q, iters, tol[0], tol[1], pull, self.neutral
            )
            return qs, float(pe), float(re), bool(ok)
        T = pin.SE3(target[:3, :3].copy(), target[:3, 3].copy())
        m, d, fid = self.pin_model, self.data, self.ee_fid
        lo, hi, ptol, rtol = self.lower, self.upper, tol[0], tol[1]
        fk, upd, log6, jac, posv = (
            pin.forwardKinematics,
            pin.updateFramePlacement,
            pin.log6,
            pin.computeFrameJacobian,
            lapack.dposv,
        )
        eye6, local = np.eye(6), pin.LOCAL
        pe = re = math.inf
        for _ in range(iters + 1):
            fk(m, d, q)
            rel = upd(m, d, fid).actInv(T)
            pe = math.sqrt(rel.translation.dot(rel.translation))
            err = log6(rel).vector
            re = math.sqrt(err[3:].dot(err[3:]))
            if pe <= ptol and re <= rtol:
                return q, pe, re, True
            J = jac(m, d, q, fid, local)
            lam = 1e-5 + 1e-3 * (pe * pe + re * re)
            A = J @ J.T + lam * eye6
            dq = J.T @ posv(A, err)[1]
            if pull > 0.0:
                z = pull * (self.neutral - q)
                dq += z - J.T @ posv(A, J @ z)[1]
            step = np.abs(dq).max()
            if step > 0.4:
                dq *= 0.4 / step
            q = np.minimum(np.maximum(q + dq, lo), hi)
        return q, pe, re, False

    def ik(
        self,
        target,
        dock=(0.0, 0.0, 0.0),
        q0=None,
        *,
        pos_tol: float = 1e-3,
        rot_tol: float = 1e-2,
        max_iters: int = 100,
        restarts: int = 8,
        seed: int = 0,
    ) -> IKResult:
        """Solve ``fk(q, dock) == target`` for one pose.

        target: (4, 4) world_T_ee; dock: (3,); q0: (dof,) rad seed (None = ``neutral``).
        Starts from q0, then from ``restarts`` random configurations (``seed``-ed) if it fails.
        Joint limits are enforced by clipping plus a null-space pull to ``neutral``.
        """
        T = self._model_targets(target, dock)
        q = self.neutral.copy() if q0 is None else np.clip(np.asarray(q0, dtype=np.float64), self.lower, self.upper)
        rng = np.random.default_rng(seed)
        best = None
        for attempt in range(restarts + 1):
            if attempt:
                q = rng.uniform(self.lower, self.upper)
            qs, pe, re, ok = self._solve(T, q, max_iters, (pos_tol, rot_tol), 0.05)
            if not ok:  # polish without the null-space pull
                qs, pe, re, ok = self._solve(T, qs, 20, (pos_tol, rot_tol), 0.0)
            if best is None or pe + 0.1 * re < best.pos_err + 0.1 * best.rot_err:
                best = IKResult(qs.copy(), ok, pe, re)
            if ok:
                return best
        assert best is not None  # restarts >= 0: one attempt at least
        return best

    def ik_trajectory(
        self,
        targets,
        dock=(0.0, 0.0, 0.0),
        q0=None,
        *,
        pos_tol: float = 1e-3,
        rot_tol: float = 1e-2,
        max_iters: int = 15,
    ) -> tuple[np.ndarray, np.ndarray]:
        """IK for a sequence of poses, warm-started frame to frame (continuous solutions).

        targets: (F, 4, 4) world_T_ee; dock: (3,); q0: (dof,) seed for the first frame
        (None = ``neutral``; the first frame gets random restarts if q0 fails).
        Returns ``q`` (F, dof) float64 rad and ``ok`` (F,) bool.
        """
        Ts = self._model_targets(targets, dock)
        F = len(Ts)
        qs, ok = np.empty((F, self.dof)), np.zeros(F, dtype=bool)
        if F == 0:
            return qs, ok
        first = self.ik(targets[0], dock, q0, pos_tol=pos_tol, rot_tol=rot_tol)
        if self._chain is not None:
            qs, ok = chain_ik.track_trajectory(
                self._chain, np.ascontiguousarray(Ts), first.q, first.ok, max_iters, pos_tol, rot_tol, self.neutral
            )
            return qs, ok
        qs[0], ok[0] = first.q, first.ok
        tol, lo, hi = (pos_tol, rot_tol), self.lower, self.upper
        for t in range(1, F):
            guess = qs[t - 1]
            if t >= 2 and ok[t - 1] and ok[t - 2]:  # first-order extrapolation
                guess = np.minimum(np.maximum(2.0 * qs[t - 1] - qs[t - 2], lo), hi)
            q, _, _, good = self._solve(Ts[t], guess, max_iters, tol, 0.0)
            if not good:
                q, _, _, good = self._solve(Ts[t], qs[t - 1], 100, tol, 0.02)
            qs[t], ok[t] = q, good
        return qs, ok

    def track(
        self, target, dock, q0, *, pos_tol: float = 1e-4, rot_tol: float = 1e-3, max_iters: int = 100
    ) -> IKResult:
        """The configuration nearest ``q0`` (dof,) rad that reaches ``target`` (4, 4) world_T_ee at
        ``dock``: Levenberg-Marquardt from ``q0`` with no pull towards ``neutral`` and no restarts,
        as a pose controller's IK follows a moving target from the arm's current joints."""
        T = self._model_targets(target, dock)
        q0 = np.clip(np.asarray(q0, dtype=np.float64), self.lower, self.upper)
        q, pe, re, ok = self._solve(T, q0, max_iters, (pos_tol, rot_tol), 0.0)
        return IKResult(q.copy(), ok, pe, re)

    def track_path(
        self, targets, dock, q0, *, pos_tol: float = 1e-4, rot_tol: float = 1e-3, max_iters: int = 100
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`track` along ``targets`` (F, 4, 4) world_T_ee: each frame from the last solved
        frame's configuration (``q0`` (dof,) rad before any). Returns ``q`` (F, dof) float64 rad
        (a frame without a solution holds its last iterate) and ``ok`` (F,) bool."""
        Ts = np.ascontiguousarray(self._model_targets(targets, dock))
        q = np.clip(np.asarray(q0, dtype=np.float64), self.lower, self.upper)
        if self._chain is not None:
            return chain_ik.follow(self._chain, Ts, q, max_iters, pos_tol, rot_tol, self.neutral)
        qs, ok = np.empty((len(Ts), self.dof)), np.zeros(len(Ts), dtype=bool)
        for t, T in enumerate(Ts):
            qs[t], _, _, ok[t] = self._solve(T, q, max_iters, (pos_tol, rot_tol), 0.0)
            if ok[t]:
                q = qs[t].copy()
        return qs, ok

    def reachable(self, targets, dock=(0.0, 0.0, 0.0), q0=None) -> bool:
        """True when every pose of ``targets`` (F, 4, 4) world_T_ee has an IK solution at ``dock``."""
        return bool(self.ik_trajectory(targets, dock, q0)[1].all())


@functools.lru_cache(maxsize=16)
def _cached_model(cfg: RobotConfig) -> RobotModel:
    return RobotModel(cfg)
