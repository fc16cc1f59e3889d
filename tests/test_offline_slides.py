"""An exported lecture deck works offline: headless Chromium with every network request blocked.

``lectures/export_slides.py`` executes a lecture (fast mode) and writes a reveal.js deck whose
reveal.js, MathJax, require.js and jQuery come from ``_static/`` next to it. Chromium opens it from
``file://`` with all other requests aborted (and recorded), and the test checks that:

- nothing was requested from the network;
- reveal.js started and made the slides;
- MathJax typeset the formulas (no raw ``$...$`` left, no MathJax error);
- every figure loaded (``naturalWidth > 0``) and has alt text;
- code inputs of verification cells are hidden.

Needs Debian's ``/usr/bin/chromium`` and npm (once, to fetch the pinned web packages).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = ROOT / "test-output" / "browser"
LECTURE = "01_overview"


@pytest.fixture(scope="module")
def deck(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium); CI does")
    if shutil.which("npm") is None and not (ROOT / ".course-work" / "web" / "node_modules").is_dir():
        pytest.skip("npm is missing (apt-get install npm); CI installs it")
    pytest.importorskip("playwright.sync_api", reason="the pip package playwright is not installed")
    out = tmp_path_factory.mktemp("deck")
    result = subprocess.run([sys.executable, str(ROOT / "lectures" / "export_slides.py"), str(out), "--fast", LECTURE],
                            capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-3000:]
    return out / f"{LECTURE}.slides.html"


def test_exported_deck_renders_offline(deck):
    from playwright.sync_api import sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    blocked, errors = [], []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                             args=["--no-sandbox", "--disable-gpu", "--no-first-run"])
        try:
            page = browser.new_page(viewport={"width": 960, "height": 700})

            def route(request_route):
                url = request_route.request.url
                if url.startswith(("file://", "data:", "blob:")):
                    request_route.continue_()
                else:
                    blocked.append(url)
                    request_route.abort()

            page.route("**/*", route)
            page.on("pageerror", lambda error: errors.append(str(error)))
            page.goto(deck.as_uri(), timeout=60_000)
            page.wait_for_function("() => document.querySelector('.reveal.ready') !== null", timeout=60_000)
            page.wait_for_function(
                """() => window.MathJax !== undefined && MathJax.Hub !== undefined
                         && MathJax.Hub.queue.pending === 0 && MathJax.Hub.queue.running === 0
                         && document.querySelectorAll('.MathJax_CHTML').length > 0""", timeout=90_000)
            slides = page.evaluate("() => document.querySelectorAll('.reveal .slides > section').length")
            math = page.evaluate("() => document.querySelectorAll('.MathJax_CHTML').length")
            math_errors = page.evaluate("() => document.querySelectorAll('.MathJax_Error, merror').length")
            images = page.evaluate("""() => [...document.querySelectorAll('.reveal img')].map(i =>
                                         ({ok: i.complete && i.naturalWidth > 0, alt: i.getAttribute('alt') || ''}))""")
            page.screenshot(path=str(SCREENSHOTS / f"{LECTURE}-deck-offline.png"))
            text = page.evaluate("() => document.querySelector('.reveal .slides').innerText")
        finally:
            browser.close()
    assert not blocked, f"the deck asked the network for {blocked[:5]}"
    assert slides >= 5, f"only {slides} slides"
    assert math >= 10 and not math_errors, f"{math} typeset formulas, {math_errors} MathJax errors"
    assert images and all(i["ok"] for i in images), f"figures that did not load: {images}"
    assert all(i["alt"] for i in images), "a figure without alt text"
    assert "$\\theta$" not in text and "\\phi$" not in text, "raw LaTeX left on a slide"
    assert "checks([" not in text, "the code of a verification cell is shown"
    assert not errors, errors
