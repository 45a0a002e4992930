"""Open-loop evaluation: predict action chunks on dataset windows and compare with the recorded actions.

For every window (the same DP3 windows training uses, padding included) the policy sees the window's
first ``n_obs_steps`` observations and predicts a chunk; the ``n_action_steps`` executed actions are
compared with the recorded ones at the same frames. Errors are in data units: the position columns
of the contract action (``attrs.action.pos``) give metres.
"""

from __future__ import annotations

import numpy as np
import torch

from ..policies.constants import ACTION, OBS_POINT_CLOUD, OBS_STATE
from ..policies.dp3 import DP3Policy
from .data import ContractArrays
from .sampler import window_indices


@torch.no_grad()
def open_loop_errors(
    policy: DP3Policy,
    arrays: ContractArrays,
    episode_mask: np.ndarray | None = None,
    stride: int = 1,
    batch_size: int = 64,
    seed: int = 0,
) -> dict[str, float]:
    """Position and gripper errors of the executed chunk, over every ``stride``-th window.

    Returns ``position_error_mean_m`` / ``_p90_m`` / ``_max_m`` (Euclidean, per executed step),
    ``gripper_error_mean`` (absolute, gripper units) and ``windows``.
    """
    c = policy.config
    found, _ = window_indices(arrays.episode_ends, c.horizon, c.n_obs_steps - 1, c.n_action_steps - 1, episode_mask)
    idx = torch.from_numpy(found[::stride])
    if len(idx) == 0:
        raise ValueError("open-loop evaluation: no window")
    pc, st, ac = (torch.from_numpy(a) for a in (arrays.point_cloud, arrays.state, arrays.action))
    p0, p1 = arrays.attrs.action.pos
    g0, g1 = arrays.attrs.action.gripper
    s = c.action_start
    device = policy.device
    gen = torch.Generator(device=device).manual_seed(seed)
    pos_err, grip_err = [], []
    policy.eval()
    for b in range(0, len(idx), batch_size):
        rows = idx[b : b + batch_size]
        seen = rows[:, : c.n_obs_steps]
        obs = {OBS_POINT_CLOUD: pc[seen].to(device), OBS_STATE: st[seen].to(device)}
        pred = policy.predict_action(obs, generator=gen)[ACTION].cpu()  # (B, n_action_steps, Da)
        truth = ac[rows[:, s : s + c.n_action_steps]]
        pos_err.append(torch.linalg.vector_norm(pred[..., p0:p1] - truth[..., p0:p1], dim=-1).flatten())
        grip_err.append((pred[..., g0:g1] - truth[..., g0:g1]).abs().flatten())
    pe = torch.cat(pos_err).double()
    ge = torch.cat(grip_err).double()
    return {
        "position_error_mean_m": float(pe.mean()),
        "position_error_p90_m": float(torch.quantile(pe, 0.9)),
        "position_error_max_m": float(pe.max()),
        "gripper_error_mean": float(ge.mean()) if ge.numel() else 0.0,
        "windows": int(len(idx)),
    }
