"""Closed-loop evaluation renders only the observations a policy reads.

A policy that declares its observation history (``n_obs_steps``) and plays ``K``-row chunks is
given rendered observations on the last ``n_obs_steps`` steps before each chunk ends (and at the
reset) only. The actions sent to the simulator and the success table must be those of the
every-step loop, bit for bit, and the sensors must be captured exactly that often.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

pytest.importorskip("mani_skill")

import torch  # noqa: E402
from dockanywhere.core.policies.dp3 import DP3Policy, MinMaxNormalizer, make_config  # noqa: E402
from dockanywhere.core.sim.dp3_policy import DP3SimPolicy, untrained_dp3  # noqa: E402
from dockanywhere.core.sim.envs import NOMINAL_DOCK, camera_params, make_env  # noqa: E402
from dockanywhere.core.sim.evaluate import (  # noqa: E402
    CAPTURE_EVERY,
    CAPTURE_READ,
    ChunkPolicy,
    EpisodeContext,
    EvalPlan,
    ObsSpec,
    evaluate,
)
from dockanywhere.core.sim.expert import OPEN  # noqa: E402
from dockanywhere.core.sim.observe import contract_attrs  # noqa: E402

TASK = "PickCube-v1"
CHUNK, HISTORY = 8, 2
TINY = dict(
    down_dims=(16, 32),
    diffusion_step_embed_dim=16,
    pointnet_channels=(16, 32, 64),
    encoder_output_dim=32,
    state_mlp_dims=(32, 32),
)


class CubeChaser:
    """A deterministic ChunkPolicy: each chunk steps the TCP towards a point above the cube
    (label 2 points of the newest cloud), nudged by how the cloud's centroid moved between the
    two observations it holds, so every action depends on both observed clouds."""

    n_obs_steps = HISTORY

    def __init__(self, context: EpisodeContext) -> None:
        self.attrs = context.attrs
        self.history: deque[dict[str, np.ndarray]] = deque(maxlen=HISTORY)

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        copy = {k: np.array(v) for k, v in obs.items()}
        self.history.extend([copy] * (HISTORY if not self.history else 1))

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.observe(obs)
        prev, now = self.history
        st, ac = self.attrs.state, self.attrs.action
        cube = now["point_cloud"][now["point_label"] == 2, :3]
        aim = cube.mean(axis=0) if len(cube) else now["point_cloud"][:, :3].mean(axis=0)
        moved = now["point_cloud"][:, :3].mean(axis=0) - prev["point_cloud"][:, :3].mean(axis=0)
        tcp = now["agent_pos"][slice(*st.pos)]
        goal = aim + np.array([0.0, 0.0, 0.08]) + 5.0 * moved
        out = np.zeros((CHUNK, ac.width), dtype=np.float32)
        out[:, slice(*ac.pos)] = tcp + 0.3 * np.linspace(1 / CHUNK, 1.0, CHUNK)[:, None] * (goal - tcp)
        out[:, slice(*ac.rot)] = now["agent_pos"][slice(*st.rot)]
        out[:, ac.gripper[0]] = OPEN
        return out


def tiny_dp3(attrs) -> DP3Policy:
    """An untrained DP3 (fixed weights) of the smallest size, with DP3's history and chunk."""
    model = untrained_dp3(attrs, **TINY)
    assert model.config.n_obs_steps == HISTORY and model.config.n_action_steps == CHUNK
    return model


class Spy:
    """Records what the env was asked to simulate and how often its sensors were captured."""

    def __init__(self, env, monkeypatch) -> None:
        u = env.unwrapped
        self.actions: list[np.ndarray] = []
        self.captures = 0
        step, capture = u.step, u.capture_sensor_data

        def recording_step(action):
            self.actions.append(np.array(action, copy=True))
            return step(action)

        def counting_capture():
            self.captures += 1
            return capture()

        monkeypatch.setattr(u, "step", recording_step)
        monkeypatch.setattr(u, "capture_sensor_data", counting_capture)


