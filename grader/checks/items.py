"""The hidden checks of each graded item: ``check_<item>(answer)`` returns the points earned.

A hidden test cell reads ``check_M(M)``: the feedback shows that line, the
printed message and the score, never a reference expression.
"""
from __future__ import annotations

import math

import numpy as np
import sympy as sp

from . import mistakes as catalogue
from . import reference as ref
from .core import AnswerError, as_expression, as_matrix, equivalent, graded, rename_to, report_entries, sample_points

#: Library names that implement a graded quantity; using them through butterfly_edu costs the item.
GEOMETRY_NAMES = ("BallCurve", "edge_geometry", "CosineSeries", "Butterfly", "CurvePoint", "geometry")
MODEL_NAMES = ("lecture_model", "rolling_model", "polar_rolling_model", "inertia_matrix", "christoffel_matrix",
               "gravity_vector", "LectureModel", "ButterflyRobot", "symbolic", "contact_force", "robot")
FORCE_NAMES = MODEL_NAMES + ("effective_friction", "is_feasible", "friction_usage", "preset", "RobotParameters")

POINTS = {}


def item(assignment, name, points, forbidden=()):
    """Register a check under its assignment and item name, with its points."""

    def decorate(check):
        wrapped = graded(points, forbidden)(check)
        POINTS[(assignment, name)] = points
        wrapped.assignment, wrapped.item = assignment, name
        return wrapped

    return decorate


def _first_matching_mistake(assignment, name, matches):
    for mistake in catalogue.for_item(assignment, name):
        try:
            if matches(mistake):
                return mistake.message
        except Exception:  # noqa: BLE001 - a mistake that cannot be built here is simply not it
            continue
    return None


# -- symbolic items ------------------------------------------------------------------
def _allowed(*names):
    S = ref.symbols()
    return [getattr(S, n) for n in names]


LECTURE_SYMBOLS = ("theta", "s", "w", "psi", "theta_d", "s_d", "w_d", "psi_d", "m", "J_b", "J_f", "g",
                   "rho_t", "rho_n", "zeta", "kappa")


def _scalar(assignment, name, answer, reference, allowed):
    expression = rename_to(as_expression(answer, name), allowed, name)
    if not expression.free_symbols and reference.free_symbols:
        raise AnswerError(f"{name} is the number {expression}; it must be an expression in the notebook's symbols")
    if equivalent(expression, reference, allowed):
        print(f"✓ {name} is correct")
        return 1.0
    S = ref.symbols()
    message = _first_matching_mistake(
        assignment, name, lambda m: equivalent(expression, sp.sympify(m.produce(reference, S)), allowed))
    print(f"✗ {name} is not correct" + (f": {message}" if message else ""))
    return 0.0


def _matrix(assignment, name, answer, reference, allowed, meaning, symmetric):
    matrix = as_matrix(answer, name, reference.shape, meaning).applyfunc(lambda e: rename_to(sp.sympify(e), allowed, name))
    points = sample_points(allowed)
    correct = np.array([[equivalent(matrix[i, j], reference[i, j], allowed, points) for j in range(reference.shape[1])]
                        for i in range(reference.shape[0])])
    message = None
    if not correct.all():
        S = ref.symbols()

        def matches(mistake):
            wrong = mistake.produce(reference, S)
            return all(equivalent(matrix[k], wrong[k], allowed, points) for k in range(len(wrong)))

        message = _first_matching_mistake(assignment, name, matches)
    return report_entries(name, correct, symmetric, message)


@item("a2", "K", 2, MODEL_NAMES)
def check_K(K):
    return _scalar("a2", "K", K, ref.lecture_terms().K, _allowed(*LECTURE_SYMBOLS))


@item("a2", "M", 5, MODEL_NAMES)
def check_M(M):
    return _matrix("a2", "M", M, ref.lecture_terms().M, _allowed(*LECTURE_SYMBOLS),
                   "q = (theta, s, w, psi) has four coordinates", symmetric=True)


@item("a2", "U", 1, MODEL_NAMES)
def check_U(U):
    return _scalar("a2", "U", U, ref.lecture_terms().U, _allowed(*LECTURE_SYMBOLS))


@item("a2", "G", 2, MODEL_NAMES)
def check_G(G):
    return _matrix("a2", "G", G, ref.lecture_terms().G, _allowed(*LECTURE_SYMBOLS),
                   "G has one entry per coordinate of q = (theta, s, w, psi) (a column)", symmetric=False)


@item("a3", "C", 4, MODEL_NAMES)
def check_C(C):
    return _matrix("a3", "C", C, ref.lecture_terms().C, _allowed(*LECTURE_SYMBOLS, "kappa_s"),
                   "q = (theta, s, w, psi) has four coordinates", symmetric=False)


FORCE_SYMBOLS = ("theta", "theta_d", "theta_dd", "s_d", "m", "J_b", "R", "g", "rho_t", "rho_n", "zeta", "kappa")


@item("a3", "F_n", 2, FORCE_NAMES)
def check_F_n(F_n):
    return _scalar("a3", "F_n", F_n, ref.contact_forces()[0], _allowed(*FORCE_SYMBOLS))


