"""The graded assignments through the real nbgrader commands, in a temporary course copy.

One autograde call per assignment grades, together: the master (must earn 100 %),
the released student version (runs top to bottom, earns 0), a submission with
alternative correct forms (must earn 100 %), and mutation submissions built from
the mistake catalogue. Mistakes of different items are batched into one
submission (every item's answer is self-contained, so they cannot interact);
each item must lose exactly its own points and show its mistake's message.
The three assignments are graded in parallel, each in its own course copy.
"""
from __future__ import annotations

import concurrent.futures
import copy
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
GRADER = ROOT / "grader"
sys.path.insert(0, str(GRADER))

import build_sources  # noqa: E402
from checks import items, mistakes, reference  # noqa: E402
from checks.core import sample_points  # noqa: E402

pytestmark = [pytest.mark.nbgrader, pytest.mark.notebook]

#: Replacement code with a different but correct form, appended to the cell that defines the item.
ALTERNATIVES = {
    "a1_curve_geometry": {
        "unit_tangent": "def unit_tangent(delta, p):\n    return delta.diff(p) / delta.diff(p).norm()",
        "centre_speed": ("def centre_speed(delta, p, R):\n    velocity = delta.diff(p)\n"
                         "    return (1 + R * signed_curvature(delta, p)) * sp.sqrt(velocity.dot(velocity))"),
    },
    "a2_energies": {
        "K": "K = sp.factor(K) * (sp.sin(zeta) ** 2 + sp.cos(zeta) ** 2)",
        "M": "M = M.T.applyfunc(sp.factor)",
    },
    "a3_lagrange_constraints": {
        "F_n": "F_n = sp.expand(sp.expand_trig(F_n))",
        "G_rolling": "G_rolling = G_rolling.applyfunc(sp.expand_trig)",
        "mu_eff": "mu_eff = mu / sp.sqrt(1 - (r_f / R_b) ** 2)",
    },
    "a4_reduced_dynamics": {
        "M_phi": "M_phi = sp.Matrix([[e.factor() for e in row] for row in M_phi.tolist()])",
        "G_phi": "G_phi = G_phi.applyfunc(sp.expand_trig)",
        "gamma": "gamma = sp.expand(sp.expand_trig(gamma))",
        "alpha": "alpha = sp.factor(alpha)",
        "integral_of_motion": (
            "from scipy.integrate import cumulative_trapezoid\n\n\n"
            "def integral_of_motion(alpha, beta, gamma, phi0, phi, phi_d):\n"
            "    x = np.linspace(phi0, phi, 8001)\n"
            "    exponent = cumulative_trapezoid(2 * beta(x) / alpha(x), x, initial=0)\n"
            "    return phi_d**2 * np.exp(exponent[-1]) + np.trapezoid(2 * gamma(x) / alpha(x) * np.exp(exponent), x)"),
    },
    "a5_motion_planning": {  # other feasible choices, in other spellings; the last one counts
        "servo_choice": ("servo_choice = dict(family=\"nearly_level\", parameters=[0.05], mean_speed=np.float64(1.5))\n"
                         "servo_choice = {\"family\": \"nearly_level\", \"parameters\": np.array([0.04]), \"mean_speed\": 1.2}"),
    },
    "a6_lab_preparation": {
        "transverse_coordinates": (
            "def transverse_coordinates(theta, phi, theta_d, phi_d):\n"
            "    Theta, Theta_1, _ = orbit.vhc.derivatives(phi)\n"
            "    Y = np.interp(phi, orbit.phi, orbit.Y, period=orbit.phi_period)\n"
            "    return np.array([phi_d * phi_d - Y, theta - Theta, theta_d - Theta_1 * phi_d])"),
        "gains": "gains = periodic_gains(lin, Q=np.diag([1.0, 10.0, 1.0, 1e4]), R=10.0)",
    },
}
SHORT = {assignment: assignment[:2] for assignment in build_sources.ASSIGNMENTS}


def nbgrader(course, *args):
    result = subprocess.run([sys.executable, "-m", "nbgrader", *args], cwd=course, capture_output=True, text=True,
                            env=build_sources.nbgrader_env(), timeout=900)
    assert result.returncode == 0, f"nbgrader {' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    return result


