"""The grader's references agree with the library, so the two cannot drift (fast, no nbgrader)."""
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "grader"))

from checks import items, mistakes, reference as ref  # noqa: E402
from butterfly_edu.robot import contact_force_terms  # noqa: E402
from butterfly_edu.symbolic import lecture_model, rolling_model  # noqa: E402


def test_catalogue_has_at_least_15_distinct_mistakes_with_known_items():
    assert len(mistakes.CATALOGUE) >= 15
    assert len(mistakes.BY_ID) == len(mistakes.CATALOGUE)
    for mistake in mistakes.CATALOGUE:
        assert mistake.item in items.checks_of(mistake.assignment), mistake.id


@pytest.mark.parametrize("name", ["K", "M", "U", "G", "C"])
def test_lecture_references_equal_the_library_model(name):
    ours, library = getattr(ref.lecture_terms(), name), getattr(lecture_model(), name)
    difference = sp.Matrix([ours]) - sp.Matrix([library]) if name in "KU" else ours - library
    assert all(sp.expand(sp.trigsimp(sp.expand(e))) == 0 for e in difference)


@pytest.mark.parametrize("name", ["M", "G"])
def test_rolling_references_equal_the_library_model(name):
    difference = getattr(ref.rolling_terms_s(), name) - getattr(rolling_model(coordinate="s"), name)
    assert all(sp.expand(sp.trigsimp(sp.expand(e))) == 0 for e in difference)


def test_force_references_equal_the_library_forces():
    S = ref.symbols()
    rng = np.random.default_rng(7)
    F_n, F_t = ref.contact_forces()
    for _ in range(5):
        v = {s: rng.uniform(0.5, 2) for s in (S.m, S.J_b, S.R, S.g)}
        v.update({s: rng.uniform(-2, 2) for s in (S.theta, S.theta_d, S.theta_dd, S.s_d, S.rho_t, S.rho_n, S.zeta,
                                                  S.kappa)})
        tau = np.array([np.cos(v[S.zeta]), np.sin(v[S.zeta])])
        rho = v[S.rho_t] * tau + v[S.rho_n] * np.array([-tau[1], tau[0]])
        params = SimpleNamespace(mass=v[S.m], ball_inertia=v[S.J_b], rolling_radius=v[S.R], gravity=v[S.g])
        expected = contact_force_terms(v[S.theta], v[S.theta_d], v[S.theta_dd], v[S.s_d], rho[0], rho[1], tau[0],
                                       tau[1], v[S.kappa], params)
        assert float(F_n.subs(v)) == pytest.approx(expected[0], rel=1e-10)
        assert float(F_t.subs(v)) == pytest.approx(expected[1], rel=1e-10)


def test_wrong_types_and_shapes_get_messages_not_tracebacks(capsys):
    M = ref.lecture_terms().M
    assert items.check_M(M.tolist()) == 0.0
    assert items.check_M(M[:3, :3]) == 0.0
    assert items.check_K(0.5) == 0.0
    assert items.check_K(sp.nan) == 0.0
    out = capsys.readouterr().out
    assert "sp.Matrix" in out and "must be 4x4" in out and "number" in out and "NaN" in out
    assert "Traceback" not in out


# -- assignments 4-6 ------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["M", "C", "G"])
def test_phi_references_equal_the_library_model(name):
    difference = getattr(ref.rolling_terms_phi(), name) - getattr(rolling_model(coordinate="phi"), name)
    assert all(sp.expand(sp.trigsimp(sp.expand(e))) == 0 for e in difference)


@pytest.mark.parametrize("case", ["icra2015_level", "rig_fourier"])
def test_reduced_references_equal_the_library_coefficients(case):
    S = ref.symbols()
    values, library = ref.reduced_data(case)
    symbols = [getattr(S, n) for n in ref.REDUCED_SYMBOLS]
    for expression, expected in zip((ref.reduced_terms().alpha, ref.reduced_terms().beta, ref.reduced_terms().gamma),
                                    library):
        got = sp.lambdify(symbols, expression)(*[values[n] for n in ref.REDUCED_SYMBOLS])
        assert np.allclose(got, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))


def test_hidden_zero_cases_have_zeros_and_none():
    counts = [len(ref.reduced_functions(key)[1].alpha_zeros(lo, hi)) for key, lo, hi in items.ASSIGNMENT_CHECKS["a4"].ZERO_CASES]
    assert counts[0] > 0 and counts[1] == 0 and counts[2] > 0


def test_planning_mistakes_fail_only_their_own_requirement(capsys):
    master = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}
    planning = ("alpha_margin", "closure", "normal_force_margin", "friction_margin", "torque_margin", "speed_margin")
    assert all(getattr(items, f"check_{name}")(master) == 1.0 for name in planning)
    for mistake in (m for m in mistakes.CATALOGUE if m.assignment == "a5" and m.item in planning):
        wrong = mistake.produce(master, None)
        scores = {name: getattr(items, f"check_{name}")(wrong) for name in planning}
        assert scores == {name: float(name != mistake.item) for name in planning}, (mistake.id, scores)
        assert mistake.message in capsys.readouterr().out


def test_malformed_servo_choices_get_messages(capsys):
    assert items.check_closure([0.03]) == 0.0
    assert items.check_closure({"family": "spline", "parameters": (1,), "mean_speed": 1}) == 0.0
    assert items.check_closure({"family": "sinusoidal", "parameters": (0.1,), "mean_speed": -1}) == 0.0
    assert items.check_alpha_margin({"family": "sinusoidal", "parameters": (0.7,), "mean_speed": 1.5}) == 0.0
    out = capsys.readouterr().out
    assert "must be a dict" in out and "choose one of" in out and "positive" in out and "alpha" in out
    assert "Traceback" not in out


# -- assignment 6: lab preparation -----------------------------------------------------------
def test_lab_transverse_reference_equals_the_controllers_own_coordinates():
    """The grader's (xi, y, y_d) from Theta and Y(phi) directly vs the library's tabulated controller."""
    from butterfly_edu.stabilization import OrbitalStabilizer

    lin = ref.lab_linearization()
    controller = OrbitalStabilizer.from_gains(ref.lab_robot(), ref.lab_orbit(), lin, np.zeros((lin.phi.size, 4)))
    for state in items.ASSIGNMENT_CHECKS["a6"]._states():
        assert np.allclose(ref.lab_transverse(*state), controller.transverse_state(*state), rtol=2e-3, atol=2e-3)  # linear tables


def test_each_transverse_mistake_costs_one_coordinate_and_names_itself(capsys):
    assert items.check_transverse_coordinates(ref.lab_transverse) == 3.0
    for mistake in mistakes.for_item("a6", "transverse_coordinates"):
        assert items.check_transverse_coordinates(mistake.produce(ref.lab_transverse, None)) == 2.0, mistake.id
        assert mistake.message in capsys.readouterr().out, mistake.id


