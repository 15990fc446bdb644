#!/usr/bin/env python
"""What a clip costs the viewer: the mesh request without and with the IK cache, and the
binary payload against the same numbers as JSON lists of floats.

    python experiments/bench_viewer.py --data data/builtin --clips 6
    python experiments/bench_viewer.py --page runs/demo      # time to the first hand on screen


For each of the first --clips clips of a dataset (copied to a temporary folder, so nothing is
written beside the real data): the first request (batched IK + skinning + encoding, the cache
written), a request from a fresh server process's point of view (the cache file read), and a
repeat (memory). Sizes: the binary payload (float32 vertices per frame, keypoints, mask) and the
same arrays as a JSON list of floats rounded to 5 decimals, as a naive page would get them.

``--page FOLDER`` instead opens the page on FOLDER (e.g. the demo's output; copied to a temporary
folder) in headless Chromium at 1280x800 and times, from the moment the page is asked for: the
first hand on screen (view A or B, whichever comes first), both hands, and both planes: a new
viewer with the folder as it is (the demo caches the meshes of the first two clips) and the page
opened at once; the same without any mesh cache (the IK runs), opened at once and 8 s after the
viewer started (its warm-up done); and a second page on that viewer. Needs Chromium and Playwright, as the browser tests do.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smashg_torch.data.builtin import open_dataset  # noqa: E402
from smashg_torch.viewer import Meshes, build_catalog, decode_mesh  # noqa: E402


def page_rows(folder: Path, chromium: str = "/usr/bin/chromium") -> None:
    from playwright.sync_api import sync_playwright

    from smashg_torch.viewer import ViewerThread

    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

    def wait(page, selector_any, t0, timeout=300.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for sel in selector_any:
                if page.locator(f"body[{sel}]").count():
                    return time.perf_counter() - t0
            time.sleep(0.01)
        return float("nan")

    def open_page(browser, url):
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        t0 = time.perf_counter()
        page.goto(url)
        times = (wait(page, ["data-hand-a='1'", "data-hand-b='1'"], t0), wait(page, ["data-hand-a='1'][data-hand-b='1'"], t0),
                 wait(page, ["data-ready='1'"], t0))
        page.close()
        return times

    rows = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=flags)
        for delay, keep_cache in ((0.0, True), (0.0, False), (8.0, False)):
            with tempfile.TemporaryDirectory() as tmp:
                served = Path(tmp) / folder.name
                shutil.copytree(folder, served, ignore=None if keep_cache else shutil.ignore_patterns(".*.viewer.npz"))
                cat = build_catalog([served])
                with ViewerThread(cat, port=0) as srv:
                    time.sleep(delay)
                    when = "at once" if not delay else f"{delay:g} s after it started"
                    cache = "the folder's mesh caches (the demo writes those of the first two clips)" if keep_cache else "no mesh cache"
                    rows.append((f"a new viewer, {cache}; page opened {when}", *open_page(browser, srv.url)))
                    if delay:
                        rows.append(("the same viewer, a second page", *open_page(browser, srv.url)))
        browser.close()
    print(f"page on {folder} ({len(cat.entries)} clips), headless Chromium 1280x800")
    print("| page load | first hand on screen s | both hands s | both planes s |")
    print("|---|---:|---:|---:|")
    for run, first, both, ready in rows:
        print(f"| {run} | {first:.2f} | {both:.2f} | {ready:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="data/builtin", help="a dataset folder (made if it is the built-in one and absent)")
    ap.add_argument("--clips", type=int, default=6, help="how many clips to time (default: 6)")
    ap.add_argument("--page", default=None, help="a folder to open the page on, to time the first hand on screen (see above)")
    args = ap.parse_args()
    if args.page:
        return page_rows(Path(args.page))
    torch.set_num_threads(1)
    ds = open_dataset(args.data, generate=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "served"
        shutil.copytree(ds.root, folder)
        cat = build_catalog([folder])
        entries = cat.entries[: args.clips]
        Meshes().model()  # load the hand model before timing
        rows = []
        for e in entries:
            t0 = time.perf_counter()
            body = Meshes().mesh(e)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            fresh = Meshes()
            fresh.model()
            t1 = time.perf_counter()
            assert fresh.mesh(e) == body
            cached = time.perf_counter() - t1
            t0 = time.perf_counter()
            fresh.mesh(e)
            memory = time.perf_counter() - t0
            m = decode_mesh(body)
            as_json = json.dumps({"vertices": np.round(m["vertices"].astype(float), 5).tolist(),
                                  "keypoints": np.round(np.nan_to_num(m["keypoints"]).astype(float), 5).tolist(),
                                  "mask": m["mask"].tolist()})
            rows.append((e.clip.name, m["T"], first, cached, memory, len(body), len(as_json)))
    print(f"| clip | frames | first request (IK) ms | from the cache file ms | from memory ms | binary kB | JSON kB | JSON / binary |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, T, first, cached, memory, nb, nj in rows:
        print(f"| {name} | {T} | {1000 * first:.0f} | {1000 * cached:.1f} | {1000 * memory:.3f} | {nb / 1024:.0f} | {nj / 1024:.0f} | {nj / nb:.1f}x |")
    f = np.array([r[2] for r in rows]); c = np.array([r[3] for r in rows])
    nb = np.array([r[5] for r in rows]); nj = np.array([r[6] for r in rows]); T = np.array([r[1] for r in rows])
    print(f"\nmean: first request {1000 * f.mean():.0f} ms ({1000 * f.sum() / T.sum():.1f} ms a frame), cache file "
          f"{1000 * c.mean():.1f} ms ({f.mean() / c.mean():.0f}x faster); {nb.sum() / T.sum() / 1024:.1f} kB a frame binary, "
          f"JSON {nj.sum() / nb.sum():.1f}x larger")


if __name__ == "__main__":
    main()