@item("a3", "F_t", 2, FORCE_NAMES)
def check_F_t(F_t):
    return _scalar("a3", "F_t", F_t, ref.contact_forces()[1], _allowed(*FORCE_SYMBOLS))


ROLLING_SYMBOLS = ("theta", "s", "theta_d", "s_d", "m", "J_b", "J_f", "R", "g", "rho_t", "rho_n", "zeta", "kappa")


@item("a3", "M_rolling", 3, MODEL_NAMES)
def check_M_rolling(M_rolling):
    return _matrix("a3", "M_rolling", M_rolling, ref.rolling_terms_s().M, _allowed(*ROLLING_SYMBOLS),
                   "the rolling model has the two coordinates (theta, s)", symmetric=True)


@item("a3", "G_rolling", 2, MODEL_NAMES)
def check_G_rolling(G_rolling):
    return _matrix("a3", "G_rolling", G_rolling, ref.rolling_terms_s().G, _allowed(*ROLLING_SYMBOLS),
                   "G has one entry per coordinate of (theta, s) (a column)", symmetric=False)


@item("a3", "mu_eff", 1, FORCE_NAMES)
def check_mu_eff(mu_eff):
    allowed = _allowed("mu", "R_b", "r_f")
    expression = rename_to(as_expression(mu_eff, "mu_eff"), allowed, "mu_eff")
    # Numeric layer against the library's own parameters class, at physical radii (r_f < R_b).
    f = sp.lambdify(allowed, expression)
    samples = [(0.4, 16.55e-3, 12.5e-3), (0.3, 0.02, 0.005), (0.5, 0.01, 0.0099)]
    if all(math.isclose(complex(f(*v)).real, ref.library_effective_friction(*v), rel_tol=1e-9)
           and abs(complex(f(*v)).imag) < 1e-12 for v in samples):
        print("✓ mu_eff is correct")
        return 1.0
    S = ref.symbols()
    message = _first_matching_mistake("a3", "mu_eff", lambda m: equivalent(
        expression, m.produce(ref.effective_friction(), S), allowed))
    print("✗ mu_eff is not correct" + (f": {message}" if message else ""))
    return 0.0


@item("a3", "rolling_is_feasible", 1, FORCE_NAMES)
def check_rolling_is_feasible(rolling_is_feasible):
    if not callable(rolling_is_feasible):
        raise AnswerError(f"rolling_is_feasible must be a function of (F_n, F_t, mu_eff), got a "
                          f"{type(rolling_is_feasible).__name__}")
    answers = [rolling_is_feasible(*case) for case in ref.FEASIBILITY_CASES]
    if not all(isinstance(a, (bool, np.bool_)) for a in answers):
        raise AnswerError("rolling_is_feasible must return True or False")
    expected = [ref.rolling_is_feasible(*case) for case in ref.FEASIBILITY_CASES]
    if [bool(a) for a in answers] == expected:
        print("✓ rolling_is_feasible is correct on every test case")
        return 1.0
    S = ref.symbols()
    message = _first_matching_mistake("a3", "rolling_is_feasible", lambda m: [
        m.produce(ref.rolling_is_feasible, S)(*case) for case in ref.FEASIBILITY_CASES] == [bool(a) for a in answers])
    wrong = sum(bool(a) != e for a, e in zip(answers, expected))
    print(f"✗ rolling_is_feasible is wrong on {wrong} of {len(expected)} hidden cases" + (f": {message}" if message else ""))
    return 0.0


# -- assignment 1: functions of a curve, tried on curves the student has not seen ----------
def _evaluate_curve_function(function, name, args_for, shape):
    """Values of a student's curve function on the hidden curves, as floats of ``shape`` per p."""
    p = sp.Symbol("p", real=True)
    results = []
    for coefficients in ref.HIDDEN_CURVES:
        delta = ref.symbolic_curve(coefficients, p)
        value = function(*args_for(delta, p))
        if shape == ():
            expression = as_expression(value, f"{name}(...)")
        else:
            expression = as_matrix(value, f"{name}(...)", shape, "a vector in the plane is a 2x1 column")
        extra = sorted(str(s) for s in expression.free_symbols if s != p)
        if extra:
            raise AnswerError(f"{name}(...) depends on {', '.join(extra)}; it may use only its arguments")
        f = sp.lambdify(p, expression, modules=["numpy"])
        values = np.array([np.asarray(f(v), dtype=complex).reshape(shape) for v in ref.HIDDEN_P])
        results.append(np.moveaxis(values, 0, -1))
    return results


ARGUMENTS = {
    "unit_tangent": (lambda d, p: (d, p), (2, 1)),
    "outward_normal": (lambda d, p: (d, p), (2, 1)),
    "signed_curvature": (lambda d, p: (d, p), ()),
    "ball_centre": (lambda d, p: (d, p, sp.nsimplify(ref.HIDDEN_R)), (2, 1)),
    "centre_speed": (lambda d, p: (d, p, sp.nsimplify(ref.HIDDEN_R)), ()),
    "ball_position": (lambda d, p: (d, p, sp.nsimplify(ref.HIDDEN_R), sp.nsimplify(ref.HIDDEN_THETA),
                                    sp.nsimplify(ref.HIDDEN_W)), (2, 1)),
}