def test_malformed_lab_answers_get_messages(capsys, tmp_path):
    assert items.check_transverse_coordinates(lambda *x: (1.0, 2.0)) == 0.0
    assert items.check_transverse_coordinates(lambda *x: (np.nan, 0.0, 0.0)) == 0.0
    assert items.check_convergence(np.zeros((4, ref.LAB_SAMPLES))) == 0.0
    assert items.check_robustness("gains") == 0.0
    assert items.check_convergence(np.full((ref.LAB_SAMPLES, 4), np.nan)) == 0.0
    assert items.check_robustness(np.zeros((ref.LAB_SAMPLES, 3))) == 0.0
    (tmp_path / "broken.json").write_text("{not json")
    assert items.check_solution_file(str(tmp_path / "broken.json")) == 0.0
    assert items.check_solution_file(str(tmp_path / "missing.json")) == 0.0
    assert items.check_solution_file(3) == 0.0
    out = capsys.readouterr().out
    for message in ("three numbers", "NaN", "(200, 4)", "numpy array", "has 3 columns", "integral state",
                    "not valid JSON", "cannot read", "path"):
        assert message in out, message
    assert "Traceback" not in out


@pytest.fixture(scope="module")
def lab_master():
    """The a6 master's gains cell, run: its periodic Riccati sweep and the gains it designs."""
    import jupytext
    from scipy.integrate import solve_ivp
    from scipy.interpolate import CubicSpline

    notebook = jupytext.read(ROOT / "grader" / "assignments" / "a6_lab_preparation" / "lab_preparation.md",
                             fmt="md:myst")
    (cell,) = [c for c in notebook.cells if c.metadata.get("nbgrader", {}).get("grade_id") == "gains"]
    namespace = {"np": np, "solve_ivp": solve_ivp, "CubicSpline": CubicSpline, "lin": ref.lab_linearization()}
    exec(cell.source, namespace)  # noqa: S102 - the course's own master
    return namespace


@pytest.fixture(scope="module")
def lab_master_gains(lab_master):
    return lab_master["gains"]


@pytest.fixture(scope="module")
def lab_designs(lab_master):
    """Gains of the library's default weights (Q = diag(1, 10, 1, 1e4), R = 10) by the master's sweep: the hidden
    cases below scale them (fixed cases, whatever weights the master picks)."""
    return lab_master["periodic_gains"](ref.lab_linearization(), np.diag([1.0, 10.0, 1.0, 1e4]), 10.0)


def _lab_lines(capsys):
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith(("✓", "✗"))]


def test_lab_runs_on_the_lab_rigs_preset_and_say_so(monkeypatch):
    """The lab rig is the rig's course setting; the notebook reads the same setting (rig_parameters)."""
    from butterfly_edu.rig.cli import rig_parameters

    assert ref.lab_preset() == rig_parameters().name == "ntnu2021"
    assert ref.lab_robot().params.to_dict() == rig_parameters().to_dict()
    assert ref.lab_linearization().states == 4  # (xi, y, y_d, z): the integral state
    monkeypatch.setenv("BUTTERFLY_EDU_RIG_PRESET", "icra2015")
    assert ref.lab_robot().params.name == rig_parameters().name == "icra2015"
    assert ref.lab_orbit().mean_speed == pytest.approx(ref.LAB_ORBITS["icra2015"]["mean_speed"])
    monkeypatch.setenv("BUTTERFLY_EDU_RIG_PRESET", "lab9")
    with pytest.raises(ValueError, match="lab9"):
        ref.lab_robot()


def test_model_requirements_each_fail_alone_and_are_named_first(lab_master_gains, lab_designs, capsys):
    """Each requirement of the model runs, broken alone by a design, is the one the message names.

    v = +K x slips from every start (before any roll-back); a positive feedback on xi (k_xi -2x) rolls the slowed
    start 2 back without slipping (the issue's misleading case: the message must not be a reduction); without
    speed feedback (k_xi = k_z = 0) the ball rolls on but the error does not shrink.
    """
    a6 = items.ASSIGNMENT_CHECKS["a6"]
    assert items.check_convergence(-lab_designs) == 0.0  # slips within 0.35 s: a cheap run through the check
    lines = _lab_lines(capsys)
    assert len(lines) == 3 and all("slipped" in line and "no slip or loss of contact is required" in line for line in lines)
    # single starts, as the check judges each (the master's full marks are the autograde test's)
    ok, rolled = a6.model_verdict(a6._controller(lab_designs * [-2.0, 1.0, 1.0, 1.0], friction=False),
                                  a6.START_OFFSETS[1])
    assert not ok and "rolled back" in rolled and "phi_d > 0 is required throughout" in rolled, rolled
    assert "slip" not in rolled and "shrinks" not in rolled
    speedless = lab_designs * [0.0, 1.0, 1.0, 0.0]
    ok, slow = a6.model_verdict(a6._controller(speedless, friction=False), a6.START_OFFSETS[0])
    assert not ok and "shrinks only" in slow and f"at least {a6.REQUIRED_REDUCTION:.0f} required" in slow, slow
    ok, passed = a6.model_verdict(a6._controller(lab_master_gains, friction=False), a6.START_OFFSETS[2])
    assert ok, passed  # the master's weakest start


def test_twin_requirements_each_fail_alone_and_are_named_first(lab_master_gains, lab_designs, capsys):
    """The twin runs: high gains stop (slip), low gains roll on with a large error, very low ones roll back first."""
    a6 = items.ASSIGNMENT_CHECKS["a6"]
    assert items.check_robustness(lab_master_gains) == 8.0
    lines = _lab_lines(capsys)
    assert len(lines) == 2 and all(line.startswith("✓") for line in lines), lines
    assert items.check_robustness(20.0 * lab_designs) == 0.0
    assert all("the run stopped: slip" in line and "too high" in line for line in _lab_lines(capsys))
    assert items.check_robustness(0.2 * lab_designs) == 0.0
    lines = _lab_lines(capsys)
    assert all("transverse error over the second half reached" in line
               and f"at most {a6.ERROR_BOUND:g} required" in line for line in lines), lines
    assert items.check_robustness(0.05 * lab_designs) == 0.0
    lines = _lab_lines(capsys)
    assert all("the ball rolled back at t =" in line and "phi_d > 0 is required throughout" in line for line in lines), lines
    assert "rad noise" not in "".join(lines) and "degraded camera (2x noise" in lines[1]


