"""TensorBoard scalars of a training run, written with ``torch.utils.tensorboard.SummaryWriter``.

The event files go to ``<run dir>/tensorboard/`` (:data:`TENSORBOARD_DIR`), beside
``checkpoints/``; ``tensorboard --logdir <run dir>/tensorboard`` shows them. Tags, against the
optimiser step (:data:`SCALAR_TAGS`):

* ``train/loss``: mean training loss (normalised units) over the steps since the last logging step;
* ``train/lr``: the learning rate the logging step was taken with;
* ``train/samples_per_s``: training samples per second of wall clock over those steps (data
  loading included; the loss read-back synchronises the device every step);
* ``epoch/train_loss``, ``epoch/val_loss``: the epoch means (validation only with a split).

A resumed run opens a new event file with ``purge_step`` just past its checkpoint's step, so
TensorBoard drops what the interrupted run had logged after that checkpoint.
"""

from __future__ import annotations

import time
from pathlib import Path

TENSORBOARD_DIR = "tensorboard"
TAG_LOSS, TAG_LR, TAG_SAMPLES_PER_S = "train/loss", "train/lr", "train/samples_per_s"
TAG_EPOCH_TRAIN_LOSS, TAG_EPOCH_VAL_LOSS = "epoch/train_loss", "epoch/val_loss"
SCALAR_TAGS = (TAG_LOSS, TAG_LR, TAG_SAMPLES_PER_S, TAG_EPOCH_TRAIN_LOSS, TAG_EPOCH_VAL_LOSS)


class ScalarLog:
    """Scalars of one training process, every ``every`` optimiser steps and once per epoch."""

    def __init__(self, log_dir: Path, every: int, resumed_at: int = 0) -> None:
        """resumed_at: the optimiser step of the checkpoint a resumed run starts from (0: a fresh run)."""
        from torch.utils.tensorboard import SummaryWriter

        log_dir.mkdir(parents=True, exist_ok=True)
        self.writer = SummaryWriter(str(log_dir), purge_step=resumed_at + 1 if resumed_at else None)
        self.every = max(int(every), 1)
        self._losses: list[float] = []
        self._samples, self._t0 = 0, time.perf_counter()  # since the last logging step

    def start_epoch(self) -> None:
        """Restart the throughput clock (validation and checkpoints between epochs do not count)."""
        self._restart_clock()

    def _restart_clock(self) -> None:
        self._samples, self._t0 = 0, time.perf_counter()

    def step(self, step: int, loss: float, samples: int, lr: float) -> None:
        """Count one optimiser step (1-based ``step``); writes the ``train/*`` scalars on logging steps."""
        self._losses.append(loss)
        self._samples += samples
        if step % self.every:
            return
        seconds = time.perf_counter() - self._t0
        self.writer.add_scalar(TAG_LOSS, sum(self._losses) / len(self._losses), step)
        self.writer.add_scalar(TAG_LR, lr, step)
        if seconds > 0:
            self.writer.add_scalar(TAG_SAMPLES_PER_S, self._samples / seconds, step)
        self._losses.clear()
        self._restart_clock()

    def epoch(self, step: int, train_loss: float, val_loss: float | None) -> None:
        """The ``epoch/*`` scalars at the epoch's last step; flushed, so a watcher sees them now."""
        self.writer.add_scalar(TAG_EPOCH_TRAIN_LOSS, train_loss, step)
        if val_loss is not None:
            self.writer.add_scalar(TAG_EPOCH_VAL_LOSS, val_loss, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
