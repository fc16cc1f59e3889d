"""Assignment 5 (motion planning): the references proved by other means, the requirements one set, the
notebook's helpers, and a batch graded through ``butterfly-edu grade autograde``.

Independent means: the phase margins' reference (the library's forces along the constraint) against the
full model's contact forces under the servo torque (forward dynamics); the half turn that judges
closure (``Y = phi_d^2`` from the motion generator by trapezoids) against a time integration of
``phi_dd`` (``solve_ivp`` on the reduced dynamics, stopped at ``phi = pi``); a conservative half turn
against the library's periodic orbit. The expected points of the batch are written by hand from the
rubric in the notebook (5.1: 6, 1 per margin and hidden constraint; 5.2: 1 per requirement; 5.3: 2).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "grader"))

from checks import items  # noqa: E402
from checks import mistakes  # noqa: E402
from checks import reference as ref  # noqa: E402

A5, A5_NAME = "a5_motion_planning", "motion_planning"
MASTER = ROOT / "grader" / "assignments" / A5 / f"{A5_NAME}.md"
PLAN_ITEMS = ("closure", "alpha_margin", "normal_force_margin", "friction_margin", "torque_margin", "speed_margin")
CRAWLING = {"family": "nearly_level", "parameters": (0.1,), "mean_speed": 0.5}
DRIFTING = {"family": "skewed", "parameters": (-0.3, 0.005), "mean_speed": 2.0}
#: What a6's first cell prints (its lab orbit), copied as an answer.
PRINTED = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}


def _scores(choice):
    return {name: getattr(items, f"check_{name}")(choice) for name in PLAN_ITEMS}


# -- the references, by other means --------------------------------------------------------------
def test_phase_margins_reference_equals_the_full_model_under_the_servo_torque():
    robot = ref.planning_robot()
    weight = robot.params.mass * robot.params.gravity
    for choice, phi, phi_d in ref.A5_PHASE_CASES:
        vhc = ref.a5_constraint(robot, choice["family"], choice["parameters"])
        reduced = robot.reduced_dynamics(vhc)
        phi, phi_d = np.array(phi), np.array(phi_d)
        Theta, Theta_1, _ = vhc.derivatives(phi)
        u = reduced.servo_torque(phi, phi_d)
        F_n, F_t = robot.contact_forces((Theta, phi), (Theta_1 * phi_d, phi_d), u)   # forward dynamics, not the reduced
        F_n_ratio, usage = ref.a5_phase_margins(choice, phi, phi_d)
        assert np.all(F_n > 0), "the statement promises F_n > 0 at every hidden point"
        assert np.allclose(F_n_ratio, F_n / weight, rtol=1e-9)
        assert np.allclose(usage, np.abs(F_t) / (robot.params.effective_friction * F_n), rtol=1e-9)


def _time_integrated_half_turn(vhc, phi_d0):
    """``(phi_d at phi = pi, time to get there)`` by integrating phi_dd in time."""
    from scipy.integrate import solve_ivp

    reduced = ref.planning_robot().reduced_dynamics(vhc)
    at_pi = lambda t, x: x[0] - np.pi  # noqa: E731
    at_pi.terminal = True
    solution = solve_ivp(lambda t, x: [x[1], float(reduced.phi_dd(x[0], x[1]))], (0.0, 20.0), [0.0, phi_d0],
                         events=at_pi, rtol=1e-11, atol=1e-12)
    return solution.y_events[0][0][1], solution.t_events[0][0]


def test_closure_of_a_skewed_half_turn_agrees_with_a_time_integration():
    robot = ref.planning_robot()
    vhc = ref.a5_constraint(robot, "skewed", DRIFTING["parameters"])
    phi, phi_d, closure = ref.a5_half_turn(robot, vhc, DRIFTING["mean_speed"])
    end_speed, time = _time_integrated_half_turn(vhc, phi_d[0])
    assert closure == pytest.approx(abs(end_speed**2 / phi_d[0] ** 2 - 1), rel=1e-4)
    assert np.pi / time == pytest.approx(DRIFTING["mean_speed"], rel=2e-4)   # trapezoids of 1/phi_d on 4001 points
    assert closure > 10 * ref.A5_CLOSURE_TOLERANCE > 0
    motion = ref.a5_motion(DRIFTING["family"], DRIFTING["parameters"], DRIFTING["mean_speed"])
    assert not motion.closes and motion.closure == pytest.approx(closure)


def test_a_conservative_half_turn_is_the_librarys_orbit():
    from butterfly_edu.planning import orbit_margins, periodic_orbit

    robot = ref.planning_robot()
    vhc = ref.a5_constraint(robot, "nearly_level", (0.04,))
    phi, phi_d, closure = ref.a5_half_turn(robot, vhc, 1.4)
    orbit = periodic_orbit(robot, vhc, mean_speed=1.4)
    assert closure < 1e-8
    assert np.allclose(np.interp(orbit.phi, phi, phi_d), orbit.phi_d, rtol=2e-5)
    reduced = robot.reduced_dynamics(vhc)
    margins = orbit_margins(robot, phi, *reduced.contact_forces(phi, phi_d), reduced.servo_torque(phi, phi_d),
                            robot.alpha_beta_gamma(vhc, phi)[0], phi_d)
    for key in ("min_normal_force_ratio", "max_friction_usage", "max_torque", "min_abs_alpha_ratio", "min_speed_ratio"):
        assert margins[key] == pytest.approx(orbit.margins[key], rel=2e-3), key


# -- each new requirement fails alone, with its message --------------------------------------------
def test_the_crawling_orbit_fails_only_the_speed_requirement(capsys):
    assert _scores(CRAWLING) == {name: float(name != "speed_margin") for name in PLAN_ITEMS}
    out = capsys.readouterr().out
    assert "✗ the ball all but stops" in out and "0.001 of the mean speed" in out


def test_a_drifting_skewed_plan_fails_only_closure(capsys):
    assert _scores(DRIFTING) == {name: float(name != "closure") for name in PLAN_ITEMS}
    out = capsys.readouterr().out
    assert "✗ the motion is not a closed orbit" in out and "over a half turn, at most 0.001 allowed" in out
    # without its even term the same plan closes
    assert _scores({**DRIFTING, "parameters": (-0.3, 0.0)}) == {name: 1.0 for name in PLAN_ITEMS}


def test_the_fast_plan_needs_the_speed_and_every_requirement(capsys):
    assert items.check_fast_plan({"family": "nearly_level", "parameters": 0.075, "mean_speed": 2.5}) == 2.0
    assert items.check_fast_plan(PRINTED) == 0.0
    assert "at least 2.5 rad/s" in capsys.readouterr().out
    assert items.check_fast_plan({"family": "nearly_level", "parameters": 0.03, "mean_speed": 2.5}) == 0.0
    assert "fails normal_force_margin" in capsys.readouterr().out   # the first one violated, in the report's order


def test_bad_choices_get_one_line_messages(capsys):
    assert items.check_closure({"family": "skewed", "parameters": 0.1, "mean_speed": 2.0}) == 0.0
    assert items.check_closure({"family": "fourier", "parameters": [[0.1, 0.2]], "mean_speed": 2.0}) == 0.0
    assert items.check_speed_margin({"family": "nearly_level", "parameters": "c", "mean_speed": 2.0}) == 0.0
    out = capsys.readouterr().out
    assert "takes 2 parameters" in out and "flat sequence" in out and "must be a number" in out
    assert "Traceback" not in out


def test_phase_margins_earns_its_points_and_each_mistake_is_named(capsys):
    assert items.check_phase_margins(ref.a5_phase_margins) == 6.0
    for mistake in (m for m in mistakes.CATALOGUE if m.item == "phase_margins"):
        score = items.check_phase_margins(mistake.produce(None, None))
        out = capsys.readouterr().out
        assert score < 6.0 and mistake.message in out, (mistake.id, score, out)
    # right F_n, friction use divided by mu: half the points, and the message says which
    mu_instead = next(m for m in mistakes.CATALOGUE if m.id == "a5.mu_not_effective")
    assert items.check_phase_margins(mu_instead.produce(None, None)) == 3.0
    assert "|F_t| / (mu_eff F_n) is wrong on 3 of 3" in capsys.readouterr().out
    assert items.check_phase_margins(lambda choice, phi, phi_d: (phi, phi)[0]) == 0.0
    assert "must return the pair" in capsys.readouterr().out


# -- one set of limits everywhere ---------------------------------------------------------------------
def test_the_statement_the_checks_and_lecture_05_use_planrequirements(monkeypatch):
    import importlib.util

    from butterfly_edu.planning import PlanRequirements

    required = PlanRequirements()
    a5 = items.ASSIGNMENT_CHECKS["a5"]
    assert (a5.MIN_ALPHA_RATIO, a5.MIN_NORMAL_FORCE_RATIO, a5.MAX_FRICTION_USAGE, a5.MIN_SPEED_RATIO) == (
        required.min_alpha_ratio, required.min_normal_force_ratio, required.max_friction_usage, required.min_speed_ratio)
    monkeypatch.syspath_prepend(str(ROOT / "lectures"))
    spec = importlib.util.spec_from_file_location("lecture_tools_a5", ROOT / "lectures" / "lecture_tools.py")
    tools = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tools)
    limits = dict(zip((key for _, key, _ in tools.ServoExplorer.MARGINS), tools.ServoExplorer.limits(tools.ServoExplorer)))
    assert limits == {"min_normal_force_ratio": required.min_normal_force_ratio,
                      "max_friction_usage": required.max_friction_usage, None: 1.0,
                      "min_abs_alpha_ratio": required.min_alpha_ratio, "min_speed_ratio": required.min_speed_ratio}
    statement = MASTER.read_text()
    for text in (f"`min abs(alpha) >= {required.min_alpha_ratio:g} max abs(alpha)`",
                 f"`F_n >= {required.min_normal_force_ratio:g} m g`",
                 f"`abs(F_t) <= {required.max_friction_usage:g} mu_eff F_n`",
                 f"`phi_d >= {required.min_speed_ratio:g}` times the mean speed",
                 f"within {ref.A5_CLOSURE_TOLERANCE:g}", f"at least {ref.A5_FAST_SPEED:g} rad/s"):
        assert text in statement, text
    lecture = (ROOT / "lectures" / "05_motion_planning.md").read_text()
    assert f"$\\dot\\phi \\ge {required.min_speed_ratio:g}$ times the mean speed" in lecture
    assert "required.slacks(orbit_0, robot)" in lecture and '"speed": margins["min_speed_ratio"]' in lecture


# -- the notebook's helpers ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def notebook():
    """The namespace of the master's setup cell (run as the kernel runs it, next to its course_checks)."""
    import build_sources

    cells = build_sources.read_master(MASTER)
    setup = next(source for kind, source, meta in cells if kind == "code" and meta and meta["locked"]
                 and not meta["grade"])
    sys.path.insert(0, str(ROOT / "grader" / "source" / A5))
    try:
        namespace = {}
        exec(compile(setup, "setup", "exec"), namespace)
    finally:
        sys.path.remove(str(ROOT / "grader" / "source" / A5))
    return namespace