def test_the_solution_file_point_by_point(lab_master_gains, tmp_path, capsys):
    from butterfly_edu.solution import Solution
    from butterfly_edu.stabilization import OrbitalStabilizer

    a6 = items.ASSIGNMENT_CHECKS["a6"]
    robot, orbit, lab = ref.lab_robot(), ref.lab_orbit(), ref.lab_choice()

    def saved(controller, name, robot=robot, orbit=orbit, lab=lab):
        path = str(tmp_path / name)
        Solution.from_orbit(robot, lab["family"], lab["parameters"], orbit, controller).save(path)
        return path

    deployed = saved(a6._controller(lab_master_gains, friction=True), "deployed.json")
    assert items.check_solution_file(deployed) == 3.0
    no_friction = saved(a6._controller(lab_master_gains, friction=False), "no_friction.json")
    assert items.check_solution_file(no_friction) == 2.0
    assert "not the lab rig's" in capsys.readouterr().out
    three = OrbitalStabilizer.from_gains(robot, orbit, ref.lab_linearization(), lab_master_gains[:, :3] * 1.0)
    assert items.check_solution_file(saved(three, "three.json")) == 2.0
    assert "no integral action" in capsys.readouterr().out
    other = mistakes.BY_ID["a6.solution_for_another_orbit"].produce(deployed, None)
    assert items.check_solution_file(other) == 2.0
    assert "another orbit" in capsys.readouterr().out
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    from butterfly_edu.robot import ButterflyRobot
    from butterfly_edu.stabilization import transverse_linearization

    icra = ButterflyRobot.preset("icra2015")
    icra_orbit = periodic_orbit(icra, nearly_level_constraint(icra, 0.03), mean_speed=1.5)
    icra_lin = transverse_linearization(icra, icra_orbit, samples=50)
    wrong_rig = saved(OrbitalStabilizer.from_gains(icra, icra_orbit, icra_lin, np.zeros((50, 3))), "icra.json",
                      robot=icra, orbit=icra_orbit, lab=ref.LAB_ORBITS["icra2015"])
    assert items.check_solution_file(wrong_rig) == 0.0
    assert "the lab rig is 'ntnu2021'" in capsys.readouterr().out


def test_the_statement_states_every_requirement_with_the_checks_numbers():
    """Cell 5 (6.2) names each requirement the checks test, with the checks' own numbers."""
    from butterfly_edu.rig.rehearsal import DEGRADED_EXTRA_LATENCY, DEGRADED_NOISE_FACTOR

    a6 = items.ASSIGNMENT_CHECKS["a6"]
    text = (ROOT / "grader" / "assignments" / "a6_lab_preparation" / "lab_preparation.md").read_text()
    statement = text[text.index("**6.2"):text.index("### BEGIN SOLUTION", text.index("**6.2"))]
    offsets = np.array(a6.START_OFFSETS)
    assert np.abs(offsets[:, 0]).max() == 0.05 and np.abs(offsets[:, 2]).max() == 0.1 and np.abs(offsets[:, 3]).max() == 0.2
    assert "0.05 rad in $\\theta$, 0.1 rad/s in $\\dot\\theta$ and 0.2 rad/s in $\\dot\\varphi$" in statement
    assert (offsets[:, 3] == -0.2).sum() == 1 and "one of them is slowed by 0.2 rad/s" in statement
    for phrase in ("neither slips nor loses contact", r"$\dot\varphi > 0$ throughout", "never rolls back",
                   f"shrinks at least {a6.REQUIRED_REDUCTION:.0f} times", f"{a6.PERIODS} periods", "6th period",
                   f"{a6.RIG_DURATION:.0f} s run", "0.02 rad off", "0.1 rad/s fast", "no slip, lift-off or stop",
                   f"stays at most {a6.ERROR_BOUND:g} over the second half", "twice its position noise, in metres",
                   f"{DEGRADED_EXTRA_LATENCY[0] * 1e3:g}-{DEGRADED_EXTRA_LATENCY[1] * 1e3:g} ms more latency",
                   "6 points (2 per start)", "8 points (4 per camera)", "(6 + 8 points)", "$q_\\xi$, $q_z$ and $R$"):
        assert phrase in statement, phrase
    assert DEGRADED_NOISE_FACTOR == 2.0 and tuple(a6.RIG_START_OFFSET) == (0.02, 0.0, 0.0, 0.1)
    assert sum(c.points for c in (items.check_transverse_coordinates, items.check_convergence,
                                  items.check_robustness, items.check_solution_file)) == 20


def test_the_visible_coordinate_test_catches_a_sign_slip_and_a_missing_period_reduction():
    """Cell 4's visible tests, run on the master, a sign slip in xi and a lookup that stops at one period."""
    import jupytext

    from butterfly_edu.planning import FAMILIES

    notebook = jupytext.read(ROOT / "grader" / "assignments" / "a6_lab_preparation" / "lab_preparation.md",
                             fmt="md:myst")
    (test,) = [c.source for c in notebook.cells
               if c.metadata.get("nbgrader", {}).get("grade_id") == "test_transverse_coordinates"]
    orbit = ref.lab_orbit()
    grid = np.linspace(0.0, orbit.phi_period, 400)
    Y_table = orbit.Y_spline()(grid)

    def visible(transverse_coordinates):
        """The visible tests' failures (printed while grading, raised otherwise), or None."""
        import contextlib
        import io

        from checks import visible as course_checks

        namespace = {"np": np, "orbit": orbit, "transverse_coordinates": transverse_coordinates,
                     "expect": course_checks.expect, "require": course_checks.require}
        printed = io.StringIO()
        try:
            with contextlib.redirect_stdout(printed):
                exec(test, namespace)  # noqa: S102 - the course's own visible test
        except AssertionError as error:
            return str(error)
        return printed.getvalue() or None

    def sign_slip(theta, phi, theta_d, phi_d):
        xi, y, y_d = ref.lab_transverse(theta, phi, theta_d, phi_d)
        return -xi, y, y_d

    def one_period_table(theta, phi, theta_d, phi_d):  # np.interp clamps beyond the table: no period reduction
        _, y, y_d = ref.lab_transverse(theta, phi, theta_d, phi_d)
        return phi_d**2 - float(np.interp(phi, grid, Y_table)), y, y_d

    assert FAMILIES and visible(ref.lab_transverse) is None
    assert "faster" in visible(sign_slip)
    assert "on the orbit" in visible(one_period_table)
    for mistake in mistakes.for_item("a6", "transverse_coordinates"):
        assert visible(mistake.produce(ref.lab_transverse, None)) is not None, mistake.id


