"""DP3 training on contract datasets: windows and loaders, the training loop, checkpoints, benchmarks.

Names are imported lazily (PEP 562), so ``dockanywhere.core.training.cli`` (the CLI wiring) can be
imported without torch; ``from dockanywhere.core.training import train`` loads it on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "bench_training": ".bench",
    "Progress": ".checkpoint",
    "latest_checkpoint": ".checkpoint",
    "ContractArrays": ".data",
    "DP3SequenceDataset": ".data",
    "load_contract_arrays": ".data",
    "make_dataloader": ".data",
    "make_datasets": ".data",
    "open_loop_errors": ".evaluate",
    "Optimization": ".optim",
    "ema_policy": ".optim",
    "make_optimization": ".optim",
    "train_step": ".optim",
    "plot_loss_curve": ".plots",
    "val_episode_mask": ".sampler",
    "window_indices": ".sampler",
    "TrainResult": ".trainer",
    "TrainSettings": ".trainer",
    "load_policy": ".trainer",
    "resolve_device": ".trainer",
    "train": ".trainer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value  # cache: later look-ups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
