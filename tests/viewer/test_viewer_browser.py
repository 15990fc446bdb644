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


# --- what a person sees: upright hands, turning, layout ----------------------------------------------
def show_clip(page, entry, frame="last", mesh=True, skeleton=False):
    """Clip ``entry`` in view A at its first or last frame, with the mesh and skeleton as asked."""
    page.locator("#clipA").select_option(str(entry.index))
    page.wait_for_selector("body[data-ready='1']", timeout=120_000)
    for box, on in (("#mesh", mesh), ("#skeleton", skeleton)):
        if page.locator(box).is_checked() != on:
            page.locator(box).click()
    page.locator("#view-reset").click()
    total = int(page.locator("#counter").text_content().split("/")[1].split()[0])
    k = total - 1 if frame == "last" else 0
    page.locator("#frame").fill(str(k))
    assert wait_for_frame(page, lambda f: f == k) == k
    return png(page.locator("#handA").screenshot())


def colour_blobs(img_bgr, rgb, tol=40, erode=1):
    """Pixels of one skeleton colour with the 1-px bones eroded away: the keypoint dots."""
    target = np.array(rgb[::-1], int)
    mask = (np.abs(img_bgr.astype(int) - target).max(axis=2) < tol).astype(np.uint8)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8), iterations=erode)
    ys, xs = np.nonzero(mask)
    return np.stack([xs, ys], axis=1)


def tip_and_wrist(img, finger):
    """Screen positions (x, y; y down) of ``finger``'s tip and of the wrist, read from the colours of
    the skeleton's dots: the wrist is the one grey dot; the tip is the dot of the finger's colour
    farthest from it."""
    from smashg_torch.rendering.skeleton import FINGER_COLORS, PALM_COLOR

    wrist = colour_blobs(img, PALM_COLOR)
    dots = colour_blobs(img, FINGER_COLORS[finger])
    assert len(wrist) and len(dots), f"no wrist ({len(wrist)}) or {finger} ({len(dots)}) pixels on screen"
    w = wrist.mean(axis=0)
    tip = dots[np.argmax(np.linalg.norm(dots - w, axis=1))]
    return tip, w


@pytest.mark.parametrize("gesture, finger", [("thumbs_up", "thumb"), ("paper", "middle")])
def test_hands_stand_as_the_camera_saw_them(page, gesture, finger):
    """Thumbs-up at its last frame has the thumb tip above the wrist on screen, paper the middle
    fingertip (the keypoints' y axis points down, as the camera's does)."""
    entry = next(e for e in page.catalog.entries if e.kind == "real" and e.label == gesture)
    img = show_clip(page, entry, mesh=False, skeleton=True)
    tip, wrist = tip_and_wrist(img, finger)
    height = img.shape[0]
    assert tip[1] < wrist[1] - 0.1 * height, f"{gesture}: {finger} tip at y={tip[1]}, wrist at y={wrist[1]:.0f} (y down)"
    assert not page.errors


def silhouette(img, background) -> np.ndarray:
    """The hand's mask (the largest blob unlike the background: not the caption or the frame
    counter) cropped to its bounding box and resized to 64x64."""
    mask = (np.abs(img.astype(int) - np.asarray(background, int)).max(axis=2) > 24).astype(np.uint8)
    mask[:2], mask[-2:], mask[:, :2], mask[:, -2:] = 0, 0, 0, 0  # the canvas's border
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
    assert n > 1, "no hand on screen"
    mask = (labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])).astype(np.uint8)
    ys, xs = np.nonzero(mask)
    assert len(xs) > 100, "no hand on screen"
    crop = mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    return cv2.resize(crop * 255, (64, 64), interpolation=cv2.INTER_AREA) > 127