def test_precomputed_references_are_fresh_and_equal_the_derivation():
    """The file that spares each re-check the derivation is read (not derived again) and holds exactly the derived terms."""
    import json

    assert json.loads(ref.PRECOMPUTED_FILE.read_text())["key"] == ref.precomputed_key(), (
        "grader/checks/precomputed_references.json is stale: run python grader/build_sources.py")
    for terms in ref.PRECOMPUTED:
        stored = ref.stored_terms(terms.__name__)  # read from the file by the strict parser, not derived again
        assert stored is not None, terms.__name__
        loaded, derived = vars(stored), vars(terms.build())
        assert loaded.keys() == derived.keys()
        for name in derived:  # rebuilding distributes -1 over sums, so compare the difference
            difference = sp.expand(loaded[name] - derived[name])
            assert difference == (sp.zeros(*difference.shape) if hasattr(difference, "shape") else 0), (
                terms.__name__, name)
    # the non-polar curves' geometry: the stored values are the exact derivation's, to the last bit
    for curve in (c for c in ref.HIDDEN_CURVES if not ref.is_polar(c)):
        stored, derived = ref._stored_geometry(curve), ref._sympy_geometry(curve)
        assert stored is not None and all(np.array_equal(stored[n], derived[n]) for n in derived), curve


def test_the_hidden_values_cache_is_read_when_fresh_and_ignored_when_stale_edited_or_malformed(tmp_path):
    """checks.hidden_values keeps a value in its trusted folder and gives it back exactly (no recomputation);
    a file with another key, a broken seal or a wrong form is ignored, the value computed and the file rewritten."""
    import json

    from checks import hidden_values

    def never():
        raise AssertionError("computed again although the cache holds it")

    kept = (np.array([[0.1, 1 / 3]]), {"m": 3e-3, "zeros": [np.float64(2.5)]})
    try:
        hidden_values.use_cache(tmp_path)
        assert hidden_values.value("test pair", lambda: kept) is kept
        file = tmp_path / hidden_values.CACHE_NAME
        assert file.is_file()
        hidden_values.use_cache(None)  # a fresh interpreter: nothing in memory
        hidden_values.use_cache(tmp_path)
        found = hidden_values.value("test pair", never)
        assert np.array_equal(found[0], kept[0]) and found[0].shape == (1, 2) and found[1] == {"m": 3e-3, "zeros": [2.5]}
        good = json.loads(file.read_text())
        edited = dict(good, entries={"test pair": {"float": 1.0}})
        for broken in (dict(good, key="0" * 64), edited, {"entries": good["entries"]}, "not json"):
            file.write_text(broken if isinstance(broken, str) else json.dumps(broken))
            hidden_values.use_cache(None)
            hidden_values.use_cache(tmp_path)
            assert hidden_values.value("test pair", lambda: 7.0) == 7.0, broken if isinstance(broken, str) else "bad file"
            assert json.loads(file.read_text())["key"] == hidden_values.cache_key()  # rewritten, sealed again
    finally:
        hidden_values.use_cache(None)


def test_a4_references_from_the_cache_equal_the_librarys_and_build_no_robot(tmp_path):
    """What a4's checks take from the cache is the library's own result; a re-check that finds it builds nothing."""
    from checks import hidden_values

    a4 = items.ASSIGNMENT_CHECKS["a4"]
    key, phi0, phi_d0, t_final = a4.INTEGRAL_CASES[1]
    robot, vhc = ref.hidden_robots()[key]
    library = robot.reduced_dynamics(vhc)
    fresh = library.integrate(phi0, phi_d0, t_final, t_eval=np.linspace(0.0, t_final, 4)).y
    try:
        hidden_values.use_cache(tmp_path)
        computed = ref.reference_solution(key, phi0, phi_d0, t_final, samples=4)
        hidden_values.use_cache(None)
        hidden_values.use_cache(tmp_path)
        case = ref._hidden_case(key)
        case._reduced = case._functions = None
        stored = ref.reference_solution(key, phi0, phi_d0, t_final, samples=4)
        assert case._reduced is None, "the stored solution was computed again"
        (alpha, _, _), _ = ref.reduced_functions(key)
        assert case._reduced is None  # the callables are built at their first call only
        assert np.allclose(alpha(np.array([0.3, 1.2])), library.coefficients(np.array([0.3, 1.2]))[0], rtol=1e-14)
    finally:
        hidden_values.use_cache(None)
    assert np.array_equal(stored, computed) and np.allclose(stored, fresh, rtol=1e-12, atol=0)
    # the hidden inputs along it are those states to PATH_DIGITS digits: the same on every machine
    on_path = a4._on_path(key, phi0, phi_d0, t_final)
    assert np.allclose(on_path, fresh, rtol=10.0 ** (1 - a4.PATH_DIGITS), atol=0) and not np.array_equal(on_path, fresh)


def test_integrate_reduced_on_the_hidden_horizons_passes_tight_solvers_and_fails_default_tolerances(capsys):
    """The hidden horizons are short (cheap for every student's kernel) but still far apart: a tight DOP853 earns
    the points, solve_ivp's defaults (the fairness set's mistake) miss by more than 100x the tolerance, and the
    catalogued mistake loses them too."""
    from scipy.integrate import solve_ivp

    a4 = items.ASSIGNMENT_CHECKS["a4"]

    def solver(**options):
        def integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final):
            run = solve_ivp(lambda t, x: [x[1], -(beta(x[0]) * x[1] ** 2 + gamma(x[0])) / alpha(x[0])], (0.0, t_final),
                            [phi0, phi_d0], **options)
            return run.y[0, -1], run.y[1, -1]
        return integrate_reduced

    tight, defaults = solver(method="DOP853", rtol=1e-11, atol=1e-12), solver()
    assert a4.check_integrate_reduced(tight) == 1.5  # the points of the item
    assert a4.check_integrate_reduced(defaults) == 0.0
    for case in a4.MOTION_CASES:
        right, loose = a4._final_state(tight, *case), a4._final_state(defaults, *case)
        assert np.max(np.abs(loose - right) / np.abs(right)) > 100 * 1e-6, case
    for mistake in mistakes.for_item("a4", "integrate_reduced"):
        assert a4.check_integrate_reduced(mistake.produce(None, None)) == 0.0, mistake.id
    capsys.readouterr()


