"""Episode viewers in the service: an augment job writes the first few, the API has a worker make any
other on demand, and the status page lists and opens them (headless Chromium against a live stack)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import MUG, TOKEN, upload, wait_job, wait_until, zip_dataset

pytestmark = pytest.mark.service

VIEWERS_WRITTEN = 3  # the viewer_episodes setting's default

# The viewer's own plotly state, read inside its frame: the active slider step and the points plotted now.
READ_VIEWER = """
const g = document.getElementById("viewer");
if (!g || !g._fullData || !g._transitionData) return null;
return {active: g.layout.sliders[0].active, title: g.layout.title.text, x: Array.from(g._fullData[0].x)};
"""


def _inked(png: bytes) -> tuple[float, int]:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    return float((img < 235).any(axis=2).mean()), len(np.unique(img.reshape(-1, 3), axis=0))


def _augment(c, tmp_path) -> dict:
    ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
    r = c.post(
        "/v1/jobs/augment",
        json={"dataset_id": ds["id"], "docks": [[0.03, 0.02, 0.05], [-0.02, 0.03, -0.05]], "seed": 1},
    )
    assert r.status_code == 202, r.text
    return wait_job(c, r.json()["id"])


def test_viewers_are_written_listed_and_made_on_demand(tmp_path, local_stack):
    # a stack of its own (not shared_stack): its log must count this test's render tasks only
    with local_stack.client() as c:
        job = _augment(c, tmp_path)
        assert job["state"] == "succeeded", (job, local_stack.log_tail())
        n = job["result"]["episodes"]
        assert n == 6
        items = {a["name"]: a for a in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
        written = [f"viewer/episode_{i}.html" for i in range(VIEWERS_WRITTEN)]
        assert set(written) <= set(items) and all(items[w]["media_type"] == "text/html" for w in written)
        assert not any(name == "viewer/episode_4.html" for name in items)

        r = c.get(f"/v1/jobs/{job['id']}/artifacts/viewer/episode_0.html")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert "Plotly.newPlot" in r.text and int(r.headers["content-length"]) == items[written[0]]["size_bytes"]

        first = c.get(f"/v1/jobs/{job['id']}/artifacts/viewer/episode_4.html")
        assert first.status_code == 202 and first.headers["retry-after"] == "2", first.text
        got = wait_until(
            lambda: (x := c.get(f"/v1/jobs/{job['id']}/artifacts/viewer/episode_4.html")).status_code == 200 and x,
            120,
            "the on-demand viewer",
            every_s=0.5,
        )
        assert "episode 4" in got.text and got.headers["content-type"].startswith("text/html")
        # every poll while it was made asked for the same page: one render task, not one per GET
        log = local_stack.log_tail(200_000).splitlines()
        received = sum("Task dockanywhere.viewer.render[" in line and "] received" in line for line in log)
        assert received == 1, received

        assert c.get(f"/v1/jobs/{job['id']}/artifacts/viewer/episode_{n}.html").status_code == 404
        assert c.get(f"/v1/jobs/{job['id']}/artifacts/viewer/notes.html").status_code == 404


def test_status_page_opens_a_viewer_and_its_slider_moves(tmp_path, shared_stack, chromium):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.support.ui import WebDriverWait

    with shared_stack.client() as c:
        job = _augment(c, tmp_path)
        assert job["state"] == "succeeded", (job, shared_stack.log_tail())
    driver = chromium(window=(1280, 1100))
    try:
        driver.get(f"{shared_stack.url}/#token={TOKEN}&job={job['id']}")
        wait = WebDriverWait(driver, 60, poll_frequency=0.2)
        links = wait.until(
            lambda d: (a := d.find_elements("css selector", "#viewer-links a")) and len(a) == VIEWERS_WRITTEN and a
        )
        assert [a.get_attribute("data-name") for a in links] == [
            f"viewer/episode_{i}.html" for i in range(VIEWERS_WRITTEN)
        ]
        links[1].click()
        wait.until(lambda d: d.find_element("id", "viewer-status").text == "viewer/episode_1.html")
        frame = driver.find_element("id", "viewer-frame")
        driver.execute_script("arguments[0].scrollIntoView()", frame)
        driver.switch_to.frame(frame)
        before = wait.until(lambda d: d.execute_script(READ_VIEWER))
        assert before["active"] == 0 and "episode 1" in before["title"]
        rail = driver.find_element("css selector", ".slider-rail-touch-rect")
        ActionChains(driver).move_to_element_with_offset(rail, int(0.3 * rail.size["width"]), 0).click().perform()
        after = wait.until(
            lambda d: (r := d.execute_script(READ_VIEWER)) and r["active"] != 0 and r["x"] != before["x"] and r
        )
        assert f"frame {after['active']}/" in after["title"]
        driver.switch_to.default_content()
        inked, colours = _inked(driver.get_screenshot_as_png())
        assert inked > 0.03 and colours > 50, (inked, colours)

        # any other episode: typed in, made by a worker on demand, then shown
        box = driver.find_element("css selector", "#viewer-any input")
        box.clear()
        box.send_keys("5")
        driver.find_element("css selector", "#viewer-any button").click()
        WebDriverWait(driver, 120, poll_frequency=0.5).until(
            lambda d: d.find_element("id", "viewer-status").text == "viewer/episode_5.html"
        )
        driver.switch_to.frame(driver.find_element("id", "viewer-frame"))
        other = wait.until(lambda d: d.execute_script(READ_VIEWER))
        assert "episode 5" in other["title"]
        driver.switch_to.default_content()
        severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE" and "favicon.ico" not in e["message"]]
        assert not severe, severe
    except Exception:
        driver.save_screenshot(str(tmp_path / "viewer-timeout.png"))
        raise
