"""The lectures in a real JupyterLab, driven by headless Chromium (playwright).

One JupyterLab server (random port and token, ``BUTTERFLY_EDU_FAST=1`` for its kernels), started
the way ``butterfly-edu lab`` starts it (its command line and configuration), serves a temporary
student workspace synced from the course, so the tracked sources are never touched. Each lecture
(``lectures/NN_name.md``, jupytext MyST) opens as a notebook on a double click's default viewer.
For each notebook the test runs all cells from the Run menu, waits until every cell has run, and
checks:

- no error output and no traceback anywhere in the page;
- every widget rendered (no "Loading widget...", no widget error), with the expected sliders;
- in each interactive figure, a key press on a slider changes the figure's image;
- a screenshot of each notebook (and of each interactive figure) goes to ``test-output/browser/``
  (ignored by git).

And an edit typed into a lecture and saved with Ctrl+S lands in the ``.md`` text source.

Needs Debian's ``/usr/bin/chromium`` (CI installs it); skipped with a message without it.
``playwright install`` is never used.
"""
from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
LECTURES = ROOT / "lectures"
SCREENSHOTS = ROOT / "test-output" / "browser"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]
NOTEBOOKS = sorted(p.name for p in LECTURES.glob("[0-9][0-9]_*.md"))
#: Sliders per notebook (ipywidgets); notebooks not listed have none.
SLIDERS = {"02_kinematics.md": 3, "05_motion_planning.md": 2}
RUN_TIMEOUT = 180  # s, for "Run All Cells" on one notebook

BAD_TEXT = ("Traceback", "Loading widget...", "Error displaying widget", "Failed to load model class",
            "Error loading widget", "A Jupyter widget could not be displayed")


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _settings(directory):
    """User settings for a quiet, deterministic JupyterLab: no news, every cell rendered."""
    files = {
        "@jupyterlab/apputils-extension/notification.jupyterlab-settings":
            '{"fetchNews": "false", "checkForUpdates": false}',
        # windowing off: all cells are in the DOM, so every output can be checked
        "@jupyterlab/notebook-extension/tracker.jupyterlab-settings": '{"windowingMode": "none"}',
        "@jupyterlab/apputils-extension/themes.jupyterlab-settings": '{"theme": "JupyterLab Light"}',
    }
    for relative, text in files.items():
        path = directory / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