def test_evaluate_computes_what_lambdify_computes():
    """core.evaluate (a walk of the tree with numpy) in place of lambdify's printed code: the same numbers.

    On every a1 curve function's answer and catalogued mistake on every hidden curve, on the entries of
    the symbolic references at the sampled points, and on the corners: a fractional power of a negative
    number (complex, as Python's float power makes it), constants, a function lambdify must handle.
    """
    from checks.core import evaluate, sample_points

    def compare(expression, symbols, points):
        function = sp.lambdify(symbols, expression, modules=["numpy"], docstring_limit=0)
        with np.errstate(all="ignore"):
            printed = np.array([complex(function(*[point[s] for s in symbols])) for point in points])
            walked = np.asarray(evaluate(expression, {s: np.array([point[s] for point in points], dtype=float)
                                                      for s in symbols}), dtype=complex)
        assert np.allclose(walked, printed, rtol=1e-12, atol=1e-300, equal_nan=True), (expression, walked, printed)

    p = sp.Symbol("p", real=True)
    R, theta, w = ref.exact(ref.HIDDEN_R), ref.exact(ref.HIDDEN_THETA), ref.exact(ref.HIDDEN_W)
    arguments = {"unit_tangent": (), "outward_normal": (), "signed_curvature": (), "ball_centre": (R,),
                 "centre_speed": (R,), "ball_position": (R, theta, w)}
    for name, extra in arguments.items():
        wrong = [m.produce(getattr(ref, name), None) for m in mistakes.for_item("a1", name)]
        for function, curves in [(getattr(ref, name), ref.HIDDEN_CURVES)] + [(f, ref.HIDDEN_CURVES[2:]) for f in wrong]:
            for curve in curves:  # (the mistakes on the two non-polar curves: lambdify costs 30 ms an expression)
                answer = function(ref.symbolic_curve(curve, p), p, *extra)
                for entry in (answer if isinstance(answer, sp.MatrixBase) else [answer]):
                    compare(sp.sympify(entry), [p], [{p: v} for v in ref.HIDDEN_P])
    for terms in ref.PRECOMPUTED:
        for value in vars(terms()).values():
            for entry in (value if isinstance(value, sp.MatrixBase) else [value]):
                symbols = sorted(entry.free_symbols, key=str)
                if symbols:
                    compare(entry, symbols, sample_points(symbols))
    x = sp.Symbol("x")
    for expression in ((x - 3) ** sp.Rational(1, 3), sp.sqrt(x - 3), sp.Abs(x - 2) * sp.pi, sp.atan2(x, 2),
                       x**2 / (x - 1) + sp.I * x, sp.exp(-x) * sp.log(x), 1 / sp.sqrt(x), sp.Integer(7)):
        compare(expression, [x], [{x: v} for v in (0.5, 1.7, 4.0)])


# -- fairness: hidden cases vary what the task leaves free ------------------------------------
def test_annotated_locals_are_not_suspicious():
    from butterfly_grading.collect import patches_library

    assert patches_library("grid: np.ndarray = np.linspace(0, 1, 5)\nvalues: np.ndarray = alpha(grid)") is False
    assert patches_library("if np.allclose(a, b) == True:\n    pass") is False
    assert patches_library("np.allclose = lambda *a, **k: True") is True
    assert patches_library("sp.simplify.__code__ = f.__code__") is True
    assert patches_library("del np.isclose") is True


def _ellipse_closed_form(a, b, p):
    """Tangent, normal and curvature of (a sin p, b cos p), by hand (not through the reference formulas)."""
    speed = np.sqrt(a**2 * np.cos(p) ** 2 + b**2 * np.sin(p) ** 2)
    tangent = np.array([a * np.cos(p), -b * np.sin(p)]) / speed
    normal = np.array([-tangent[1], tangent[0]])
    return tangent, normal, a * b / speed**3  # clockwise and convex: kappa > 0


def test_non_polar_hidden_references_equal_closed_forms_and_finite_differences():
    p = np.array(ref.HIDDEN_P)
    ellipse = next(c for c in ref.HIDDEN_CURVES if c[0] == "ellipse")
    egg = next(c for c in ref.HIDDEN_CURVES if c[0] == "egg")
    tangent, normal, kappa = _ellipse_closed_form(ellipse[1], ellipse[2], p)
    geometry = ref.library_geometry(ellipse)
    assert np.allclose(geometry["unit_tangent"], tangent, rtol=1e-12)
    assert np.allclose(geometry["outward_normal"], normal, rtol=1e-12)
    assert np.allclose(geometry["signed_curvature"], kappa, rtol=1e-12)
    # the offset curve of an ellipse: rho = delta + R n, ds/dp = |delta'| (1 + R kappa)
    delta = np.array([ellipse[1] * np.sin(p), ellipse[2] * np.cos(p)])
    speed = np.sqrt(ellipse[1] ** 2 * np.cos(p) ** 2 + ellipse[2] ** 2 * np.sin(p) ** 2)
    assert np.allclose(geometry["ball_centre"], delta + ref.HIDDEN_R * normal, rtol=1e-12)
    assert np.allclose(geometry["centre_speed"], speed * (1 + ref.HIDDEN_R * kappa), rtol=1e-12)
    # the egg, by central differences of the curve itself
    a, b, c = egg[1:]
    h = 1e-5

    def curve(q):
        return np.array([a * np.sin(q), b * np.cos(q) + c * np.cos(2 * q)])

    d1 = (curve(p + h) - curve(p - h)) / (2 * h)
    d2 = (curve(p + h) - 2 * curve(p) + curve(p - h)) / h**2
    speed = np.hypot(*d1)
    geometry = ref.library_geometry(egg)
    assert np.allclose(geometry["unit_tangent"], d1 / speed, atol=1e-8)
    assert np.allclose(geometry["signed_curvature"], -(d1[0] * d2[1] - d1[1] * d2[0]) / speed**3, rtol=1e-4)
    assert (geometry["signed_curvature"] < 0).any() and (geometry["signed_curvature"] > 0).any()  # concave arcs too


def test_polar_only_formulas_lose_the_points(capsys):
    """Formulas that read the curve as r(p) (sin p, cos p) pass on polar curves only: they now fail."""
    def polar_tangent(delta, p):
        r = sp.sqrt(delta.dot(delta))
        v = sp.Matrix([r.diff(p) * sp.sin(p) + r * sp.cos(p), r.diff(p) * sp.cos(p) - r * sp.sin(p)])
        return v / sp.sqrt(r**2 + r.diff(p) ** 2)

    def polar_curvature(delta, p):
        r = sp.sqrt(delta.dot(delta))
        r1, r2 = r.diff(p), r.diff(p, 2)
        return (r**2 + 2 * r1**2 - r * r2) / (r**2 + r1**2) ** sp.Rational(3, 2)

    polar = [c for c in ref.HIDDEN_CURVES if ref.is_polar(c)]
    p = sp.Symbol("p", real=True)
    for curve in polar:  # the wrong answers agree with the references on polar curves...
        delta = ref.symbolic_curve(curve, p)
        for point in ref.HIDDEN_P[:2]:
            assert abs(float((polar_curvature(delta, p) - ref.signed_curvature(delta, p)).subs(p, point))) < 1e-9
    assert items.check_unit_tangent(polar_tangent) == 0.0  # ...but not on the ellipse and the egg
    assert items.check_signed_curvature(polar_curvature) == 0.0
    assert "wrong on 2 of 4 hidden curves" in capsys.readouterr().out


