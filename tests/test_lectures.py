"""The lecture notebooks: they run, they are clean, they are what ``lectures/_build.py`` makes.

- every notebook executes top to bottom with nbclient (kernel ``python3``, ``BUTTERFLY_EDU_FAST=1``)
  in under 30 s, with no error and no traceback or warning on stderr, and every interactive
  figure produces a widget;
- the committed notebooks have no outputs and equal what ``_build.py`` generates (no drift);
- each converts with ``jupyter nbconvert --to slides`` and every cell carries slide metadata;
- markdown writes its equations in LaTeX (``$...$``), not in plain-text notation.
"""
from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

pytestmark = pytest.mark.notebook

ROOT = Path(__file__).resolve().parent.parent
LECTURES = ROOT / "lectures"
EXPECTED = [
    "01_overview.ipynb",
    "02_kinematics.ipynb",
    "03_energy_and_lagrange.ipynb",
    "04_constraints_and_forces.ipynb",
    "05_motion_planning.ipynb",
    "06_orbital_stabilization.ipynb",
]
#: Interactive figures (ipywidgets) per notebook, and the sliders in them.
WIDGETS = {"02_kinematics.ipynb": 3, "05_motion_planning.ipynb": 2}
TIME_LIMIT = 30.0  # s, per notebook, in fast mode
SLIDE_TYPES = {"slide", "subslide", "fragment", "skip", "notes", "-"}


