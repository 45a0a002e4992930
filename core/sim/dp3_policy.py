"""DP3 in the closed loop: the :class:`~.evaluate.ChunkPolicy` a trained run plays in ManiSkill.

Each ``act`` answers with the predicted action chunk ``(n_action_steps, Da)``, which the
evaluation loop executes open loop. The policy declares its history (``n_obs_steps``): it is
given the observations of the last ``n_obs_steps - 1`` steps of each chunk (``observe``) and
stacks them with ``act``'s own, so the history is always of consecutive frames, as in training
(at the reset, the first frame repeated). The actions are the training dataset's contract rows
(absolute world targets), which the evaluation loop converts to the base frame of the robot.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from dockanywhere.core.dataset import DatasetAttrs
from dockanywhere.core.policies.constants import ACTION, OBS_POINT_CLOUD, OBS_STATE

RUN_FILE = "run.json"


def _run_json(path: Path) -> dict:
    for cand in (path / RUN_FILE, path.parent.parent / RUN_FILE):
        if cand.is_file():
            return json.loads(cand.read_text())
    raise ValueError(f"{path}: no {RUN_FILE} (a training run directory or its checkpoint.zip, unpacked)")


@dataclass
class _Frame:
    """One observed step: cloud ``(N, 3) float32`` world m, agent_pos ``(Ds,) float32``, and the
    cloud's subsample to the model's point count ``(n, 3) float32`` once drawn."""

    cloud: np.ndarray
    agent_pos: np.ndarray
    points: np.ndarray | None = None


class DP3SimPolicy:
    """One episode of a DP3 policy. obs ``point_cloud (N, 3|6)`` world m, ``agent_pos (Ds,)`` ->
    an action chunk ``(n_action_steps, Da) float32`` (see module doc).

    A cloud with more points than the model's is subsampled to its count by a random draw without
    replacement (rng seeded by ``seed``), once per frame and only when the frame is first stacked
    for a prediction: frames observed but dropped from the history draw nothing, so the draws,
    and the actions, do not depend on how many steps were observed beyond the history.
    """

    def __init__(self, policy, num_points: int, seed: int = 0) -> None:
        import torch

        self.policy, self.num_points = policy, num_points
        self.n_obs_steps = int(policy.config.n_obs_steps)
        self.device = next(policy.parameters()).device
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.history: deque[_Frame] = deque(maxlen=self.n_obs_steps)

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """Add one step's observation to the history (the first one fills it, as training pads)."""
        frame = _Frame(
            np.asarray(obs["point_cloud"], dtype=np.float32)[:, :3], np.asarray(obs["agent_pos"], dtype=np.float32)
        )
        if not self.history:
            self.history.extend([frame] * self.n_obs_steps)
        else:
            self.history.append(frame)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        import torch

        self.observe(obs)
        pc = np.stack([self._points(f) for f in self.history])  # (n_obs_steps, n, 3)
        state = np.stack([f.agent_pos for f in self.history])  # (n_obs_steps, Ds)
        batch = {
            OBS_POINT_CLOUD: torch.from_numpy(pc)[None].to(self.device),
            OBS_STATE: torch.from_numpy(state)[None].to(self.device),
        }
        with torch.no_grad():
            return self.policy.predict_action(batch, generator=self.generator)[ACTION][0].cpu().numpy()

    def _points(self, frame: _Frame) -> np.ndarray:
        if frame.points is None:
            pc = frame.cloud
            if len(pc) > self.num_points:
                pc = pc[np.sort(self.rng.choice(len(pc), self.num_points, replace=False))]
            frame.points = pc
        return frame.points


def dp3_factory(run: str | Path, device: str = "cpu") -> tuple[Callable, DatasetAttrs, int]:
    """Load a run (or an unpacked checkpoint) once; returns ``(factory, attrs, observe_points)`` where
    ``factory(context)`` starts an episode, ``attrs`` is the contract the policy speaks and
    ``observe_points`` the N the environment should sample each cloud to: the training dataset's own
    (the policy then draws its random subset, as training did; an FPS straight to the model's smaller
    count would be a differently spread cloud than any it trained on)."""
    from dockanywhere.core.training import load_policy

    path = Path(run).expanduser()
    doc = _run_json(path)
    policy = load_policy(path, device=device)
    ds = doc["metadata"]["dataset"]
    attrs = DatasetAttrs.from_dict(ds["attrs"])
    num_points = int(ds["points_per_frame"])
    observe = int(ds.get("recorded_points_per_frame", num_points))  # runs before it was recorded: as trained

    def factory(context) -> DP3SimPolicy:
        return DP3SimPolicy(policy, num_points, seed=int(context.env_seed))

    return factory, attrs, observe


def untrained_dp3(attrs: DatasetAttrs, preset: str = "simple_dp3", seed: int = 0, **overrides: Any):
    """A DP3 with fixed random weights that costs what a trained one of the same size costs, for timing
    the closed loop and for tests of it: its normaliser spans the simulator's workspace (clouds) and TCP
    poses 0.1 m around a point 15 cm above the table, pointing down (states and actions). ``attrs``: the
    contract layout its states and actions follow (rot6d rotation columns)."""
    import torch
    from dockanywhere.core.dataset.clouds import Workspace
    from dockanywhere.core.policies.dp3 import DP3Policy, MinMaxNormalizer, make_config

    torch.manual_seed(seed)
    Ds, Da = attrs.state.width, attrs.action.width
    ws = Workspace()
    pose = np.zeros(Da)
    pose[:3], pose[3:9] = (0.0, 0.0, 0.15), (1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
    lo, hi = pose - 0.1, pose + 0.1
    lo[-1], hi[-1] = -1.0, 1.0
    norm = MinMaxNormalizer.for_dims(Ds, Da).fit(
        {
            OBS_POINT_CLOUD: np.array([ws.low, ws.high]),
            OBS_STATE: np.stack([np.r_[lo, 0.0], np.r_[hi, 0.08]]),
            ACTION: np.stack([lo, hi]),
        }
    )
    return DP3Policy(make_config(preset, Ds, Da, **overrides), norm).eval()
