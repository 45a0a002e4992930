"""Min-max normaliser to [-1, 1], fitted per channel on the data (DP3's ``LinearNormalizer``, mode limits).

For every key (``point_cloud`` xyz, ``agent_pos``, ``action``) and every last-axis channel c:
``y = x * scale[c] + offset[c]`` with ``scale = 2 / (max - min)`` and ``offset = -1 - scale * min``,
so the data range maps onto [-1, 1]. A channel whose range is below ``range_eps`` (a constant
column, e.g. an unused rotation angle) gets ``scale = 1`` and is centred on 0, as in DP3, instead of
being blown up by a tiny range.

The parameters are buffers of this module, so they travel with ``state_dict`` (safetensors) and
``.to(device)``; the data minima and maxima are kept too for inspection.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

from ..constants import ACTION, NORMALIZED_KEYS, OBS_POINT_CLOUD, OBS_STATE


class MinMaxNormalizer(nn.Module):
    """Per-key, per-channel affine map to [-1, 1].

    dims: channels per key, e.g. ``{"point_cloud": 3, "agent_pos": 7, "action": 7}``. A new
    normaliser is the identity until :meth:`fit` (or ``load_state_dict``) sets it.
    """

    fitted: torch.Tensor  # a registered buffer

    def __init__(self, dims: Mapping[str, int], range_eps: float = 1e-4):
        super().__init__()
        if set(dims) != set(NORMALIZED_KEYS):
            raise ValueError(f"normaliser: need dims for {list(NORMALIZED_KEYS)}, got {sorted(dims)}")
        self.dims = {k: int(dims[k]) for k in NORMALIZED_KEYS}
        self.range_eps = float(range_eps)
        for k, d in self.dims.items():
            self.register_buffer(f"{k}_scale", torch.ones(d))
            self.register_buffer(f"{k}_offset", torch.zeros(d))
            self.register_buffer(f"{k}_min", torch.full((d,), -1.0))
            self.register_buffer(f"{k}_max", torch.ones(d))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @classmethod
    def for_dims(cls, state_dim: int, action_dim: int, range_eps: float = 1e-4) -> MinMaxNormalizer:
        """An (unfitted) normaliser for xyz point clouds, ``Ds`` states and ``Da`` actions."""
        return cls({OBS_POINT_CLOUD: 3, OBS_STATE: state_dim, ACTION: action_dim}, range_eps)

    @torch.no_grad()
    def fit(self, data: Mapping[str, np.ndarray | torch.Tensor]) -> MinMaxNormalizer:
        """Fit on arrays ``(..., C)`` per key (point clouds ``(T, N, 3)``, states ``(T, Ds)``, actions ``(T, Da)``)."""
        for k, d in self.dims.items():
            x = data[k]
            x = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
            if x.shape[-1] < d or x.size == 0:
                raise ValueError(f"normaliser: {k} has shape {x.shape}, need (..., {d}) with data")
            flat = x[..., :d].reshape(-1, d).astype(np.float64)  # float64: exact extremes for big arrays
            lo, hi = flat.min(axis=0), flat.max(axis=0)
            span = hi - lo
            flat_dim = span < self.range_eps
            scale = np.where(flat_dim, 1.0, 2.0 / np.where(flat_dim, 1.0, span))
            offset = np.where(flat_dim, -lo, -1.0 - scale * lo)  # a constant channel maps to 0
            for name, v in (("scale", scale), ("offset", offset), ("min", lo), ("max", hi)):
                getattr(self, f"{k}_{name}").copy_(torch.as_tensor(v, dtype=torch.float32))
        self.fitted.fill_(True)
        return self

    def _params(self, key: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self.dims:
            raise KeyError(f"normaliser: unknown key {key!r}")
        if x.shape[-1] != self.dims[key]:
            raise ValueError(f"normaliser: {key} has {x.shape[-1]} channels, fitted on {self.dims[key]}")
        return getattr(self, f"{key}_scale"), getattr(self, f"{key}_offset")

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """``(..., C)`` data units -> ``(..., C)`` in [-1, 1] (on the fitted range)."""
        scale, offset = self._params(key, x)
        return x * scale + offset

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`: ``(..., C)`` normalised -> data units."""
        scale, offset = self._params(key, y)
        return (y - offset) / scale

    def normalize_dict(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Normalise every known key present in ``batch`` (point clouds cut to xyz first)."""
        out = {}
        for k, v in batch.items():
            if k == OBS_POINT_CLOUD:
                v = v[..., :3]
            out[k] = self.normalize(k, v) if k in self.dims else v
        return out

    def extra_repr(self) -> str:
        return f"dims={self.dims}, range_eps={self.range_eps}, fitted={bool(self.fitted)}"