def defining_cell(notebook, item):
    """Index of the solution cell that defines ``item``."""
    for index, cell in enumerate(notebook.cells):
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("solution") and (f"def {item}(" in cell.source or f"\n{item} =" in "\n" + cell.source):
            return index
    raise LookupError(item)


def with_appended(notebook, item, code):
    changed = copy.deepcopy(notebook)
    changed.cells[defining_cell(changed, item)].source += "\n" + code
    return changed


def answer_of(item):
    """The notebook variable an item grades (several items of assignment 5 grade one choice)."""
    return items.ANSWER_OF.get(item, item)


def mutation_batches(assignment):
    """Mistakes of one assignment in batches holding at most one mistake per answer variable."""
    batches = []
    for mistake in (m for m in mistakes.CATALOGUE if m.assignment == SHORT[assignment]):
        for batch in batches:
            if all(answer_of(other.item) != answer_of(mistake.item) for other in batch):
                batch.append(mistake)
                break
        else:
            batches.append([mistake])
    return batches


MUTATE = ("from butterfly_grading.protocol import hidden_checks as _hidden_checks\n_hidden_checks()\n"
          "from checks.mistakes import mutate as _mutate\n{item} = _mutate({id!r}, {item})")


def grade_assignment(workdir, assignment):
    """Submit, autograde and generate feedback for one assignment; return the course path."""
    course = workdir / assignment / "grader"
    shutil.copytree(GRADER, course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db"))
    name = build_sources.ASSIGNMENTS[assignment][0]
    master = nbformat.read(course / "source" / assignment / f"{name}.ipynb", as_version=4)
    nbgrader(course, "generate_assignment", assignment, "--force")
    released = nbformat.read(workdir / assignment / "exercises" / assignment / f"{name}.ipynb", as_version=4)
    submissions = {"master": master, "released": released}
    alternative = master
    for item, code in ALTERNATIVES[assignment].items():
        alternative = with_appended(alternative, item, code)
    submissions["alternatives"] = alternative
    for k, batch in enumerate(mutation_batches(assignment)):
        mutated = master
        for mistake in batch:
            answer = answer_of(mistake.item)
            mutated = with_appended(mutated, answer, MUTATE.format(item=answer, id=mistake.id))
        submissions[f"mutation{k}"] = mutated
    for student, notebook in submissions.items():
        folder = course / "submitted" / student / assignment
        folder.mkdir(parents=True)
        nbformat.write(notebook, folder / f"{name}.ipynb")
        shutil.copyfile(course / "source" / assignment / "course_checks.py", folder / "course_checks.py")
    # the scores come from the trusted re-check of the answer records (nbgrader's in-kernel result is a
    # preview); unsandboxed: the mutations call the course's mistake catalogue from their own cells
    done = subprocess.run([str(Path(sys.executable).parent / "butterfly-edu"), "grade", "--course", str(course),
                           "autograde", assignment, "--jobs", "1", "--no-progress", "--unsandboxed"],
                          capture_output=True, text=True, env=build_sources.nbgrader_env())
    assert done.returncode in (0, 3), done.stderr[-3000:]
    nbgrader(course, "generate_feedback", assignment, "--force")
    return course


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("course")
    with concurrent.futures.ThreadPoolExecutor(max_workers=len(build_sources.ASSIGNMENTS)) as pool:
        futures = {a: pool.submit(grade_assignment, workdir, a) for a in build_sources.ASSIGNMENTS}
        return {a: f.result() for a, f in futures.items()}


def cell_results(course, assignment, student):
    """``{grade_id: (score in the gradebook, max, text output)}`` of the autograded test cells."""
    from nbgrader.api import Gradebook

    name = build_sources.ASSIGNMENTS[assignment][0]
    notebook = nbformat.read(course / "autograded" / student / assignment / f"{name}.ipynb", as_version=4)
    with Gradebook(f"sqlite:///{course / 'gradebook.db'}", course_id="butterfly-edu") as gb:
        grades = {g.name: (g.auto_score, g.max_score) for g in gb.find_submission_notebook(name, assignment,
                                                                                             student).grades}
    results = {}
    for cell in notebook.cells:
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("grade") and not meta.get("solution") and cell.cell_type == "code":
            text = "".join(o.get("text", "") + o.get("data", {}).get("text/plain", "") + "".join(o.get("traceback", []))
                           for o in cell.outputs)
            results[meta["grade_id"]] = (*grades[meta["grade_id"]], text)
    return results


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_master_earns_full_marks(graded, assignment):
    results = cell_results(graded[assignment], assignment, "master")
    assert results and all(score == maximum for score, maximum, _ in results.values()), results


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_alternative_forms_earn_full_marks(graded, assignment):
    results = cell_results(graded[assignment], assignment, "alternatives")
    assert all(score == maximum for score, maximum, _ in results.values()), results


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_released_version_runs_and_says_not_implemented(graded, assignment):
    results = cell_results(graded[assignment], assignment, "released")
    assert all(score == 0 for score, _, _ in results.values()), results
    assert all("not implemented yet" in text for _, _, text in results.values()), results


def expected_fraction_lost(mistake, assignment):
    """Share of an item's points the mistake costs: 1 for scalars, wrong distinct entries for matrices."""
    matrices = {
        ("a2", "M"): (lambda: reference.lecture_terms().M, True), ("a2", "G"): (lambda: reference.lecture_terms().G, False),
        ("a3", "C"): (lambda: reference.lecture_terms().C, False),
        ("a3", "M_rolling"): (lambda: reference.rolling_terms_s().M, True),
        ("a3", "G_rolling"): (lambda: reference.rolling_terms_s().G, False),
        ("a4", "M_phi"): (lambda: reference.rolling_terms_phi().M, True),
        ("a4", "C_phi"): (lambda: reference.rolling_terms_phi().C, False),
        ("a4", "G_phi"): (lambda: reference.rolling_terms_phi().G, False),
    }
    if (SHORT[assignment], mistake.item) == ("a2", "K"):  # judged per body: translation 5, spin 1, frame 1 of 7
        return {"a2.missing_half": 1.0, "a2.missing_frame_inertia": 1 / 7, "a2.spin_relative_to_frame": 1 / 7}[mistake.id]
    if mistake.id == "a5.mu_not_effective":  # mu enters the friction use only, not F_n/(m g): 3 of the 6 points
        return 0.5
    if (SHORT[assignment], mistake.item) not in matrices:
        # one pair member of the degrees of freedom, one of the three transverse coordinates
        return {"degrees_of_freedom": 0.5, "transverse_coordinates": 1 / 3, "solution_file": 1 / 3}.get(mistake.item, 1.0)
    terms, symmetric = matrices[(SHORT[assignment], mistake.item)]
    right = terms()
    wrong = mistake.produce(right, reference.symbols())
    symbols = sorted(set().union(*(e.free_symbols for e in right)) | set().union(*(sp_free(e) for e in wrong)), key=str)
    points = sample_points(symbols)
    from checks.core import equivalent

    rows, cols = right.shape
    pairs = [(i, j) for i in range(rows) for j in range(i if symmetric else 0, cols)]
    bad = [pair for pair in pairs if not equivalent(wrong[pair], right[pair], symbols, points)
           or (symmetric and not equivalent(wrong[pair[::-1]], right[pair[::-1]], symbols, points))]
    return len(bad) / len(pairs)


def sp_free(expression):
    import sympy as sp

    return sp.sympify(expression).free_symbols


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_each_mistake_loses_its_item_points_and_names_itself(graded, assignment):
    for k, batch in enumerate(mutation_batches(assignment)):
        results = cell_results(graded[assignment], assignment, f"mutation{k}")
        mutated_items = {m.item: m for m in batch}
        for grade_id, (score, maximum, text) in results.items():
            item = grade_id.removeprefix("test_")
            if item not in mutated_items:
                assert score == maximum, f"{grade_id} lost points in mutation{k} ({[m.id for m in batch]}): {text}"
                continue
            mistake = mutated_items[item]
            lost = maximum * expected_fraction_lost(mistake, assignment)
            assert score == pytest.approx(maximum - lost), f"{mistake.id}: score {score} of {maximum}: {text}"
            assert mistake.message in text, f"{mistake.id}: message missing in {text}"
            assert "Traceback" not in text


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_released_notebooks_have_no_solution_or_hidden_test_and_validate(graded, assignment):
    name = build_sources.ASSIGNMENTS[assignment][0]
    course = graded[assignment]
    path = course.parent / "exercises" / assignment / f"{name}.ipynb"
    text = path.read_text()
    for secret in ("BEGIN SOLUTION", "HIDDEN TESTS", "hidden_checks", "checks.items"):
        assert secret not in text
    # the masters' private helpers, as names of their own (the rule block lists e.g. identify_ball_inertia)
    for helper in ("_offset", "_kinetic", "_inertia", "_christoffel"):
        assert not re.search(rf"(?<![\w.]){helper}\b", text), helper
    nbgrader(course, "validate", str(path))


@pytest.mark.parametrize("assignment", list(build_sources.ASSIGNMENTS))
def test_feedback_shows_neither_hidden_tests_nor_reference(graded, assignment):
    name = build_sources.ASSIGNMENTS[assignment][0]
    course = graded[assignment]
    for student in ("master", "mutation0"):
        html = (course / "feedback" / student / assignment / f"{name}.html").read_text()
        assert "HIDDEN" not in html
        if student == "master":  # the mutation submissions call hidden_checks in their own solution cells
            assert "hidden_checks" not in html
        assert "most recent call last" not in html
        for secret in ("lecture_terms", "rolling_terms_s", "rolling_terms_phi", "reduced_terms", "hidden_robots",
                       "reference.py", "checks/items"):
            assert secret not in html


def test_master_notebooks_validate(graded):
    for assignment, (name, _) in build_sources.ASSIGNMENTS.items():
        nbgrader(graded[assignment], "validate", str(graded[assignment] / "source" / assignment / f"{name}.ipynb"))


def test_committed_sources_and_exercises_match_the_build(tmp_path):
    build_sources.write_sources(tmp_path / "source", tmp_path / "precomputed_references.json", specs=tmp_path)
    committed = GRADER / "checks" / "precomputed_references.json"
    assert committed.read_text() == (tmp_path / "precomputed_references.json").read_text(), (
        f"{committed} is out of date: run python grader/build_sources.py")
    for path in (tmp_path / "source").rglob("*.*"):
        committed = GRADER / "source" / path.relative_to(tmp_path / "source")
        assert committed.exists() and committed.read_text() == path.read_text(), (
            f"{committed} is out of date: run python grader/build_sources.py --release")
        if path.name == "course_checks.py":  # a generated copy of the one source, which its first line names
            header, _, body = path.read_text().partition("\n")
            assert header == build_sources.GENERATED_HEADER.strip() and "edit that file, not this copy" in header
            assert body == (GRADER / "checks" / "visible.py").read_text()


def test_committed_exercises_match_generate_assignment(graded):
    for assignment in build_sources.ASSIGNMENTS:
        fresh = graded[assignment].parent / "exercises" / assignment
        for path in fresh.iterdir():
            committed = ROOT / "exercises" / assignment / path.name
            assert committed.exists(), f"{committed} is missing: run python grader/build_sources.py --release"
            if path.suffix == ".ipynb":
                a, b = (nbformat.read(p, as_version=4) for p in (path, committed))
                assert [(c.source, c.metadata) for c in a.cells] == [(c.source, c.metadata) for c in b.cells], (
                    f"{committed} drifted from its master: run python grader/build_sources.py --release")
            else:
                assert path.read_text() == committed.read_text()


def test_lab_solution_of_the_master_passes_the_rig_preflight(graded):
    """The file assignment 6 writes is what the lab deploys: ``butterfly-edu rig check`` must accept it."""
    course = graded["a6_lab_preparation"]
    path = course / "autograded" / "master" / "a6_lab_preparation" / "lab_solution.json"
    result = subprocess.run([sys.executable, "-m", "butterfly_edu.cli", "rig", "check", str(path), "--duration", "10",
                             "--rig-preset", reference.lab_preset()],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "ready for the rig" in result.stdout, result.stdout + result.stderr
