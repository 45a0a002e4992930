"""The docking experiment's protocol: arms, conditions, scales, the dock draws and the scenes.

Dock coordinates. The augmentation samples a dock as the source dock moved about the workspace
centre (:func:`dockanywhere.core.docks.proposals.relative_dock`): a *distance ratio* (new
base-centre distance over the source's), a *bearing* (rotation of the base about the centre, deg)
and a *yaw* offset on top of the bearing's turn (deg). The experiment describes every dock in those
coordinates (:func:`dock_coords`). The *trained docks* are the train docks and the source dock
(every arm trains on the source demos); their *span* is the box ``[lo, hi]`` they cover in each
coordinate (:func:`span_of`). An unseen dock is ``unseen_near`` inside the span and ``unseen_far``
outside it by 15-25 % of the span's width in each coordinate it leaves (:func:`classify_dock`).

Train docks are drawn stratified (:func:`draw_train_docks`): they alternate between the two sides of
the source (bearing sign) and the two yaw-offset signs, and split the distance-ratio range into equal
strata, so that both headings and both sides are trained. Only numpy and the standard library here
(the dock helpers import :mod:`dockanywhere.core.docks` lazily).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from ..docks import defaults
from ..policies.dp3.configuration import CPU_OVERRIDES
from ..tasks import TASKS, observed_tasks

ARMS = ("dp3", "dp3+translation", "dp3+dockanywhere", "dp3+placements", "dp3+dockanywhere+placements")
DOCK_CONDITIONS = ("source", "unseen_near", "unseen_far")
SCENES = ("demo", "new", "near")
#: first env seed of each evaluation range's new scenes (recorded seeds start at ``seed``, far below)
SEED_RANGES = {"dev": 10_000, "final": 20_000}
#: the primary endpoints: (arm, baseline, scene), each at the unseen docks (near and far together)
ENDPOINTS = {
    "E1": ("dp3+dockanywhere", "dp3", "demo"),
    "E2": ("dp3+dockanywhere+placements", "dp3+placements", "new"),
}
UNSEEN = ("unseen_near", "unseen_far")
_RANGE_GAP = 10_000
#: the centre the docks turn about (the table's, where every task's objects are drawn), world xy m
WORKSPACE_CENTRE = (0.0, 0.0)
#: points per frame the source demos are recorded with (each arm's training subsamples them)
RECORD_POINTS = 1024
#: an unseen dock this close to a trained one (both in position and heading) is redrawn
MIN_SHIFT_M, MIN_TURN_DEG = 0.02, 2.0

_TINY = {"down_dims": [32, 64], "diffusion_step_embed_dim": 32}
SCALES: dict[str, dict[str, Any]] = {
    # the whole protocol in a few minutes on 2 CPU cores, 1 episode per cell: says nothing about rates
    "smoke": {
        "source_episodes": 2,
        "train_docks": 2,
        "near_docks": 1,
        "far_docks": 1,
        "placements": 1,
        "demo_scenes": 1,
        "new_scenes": 1,
        "scenes": SCENES,
        "train_seeds": (0,),
        "optimizer_steps": 20,
        "preset": "simple_dp3",
        "num_points": 128,
        "batch_size": 16,
        "eval_max_steps": 12,
        "overrides": _TINY,
    },
    # per train seed: 5 docks x 10 scenes = 50 episodes per unseen cell, 10 per source cell (20 over the
    # two train seeds); a DP3 narrowed to what trains in minutes on a CPU
    "cpu": {
        "source_episodes": 10,
        "train_docks": 4,
        "near_docks": 5,
        "far_docks": 5,
        "placements": 6,
        "demo_scenes": 10,
        "new_scenes": 10,
        "scenes": ("demo", "new"),
        "train_seeds": (0, 1),
        "optimizer_steps": 6000,
        "preset": "simple_dp3",
        "num_points": 256,
        "batch_size": 32,
        "overrides": {**CPU_OVERRIDES, "lr_warmup_steps": 50},
    },
    # the paper's model and budget (2000 epochs of the source demos' windows, given to every arm as steps)
    "paper": {
        "source_episodes": 10,
        "train_docks": 4,
        "near_docks": 5,
        "far_docks": 5,
        "placements": 3,
        "demo_scenes": 10,
        "new_scenes": 10,
        "scenes": SCENES,
        "train_seeds": (0, 1),
        "optimizer_steps": None,
        "epochs": 2000,
        "preset": "dp3",
        "num_points": 1024,
        "batch_size": 128,
        "overrides": {},
    },
}

_COUNTS = (
    "source_episodes",
    "train_docks",
    "near_docks",
    "far_docks",
    "placements",
    "demo_scenes",
    "new_scenes",
    "epochs",
    "num_points",
    "batch_size",
    "bootstrap_resamples",
)


@dataclass(frozen=True)
class DockingExperiment:
    """One task's experiment (see the module doc and :mod:`.docking`).

    train_docks: docks the augmented arms train at; near_docks / far_docks: unseen docks inside / beyond
    their span; placements: sampled object placements per train dock (within ``placement_xy_m`` m and
    +-``placement_yaw_deg``); the placements control gets ``train_docks x placements`` at the source
    dock. demo_scenes: recorded scenes evaluated (the first ones the recorder kept); new_scenes: fresh
    env seeds from ``seed_range``'s range; near: each demo scene with every object moved within
    ``near_xy_m`` m and +-``near_yaw_deg``. Every dock is evaluated on every scene of ``scenes``.
    optimizer_steps: updates per model (None: ``epochs`` passes over the source demos' windows);
    train_seeds: one model per arm and seed; eval_max_steps: step cap per episode (None: the task's).
    """

    task: str = "PickCube-v1"
    scale: str = "smoke"
    source_episodes: int = 2
    train_docks: int = 2
    near_docks: int = 1
    far_docks: int = 1
    far_excess: tuple[float, float] = (0.15, 0.25)
    placements: int = 1
    placement_xy_m: float = 0.08
    placement_yaw_deg: float = 45.0
    demo_scenes: int = 1
    new_scenes: int = 1
    near_xy_m: float = 0.02
    near_yaw_deg: float = 15.0
    scenes: tuple[str, ...] = SCENES
    seed_range: str = "dev"
    optimizer_steps: int | None = 20
    epochs: int = 1
    preset: str = "simple_dp3"
    num_points: int = 128
    batch_size: int = 32
    overrides: dict = field(default_factory=dict)
    eval_max_steps: int | None = None
    seed: int = 0
    train_seeds: tuple[int, ...] = (0,)
    device: str = "auto"
    arms: tuple[str, ...] = ARMS
    bootstrap_resamples: int = 10_000
    bootstrap_seed: int = 0

    def __post_init__(self) -> None:
        if self.task not in observed_tasks():
            raise ValueError(f"task: one of {', '.join(observed_tasks())}, got {self.task!r}")
        for name in _COUNTS:
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if self.optimizer_steps is not None and self.optimizer_steps < 1:
            raise ValueError(f"optimizer_steps: must be >= 1 or None, got {self.optimizer_steps}")
        unknown = sorted(set(self.arms) - set(ARMS))
        if unknown or not self.arms or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms: distinct names from {', '.join(ARMS)}, got {list(self.arms)}")
        if not {"demo", "new"} <= set(self.scenes) or not set(self.scenes) <= set(SCENES):
            raise ValueError(f"scenes: demo and new, optionally near; got {list(self.scenes)}")
        if self.seed_range not in SEED_RANGES:
            raise ValueError(f"seed_range: one of {', '.join(SEED_RANGES)}, got {self.seed_range!r}")
        seeds = self.train_seeds
        if not seeds or len(set(seeds)) != len(seeds) or any(int(s) != s or s < 0 for s in seeds):
            raise ValueError(f"train_seeds: distinct non-negative ints, got {list(seeds)}")
        if self.demo_scenes > self.source_episodes:
            raise ValueError(f"demo_scenes: at most source_episodes ({self.source_episodes}), got {self.demo_scenes}")
        lo, hi = self.far_excess
        if not 0 < lo <= hi:
            raise ValueError(f"far_excess: 0 < lo <= hi, got {list(self.far_excess)}")
        if not (self.near_xy_m >= 0 and 0 <= self.near_yaw_deg <= 180 and self.placement_xy_m >= 0):
            raise ValueError("near_xy_m and placement_xy_m must be >= 0 m, near_yaw_deg within [0, 180]")
        # the recorder tries seeds seed .. seed + 2 * episodes + 3; the new scenes must lie beyond them all
        if self.seed < 0 or self.seed + 2 * self.source_episodes + 4 > min(SEED_RANGES.values()):
            raise ValueError(f"seed: 0 .. {min(SEED_RANGES.values()) - 2 * self.source_episodes - 4}, got {self.seed}")
        if self.new_scenes > _RANGE_GAP:
            raise ValueError(f"new_scenes: at most {_RANGE_GAP} (the seed ranges' spacing), got {self.new_scenes}")

    @classmethod
    def at_scale(cls, scale: str, **changes: Any) -> DockingExperiment:
        """The scale's settings (:data:`SCALES`), with ``changes`` that are not None applied."""
        if scale not in SCALES:
            raise ValueError(f"scale: one of {', '.join(SCALES)}, got {scale!r}")
        base = cls(scale=scale, **SCALES[scale])
        return replace(base, **{k: v for k, v in changes.items() if v is not None})

    @property
    def success(self) -> str:
        return str(TASKS[self.task].observed_success)

    def cell_episodes(self) -> dict[tuple[str, str], int]:
        """Episodes per (arm, dock_condition, scene) cell, over the train seeds: (condition, scene) -> count."""
        docks = {"source": 1, "unseen_near": self.near_docks, "unseen_far": self.far_docks}
        scenes = {"demo": self.demo_scenes, "new": self.new_scenes, "near": self.demo_scenes}
        return {
            (c, s): n * scenes[s] * len(self.train_seeds) for c, n in docks.items() for s in SCENES if s in self.scenes
        }

    def shared(self) -> dict:
        """The settings every run of this experiment shares, whatever arms and train seeds it ran."""
        return {k: v for k, v in asdict(self).items() if k not in ("arms", "train_seeds")}


def new_scene_seeds(exp: DockingExperiment) -> list[int]:
    """The fresh env seeds of ``exp.seed_range`` (``new_scenes`` of them, disjoint across ranges)."""
    base = SEED_RANGES[exp.seed_range]
    return list(range(base, base + exp.new_scenes))


def range_rng(exp: DockingExperiment, stream: int) -> np.random.Generator:
    """A generator fixed by the experiment seed, its seed range and ``stream`` (what it draws)."""
    return np.random.default_rng([exp.seed, sorted(SEED_RANGES).index(exp.seed_range), stream])


# ---------------------------------------------------------------- dock geometry


def dock_coords(docks: np.ndarray, source: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``(M, 3)`` docks ``(x m, y m, yaw rad)`` -> ``(M, 3)`` ``(distance ratio, bearing deg, yaw deg)``
    about ``centre`` ``(2,)`` relative to ``source`` ``(3,)``: the inverse of ``relative_dock``."""
    d = np.atleast_2d(np.asarray(docks, dtype=np.float64))
    s = np.asarray(source, dtype=np.float64)
    off_s, off = s[:2] - centre, d[:, :2] - centre
    ratio = np.linalg.norm(off, axis=1) / np.linalg.norm(off_s)
    bearing = np.arctan2(off[:, 1], off[:, 0]) - np.arctan2(off_s[1], off_s[0])
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    yaw = (d[:, 2] - s[2] - bearing + np.pi) % (2 * np.pi) - np.pi
    return np.stack([ratio, np.rad2deg(bearing), np.rad2deg(yaw)], axis=1)


def docks_from_coords(coords: np.ndarray, source: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``(M, 3)`` ``(ratio, bearing deg, yaw deg)`` -> ``(M, 3)`` docks, each rounded to 0.1 mm / 1e-4 rad."""
    from ..docks.proposals import relative_dock

    out = [
        relative_dock(np.asarray(source, dtype=np.float64), np.asarray(centre), r, np.deg2rad(b), np.deg2rad(y))
        for r, b, y in np.atleast_2d(coords)
    ]
    return np.round(np.array(out).reshape(-1, 3), 4)


def span_of(coords: np.ndarray) -> np.ndarray:
    """``(M, 3)`` coordinates -> ``(2, 3)`` box: row 0 the lows, row 1 the highs; ValueError when a
    coordinate has no width (the trained docks must spread in each)."""
    c = np.atleast_2d(coords)
    box = np.stack([c.min(axis=0), c.max(axis=0)])
    if np.any(box[1] - box[0] <= 1e-9):
        raise ValueError(f"dock span: no width in some coordinate ({box.round(4).tolist()})")
    return box


def excess(coords: np.ndarray, span: np.ndarray) -> np.ndarray:
    """``(M, 3)`` how far each coordinate lies outside the span, in fractions of its width (0 inside)."""
    c = np.atleast_2d(coords)
    width = span[1] - span[0]
    return np.maximum(np.maximum(span[0] - c, c - span[1]), 0.0) / width


def classify_dock(coords: np.ndarray, span: np.ndarray, far: tuple[float, float] = (0.15, 0.25)) -> list[str | None]:
    """``(M, 3)`` coordinates -> per dock ``unseen_near`` (inside the span), ``unseen_far`` (outside, by
    ``far[0]..far[1]`` of the width in every coordinate it leaves) or None (neither)."""
    out: list[str | None] = []
    for e in excess(coords, span):
        out_of = e[e > 1e-9]
        if len(out_of) == 0:
            out.append("unseen_near")
        elif np.all((out_of >= far[0] - 1e-9) & (out_of <= far[1] + 1e-9)):
            out.append("unseen_far")
        else:
            out.append(None)
    return out


def stratified_coords(n: int, rng: np.random.Generator, ranges: np.ndarray) -> np.ndarray:
    """``(n, 3)`` ``(ratio, bearing deg, yaw deg)`` within ``ranges`` ``(2, 3)`` (lows, highs): dock k
    takes side and yaw sign ``(+,+), (-,-), (+,-), (-,+)`` in turn (each at 30-100 % of that half of
    the range) and stratum ``perm[k]`` of ``n`` equal distance-ratio strata (``perm`` a permutation)."""
    lo, hi = np.asarray(ranges, dtype=np.float64)
    if n < 1 or not (lo[1] < 0 < hi[1] and lo[2] < 0 < hi[2]):
        raise ValueError("stratified docks: n >= 1, and the bearing and yaw ranges must straddle 0")
    signs = np.array([(1, 1), (-1, -1), (1, -1), (-1, 1)])[np.arange(n) % 4]
    perm = rng.permutation(n)
    ratio = lo[0] + (perm + rng.uniform(size=n)) / n * (hi[0] - lo[0])
    out = [ratio]
    for j, col in ((1, 0), (2, 1)):
        mag = rng.uniform(0.3, 1.0, size=n)
        out.append(np.where(signs[:, col] > 0, mag * hi[j], mag * lo[j]))
    return np.stack(out, axis=1)


def default_ranges() -> np.ndarray:
    """``(2, 3)`` the augmentation's sampling ranges (:mod:`dockanywhere.core.docks.defaults`)."""
    return np.array([defaults.DISTANCE_RATIO, defaults.BEARING_DEG, defaults.YAW_DEG], dtype=np.float64).T


def _far_coords(k: int, span: np.ndarray, rng: np.random.Generator, far: tuple[float, float]) -> np.ndarray:
    """Unseen-far dock k: inside the span but for coordinate ``k % 3``, beyond its high (k even) or
    low (k odd) edge by ``far`` of its width."""
    c = rng.uniform(span[0], span[1])
    j, width = k % 3, span[1, k % 3] - span[0, k % 3]
    u = rng.uniform(*far)
    c[j] = span[1, j] + u * width if k % 2 == 0 else span[0, j] - u * width
    return c


def _apart(dock: np.ndarray, others: np.ndarray) -> bool:
    if len(others) == 0:
        return True
    shift = np.hypot(*(others[:, :2] - dock[:2]).T)
    turn = np.abs((others[:, 2] - dock[2] + np.pi) % (2 * np.pi) - np.pi)
    return bool(np.all((shift > MIN_SHIFT_M) | (turn > np.deg2rad(MIN_TURN_DEG))))


def draw_unseen(
    n_near: int,
    n_far: int,
    span: np.ndarray,
    trained: np.ndarray,
    rng: np.random.Generator,
    source: np.ndarray,
    centre: np.ndarray,
    far: tuple[float, float] = (0.15, 0.25),
) -> tuple[np.ndarray, np.ndarray]:
    """``(near (n_near, 3), far (n_far, 3))`` unseen docks: uniform in the span / beyond it
    (:func:`_far_coords`), each redrawn until it classifies as meant (after rounding) and lies more
    than 2 cm or 2 deg from every trained and already drawn dock ``trained`` ``(T, 3)``."""
    drawn = np.asarray(trained, dtype=np.float64).reshape(-1, 3)
    out: dict[str, list[np.ndarray]] = {"unseen_near": [], "unseen_far": []}
    for cond, n in (("unseen_near", n_near), ("unseen_far", n_far)):
        for k in range(n):
            for _ in range(1000):
                c = rng.uniform(span[0], span[1]) if cond == "unseen_near" else _far_coords(k, span, rng, far)
                dock = docks_from_coords(c[None], source, centre)[0]
                ok = classify_dock(dock_coords(dock[None], source, centre), span, far)[0] == cond
                if ok and _apart(dock, drawn):
                    break
            else:
                raise ValueError(f"could not draw {cond} dock {k} apart from the others")
            out[cond].append(dock)
            drawn = np.vstack([drawn, dock])
    return tuple(np.array(out[c]).reshape(-1, 3) for c in ("unseen_near", "unseen_far"))  # type: ignore[return-value]


def nearest_distances(docks: np.ndarray, trained: np.ndarray) -> np.ndarray:
    """``(M, 3)`` docks against ``(T, 3)`` trained docks -> ``(M, 4)``: the smallest ``|dx|`` m,
    ``|dy|`` m, xy distance m and ``|dyaw|`` deg to any trained dock (each minimised on its own)."""
    d, t = np.atleast_2d(docks)[:, None, :], np.atleast_2d(trained)[None, :, :]
    dx, dy = np.abs(d[..., 0] - t[..., 0]), np.abs(d[..., 1] - t[..., 1])
    dyaw = np.abs((d[..., 2] - t[..., 2] + np.pi) % (2 * np.pi) - np.pi)
    return np.stack([dx.min(1), dy.min(1), np.hypot(dx, dy).min(1), np.rad2deg(dyaw.min(1))], axis=1)


#: the row keys of :func:`nearest_distances`' columns
NEAREST_KEYS = ("nearest_dx_m", "nearest_dy_m", "nearest_dxy_m", "nearest_dyaw_deg")


@dataclass(frozen=True)
class DockPlan:
    """Every dock of one experiment. source ``(3,)``; train ``(n, 3)``; span ``(2, 3)`` of the trained
    docks (train and source) in dock coordinates; eval: ``[(dock (3,) tuple, condition)]``, the
    source dock first, then the near and the far docks."""

    source: tuple[float, float, float]
    train: np.ndarray
    span: np.ndarray
    eval: list[tuple[tuple[float, float, float], str]]

    @classmethod
    def draw(cls, exp: DockingExperiment) -> DockPlan:
        """Train docks from ``exp.seed`` alone (the same in every seed range); unseen docks from the
        experiment seed and its seed range (each range evaluates docks of its own)."""
        from ..sim.envs import NOMINAL_DOCK

        source, centre = np.asarray(NOMINAL_DOCK, dtype=np.float64), np.asarray(WORKSPACE_CENTRE)
        rng = np.random.default_rng([exp.seed, 101])
        train = docks_from_coords(stratified_coords(exp.train_docks, rng, default_ranges()), source, centre)
        trained = np.vstack([train, source])
        span = span_of(dock_coords(trained, source, centre))
        near, far = draw_unseen(
            exp.near_docks, exp.far_docks, span, trained, range_rng(exp, 1), source, centre, exp.far_excess
        )
        ev = [(_key(source), "source")]
        ev += [(_key(d), "unseen_near") for d in near] + [(_key(d), "unseen_far") for d in far]
        return cls(_key(source), train, span, ev)

    @property
    def trained(self) -> np.ndarray:
        """``(n + 1, 3)`` the train docks and the source dock."""
        return np.vstack([self.train, np.asarray(self.source)])

    def describe(self) -> dict:
        """The plan as JSON: train docks, span, and per eval dock its condition, coordinates and
        distances to the trained docks."""
        from ..sim.envs import NOMINAL_DOCK

        docks = np.array([d for d, _ in self.eval])
        coords = dock_coords(docks, np.asarray(NOMINAL_DOCK), np.asarray(WORKSPACE_CENTRE))
        near = nearest_distances(docks, self.trained)
        return {
            "source_dock": list(self.source),
            "workspace_centre": list(WORKSPACE_CENTRE),
            "train_docks": self.train.tolist(),
            "span": {
                n: self.span[:, j].round(4).tolist() for j, n in enumerate(("distance_ratio", "bearing_deg", "yaw_deg"))
            },
            "eval_docks": [
                {
                    "dock": list(d),
                    "dock_condition": cond,
                    "coords": dict(
                        zip(("distance_ratio", "bearing_deg", "yaw_deg"), coords[i].round(4).tolist(), strict=True)
                    ),
                    **dict(zip(NEAREST_KEYS, near[i].round(4).tolist(), strict=True)),
                }
                for i, (d, cond) in enumerate(self.eval)
            ],
        }


def _key(dock) -> tuple[float, float, float]:
    x, y, yaw = (round(float(v), 4) for v in dock)
    return x, y, yaw


def near_moves(exp: DockingExperiment, seeds: list[int], names: list[str]) -> list[dict[str, list[float]]]:
    """Per demo seed, ``{object name: [dx m, dy m, dyaw deg]}``: every object moved uniformly within a
    disc of ``near_xy_m`` and turned within ``+-near_yaw_deg`` (drawn from the seed range's stream)."""
    rng = range_rng(exp, 2)
    out = []
    for _ in seeds:
        move = {}
        for n in names:
            r, phi = exp.near_xy_m * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            yaw = rng.uniform(-exp.near_yaw_deg, exp.near_yaw_deg)
            move[n] = [round(float(r * np.cos(phi)), 5), round(float(r * np.sin(phi)), 5), round(float(yaw), 3)]
        out.append(move)
    return out