def _build_module():
    spec = importlib.util.spec_from_file_location("lectures_build", LECTURES / "_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _read(name):
    return nbformat.read(LECTURES / name, as_version=4)


def test_the_lecture_notebooks_are_there():
    assert sorted(p.name for p in LECTURES.glob("*.ipynb")) == EXPECTED
    assert sorted(_build_module().NOTEBOOKS) == EXPECTED


def test_build_script_reproduces_the_committed_notebooks():
    build = _build_module()
    stale = [name for name in EXPECTED if (LECTURES / name).read_text(encoding="utf-8") != build.text(name)]
    assert not stale, f"out of date, run `python lectures/_build.py`: {stale}"
    result = subprocess.run([sys.executable, str(LECTURES / "_build.py"), "--check"], capture_output=True, text=True,
                            cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("name", EXPECTED)
def test_committed_notebook_is_clean(name):
    notebook = _read(name)
    nbformat.validate(notebook)
    assert notebook.metadata.kernelspec.name == "python3"
    assert "widgets" not in notebook.metadata, "saved widget state: clear it"
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{name}, cell {index} has outputs"
            assert cell.execution_count is None, f"{name}, cell {index} has an execution count"


@pytest.mark.parametrize("name", EXPECTED)
def test_every_cell_has_slide_metadata(name):
    notebook = _read(name)
    for index, cell in enumerate(notebook.cells):
        slide_type = cell.metadata.get("slideshow", {}).get("slide_type")
        assert slide_type in SLIDE_TYPES, f"{name}, cell {index}: slide_type {slide_type!r}"
    assert notebook.cells[0].metadata.slideshow.slide_type == "slide"
    assert sum(c.metadata.slideshow.slide_type == "slide" for c in notebook.cells) >= 3


_MATH = re.compile(r"\$\$.*?\$\$|\$[^$]+?\$", re.DOTALL)
_CODE = re.compile(r"```.*?```|`[^`\n]*`", re.DOTALL)
#: Plain-text notation that belongs in LaTeX: x_d, q^T, theta_dd, sqrt(...), greek names, ...
_PLAIN_MATH = re.compile(
    r"[A-Za-z0-9)\]]_[A-Za-z0-9{]|\^|\\[A-Za-z]+|\b(?:theta|phi|psi|kappa|alpha|beta|gamma|rho|tau|zeta|mu)\b"
    r"|\bsqrt\(|[=<>]="
)


@pytest.mark.parametrize("name", EXPECTED)
def test_markdown_equations_use_latex(name):
    notebook = _read(name)
    with_math = 0
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type != "markdown":
            continue
        source = _CODE.sub("", cell.source)
        dollars = source.replace("$$", "").count("$")
        assert dollars % 2 == 0, f"{name}, cell {index}: unbalanced $"
        with_math += bool(_MATH.search(source))
        prose = _MATH.sub("", source)
        found = _PLAIN_MATH.findall(prose)
        assert not found, f"{name}, cell {index}: math outside $...$: {found[:5]}"
    assert with_math >= 3, f"{name}: only {with_math} markdown cells with LaTeX"


def _execute(name, tmp_path):
    from nbclient import NotebookClient

    notebook = _read(name)
    client = NotebookClient(notebook, timeout=300, kernel_name="python3", allow_errors=False,
                            resources={"metadata": {"path": str(LECTURES)}})
    start = time.perf_counter()
    client.execute(cwd=str(LECTURES))
    return notebook, time.perf_counter() - start


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_executes_quickly_without_errors(name, tmp_path, monkeypatch):
    monkeypatch.setenv("BUTTERFLY_EDU_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    notebook, elapsed = _execute(name, tmp_path)
    problems, images, widgets = [], 0, 0
    for index, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []):
            if output.output_type == "error":
                problems.append(f"cell {index}: {output.ename}: {output.evalue}")
            elif output.output_type == "stream" and output.name == "stderr":
                problems.append(f"cell {index} wrote to stderr: {output.text[:300]}")
            data = output.get("data", {})
            images += "image/png" in data
            widgets += "application/vnd.jupyter.widget-view+json" in data
            html = data.get("text/html", "")
            if "Traceback" in html:
                problems.append(f"cell {index}: traceback in HTML output")
    assert not problems, "\n".join(problems)
    assert images >= 1, f"{name} shows no figure"
    assert widgets == (1 if name in WIDGETS else 0), f"{name}: {widgets} widget outputs"
    # Beside the other workers the wall time says little: the 30 s limit is checked alone below.


@pytest.mark.realtime
@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_runs_within_the_time_limit_alone(name, tmp_path, monkeypatch):
    """Each lecture runs top to bottom in under 30 s in fast mode (run alone, after the parallel part)."""
    monkeypatch.setenv("BUTTERFLY_EDU_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    _, elapsed = _execute(name, tmp_path)
    assert elapsed < TIME_LIMIT, f"{name} took {elapsed:.1f} s in fast mode (limit {TIME_LIMIT:g} s)"


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_converts_to_slides(name, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "nbconvert", "--to", "slides", "--output-dir", str(tmp_path), str(LECTURES / name)],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
        env={**os.environ, "JUPYTER_PLATFORM_DIRS": "1"},
    )
    assert result.returncode == 0, result.stderr[-2000:]
    html = (tmp_path / name.replace(".ipynb", ".slides.html")).read_text(encoding="utf-8")
    assert "reveal" in html.lower()
    assert html.count('<section') >= 3, "no slides in the output"


# -- the interactive figures' helpers (no kernel needed) ------------------------------------------
@pytest.fixture(scope="module")
def lecture_tools():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    sys.path.insert(0, str(LECTURES))
    try:
        import lecture_tools

        yield lecture_tools
    finally:
        sys.path.remove(str(LECTURES))


def test_curve_explorer_shows_geometry_errors(lecture_tools):
    explorer = lecture_tools.CurveExplorer()
    good = explorer.update(109.5, 40.5, 10.85)
    assert good.startswith(b"\x89PNG") and explorer.last_error is None
    assert explorer.update(110.0, 40.5, 10.85) != good, "a new shape must change the picture"
    bad = explorer.update(109.5, 50.0, 30.0)              # R above the waist's radius of curvature
    assert isinstance(explorer.last_error, lecture_tools.GeometryError)
    assert explorer.warning.get_visible() and "GeometryError" in explorer.warning.get_text()
    assert "cusp" in explorer.warning.get_text() and bad != good
    explorer.update(109.5, 40.5, 10.85)
    assert not explorer.warning.get_visible()


def test_servo_explorer_draws_orbit_and_margins(lecture_tools):
    explorer = lecture_tools.ServoExplorer()
    png = explorer.update("nearly level", 0.03, 2.0)
    assert png.startswith(b"\x89PNG") and explorer.last_error is None
    margins = explorer.last_orbit.margins
    assert margins["min_normal_force_ratio"] > 0 and margins["max_friction_usage"] < 1
    assert "feasible" in explorer.status and explorer.orbit_line.get_visible()
    assert explorer.update("nearly level", -0.03, 2.0) != png
    assert "not feasible" in explorer.status                 # this sign of c loses the contact
    explorer.update("sinusoidal", -0.2, 2.0)
    assert explorer.last_orbit is not None