def test_the_viewer_shows_the_hand_as_the_video_does(page, tmp_path):
    """The viewer's silhouette of thumbs-up at its last frame against the frame the videos render
    for the same clip (same fit, same viewpoint): their masks, each cropped to its bounds, overlap
    (intersection over union); upside down or from behind they do not."""
    from smashg_torch.rendering.mesh import BACKGROUND
    from smashg_torch.rendering.pipeline import render_clip_video

    entry = next(e for e in page.catalog.entries if e.kind == "real" and e.label == "thumbs_up")
    shown = silhouette(show_clip(page, entry, mesh=True, skeleton=False), (255, 255, 255))
    clip = entry.clip
    render_clip_video(clip.keypoints, clip.mask, frames_dir=tmp_path / "frames", side_by_side_view=False, size=(480, 480))
    last = sorted((tmp_path / "frames").glob("*.png"))[-1]
    video = cv2.imread(str(last))
    bg = (np.asarray(BACKGROUND[:3]) * 255).round()[::-1]
    rendered = silhouette(video, bg)
    keep = os.environ.get("SMASHG_VIEWER_PAIR")  # the README's docs/viewer.png: the page beside the video frame
    if keep:
        shot = png(page.screenshot())
        frame = cv2.resize(video, (shot.shape[0] * video.shape[1] // video.shape[0], shot.shape[0]))
        cv2.putText(frame, "the video's frame", (12, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (60, 60, 60), 2, cv2.LINE_AA)
        cv2.imwrite(keep, np.concatenate([shot, np.full((shot.shape[0], 8, 3), 255, np.uint8), frame], axis=1))
    iou = (shown & rendered).sum() / (shown | rendered).sum()
    flipped = (shown[::-1] & rendered).sum() / (shown[::-1] | rendered).sum()
    assert iou > 0.7 and iou > flipped + 0.1, f"silhouettes overlap {iou:.2f} (upside down: {flipped:.2f})"


def test_turning_never_loses_the_hand(page):
    entry = next(e for e in page.catalog.entries if e.kind == "real" and e.label == "paper")
    show_clip(page, entry)
    box = page.locator("#handA").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    for dx in (100, 200, 400):
        page.locator("#view-reset").click()
        page.mouse.move(cx - dx / 2, cy)
        page.mouse.down()
        page.mouse.move(cx + dx / 2, cy, steps=8)
        page.mouse.up()
        assert drawn(png(page.locator("#handA").screenshot())) > 0.01, f"the hand vanished after a drag of {dx} px"
    for view in ("side", "top", "front"):
        page.locator(f"#view-{view}").click()
        assert drawn(png(page.locator("#handA").screenshot())) > 0.01, f"nothing drawn in the {view} view"


def test_keys_play_and_step(page):
    entry = next(e for e in page.catalog.entries if e.kind == "real" and e.label == "ok")
    show_clip(page, entry, frame="first")
    page.locator("#skeleton").focus()  # Space must not toggle a focused checkbox
    checked = page.locator("#skeleton").is_checked()
    page.keyboard.press("ArrowRight")
    assert wait_for_frame(page, lambda f: f == 1) == 1
    page.keyboard.press("ArrowLeft")
    assert wait_for_frame(page, lambda f: f == 0) == 0
    page.keyboard.press("Space")
    assert page.locator("#play").text_content() == "pause"
    page.keyboard.press("Space")
    assert page.locator("#play").text_content() == "play"
    assert page.locator("#skeleton").is_checked() == checked
    assert "Space" in page.locator("#keys").text_content()


def test_the_clip_list_is_grouped_by_gesture_and_kind(page):
    groups = page.locator("#clipA optgroup")
    labels = [groups.nth(i).get_attribute("label") for i in range(groups.count())]
    assert "ok (real)" in labels and "ok (synthesised)" in labels and "paper (real)" in labels
    assert len(labels) == len(set(labels)) and len(labels) >= 7


@pytest.mark.parametrize("width", [480, 1920])
def test_the_layout_fits_the_window(page, width):
    """At 480 px A sits above B: no sideways scroll and no canvases overlapping; at 1920 px the
    plane grows with its panel."""
    page.set_viewport_size({"width": width, "height": 900})
    try:
        time.sleep(0.3)
        # (the page's Content-Security-Policy forbids evaluate: no scrollWidth; every box is measured instead)
        boxes = {k: page.locator(f"#{k}").bounding_box() for k in ("handA", "handB", "planeA", "planeB")}
        for sel in ("header", "main", "footer", "#clipA", "#clipB", "#frame", "#keys"):
            b = page.locator(sel).bounding_box()
            assert b["x"] >= 0 and b["x"] + b["width"] <= width + 1, f"{sel} sticks out of a {width} px window: {b}"
        for k, b in boxes.items():
            assert b["x"] >= 0 and b["x"] + b["width"] <= width + 1, f"{k} sticks out of a {width} px window: {b}"
        names = list(boxes)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                A, B = boxes[a], boxes[b]
                overlap_x = min(A["x"] + A["width"], B["x"] + B["width"]) - max(A["x"], B["x"])
                overlap_y = min(A["y"] + A["height"], B["y"] + B["height"]) - max(A["y"], B["y"])
                assert overlap_x <= 1 or overlap_y <= 1, f"{a} and {b} overlap at {width} px"
        if width == 480:
            assert boxes["handB"]["y"] > boxes["planeA"]["y"], "B is not below A in a narrow window"
        else:
            assert boxes["planeA"]["width"] > 800, "the plane does not grow with its panel"
    finally:
        page.set_viewport_size({"width": 1280, "height": 800})
