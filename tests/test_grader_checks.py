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


def test_calling_the_library_costs_the_item(monkeypatch, capsys):
    monkeypatch.setattr(items, "uses_library_implementation", None, raising=False)
    from checks import core

    monkeypatch.setattr(core, "executed_sources", lambda: ["from butterfly_edu.symbolic import lecture_model\nM = lecture_model().M"])
    assert items.check_M(ref.lecture_terms().M) == 0.0
    assert "butterfly_edu's implementation" in capsys.readouterr().out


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
    counts = [len(ref.reduced_functions(key)[1].alpha_zeros(lo, hi)) for key, lo, hi in items.ZERO_CASES]
    assert counts[0] > 0 and counts[1] == 0 and counts[2] > 0


def test_planning_mistakes_fail_only_their_own_requirement(capsys):
    master = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}
    planning = ("alpha_margin", "closure", "normal_force_margin", "friction_margin", "torque_margin")
    assert all(getattr(items, f"check_{name}")(master) == 1.0 for name in planning)
    for mistake in (m for m in mistakes.CATALOGUE if m.assignment == "a5"):
        wrong = mistake.produce(master, None)
        scores = {name: getattr(items, f"check_{name}")(wrong) for name in planning}
        assert scores == {name: float(name != mistake.item) for name in planning}, (mistake.id, scores)
        assert mistake.message in capsys.readouterr().out


def test_calling_the_planner_costs_the_planning_items(monkeypatch, capsys):
    from checks import core

    monkeypatch.setattr(core, "executed_sources", lambda: ["import butterfly_edu as be", "plan = be.plan_orbit(robot)"])
    choice = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}
    assert items.check_torque_margin(choice) == 0.0
    assert "plan_orbit" in capsys.readouterr().out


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
    controller = OrbitalStabilizer.from_gains(ref.planning_robot(), ref.lab_orbit(), lin, np.zeros((lin.phi.size, 3)))
    for state in items.lab._states():
        assert np.allclose(ref.lab_transverse(*state), controller.transverse_state(*state), atol=2e-3)  # linear tables


def test_each_transverse_mistake_costs_one_coordinate_and_names_itself(capsys):
    assert items.check_transverse_coordinates(ref.lab_transverse) == 3.0
    for mistake in mistakes.for_item("a6", "transverse_coordinates"):
        assert items.check_transverse_coordinates(mistake.produce(ref.lab_transverse, None)) == 2.0, mistake.id
        assert mistake.message in capsys.readouterr().out, mistake.id


def test_malformed_lab_answers_get_messages(capsys, tmp_path):
    assert items.check_transverse_coordinates(lambda *x: (1.0, 2.0)) == 0.0
    assert items.check_transverse_coordinates(lambda *x: (np.nan, 0.0, 0.0)) == 0.0
    assert items.check_convergence(np.zeros((3, ref.LAB_SAMPLES))) == 0.0
    assert items.check_robustness("gains") == 0.0
    assert items.check_convergence(np.full((ref.LAB_SAMPLES, 3), np.nan)) == 0.0
    (tmp_path / "broken.json").write_text("{not json")
    assert items.check_solution_file(str(tmp_path / "broken.json")) == 0.0
    assert items.check_solution_file(str(tmp_path / "missing.json")) == 0.0
    assert items.check_solution_file(3) == 0.0
    out = capsys.readouterr().out
    for message in ("three numbers", "NaN", "(200, 3)", "numpy array", "not valid JSON", "cannot read", "path"):
        assert message in out, message
    assert "Traceback" not in out


def test_gains_of_the_wrong_sign_fail_convergence(capsys):
    """v = +K x pushes away from the orbit: the ball stops rolling from every start (a fast failing run)."""
    from butterfly_edu.stabilization import periodic_lqr_gains

    lin = ref.lab_linearization()
    gains, _, _ = periodic_lqr_gains(lin, np.diag([1.0, 10.0, 1.0]), 10.0)
    assert items.check_convergence(-gains) == 0.0
    assert "stopped rolling" in capsys.readouterr().out


def test_using_the_library_design_costs_the_gain_items(monkeypatch, capsys):
    from checks import core

    monkeypatch.setattr(core, "executed_sources",
                        lambda: ["controller = OrbitalStabilizer.design(robot, orbit)", "gains = controller.gains"])
    assert items.check_convergence(np.zeros((ref.LAB_SAMPLES, 3))) == 0.0
    assert items.check_robustness(np.zeros((ref.LAB_SAMPLES, 3))) == 0.0
    assert ".design(" in capsys.readouterr().out


def test_precomputed_references_are_fresh_and_equal_the_derivation():
    """The srepr file that spares each grading kernel the derivation holds exactly the derived terms."""
    import json

    assert json.loads(ref.PRECOMPUTED_FILE.read_text())["key"] == ref.precomputed_key(), (
        "grader/checks/precomputed_references.json is stale: run python grader/build_sources.py")
    for terms in ref.PRECOMPUTED:
        loaded, derived = vars(terms()), vars(terms.build())
        assert loaded.keys() == derived.keys()
        for name in derived:  # rebuilding distributes -1 over sums, so compare the difference
            difference = sp.expand(loaded[name] - derived[name])
            assert difference == (sp.zeros(*difference.shape) if hasattr(difference, "shape") else 0), (
                terms.__name__, name)
