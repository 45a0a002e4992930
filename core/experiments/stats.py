"""The docking experiment's statistics, from its per-episode rows: success per cell with a Wilson 95 %
interval, and paired differences between two arms with a case-resampling bootstrap 95 % interval.

A row is one evaluation episode (``results.json``'s ``episodes``): ``arm``, ``train_seed``, ``dock``
``[x, y, yaw]``, ``dock_condition``, ``scene``, ``env_seed``, ``success`` and the rest. A *case* is
what an episode was asked, independent of the policy: ``(dock, scene, env_seed)``. Only numpy.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

#: the normal quantile of a two-sided 95 % interval
Z95 = 1.959963984540054


def wilson(successes: int, episodes: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` of a binomial rate from ``successes`` of ``episodes`` (>= 1)."""
    if episodes < 1 or not 0 <= successes <= episodes:
        raise ValueError(f"wilson: need 0 <= successes <= episodes and episodes >= 1, got {successes}/{episodes}")
    n, p = float(episodes), successes / episodes
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, float(centre - half)), min(1.0, float(centre + half))


def paired_bootstrap(
    diffs: Sequence[float] | np.ndarray, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval ``(lo, hi)`` of the mean of ``diffs`` ``(n,)`` (one difference
    per case), resampling the cases with replacement ``resamples`` times (one ``(resamples, n)`` draw)."""
    d = np.asarray(diffs, dtype=np.float64).reshape(-1)
    if len(d) == 0 or resamples < 1:
        raise ValueError("paired_bootstrap: need at least one difference and one resample")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def case_key(row: dict) -> tuple:
    """``(dock x, dock y, dock yaw, scene, env_seed)``: the case an episode row was asked."""
    return (*(round(float(v), 6) for v in row["dock"]), row["scene"], int(row["env_seed"]))


def cell_rates(rows: Iterable[dict], arm_order: Sequence[str] = ()) -> list[dict]:
    """One entry per ``(arm, dock_condition, scene)`` in the rows: ``successes``, ``episodes`` (over every
    train seed and dock of the cell), ``rate`` and ``wilson95`` ``[lo, hi]``; arms in ``arm_order`` first."""
    counts: dict[tuple[str, str, str], list[int]] = {}
    for r in rows:
        c = counts.setdefault((r["arm"], r["dock_condition"], r["scene"]), [0, 0])
        c[0] += bool(r["success"])
        c[1] += 1
    order = {a: i for i, a in enumerate(arm_order)}
    out = []
    for (arm, cond, scene), (k, n) in sorted(counts.items(), key=lambda kv: (order.get(kv[0][0], len(order)), kv[0])):
        lo, hi = wilson(k, n)
        out.append(
            {
                "arm": arm,
                "dock_condition": cond,
                "scene": scene,
                "successes": k,
                "episodes": n,
                "rate": round(k / n, 4),
                "wilson95": [round(lo, 4), round(hi, 4)],
            }
        )
    return out


def _case_means(rows: Iterable[dict], arm: str, conditions: Sequence[str], scene: str) -> dict[tuple, list[float]]:
    """Case -> the arm's successes there, one per train seed."""
    out: dict[tuple, list[float]] = {}
    for r in rows:
        if r["arm"] == arm and r["dock_condition"] in conditions and r["scene"] == scene:
            out.setdefault(case_key(r), []).append(float(bool(r["success"])))
    return out


def paired_difference(
    rows: Sequence[dict],
    arm: str,
    baseline: str,
    conditions: Sequence[str],
    scene: str,
    resamples: int = 10_000,
    seed: int = 0,
) -> dict | None:
    """``arm`` minus ``baseline`` over the cases both were evaluated on (docks of ``conditions``, scene
    ``scene``). Each arm's success on a case is averaged over its train seeds first; the difference of
    those per-case means is averaged over the cases, and its interval bootstraps the cases
    (:func:`paired_bootstrap`). Also per train seed that both arms have: the mean difference over the
    cases that seed saw for both. None when the two arms share no case."""
    a, b = _case_means(rows, arm, conditions, scene), _case_means(rows, baseline, conditions, scene)
    cases = sorted(set(a) & set(b))
    if not cases:
        return None
    pa = np.array([np.mean(a[c]) for c in cases])
    pb = np.array([np.mean(b[c]) for c in cases])
    lo, hi = paired_bootstrap(pa - pb, resamples, seed)
    per_seed = {}
    for s in sorted(
        {int(r["train_seed"]) for r in rows if r["arm"] == arm}
        & {int(r["train_seed"]) for r in rows if r["arm"] == baseline}
    ):
        sa = _case_means([r for r in rows if int(r["train_seed"]) == s], arm, conditions, scene)
        sb = _case_means([r for r in rows if int(r["train_seed"]) == s], baseline, conditions, scene)
        both = sorted(set(sa) & set(sb))
        if both:
            per_seed[str(s)] = round(float(np.mean([sa[c][0] - sb[c][0] for c in both])), 4)
    return {
        "arm": arm,
        "baseline": baseline,
        "dock_conditions": list(conditions),
        "scene": scene,
        "cases": len(cases),
        "rate_arm": round(float(pa.mean()), 4),
        "rate_baseline": round(float(pb.mean()), 4),
        "difference": round(float((pa - pb).mean()), 4),
        "bootstrap95": [round(lo, 4), round(hi, 4)],
        "per_train_seed": per_seed,
    }
