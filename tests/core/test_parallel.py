"""The process pool the augmentation runs source episodes on: results in order, a bounded number in
flight, and a child that dies ends the run with a message instead of a wait that never ends."""

from __future__ import annotations

import os
import signal
import time

import pytest
from dockanywhere.core.parallel import OrderedPool, WorkerDied


def _square_slowly(i: int) -> tuple[int, int, float]:
    started = time.monotonic()
    time.sleep(0.05 * (i % 3))  # finishing out of order
    return i, i * i, started


def _die_at_three(i: int) -> int:
    if i == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return i


def test_results_come_in_the_order_asked_whatever_finishes_first():
    with OrderedPool(_square_slowly, [5, 0, 4, 1, 3, 2], workers=2) as pool:
        got = list(pool)
    assert [(i, sq) for i, sq, _ in got] == [(5, 25), (0, 0), (4, 16), (1, 1), (3, 9), (2, 4)]


def test_a_slow_consumer_keeps_at_most_workers_plus_one_in_flight():
    taken, started = [], []
    with OrderedPool(_square_slowly, list(range(8)), workers=2) as pool:
        for _, _, t in pool:
            taken.append(time.monotonic())
            started.append(t)
            time.sleep(0.3)
    # episode k is handed out when episode k - 3 is taken, not before: without that bound all 8
    # would start in the first 0.2 s while the consumer is still on its first
    for k in range(3, 8):
        assert started[k] >= taken[k - 3] - 0.05, (k, started, taken)


def test_a_child_killed_mid_episode_raises_naming_it():
    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match="source episode 3"), OrderedPool(_die_at_three, range(6), workers=2) as pool:
        list(pool)
    assert time.monotonic() - t0 < 30
