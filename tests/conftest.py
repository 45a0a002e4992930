"""Fixtures shared by every test folder."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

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
