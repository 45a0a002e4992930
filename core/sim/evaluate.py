"""Closed-loop evaluation of a policy at docking points: a success table.

A policy sees what a dataset holds and answers with what a dataset holds:

* observation ``{"point_cloud": (N, 3|6) float32`` world xyz m [+ rgb 0-255],
  ``"agent_pos": (Ds,) float32`` the state row (TCP pose world + gripper columns, the
  dataset's ``state`` layout), ``"point_label": (N,) uint8``, ``"joint_pos": (7,) float32}``
  (the last two are simulator privileges a learned policy should not need);
* action: ``(Da,)`` or ``(K, Da)`` contract action rows (absolute world TCP target + gripper,
  the dataset's ``action`` layout); ``K`` rows are executed one per step, open loop (action
  chunks), and the policy is asked again after the last of them.

Policy: ``act(obs) -> (Da,) | (K, Da)`` is all a policy needs (:class:`Policy`); it then sees a
rendered observation on every step. A policy with an observation history declares what it reads
(:class:`ChunkPolicy`): an attribute ``n_obs_steps: int >= 1`` (its history length, the current
step included) and ``observe(obs) -> None`` (an observation of a step it is not asked on). After
``act`` returns ``K`` rows, the loop calls ``observe`` on (at least) the last ``n_obs_steps - 1``
steps of the chunk, in step order, and ``act`` again on the step after it; the other steps' sensors
are not rendered at all (``capture="read"``; ``"every"`` renders and observes every step). So
the observations such a policy holds at each ``act`` are its last ``n_obs_steps`` consecutive
ones (fewer only right after the reset), exactly as with every-step capture, provided it keeps
just the last ``n_obs_steps`` of what it is given.

A ``policy_factory(context) -> Policy`` is called once per episode, right after the seeded
reset, with an :class:`EpisodeContext` (task, dock, seed, attribute and the env itself, which
only scripted policies may read).

:func:`evaluate` takes what is played (an :class:`EvalPlan`: task, docks and their env seeds, step
cap, success criterion) apart from what the policy observes (an :class:`ObsSpec`), and returns an
:class:`EvalReport`, whose ``model_dump(mode="json")`` is the JSON it writes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.dataset import DatasetAttrs, SourceDataset, open_dataset
from dockanywhere.core.dataset.clouds import Workspace
from dockanywhere.core.tasks import task_spec
from pydantic import BaseModel, ConfigDict, SerializerFunctionWrapHandler, model_serializer

from .control import action_rows, sim_action
from .envs import OBS_RGB, OBS_XYZ, CameraSetup, base_pose, camera_params, make_env, placement_of, reset
from .expert import OPEN, ScriptedExpert
from .observe import Observer, contract_attrs
from .success import SUCCESS_MODES, TASK, SuccessCheck


@runtime_checkable
class Policy(Protocol):
    """Maps one observation (see module doc) to contract action rows ``(Da,)`` or ``(K, Da)``."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


@runtime_checkable
class ChunkPolicy(Policy, Protocol):
    """A Policy that reads only its last ``n_obs_steps`` observations at each ``act`` (see module doc).

    ``observe(obs)`` hands it an observation (same dict as ``act``'s) of a step inside a chunk;
    it must keep at most the last ``n_obs_steps`` (``act``'s own included) and return nothing.
    """

    n_obs_steps: int

    def observe(self, obs: dict[str, np.ndarray]) -> None: ...


#: ``capture`` values: render the sensors only on steps whose observation is read, or on every step
CAPTURE_READ, CAPTURE_EVERY = "read", "every"
CAPTURE_MODES = (CAPTURE_READ, CAPTURE_EVERY)


@dataclass
class EpisodeContext:
    """What a policy factory learns about the episode: task id, dock ``(3,)`` (x, y m, yaw rad),
    env_seed, the contract attribute actions must follow, the env (privileged) and the objects a
    placement moved after the reset (``{name: M (4, 4)}``, or None)."""

    task: str
    dock: np.ndarray
    env_seed: int
    attrs: DatasetAttrs
    env: Any
    objects: dict | None = None


