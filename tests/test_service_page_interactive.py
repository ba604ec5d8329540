"""The page's interactive editor in headless Chromium (Playwright), against the live server.

Fixtures as in tests/test_service_page.py (Debian's chromium; skipped without it). The
scripted drag prints the updates per second, the preview latencies and the cache hit
rate the page measured.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import pytest
from test_service_page import browser, chromium_path  # noqa: F401 - fixtures

from retarget.imageio import encode_image

if TYPE_CHECKING:
    from conftest import LiveServer

pytestmark = pytest.mark.slow

SETTLED = ("() => { const s = window.__editor; return s.inFlight === 0 && !s.pending"
           " && s.shownSeq === s.seq && s.last !== null; }")


#: The RGBA of the input canvas at input pixel coordinates (x, y) (area coordinates: the
#: pixel's centre is at + 0.5), as JavaScript.
JS_PIXEL = ("(() => { const c = document.getElementById('edit-input');"
            " const s = c.width / window.__editor.width;"
            " return [...c.getContext('2d').getImageData(Math.floor(%r * s),"
            " Math.floor(%r * s), 1, 1).data]; })()")


def settle(page: Any, timeout: float = 60_000) -> dict:
    page.wait_for_function(SETTLED, timeout=timeout)
    return page.evaluate("() => { const s = window.__editor; return {last: s.last,"
                         " handles: s.handles, stats: s.stats, seq: s.seq}; }")


def canvas_point(page: Any, selector: str, x: float, y: float, width: float
                 ) -> tuple[float, float]:
    """Viewport coordinates of the canvas pixel (x, y) of a canvas ``width`` pixels wide
    (scrolled into view first)."""
    page.locator(selector).scroll_into_view_if_needed()
    box = page.locator(selector).bounding_box()
    scale = box["width"] / width
    return box["x"] + x * scale, box["y"] + y * scale


def stroke(page: Any, tool: str, start: tuple[float, float], end: tuple[float, float]
           ) -> None:
    """Paint with ``tool`` from ``start`` to ``end`` (pixels of the 512 px input canvas)."""
    page.check(f"input[name=tool][value={tool}]")
    page.mouse.move(*canvas_point(page, "#edit-input", *start, 512))
    page.mouse.down()
    page.mouse.move(*canvas_point(page, "#edit-input", *end, 512), steps=8)
    page.mouse.up()


@pytest.fixture
def photo_file(tmp_path: Path) -> Path:
    """A 1 MP photo (astronaut upscaled to 1024 x 1024), the issue's size."""
    from skimage import data

    path = tmp_path / "astronaut.png"
    photo = cv2.resize(data.astronaut(), (1024, 1024), interpolation=cv2.INTER_CUBIC)
    path.write_bytes(encode_image(photo, "png"))
    return path


