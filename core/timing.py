"""Seconds per stage of an augmentation (the report's ``timing`` and ``stages_ms``)."""

from __future__ import annotations

import time
from collections import defaultdict


class Timer:
    """Accumulates seconds per stage; ``with timer("parse"): ...``."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.laps: dict[str, float] = {}
        self.last = 0.0
        self._stage = ""

    def __call__(self, stage: str) -> Timer:
        self._stage = stage
        return self

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()

    def __exit__(self, *exc) -> None:
        self.last = time.perf_counter() - self._t0
        self.total[self._stage] += self.last
        self.laps[self._stage] = self.laps.get(self._stage, 0.0) + self.last

    def lap(self) -> dict[str, float]:
        """Seconds per stage since the previous ``lap()``."""
        out, self.laps = self.laps, {}
        return out