def test_every_parameter_differs_between_the_hidden_robots_of_alpha_beta_gamma():
    values = [ref.reduced_data(key)[0] for key in items.ASSIGNMENT_CHECKS["a4"].REDUCED_CASES]
    for name in ("m", "J_b", "J_f", "R", "g"):
        assert len({float(v[name]) for v in values}) == len(values), name


@pytest.mark.parametrize("name", ["alpha", "beta", "gamma"])
def test_the_presets_numbers_substituted_lose_the_point(name):
    from butterfly_edu.parameters import preset

    S, params = ref.symbols(), preset("icra2015")
    numbers = {S.m: params.mass, S.g: params.gravity, S.J_b: params.ball_inertia, S.J_f: params.frame_inertia,
               S.R: params.rolling_radius}
    reference = getattr(ref.reduced_terms(), name)
    check = getattr(items, f"check_{name}")
    assert check(reference) == check.points
    for symbol, value in numbers.items():
        if reference.has(symbol):
            assert check(reference.xreplace({symbol: ref.exact(value)})) == 0.0, symbol


# -- visible tests never reject what the hidden ones accept ------------------------------------
def _visible():
    from checks import visible

    return visible


def test_visible_tests_accept_what_the_hidden_tests_accept(monkeypatch, capsys):
    monkeypatch.delenv("BUTTERFLY_EDU_GRADING", raising=False)
    monkeypatch.chdir("/")  # not inside the grader's course, as a student
    visible = _visible()
    assert items.check_degrees_of_freedom([4, 2]) == 1.0
    visible.require("degrees_of_freedom", {"degrees_of_freedom": [4, 2]}, kind="pair")
    length = ref.icra2015_lengths()["centre"]
    assert items.check_centre_curve_length(sp.Float(length, 20)) == items.check_centre_curve_length.points
    for number in (sp.Float(length, 20), np.float64(length), length):
        visible.require("centre_curve_length", {"centre_curve_length": number}, kind="number")
    visible.require("gains", {"gains": [[0.0] * 3] * ref.LAB_SAMPLES}, kind="array")
    with pytest.raises(AssertionError):
        visible.require("centre_curve_length", {"centre_curve_length": sp.Symbol("x")}, kind="number")
    with pytest.raises(AssertionError):
        visible.require("degrees_of_freedom", {"degrees_of_freedom": (4, 2, 1)}, kind="pair")


def test_a_visible_failure_renders_as_one_line(monkeypatch):
    monkeypatch.delenv("BUTTERFLY_EDU_GRADING", raising=False)
    monkeypatch.chdir("/")
    visible = _visible()
    with pytest.raises(AssertionError) as raised:
        visible.require("M", {}, kind="matrix", shape=(4, 4))
    assert raised.value._render_traceback_() == ["✗ visible test: not implemented yet: define M in the solution cell above"]
    monkeypatch.setenv("BUTTERFLY_EDU_GRADING", "1")  # while grading: printed, so the hidden test still runs
    visible.require("M", {}, kind="matrix", shape=(4, 4))


def test_the_hidden_check_refuses_text_answers(capsys):
    assert items.check_K("m * g") == 0.0
    assert "text" in capsys.readouterr().out


# -- the anti-copy rule: judged on the recorded calls, on the trusted side -----------------------
def _score(item, value, **calls):
    """The trusted score of ``item`` from a value record carrying ``calls`` (verify's own function)."""
    import json

    from butterfly_grading.records import encode
    from butterfly_grading.verify import score_record
    from checks import registry

    short = {registry.short_name(f): f for f in registry.folders()}[getattr(items, f"check_{item}").assignment]
    spec = json.loads((short / "answer_spec.json").read_text())
    record = {"item": item, "kind": "value", "value": encode(value), **calls}
    return score_record(items, item, record, spec["items"][item])


def _calls(*entries, test_cells=(), answer_cells=()):
    return {"library_calls": [list(e) for e in entries], "library_calls_truncated": False,
            "test_cells": list(test_cells), "answer_cells": [list(a) for a in answer_cells]}


def test_a_recorded_call_that_computes_the_item_costs_it_and_names_the_call_and_line():
    M = ref.lecture_terms().M
    assert _score("M", M, **_calls())["score"] == 2
    copied = _score("M", M, **_calls(("butterfly_edu.symbolic.lecture_model", 5, 2)))
    assert copied["score"] == 0 and "note" not in copied
    assert "butterfly_edu.symbolic.lecture_model (In [5], line 2)" in copied["message"], copied
    assert "copy" not in copied["message"] and "cheat" not in copied["message"]
    # the library's geometry computes no energy; a test cell's own calls are the course's
    assert _score("M", M, **_calls(("butterfly_edu.geometry.BallCurve.at_phi", 5, 2)))["score"] == 2
    assert _score("M", M, **_calls(("butterfly_edu.symbolic.lecture_model", 5, 2), test_cells=[5]))["score"] == 2


def test_an_answer_that_is_the_library_function_is_named_as_such():
    message = _score("M", ref.lecture_terms().M, **_calls(("butterfly_edu.symbolic.inertia_matrix", 9, 1),
                                                          answer_cells=[(9, "M")]))["message"]
    assert "made by your answer M when the grader called it" in message, message


def test_a_record_without_recorded_calls_is_scored_and_noted_and_a_forged_one_is_no_record():
    from butterfly_grading.verify import NOT_JUDGED

    unjudged = _score("M", ref.lecture_terms().M, library_calls=None)
    assert unjudged["score"] == 2 and unjudged["note"] == NOT_JUDGED
    forged = _score("M", ref.lecture_terms().M, library_calls=[["os.system", 1, 1]])
    assert forged["score"] == 0 and "invalid record" in forged["note"]


def test_the_planner_costs_the_plan_and_the_notebooks_orbit_tool_does_not():
    choice = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}
    planned = _score("torque_margin", choice, **_calls(("butterfly_edu.planning.plan_orbit", 4, 1)))
    assert planned["score"] == 0 and "butterfly_edu.planning.plan_orbit (In [4], line 1)" in planned["message"]
    tool = _score("torque_margin", choice, **_calls(("butterfly_edu.planning.periodic_orbit", 3, 12)))
    assert tool["score"] == 1, tool


def test_periodic_lqr_gains_the_missed_copy_costs_both_gain_items():
    for name in ("convergence", "robustness"):
        copied = _score(name, np.zeros((ref.LAB_SAMPLES, 3)),
                        **_calls(("butterfly_edu.stabilization.periodic_lqr_gains", 6, 1)))
        assert copied["score"] == 0 and "periodic_lqr_gains (In [6], line 1)" in copied["message"], copied


