"""DP3 configuration: one typed, validated dataclass and the two presets of the original paper.

Defaults follow 3D Diffusion Policy (Ze et al. 2024, ``config/dp3.yaml``): horizon 16, 2 observation
steps, 8 executed action steps, a PointNet-style xyz encoder with LayerNorm (64-d output), a state MLP
(64, 64), a FiLM-conditioned 1-D UNet (diffusion-step embedding 128, kernel 5, 8 groups), DDIM with 100
training and 10 inference steps, ``squaredcos_cap_v2`` betas, ``prediction_type="sample"``, AdamW
(1e-4, betas (0.95, 0.999), weight decay 1e-6), cosine LR with 500 warm-up steps, EMA power 0.75.

Presets (:data:`PRESETS`, :func:`make_config`):

- ``dp3``: down dims (512, 1024, 2048), two residual blocks per UNet level, two in the middle.
- ``simple_dp3``: down dims (128, 256, 384), one residual block per level and one in the middle
  (what the original ``SimpleDP3`` and its ``simple_conditional_unet1d`` do).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
PREDICTION_TYPES = ("sample", "epsilon")
LR_SCHEDULES = ("cosine", "constant", "constant_with_warmup", "linear")


def _ints(name: str, value: Any, *, min_len: int = 1) -> tuple[int, ...]:
    """A tuple of positive ints (lists from JSON are accepted) or ValueError naming the field."""
    try:
        out = tuple(value)
    except TypeError:
        raise ValueError(f"{name}: need a sequence of positive integers, got {value!r}") from None
    if len(out) < min_len or any(isinstance(v, bool) or not isinstance(v, int) or v <= 0 for v in out):
        raise ValueError(f"{name}: need at least {min_len} positive integers, got {value!r}")
    return out


def _positive_int(name: str, value: Any, *, zero_ok: bool = False) -> None:
    low = 0 if zero_ok else 1
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}: need an integer >= {low}, got {value!r}")


def _number(name: str, value: Any, low: float, high: float, *, open_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: need a number, got {value!r}")
    v = float(value)
    if v < low or v > high or (open_low and v == low):
        raise ValueError(f"{name}: {v} outside {'(' if open_low else '['}{low}, {high}]")
    return v


@dataclass
class DP3Config:
    """Everything that defines a DP3 policy and its optimiser (saved as JSON next to the weights).

    state_dim / action_dim: widths ``Ds`` / ``Da`` of the contract's ``data/state`` and ``data/action``
    (filled from the dataset by the trainer). Point clouds are xyz only (``(N, 3)``), as in DP3 without
    colour.
    """

    state_dim: int
    action_dim: int
    # --- temporal layout (DP3 names) ---------------------------------------------------------
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    # --- observation encoder -----------------------------------------------------------------
    pointnet_channels: tuple[int, ...] = (64, 128, 256)
    encoder_output_dim: int = 64
    state_mlp_dims: tuple[int, ...] = (64, 64)
    # --- conditional UNet ----------------------------------------------------------------------
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    blocks_per_level: int = 2
    mid_blocks: int = 2
    diffusion_step_embed_dim: int = 128
    kernel_size: int = 5
    n_groups: int = 8
    # --- noise scheduler (diffusers DDIMScheduler) -------------------------------------------
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_start: float = 1e-4
    beta_end: float = 0.02
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "sample"
    # --- normaliser ----------------------------------------------------------------------------
    range_eps: float = 1e-4
    # --- optimisation presets (LeRobot keeps these with the policy) ---------------------------
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-6
    lr_scheduler: str = "cosine"
    lr_warmup_steps: int = 500
    use_ema: bool = True
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    ema_min_decay: float = 0.0
    ema_update_after_step: int = 0
    preset: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "state_dim",
            "action_dim",
            "horizon",
            "n_obs_steps",
            "n_action_steps",
            "encoder_output_dim",
            "blocks_per_level",
            "diffusion_step_embed_dim",
            "kernel_size",
            "n_groups",
            "num_train_timesteps",
            "num_inference_steps",
        ):
            _positive_int(name, getattr(self, name))
        for name in ("mid_blocks", "lr_warmup_steps", "ema_update_after_step"):
            _positive_int(name, getattr(self, name), zero_ok=True)
        self.pointnet_channels = _ints("pointnet_channels", self.pointnet_channels)
        self.state_mlp_dims = _ints("state_mlp_dims", self.state_mlp_dims)
        self.down_dims = _ints("down_dims", self.down_dims)
        self._check_layout()
        self._check_scheduler()
        self._check_optimizer()

    def _check_layout(self) -> None:
        if self.n_obs_steps > self.horizon:
            raise ValueError(f"n_obs_steps: {self.n_obs_steps} exceeds horizon {self.horizon}")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_action_steps: actions n_obs_steps-1 .. n_obs_steps-1+{self.n_action_steps} "
                f"run past horizon {self.horizon}"
            )
        # every level but the last halves the time axis; the up path doubles it back
        factor = 2 ** (len(self.down_dims) - 1)
        if self.horizon % factor:
            raise ValueError(f"horizon: {self.horizon} must be divisible by {factor} for {len(self.down_dims)} levels")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: need an odd size ('same' padding), got {self.kernel_size}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError(f"down_dims: {d} not divisible by n_groups {self.n_groups} (GroupNorm)")
        if self.diffusion_step_embed_dim % 2 or self.diffusion_step_embed_dim < 4:
            raise ValueError(f"diffusion_step_embed_dim: need an even size >= 4, got {self.diffusion_step_embed_dim}")

    def _check_scheduler(self) -> None:
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps: {self.num_inference_steps} exceeds "
                f"num_train_timesteps {self.num_train_timesteps}"
            )
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f"beta_schedule: {self.beta_schedule!r} not one of {BETA_SCHEDULES}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(f"prediction_type: {self.prediction_type!r} not one of {PREDICTION_TYPES}")
        _number("beta_start", self.beta_start, 0.0, 1.0, open_low=True)
        _number("beta_end", self.beta_end, self.beta_start, 1.0)
        if not isinstance(self.clip_sample, bool):
            raise ValueError(f"clip_sample: need a bool, got {self.clip_sample!r}")
        _number("range_eps", self.range_eps, 0.0, 1.0, open_low=True)

    def _check_optimizer(self) -> None:
        _number("optimizer_lr", self.optimizer_lr, 0.0, 1.0, open_low=True)
        betas = tuple(self.optimizer_betas)
        if len(betas) != 2:
            raise ValueError(f"optimizer_betas: need two numbers, got {self.optimizer_betas!r}")
        self.optimizer_betas = (
            _number("optimizer_betas[0]", betas[0], 0.0, 1.0),
            _number("optimizer_betas[1]", betas[1], 0.0, 1.0),
        )
        _number("optimizer_eps", self.optimizer_eps, 0.0, 1.0, open_low=True)
        _number("optimizer_weight_decay", self.optimizer_weight_decay, 0.0, 1.0)
        if self.lr_scheduler not in LR_SCHEDULES:
            raise ValueError(f"lr_scheduler: {self.lr_scheduler!r} not one of {LR_SCHEDULES}")
        if not isinstance(self.use_ema, bool):
            raise ValueError(f"use_ema: need a bool, got {self.use_ema!r}")
        _number("ema_power", self.ema_power, 0.0, 10.0, open_low=True)
        _number("ema_inv_gamma", self.ema_inv_gamma, 0.0, 1e9, open_low=True)
        _number("ema_max_decay", self.ema_max_decay, 0.0, 1.0)
        _number("ema_min_decay", self.ema_min_decay, 0.0, self.ema_max_decay)

    # --- derived sizes ---------------------------------------------------------------------------
    @property
    def obs_feature_dim(self) -> int:
        """Per-step observation feature: point-cloud code + state code (DP3: 64 + 64 = 128)."""
        return self.encoder_output_dim + self.state_mlp_dims[-1]

    @property
    def global_cond_dim(self) -> int:
        """UNet global condition: the features of the ``n_obs_steps`` observation steps, concatenated."""
        return self.obs_feature_dim * self.n_obs_steps

    @property
    def action_start(self) -> int:
        """Index in the predicted horizon of the first executed action (the last observed step)."""
        return self.n_obs_steps - 1

    # --- JSON ------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples become lists)."""
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DP3Config:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError (a typo must not pass silently)."""
        known = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"DP3Config: unknown keys {extra}")
        return cls(**d)


PRESETS: dict[str, dict[str, Any]] = {
    "dp3": {"down_dims": (512, 1024, 2048), "blocks_per_level": 2, "mid_blocks": 2},
    "simple_dp3": {"down_dims": (128, 256, 384), "blocks_per_level": 1, "mid_blocks": 1},
}

#: overrides of ``simple_dp3`` that train in minutes on a CPU (~0.75 M parameters): a narrowed point
#: encoder and UNet and a higher constant learning rate after a short warm-up
CPU_OVERRIDES: dict[str, Any] = {
    "down_dims": (64, 128),
    "diffusion_step_embed_dim": 32,
    "pointnet_channels": (32, 64, 128),
    "optimizer_lr": 3e-3,
    "lr_warmup_steps": 10,
    "lr_scheduler": "constant_with_warmup",
}


def make_config(preset: str, state_dim: int, action_dim: int, **overrides: Any) -> DP3Config:
    """A :class:`DP3Config` from a preset name (``dp3`` or ``simple_dp3``) with field overrides."""
    if preset not in PRESETS:
        raise ValueError(f"preset: {preset!r} not one of {sorted(PRESETS)}")
    kw: dict[str, Any] = {**PRESETS[preset], **overrides}
    return DP3Config(state_dim=state_dim, action_dim=action_dim, preset=preset, **kw)