def test_the_notebooks_constraints_are_the_checks(notebook):
    robot = ref.planning_robot()
    phi = np.linspace(0.0, 2 * np.pi, 13)
    for family, parameters in (("nearly_level", (0.04,)), ("sinusoidal", (-0.2,)), ("fourier", (0.1, -0.02)),
                               ("skewed", (-0.15, 0.02))):
        mine = notebook["constraint_of"]({"family": family, "parameters": parameters})
        theirs = ref.a5_constraint(robot, family, parameters)
        assert np.allclose(mine.derivatives(phi), theirs.derivatives(phi), rtol=1e-13, atol=1e-13), family


def test_orbit_of_takes_a_bare_number_and_refuses_the_rest_in_one_line(notebook):
    orbit = notebook["orbit_of"]({"family": "nearly_level", "parameters": 0.04, "mean_speed": 1.4})
    assert orbit.mean_speed == pytest.approx(1.4) and not hasattr(orbit, "margins")   # no answer printed for free
    error_type = notebook["ChoiceError"]
    for parameters, words in (("c", "a number or a sequence"), ([[0.1, 0.2]], "finite number"),
                              ((0.1, 0.2), "takes 1"), ([], "takes 1")):
        with pytest.raises(error_type) as caught:
            notebook["orbit_of"]({"family": "nearly_level", "parameters": parameters, "mean_speed": 1.4})
        assert words in str(caught.value)
        assert len(caught.value._render_traceback_()) == 1
    with pytest.raises(notebook["NoPeriodicOrbitError"]):
        notebook["orbit_of"](DRIFTING)
    # half_turn: a conservative motion returns to its speed, the skewed one does not (a time integration says)
    back = notebook["half_turn"]({"family": "nearly_level", "parameters": 0.04}, 1.2)
    assert back == pytest.approx(1.2, rel=1e-7)
    vhc = ref.a5_constraint(ref.planning_robot(), "skewed", DRIFTING["parameters"])
    assert notebook["half_turn"](DRIFTING, 7.5) == pytest.approx(_time_integrated_half_turn(vhc, 7.5)[0], rel=1e-6)
    assert np.isnan(notebook["half_turn"](CRAWLING, 0.01))    # it stops before the lobe and rolls back


