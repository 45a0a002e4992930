"""DP3Policy: 3D Diffusion Policy (Ze et al. 2024) over contract datasets.

Observation steps are encoded separately (:class:`~.encoder.DP3Encoder`) and concatenated into one
global condition; a FiLM UNet (:class:`~.unet.ConditionalUnet1D`) denoises a whole horizon of actions
with diffusers' ``DDIMScheduler``. Everything the network sees is min-max normalised to [-1, 1]
(:class:`~.normalizer.MinMaxNormalizer`, part of the module so it is saved with the weights).

Time layout (DP3 / Diffusion Policy): a training window covers ``horizon`` frames starting at the
first observed step; observations are its first ``n_obs_steps`` frames; at inference the executed
actions are ``action_pred[:, n_obs_steps - 1 : n_obs_steps - 1 + n_action_steps]``, i.e. they start at
the current (last observed) step.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from ..constants import ACTION, ACTION_PRED, OBS_POINT_CLOUD, OBS_STATE
from .configuration import DP3Config
from .encoder import DP3Encoder
from .normalizer import MinMaxNormalizer
from .unet import ConditionalUnet1D


def make_noise_scheduler(config: DP3Config) -> DDIMScheduler:
    """The DDIM scheduler of DP3's config (``set_alpha_to_one`` True, ``steps_offset`` 0)."""
    return DDIMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_start=config.beta_start,
        beta_end=config.beta_end,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        set_alpha_to_one=True,
        steps_offset=0,
        prediction_type=config.prediction_type,
    )


