"""Training data: a contract-v1 dataset in memory, as DP3 windows for a torch DataLoader.

:func:`load_contract_arrays` reads every (selected) episode through the project's reader, so the
arrays are world-frame with absolute actions whatever the source layout (a ``describe`` file turns a
delta / base-frame source into that), keeps xyz only and optionally subsamples the points. DP3 loads
its whole replay buffer into memory too; 1024 points x 3 floats is 12 KB a frame.

:class:`DP3SequenceDataset` serves windows from :mod:`.sampler`; it implements ``__getitems__`` so a
DataLoader built by :func:`make_dataloader` gathers a whole batch with one fancy index per key (no
per-sample or per-point Python loop).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..dataset import DatasetAttrs, open_dataset
from ..policies.constants import ACTION, OBS_POINT_CLOUD, OBS_STATE
from .sampler import episode_starts, val_episode_mask, window_indices


@dataclass
class ContractArrays:
    """Selected episodes of a dataset, concatenated (T frames, N points).

    point_cloud ``(T, N, 3) float32`` world xyz m; state ``(T, Ds) float32``; action ``(T, Da) float32``
    absolute world-frame; episode_ends ``(E,) int64`` cumulative exclusive ends; episodes ``(E,) int64``
    the source dataset's index of each; attrs the dataset attribute (action mode absolute).
    """

    point_cloud: np.ndarray
    state: np.ndarray
    action: np.ndarray
    episode_ends: np.ndarray
    episodes: np.ndarray
    attrs: DatasetAttrs
    path: str
    #: points per frame in the dataset itself (N above may be a random subset of them)
    recorded_points: int = 0

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_frames(self) -> int:
        return int(self.state.shape[0])

    def normalizer_data(self) -> dict[str, np.ndarray]:
        """What the normaliser is fitted on: all frames of every key (as DP3 does)."""
        return {OBS_POINT_CLOUD: self.point_cloud, OBS_STATE: self.state, ACTION: self.action}


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(T, N, 3)`` -> ``(T, n, 3)``: a random subset of points per frame, drawn without replacement."""
    T, N, _ = points.shape
    keys = rng.random((T, N))
    pick = np.argpartition(keys, n - 1, axis=1)[:, :n]
    pick.sort(axis=1)  # keep the source point order (irrelevant to PointNet, nicer to inspect)
    return np.take_along_axis(points, pick[:, :, None], axis=1)


def load_contract_arrays(
    path: str | Path,
    describe: Any = None,
    episodes: Sequence[int] | None = None,
    num_points: int | None = None,
    seed: int = 0,
) -> ContractArrays:
    """Read a contract dataset into memory.

    describe: description for a source without the ``dockanywhere`` attribute (YAML path or dict).
    episodes: which episodes (default all). num_points: keep this many points per frame (random,
    fixed by ``seed``); None keeps all N.
    """
    ds = open_dataset(path, describe)
    sel = list(range(ds.num_episodes)) if episodes is None else [int(e) for e in episodes]
    if not sel:
        raise ValueError("episodes: empty selection")
    for e in sel:
        if not 0 <= e < ds.num_episodes:
            raise ValueError(f"episodes: {e} out of range ({ds.num_episodes} episodes)")
    n_pts = ds.num_points if num_points is None else int(num_points)
    if not 1 <= n_pts <= ds.num_points:
        raise ValueError(f"num_points: {num_points} outside 1..{ds.num_points} (points per frame in the dataset)")
    rng = np.random.default_rng(seed)
    pcs, states, actions, lengths = [], [], [], []
    for e in sel:
        ep = ds.episode(e)
        pc = np.ascontiguousarray(ep.point_cloud[..., :3], dtype=np.float32)
        pcs.append(_subsample(pc, n_pts, rng) if n_pts < pc.shape[1] else pc)
        states.append(ep.state)
        actions.append(ep.action)
        lengths.append(ep.num_frames)
    return ContractArrays(
        point_cloud=np.concatenate(pcs),
        state=np.concatenate(states).astype(np.float32),
        action=np.concatenate(actions).astype(np.float32),
        episode_ends=np.cumsum(lengths).astype(np.int64),
        episodes=np.asarray(sel, dtype=np.int64),
        attrs=ds.attrs,
        path=str(ds.path),
        recorded_points=ds.num_points,
    )


