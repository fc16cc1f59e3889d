"""The offline decks and the course website render in Chromium with the network blocked.

``lectures/build_site.py`` executes lecture 05 once (fast mode) and writes its reveal.js deck, its
site page and the site's index into a temporary folder, with reveal.js, MathJax, require.js and
jQuery in ``_static/``. Chromium opens them from ``file://`` with every other request aborted and
recorded, and the tests check:

- nothing was requested from the network (deck and site);
- MathJax typeset the formulas (output elements, no MathJax error, no raw ``$...$``);
- every figure loaded and has a non-zero size on screen, with alt text;
- the deck's layout: walking every subslide, none is taller than the 960x700 frame (tall ones
  scroll inside it); the same walk without the build's fitting stylesheet finds clipped ones, so
  the check can fail;
- speaker notes (the answers of the predict-then-check questions) are in the deck, not on the slides;
- code inputs of verification cells are hidden, widgets say they need JupyterLab;
- the site's pages link to each other and to the decks.

Also: RISE (``jupyterlab-rise``) is installed and enabled in this venv's JupyterLab.

Needs Debian's ``/usr/bin/chromium`` and npm (once, to fetch the pinned web packages).
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = ROOT / "test-output" / "browser"
LECTURE = "05_motion_planning"
FRAME = {"width": 960, "height": 700}
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]

# Walks every leaf section of the deck; for each: its height in slide pixels, whether it scrolls,
# and the on-screen size of its figures (measured while it is the present slide).
WALK = """async () => {
  // reveal.js is loaded by require.js (no global): take it from require.js's module registry
  const Reveal = window.Reveal || Object.values(require.s.contexts._.defined).find(m => m && m.getSlides);
  const frame = Reveal.getConfig().height, result = [];
  for (const slide of Reveal.getSlides()) {
    const at = Reveal.getIndices(slide);
    Reveal.slide(at.h, at.v);
    // the deck re-typesets the new slide's math on each change: let that finish, as a reader would
    // (back-to-back changes within a millisecond make MathJax 2 trip over its own re-render)
    await new Promise(done => setTimeout(done, 150));
    await new Promise(done => MathJax.Hub.Queue(done));
    const style = getComputedStyle(slide);
    const title = (slide.querySelector('h1, h2, h3, p') || slide).innerText.slice(0, 60);
    result.push({at: [at.h, at.v || 0], title, frame,
                 height: slide.offsetHeight, content: slide.scrollHeight,
                 scrolls: ['auto', 'scroll'].includes(style.overflowY),
                 images: [...slide.querySelectorAll('img')].map(i => {
                   const r = i.getBoundingClientRect();
                   return {w: r.width, h: r.height, loaded: i.complete && i.naturalWidth > 0,
                           alt: i.getAttribute('alt') || ''};
                 })});
  }
  Reveal.slide(0, 0);
  await new Promise(done => MathJax.Hub.Queue(done));
  return result;
}"""
MATH_DONE = """() => window.MathJax !== undefined && MathJax.Hub !== undefined
                 && MathJax.Hub.queue.pending === 0 && MathJax.Hub.queue.running === 0
                 && document.querySelectorAll('.MathJax_CHTML').length > 0"""
RAW_MATH = re.compile(r"\$[^$\n]{1,80}\\[a-zA-Z]+[^$\n]{0,80}\$")


def skip_without_tools():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium); CI does")
    if shutil.which("npm") is None and not (ROOT / ".course-work" / "web" / "node_modules").is_dir():
        pytest.skip("npm is missing (apt-get install npm); CI installs it")
    pytest.importorskip("playwright.sync_api", reason="the pip package playwright is not installed")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    skip_without_tools()
    out = tmp_path_factory.mktemp("site")
    result = subprocess.run([sys.executable, str(ROOT / "lectures" / "build_site.py"), str(out), "--fast", LECTURE],
                            capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def browser():
    skip_without_tools()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


def offline_page(browser):
    """A page whose every non-local request is aborted; returns (page, blocked urls, page errors)."""
    page = browser.new_page(viewport=FRAME)
    blocked, errors = [], []

    def route(request_route):
        url = request_route.request.url
        if url.startswith(("file://", "data:", "blob:")):
            request_route.continue_()
        else:
            blocked.append(url)
            request_route.abort()

    page.route("**/*", route)
    page.on("pageerror", lambda error: errors.append(f"{error}: {(error.stack or '')[:400]}"))
    return page, blocked, errors


def test_deck_renders_offline_and_fits_the_frame(built, browser):
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page, blocked, errors = offline_page(browser)
    page.goto((built / f"{LECTURE}.slides.html").as_uri(), timeout=60_000)
    page.wait_for_function("() => document.querySelector('.reveal.ready') !== null", timeout=60_000)
    page.wait_for_function(MATH_DONE, timeout=120_000)
    math = page.evaluate("() => document.querySelectorAll('.MathJax_CHTML').length")
    math_errors = page.evaluate("() => document.querySelectorAll('.MathJax_Error, merror').length")
    # every slide's text (textContent: innerText skips the slides reveal.js keeps hidden), without
    # the notes and without MathJax's source scripts; prose: markdown cells only (the checks' HTML
    # tables are outputs)
    text, prose = page.evaluate("""() => {
        const copy = document.querySelector('.reveal .slides').cloneNode(true);
        copy.querySelectorAll('aside.notes, script').forEach(n => n.remove());
        return [copy.textContent, [...copy.querySelectorAll('.jp-MarkdownCell')].map(c => c.textContent).join('\\n')];
    }""")
    notes = page.evaluate("""() => [...document.querySelectorAll('.reveal aside.notes')].map(n =>
                               ({text: n.textContent.trim(), shown: n.offsetHeight > 0}))""")
    slides = page.evaluate(WALK)
    page.screenshot(path=str(SCREENSHOTS / f"{LECTURE}-deck-offline.png"))
    # The same walk without the build's fitting stylesheet: the lecture's tall subslides are clipped.
    page.evaluate("() => document.getElementById('butterfly-edu-fit').remove()")
    unfitted = page.evaluate(WALK)
    page.close()

    assert not blocked, f"the deck asked the network for {blocked[:5]}"
    assert not errors, errors
    assert len(slides) >= 10, f"only {len(slides)} subslides"
    assert math >= 20 and not math_errors, f"{math} typeset formulas, {math_errors} MathJax errors"
    assert not RAW_MATH.search(prose), f"raw LaTeX on a slide: {RAW_MATH.search(prose).group(0)!r}"
    assert "checks(" not in text, "the code of a verification cell is shown"
    assert "Interactive widget" in text, "the widgets' outputs do not say they need JupyterLab"

    too_tall = [(s["at"], s["title"], s["height"]) for s in slides if s["height"] > s["frame"] + 1]
    assert not too_tall, f"subslides taller than the {FRAME['height']} px frame: {too_tall}"
    hidden = [(s["at"], s["title"]) for s in slides if s["content"] > s["height"] + 1 and not s["scrolls"]]
    assert not hidden, f"subslides whose overflow can be neither seen nor scrolled to: {hidden}"
    clipped_before = [s for s in unfitted if s["height"] > s["frame"] + 1]
    assert clipped_before, "without the fitting stylesheet no subslide is too tall: the layout check proves nothing"
    print(f"\n{len(slides)} subslides; {len(clipped_before)} taller than the frame without fitting, "
          f"{sum(s['content'] > s['height'] + 1 for s in slides)} scroll inside it with fitting")

    images = [image for s in slides for image in s["images"]]
    assert images, "no figures in the deck"
    assert all(i["loaded"] and i["w"] > 0 and i["h"] > 0 for i in images), f"figures not shown: {images}"
    assert all(i["alt"] for i in images), "a figure without alt text"

    assert len(notes) >= 3, f"{len(notes)} speaker notes (the predict-then-check answers)"
    assert not any(n["shown"] for n in notes), "a speaker note is shown on a slide"
    assert not any(n["text"][:40] in text for n in notes), "an answer is on the slides as well as in the notes"


def test_site_renders_offline_with_navigation(built, browser):
    page, blocked, errors = offline_page(browser)
    page.goto((built / "index.html").as_uri(), timeout=60_000)
    links = page.evaluate("() => [...document.querySelectorAll('ol.lectures a')].map(a => a.getAttribute('href'))")
    assert links == [f"{LECTURE}.html", f"{LECTURE}.slides.html"], links
    page.click(f"a[href='{LECTURE}.html']")
    page.wait_for_function(MATH_DONE, timeout=120_000)
    state = page.evaluate("""() => ({
        math: document.querySelectorAll('.MathJax_CHTML').length,
        mathErrors: document.querySelectorAll('.MathJax_Error, merror').length,
        text: document.body.innerText,
        prose: [...document.querySelectorAll('.jp-MarkdownCell')].map(c => c.innerText).join('\\n'),
        nav: [...document.querySelectorAll('nav.course-nav a')].map(a => a.getAttribute('href')),
        details: [...document.querySelectorAll('details')].map(d => d.open),
        images: [...document.querySelectorAll('.jp-Notebook img')].map(i => {
            const r = i.getBoundingClientRect();
            return {w: r.width, h: r.height, loaded: i.complete && i.naturalWidth > 0, alt: i.getAttribute('alt') || ''};
        })})""")
    page.screenshot(path=str(SCREENSHOTS / f"{LECTURE}-site-offline.png"), full_page=False)
    page.close()

    assert not blocked, f"the site asked the network for {blocked[:5]}"
    assert not errors, errors
    assert state["math"] >= 20 and not state["mathErrors"], state["math"]
    assert not RAW_MATH.search(state["prose"]), f"raw LaTeX on the page: {RAW_MATH.search(state['prose']).group(0)!r}"
    assert state["nav"] == ["index.html", f"{LECTURE}.slides.html"], state["nav"]
    assert len(state["details"]) >= 3 and not any(state["details"]), "the answers are not collapsed on the site"
    assert state["images"] and all(i["loaded"] and i["w"] > 0 and i["h"] > 0 for i in state["images"]), state["images"]
    assert all(i["alt"] for i in state["images"]), "a figure without alt text"
    assert "checks(" not in state["text"], "the code of a verification cell is shown"


def test_unknown_lecture_is_one_line():
    result = subprocess.run([sys.executable, str(ROOT / "lectures" / "build_site.py"), "/tmp/unused-site", "99_nope"],
                            capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 1
    assert result.stderr.startswith("build_site: error: no lecture 99_nope.md"), result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


def test_rise_is_enabled_in_jupyterlab():
    jupyter = Path(sys.executable).parent / "jupyter"
    result = subprocess.run([str(jupyter), "labextension", "list"], capture_output=True, text=True, timeout=120)
    listing = re.sub(r"\x1b\[[0-9;]*m", "", result.stdout + result.stderr)
    line = next((ln for ln in listing.splitlines() if "jupyterlab-rise" in ln), "")
    assert "enabled" in line and "OK" in line, f"jupyterlab-rise is not enabled: {listing[-1500:]}"
    widgets = next((ln for ln in listing.splitlines() if "@jupyter-widgets/jupyterlab-manager" in ln), "")
    assert "enabled" in widgets and "OK" in widgets, "the widget manager (widgets alive in RISE) is not enabled"