class ScriptedPolicy:
    """The scripted expert as a Policy (reads the simulator state through ``context.env``)."""

    def __init__(self, context: EpisodeContext) -> None:
        self.expert = ScriptedExpert(context.env, context.task)
        self.attrs = context.attrs

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        pose, grip = self.expert.next()
        return action_rows(pose[None], np.array([grip]), self.attrs)[0]


class ReplayPolicy:
    """Open-loop replay of the dataset episode recorded for this (env_seed, dock).

    Use :meth:`factory`; the whole episode is returned as one action chunk, and the last
    action is repeated once it is exhausted.
    """

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions, dtype=np.float32)
        self.t = 0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        a = self.actions[min(self.t, len(self.actions) - 1)]
        self.t += 1
        return a

    @staticmethod
    def factory(dataset: str | Path | SourceDataset) -> Callable[[EpisodeContext], ReplayPolicy]:
        src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
        seeds = src.env_seeds
        if seeds is None:
            raise ValueError("replay policy: the dataset has no meta/env_seed")

        moved = [
            placement_of(src.attrs.objects, None if src.object_transforms is None else m)
            for m in (src.object_transforms if src.object_transforms is not None else [None] * len(seeds))
        ]

        def make(ctx: EpisodeContext) -> ReplayPolicy:
            same = np.array([_same_objects(m, ctx.objects) for m in moved])
            hit = np.nonzero((seeds == ctx.env_seed) & np.all(np.abs(src.base_poses - ctx.dock) < 1e-6, axis=1) & same)[
                0
            ]
            if len(hit) == 0:
                raise ValueError(f"replay policy: no episode for seed {ctx.env_seed} at dock {list(ctx.dock)}")
            return ReplayPolicy(src.episode(int(hit[0])).action)

        return make


def _same_objects(a: dict | None, b: dict | None) -> bool:
    if not a or not b:
        return not a and not b
    return a.keys() == b.keys() and all(np.allclose(a[k], b[k], atol=1e-9) for k in a)


#: a dock as a dictionary key: ``(x m, y m, yaw rad)`` world
DockKey = tuple[float, float, float]


def dock_key(dock) -> DockKey:
    x, y, yaw = (float(v) for v in dock)
    return x, y, yaw


def dataset_case_objects(dataset: str | Path | SourceDataset) -> dict[DockKey, list]:
    """Dock -> the moved objects of each of its episodes (``{name: M}`` or None), in the order of
    :func:`dataset_cases`' seeds: what :meth:`EvalPlan.from_cases`' ``objects`` re-creates after each reset."""
    src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
    out: dict[DockKey, list] = {}
    for i, d in enumerate(src.base_poses):
        m = None if src.object_transforms is None else src.object_transforms[i]
        out.setdefault(dock_key(d), []).append(placement_of(src.attrs.objects, m))
    return out


def dataset_cases(dataset: str | Path | SourceDataset) -> dict[DockKey, list[int]]:
    """Dock -> env seeds recorded there, for evaluating a ReplayPolicy on exactly those cases."""
    src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
    if src.env_seeds is None:
        raise ValueError("the dataset has no meta/env_seed")
    cases: dict[DockKey, list[int]] = {}
    for d, s in zip(src.base_poses, src.env_seeds, strict=True):
        cases.setdefault(dock_key(d), []).append(int(s))
    return cases


ROLLOUT_KEYS = ("point_cloud", "point_label", "state", "joint_pos")