def test_editor_handle_drag_brush_slider(browser: Any, live_server: LiveServer,  # noqa: F811
                                         photo_file: Path) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    try:
        page.goto(live_server.url + "/", wait_until="load")
        page.set_input_files("#file", str(photo_file))
        tic = time.perf_counter()
        page.click("#edit-start")
        first = settle(page, timeout=90_000)
        prepare_seconds = time.perf_counter() - tic
        width, height = first["last"]["width"], first["last"]["height"]
        assert height == 1024 and width == round(1024 * 0.75)

        # Click on the input (shown at 512 px for 1024) adds a handle at source (600, 400).
        x, y = canvas_point(page, "#edit-input", 300.25, 200.25, 512)
        page.mouse.click(x, y)
        added = settle(page)
        assert len(added["handles"]) == 1
        source = added["handles"][0]["src"]
        assert source == [pytest.approx(600.0, abs=0.6), pytest.approx(400.0, abs=0.6)]
        before_drag = added["last"]["image_base64"]

        # Drag its target on the output by (-120, +60) output pixels, in 30 moves.
        preview_width = added["last"]["preview_width"]
        scale = preview_width / width
        start = added["handles"][0]["dst"]
        begin = canvas_point(page, "#edit-output", (start[0] + 0.5) * scale,
                             (start[1] + 0.5) * scale, preview_width)
        goal = [start[0] - 120, start[1] + 60]
        end = canvas_point(page, "#edit-output", (goal[0] + 0.5) * scale,
                           (goal[1] + 0.5) * scale, preview_width)
        shown_before = added["stats"]["shown"]
        hits_before = added["stats"].get("hit", 0)
        tic = time.perf_counter()
        page.mouse.move(*begin)
        page.mouse.down()
        page.mouse.move(*end, steps=30)
        page.mouse.up()
        dragged = settle(page)
        drag_seconds = time.perf_counter() - tic
        target = dragged["handles"][0]["dst"]
        assert target == [pytest.approx(goal[0], abs=1.5 / scale),
                          pytest.approx(goal[1], abs=1.5 / scale)]
        # The handle's pixel is where it was dropped, read back from the JSON answer.
        assert dragged["last"]["handles"][0] == [pytest.approx(target[0], abs=1e-3),
                                                 pytest.approx(target[1], abs=1e-3)]
        assert dragged["last"]["image_base64"] != before_drag
        # Frames of the drag are drafts (no fold-over rounds); the release is solved
        # exactly, and that answer is the one shown last.
        assert dragged["stats"].get("drafts", 0) >= 1
        assert not dragged["last"]["draft"]
        stats = dragged["stats"]
        updates = stats["shown"] - shown_before
        hits = stats.get("hit", 0) - hits_before
        assert updates >= 2 and stats["errors"] == 0
        latencies = stats["latencies"][-updates:]
        print("\nserver timings of the last preview (ms):", dragged["last"]["timings"])

        # Keyboard: the arrow keys move the selected handle on the output.
        page.focus("#edit-output")
        page.keyboard.press("ArrowRight")
        moved = settle(page)
        assert moved["handles"][0]["dst"][0] == pytest.approx(target[0] + 1)
        assert moved["last"]["handles"][0][0] == pytest.approx(target[0] + 1, abs=1e-3)

        # The slider changes the size; the handle's target follows the output's width.
        page.evaluate("() => { const s = document.getElementById('edit-aspect');"
                      " s.value = '0.6'; s.dispatchEvent(new Event('input')); }")
        resized = settle(page)
        assert (resized["last"]["width"], resized["last"]["height"]) == (614, 1024)

        # A protect stroke across the face changes the importance: a new preparation.
        stroke(page, "protect", (200, 100), (330, 160))
        brushed = settle(page, timeout=90_000)
        assert brushed["stats"].get("prepared", 0) > resized["stats"].get("prepared", 0)
        assert brushed["last"]["cache"] in ("prepared", "hit")
        assert brushed["last"]["image_base64"] != resized["last"]["image_base64"]

        # A remove stroke (importance to zero, replace mode) changes it again.
        stroke(page, "remove", (40, 400), (120, 480))
        removed = settle(page, timeout=90_000)
        assert removed["last"]["image_base64"] != brushed["last"]["image_base64"]

        # Download: the full-size render with the handles.
        with page.expect_download(timeout=90_000) as download:
            page.click("#edit-download")
        assert download.value.suggested_filename == "retargeted-614x1024.png"
        final_seconds = page.evaluate("window.__editor.finalSeconds")

        # Every control of the editor has a label.
        unlabelled = page.evaluate(
            "() => [...document.querySelectorAll('#editor input, #editor select,"
            " #editor button, #editor canvas')].filter(el => !(el.labels && el.labels.length)"
            " && !el.getAttribute('aria-label') && !el.textContent.trim()).map(el => el.id)")
        assert unlabelled == []
        print(f"\n1 MP drag: {updates} previews shown in {drag_seconds:.2f} s = "
              f"{updates / drag_seconds:.1f} updates/s ({stats['dropped']} stale dropped); "
              f"preview latency median {statistics.median(latencies):.0f} ms, "
              f"max {max(latencies):.0f} ms; cache hit rate in the drag "
              f"{hits / max(1, updates):.2f}; first preview (upload + prepare) "
              f"{prepare_seconds:.2f} s; final full-size render {final_seconds:.2f} s")
    finally:
        page.close()
    assert not errors, errors


