"""The lecture notebooks in a real JupyterLab, driven by headless Chromium (playwright).

One JupyterLab server (random port and token, ``BUTTERFLY_EDU_FAST=1`` for its kernels) serves a
temporary copy of ``lectures/``, so the committed, cleared notebooks are never touched. For each
notebook the test runs all cells from the Run menu, waits until every cell has run, and checks:

- no error output and no traceback anywhere in the page;
- every widget rendered (no "Loading widget...", no widget error), with the expected sliders;
- in each interactive figure, a key press on a slider changes the figure's image;
- a screenshot of each notebook (and of each interactive figure) goes to ``test-output/browser/``
  (ignored by git).

Needs Debian's ``/usr/bin/chromium`` (CI installs it); skipped with a message without it.
``playwright install`` is never used.
"""
from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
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
NOTEBOOKS = sorted(p.name for p in LECTURES.glob("[0-9][0-9]_*.ipynb"))
#: Sliders per notebook (ipywidgets); notebooks not listed have none.
SLIDERS = {"02_kinematics.ipynb": 3, "05_motion_planning.ipynb": 2}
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
    base = tmp_path_factory.mktemp("lab")
    served = base / "lectures"
    shutil.copytree(LECTURES, served, ignore=shutil.ignore_patterns(".ipynb_checkpoints", "__pycache__", "_build.py"))
    settings = base / "settings"
    _settings(settings)
    port, token = _free_port(), secrets.token_hex(16)
    env = {**os.environ, "BUTTERFLY_EDU_FAST": "1", "JUPYTER_CONFIG_DIR": str(base / "config"),
           "JUPYTER_RUNTIME_DIR": str(base / "runtime"), "JUPYTER_PLATFORM_DIRS": "1"}
    env.pop("MPLBACKEND", None)
    log = open(base / "jupyter.log", "w")
    server = subprocess.Popen(
        [sys.executable, "-m", "jupyter", "lab", "--no-browser", f"--ServerApp.token={token}", "--port", str(port),
         "--ServerApp.ip=127.0.0.1", "--allow-root", f"--ServerApp.root_dir={served}",
         f"--LabApp.user_settings_dir={settings}", f"--LabApp.workspaces_dir={base / 'workspaces'}",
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
        page.goto(f"{jupyter_lab['url']}/lab/workspaces/{workspace}/tree/{name}?reset&token={jupyter_lab['token']}",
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
        page.screenshot(path=str(SCREENSHOTS / name.replace(".ipynb", ".png")))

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
            figure.screenshot(path=str(SCREENSHOTS / name.replace(".ipynb", "-widget.png")))
        assert not messages, f"{name}: {messages}"
    finally:
        page.close()