class DP3SequenceDataset(Dataset):
    """DP3 windows over :class:`ContractArrays`.

    Item i: ``point_cloud (P, N, 3)``, ``agent_pos (horizon, Ds)``, ``action (horizon, Da)`` float32
    tensors, where P = ``point_cloud_steps`` (default ``horizon``; the policy reads only the first
    ``n_obs_steps``, so the trainer passes that to gather 8x fewer points).
    """

    def __init__(
        self,
        arrays: ContractArrays,
        horizon: int,
        pad_before: int = 0,
        pad_after: int = 0,
        episode_mask: np.ndarray | None = None,
        point_cloud_steps: int | None = None,
    ):
        self.arrays = arrays
        self.horizon = horizon
        self.indices, self.window_episode = window_indices(
            arrays.episode_ends, horizon, pad_before, pad_after, episode_mask
        )
        self.point_cloud_steps = horizon if point_cloud_steps is None else int(point_cloud_steps)
        if not 1 <= self.point_cloud_steps <= horizon:
            raise ValueError(f"point_cloud_steps: {point_cloud_steps} outside 1..{horizon}")
        # torch views of the numpy arrays (no copy) so a batch gather is a single torch index op
        self._pc = torch.from_numpy(arrays.point_cloud)
        self._state = torch.from_numpy(arrays.state)
        self._action = torch.from_numpy(arrays.action)
        self._idx = torch.from_numpy(self.indices)

    def __len__(self) -> int:
        return int(self._idx.shape[0])

    def _gather(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """rows ``(B, horizon) int64`` frame indices -> batched tensors."""
        return {
            OBS_POINT_CLOUD: self._pc[rows[:, : self.point_cloud_steps]],
            OBS_STATE: self._state[rows],
            ACTION: self._action[rows],
        }

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"window {i} out of range ({len(self)} windows)")
        return {k: v[0] for k, v in self._gather(self._idx[i].unsqueeze(0)).items()}

    def __getitems__(self, items: Sequence[int]) -> dict[str, torch.Tensor]:
        """A whole batch at once (torch's fetcher calls this): ``{key: (B, ...)}``."""
        return self._gather(self._idx[torch.as_tensor(list(items), dtype=torch.long)])


def _batched(batch: Any) -> Mapping[str, torch.Tensor]:
    """collate_fn for ``__getitems__``: the batch is already stacked."""
    return batch


def make_dataloader(
    dataset: DP3SequenceDataset,
    batch_size: int,
    shuffle: bool,
    generator: torch.Generator | None = None,
    drop_last: bool = False,
    pin_memory: bool = False,
) -> DataLoader:
    """A single-process DataLoader over ``dataset`` (the data is in memory; workers would only copy it).

    generator: drives the shuffle (seed it per epoch for reproducible, resumable order).
    """
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle,
        generator=generator,
        drop_last=drop_last,
        collate_fn=_batched,
        num_workers=0,
        pin_memory=pin_memory,
    )


def make_datasets(
    arrays: ContractArrays,
    horizon: int,
    n_obs_steps: int,
    n_action_steps: int,
    val_ratio: float = 0.0,
    seed: int = 0,
    point_cloud_steps: int | None = None,
) -> tuple[DP3SequenceDataset, DP3SequenceDataset | None]:
    """Train and (if ``val_ratio > 0``) validation datasets, split by episode, DP3's padding."""
    val = val_episode_mask(arrays.num_episodes, val_ratio, seed)

    def split(mask: np.ndarray) -> DP3SequenceDataset:
        return DP3SequenceDataset(
            arrays,
            horizon=horizon,
            pad_before=n_obs_steps - 1,
            pad_after=n_action_steps - 1,
            episode_mask=mask,
            point_cloud_steps=point_cloud_steps,
        )

    train = split(~val)
    if len(train) == 0:
        raise ValueError(f"dataset: no training window (episodes too short for horizon {horizon})")
    return train, (split(val) if val.any() else None)


__all__ = [
    "ContractArrays",
    "DP3SequenceDataset",
    "episode_starts",
    "load_contract_arrays",
    "make_dataloader",
    "make_datasets",
]
