"""The episode viewer in a real browser: the slider changes the plotted frame (read through the page's
own plotly state), and the page draws something."""

from __future__ import annotations

import numpy as np
from chromium import READ_VIEWER, click_slider, screenshot_stats
from dockanywhere.core.dataset import open_dataset
from dockanywhere.core.viz.episode_view import view_episode
from dockanywhere.core.viz.viewer import frame_kinds, quantise_mm


def test_slider_changes_the_plotted_frame(mug_augmented, tmp_path, chromium):
    from selenium.webdriver.support.ui import WebDriverWait

    aug, index = mug_augmented, 5
    html = view_episode(
        aug.out, index, tmp_path / "ep.html", source=aug.source, describe=str(aug.spec), report=aug.report_path
    ).path
    ep = open_dataset(aug.out).episode(index)
    kinds = frame_kinds(aug.report["episodes"][index]["segments"], ep.num_frames, "output")
    driver = chromium()
    driver.get(html.as_uri())
    wait = WebDriverWait(driver, 60, poll_frequency=0.2)
    first = wait.until(lambda d: d.execute_script(READ_VIEWER))
    assert first["active"] == 0 and first["frames"] == ep.num_frames
    xyz0 = quantise_mm(ep.point_cloud[0, :, :3])
    assert np.array_equal(np.c_[first["x"], first["y"], first["z"]], xyz0)
    assert first["colour"] == ep.point_label[0].tolist()

    click_slider(driver, 0.8)
    # the slider moves first, then the animation redraws: wait for both
    now = wait.until(lambda d: (r := d.execute_script(READ_VIEWER)) and r["active"] != 0 and r["x"] != first["x"] and r)
    t = now["active"]
    assert t > ep.num_frames // 2
    # the plotted points are frame t's, exactly (millimetres), with frame t's labels
    assert np.array_equal(np.c_[now["x"], now["y"], now["z"]], quantise_mm(ep.point_cloud[t, :, :3]))
    assert now["colour"] == ep.point_label[t].tolist()
    assert f"frame {t}/{ep.num_frames - 1}" in now["title"] and f"<b>{kinds[t]}</b>" in now["title"]

    inked, colours = screenshot_stats(driver.get_screenshot_as_png())
    assert inked > 0.03 and colours > 50, (inked, colours)
