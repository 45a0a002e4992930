"""Train DP3 on a contract dataset: :func:`train` and :func:`load_policy`.

A run directory ends up with ``checkpoints/`` (see :mod:`.checkpoint`), ``loss.png``, ``run.json``
(settings, policy config, metadata with the measured throughput, the latest checkpoint's name) and
``tensorboard/``, the TensorBoard event files (loss, learning rate, samples/s; see :mod:`.scalars`).

Reproducibility and resuming: the model is initialised from ``seed``; epoch ``e`` shuffles with a
generator seeded from ``(seed, e)`` and draws diffusion noise / timesteps from another one seeded from
``(seed, e)``; validation uses a fixed generator. A checkpoint is written at the end of an epoch with
the model, EMA, AdamW moments and LR-schedule position, so ``resume=True`` replays exactly the epochs
an uninterrupted run would have done. On CPU with the same thread count the weights come out bitwise
equal (tested). Remaining nondeterminism: CUDA kernels (cuDNN convolution backward, atomics) and a
different CPU thread count change float rounding, so results then agree only statistically. Resuming
with a larger ``epochs`` extends the run; the cosine schedule is then stretched over the new total.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from dockanywhere.core.atomic import write_json_atomic

from ..policies.dp3 import DP3Policy, MinMaxNormalizer, make_config
from ..policies.dp3.serialization import CONFIG_FILE, load_policy_dir
from .checkpoint import Progress, latest_checkpoint, load_checkpoint, read_train_state, save_checkpoint
from .data import ContractArrays, DP3SequenceDataset, load_contract_arrays, make_dataloader, make_datasets
from .optim import Optimization, ema_policy, make_optimization, to_device, train_step
from .plots import plot_loss_curve
from .scalars import TENSORBOARD_DIR, ScalarLog

ProgressCallback = Callable[[float, str], None]
RUN_FILE = "run.json"
LOSS_PNG = "loss.png"
# settings that may change between an interrupted run and its resumption
_RESUME_FREE = ("epochs", "checkpoint_every", "keep_checkpoints")


@dataclass
class TrainSettings:
    """The knobs of one run (saved in every checkpoint and compared on resume)."""

    dataset_path: str
    describe: Any
    preset: str
    epochs: int
    batch_size: int
    seed: int
    val_ratio: float = 0.0
    num_points: int | None = None
    episodes: list[int] | None = None
    checkpoint_every: int = 1
    keep_checkpoints: int = 2
    config_overrides: dict[str, Any] = field(default_factory=dict)
    #: stop after this many optimizer steps (the LR schedule spans them), even mid-epoch; None: epochs decide
    max_steps: int | None = None

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: need a positive integer, got {v!r}")
        m = self.max_steps
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ValueError(f"max_steps: need a positive integer or None, got {m!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: need a non-negative integer, got {self.seed!r}")


@dataclass
class TrainResult:
    """What :func:`train` returns: where things are and the run's figures."""

    run_dir: Path
    checkpoint: Path
    tensorboard_dir: Path  # the event files (``run_dir / "tensorboard"``)
    epochs: int
    global_step: int
    samples_per_s: float
    final_train_loss: float
    final_val_loss: float | None
    metadata: dict[str, Any]


def resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` -> cuda when available else cpu; ``"cpu"`` / ``"cuda[:i]"`` as given (checked)."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    d = torch.device(device)
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: cuda requested but torch sees no CUDA device")
    if d.type not in ("cpu", "cuda"):
        raise ValueError(f"device: {device!r} not one of auto, cpu, cuda")
    return d


def _derived_seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


def _jsonable_describe(describe: Any) -> Any:
    if describe is None or isinstance(describe, dict):
        return describe
    if isinstance(describe, str | os.PathLike):
        return str(Path(describe).expanduser().resolve())
    raise ValueError("describe: pass a YAML path or a dict (it is saved with the run)")


def _check_resumable(saved: Mapping[str, Any], now: TrainSettings) -> None:
    cur = asdict(now)
    for k, v in cur.items():
        if k not in _RESUME_FREE and saved.get(k) != v:
            raise ValueError(f"resume: {k} was {saved.get(k)!r} in the saved run, now {v!r}")


def _notify(cb: ProgressCallback | None, fraction: float, stage: str) -> None:
    if cb is not None:
        cb(min(max(float(fraction), 0.0), 1.0), stage)


@dataclass
class _Run:
    """Everything a running training holds (built once, stepped epoch by epoch)."""

    settings: TrainSettings
    device: torch.device
    arrays: ContractArrays
    train_set: DP3SequenceDataset
    val_set: DP3SequenceDataset | None
    policy: DP3Policy
    optim: Optimization
    steps_per_epoch: int
    progress: Progress

    @property
    def total_steps(self) -> int:
        return _total_steps(self.steps_per_epoch, self.settings)

    @property
    def finished(self) -> bool:
        return self.progress.epoch >= self.settings.epochs or self.progress.global_step >= self.total_steps


def _total_steps(steps_per_epoch: int, settings: TrainSettings) -> int:
    n = steps_per_epoch * settings.epochs
    return n if settings.max_steps is None else min(n, settings.max_steps)


def _build(settings: TrainSettings, device: torch.device) -> _Run:
    arrays = load_contract_arrays(
        settings.dataset_path, settings.describe, settings.episodes, settings.num_points, settings.seed
    )
    config = make_config(settings.preset, arrays.state.shape[1], arrays.action.shape[1], **settings.config_overrides)
    train_set, val_set = make_datasets(
        arrays,
        config.horizon,
        config.n_obs_steps,
        config.n_action_steps,
        settings.val_ratio,
        settings.seed,
        point_cloud_steps=config.n_obs_steps,  # the policy reads only the observed steps' clouds
    )
    torch.manual_seed(settings.seed)  # model initialisation
    normalizer = MinMaxNormalizer.for_dims(config.state_dim, config.action_dim, config.range_eps)
    normalizer.fit(arrays.normalizer_data())
    policy = DP3Policy(config, normalizer).to(device)
    steps_per_epoch = math.ceil(len(train_set) / settings.batch_size)
    optim = make_optimization(policy, _total_steps(steps_per_epoch, settings))
    return _Run(settings, device, arrays, train_set, val_set, policy, optim, steps_per_epoch, Progress())


def _report_every(run: _Run) -> int:
    """Optimiser steps between progress reports and logged scalars: about 100 per run."""
    return max(run.total_steps // 100, 1)


def _run_epoch(run: _Run, bar: Any, on_progress: ProgressCallback | None, log: ScalarLog) -> float:
    """One pass over the training windows; returns the mean loss and updates ``run.progress``."""
    s, p = run.settings, run.progress
    shuffle = torch.Generator().manual_seed(_derived_seed(s.seed, p.epoch, 0))
    noise = torch.Generator(device=run.device).manual_seed(_derived_seed(s.seed, p.epoch, 1))
    loader = make_dataloader(run.train_set, s.batch_size, True, shuffle, pin_memory=run.device.type == "cuda")
    report_every = _report_every(run)
    losses: list[float] = []
    log.start_epoch()
    t0 = time.perf_counter()
    for batch in loader:
        if p.global_step >= run.total_steps:  # max_steps reached mid-epoch
            break
        lr = float(run.optim.optimizer.param_groups[0]["lr"])  # what this step is taken with
        loss = train_step(run.policy, to_device(batch, run.device), run.optim, noise)
        losses.append(loss)
        p.global_step += 1
        p.samples_seen += int(batch["action"].shape[0])
        log.step(p.global_step, loss, int(batch["action"].shape[0]), lr)
        bar.update(1)
        bar.set_postfix(epoch=p.epoch + 1, loss=f"{loss:.4g}")
        if p.global_step % report_every == 0:
            _notify(on_progress, p.global_step / run.total_steps, "train")
    if run.device.type == "cuda":
        torch.cuda.synchronize(run.device)  # count the queued GPU work in this epoch's time
    p.train_seconds += time.perf_counter() - t0
    p.step_loss.extend(losses)
    return float(np.mean(losses))


@torch.no_grad()
def _validate(run: _Run) -> float | None:
    """Mean denoising loss of the EMA policy over the validation windows (fixed noise), or None."""
    if run.val_set is None or len(run.val_set) == 0:
        return None
    policy = ema_policy(run.policy, run.optim)
    gen = torch.Generator(device=run.device).manual_seed(_derived_seed(run.settings.seed, 10**6))
    loader = make_dataloader(run.val_set, run.settings.batch_size, False)
    total, n = 0.0, 0
    for batch in loader:
        b = to_device(batch, run.device)
        k = int(b["action"].shape[0])
        total += float(policy.compute_loss(b, generator=gen)) * k
        n += k
    run.policy.train()
    return total / n


def _metadata(run: _Run) -> dict[str, Any]:
    p, a = run.progress, run.arrays
    return {
        "dataset": {
            "path": a.path,
            "episodes": a.episodes.tolist(),
            "train_windows": len(run.train_set),
            "val_windows": 0 if run.val_set is None else len(run.val_set),
            "frames": a.num_frames,
            "points_per_frame": int(a.point_cloud.shape[1]),
            "recorded_points_per_frame": int(a.recorded_points or a.point_cloud.shape[1]),
            "attrs": a.attrs.to_dict(),  # what the action columns mean (rotation, pos / rot / gripper)
        },
        "training": {
            "epochs_done": p.epoch,
            "global_step": p.global_step,
            "train_seconds": round(p.train_seconds, 3),
            "samples_per_s": round(p.samples_per_s, 2),
            "device": str(run.device),
            "torch": torch.__version__,
            "num_parameters": run.policy.num_parameters(),
            "final_train_loss": p.epoch_train_loss[-1] if p.epoch_train_loss else None,
            "final_val_loss": p.epoch_val_loss[-1] if p.epoch_val_loss else None,
        },
    }


def _write_checkpoint(run: _Run, out_dir: Path) -> Path:
    meta = _metadata(run)
    ckpt = save_checkpoint(
        out_dir, run.policy, run.optim, run.progress, asdict(run.settings), meta, run.settings.keep_checkpoints
    )
    p = run.progress
    plot_loss_curve(
        out_dir / LOSS_PNG,
        p.step_loss,
        p.epoch_train_loss,
        p.epoch_val_loss,
        title=f"DP3 ({run.settings.preset}) on {Path(run.arrays.path).name}",
    )
    doc = {
        "settings": asdict(run.settings),
        "config": run.policy.config.to_dict(),
        "metadata": meta,
        "checkpoint": str(ckpt.relative_to(out_dir)),
        "loss_curve": LOSS_PNG,
        "tensorboard": TENSORBOARD_DIR,
        "status": "done" if run.finished else "running",
    }
    write_json_atomic(out_dir / RUN_FILE, doc, indent=2)
    return ckpt


def train(
    dataset_path: str | Path,
    out_dir: str | Path,
    preset: str = "simple_dp3",
    epochs: int = 100,
    batch_size: int = 128,
    device: str = "auto",
    seed: int = 0,
    describe: str | Path | dict | None = None,
    progress: bool = True,
    on_progress: ProgressCallback | None = None,
    *,
    resume: bool = False,
    val_ratio: float = 0.0,
    num_points: int | None = None,
    episodes: Sequence[int] | None = None,
    checkpoint_every: int | None = None,
    keep_checkpoints: int = 2,
    config_overrides: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
) -> TrainResult:
    """Train DP3 (``preset`` ``simple_dp3`` or ``dp3``) on a contract dataset, writing ``out_dir``.

    batch_size defaults to DP3's 128; DP3 trains 3000 epochs on ~10 demonstrations, the default here
    (100) suits augmented datasets with many more episodes: set it to the data.

    describe: description of a source without the ``dockanywhere`` attribute. num_points: subsample
    each frame's cloud (random, fixed by ``seed``). episodes: train on these episodes only.
    checkpoint_every: epochs between checkpoints (default: about 10 per run; the last epoch always).
    config_overrides: DP3Config fields to change (e.g. ``{"down_dims": [64, 128]}``). resume: continue
    from ``out_dir``'s latest checkpoint (a fresh start when there is none); without it an ``out_dir``
    holding checkpoints is refused. on_progress(fraction, stage) is called with stages ``load``,
    ``train`` (about every 1 %), ``checkpoint`` (after each one is on disk) and ``done``. max_steps:
    stop after that many optimizer steps (mid-epoch if need be; the LR schedule spans them), so that
    runs on datasets of different sizes can be given the same number of updates.
    """
    settings = TrainSettings(
        dataset_path=str(Path(dataset_path).expanduser().resolve()),
        describe=_jsonable_describe(describe),
        preset=preset,
        epochs=epochs,
        batch_size=batch_size,
        seed=seed,
        val_ratio=float(val_ratio),
        num_points=num_points,
        episodes=None if episodes is None else [int(e) for e in episodes],
        checkpoint_every=checkpoint_every if checkpoint_every is not None else max(epochs // 10, 1),
        keep_checkpoints=keep_checkpoints,
        config_overrides=json.loads(json.dumps(dict(config_overrides or {}))),  # JSON round trip: tuples -> lists
        max_steps=max_steps,
    )
    out = Path(out_dir).expanduser().resolve()
    existing = latest_checkpoint(out)
    if existing is not None and not resume:
        raise ValueError(f"out_dir: {out} already holds checkpoints; pass resume=True or choose another directory")
    dev = resolve_device(device)
    _notify(on_progress, 0.0, "load")
    run = _build(settings, dev)  # before creating out_dir: a bad dataset leaves nothing behind
    out.mkdir(parents=True, exist_ok=True)
    if existing is not None:
        _check_resumable(read_train_state(existing)["settings"], settings)
        run.progress = load_checkpoint(existing, run.policy, run.optim)
    ckpt = _train_epochs(run, out, existing, progress, on_progress)
    _notify(on_progress, 1.0, "done")
    p = run.progress
    assert ckpt is not None  # a finished run's last epoch saves one
    return TrainResult(
        run_dir=out,
        checkpoint=ckpt,
        tensorboard_dir=out / TENSORBOARD_DIR,
        epochs=p.epoch,
        global_step=p.global_step,
        samples_per_s=p.samples_per_s,
        final_train_loss=p.epoch_train_loss[-1],
        final_val_loss=p.epoch_val_loss[-1],
        metadata=_metadata(run),
    )


def _train_epochs(
    run: _Run, out: Path, ckpt: Path | None, progress: bool, on_progress: ProgressCallback | None
) -> Path | None:
    """Epochs until the run is finished, checkpointing as the settings say; returns the last checkpoint
    (``ckpt``, the one resumed from, when nothing was left to do). Scalars go to ``out/tensorboard``."""
    from tqdm import tqdm

    p, s = run.progress, run.settings
    if run.finished:
        return ckpt
    log = ScalarLog(out / TENSORBOARD_DIR, _report_every(run), resumed_at=p.global_step)
    bar = tqdm(
        total=run.total_steps,
        initial=min(p.global_step, run.total_steps),
        unit="step",
        desc="train dp3",
        disable=not progress,
    )
    try:
        while not run.finished:
            p.epoch_train_loss.append(_run_epoch(run, bar, on_progress, log))
            p.epoch_val_loss.append(_validate(run))
            p.epoch += 1
            log.epoch(p.global_step, p.epoch_train_loss[-1], p.epoch_val_loss[-1])
            if p.epoch % s.checkpoint_every == 0 or run.finished:
                ckpt = _write_checkpoint(run, out)
                _notify(on_progress, p.global_step / run.total_steps, "checkpoint")
    finally:
        bar.close()
        log.close()
    return ckpt


def load_policy(run_dir: str | Path, device: str | torch.device = "cpu", use_ema: bool = True) -> DP3Policy:
    """The policy of a run directory's latest checkpoint (or of a checkpoint / policy directory), eval mode,
    EMA weights unless ``use_ema=False``."""
    d = Path(run_dir).expanduser()
    if not (d / CONFIG_FILE).is_file():
        ckpt = latest_checkpoint(d)
        if ckpt is None:
            raise ValueError(f"{run_dir}: no checkpoint (not a training run or policy directory)")
        d = ckpt
    return load_policy_dir(d, resolve_device(device), use_ema=use_ema)