#: Installed in the page: the answer to the first preview request sent after it reaches
#: the editor only once a later answer has been shown (or after 30 s): the stale one.
DELAY_FIRST_ANSWER = """() => {
  const original = window.fetch;
  let delayed = false;
  window.fetch = async (url, options) => {
    const first = String(url).includes("/retarget/preview") && !delayed;
    if (first) delayed = true;  // the first request sent, whenever its answer comes
    const answer = await original(url, options);
    if (first) {
      const shown = window.__editor.stats.shown, began = performance.now();
      await new Promise((done) => {
        const check = () => (window.__editor.stats.shown > shown
          || performance.now() - began > 30000 ? done() : setTimeout(check, 10));
        check();
      });
    }
    return answer;
  };
}"""


def test_a_late_answer_is_dropped_not_shown_after_a_newer_one(
        browser: Any, live_server: LiveServer, tmp_path: Path) -> None:  # noqa: F811
    from skimage import data

    path = tmp_path / "small.png"
    path.write_bytes(encode_image(data.astronaut()[::2, ::2], "png"))
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    try:
        page.goto(live_server.url + "/", wait_until="load")
        page.set_input_files("#file", str(path))
        page.click("#edit-start")
        settle(page, timeout=90_000)
        page.mouse.click(*canvas_point(page, "#edit-input", 256.25, 256.25, 512))
        before = settle(page)
        start = before["handles"][0]["dst"][0]
        page.evaluate(DELAY_FIRST_ANSWER)
        page.focus("#edit-output")
        page.keyboard.press("ArrowRight")  # its answer comes back last
        page.keyboard.press("ArrowRight")
        page.wait_for_function(f"() => window.__editor.seq - 2 === {before['seq']}")
        after = settle(page)
        assert after["stats"]["dropped"] == before["stats"]["dropped"] + 1
        assert after["stats"]["shown"] == before["stats"]["shown"] + 1
        assert after["seq"] == before["seq"] + 2
        # What is shown is the newer answer: the handle two steps on, not one.
        assert after["last"]["handles"][0][0] == pytest.approx(start + 2, abs=1e-3)
    finally:
        page.close()


def test_editor_sends_the_page_method_choices(browser: Any, live_server: LiveServer,  # noqa: F811
                                               tmp_path: Path) -> None:
    """The editor's previews carry the page's lines, line parameters and upright choice
    (read back from the request sent); the answer lists the segments kept, which are drawn
    on the input; changing the lines choice previews again."""
    from test_pipeline_lines import lines_scene
    from test_service_page import RECORD_FORMS

    upload = tmp_path / "scene.png"
    upload.write_bytes(encode_image(cv2.resize(lines_scene(), (640, 480)), "png"))
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.add_init_script(RECORD_FORMS)
    try:
        page.goto(live_server.url + "/", wait_until="load")
        page.set_input_files("#file", str(upload))
        page.select_option("#lines", "auto")
        page.fill("#line-weight", "1024")
        page.fill("#line-min-length", "0.3")
        page.select_option("#upright", "0.5")
        page.click("#edit-start")
        answer = settle(page, timeout=90_000)["last"]
        previews = [fields for url, fields in page.evaluate("window.__sent")
                    if str(url).endswith("/retarget/preview")]
        assert previews, "no preview was requested"
        sent = previews[-1]
        assert (sent["lines"], sent["line_weight"], sent["line_min_length"],
                sent["upright"]) == ("auto", "1024", "0.3", "0.5")
        assert len(answer["lines"]) >= 1 and all(len(row) == 5 for row in answer["lines"])
        # The kept lines are drawn on the input: the midpoint of the first is the lines'
        # colour, and is no longer once the lines are switched off.
        x0, y0, x1, y1 = answer["lines"][0][:4]
        midpoint = JS_PIXEL % ((x0 + x1) / 2 + 0.5, (y0 + y1) / 2 + 0.5)
        assert page.evaluate(midpoint)[:3] == [255, 214, 0]
        # Changing a method while editing previews again with it.
        page.select_option("#lines", "none")
        page.wait_for_function("() => window.__editor.last.lines.length === 0",
                               timeout=60_000)
        settle(page)  # the answer drawn (state.last is set before its image is decoded)
        assert page.evaluate("window.__sent")[-1][1]["lines"] == "none"
        assert page.evaluate(midpoint)[:3] != [255, 214, 0]
    finally:
        page.close()