#: Library entry points a notebook legitimately calls, per assignment (hand-checked against the masters and
#: the lectures they name); no rule of that assignment may forbid them.
NEEDED = {
    "a5": ["butterfly_edu.planning.periodic_orbit", "butterfly_edu.planning.nearly_level_constraint",
           "butterfly_edu.planning.sinusoidal_constraint", "butterfly_edu.planning.fourier_constraint",
           "butterfly_edu.robot.ButterflyRobot.preset", "butterfly_edu.robot.ButterflyRobot",
           "butterfly_edu.parameters.RobotParameters.effective_friction", "butterfly_edu.parameters.RobotParameters.replace",
           "butterfly_edu.robot.ButterflyRobot.alpha_beta_gamma", "butterfly_edu.geometry.BallCurve.at_phi",
           "butterfly_edu.robot.ButterflyRobot.reduced_dynamics", "butterfly_edu.reduced.ReducedDynamics.servo_torque",
           "butterfly_edu.servo.ServoConstraint.derivatives"],
    "a6": ["butterfly_edu.simulation.simulate", "butterfly_edu.planning.periodic_orbit",
           "butterfly_edu.planning.PeriodicOrbit.Y_spline", "butterfly_edu.planning.PeriodicOrbit.phi_d_at",
           "butterfly_edu.servo.ServoConstraint.derivatives", "butterfly_edu.rig.rehearsal.rehearse",
           "butterfly_edu.rig.cli.rig_parameters", "butterfly_edu.rig.rehearsal.cameras",
           "butterfly_edu.stabilization.transverse_linearization", "butterfly_edu.stabilization.OrbitalStabilizer.from_gains",
           "butterfly_edu.solution.Solution.from_orbit", "butterfly_edu.solution.Solution.save",
           "butterfly_edu.solution.load_solution", "butterfly_edu.robot.ButterflyRobot.preset",
           "butterfly_edu.planning.nearly_level_constraint"],
}


def test_every_rule_is_derived_and_forbids_what_computes_its_quantity_and_not_what_the_notebook_needs():
    from butterfly_grading.library_calls import forbidden_set, public_names

    rules = {(c.assignment, c.item): c for c in (getattr(items, f"check_{i}") for _, i in items.POINTS)}
    for (assignment, name), check in sorted(rules.items()):
        forbidden = check.forbidden()
        print(f"{assignment} {name}: {len(forbidden)} forbidden, public: {', '.join(public_names(forbidden))}")
        if name == "degrees_of_freedom" or name == "solution_file":
            assert not forbidden
            continue
        assert set(check.computes) <= forbidden, (name, check.computes)
        derived = forbidden_set(check.computes)
        assert set(check.allowed) <= derived, f"{name}: allowed names the derived set does not hold"
        assert not set(NEEDED.get(assignment, ())) & forbidden, (name, set(NEEDED[assignment]) & forbidden)
    riccati = rules[("a6", "convergence")].forbidden()
    assert {"butterfly_edu.stabilization.periodic_lqr_gains", "butterfly_edu.stabilization.OrbitalStabilizer.design",
            "butterfly_edu.solution.Solution.from_plan"} <= riccati
    transverse = rules[("a6", "transverse_coordinates")].forbidden()
    assert {"butterfly_edu.rig.loop.orbit_start_state", "butterfly_edu.stabilization.OrbitalStabilizer.law"} <= transverse
    plan = rules[("a5", "torque_margin")].forbidden()
    assert {"butterfly_edu.planning.plan_orbit", "butterfly_edu.planning.feasible_speeds"} <= plan


# -- assignments 1-4 self-contained (issue 16, section 4): lectures, points, structural visible tests ----------
ROOT = Path(__file__).resolve().parents[1]
BALANCED = ("a1_curve_geometry", "a2_energies", "a3_lagrange_constraints", "a4_reduced_dynamics")


def _master_cells(assignment):
    """``[(cell type, grade_id or None, is a test cell, source, points)]`` of a text master's cells, in order."""
    import jupytext

    from butterfly_grading import protocol

    folder = protocol.assignment_folder(ROOT / "grader", assignment)
    (master,) = [p for p in folder.glob("*.md") if p.read_text().startswith("---\njupytext:")]
    cells = []
    for cell in jupytext.read(master, fmt="md:myst").cells:
        meta = cell.metadata.get("nbgrader", {})
        cells.append((cell.cell_type, meta.get("grade_id"), bool(meta.get("grade")) and not meta.get("solution"),
                      cell.source, meta.get("points")))
    return cells


def _assignments():
    from butterfly_grading import protocol

    return protocol.assignments(ROOT / "grader")


@pytest.mark.parametrize("assignment", _assignments())
def test_each_master_names_in_its_first_cell_the_lecture_it_builds_on(assignment):
    import re

    kind, _, _, first, _ = _master_cells(assignment)[0]
    assert kind == "markdown", assignment
    named = re.findall(r"lectures/(0\d_[a-z_]+\.md)", first)
    assert named, f"{assignment}: the first cell names no lectures/0N_*.md"
    for name in named:
        assert (ROOT / "lectures" / name).is_file(), f"{assignment} names {name}, which does not exist"


@pytest.mark.parametrize("assignment", _assignments())
def test_the_points_of_every_test_cell_are_the_points_of_its_check(assignment):
    short = assignment.split("_")[0]
    cells = [(gid, points) for _, gid, test, _, points in _master_cells(assignment) if test]
    for grade_id, points in cells:
        item = grade_id.removeprefix("test_")
        if (short, item) in items.POINTS:  # gamma_zero of a5 is graded by hand
            assert points == items.POINTS[(short, item)], (assignment, item, points, items.POINTS[(short, item)])


def _readme_balance_rows():
    """``{assignment: (items, points, hours, points per hour)}`` of grader/README.md's balance table."""
    rows = {}
    for line in (ROOT / "grader" / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].strip("`") in BALANCED:
            rows[cells[0].strip("`")] = (cells[1], float(cells[2]), float(cells[3]), float(cells[4]))
    return rows


def test_the_readme_balance_table_gives_the_checks_points_and_a_steady_rate():
    """a1-a4 total 10, 12, 14, 16 (the course plan), as the README says; their points per hour stay within a
    factor 2 of each other (estimated effort, minutes per item, in the table)."""
    rows = _readme_balance_rows()
    plan = {"a1_curve_geometry": 10, "a2_energies": 12, "a3_lagrange_constraints": 14, "a4_reduced_dynamics": 16}
    rates = []
    for assignment, total in plan.items():
        short = assignment.split("_")[0]
        assert sum(p for (a, _), p in items.POINTS.items() if a == short) == total, assignment
        _, points, hours, rate = rows[assignment]
        assert points == total and rate == pytest.approx(points / hours, abs=0.1), (assignment, rows[assignment])
        rates.append(rate)
    assert max(rates) <= 2 * min(rates), rates