def _flatten_batch(batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """Accept DP3's nested ``{"obs": {...}, "action": ...}`` as well as the flat layout used here."""
    if "obs" in batch:
        return {**batch["obs"], **{k: v for k, v in batch.items() if k != "obs"}}
    return dict(batch)


class DP3Policy(nn.Module):
    """DP3 over point clouds ``(N, 3)`` and states ``(Ds,)``, predicting actions ``(Da,)``.

    config: a :class:`DP3Config`; normalizer: a fitted :class:`MinMaxNormalizer` (None: an identity one
    of the right sizes, to be filled by ``load_state_dict``).
    """

    name = "dp3"

    def __init__(self, config: DP3Config, normalizer: MinMaxNormalizer | None = None):
        super().__init__()
        if not isinstance(config, DP3Config):
            raise TypeError("config: need a DP3Config")
        c = config
        self.config = c
        norm = normalizer
        if norm is None:
            norm = MinMaxNormalizer.for_dims(c.state_dim, c.action_dim, c.range_eps)
        want = {OBS_POINT_CLOUD: 3, OBS_STATE: c.state_dim, ACTION: c.action_dim}
        if norm.dims != want:
            raise ValueError(f"normalizer: dims {norm.dims} do not match the config {want}")
        self.normalizer = norm
        self.obs_encoder = DP3Encoder(c.state_dim, c.pointnet_channels, c.encoder_output_dim, c.state_mlp_dims)
        self.model = ConditionalUnet1D(
            input_dim=c.action_dim,
            global_cond_dim=c.global_cond_dim,
            down_dims=c.down_dims,
            diffusion_step_embed_dim=c.diffusion_step_embed_dim,
            kernel_size=c.kernel_size,
            n_groups=c.n_groups,
            blocks_per_level=c.blocks_per_level,
            mid_blocks=c.mid_blocks,
        )
        self.noise_scheduler = make_noise_scheduler(c)
        self._obs_queue: deque[dict[str, torch.Tensor]] = deque(maxlen=c.n_obs_steps)
        self._action_queue: deque[torch.Tensor] = deque()

    # --- helpers ----------------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def num_parameters(self) -> int:
        """Trainable parameters (encoder + UNet)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def _global_cond(self, nobs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Normalised obs ``point_cloud (B, >=To, N, 3)``, ``agent_pos (B, >=To, Ds)`` -> ``(B, To * F)``."""
        To = self.config.n_obs_steps
        pc, st = nobs[OBS_POINT_CLOUD], nobs[OBS_STATE]
        if pc.ndim != 4 or st.ndim != 3 or pc.shape[1] < To or st.shape[1] < To:
            raise ValueError(
                f"obs: point_cloud {tuple(pc.shape)} / agent_pos {tuple(st.shape)}, "
                f"need (B, T>={To}, N, 3) / (B, T, Ds)"
            )
        B = pc.shape[0]
        # fold the observation steps into the batch: the encoder sees one step at a time
        steps = {OBS_POINT_CLOUD: pc[:, :To].reshape(B * To, *pc.shape[2:]), OBS_STATE: st[:, :To].reshape(B * To, -1)}
        return self.obs_encoder(steps).reshape(B, -1)

    @staticmethod
    def _randn(shape: tuple[int, ...], device: torch.device, generator: torch.Generator | None) -> torch.Tensor:
        gdev = generator.device if generator is not None else device
        return torch.randn(shape, generator=generator, device=gdev).to(device)

    # --- training -----------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """Denoising loss, a scalar.

        batch: ``point_cloud (B, >=n_obs_steps, N, 3|6)``, ``agent_pos (B, >=n_obs_steps, Ds)``, ``action
        (B, horizon, Da)``, all in data units (normalised here). generator: draws noise and timesteps
        (a seeded one makes the loss reproducible).
        """
        nb = self.normalizer.normalize_dict(_flatten_batch(batch))
        actions = nb[ACTION]
        B, horizon, _ = actions.shape
        if horizon != self.config.horizon:
            raise ValueError(f"action: horizon {horizon}, the policy was built for {self.config.horizon}")
        cond = self._global_cond(nb)
        noise = self._randn(tuple(actions.shape), actions.device, generator)
        gdev = generator.device if generator is not None else actions.device
        t = torch.randint(0, self.config.num_train_timesteps, (B,), generator=generator, device=gdev).to(actions.device)
        noisy = self.noise_scheduler.add_noise(actions, noise, t)
        pred = self.model(noisy, t, cond)
        target = actions if self.config.prediction_type == "sample" else noise
        # the global-conditioning variant masks nothing: every horizon step is a target (as DP3)
        return F.mse_loss(pred, target)

    # --- inference ----------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action(
        self, obs: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Sample an action chunk.

        obs: ``point_cloud (B, n_obs_steps, N, 3|6)`` and ``agent_pos (B, n_obs_steps, Ds)`` in data units.
        Returns ``{"action": (B, n_action_steps, Da), "action_pred": (B, horizon, Da)}`` in data units.
        DDIM with eta 0 is deterministic given the initial noise: the same ``generator`` seed gives the
        same actions.
        """
        c = self.config
        nobs = self.normalizer.normalize_dict(_flatten_batch(obs))
        cond = self._global_cond(nobs)
        B = cond.shape[0]
        traj = self._randn((B, c.horizon, c.action_dim), cond.device, generator)
        sched = self.noise_scheduler
        sched.set_timesteps(c.num_inference_steps)
        for t in sched.timesteps:
            out = self.model(traj, t.to(cond.device), cond)
            traj = sched.step(out, t, traj).prev_sample
        pred = self.normalizer.unnormalize(ACTION, traj)
        start = c.action_start
        return {ACTION: pred[:, start : start + c.n_action_steps], ACTION_PRED: pred}

    def reset(self) -> None:
        """Forget the observation history and queued actions (call at every episode start)."""
        self._obs_queue.clear()
        self._action_queue.clear()

    @torch.no_grad()
    def select_action(self, obs: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """Closed-loop step: obs ``point_cloud (B, N, 3|6)``, ``agent_pos (B, Ds)`` -> action ``(B, Da)``.

        Keeps the last ``n_obs_steps`` observations (the first is repeated at an episode start, as the
        training windows pad it) and replans every ``n_action_steps`` calls.
        """
        step = {OBS_POINT_CLOUD: obs[OBS_POINT_CLOUD], OBS_STATE: obs[OBS_STATE]}
        if not self._obs_queue:
            self._obs_queue.extend([step] * self.config.n_obs_steps)
        else:
            self._obs_queue.append(step)
        if not self._action_queue:
            stacked = {k: torch.stack([o[k] for o in self._obs_queue], dim=1) for k in step}
            chunk = self.predict_action(stacked, generator=generator)[ACTION]  # (B, n_action_steps, Da)
            self._action_queue.extend(chunk.unbind(dim=1))
        return self._action_queue.popleft()
