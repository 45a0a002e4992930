"""Training checkpoints without pickle: tensors in safetensors, everything else in JSON.

Layout under a run directory::

    checkpoints/latest.json                 {"name": "epoch_000010"}
    checkpoints/epoch_000010/
        policy.safetensors / policy.json    the policy (model + EMA + normaliser), see policies.dp3.serialization
        train_state.safetensors             optimizer/<param index>/<state name> (AdamW moments, step),
                                            history/step_loss, history/epoch_train_loss, history/epoch_val_loss
        train_state.json                    epoch, global step, LR-scheduler state, optimiser param groups,
                                            EMA scalars, counters, the run's settings

A checkpoint is written into a hidden sibling directory and renamed into place, then ``latest.json`` is
replaced atomically, so an interruption at any time leaves the previous checkpoint usable.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from ..policies.dp3 import DP3Policy
from ..policies.dp3.serialization import WEIGHTS_FILE, save_policy, state_dict_from_tensors
from .optim import Optimization

CHECKPOINTS = "checkpoints"
LATEST = "latest.json"
TRAIN_TENSORS = "train_state.safetensors"
TRAIN_JSON = "train_state.json"


@dataclass
class Progress:
    """Where a run stands: epochs completed, optimiser steps, measured training time and losses."""

    epoch: int = 0
    global_step: int = 0
    train_seconds: float = 0.0
    samples_seen: int = 0
    step_loss: list[float] = field(default_factory=list)
    epoch_train_loss: list[float] = field(default_factory=list)
    epoch_val_loss: list[float | None] = field(default_factory=list)

    @property
    def samples_per_s(self) -> float:
        return self.samples_seen / self.train_seconds if self.train_seconds > 0 else 0.0


def checkpoint_name(epoch: int) -> str:
    return f"epoch_{epoch:06d}"


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The directory named by ``checkpoints/latest.json``, or None when the run has none."""
    p = Path(run_dir) / CHECKPOINTS / LATEST
    if not p.is_file():
        return None
    d = p.parent / json.loads(p.read_text())["name"]
    return d if d.is_dir() else None


def _optimizer_split(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {}
    for idx, st in sd["state"].items():
        for name, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optimizer/{idx}/{name}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{idx}/{name}"] = v
    groups = [{k: list(v) if isinstance(v, tuple) else v for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def _optimizer_join(tensors: dict[str, torch.Tensor], doc: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("optimizer/"):
            _, idx, name = key.split("/", 2)
            state.setdefault(int(idx), {})[name] = v
    for key, v in doc["scalars"].items():
        idx, name = key.split("/", 1)
        state.setdefault(int(idx), {})[name] = v
    groups = [{k: tuple(v) if k == "betas" else v for k, v in g.items()} for g in doc["param_groups"]]
    return {"state": state, "param_groups": groups}


def _history_tensors(p: Progress) -> dict[str, torch.Tensor]:
    val = [math.nan if v is None else v for v in p.epoch_val_loss]
    return {
        "history/step_loss": torch.tensor(p.step_loss, dtype=torch.float64),
        "history/epoch_train_loss": torch.tensor(p.epoch_train_loss, dtype=torch.float64),
        "history/epoch_val_loss": torch.tensor(val, dtype=torch.float64),
    }


def save_checkpoint(
    run_dir: str | Path,
    policy: DP3Policy,
    optim: Optimization,
    progress: Progress,
    settings: dict[str, Any],
    metadata: dict[str, Any],
    keep: int = 2,
) -> Path:
    """Write the checkpoint of ``progress.epoch`` and point ``latest.json`` at it; keep the newest ``keep``."""
    root = Path(run_dir) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    name = checkpoint_name(progress.epoch)
    tmp = root / f".partial-{name}"
    shutil.rmtree(tmp, ignore_errors=True)
    ema_params = optim.ema.shadow_params if optim.ema is not None else None
    save_policy(tmp, policy, ema_params, metadata)
    opt_tensors, opt_doc = _optimizer_split(optim.optimizer)
    save_file({**opt_tensors, **_history_tensors(progress)}, str(tmp / TRAIN_TENSORS))
    sched = {k: v for k, v in optim.lr_scheduler.state_dict().items() if k != "lr_lambdas"}
    ema_doc = None
    if optim.ema is not None:
        ema_doc = {k: v for k, v in optim.ema.state_dict().items() if k != "shadow_params"}
    doc = {
        "epoch": progress.epoch,
        "global_step": progress.global_step,
        "train_seconds": progress.train_seconds,
        "samples_seen": progress.samples_seen,
        "lr_scheduler": sched,
        "optimizer": opt_doc,
        "ema": ema_doc,
        "settings": settings,
    }
    (tmp / TRAIN_JSON).write_text(json.dumps(doc, indent=2))
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    latest_tmp = root / f".{LATEST}.tmp"
    latest_tmp.write_text(json.dumps({"name": name}))
    os.replace(latest_tmp, root / LATEST)
    _prune(root, keep)
    return final


def _prune(root: Path, keep: int) -> None:
    done = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("epoch_"))
    for old in done[: max(len(done) - max(keep, 1), 0)]:
        shutil.rmtree(old, ignore_errors=True)


def read_train_state(ckpt: str | Path) -> dict[str, Any]:
    """The parsed ``train_state.json`` of a checkpoint."""
    return json.loads((Path(ckpt) / TRAIN_JSON).read_text())


def load_checkpoint(ckpt: str | Path, policy: DP3Policy, optim: Optimization) -> Progress:
    """Restore policy weights, EMA, optimiser and LR schedule in place; returns the saved progress."""
    ckpt = Path(ckpt)
    doc = read_train_state(ckpt)
    weights = load_file(str(ckpt / WEIGHTS_FILE))
    policy.load_state_dict(state_dict_from_tensors(weights, use_ema=False), strict=True)
    device = policy.device
    if optim.ema is not None:
        if doc["ema"] is None:
            raise ValueError(f"{ckpt}: saved without EMA, the config uses one")
        shadow = [weights["ema/" + n].to(device) for n, _ in policy.named_parameters()]
        optim.ema.load_state_dict({**doc["ema"], "shadow_params": shadow})
    tensors = load_file(str(ckpt / TRAIN_TENSORS))
    optim.optimizer.load_state_dict(_optimizer_join(tensors, doc["optimizer"]))
    sched = dict(doc["lr_scheduler"])
    sched["lr_lambdas"] = [None] * len(optim.lr_scheduler.lr_lambdas)
    optim.lr_scheduler.load_state_dict(sched)
    val = tensors["history/epoch_val_loss"].tolist()
    return Progress(
        epoch=int(doc["epoch"]),
        global_step=int(doc["global_step"]),
        train_seconds=float(doc["train_seconds"]),
        samples_seen=int(doc["samples_seen"]),
        step_loss=tensors["history/step_loss"].tolist(),
        epoch_train_loss=tensors["history/epoch_train_loss"].tolist(),
        epoch_val_loss=[None if math.isnan(v) else v for v in val],
    )
