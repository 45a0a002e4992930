"""The cache warm-up reaches every compiled kernel, in the specialisations a job uses."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

from dockanywhere.core import compiled
from dockanywhere.core.augment import AugmentConfig, augment
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.docks.proposals import SampleSpec
from numba.core.registry import CPUDispatcher

CORE = Path(compiled.__file__).parent
ROOT = Path(__file__).resolve().parents[2]


def kernels() -> dict[str, CPUDispatcher]:
    """Every numba kernel of the engine, by ``module.name``: those of each source file that imports numba."""
    out = {}
    for path in sorted(CORE.rglob("*.py")):
        if "import numba" not in path.read_text():
            continue
        name = "dockanywhere.core." + ".".join(path.relative_to(CORE).with_suffix("").parts)
        module = importlib.import_module(name)
        for attr, v in vars(module).items():
            if isinstance(v, CPUDispatcher) and v.__module__ == module.__name__:
                out[f"{name}.{attr}"] = v
    return out


def test_the_warm_up_caches_every_kernel(tmp_path):
    """From an empty cache, ``python -m dockanywhere.core.compiled`` leaves an entry for each kernel
    (those only called from other kernels included)."""
    env = os.environ | {"NUMBA_CACHE_DIR": str(tmp_path)}
    subprocess.run([sys.executable, "-m", "dockanywhere.core.compiled"], env=env, check=True, timeout=600)
    cached = {p.name.split("-")[0] for p in tmp_path.rglob("*.nbi")}  # "<module>.<function>-<line>.py311.nbi"
    names = {".".join(k.split(".")[-2:]) for k in kernels()}
    assert len(names) >= 20  # the scan finds them
    assert sorted(names - cached) == []


def test_a_job_after_the_warm_up_compiles_nothing_new(tmp_path):
    """On real data (DemoGen's flower: rigid robot points, the scene's collision grid, parsing's
    neighbour queries), the pipeline calls the kernels with the types the warm-up compiled."""
    compiled.warm()
    before = {k: set(d.signatures) for k, d in kernels().items()}
    flower = ROOT / "data" / "demogen" / "flower.zarr"
    source = open_dataset(flower, ROOT / "tests" / "data" / "demogen" / "flower.yaml")
    report = augment(source, tmp_path / "out.zarr", AugmentConfig(sample=SampleSpec(count=2, seed=0)), progress=False)
    assert report.episodes
    after = {k: set(d.signatures) for k, d in kernels().items()}
    assert {k: s - before[k] for k, s in after.items() if s - before[k]} == {}