def run_policy_episode(
    env,
    policy_factory,
    ctx_base: dict,
    observer: Observer,
    seed: int,
    dock,
    max_steps: int,
    success: str = TASK,
    *,
    record: bool = False,
    objects: dict | None = None,
    capture: str = CAPTURE_READ,
) -> dict:
    """One closed-loop episode; ``{success, steps}`` (success at any step, by ``success``: a
    :data:`~.success.SUCCESS_MODES` mode). capture: :data:`CAPTURE_READ` renders the sensors only
    for the observations the policy reads (a :class:`ChunkPolicy`'s last ``n_obs_steps`` of each
    chunk; any other policy's every step), :data:`CAPTURE_EVERY` on every step. With
    ``record`` (which renders every step), also ``frames``: what was observed and done at every step,
    dataset-shaped (point_cloud ``(T, N, C) f32`` world, point_label ``(T, N) u8``, state ``(T, Ds)
    f32``, joint_pos ``(T, 7) f32``, action ``(T, Da) f32`` world targets)."""
    if capture not in CAPTURE_MODES:
        raise ValueError(f"capture: one of {', '.join(CAPTURE_MODES)}, got {capture!r}")
    obs, _ = reset(env, seed, dock, objects)
    check = SuccessCheck(success)
    check.start(env)
    ctx = EpisodeContext(
        env_seed=int(seed), dock=np.asarray(dock, dtype=np.float64), env=env, objects=objects, **ctx_base
    )
    policy = policy_factory(ctx)
    history = observation_history(policy)
    every = record or capture == CAPTURE_EVERY
    attrs, last = ctx.attrs, OPEN
    pending: list[np.ndarray] = []
    rows: dict[str, list] = {k: [] for k in (*ROLLOUT_KEYS, "action")}
    succeeded, steps = False, max_steps
    for t in range(max_steps):
        seen = obs is not None and (record or not pending or history is not None)
        fr = observer.frame(obs, last) if seen else None
        if not pending:
            assert fr is not None  # the step before rendered: the policy is asked now
            pending = list(np.asarray(policy.act(policy_obs(fr))).reshape(-1, attrs.action.width))
        elif fr is not None and history is not None:
            policy.observe(policy_obs(fr))
        row = pending.pop(0)
        if record:
            assert fr is not None  # observed at every step when recording
            for k in ROLLOUT_KEYS:
                rows[k].append(fr[k])
            rows["action"].append(np.asarray(row, dtype=np.float32))
        read = every or (t + 1 < max_steps and (history is None or len(pending) < history))
        obs, info = step_env(env, sim_action(row, attrs, base_pose(env)), render=read)
        last = float(row[attrs.action.gripper[0]])
        if check(info):
            succeeded, steps = True, t + 1
            break
    result: dict[str, Any] = {"success": succeeded, "steps": steps}
    if record:
        result["frames"] = {k: np.stack(v) for k, v in rows.items()}
    return result


def observation_history(policy) -> int | None:
    """A :class:`ChunkPolicy`'s ``n_obs_steps`` (>= 1), or None for a policy that reads every step."""
    if not isinstance(policy, ChunkPolicy):
        return None
    n = int(policy.n_obs_steps)
    if n < 1:
        raise ValueError(f"policy: n_obs_steps must be >= 1, got {n}")
    return n


def policy_obs(frame: dict) -> dict[str, np.ndarray]:
    """An :meth:`.observe.Observer.frame` as the observation a policy gets (module doc)."""
    return {
        "point_cloud": frame["point_cloud"],
        "agent_pos": frame["state"],
        "point_label": frame["point_label"],
        "joint_pos": frame["joint_pos"],
    }


#: the ManiSkill obs mode of a step whose observation nobody reads: proprioception and task extras
#: only, no sensor capture and no render
_UNREAD_OBS_MODE = "state_dict"


def step_env(env, action: np.ndarray, render: bool = True) -> tuple[dict | None, dict]:
    """``env.step(action)`` -> ``(obs, info)``; with ``render=False`` obs is None and the step
    captures no sensor.

    The env's obs mode is ``state_dict`` for that one step (ManiSkill 3 has no public setter;
    ``BaseEnv.get_obs`` chooses what to build from ``_obs_mode`` alone, and physics, ``info``
    and rewards do not depend on it). The next rendered step updates the whole scene's render
    state and captures afresh, so its observation is the one an every-step loop gets.
    """
    if render:
        obs, _, _, _, info = env.step(action)
        return obs, info
    u = env.unwrapped
    mode, u._obs_mode = u._obs_mode, _UNREAD_OBS_MODE
    try:
        _, _, _, _, info = env.step(action)
    finally:
        u._obs_mode = mode
    return None, info


