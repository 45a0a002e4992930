"""Optimiser, LR schedule, EMA and one training step, as DP3 / Diffusion Policy do them.

AdamW over all policy parameters, diffusers' ``get_scheduler`` (cosine with warm-up by default), and
diffusers' ``EMAModel`` with DP3's warm-up decay ``1 - (1 + step / inv_gamma) ** -power`` (power 0.75),
clamped to ``[min_decay, max_decay]``. A step is: loss, backward, optimiser step, zero grads, LR step,
EMA step (DP3's order).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from diffusers.optimization import get_scheduler
from diffusers.training_utils import EMAModel

from ..policies.dp3 import DP3Policy


@dataclass
class Optimization:
    """What one training run steps: the optimiser, its LR schedule and the EMA (None without EMA)."""

    optimizer: torch.optim.AdamW
    lr_scheduler: torch.optim.lr_scheduler.LambdaLR
    ema: EMAModel | None


def make_optimization(policy: DP3Policy, total_steps: int) -> Optimization:
    """Build AdamW + LR schedule over ``total_steps`` + EMA from ``policy.config``."""
    c = policy.config
    opt = torch.optim.AdamW(
        policy.parameters(),
        lr=c.optimizer_lr,
        betas=c.optimizer_betas,
        eps=c.optimizer_eps,
        weight_decay=c.optimizer_weight_decay,
    )
    sched = get_scheduler(
        c.lr_scheduler, optimizer=opt, num_warmup_steps=c.lr_warmup_steps, num_training_steps=max(total_steps, 1)
    )
    ema = None
    if c.use_ema:
        ema = EMAModel(
            policy.parameters(),
            decay=c.ema_max_decay,
            min_decay=c.ema_min_decay,
            update_after_step=c.ema_update_after_step,
            use_ema_warmup=True,
            inv_gamma=c.ema_inv_gamma,
            power=c.ema_power,
            foreach=True,  # one fused update over all tensors: cheaper than a Python loop per parameter
        )
    return Optimization(opt, sched, ema)


def train_step(
    policy: DP3Policy,
    batch: Mapping[str, torch.Tensor],
    optim: Optimization,
    generator: torch.Generator | None = None,
) -> float:
    """One optimisation step on ``batch`` (already on the policy's device); returns the loss value."""
    policy.train()
    loss = policy.compute_loss(batch, generator=generator)
    loss.backward()
    optim.optimizer.step()
    optim.optimizer.zero_grad(set_to_none=True)
    optim.lr_scheduler.step()
    if optim.ema is not None:
        optim.ema.step(policy.parameters())
    return float(loss.detach())


def ema_policy(policy: DP3Policy, optim: Optimization) -> DP3Policy:
    """A copy of ``policy`` carrying the EMA weights (the policy itself when there is no EMA), eval mode."""
    if optim.ema is None:
        return policy.eval()
    out = copy.deepcopy(policy)
    optim.ema.copy_to(out.parameters())
    return out.eval()


def to_device(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Move every tensor of a batch (non-blocking: pinned host memory overlaps the copy on CUDA)."""
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}
