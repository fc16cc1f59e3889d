"""The lectures: jupytext MyST sources that are consistent, clean, linted, and that run.

The sources are ``lectures/NN_name.md`` (jupytext MyST Markdown); no ``.ipynb`` is committed.

- each source is in jupytext's canonical form: reading it as a notebook and writing it back gives
  the same bytes (so a save in JupyterLab changes only what the user changed), and the notebook
  survives the trip through ``.ipynb`` cell by cell, metadata included (``jupytext --test-strict``);
- every cell carries slide metadata, the kernel is the course's ``butterfly-edu``;
- the code passes ruff with ``lectures/ruff.toml`` (checked on the notebooks, as ruff reads them);
- every notebook executes top to bottom with nbclient (``BUTTERFLY_EDU_FAST=1``) with no error and
  no traceback or warning on stderr, every interactive figure produces a widget, and alone each
  runs in under 30 s;
- each converts with ``jupyter nbconvert --to slides``;
- markdown writes its equations in LaTeX (``$...$``), not in plain-text notation.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
jupytext = pytest.importorskip("jupytext")

pytestmark = pytest.mark.notebook

ROOT = Path(__file__).resolve().parent.parent
LECTURES = ROOT / "lectures"
BIN = Path(sys.executable).parent
EXPECTED = [
    "01_overview.md",
    "02_kinematics.md",
    "03_energy_and_lagrange.md",
    "04_constraints_and_forces.md",
    "05_motion_planning.md",
    "06_orbital_stabilization.md",
]
#: Interactive figures (ipywidgets) per notebook.
WIDGETS = {"02_kinematics.md": 1, "05_motion_planning.md": 1}
TIME_LIMIT = 30.0  # s, per notebook, in fast mode
SLIDE_TYPES = {"slide", "subslide", "fragment", "skip", "notes", "-"}
KERNEL = "butterfly-edu"


def _read(name):
    return jupytext.read(LECTURES / name, fmt="md:myst")


def test_the_lecture_sources_are_there():
    assert sorted(p.name for p in LECTURES.glob("[0-9][0-9]_*.md")) == EXPECTED
    tracked = subprocess.run(["git", "ls-files", "lectures"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if tracked:  # a source checkout: nothing generated is committed
        assert not [t for t in tracked if t.endswith(".ipynb")], "notebooks are generated from the .md sources"


@pytest.mark.parametrize("name", EXPECTED)
def test_source_is_in_jupytext_canonical_form(name):
    """A JupyterLab save of an unchanged notebook writes back the same bytes."""
    text = (LECTURES / name).read_text(encoding="utf-8")
    notebook = jupytext.reads(text, fmt="md:myst")
    assert jupytext.writes(notebook, fmt="md:myst") == text, f"{name}: run `jupytext --to myst {name}`"
    again = jupytext.reads(jupytext.writes(notebook, fmt="ipynb"), fmt="ipynb")
    assert [(c.cell_type, c.source, dict(c.metadata)) for c in again.cells] == \
           [(c.cell_type, c.source, dict(c.metadata)) for c in notebook.cells]


def test_jupytext_round_trip_command():
    """The command an instructor runs: ``jupytext --test-strict`` on every source."""
    result = subprocess.run([str(BIN / "jupytext"), "--to", "ipynb", "--test-strict", *EXPECTED],
                            cwd=LECTURES, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_metadata_and_slides(name):
    notebook = _read(name)
    nbformat.validate(notebook)
    assert notebook.metadata.kernelspec.name == KERNEL
    for index, cell in enumerate(notebook.cells):
        slide_type = cell.metadata.get("slideshow", {}).get("slide_type")
        assert slide_type in SLIDE_TYPES, f"{name}, cell {index}: slide_type {slide_type!r}"
    assert notebook.cells[0].metadata.slideshow.slide_type == "slide"
    assert sum(c.metadata.slideshow.slide_type == "slide" for c in notebook.cells) >= 3


def test_lecture_code_passes_ruff(tmp_path):
    for name in EXPECTED:
        jupytext.write(_read(name), tmp_path / name.replace(".md", ".ipynb"), fmt="ipynb")
    result = subprocess.run([str(BIN / "ruff"), "check", "--no-cache", "--config", str(LECTURES / "ruff.toml"),
                             str(tmp_path), str(LECTURES / "lecture_tools.py")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout[-4000:]


_MATH = re.compile(r"\$\$.*?\$\$|\$[^$]+?\$", re.DOTALL)
_CODE = re.compile(r"```.*?```|`[^`\n]*`", re.DOTALL)
_ROLE = re.compile(r"\{[a-z-]+\}`[^`]*`|^:[a-z-]+:.*$|^```\{[^}]+\}.*$|^:::.*$", re.MULTILINE)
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
        source = _CODE.sub("", _ROLE.sub("", cell.source))
        dollars = source.replace("$$", "").count("$")
        assert dollars % 2 == 0, f"{name}, cell {index}: unbalanced $"
        with_math += bool(_MATH.search(source))
        prose = re.sub(r"<[^>]+>", "", _MATH.sub("", source))   # HTML tags (<details>) are not math
        found = _PLAIN_MATH.findall(prose)
        assert not found, f"{name}, cell {index}: math outside $...$: {found[:5]}"
    assert with_math >= 3, f"{name}: only {with_math} markdown cells with LaTeX"


def _execute(name):
    from nbclient import NotebookClient

    notebook = _read(name)
    client = NotebookClient(notebook, timeout=300, kernel_name=KERNEL, allow_errors=False,
                            resources={"metadata": {"path": str(LECTURES)}})
    start = time.perf_counter()
    client.execute(cwd=str(LECTURES))
    return notebook, time.perf_counter() - start


def _untracked_changes():
    """Untracked files in lectures/ that a run could leave (data, figures, notebooks; not sources being written)."""
    result = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all", "--", "lectures"], cwd=ROOT,
                            capture_output=True, text=True)
    if result.returncode != 0:
        return set()
    return {line for line in result.stdout.splitlines()
            if line.startswith("??") and not line.endswith((".py", ".md")) and "/.ruff_cache/" not in line}


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_executes_without_errors(name, monkeypatch):
    monkeypatch.setenv("BUTTERFLY_EDU_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    before = _untracked_changes()
    notebook, _ = _execute(name)
    problems, images, widgets = [], 0, 0
    for index, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []):
            if output.output_type == "error":
                problems.append(f"cell {index}: {output.ename}: {output.evalue}")
            elif output.output_type == "stream" and output.name == "stderr":
                problems.append(f"cell {index} wrote to stderr: {output.text[:300]}")
            data = output.get("data", {})
            images += "image/png" in data
            if "image/png" in data and "alt=" not in data.get("text/html", ""):
                problems.append(f"cell {index}: a figure without alt text (use lecture_tools.show_figure)")
            widgets += "application/vnd.jupyter.widget-view+json" in data
            html = data.get("text/html", "")
            if "Traceback" in html:
                problems.append(f"cell {index}: traceback in HTML output")
    assert not problems, "\n".join(problems)
    assert images >= 1, f"{name} shows no figure"
    assert widgets == WIDGETS.get(name, 0), f"{name}: {widgets} widget outputs"
    assert _untracked_changes() <= before, f"{name} left files in lectures/"
    # Beside the other workers the wall time says little: the 30 s limit is checked alone below.


@pytest.mark.realtime
@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_runs_within_the_time_limit_alone(name, monkeypatch):
    """Each lecture runs top to bottom in under 30 s in fast mode (run alone, after the parallel part)."""
    monkeypatch.setenv("BUTTERFLY_EDU_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    notebook, elapsed = _execute(name)
    # The kernel's own time stamps (input received to reply sent): on these VMs a reply now and then
    # reaches the client minutes late with both sides idle (seen: 312 s for a 15 s run), which is the
    # transport's stall, not the lecture's time (lectures/export_slides.py retries for the same reason).
    working = _kernel_seconds(notebook)
    assert working > 0, f"{name}: nbclient recorded no cell timing"
    assert working < TIME_LIMIT, (f"{name} took {working:.1f} s of kernel time in fast mode (limit {TIME_LIMIT:g} s; "
                                  f"{elapsed:.1f} s wall)")


def _kernel_seconds(notebook):
    """Seconds between each code cell's input and its reply, by the kernel's clock (nbclient records them)."""
    from datetime import datetime

    total = 0.0
    for cell in notebook.cells:
        timing = cell.get("metadata", {}).get("execution", {})
        if cell.cell_type == "code" and "iopub.execute_input" in timing and "shell.execute_reply" in timing:
            start, end = (datetime.fromisoformat(timing[key].replace("Z", "+00:00"))
                          for key in ("iopub.execute_input", "shell.execute_reply"))
            total += (end - start).total_seconds()
    return total


def test_kernel_seconds_add_each_cells_input_to_reply():
    import nbformat

    cell = nbformat.v4.new_code_cell("1")
    cell.metadata["execution"] = {"iopub.execute_input": "2026-12-25T10:00:00.000000Z",
                                  "shell.execute_reply": "2026-12-25T10:00:02.500000Z"}
    untimed = nbformat.v4.new_code_cell("2")
    notebook = nbformat.v4.new_notebook(cells=[cell, cell, untimed, nbformat.v4.new_markdown_cell("x")])
    assert _kernel_seconds(notebook) == pytest.approx(5.0)


def test_notebooks_convert_to_slides(tmp_path):
    for name in EXPECTED:
        jupytext.write(_read(name), tmp_path / name.replace(".md", ".ipynb"), fmt="ipynb")
    result = subprocess.run(
        [sys.executable, "-m", "nbconvert", "--to", "slides", "--output-dir", str(tmp_path / "out"),
         *sorted(str(p) for p in tmp_path.glob("*.ipynb"))],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
        env={**os.environ, "JUPYTER_PLATFORM_DIRS": "1"},
    )
    assert result.returncode == 0, result.stderr[-2000:]
    for name in EXPECTED:
        html = (tmp_path / "out" / name.replace(".md", ".slides.html")).read_text(encoding="utf-8")
        assert "reveal" in html.lower()
        assert html.count("<section") >= 3, f"{name}: no slides in the output"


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


def test_servo_explorer_judges_by_the_graded_requirements(lecture_tools):
    from butterfly_edu.planning import PlanRequirements

    required = PlanRequirements()            # what assignment a5 grades against
    explorer = lecture_tools.ServoExplorer()
    png = explorer.update("nearly_level", 0.05, 2.0)     # the lecture's showcase orbit meets them
    assert png.startswith(b"\x89PNG") and explorer.last_error is None
    margins = explorer.last_orbit.margins
    assert margins["min_normal_force_ratio"] >= required.min_normal_force_ratio
    assert margins["max_friction_usage"] <= required.max_friction_usage
    assert margins["min_abs_alpha_ratio"] >= required.min_alpha_ratio
    assert "not feasible" not in explorer.status and "feasible" in explorer.status
    # c = 0.03 keeps the contact (F_n > 0, friction use < 1) but uses more friction than a5 allows
    explorer.update("nearly level", 0.03, 2.0)            # a display name works as well as the key
    margins = explorer.last_orbit.margins
    assert margins["min_normal_force_ratio"] > 0 and required.max_friction_usage < margins["max_friction_usage"] < 1
    assert "not feasible" in explorer.status
    assert explorer.update("nearly_level", -0.03, 2.0) != png
    assert "not feasible" in explorer.status                 # this sign of c loses the contact
    explorer.update("sinusoidal", -0.2, 2.0)
    assert explorer.last_orbit is not None


def test_servo_explorer_families_come_from_the_registry(lecture_tools):
    """The dropdown lists planning.FAMILIES by display name; each family opens on its own slider."""
    from butterfly_edu.planning import FAMILIES

    assert not hasattr(lecture_tools.ServoExplorer, "FAMILIES"), "one registry: butterfly_edu.planning.FAMILIES"
    explorer = lecture_tools.ServoExplorer()
    box = explorer.interactive()
    dropdown, c_slider = explorer.controls["family"], explorer.controls["c"]
    assert dropdown in box.children
    assert [label for label, _ in dropdown.options] == [f.display_name for f in FAMILIES.values()]
    assert [key for _, key in dropdown.options] == list(FAMILIES)
    for key, family in FAMILIES.items():
        dropdown.value = key
        assert (c_slider.min, c_slider.max, c_slider.step, c_slider.value) == pytest.approx(family.slider), key
        explorer.update(key, c_slider.value, 2.0)
        # the constraint drawn is the registry's, evaluated independently here
        expected = family(explorer.robot, (c_slider.value,))(explorer.phi_fine)
        assert np.allclose(explorer.theta_line.get_ydata(), expected), key


def _kappa_criterion_zeros(robot, phi_max=np.pi):
    """Zeros of alpha for the gamma = 0 design, from the curve alone: kappa = (m + J_b/R^2)/(m rho.n + J_b/R)."""
    from scipy.optimize import brentq

    p = robot.params
    m, J_b, R = p.mass, p.ball_inertia, p.rolling_radius

    def excess(phi):
        point = robot.curve.at_phi(np.asarray(phi, dtype=float))
        return point.curvature - (m + J_b / R**2) / (m * point.rho_dot_normal + J_b / R)

    grid = np.linspace(0.0, phi_max, 2001)
    values = excess(grid)
    brackets = np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]
    return np.array([brentq(lambda x: float(excess(x)), grid[i], grid[i + 1], xtol=1e-12) for i in brackets])


def test_single_edge_toggle_shows_alpha_vanishing_for_gamma_zero(lecture_tools):
    """Single edge (R = R_b, the hollow ball's J_b): alpha has zeros; on the rig's two plates none."""
    import butterfly_edu as be

    explorer = lecture_tools.ServoExplorer()
    rig = explorer.robot
    single = explorer.robot_for(single_edge=True)
    assert single.params.rolling_radius == pytest.approx(rig.params.ball_radius)
    assert single.params.ball_inertia == rig.params.ball_inertia
    expected = _kappa_criterion_zeros(single)
    assert expected.size >= 2, "the kappa criterion finds zeros on a single edge"
    assert _kappa_criterion_zeros(rig).size == 0

    explorer.update("nearly_level", 0.0, 2.0, single_edge=True)   # c = 0: the gamma = 0 design
    assert np.allclose(explorer.last_alpha_zeros, expected, atol=1e-6)
    assert np.allclose(explorer.alpha_zero_marks.get_xdata(), expected, atol=1e-6)
    assert explorer.last_orbit is None and "single edge" in explorer.status
    assert explorer.coef_info.get_visible()
    # the gamma = 0 design really is gamma = 0 on that robot (so the zeros belong to it)
    gamma = single.reduced_dynamics(be.planning.nearly_level_constraint(single, 0.0)).coefficients(explorer.phi_fine)[2]
    assert np.abs(gamma).max() < 1e-12

    explorer.update("nearly_level", 0.0, 2.0, single_edge=False)
    assert explorer.last_alpha_zeros.size == 0 and explorer.last_orbit is not None
    assert not explorer.coef_info.get_visible() and "two plates" in explorer.status


def test_servo_explorer_draws_the_frame_along_the_orbit(lecture_tools):
    explorer = lecture_tools.ServoExplorer()
    explorer.update("sinusoidal", -0.2, 2.0)
    orbit = explorer.last_orbit
    for fraction, ball, mark in zip(explorer.INSTANTS, explorer.ball_patches, explorer.theta_marks):
        t = fraction * orbit.period
        phi = float(np.interp(t, orbit.t, orbit.phi_t))
        theta = -0.2 * np.sin(2 * phi) + phi          # the sinusoidal constraint, written out
        assert mark.get_ydata()[0] == pytest.approx(theta, abs=1e-6)
        assert np.allclose(ball.center, explorer.robot.ball_position((theta, phi)) * 1e3, atol=1e-3)
    explorer.update("nearly_level", 0.0, 2.0, single_edge=True)     # no orbit: nothing drawn, a note
    assert not any(ball.get_visible() for ball in explorer.ball_patches) and explorer.frame_info.get_visible()


def test_curve_explorer_reaches_the_cusp_with_the_default_shape(lecture_tools):
    explorer = lecture_tools.CurveExplorer()
    waist = explorer.robot.curve.waist_radius_of_curvature() if hasattr(explorer, "robot") else None
    import butterfly_edu as be

    waist = waist or be.ButterflyRobot().curve.waist_radius_of_curvature()
    assert lecture_tools.CurveExplorer.R_RANGE[1] > waist * 1e3, "the R slider must pass the waist's radius"
    explorer.update(109.5, 40.5, lecture_tools.CurveExplorer.R_RANGE[1])    # default a and b
    assert isinstance(explorer.last_error, lecture_tools.GeometryError) and "cusp" in explorer.warning.get_text()


# -- what each notebook gives a student working alone --------------------------------------------
#: Every notebook cites these where it uses them, and lists them under "References".
REQUIRED_REFERENCES = {
    "01_overview.md": ["Lynch", "Surov", "Ruggiero", "Tedrake"],
    "02_kinematics.md": ["Lynch", "Surov", "Tedrake"],
    "03_energy_and_lagrange.md": ["Tedrake"],
    "04_constraints_and_forces.md": ["Lynch", "Surov", "Ruggiero", "Tedrake"],
    "05_motion_planning.md": ["Shiriaev, J. W. Perram and C. Canudas-de-Wit", "Maggiore and L. Consolini", "Surov",
                              "Tedrake"],
    "06_orbital_stabilization.md": ["Shiriaev, L. B. Freidovich and S. V. Gusev", "Surov", "Tedrake"],
}
#: The graded assignment each notebook prepares for.
PREPARES = {"02_kinematics.md": ["a1"], "03_energy_and_lagrange.md": ["a2"], "04_constraints_and_forces.md": ["a3"],
            "05_motion_planning.md": ["a4", "a5"], "06_orbital_stabilization.md": ["a6"]}


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_teaches(name):
    notebook = _read(name)
    markdown = [c.source for c in notebook.cells if c.cell_type == "markdown"]
    text = "\n".join(markdown)
    assert "**Learning objectives.**" in markdown[1] or "**Learning objectives.**" in markdown[0], \
        f"{name}: learning objectives at the top"
    assert "### Key ideas" in text, f"{name}: a key-ideas summary"
    questions = [m for m in markdown if m.startswith("**Predict, then check.**")]
    assert len(questions) >= 3, f"{name}: {len(questions)} predict-then-check questions"
    for question in questions:
        assert "<details>" in question and "</details>" in question and "<summary>" in question, \
            f"{name}: the answer is hidden in a collapsible block: {question[:80]}"
        hidden = question.split("<details>", 1)[1]
        assert len(hidden.split("</summary>", 1)[1].strip()) > 40, f"{name}: an empty answer"
    references = [m for m in markdown if m.startswith("### References")]
    assert references, f"{name}: a references section"
    for author in REQUIRED_REFERENCES[name]:
        assert author in references[0], f"{name}: cites {author}"
    for assignment in PREPARES.get(name, []):
        assert f"**{assignment}**" in text and f"exercises/{assignment}_" in text, f"{name}: points to {assignment}"
        assert any(p.name.startswith(assignment + "_") for p in (ROOT / "exercises").iterdir()), assignment
    checks = [c for c in notebook.cells if c.cell_type == "code" and "verification" in c.metadata.get("tags", [])]
    for cell in checks:
        assert cell.metadata.get("jupyter", {}).get("source_hidden") is True, f"{name}: verification cell not collapsed"
    if name != "01_overview.md":
        assert checks, f"{name}: verification cells are tagged"


def test_navigation_names_every_lecture():
    overview = (LECTURES / "01_overview.md").read_text(encoding="utf-8")
    for name in EXPECTED:
        assert f"`{name[:-3]}`" in overview, f"01_overview does not list {name}"
    for name in EXPECTED:
        text = (LECTURES / name).read_text(encoding="utf-8")
        assert ".ipynb`" not in text, f"{name} points to a notebook file that does not exist"


def test_lecture_legends_are_readable():
    """No legend set in x-small or smaller (issue 12: lecture 01's legends were tiny)."""
    tiny = re.compile(r"legend\([^)]*fontsize=[\"'](?:xx?-small)[\"']")
    for path in [*(LECTURES / name for name in EXPECTED), LECTURES / "lecture_tools.py"]:
        found = tiny.findall(path.read_text(encoding="utf-8"))
        assert not found, f"{path.name}: tiny legend {found[:2]}"


def test_units_are_written_in_brackets_in_every_figure():
    """Axis labels write units as ``[rad]``, never ``(rad)``: the lectures, the library's and the CLI's plots."""
    unit = r"\((?:rad|rad/s|rad/s\^?2|s|ms|us|m|mm|mrad|N|N m|mN m|Hz|deg|kg m\^?2|-)\)"
    in_label = re.compile(r"(?:label|title)\s*(?:=|\()\s*r?f?[\"'][^\"'\n]*" + unit)
    sources = [*(LECTURES / name for name in EXPECTED), LECTURES / "lecture_tools.py",
               *sorted((ROOT / "butterfly_edu").rglob("*.py"))]
    found = [f"{path.relative_to(ROOT)}:{number}" for path in sources
             for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
             if in_label.search(re.sub(r"\$[^$]*\$", "", line))]      # rho(s) inside math is not a unit
    assert not found, f"units in parentheses: {found[:5]}"