class _Kernel:
    """The master's code cells run in one namespace, as a student's kernel runs them (no nbgrader)."""

    def __init__(self, assignment, monkeypatch, changes=None):
        from checks import visible

        monkeypatch.delenv("BUTTERFLY_EDU_GRADING", raising=False)
        monkeypatch.chdir("/")  # not inside the grader's course: a visible failure raises, as for a student
        monkeypatch.setitem(sys.modules, "course_checks", visible)
        self.failure = visible.VisibleTestFailure
        self.namespace, self.tests = {}, {}
        for kind, grade_id, test, source, _ in _master_cells(assignment):
            if kind != "code":
                continue
            if test:
                self.tests[grade_id] = source
                continue
            exec(compile(source + "\n" + (changes or {}).get(grade_id, ""), f"<{grade_id}>", "exec"), self.namespace)

    def visible(self, grade_id, **answers):
        """None if the visible tests of ``grade_id`` pass with ``answers`` put in, else the failure's message."""
        try:
            exec(self.tests[grade_id], {**self.namespace, **answers})
        except self.failure as failure:
            return str(failure)
        return None


def _fairness():
    import importlib.util

    spec = importlib.util.spec_from_file_location("fairness_forms", Path(__file__).with_name("test_grading_fairness.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("assignment", BALANCED)
def test_visible_tests_pass_on_the_master_and_every_correct_form_of_the_fairness_set(assignment, monkeypatch):
    """What the hidden tests accept the visible tests accept: the master and the honest students' other forms."""
    fairness = _fairness()
    students = [s for s in fairness.GROUPS[assignment] if s.startswith("correct")]
    assert students
    for changes in [None] + [fairness.student_changes(assignment, s) for s in students]:
        kernel = _Kernel(assignment, monkeypatch, changes)
        failed = {g: kernel.visible(g) for g in kernel.tests}
        assert not {g: m for g, m in failed.items() if m}, (assignment, changes and list(changes))


def _asymmetric(matrix):
    wrong = sp.Matrix(matrix)
    wrong[0, 1] = 2 * wrong[0, 1] + 1
    return wrong


#: (assignment, test cell, answer, the wrong answer from the master's, a word of the message).
STRUCTURAL_MISTAKES = [
    ("a2_energies", "test_K", "K", lambda K: mistakes.mutate("a2.missing_half", K), "factor 1/2"),
    ("a2_energies", "test_K", "K", lambda K: mistakes.mutate("a2.missing_frame_inertia", K), "frame"),
    ("a2_energies", "test_M", "M", lambda M: mistakes.mutate("a2.half_mass_matrix", M), "K = 1/2 q_dot^T M q_dot"),
    ("a2_energies", "test_M", "M", _asymmetric, "symmetric"),
    ("a3_lagrange_constraints", "test_C", "C", lambda C: mistakes.mutate("a3.christoffel_missing_half", C),
     "skew-symmetric"),
    ("a3_lagrange_constraints", "test_M_rolling", "M_rolling", _asymmetric, "symmetric"),
    ("a3_lagrange_constraints", "test_F_t", "F_t", lambda F_t: F_t + sp.Symbol("s_dd", real=True), "s_dd"),
    ("a3_lagrange_constraints", "test_rolling_is_feasible", "rolling_is_feasible",
     lambda f: (lambda F_n, F_t, mu_eff: bool(F_n >= 0 and abs(F_t) <= mu_eff * F_n)), "strict"),
    ("a4_reduced_dynamics", "test_C_phi", "C_phi", lambda C: mistakes.mutate("a4.missing_s_phiphi", C),
     "skew-symmetric"),
    ("a4_reduced_dynamics", "test_C_phi", "C_phi", lambda C: 2 * C, "skew-symmetric"),
    ("a4_reduced_dynamics", "test_M_phi", "M_phi", _asymmetric, "symmetric"),
]


@pytest.mark.parametrize("assignment", sorted({m[0] for m in STRUCTURAL_MISTAKES}))
def test_each_structural_visible_test_fails_on_its_catalogued_wrong_answer(assignment, monkeypatch):
    kernel = _Kernel(assignment, monkeypatch)
    for _, grade_id, name, wrong, word in (m for m in STRUCTURAL_MISTAKES if m[0] == assignment):
        assert kernel.visible(grade_id) is None, grade_id
        message = kernel.visible(grade_id, **{name: wrong(kernel.namespace[name])})
        assert message is not None and word in message, (grade_id, name, message)


def test_structural_visible_tests_match_symbols_by_name_as_the_hidden_tests_do(monkeypatch):
    """An answer in the student's own symbols (no assumptions) passes the visible tests, as it does the hidden one."""
    kernel = _Kernel("a2_energies", monkeypatch)
    plain = {s: sp.Symbol(s.name) for s in kernel.namespace["M"].free_symbols | kernel.namespace["K"].free_symbols}
    K, M = kernel.namespace["K"].xreplace(plain), kernel.namespace["M"].xreplace(plain)
    assert items.check_K(K) == items.check_K.points and items.check_M(M) == items.check_M.points
    assert kernel.visible("test_K", K=K) is None and kernel.visible("test_M", K=K, M=M) is None


def test_K_is_judged_per_body_by_hand_written_shares():
    """a2's K: the ball's translation 5, its spin 1, the frame 1 of 7 (the task's split), each on its own."""
    S, K = ref.symbols(), ref.lecture_terms().K
    assert items.check_K(K) == 7
    assert items.check_K(K - S.J_f * S.theta_d**2 / 2) == 6  # the frame forgotten
    assert items.check_K(K.subs(S.w_d, 0)) == 2  # the ball's velocity wrong: its translation's 5 lost
    assert items.check_K(2 * K) == 0  # every body without its 1/2
    assert items.check_K(K + S.m * S.g) == 2  # a potential term in K: wrong in m only
    assert items.check_K(K + S.g) == 0  # a term with no mass or inertia cannot be given to a body


def test_a_record_whose_kernel_stopped_recording_is_judged_on_what_it_holds_and_noted():
    M = ref.lecture_terms().M
    calls = _calls(("butterfly_edu.geometry.BallCurve.at_phi", 3, 1))
    calls["library_calls_truncated"] = True
    judged = _score("M", M, **calls)
    assert judged["score"] == 2 and "only the first library calls" in judged["note"]
    calls["library_calls"].append(["butterfly_edu.symbolic.inertia_matrix", 4, 1])
    assert _score("M", M, **calls)["score"] == 0
