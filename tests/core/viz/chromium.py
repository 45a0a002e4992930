"""What the viewer's browser test reads and does on the page (the browser itself: the ``chromium`` fixture)."""

from __future__ import annotations

import io

import numpy as np

# The viewer's own state, read through plotly's graph div: which slider step is active, the points
# plotted now (decoded from the page's typed arrays) and the frame's title.
READ_VIEWER = """
const g = document.getElementById("viewer");
if (!g || !g._fullData || !g._transitionData) return null;
const cloud = g._fullData[0];
return {active: g.layout.sliders[0].active, frames: g._transitionData._frames.length,
        x: Array.from(cloud.x), y: Array.from(cloud.y), z: Array.from(cloud.z),
        colour: Array.from(cloud.marker.color), title: g.layout.title.text};
"""


def click_slider(driver, fraction: float) -> None:
    """Click the viewer's time slider at ``fraction`` (0 left end, 1 right end) of its rail."""
    from selenium.webdriver.common.action_chains import ActionChains

    rail = driver.find_element("css selector", ".slider-rail-touch-rect")
    dx = int((fraction - 0.5) * rail.size["width"])  # Selenium offsets are from the element's centre
    ActionChains(driver).move_to_element_with_offset(rail, dx, 0).click().perform()


def screenshot_stats(png: bytes) -> tuple[float, int]:
    """(fraction of pixels that are not near-white, number of distinct colours) of a screenshot."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    inked = (img < 235).any(axis=2).mean()
    return float(inked), len(np.unique(img.reshape(-1, 3), axis=0))
