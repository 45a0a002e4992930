"""The status page at ``/`` in a real browser: headless Chromium (Debian's chromium + chromium-driver) driven
by Selenium against a live one-machine stack (embedded broker, local store, a worker process)."""

from __future__ import annotations

import pytest
from conftest import MUG, TOKEN, upload, wait_job, zip_dataset

pytestmark = pytest.mark.service

# Everything the assertions need, read in one script: the page re-renders its table every 2 s.
READ_PAGE = """
const id = arguments[0];
const row = document.querySelector(`tr.job[data-id="${id}"]`);
const img = document.getElementById("dock-map");
const report = document.getElementById("report");
const bar = row && row.querySelector("progress");
return {
  row: row ? Array.from(row.children, td => td.textContent) : null,
  stateClass: row ? row.children[2].className : null,
  progress: bar ? {value: bar.value, max: bar.max, position: bar.position} : null,
  heading: (document.querySelector("#detail h2") || {}).textContent || null,
  report: report ? report.textContent : null,
  image: img ? {complete: img.complete, width: img.naturalWidth, height: img.naturalHeight, src: img.src} : null,
  error: document.getElementById("error").textContent,
};
"""


def test_status_page_shows_a_finished_job(tmp_path, shared_stack, chromium):
    from selenium.webdriver.support.ui import WebDriverWait

    stack = shared_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        body = {"dataset_id": ds["id"], "docks": [[0.03, 0.02, 0.05], [-0.02, 0.03, -0.05]], "seed": 1}
        r = c.post("/v1/jobs/augment", json=body)
        assert r.status_code == 202, r.text
        job = wait_job(c, r.json()["id"])
        assert job["state"] == "succeeded", (job, stack.log_tail())
        report = c.get(f"/v1/jobs/{job['id']}/artifacts/report.json").json()

    driver = chromium(window=(1280, 1100))
    driver.get(f"{stack.url}/#token={TOKEN}&job={job['id']}")
    assert driver.title == "DockAnywhere jobs"

    def rendered(d):
        page = d.execute_script(READ_PAGE, job["id"])
        img = page["image"]
        return page if page["row"] and page["report"] and img and img["complete"] and img["width"] > 0 else None

    try:
        page = WebDriverWait(driver, 30, poll_frequency=0.2).until(rendered)
    except Exception:
        driver.save_screenshot(str(tmp_path / "status-page-timeout.png"))
        pytest.fail(
            f"the page never rendered the job: {driver.execute_script(READ_PAGE, job['id'])}\n"
            f"{driver.get_log('browser')}"
        )
    shot = tmp_path / "status-page.png"
    assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
    browser_log = driver.get_log("browser")

    assert page["error"] == ""
    # the jobs table: [short id, kind, state, progress, stage or error, created]
    assert page["row"][0] == job["id"][:8] and page["row"][1] == "augment"
    assert page["row"][2] == "succeeded" and page["stateClass"] == "state-succeeded"
    assert page["progress"] == {"value": 1, "max": 1, "position": 1}, page["progress"]
    assert page["row"][3].strip() == "100%"
    # the job's detail: the report's summary and the dock map the worker drew
    assert page["heading"] == f"job {job['id']} (succeeded)"
    want = f"{len(report['episodes'])} episodes from {len(report['source_episodes'])} source episodes; refused: "
    assert page["report"].startswith(want), (page["report"], want)
    refused = len(report["rejected"])
    assert (page["report"] == want + "none") == (refused == 0), page["report"]
    assert page["image"]["src"].startswith("blob:") and page["image"]["width"] >= 100 and page["image"]["height"] >= 100
    # no script error and no failed request (the browser asks for a favicon the API does not serve)
    severe = [e for e in browser_log if e["level"] == "SEVERE" and "favicon.ico" not in e["message"]]
    assert not severe, severe
    print(f"screenshot: {shot}")  # pytest -s shows where to look at it


READ_DETAIL = """
const pick = (id) => { const e = document.getElementById(id); return e ? e.textContent : null; };
const img = document.getElementById("loss-curve");
return {
  heading: (document.querySelector("#detail h2") || {}).textContent || null,
  summary: pick("run-summary"), failure: pick("detail-error"), error: pick("error"),
  image: img ? {complete: img.complete, width: img.naturalWidth} : null,
};
"""


def _wait_page(driver, tmp_path, until, what: str) -> dict:
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        return WebDriverWait(driver, 30, poll_frequency=0.2).until(
            lambda d: (p := d.execute_script(READ_DETAIL)) and until(p) and p
        )
    except Exception:
        driver.save_screenshot(str(tmp_path / "status-page-timeout.png"))
        pytest.fail(f"the page never showed {what}: {driver.execute_script(READ_DETAIL)}")


def test_status_page_shows_train_failures_and_mistakes_in_words(tmp_path, shared_stack, chromium):
    from selenium.webdriver.support.ui import WebDriverWait

    stack = shared_stack
    with stack.client() as c:
        ds = upload(c, zip_dataset(MUG, tmp_path / "mug.zip")).json()
        r = c.post("/v1/jobs/train", json={"dataset_id": ds["id"], "epochs": 1, "batch_size": 16, "num_points": 256})
        assert r.status_code == 202, r.text
        train = wait_job(c, r.json()["id"], timeout_s=300)
        assert train["state"] == "succeeded", (train, stack.log_tail())
        # every dock 5 m away is refused: the job fails in the worker, with the reasons
        r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "docks": [[5.0, 5.0, 0.0]]})
        failed = wait_job(c, r.json()["id"])
        assert failed["state"] == "failed", failed

    driver = chromium(window=(1280, 1100))
    driver.get(f"{stack.url}/#token={TOKEN}&job={train['id']}")
    page = _wait_page(
        driver,
        tmp_path,
        lambda p: p["summary"] and p["image"] and p["image"]["width"] > 0,
        "the train job's summary and loss curve",
    )
    assert page["heading"] == f"job {train['id']} (succeeded)"
    assert "1 epochs" in page["summary"] and "final loss" in page["summary"], page

    driver.get(f"{stack.url}/#token={TOKEN}&job={failed['id']}")
    driver.refresh()
    page = _wait_page(driver, tmp_path, lambda p: p["failure"], "the failed job's reason")
    assert page["failure"] == "It failed: " + failed["error"]
    # the job list is a fetch of its own: wait for the failed job's row
    bar = WebDriverWait(driver, 30, poll_frequency=0.2).until(
        lambda d: d.execute_script(
            "const b = document.querySelector(arguments[0]); return b ? [b.value] : null",
            f'tr.job[data-id="{failed["id"]}"] progress',
        )
    )[0]
    assert bar == 1  # a failed job's bar is full (in the failed colour), not left where it stopped

    driver.get(f"{stack.url}/#token={TOKEN}&job=0123456789abcdef")
    driver.refresh()
    page = _wait_page(driver, tmp_path, lambda p: p["failure"], "the unknown job in words")
    assert page["failure"] == "job 0123456789abcdef was not found (or belongs to another token)"

    driver.execute_script("localStorage.clear()")
    driver.get(f"{stack.url}/#token=wrong&job={train['id']}")
    driver.refresh()
    page = _wait_page(driver, tmp_path, lambda p: p["error"], "the wrong token in words")
    assert "token was not accepted" in page["error"] and "undefined" not in page["error"]
