"""The FiLM-conditioned 1-D temporal UNet of Diffusion Policy / DP3 (``ConditionalUnet1D``).

Tensors run as ``(B, C, T)`` inside (convolutions over time); the public forward takes and returns
``(B, T, Da)``. Every residual block is Conv1d-GroupNorm-Mish twice, with the condition (sinusoidal
diffusion-step embedding passed through an MLP, concatenated with the global observation condition)
mapped to a per-channel scale and bias applied after the first convolution (FiLM). Levels but the last
halve the horizon (stride-2 conv); the up path concatenates the skip, then doubles it back (transposed
conv), as in the original (where the finest skip is never consumed).

``blocks_per_level`` / ``mid_blocks`` are 2 / 2 for DP3 and 1 / 1 for Simple DP3.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import cast

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    """Transformer-style embedding of the (integer) diffusion step: ``(B,)`` -> ``(B, dim)``."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * (-math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d ('same' padding) -> GroupNorm -> Mish: ``(B, C_in, T)`` -> ``(B, C_out, T)``."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int = 8):
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM between them and a (1x1 conv) residual.

    x ``(B, C_in, T)``, cond ``(B, cond_dim)`` -> ``(B, C_out, T)``.
    """

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.conv1 = Conv1dBlock(c_in, c_out, kernel_size, n_groups)
        self.conv2 = Conv1dBlock(c_out, c_out, kernel_size, n_groups)
        # FiLM: one Linear gives scale and bias for every output channel
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.conv1(x)
        film = self.cond_encoder(cond).view(cond.shape[0], 2, self.c_out, 1)
        out = film[:, 0] * out + film[:, 1]
        out = self.conv2(out)
        return out + self.residual(x)


class _Level(nn.Module):
    """One UNet level: ``n`` residual blocks then a resampling layer (or Identity)."""

    def __init__(self, blocks: list[ConditionalResidualBlock1D], resample: nn.Module):
        super().__init__()
        self.blocks = nn.ModuleList(blocks)
        self.resample = resample

    def run_blocks(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x, cond)
        return x


class ConditionalUnet1D(nn.Module):
    """Denoiser ``eps/x0 = f(noisy actions, diffusion step, global condition)``.

    input_dim: action width Da; global_cond_dim: observation condition width (DP3: 128 * n_obs_steps).
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (512, 1024, 2048),
        diffusion_step_embed_dim: int = 128,
        kernel_size: int = 5,
        n_groups: int = 8,
        blocks_per_level: int = 2,
        mid_blocks: int = 2,
    ):
        super().__init__()
        dsed = diffusion_step_embed_dim
        self.step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed)
        )
        cond_dim = dsed + global_cond_dim

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        dims = [input_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            blocks = [block(c_in, c_out)] + [block(c_out, c_out) for _ in range(blocks_per_level - 1)]
            last = i == len(pairs) - 1
            self.down.append(_Level(blocks, nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, 2, 1)))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]) for _ in range(mid_blocks)])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(pairs[1:]):
            # input: the coarser features concatenated with this level's skip (2 * c_out channels)
            blocks = [block(2 * c_out, c_in)] + [block(c_in, c_in) for _ in range(blocks_per_level - 1)]
            self.up.append(_Level(blocks, nn.ConvTranspose1d(c_in, c_in, 4, 2, 1)))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], input_dim, 1)
        )

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        """sample ``(B, T, Da)``, timestep ``(B,)`` / scalar int64, global_cond ``(B, G)`` -> ``(B, T, Da)``."""
        B = sample.shape[0]
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.reshape(1).expand(B) if t.ndim == 0 else t
        cond = torch.cat([self.step_encoder(t), global_cond], dim=-1)
        x = sample.transpose(1, 2)  # (B, Da, T): convolve over time
        skips = []
        for level in cast("Iterable[_Level]", self.down):
            x = level.run_blocks(x, cond)
            skips.append(x)
            x = level.resample(x)
        for block in self.mid:
            x = block(x, cond)
        for level in cast("Iterable[_Level]", self.up):
            x = torch.cat([x, skips.pop()], dim=1)
            x = level.resample(level.run_blocks(x, cond))
        return self.final(x).transpose(1, 2)