def test_curve_data_is_the_references_frenet_data(notebook):
    values, _ = ref.reduced_data("icra2015_level")
    data = notebook["curve_data"](np.array(ref.REDUCED_PHI))
    for name in ("rho_t", "rho_n", "zeta", "kappa", "s_phi", "s_phiphi"):
        assert np.allclose(getattr(data, name), values[name], rtol=1e-12, atol=1e-12), name


# -- through the command users run -------------------------------------------------------------------
#: Each student is the master with these solution cells replaced, and the points hand-written per test cell.
COPY_CALL = '''
def phase_margins(choice, phi, phi_d):
    reduced = robot.reduced_dynamics(constraint_of(choice))
    F_n, F_t = reduced.contact_forces(phi, phi_d)
    return F_n / (m * g), np.abs(F_t) / (mu_eff * F_n)
'''
PRINTED_NUMBERS = '''
def phase_margins(choice, phi, phi_d):
    # the numbers a cell printed, typed in
    return np.full(len(phi), 0.843), np.full(len(phi), 0.228)
'''
HONEST = '''
# my own forces, not ReducedDynamics.contact_forces or robot.friction_usage (I only read the curve and alpha)
def phase_margins(choice, phi, phi_d):
    out_n, out_t = [], []
    for p, v in zip(np.atleast_1d(phi), np.atleast_1d(phi_d)):
        constraint = constraint_of(choice)
        Th, Th1, Th2 = (float(x) for x in constraint.derivatives(p))
        a, b, c_ = (float(x) for x in robot.alpha_beta_gamma(constraint, p))
        acc = -(b * v * v + c_) / a
        th_d, th_dd = Th1 * v, Th1 * acc + Th2 * v * v
        d = curve_data(p)
        sd = float(d.s_phi) * v
        normal = m * (float(d.rho_t) * th_dd - float(d.rho_n) * th_d**2 + 2 * th_d * sd - float(d.kappa) * sd**2
                      + g * np.cos(Th + float(d.zeta)))
        tangential = J_b * m * ((R - float(d.rho_n)) * th_dd - float(d.rho_t) * th_d**2 + g * np.sin(Th + float(d.zeta)))
        out_n.append(normal / (m * g))
        out_t.append(abs(tangential / (J_b + m * R**2)) / (mu_eff * normal))
    return np.array(out_n), np.array(out_t)
'''
STUDENTS = {
    # the crawling orbit (5/6 on the plan) and the library's forces called (0 on 5.1, naming the call)
    "crawling_copier": ({"phase_margins": COPY_CALL, "servo_choice": f"servo_choice = {CRAWLING!r}",
                         "fast_choice": "fast_choice = dict(family='nearly_level', parameters=0.075, mean_speed=2.5)"},
                        {"phase_margins": 0, **{n: float(n != "speed_margin") for n in PLAN_ITEMS}, "fast_plan": 2}),
    # a6's printed lab orbit as both plans and printed numbers as margins: only the slow plan's six points
    "printed_answer": ({"phase_margins": PRINTED_NUMBERS, "servo_choice": f"servo_choice = {PRINTED!r}",
                        "fast_choice": f"fast_choice = {PRINTED!r}"},
                       {"phase_margins": 0, **{n: 1.0 for n in PLAN_ITEMS}, "fast_plan": 0}),
    # comments naming the library, a loop instead of arrays, the skewed family with b = 0: full marks
    "honest": ({"phase_margins": HONEST,
                "servo_choice": "servo_choice = {'family': 'skewed', 'parameters': [-0.3, 0.0], 'mean_speed': 2.0}",
                "fast_choice": "fast_choice = {'family': 'fourier', 'parameters': (-0.5286, -0.122), 'mean_speed': 2.5}"},
               {"phase_margins": 6, **{n: 1.0 for n in PLAN_ITEMS}, "fast_plan": 2}),
}


