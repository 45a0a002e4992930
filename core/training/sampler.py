"""Episode-aware sequence windows over concatenated episodes (DP3's ``SequenceSampler``, vectorised).

A window is ``horizon`` consecutive frames of one episode. Windows may start up to ``pad_before``
frames before the episode's first frame and end up to ``pad_after`` frames after its last; frames
outside the episode repeat its edge frame (DP3 pads with ``pad_before = n_obs_steps - 1`` so that the
first action is predicted from a repeated first observation, and ``pad_after = n_action_steps - 1``
so that the last actions of an episode are still trained on). No window crosses an episode boundary.

Instead of copying and padding per sample, a window is stored as its ``(horizon,)`` row of global frame
indices (clipped to the episode), so a whole batch is gathered with one fancy index.
"""

from __future__ import annotations

import numpy as np


def episode_starts(episode_ends: np.ndarray) -> np.ndarray:
    """``(E,) int64`` first frame of every episode, from the contract's cumulative exclusive ends."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    return np.concatenate([[0], ends[:-1]]).astype(np.int64)


def val_episode_mask(n_episodes: int, val_ratio: float, seed: int = 0) -> np.ndarray:
    """``(E,) bool`` validation episodes, DP3's rule: ``round(E * val_ratio)`` of them, at least one when
    ``val_ratio > 0``, and always at least one training episode. Random but fixed by ``seed``."""
    if not 0.0 <= val_ratio < 1.0:
        raise ValueError(f"val_ratio: {val_ratio} outside [0, 1)")
    mask = np.zeros(n_episodes, dtype=bool)
    if val_ratio <= 0.0 or n_episodes < 2:
        return mask
    n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
    rng = np.random.default_rng(seed)
    mask[rng.choice(n_episodes, size=n_val, replace=False)] = True
    return mask


def window_indices(
    episode_ends: np.ndarray,
    horizon: int,
    pad_before: int = 0,
    pad_after: int = 0,
    episode_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """All windows of the selected episodes.

    Returns ``(W, horizon) int64`` global frame indices (edge frames repeated at the pads) and
    ``(W,) int64`` the episode of each window. An episode of L frames yields
    ``L - horizon + pad_before + pad_after + 1`` windows (none when that is <= 0, as in DP3).
    """
    if horizon < 1 or pad_before < 0 or pad_after < 0:
        raise ValueError(f"window: need horizon >= 1 and pads >= 0, got {horizon}, {pad_before}, {pad_after}")
    ends = np.asarray(episode_ends, dtype=np.int64)
    starts = episode_starts(ends)
    keep = np.ones(len(ends), dtype=bool) if episode_mask is None else np.asarray(episode_mask, dtype=bool)
    if keep.shape != ends.shape:
        raise ValueError(f"episode_mask: shape {keep.shape}, need ({len(ends)},)")
    lengths = ends - starts
    counts = np.where(keep, np.maximum(lengths - horizon + pad_before + pad_after + 1, 0), 0)
    episode = np.repeat(np.arange(len(ends), dtype=np.int64), counts)
    # offset of each window's first frame within its episode: -pad_before, -pad_before + 1, ...
    first = np.arange(counts.sum(), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts) - pad_before
    local = first[:, None] + np.arange(horizon, dtype=np.int64)[None, :]
    local = np.clip(local, 0, (lengths[episode] - 1)[:, None])
    return local + starts[episode][:, None], episode
