"""Feature statistics the way LeRobot computes them (``lerobot.datasets.compute_stats``, v0.6).

Shapes follow LeRobot's ``compute_episode_stats`` for non-image features: every axis but the
last is reduced, so a frame column of shape ``(T,)`` gives stats of shape ``(1,)``, ``(T, D)``
gives ``(D,)``, a point cloud ``(T, N, C)`` gives one value per channel ``(C,)`` and the point
labels ``(T, N)`` one per point slot ``(N,)``. ``count`` is ``[T]``, the number of frames.

Stats: ``min``, ``max``, ``mean``, ``std`` (population), ``count`` and the quantiles ``q01``,
``q10``, ``q50``, ``q90``, ``q99`` (:data:`QUANTILE_KEYS`).

* Per episode they are exact (``np.quantile``, linear interpolation, over the episode's rows).
* Over the dataset, min / max / mean / std are exact (count-weighted merging of the episodes).
  Quantiles are exact (``np.quantile`` over all rows) while a feature's values fit
  :data:`EXACT_QUANTILE_VALUES`; beyond that they come from a second pass that fills a
  histogram per channel between the dataset's min and max. Integer features whose range has at
  most :data:`HISTOGRAM_BINS` values get one bin per integer, which is still exact; float
  features get :data:`HISTOGRAM_BINS` equal bins with the values spread evenly inside a bin, so
  a quantile is off by at most one bin width, ``(max - min) / HISTOGRAM_BINS`` of that channel.
  Memory stays bounded either way: the kept values, or ``channels x bins`` counts.

LeRobot itself estimates quantiles from 5000-bin histograms per episode and merges episodes by
taking the lowest lower / highest upper quantile; the figures here are at least as close.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)  # q01 q10 q50 q90 q99
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
EXACT_QUANTILE_VALUES = 2**24  # values of one feature kept for exact dataset quantiles (128 MB as float64)
HISTOGRAM_BINS = 2**14

Stats = dict[str, np.ndarray]


def channel_rows(values: np.ndarray) -> np.ndarray:
    """``(T,) -> (T, 1)``, ``(T, D) -> (T, D)``, ``(T, N, C) -> (T * N, C)``: one column per stat channel."""
    v = np.asarray(values)
    return v.reshape(-1, 1) if v.ndim == 1 else v.reshape(-1, v.shape[-1])


def episode_stats(values: np.ndarray) -> Stats:
    """Exact stats of one episode's frame column ``(T, ...)``: float64 arrays of the channel shape, count ``[T]``."""
    rows = channel_rows(values).astype(np.float64)
    out: Stats = {
        "min": rows.min(axis=0),
        "max": rows.max(axis=0),
        "mean": rows.mean(axis=0),
        "std": rows.std(axis=0),
        "count": np.array([len(values)], dtype=np.int64),
    }
    return out | dict(zip(QUANTILE_KEYS, exact_quantiles(rows), strict=True))


def exact_quantiles(rows: np.ndarray) -> np.ndarray:
    """``(len(QUANTILES), C) float64`` quantiles of ``(M, C)`` rows (numpy's linear method), in the rows' dtype
    until the interpolation: one partitioned copy, no float64 copy of the data."""
    n = len(rows)
    h = np.asarray(QUANTILES) * (n - 1)
    k0 = np.floor(h).astype(np.int64)
    k1 = np.minimum(k0 + 1, n - 1)
    part = np.partition(rows, np.unique(np.concatenate([k0, k1])), axis=0)
    lo, hi = part[k0].astype(np.float64), part[k1].astype(np.float64)
    return lo + (h - k0)[:, None] * (hi - lo)


@dataclass
class _Feature:
    """One feature's running figures: rows seen, Chan's merged mean / M2, min / max, kept values."""

    integer: bool
    frames: int = 0
    rows: int = 0
    mean: np.ndarray | None = None
    m2: np.ndarray | None = None
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    kept: list[np.ndarray] | None = field(default_factory=list)
    kept_values: int = 0
    counts: np.ndarray | None = None  # (C, bins) histogram of the second pass