@pytest.mark.nbgrader
@pytest.mark.notebook
@pytest.mark.slow
def test_autograde_batch_crawler_copies_and_an_honest_student(tmp_path):
    import nbformat

    from butterfly_grading import sandbox
    from butterfly_grading.course import STATE_DIRS, Course

    def grade(*args):
        return subprocess.run([str(Path(sys.executable).parent / "butterfly-edu"), "grade", "--course", str(course),
                               *args], capture_output=True, text=True, timeout=1800)

    course = tmp_path / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db", *STATE_DIRS))
    assert grade("release", A5).returncode == 0
    master = nbformat.read(course / "source" / A5 / f"{A5_NAME}.ipynb", as_version=4)
    for student, (changes, _) in STUDENTS.items():
        notebook = nbformat.from_dict(json.loads(json.dumps(master)))
        for cell in notebook.cells:
            grade_id = cell.metadata.get("nbgrader", {}).get("grade_id")
            if grade_id in changes:
                cell.source = changes[grade_id].strip()
            elif grade_id == "gamma_zero_numbers":
                cell.source = "pass"   # the master's exploration uses its own my_margins
        folder = course / "submitted" / student / A5
        folder.mkdir(parents=True)
        nbformat.write(notebook, folder / f"{A5_NAME}.ipynb")
    flags = [] if sandbox.probe() is None else ["--unsandboxed"]
    done = grade("autograde", A5, "--jobs", "2", "--no-progress", *flags)
    assert done.returncode == 3 and "Traceback" not in done.stderr, done.stdout[-2000:] + done.stderr[-2000:]
    for student, (_, expected) in STUDENTS.items():
        trusted = json.loads(Course(course).status_path(A5, student).read_text())["trusted"]
        scores = {key.split("/test_", 1)[1]: check["score"] for key, check in trusted.items()}
        assert scores == pytest.approx(expected), (student, {k: c["message"] for k, c in trusted.items()})
    copier = json.loads(Course(course).status_path(A5, "crawling_copier").read_text())["trusted"]
    message = copier[f"{A5_NAME}/test_phase_margins"]["message"]
    assert "butterfly_edu.reduced.ReducedDynamics.contact_forces (In [" in message and "line 3)" in message, message
    assert "all but stops" in copier[f"{A5_NAME}/test_speed_margin"]["message"]
    printed = json.loads(Course(course).status_path(A5, "printed_answer").read_text())["trusted"]
    assert "F_n / (m g) is wrong on 3 of 3" in printed[f"{A5_NAME}/test_phase_margins"]["message"]


def test_a5_totals_18_points_as_the_readme_says():
    """14 points by the checks and gamma_zero's 4 by hand; the README's balance row says the same."""
    import build_sources

    checked = sum(points for (short, _), points in items.POINTS.items() if short == "a5")
    by_hand = sum(meta.get("points", 0) for kind, _, meta in build_sources.read_master(MASTER)
                  if kind == "markdown" and meta and meta["grade"])
    assert (checked, by_hand) == (14, 4)
    row = next(line for line in (ROOT / "grader" / "README.md").read_text().splitlines()
               if line.startswith(f"| `{A5}` |") and line.count("|") == 6)
    _, _, _, points, hours, rate, _ = (cell.strip() for cell in row.split("|"))
    assert float(points) == checked + by_hand and float(rate) == pytest.approx(float(points) / float(hours), abs=0.1)