@pytest.fixture(scope="module")
def jupyter_lab(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium); CI does")
    pytest.importorskip("playwright.sync_api", reason="the pip package playwright is not installed")
    from butterfly_edu import cli, workspace

    base = tmp_path_factory.mktemp("lab")
    served = base / "workspace"
    workspace.sync(ROOT, served)                     # what `butterfly-edu lab` does first
    paths = workspace.lab_config(served)
    _settings(paths["settings_dir"])
    port, token = _free_port(), secrets.token_hex(16)
    argv, _, lab_env = cli.lab_command(no_browser=True, workspace=served)
    env = {**lab_env, "BUTTERFLY_EDU_FAST": "1", "JUPYTER_CONFIG_DIR": str(base / "config"),
           "JUPYTER_RUNTIME_DIR": str(base / "runtime"), "JUPYTER_PLATFORM_DIRS": "1"}
    env.pop("MPLBACKEND", None)
    log = open(base / "jupyter.log", "w")
    server = subprocess.Popen(
        [*argv, f"--ServerApp.token={token}", "--port", str(port), "--ServerApp.ip=127.0.0.1", "--allow-root",
         "--ServerApp.port_retries=0", "--LabServerApp.open_browser=False"],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=served, start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                log.flush()
                pytest.fail("JupyterLab did not start:\n" + (base / "jupyter.log").read_text()[-3000:])
            time.sleep(0.5)
        yield {"url": url, "token": token, "dir": served, "log": base / "jupyter.log"}
    finally:
        server.terminate()  # the server shuts its kernels down
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)
        try:  # anything left in the server's own session (kernels), started by this fixture
            os.killpg(server.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        log.close()


@pytest.fixture(scope="module")
def browser(jupyter_lab):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        try:
            yield chromium
        finally:
            chromium.close()


def _wait_for_kernel_idle(page, timeout):
    page.wait_for_function(
        """() => { const bar = document.querySelector('#jp-main-statusbar');
                   return bar !== null && /\\bIdle\\b/.test(bar.innerText); }""",
        timeout=timeout * 1000,
    )


def _wait_for_all_cells(page, timeout):
    """Until every code cell shows an execution count (none is queued or running)."""
    page.wait_for_function(
        """() => {
            const prompts = [...document.querySelectorAll('.jp-Notebook .jp-CodeCell .jp-InputArea-prompt')];
            return prompts.length > 0 && prompts.every(p => /^\\[\\d+\\]:$/.test(p.innerText.trim()));
        }""",
        timeout=timeout * 1000,
    )


def _output_image(page, figure):
    """The src of the first image inside an interactive figure's output widget."""
    image = figure.locator(".widget-output img, .jupyter-widgets-output-area img").first
    image.wait_for(state="attached", timeout=30_000)
    return image.get_attribute("src")


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_in_jupyterlab(name, jupyter_lab, browser):
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    messages = []
    page.on("pageerror", lambda error: messages.append(f"page error: {error}"))
    try:
        # a workspace of its own (reset), so that no notebook of an earlier test is restored next to it
        workspace = name.split(".")[0].replace("_", "-")
        page.goto(f"{jupyter_lab['url']}/lab/workspaces/{workspace}/tree/lectures/{name}?reset&token={jupyter_lab['token']}",
                  timeout=90_000)
        page.locator(".jp-Notebook .jp-Cell").first.wait_for(timeout=90_000)
        _wait_for_kernel_idle(page, 90)

        # Run > Run All Cells, as a student would
        page.locator(".lm-MenuBar-itemLabel", has_text="Run").first.click()
        page.locator(".lm-Menu-itemLabel", has_text="Run All Cells").first.click()
        _wait_for_all_cells(page, RUN_TIMEOUT)
        _wait_for_kernel_idle(page, 60)

        notebook = page.locator(".jp-Notebook").first
        expected_sliders = SLIDERS.get(name, 0)
        if expected_sliders:
            page.wait_for_function(
                f"() => document.querySelectorAll('.jp-Notebook .widget-slider').length >= {expected_sliders}",
                timeout=60_000)
        page.wait_for_timeout(1500)  # let MathJax and the last images settle
        page.screenshot(path=str(SCREENSHOTS / name.replace(".md", ".png")))

        # errors: stderr outputs with a traceback, error text anywhere in rendered outputs
        stderr = page.locator('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]')
        texts = [stderr.nth(i).inner_text() for i in range(stderr.count())]
        assert not [t for t in texts if "Traceback" in t or "Error" in t], f"{name}: error output:\n{texts}"
        rendered = page.locator(".jp-Notebook .jp-RenderedText")
        bad = [t for t in (rendered.nth(i).inner_text() for i in range(rendered.count()))
               if "Traceback" in t or "Error" in t]
        assert not bad, f"{name}: {bad[0][:2000]}"
        body = notebook.inner_text()
        assert not [word for word in BAD_TEXT if word in body], f"{name}: {[w for w in BAD_TEXT if w in body]}"

        # widgets: the expected sliders, all rendered
        sliders = notebook.locator(".widget-slider")
        assert sliders.count() == expected_sliders, f"{name}: {sliders.count()} sliders, expected {expected_sliders}"
        if expected_sliders:
            assert notebook.locator(".jupyter-widgets").count() >= expected_sliders
            figure = notebook.locator(".jp-OutputArea-output", has=page.locator(".widget-slider")).first
            before = _output_image(page, figure)
            assert before and before.startswith(("data:image/png", "blob:")), f"{name}: no image in the figure"
            figure.locator(".widget-slider .noUi-handle").first.focus()
            page.keyboard.press("ArrowRight")
            page.wait_for_function(
                """([old]) => { const img = [...document.querySelectorAll('.widget-output img, .jupyter-widgets-output-area img')]
                                .find(i => i.closest('.jp-OutputArea-output') !== null);
                                return img !== undefined && img.src !== old; }""",
                arg=[before], timeout=30_000)
            after = _output_image(page, figure)
            assert after != before, f"{name}: moving a slider did not change the figure"
            figure.scroll_into_view_if_needed()
            page.wait_for_timeout(500)
            figure.screenshot(path=str(SCREENSHOTS / name.replace(".md", "-widget.png")))
        assert not messages, f"{name}: {messages}"
    finally:
        page.close()


def test_an_edit_saved_in_jupyterlab_lands_in_the_text_source(jupyter_lab, browser):
    """Open a lecture (.md) as a notebook, type a new cell, Ctrl+S: the MyST file holds the cell."""
    import jupytext

    source = jupyter_lab["dir"] / "lectures" / "01_overview.md"
    before = source.read_text(encoding="utf-8")
    marker = "edited_in_jupyterlab = 6 * 7"
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    try:
        page.goto(f"{jupyter_lab['url']}/lab/workspaces/edit/tree/lectures/01_overview.md?reset"
                  f"&token={jupyter_lab['token']}", timeout=90_000)
        first = page.locator(".jp-Notebook .jp-Cell").first
        first.wait_for(timeout=90_000)           # a notebook view, not the Markdown editor
        first.click()
        page.keyboard.press("Escape")
        page.keyboard.press("b")                 # a new code cell below the title
        page.keyboard.press("Enter")
        page.keyboard.type(marker)
        page.keyboard.press("Escape")
        page.keyboard.press("Control+s")
        deadline = time.monotonic() + 30
        while marker not in source.read_text(encoding="utf-8") and time.monotonic() < deadline:
            time.sleep(0.5)
        after = source.read_text(encoding="utf-8")
        assert marker in after, "the save did not reach the .md source"
        notebook = jupytext.reads(after, fmt="md:myst")
        assert [c.source for c in notebook.cells if c.cell_type == "code"][0] == marker
        assert not (source.parent / "01_overview.ipynb").exists(), "no notebook copy next to the source"
        # only the new cell was added: every line of the old text is still there, in order
        old_lines, new_lines = before.splitlines(), after.splitlines()
        it = iter(new_lines)
        assert all(line in it for line in old_lines)
        assert len(new_lines) - len(old_lines) <= 6
    finally:
        page.close()
        source.write_text(before, encoding="utf-8")