def write_rollout(path: str | Path, attrs: DatasetAttrs, episode: dict, dock, seed: int) -> Path:
    """Write one recorded rollout (``run_policy_episode(record=True)``) as a one-episode contract dataset."""
    from dockanywhere.core.dataset import DatasetWriter

    f = episode["frames"]
    with DatasetWriter(path, attrs, overwrite=True) as writer:
        writer.add_episode(
            f["point_cloud"],
            f["state"],
            f["action"],
            base_pose=np.asarray(dock, dtype=np.float64),
            point_label=f["point_label"],
            joint_pos=f["joint_pos"],
            env_seed=int(seed),
        )
    return Path(path)


def _policy_attrs(spec, env, attrs: DatasetAttrs | None) -> DatasetAttrs:
    """The contract the policy speaks: ``attrs``, checked against the env's own columns, or those."""
    native = contract_attrs(spec, camera_params(env), attrs.rotation if attrs else "rot6d")
    if attrs is not None and (attrs.state.to_dict(), attrs.action.to_dict()) != (
        native.state.to_dict(),
        native.action.to_dict(),
    ):
        raise ValueError(
            f"the policy's state/action columns ({attrs.state.to_dict()} / {attrs.action.to_dict()}) "
            f"are not ManiSkill's ({native.state.to_dict()} / {native.action.to_dict()}): train "
            "it on data recorded with `dockanywhere sim record`"
        )
    return attrs or native


@dataclass(frozen=True)
class DockCases:
    """One dock of an :class:`EvalPlan` and the episodes played there, in order: ``seeds`` their env
    seeds, ``objects`` per seed the objects to move after its reset (``{name: M (4, 4)}`` world, as
    :func:`.envs.placement_of` gives them; None: where the seed put them)."""

    dock: DockKey
    seeds: tuple[int, ...]
    objects: tuple[dict | None, ...]


@dataclass(frozen=True)
class EvalPlan:
    """What an evaluation plays: the ``task``, its ``cases`` (one :class:`DockCases` per dock, in the
    order of the table's lines), the step cap of an episode (``max_steps``; None: the task's own) and
    what counts as success (``success``, :data:`~.success.SUCCESS_MODES`).

    Build it with :meth:`at_docks`, :meth:`from_cases` or :meth:`from_dataset`; ValueError for an
    unknown task or success mode, or a plan without an episode.
    """

    task: str
    cases: tuple[DockCases, ...]
    max_steps: int | None = None
    success: str = TASK

    def __post_init__(self) -> None:
        task_spec(self.task)
        if self.success not in SUCCESS_MODES:
            raise ValueError(f"success: one of {', '.join(SUCCESS_MODES)}, got {self.success!r}")
        if not self.cases or not all(c.seeds for c in self.cases):
            raise ValueError("evaluate: need at least one dock and one episode")

    @classmethod
    def at_docks(
        cls,
        task: str,
        docks: Sequence[Sequence[float]],
        episodes: int,
        seed: int = 0,
        *,
        max_steps: int | None = None,
        success: str = TASK,
    ) -> EvalPlan:
        """Every dock of ``docks`` (``(x m, y m, yaw rad)`` world each; one given twice plays once) on
        the same env seeds ``seed .. seed + episodes - 1``."""
        seeds = list(range(seed, seed + episodes))
        return cls.from_cases(task, {dock_key(d): seeds for d in docks}, max_steps=max_steps, success=success)

    @classmethod
    def from_cases(
        cls,
        task: str,
        cases: Mapping[DockKey, Sequence[int]],
        objects: Mapping[DockKey, Sequence[dict | None]] | None = None,
        *,
        max_steps: int | None = None,
        success: str = TASK,
    ) -> EvalPlan:
        """Each dock of ``cases`` on its own env seeds (:func:`dataset_cases`); ``objects``: per dock,
        the objects to move after each of its seeds' reset, parallel to its seeds
        (:func:`dataset_case_objects`; a dock it leaves out keeps every seed's objects)."""
        out = []
        for dock, seeds in cases.items():
            moves = (objects or {}).get(dock) or [None] * len(seeds)
            if len(moves) != len(seeds):
                raise ValueError(f"evaluate: dock {list(dock)} has {len(seeds)} seeds but {len(moves)} object moves")
            out.append(DockCases(dock_key(dock), tuple(int(s) for s in seeds), tuple(moves)))
        return cls(task, tuple(out), max_steps, success)

    @classmethod
    def from_dataset(
        cls,
        task: str,
        dataset: str | Path | SourceDataset,
        *,
        max_steps: int | None = None,
        success: str = TASK,
    ) -> EvalPlan:
        """Every (dock, env seed, object placement) the dataset's episodes recorded, in its order: the
        cases a :meth:`ReplayPolicy.factory` of it replays."""
        src = dataset if isinstance(dataset, SourceDataset) else open_dataset(dataset)
        return cls.from_cases(task, dataset_cases(src), dataset_case_objects(src), max_steps=max_steps, success=success)

    @property
    def seeds(self) -> list[int]:
        """Every env seed the plan plays, sorted, each once."""
        return sorted({s for c in self.cases for s in c.seeds})

    @property
    def episodes(self) -> int:
        """How many episodes the plan plays."""
        return sum(len(c.seeds) for c in self.cases)


