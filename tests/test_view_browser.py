"""The viewer page in a real browser: the system Chromium driven by Playwright.

Playwright's own browser downloads are not used (they need the network); the test drives the
Debian ``chromium`` package (``apt-get install chromium``; .ci/run installs it) through
``executable_path``. Without it the test is skipped with a reason that says so loudly.
"""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from tests.view_helpers import BENT, scene
from trunkplan.viewer.viewer import Viewer

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="REAL-BROWSER VIEWER TEST NOT RUN: no chromium on PATH (apt-get install chromium)",
)


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="REAL-BROWSER VIEWER TEST NOT RUN: playwright is not installed")
    with sync_api.sync_playwright() as pw:
        # root in a container: Chromium's sandbox needs user namespaces it may not have
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield b
        b.close()


def _wait(predicate, seconds: float = 30.0, what: str = "condition") -> None:
    end = time.monotonic() + seconds
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_viewer_page_loads_connects_and_follows_the_server(tmp_path, browser):
    with Viewer(scene(tmp_path), posture=BENT, port=0) as viewer:
        page = browser.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        try:
            page.goto(viewer.url, wait_until="load", timeout=60_000)
            # the page's client opened its websocket to this viewer
            _wait(lambda: len(viewer.server.get_clients()) == 1, what="the browser's websocket connection")
            # the GUI the server built is rendered: folders, the status of the shown posture
            for text in ("Operator mode", "Plan a query"):
                page.get_by_text(text, exact=True).first.wait_for(state="visible", timeout=30_000)
            page.get_by_text("valid", exact=True).first.wait_for(state="visible", timeout=30_000)
            assert page.locator("canvas").count() >= 1  # the 3-D scene
            # a posture shown by the server reaches the page: κ of section 1 over its limit
            out = np.array(BENT)
            out[0, 1] = 9.0
            viewer.show(out)
            page.get_by_text("outside limits", exact=False).first.wait_for(state="visible", timeout=30_000)
        finally:
            page.close()
        assert errors == []
