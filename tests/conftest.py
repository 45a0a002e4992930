"""Fixtures shared by every test folder."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fixtures.paths import sample, spec

# the suite's shared fixtures, visible in every test folder, and how its tests spread over xdist workers
pytest_plugins = ["fixtures.sim", "fixtures.scheduling"]

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
CHROME_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
)


@pytest.fixture
def chromium(tmp_path: Path) -> Iterator[Callable[..., object]]:
    """A factory of headless Chromium drivers (Debian's chromium + chromium-driver, driven by Selenium):
    ``chromium(window=(w, h))``; every driver it made is closed after the test. The browser's console log
    is kept (``driver.get_log("browser")``)."""
    for path, pkg in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not path.exists():
            pytest.fail(f"{path} is missing: apt-get install -y {pkg}")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.fail("selenium is not installed (pip install 'selenium>=4.20')")
    drivers: list = []

    def make(window: tuple[int, int] = (1400, 950)):
        opts = webdriver.ChromeOptions()
        opts.binary_location = str(CHROMIUM)
        for flag in (*CHROME_FLAGS, f"--window-size={window[0]},{window[1]}"):
            opts.add_argument(flag)
        profile = tmp_path / f"chrome-profile-{len(drivers)}"
        profile.mkdir()
        opts.add_argument(f"--user-data-dir={profile}")
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        # An explicit driver path: Selenium Manager never runs (it would try to download one).
        service = Service(str(CHROMEDRIVER), log_output=str(tmp_path / f"chromedriver-{len(drivers)}.log"))
        drivers.append(webdriver.Chrome(service=service, options=opts))
        return drivers[-1]

    yield make
    for d in drivers:
        d.quit()


@dataclass
class DemogenAugmented:
    """One DemoGen sample augmented to 4 sampled docks (seed 0) by the CLI; read-only for tests."""

    name: str
    source: Path
    spec: Path
    out: Path
    report_path: Path
    report: dict = field(init=False)

    def __post_init__(self) -> None:
        self.report = json.loads(self.report_path.read_text())


@pytest.fixture(scope="session")
def demogen_augmented(tmp_path_factory) -> Callable[[str], DemogenAugmented]:
    """``demogen_augmented(name)``: the sample ``name`` (mug, flower, egg) augmented once per session."""
    from dockanywhere.core.cli import main

    done: dict[str, DemogenAugmented] = {}

    def get(name: str) -> DemogenAugmented:
        if name not in done:
            tmp = tmp_path_factory.mktemp(f"{name}-augmented")
            src, describe = sample(name), spec(name)
            out, rep = tmp / "out.zarr", tmp / "r.json"
            args = ["augment", str(src), "--docks", "4", "--seed", "0", "--out", str(out), "--report", str(rep)]
            assert main([*args, "--describe", str(describe), "--no-progress"]) == 0
            done[name] = DemogenAugmented(name, src, describe, out, rep)
        return done[name]

    return get