@dataclass(frozen=True)
class ObsSpec:
    """What the policy observes and the contract it speaks.

    attrs: its contract (state/action columns, rotation, camera; pass its training dataset's; None:
    :func:`.observe.contract_attrs` of the env, rot6d); camera: the env's camera when
    :func:`evaluate` makes the env (None: attrs' camera, else :class:`.envs.CameraSetup`'s default);
    workspace: the crop box; num_points: points per cloud; rgb: xyz + rgb 0-255 columns (C = 6)
    instead of xyz; capture: :data:`CAPTURE_READ` renders only the observations the policy reads (a
    :class:`ChunkPolicy`'s history), with the same actions and success table as
    :data:`CAPTURE_EVERY`, every step.
    """

    attrs: DatasetAttrs | None = None
    camera: CameraSetup | None = None
    workspace: Workspace = Workspace()
    num_points: int = 1024
    rgb: bool = False
    capture: str = CAPTURE_READ

    def __post_init__(self) -> None:
        if self.capture not in CAPTURE_MODES:
            raise ValueError(f"capture: one of {', '.join(CAPTURE_MODES)}, got {self.capture!r}")

    @classmethod
    def of_dataset(cls, dataset: SourceDataset, capture: str = CAPTURE_READ) -> ObsSpec:
        """Observations as ``dataset`` holds them: its contract, points per cloud and colour columns."""
        return cls(dataset.attrs, num_points=dataset.num_points, rgb=dataset.channels == 6, capture=capture)

    def env_camera(self) -> CameraSetup | None:
        """The camera of an env made for these observations (None: the env's default)."""
        if self.camera is None and self.attrs is not None and self.attrs.camera is not None:
            return CameraSetup.from_spec(self.attrs.camera)
        return self.camera


class _TableModel(BaseModel):
    """A part of the success table: unknown keys are refused, so a table read back is one this wrote."""

    model_config = ConfigDict(extra="forbid")


class DockResult(_TableModel):
    """One dock's line of the success table: ``success`` of its ``episodes`` succeeded (``rate``);
    per episode, in the plan's seed order, whether it succeeded and its steps (the cap when not)."""

    dock: DockKey
    success: int
    episodes: int
    rate: float
    per_episode: list[bool]
    steps: list[int]

    @classmethod
    def of(cls, dock: DockKey, results: Sequence[dict]) -> DockResult:
        """The line of ``dock`` from its episodes' :func:`run_policy_episode` results."""
        ok = [bool(r["success"]) for r in results]
        steps = [int(r["steps"]) for r in results]
        return cls(dock=dock, success=sum(ok), episodes=len(ok), rate=sum(ok) / len(ok), per_episode=ok, steps=steps)


class OverallResult(_TableModel):
    """The episodes of every dock together."""

    success: int
    episodes: int
    rate: float


class RecordedRollout(_TableModel):
    """The episode written as a one-episode dataset (the plan's first): where and on which seed it
    played, whether it succeeded, its steps and the dataset's ``path``."""

    dock: DockKey
    seed: int
    success: bool
    steps: int
    path: str


