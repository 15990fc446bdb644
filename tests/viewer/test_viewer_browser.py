"""The viewer end to end in a real browser: headless Chromium (Debian's package, driven by
Playwright's Python client) opens the page, shows a real and a synthesised clip, draws them, and
follows the frame slider.

Skipped where Chromium or Playwright is missing, unless SMASHG_REQUIRE_BROWSER=1 (as .ci/run
sets it): then their absence fails. SMASHG_VIEWER_SCREENSHOT=PATH keeps the screenshot (the
README's docs/viewer.png is made so).
"""
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from smashg_torch.viewer import ViewerThread, build_catalog

CHROMIUM = os.environ.get("SMASHG_CHROMIUM", "/usr/bin/chromium")
# as root, headless, no GPU (SwiftShader's WebGL), and nothing that reaches for the network
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def _require():
    problems = []
    if not Path(CHROMIUM).exists():
        problems.append(f"no Chromium at {CHROMIUM} (apt-get install chromium chromium-driver)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        problems.append("no playwright (pip install playwright)")
    if problems:
        if os.environ.get("SMASHG_REQUIRE_BROWSER") == "1":
            pytest.fail("; ".join(problems))
        pytest.skip("; ".join(problems))


def png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def wait_for_frame(page, test, timeout=30.0) -> int:
    """Poll the page's current frame (``body[data-frame]``) until ``test(frame)`` holds. (The
    page's Content-Security-Policy forbids eval, so Playwright's wait_for_function cannot run.)"""
    end = time.monotonic() + timeout
    while True:
        frame = int(page.locator("body").get_attribute("data-frame") or -1)
        if test(frame) or time.monotonic() > end:
            return frame
        time.sleep(0.05)


def drawn(img: np.ndarray) -> float:
    """Share of pixels that are not the white background."""
    return float((np.abs(img.astype(int) - 255).sum(axis=2) > 30).mean())


@pytest.fixture(scope="module")
def page(viewer_folder, tmp_path_factory):
    _require()
    from playwright.sync_api import sync_playwright

    folder = tmp_path_factory.mktemp("browser") / "served"
    shutil.copytree(viewer_folder, folder)
    cat = build_catalog([folder])
    errors = []
    with ViewerThread(cat, port=0) as srv, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        pg = browser.new_page(viewport={"width": 1280, "height": 800})
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(srv.url)
        pg.wait_for_selector("body[data-ready='1']", timeout=180_000)
        pg.errors = errors
        pg.catalog = cat
        yield pg
        browser.close()


def test_the_page_shows_a_real_and_a_synthesised_clip(page):
    a, b = page.locator("#clipA"), page.locator("#clipB")
    ids = {e.index: e for e in page.catalog.entries}
    ea, eb = ids[int(a.input_value())], ids[int(b.input_value())]
    assert (ea.kind, eb.kind) == ("real", "synthesised")
    assert page.locator("#captionA").text_content().endswith(f"({ea.kind}, {ea.root.name}/{ea.dataset.relative_to(ea.root).as_posix()})")
    for key in "AB":
        assert drawn(png(page.locator(f"#hand{key}").screenshot())) > 0.02, f"view {key} drew nothing"
        assert drawn(png(page.locator(f"#plane{key}").screenshot())) > 0.01, f"plane {key} drew nothing"
    assert not page.errors


def test_picking_another_clip_and_moving_the_slider_changes_the_counter_and_the_picture(page):
    real_ok = [e for e in page.catalog.entries if e.kind == "real" and e.label == "ok"]
    page.locator("#clipA").select_option(str(real_ok[-1].index))
    page.wait_for_selector("body[data-ready='1']", timeout=120_000)
    before = png(page.locator("#handA").screenshot())
    counter0 = page.locator("#counter").text_content()
    assert counter0.startswith("frame 1 / ")
    total = int(counter0.split("/")[1].split()[0])
    page.locator("#frame").fill(str(total - 1))
    assert wait_for_frame(page, lambda f: f == total - 1) == total - 1
    assert page.locator("#counter").text_content().startswith(f"frame {total} / {total}")
    after = png(page.locator("#handA").screenshot())
    changed = (np.abs(before.astype(int) - after.astype(int)).sum(axis=2) > 30).mean()
    assert changed > 0.005, "the hand did not move between the first and the last frame"
    shot = page.screenshot()
    keep = os.environ.get("SMASHG_VIEWER_SCREENSHOT")
    if keep:
        Path(keep).write_bytes(shot)
    assert drawn(png(shot)) > 0.05
    assert not page.errors


def test_play_advances_the_shared_clock(page):
    page.locator("#frame").fill("0")
    page.locator("#speed").select_option("4")
    page.locator("#play").click()
    assert wait_for_frame(page, lambda f: f > 2) > 2
    page.locator("#play").click()
    assert page.locator("#play").text_content() == "play"
