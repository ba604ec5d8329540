"""The page at ``/`` in headless Chromium (Playwright), against the live server.

Needs Playwright for Python (``pip install playwright``; its own browser download is
not used) and Debian's ``chromium`` package, which ``make browser`` installs (a test does
not change the machine): without it the tests are skipped, saying so.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from retarget.imageio import encode_image
from retarget.lines import DEFAULT_MIN_LENGTH, DEFAULT_WEIGHT
from retarget.pipeline import DEFAULT_UPRIGHT

if TYPE_CHECKING:
    from conftest import LiveServer

pytestmark = pytest.mark.slow

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def _find_chromium() -> str | None:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


@pytest.fixture(scope="session")
def chromium_path() -> str:
    """Debian's Chromium, or a skip saying how to install it."""
    found = _find_chromium()
    if found is None:
        pytest.skip("chromium is not installed: run `make browser` (apt-get install "
                    "chromium) to run the page tests")
    return found


@pytest.fixture(scope="module")
def browser(chromium_path: str) -> Iterator[Any]:
    """Chromium through Playwright's sync API, for this module only: that API keeps an
    event loop running in the main thread, which would make later tests' asyncio.run fail.
    """
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is not installed (pip install playwright)")
    with sync_api.sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=chromium_path,
                                              args=CHROMIUM_ARGS)
        yield launched
        launched.close()


def test_page_uploads_and_shows_the_result(browser: Any, live_server: LiveServer,
                                           astronaut: np.ndarray, tmp_path: Path) -> None:
    upload = tmp_path / "astronaut.png"
    upload.write_bytes(encode_image(astronaut, "png"))
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    try:
        page.goto(live_server.url + "/", wait_until="load")
        assert page.title() == "retarget"
        page.set_input_files("#file", str(upload))
        page.wait_for_function("document.getElementById('input').naturalWidth === 512")
        page.select_option("#aspect", "16:9")
        page.click("#go")
        page.wait_for_function(
            "() => { const img = document.getElementById('output');"
            " return img.src.startsWith('blob:') && img.complete && img.naturalWidth > 0; }",
            timeout=60_000)
        sizes = page.evaluate(
            "() => ['output', 'importance-map'].map(id => {"
            " const img = document.getElementById(id);"
            " return [img.naturalWidth, img.naturalHeight]; })")
        assert sizes == [[512, 288], [512, 512]]
        assert page.text_content("#output-size") == "512 \u00d7 288"  # the page shows W × H
        assert page.text_content("#status") == "done"
        link = page.locator("#download")
        assert link.is_visible()
        assert link.get_attribute("href").startswith("blob:")
        assert link.get_attribute("download") == "retargeted-512x288.png"
        assert "render=" in (page.text_content("#timings") or "")

        # an error is shown, not swallowed: a text file is not an image
        text_file = tmp_path / "notes.txt"
        text_file.write_text("not an image\n")
        page.set_input_files("#file", str(text_file))
        page.click("#go")
        page.wait_for_function(
            "document.getElementById('status').classList.contains('error')", timeout=30_000)
        assert "415" in (page.text_content("#status") or "")
    finally:
        page.close()
    assert not errors, errors


def test_custom_aspect_field_shows_only_for_custom(browser: Any, live_server: LiveServer
                                                  ) -> None:
    page = browser.new_page()
    try:
        page.goto(live_server.url + "/", wait_until="load")
        assert page.get_attribute("#custom-label", "hidden") is not None
        assert not page.is_visible("#custom-label")  # a preset is chosen: no W:H field
        page.select_option("#aspect", "custom")
        assert page.is_visible("#custom-label") and page.is_visible("#custom")
        page.select_option("#aspect", "4:3")
        assert not page.is_visible("#custom-label")
        assert not page.is_visible("#download")  # nothing to download yet
    finally:
        page.close()


def test_favicon_is_served(browser: Any, live_server: LiveServer) -> None:
    page = browser.new_page()
    try:
        page.goto(live_server.url + "/", wait_until="load")
        href = page.evaluate("document.querySelector('link[rel=icon]').href")
        assert href == live_server.url + "/favicon.ico"
        # the browser renders the icon: an <img> of it gets a size
        page.set_content(f'<img id="icon" src="{href}" width="32">')
        page.wait_for_function("document.getElementById('icon').complete")
        assert page.evaluate("document.getElementById('icon').naturalWidth") > 0
    finally:
        page.close()