def _curve_function(name, function):
    if not callable(function):
        raise AnswerError(f"{name} must be a function, got a {type(function).__name__}")
    args_for, shape = ARGUMENTS[name]
    values = _evaluate_curve_function(function, name, args_for, shape)
    wrong_curves = []
    for k, (coefficients, value) in enumerate(zip(ref.HIDDEN_CURVES, values)):
        expected = ref.library_geometry(coefficients)[name]
        expected = expected.reshape(value.shape)
        if not np.allclose(value, expected, rtol=1e-8, atol=1e-12):
            wrong_curves.append(k)
    if not wrong_curves:
        print(f"✓ {name} is correct on {len(values)} hidden curves")
        return 1.0

    def matches(mistake):
        wrong = _evaluate_curve_function(mistake.produce(getattr(ref, name), None), name, args_for, shape)
        return all(np.allclose(a, b, rtol=1e-8, atol=1e-12) for a, b in zip(values, wrong))

    message = _first_matching_mistake("a1", name, matches)
    print(f"✗ {name} is wrong on {len(wrong_curves)} of {len(values)} hidden curves" + (f": {message}" if message else ""))
    return 0.0


def _register_curve_item(name, points):
    check = item("a1", name, points, GEOMETRY_NAMES)(lambda function: _curve_function(name, function))
    check.__name__ = f"check_{name}"
    check.__doc__ = f"Points for the student's ``{name}`` on hidden curves."
    return check


check_unit_tangent = _register_curve_item("unit_tangent", 1)
check_outward_normal = _register_curve_item("outward_normal", 1)
check_signed_curvature = _register_curve_item("signed_curvature", 2)
check_ball_centre = _register_curve_item("ball_centre", 1)
check_centre_speed = _register_curve_item("centre_speed", 2)
check_ball_position = _register_curve_item("ball_position", 1)


@item("a1", "degrees_of_freedom", 1)
def check_degrees_of_freedom(degrees_of_freedom):
    if not isinstance(degrees_of_freedom, (tuple, list)) or len(degrees_of_freedom) != 2:
        raise AnswerError("degrees_of_freedom must be a pair (free system, rolling model) of integers")
    if not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in degrees_of_freedom):
        raise AnswerError("degrees_of_freedom must hold integers, e.g. (7, 5)")
    expected = (4, 2)
    right = [a == b for a, b in zip(degrees_of_freedom, expected)]
    if all(right):
        print("✓ degrees_of_freedom is correct")
        return 1.0
    message = _first_matching_mistake("a1", "degrees_of_freedom",
                                      lambda m: tuple(m.produce(expected, None)) == tuple(degrees_of_freedom))
    print("✗ degrees_of_freedom is not correct" + (f": {message}" if message else ""))
    return sum(right) / 2


@item("a1", "centre_curve_length", 1, GEOMETRY_NAMES + ("preset", "RobotParameters"))
def check_centre_curve_length(centre_curve_length):
    if isinstance(centre_curve_length, sp.Basic):
        if centre_curve_length.free_symbols:
            raise AnswerError("centre_curve_length must be a number (metres), not a symbolic expression")
        centre_curve_length = float(centre_curve_length)
    if isinstance(centre_curve_length, bool) or not isinstance(centre_curve_length, (int, float, np.floating)):
        raise AnswerError(f"centre_curve_length must be a number in metres, got a {type(centre_curve_length).__name__}")
    if not math.isfinite(centre_curve_length):
        raise AnswerError(f"centre_curve_length is {centre_curve_length}; it must be a finite length")
    lengths = ref.icra2015_lengths()
    if math.isclose(centre_curve_length, lengths["centre"], rel_tol=1e-6):
        print("✓ centre_curve_length is correct")
        return 1.0
    message = _first_matching_mistake("a1", "centre_curve_length", lambda m: math.isclose(
        centre_curve_length, m.produce(lengths["centre"], None), rel_tol=1e-6))
    if message is None and math.isclose(centre_curve_length, lengths["centre"], rel_tol=1e-3):
        message = "close, but not to 6 digits: integrate more accurately (the integrand is smooth and periodic)"
    print("✗ centre_curve_length is not correct" + (f": {message}" if message else ""))
    return 0.0


def grade(name, namespace):
    """The hidden test of item ``name``: look it up in the notebook's globals and check it.

    Looking the answer up here (not ``check_x(x)`` in the cell) turns a missing
    answer into a message instead of a NameError whose traceback would print
    the hidden test's source in the feedback.
    """
    check = globals()[f"check_{name}"]
    if name not in namespace:
        print(f"✗ not implemented yet: {name} is not defined")
        return 0.0
    return check(namespace[name])


def checks_of(assignment):
    """``{item: check}`` of one assignment."""
    return {c.item: c for c in globals().values() if callable(c) and getattr(c, "assignment", None) == assignment}
