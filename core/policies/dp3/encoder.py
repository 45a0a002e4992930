"""DP3's observation encoder: a PointNet-style xyz encoder and a state MLP.

Architecture as in 3D Diffusion Policy (``PointNetEncoderXYZ`` with ``use_layernorm`` and
``final_norm="layernorm"``, ``DP3Encoder`` with ``state_mlp_size=(64, 64)``):

- per point: Linear(3, 64)-LN-ReLU-Linear(64, 128)-LN-ReLU-Linear(128, 256)-LN-ReLU,
  max over points, then Linear(256, 64)-LN;
- state: Linear(Ds, 64)-ReLU-Linear(64, 64) (no activation after the last layer);
- output: the two codes concatenated, ``(B, 64 + 64)``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from ..constants import OBS_POINT_CLOUD, OBS_STATE


class PointNetEncoderXYZ(nn.Module):
    """Permutation-invariant point-cloud code.

    channels: per-point MLP widths (DP3: 64, 128, 256); out_dim: code size (DP3: 64).
    """

    def __init__(self, channels: tuple[int, ...] = (64, 128, 256), out_dim: int = 64):
        super().__init__()
        layers: list[nn.Module] = []
        width = 3  # xyz only: DP3 found colour hurts generalisation
        for c in channels:
            layers += [nn.Linear(width, c), nn.LayerNorm(c), nn.ReLU()]
            width = c
        self.mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(width, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points ``(B, N, 3) float32`` (normalised xyz) -> ``(B, out_dim) float32``."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"point cloud: shape {tuple(points.shape)}, need (B, N, 3)")
        per_point = self.mlp(points)  # (B, N, C)
        pooled = per_point.max(dim=1).values  # max-pool: order of points does not matter
        return self.projection(pooled)


def state_mlp(state_dim: int, dims: tuple[int, ...] = (64, 64)) -> nn.Sequential:
    """DP3's ``create_mlp``: Linear-ReLU for every hidden width, then a bare Linear to ``dims[-1]``."""
    layers: list[nn.Module] = []
    width = state_dim
    for d in dims[:-1]:
        layers += [nn.Linear(width, d), nn.ReLU()]
        width = d
    layers.append(nn.Linear(width, dims[-1]))
    return nn.Sequential(*layers)


class DP3Encoder(nn.Module):
    """Encode one observation step: point cloud and state -> ``(B, encoder_out + state_out)``."""

    def __init__(
        self,
        state_dim: int,
        pointnet_channels: tuple[int, ...] = (64, 128, 256),
        encoder_output_dim: int = 64,
        state_mlp_dims: tuple[int, ...] = (64, 64),
    ):
        super().__init__()
        self.point_encoder = PointNetEncoderXYZ(pointnet_channels, encoder_output_dim)
        self.state_mlp = state_mlp(state_dim, state_mlp_dims)
        self.output_dim = encoder_output_dim + state_mlp_dims[-1]

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """obs: ``point_cloud (B, N, 3)``, ``agent_pos (B, Ds)`` (normalised) -> ``(B, output_dim) float32``."""
        points = obs[OBS_POINT_CLOUD][..., :3]
        return torch.cat([self.point_encoder(points), self.state_mlp(obs[OBS_STATE])], dim=-1)