def expected_captures(steps: int) -> int:
    """Reset + the steps whose next observation is read: the last HISTORY of each chunk, never the final step."""
    return 1 + sum(1 for t in range(steps - 1) if t % CHUNK >= CHUNK - HISTORY)


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK)
    yield e
    e.close()


def _both_ways(env, monkeypatch, factory, seeds, max_steps):
    out = {}
    for capture in (CAPTURE_EVERY, CAPTURE_READ):
        with monkeypatch.context() as m:
            spy = Spy(env, m)
            plan = EvalPlan.from_cases(TASK, {NOMINAL_DOCK: seeds}, max_steps=max_steps)
            table = evaluate(factory, plan, ObsSpec(capture=capture), env=env)
        out[capture] = (table.model_dump(mode="json", exclude={"seconds"}), spy)
    return out


@pytest.mark.slow
def test_scripted_chunk_policy_same_actions_fewer_renders(env, monkeypatch):
    seeds, max_steps = [3, 4], 20
    runs = _both_ways(env, monkeypatch, CubeChaser, seeds, max_steps)
    (t_every, every), (t_read, read) = runs[CAPTURE_EVERY], runs[CAPTURE_READ]
    assert t_every == t_read
    assert t_read["docks"][0]["steps"] == [max_steps, max_steps]  # no early success: full episodes
    assert len(every.actions) == len(read.actions) == len(seeds) * max_steps
    for a, b in zip(every.actions, read.actions, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len({a.tobytes() for a in read.actions}) > max_steps  # the chunks differ: the clouds are read
    assert every.captures == len(seeds) * (1 + max_steps)
    assert read.captures == len(seeds) * expected_captures(max_steps) == 2 * 5


@pytest.mark.slow
def test_dp3_adapter_same_actions_fewer_renders(env, monkeypatch):
    attrs = contract_attrs(env.unwrapped.task_spec, camera_params(env))
    model = tiny_dp3(attrs)

    def factory(ctx: EpisodeContext) -> DP3SimPolicy:
        return DP3SimPolicy(model, 256, seed=ctx.env_seed)  # the env's 1024 points drawn to 256

    max_steps = 18
    runs = _both_ways(env, monkeypatch, factory, [5], max_steps)
    (t_every, every), (t_read, read) = runs[CAPTURE_EVERY], runs[CAPTURE_READ]
    assert t_every == t_read
    assert len(every.actions) == len(read.actions) == t_read["docks"][0]["steps"][0]
    for a, b in zip(every.actions, read.actions, strict=True):
        np.testing.assert_array_equal(a, b)
    assert every.captures == 1 + len(every.actions)
    assert read.captures == expected_captures(len(read.actions))


def test_dp3_adapter_keeps_dp3s_history():
    """The chunked adapter, observed on the last n_obs steps of each chunk only, predicts what
    DP3's own every-step ``select_action`` does (no subsampling: N is the model's)."""
    torch.manual_seed(0)
    Ds, Da, N = 11, 10, 64
    model = DP3Policy(
        make_config("simple_dp3", Ds, Da, **TINY),
        MinMaxNormalizer.for_dims(Ds, Da).fit(
            {"point_cloud": np.array([[0.0] * 3, [1.0] * 3]), "agent_pos": np.eye(2, Ds), "action": np.eye(2, Da)}
        ),
    ).eval()
    rng = np.random.default_rng(0)
    obs = [
        {"point_cloud": rng.random((N, 3), dtype=np.float32), "agent_pos": rng.random(Ds, dtype=np.float32)}
        for _ in range(3 * CHUNK)
    ]
    model.reset()
    gen = torch.Generator().manual_seed(7)
    ref = [
        model.select_action({k: torch.from_numpy(v)[None] for k, v in o.items()}, generator=gen)[0].numpy() for o in obs
    ]
    sim = DP3SimPolicy(model, N, seed=7)
    assert isinstance(sim, ChunkPolicy) and sim.n_obs_steps == HISTORY
    got = []
    for t, o in enumerate(obs):
        if t % CHUNK == 0:
            got.extend(sim.act(o))
        elif t % CHUNK >= CHUNK - HISTORY + 1:
            sim.observe(o)
    np.testing.assert_array_equal(np.stack(got), np.stack(ref))
