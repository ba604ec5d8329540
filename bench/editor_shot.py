"""A picture of the page's editor for the README: two handles dragged on a photo.

    python bench/editor_shot.py [--out docs/gallery/editor.jpg]

Starts ``retarget serve`` on a free port of 127.0.0.1, opens the page in headless
Chromium (Playwright, Debian's ``chromium``: ``make browser``), uploads
``skimage.data.coffee``, starts the editor, turns the mesh overlay on, adds a handle on
the cup's rim and one on the saucer, drags them on the preview, and saves the editor's
section as a JPEG. Prints the updates the page showed during the drags.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import cv2
import numpy as np
from skimage import data

ROOT = pathlib.Path(__file__).resolve().parent.parent
SETTLED = ("() => { const s = window.__editor; return s.inFlight === 0 && !s.pending"
           " && s.shownSeq === s.seq && s.last !== null; }")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_ready(url: str, process: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"the server exited with {process.returncode}")
        with contextlib.suppress(OSError):
            with urllib.request.urlopen(url + "/readyz", timeout=2) as answer:
                if answer.status == 200:
                    return
        time.sleep(0.2)
    raise SystemExit("the server did not get ready")


def canvas_point(page, selector: str, x: float, y: float) -> tuple[float, float]:
    """Viewport position of pixel (x, y) of a canvas (in its own pixels)."""
    page.locator(selector).scroll_into_view_if_needed()
    box = page.locator(selector).bounding_box()
    width = page.evaluate(f"document.querySelector('{selector}').width")
    scale = box["width"] / width
    return box["x"] + x * scale, box["y"] + y * scale


def drag(page, start: tuple[float, float], end: tuple[float, float]) -> None:
    page.mouse.move(*canvas_point(page, "#edit-output", *start))
    page.mouse.down()
    page.mouse.move(*canvas_point(page, "#edit-output", *end), steps=20)
    page.mouse.up()
    page.wait_for_function(SETTLED, timeout=60_000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "gallery" / "editor.jpg"))
    args = parser.parse_args()
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    if not os.access(chromium, os.X_OK):
        raise SystemExit("chromium is not installed: make browser")
    from playwright.sync_api import sync_playwright

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    server = subprocess.Popen(
        [sys.executable, "-m", "retarget.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    try:
        wait_ready(url, server)
        with tempfile.TemporaryDirectory() as folder, sync_playwright() as playwright:
            photo = pathlib.Path(folder) / "coffee.png"
            cv2.imwrite(str(photo), cv2.cvtColor(data.coffee(), cv2.COLOR_RGB2BGR))
            browser = playwright.chromium.launch(executable_path=chromium, headless=True)
            page = browser.new_page(viewport={"width": 1200, "height": 1600})
            page.goto(url + "/", wait_until="load")
            page.set_input_files("#file", str(photo))
            page.evaluate("() => { const s = document.getElementById('edit-aspect');"
                          " s.value = '1'; s.dispatchEvent(new Event('input')); }")
            page.click("#edit-start")
            page.wait_for_function(SETTLED, timeout=120_000)
            with contextlib.suppress(Exception):
                page.check("#mesh-toggle")
            # Handles on the cup's rim (right) and the saucer (left): source pixels of the
            # 600 x 400 photo, shown at the input canvas's own scale.
            scale = page.evaluate("document.getElementById('edit-input').width") / 600
            for x, y in ((420, 120), (150, 300)):
                page.mouse.click(*canvas_point(page, "#edit-input", x * scale, y * scale))
                page.wait_for_function(SETTLED, timeout=60_000)
            state = page.evaluate("() => window.__editor.handles")
            out_scale = page.evaluate("document.getElementById('edit-output').width") / (
                page.evaluate("window.__editor.last.width"))
            before = page.evaluate("window.__editor.stats.shown")
            tic = time.perf_counter()
            for handle, (dx, dy) in zip(state, ((-14, 6), (18, -8)), strict=True):
                x, y = handle["dst"]
                drag(page, ((x + 0.5) * out_scale, (y + 0.5) * out_scale),
                     ((x + dx + 0.5) * out_scale, (y + dy + 0.5) * out_scale))
            seconds = time.perf_counter() - tic
            shown = page.evaluate("window.__editor.stats.shown") - before
            section = page.locator("#editor")
            section.scroll_into_view_if_needed()
            png = section.screenshot()
            browser.close()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if image.shape[1] > 1000:
        image = cv2.resize(image, (1000, round(image.shape[0] * 1000 / image.shape[1])),
                           interpolation=cv2.INTER_AREA)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), image, [cv2.IMWRITE_JPEG_QUALITY, 82])
    print(f"{out}: {image.shape[1]} x {image.shape[0]}, {out.stat().st_size // 1024} KB; "
          f"{shown} previews shown in {seconds:.2f} s of two drags")


if __name__ == "__main__":
    main()