#: Records the text fields of every form the page sends (the upload itself is a Blob).
RECORD_FORMS = (
    "window.__sent = []; const original = window.fetch;"
    " window.fetch = (url, options) => {"
    "   if (options && options.body instanceof FormData) window.__sent.push([url,"
    "     Object.fromEntries([...options.body.entries()].filter("
    "       ([, value]) => typeof value === 'string'))]);"
    "   return original(url, options); };")


def _retarget_with(browser: Any, live_server: LiveServer, upload: Path,
                   choices: dict[str, str]) -> tuple[str, dict[str, str]]:
    """Retarget ``upload`` on the page with the given selects (or inputs, filled); the
    output size shown and the text fields the page sent to ``/retarget``."""
    page = browser.new_page()
    page.add_init_script(RECORD_FORMS)
    try:
        page.goto(live_server.url + "/", wait_until="load")
        page.set_input_files("#file", str(upload))
        page.wait_for_function("document.getElementById('input').naturalWidth === 512")
        for select, value in choices.items():
            assert page.get_attribute(f"label:has({select})", "hidden") is None
            if page.eval_on_selector(select, "element => element.tagName") == "SELECT":
                page.select_option(select, value)
            else:
                page.fill(select, value)
        page.click("#go")
        page.wait_for_function(
            "() => { const img = document.getElementById('output');"
            " return img.src.startsWith('blob:') && img.complete && img.naturalWidth > 0; }",
            timeout=60_000)
        return page.text_content("#output-size") or "", dict(page.evaluate("window.__sent"))[
            "/retarget"]
    finally:
        page.close()


def test_page_sends_the_crop_choice(browser: Any, live_server: LiveServer,
                                    astronaut: np.ndarray, tmp_path: Path) -> None:
    """The crop select reaches the service: a form that cuts nothing gets the warp alone,
    and the request carries the field (read back from the request the page sent)."""
    upload = tmp_path / "astronaut.png"
    upload.write_bytes(encode_image(astronaut, "png"))
    shown, sent = _retarget_with(browser, live_server, upload,
                                 {"#aspect": "9:16", "#crop": "none"})
    assert shown == "288 \u00d7 512"
    assert sent["crop"] == "none" and sent["aspect"] == "9:16"


def test_page_sends_the_lines_choice(browser: Any, live_server: LiveServer,
                                     astronaut: np.ndarray, tmp_path: Path) -> None:
    """The lines and upright selects reach the service (read back from the request the
    page sent)."""
    upload = tmp_path / "astronaut.png"
    upload.write_bytes(encode_image(astronaut, "png"))
    shown, sent = _retarget_with(browser, live_server, upload,
                                 {"#aspect": "9:16", "#lines": "auto", "#upright": "0"})
    assert shown == "288 \u00d7 512"
    assert sent["lines"] == "auto" and sent["upright"] == "0"


def test_page_sends_the_line_parameters(browser: Any, live_server: LiveServer,
                                        astronaut: np.ndarray, tmp_path: Path) -> None:
    """The line cue's inputs reach the service, and left alone they send the library's
    defaults (and the upright select its default), so the page answers as a call that
    names none."""
    upload = tmp_path / "astronaut.png"
    upload.write_bytes(encode_image(astronaut, "png"))
    _, untouched = _retarget_with(browser, live_server, upload, {"#aspect": "1:1"})
    assert float(untouched["line_min_length"]) == DEFAULT_MIN_LENGTH
    assert float(untouched["line_weight"]) == DEFAULT_WEIGHT
    assert float(untouched["upright"]) == DEFAULT_UPRIGHT
    shown, sent = _retarget_with(browser, live_server, upload, {
        "#aspect": "1:1", "#lines": "auto", "#line-min-length": "0.3",
        "#line-weight": "1024"})
    assert shown == "512 \u00d7 512"
    assert (sent["line_min_length"], sent["line_weight"]) == ("0.3", "1024")