class EvalReport(_TableModel):
    """The success table of :func:`evaluate`; ``model_dump(mode="json")`` is the JSON it writes.

    seeds: every env seed played, sorted; docks: one line per dock, in the plan's order; seconds:
    the whole evaluation's wall-clock time (making the env included); rollout: only when one was
    recorded (the dump leaves it out otherwise, rather than writing null).
    """

    task: str
    success_mode: str
    seeds: list[int]
    docks: list[DockResult]
    overall: OverallResult
    seconds: float
    rollout: RecordedRollout | None = None

    @model_serializer(mode="wrap")
    def _without_absent_rollout(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out = handler(self)
        if self.rollout is None:
            out.pop("rollout", None)
        return out

    @classmethod
    def of(cls, plan: EvalPlan, docks: list[DockResult], rollout: RecordedRollout | None, seconds: float) -> EvalReport:
        """The table of ``plan`` from its docks' lines (in the plan's order)."""
        n_ok, n = sum(d.success for d in docks), sum(d.episodes for d in docks)
        overall = OverallResult(success=n_ok, episodes=n, rate=n_ok / n)
        return cls(
            task=plan.task,
            success_mode=plan.success,
            seeds=plan.seeds,
            docks=docks,
            overall=overall,
            seconds=seconds,
            rollout=rollout,
        )


def _play(
    env,
    policy_factory: Callable[[EpisodeContext], Policy],
    plan: EvalPlan,
    observer: Observer,
    capture: str,
    on_episode: Callable[[int, int], None] | None,
    record_rollout: str | Path | None,
) -> tuple[list[DockResult], RecordedRollout | None]:
    """Every episode of ``plan``, in order: one line per dock, and the first episode's rollout when
    ``record_rollout`` names where to write it (see :func:`evaluate`)."""
    max_steps = plan.max_steps or task_spec(plan.task).max_steps
    ctx_base = {"task": plan.task, "attrs": observer.attrs}
    lines, rollout, done = [], None, 0
    for case in plan.cases:
        results = []
        for seed, objects in zip(case.seeds, case.objects, strict=True):
            path = record_rollout if rollout is None else None
            r = run_policy_episode(
                env,
                policy_factory,
                ctx_base,
                observer,
                seed,
                case.dock,
                max_steps,
                plan.success,
                record=path is not None,
                objects=objects,
                capture=capture,
            )
            if path is not None:
                write_rollout(path, observer.attrs, r, case.dock, seed)
                rollout = RecordedRollout(
                    dock=case.dock, seed=seed, success=r["success"], steps=r["steps"], path=str(path)
                )
            results.append(r)
            done += 1
            if on_episode is not None:
                on_episode(done, plan.episodes)
        lines.append(DockResult.of(case.dock, results))
    return lines, rollout


def evaluate(
    policy_factory: Callable[[EpisodeContext], Policy],
    plan: EvalPlan,
    obs_spec: ObsSpec | None = None,
    *,
    env=None,
    report: str | Path | None = None,
    on_episode: Callable[[int, int], None] | None = None,
    record_rollout: str | Path | None = None,
) -> EvalReport:
    """Success table of ``policy_factory`` playing ``plan``, observing as ``obs_spec`` says (None:
    ``ObsSpec()``).

    env: reuse a dock env of the plan's task (its camera and observation mode then apply). report:
    also write the table there as JSON. on_episode(done, total): called after each episode
    (progress; an exception it raises stops). record_rollout: write the first episode's frames there
    as a one-episode contract dataset (what the policy saw and did, for the episode viewer); the
    table's ``rollout`` then says which episode it was.
    """
    obs_spec = ObsSpec() if obs_spec is None else obs_spec
    t0 = time.perf_counter()
    own = env is None
    if own:
        env = make_env(plan.task, camera=obs_spec.env_camera(), obs_mode=OBS_RGB if obs_spec.rgb else OBS_XYZ)
    try:
        attrs = _policy_attrs(task_spec(plan.task), env, obs_spec.attrs)
        observer = Observer(env, attrs, obs_spec.num_points, obs_spec.workspace, obs_spec.rgb)
        docks, rollout = _play(env, policy_factory, plan, observer, obs_spec.capture, on_episode, record_rollout)
    finally:
        if own:
            env.close()
    out = EvalReport.of(plan, docks, rollout, seconds=round(time.perf_counter() - t0, 2))
    if report is not None:
        write_json_atomic(report, out.model_dump(mode="json"), indent=1)
    return out
