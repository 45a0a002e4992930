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
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from dockanywhere.core.atomic import write_json_atomic
from dockanywhere.core.dataset import DatasetAttrs, SourceDataset, open_dataset

from .control import action_rows, sim_action
from .envs import OBS_RGB, OBS_XYZ, CameraSetup, base_pose, camera_params, make_env, placement_of, reset, task_spec
from .expert import OPEN, ScriptedExpert
from .observe import Observer, Workspace, contract_attrs
from .success import TASK, SuccessCheck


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
    :func:`dataset_cases`' seeds: what ``evaluate(case_objects=...)`` re-creates after each reset."""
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


def _dock_row(dock: DockKey, res: list[dict]) -> dict[str, Any]:
    """One dock's line of the success table from its episodes' ``run_policy_episode`` results."""
    ok = [r["success"] for r in res]
    return {
        "dock": list(dock),
        "success": int(sum(ok)),
        "episodes": len(ok),
        "rate": sum(ok) / len(ok),
        "per_episode": ok,
        "steps": [r["steps"] for r in res],
    }


def evaluate(
    policy_factory: Callable[[EpisodeContext], Policy],
    task: str,
    docks: Sequence[Sequence[float]],
    episodes: int,
    seed: int,
    *,
    env_seeds: Sequence[int] | None = None,
    attrs: DatasetAttrs | None = None,
    camera: CameraSetup | None = None,
    workspace: Workspace | None = None,
    num_points: int = 1024,
    rgb: bool = False,
    max_steps: int | None = None,
    report: str | Path | None = None,
    cases: dict[DockKey, list[int]] | None = None,
    env=None,
    success: str = TASK,
    on_episode: Callable[[int, int], None] | None = None,
    record_rollout: str | Path | None = None,
    case_objects: dict[DockKey, list] | None = None,
    capture: str = CAPTURE_READ,
) -> dict:
    """Success table of ``policy_factory`` on ``task`` at each dock.

    Every dock is tried on the same env seeds (``env_seeds``, default ``seed .. seed +
    episodes - 1``), unless ``cases`` maps each dock to its own seeds (:func:`dataset_cases`).
    attrs: the contract the policy speaks (default :func:`.observe.contract_attrs`, rot6d;
    pass a training dataset's); camera / workspace / num_points / rgb: its observations.
    env: reuse a dock env of ``task``. success: what counts (:data:`~.success.SUCCESS_MODES`).
    on_episode(done, total): called after each episode (progress; an exception it raises stops).
    case_objects: per dock, the objects to move after each of its seeds' reset (parallel to ``cases``,
    :func:`dataset_case_objects`). record_rollout: write the first episode's frames there as a
    one-episode contract dataset (what the policy saw and did, for the episode viewer). capture:
    :data:`CAPTURE_READ` renders only the observations the policy reads (a :class:`ChunkPolicy`'s
    history), with the same actions and success table as :data:`CAPTURE_EVERY`, every step. Returns
    ``{task, success_mode, seeds, docks: [{dock, success, episodes, rate, per_episode, steps}],
    overall: {success, episodes, rate}, seconds}``, plus ``rollout: {dock, seed, success, steps,
    path}`` when one was recorded.
    """
    spec = task_spec(task)
    if capture not in CAPTURE_MODES:
        raise ValueError(f"capture: one of {', '.join(CAPTURE_MODES)}, got {capture!r}")
    seeds = [int(s) for s in (env_seeds if env_seeds is not None else range(seed, seed + episodes))]
    plan = cases if cases is not None else {dock_key(d): seeds for d in docks}
    if not plan or not all(plan.values()):
        raise ValueError("evaluate: need at least one dock and one episode")
    if camera is None and attrs is not None and attrs.camera is not None:
        camera = CameraSetup.from_spec(attrs.camera)
    t0 = time.perf_counter()
    own = env is None
    if own:
        env = make_env(task, camera=camera, obs_mode=OBS_RGB if rgb else OBS_XYZ)
    try:
        attrs = _policy_attrs(spec, env, attrs)
        observer = Observer(env, attrs, num_points, workspace or Workspace(), rgb)
        rows: list[dict[str, Any]] = []
        rollout, done, total = None, 0, sum(len(v) for v in plan.values())
        for dock, dock_seeds in plan.items():
            res = []
            moves = (case_objects or {}).get(dock) or [None] * len(dock_seeds)
            for s, objects in zip(dock_seeds, moves, strict=True):
                rec = record_rollout is not None and rollout is None  # the first episode only
                r = run_policy_episode(
                    env,
                    policy_factory,
                    {"task": task, "attrs": attrs},
                    observer,
                    s,
                    dock,
                    max_steps or spec.max_steps,
                    success,
                    record=rec,
                    objects=objects,
                    capture=capture,
                )
                if rec and record_rollout is not None:
                    write_rollout(record_rollout, attrs, r, dock, s)
                    rollout = {
                        "dock": list(dock),
                        "seed": s,
                        "success": r["success"],
                        "steps": r["steps"],
                        "path": str(record_rollout),
                    }
                res.append(r)
                done += 1
                if on_episode is not None:
                    on_episode(done, total)
            rows.append(_dock_row(dock, res))
    finally:
        if own:
            env.close()
    n_ok, n = sum(r["success"] for r in rows), sum(r["episodes"] for r in rows)
    used = sorted({s for v in plan.values() for s in v})
    out = {
        "task": task,
        "success_mode": success,
        "seeds": used,
        "docks": rows,
        "overall": {"success": n_ok, "episodes": n, "rate": n_ok / n},
        "seconds": round(time.perf_counter() - t0, 2),
    }
    if rollout is not None:
        out["rollout"] = rollout
    if report is not None:
        write_json_atomic(report, out, indent=1)
    return out