class DatasetStats:
    """Dataset stats merged from episodes (see the module docstring for what is exact).

    Call :meth:`add` once per episode and feature; when :meth:`pending` names features, feed
    each of their episodes again to :meth:`add_histogram`; then :meth:`to_dict`.
    """

    def __init__(self, exact_values: int = EXACT_QUANTILE_VALUES, bins: int = HISTOGRAM_BINS) -> None:
        self.exact_values, self.bins = exact_values, bins
        self.features: dict[str, _Feature] = {}

    def add(self, key: str, values: np.ndarray, ep: Stats | None = None) -> Stats:
        """Take one episode's frame column ``(T, ...)``; returns its :func:`episode_stats` (or ``ep``)."""
        ep = episode_stats(values) if ep is None else ep
        v = np.asarray(values)
        f = self.features.setdefault(key, _Feature(integer=np.issubdtype(v.dtype, np.integer)))
        rows = channel_rows(v)
        n, n_new = f.rows, len(rows)
        m2_new = ep["std"] ** 2 * n_new
        if f.mean is None or f.m2 is None or f.low is None or f.high is None:
            f.mean, f.m2, f.low, f.high = ep["mean"], m2_new, ep["min"], ep["max"]
        else:
            delta = ep["mean"] - f.mean
            f.mean = f.mean + delta * (n_new / (n + n_new))
            f.m2 = f.m2 + m2_new + delta**2 * (n * n_new / (n + n_new))
            f.low, f.high = np.minimum(f.low, ep["min"]), np.maximum(f.high, ep["max"])
        f.rows, f.frames = n + n_new, f.frames + len(v)
        if f.kept is not None:
            f.kept_values += rows.size
            if f.kept_values <= self.exact_values:
                f.kept.append(rows.copy())
            else:
                f.kept = None
        return ep

    def pending(self) -> list[str]:
        """Features whose quantiles need the histogram pass (their values did not fit the budget)."""
        return [k for k, f in self.features.items() if f.kept is None]

    def _edges(self, f: _Feature) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(low (C,), bin width (C,), one bin per integer)`` of a feature's histogram."""
        assert f.low is not None and f.high is not None
        span = f.high - f.low
        if f.integer and span.max() + 1 <= self.bins:
            return f.low, np.ones_like(span), True
        return f.low, np.where(span > 0, span / self.bins, 1.0), False

    def add_histogram(self, key: str, values: np.ndarray) -> None:
        """Count one episode's values ``(T, ...)`` of a :meth:`pending` feature into its histogram."""
        f = self.features[key]
        low, width, _ = self._edges(f)
        rows = channel_rows(values).astype(np.float64)
        C = rows.shape[1]
        b = np.clip(np.floor((rows - low) / width), 0, self.bins - 1).astype(np.int64)
        flat = (b + np.arange(C) * self.bins).ravel()
        counts = np.bincount(flat, minlength=C * self.bins).reshape(C, self.bins)
        f.counts = counts if f.counts is None else f.counts + counts

    def _quantiles(self, f: _Feature) -> np.ndarray:
        """``(len(QUANTILES), C)`` dataset quantiles of one feature."""
        if f.kept is not None:
            return exact_quantiles(np.concatenate(f.kept))
        if f.counts is None:
            raise RuntimeError("dataset stats: the histogram pass was not run for a pending feature")
        low, width, exact = self._edges(f)
        return histogram_quantiles(f.counts, low, width, exact, f.low, f.high)

    def to_dict(self) -> dict[str, Stats]:
        """``{feature: {stat: array}}`` in :data:`STAT_KEYS` order (``count`` = frames in the dataset)."""
        out: dict[str, Stats] = {}
        for key, f in self.features.items():
            assert f.low is not None and f.high is not None and f.mean is not None and f.m2 is not None
            s: Stats = {
                "min": f.low,
                "max": f.high,
                "mean": f.mean,
                "std": np.sqrt(np.maximum(f.m2 / f.rows, 0.0)),
                "count": np.array([f.frames], dtype=np.int64),
            }
            out[key] = s | dict(zip(QUANTILE_KEYS, self._quantiles(f), strict=True))
        return out


def histogram_quantiles(
    counts: np.ndarray,
    low: np.ndarray,
    width: np.ndarray,
    exact: bool,
    vmin: np.ndarray | None = None,
    vmax: np.ndarray | None = None,
) -> np.ndarray:
    """``(len(QUANTILES), C)`` quantiles (numpy's linear method) from per-channel histograms ``(C, bins)``.

    Bin ``b`` of channel ``c`` spans ``low[c] + width[c] * [b, b + 1)``. exact: each bin holds one
    integer value ``low + b`` (order statistics are then exact); otherwise the values of a bin are
    taken as evenly spread over it, clipped to ``[vmin, vmax]``.
    """
    cum = np.cumsum(counts, axis=1)
    n = int(cum[0, -1])

    def order_stat(k: np.ndarray) -> np.ndarray:
        b = (cum <= k[:, None]).sum(axis=1)  # the bin holding the k-th smallest value (0-based)
        if exact:
            return low + width * b
        before = np.where(b > 0, np.take_along_axis(cum, np.maximum(b - 1, 0)[:, None], 1)[:, 0], 0)
        in_bin = np.take_along_axis(counts, b[:, None], 1)[:, 0]
        v = low + width * (b + (k - before + 0.5) / in_bin)
        return np.clip(v, vmin if vmin is not None else v, vmax if vmax is not None else v)

    C = counts.shape[0]
    out = []
    for q in QUANTILES:
        h = q * (n - 1)
        k0 = np.full(C, int(np.floor(h)))
        lo, hi = order_stat(k0), order_stat(np.minimum(k0 + 1, n - 1))
        out.append(lo + (h - k0) * (hi - lo))
    return np.stack(out)


def stat_columns(stats: dict[str, Stats]) -> dict[str, list]:
    """LeRobot's per-episode columns ``stats/<feature>/<stat>``: lists of floats (``count``: ``[T]``)."""
    return {f"stats/{k}/{s}": v.tolist() for k, st in stats.items() for s, v in st.items()}
