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


def item(assignment, name, points, forbidden=(), anywhere=False):
    """Register a check under its assignment and item name, with its points."""

    def decorate(check):
        wrapped = graded(points, forbidden, anywhere)(check)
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
    for curve in ref.HIDDEN_CURVES:
        delta = ref.symbolic_curve(curve, p)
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
    "ball_centre": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R)), (2, 1)),
    "centre_speed": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R)), ()),
    "ball_position": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R), ref.exact(ref.HIDDEN_THETA),
                                    ref.exact(ref.HIDDEN_W)), (2, 1)),
}


def _curve_function(name, function):
    if not callable(function):
        raise AnswerError(f"{name} must be a function, got a {type(function).__name__}")
    args_for, shape = ARGUMENTS[name]
    values = _evaluate_curve_function(function, name, args_for, shape)
    wrong_curves = []
    for k, (curve, value) in enumerate(zip(ref.HIDDEN_CURVES, values)):
        expected = ref.library_geometry(curve)[name]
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


# -- assignment 4: the rolling model in (theta, phi) and the reduced dynamics --------------
PHI_SYMBOLS = ("theta", "phi", "theta_d", "phi_d", "m", "J_b", "J_f", "R", "g", "rho_t", "rho_n", "zeta", "kappa",
               "kappa_s", "s_phi", "s_phiphi")
REDUCED_NAMES = MODEL_NAMES + ("alpha_beta_gamma", "ReducedDynamics", "reduced_dynamics", "reduced", "alpha_zeros",
                               "integral_of_motion", "integrate", "servo", "ServoConstraint")


@item("a4", "M_phi", 3, REDUCED_NAMES)
def check_M_phi(M_phi):
    return _matrix("a4", "M_phi", M_phi, ref.rolling_terms_phi().M, _allowed(*PHI_SYMBOLS),
                   "the rolling model has the two coordinates (theta, phi)", symmetric=True)


@item("a4", "C_phi", 4, REDUCED_NAMES)
def check_C_phi(C_phi):
    return _matrix("a4", "C_phi", C_phi, ref.rolling_terms_phi().C, _allowed(*PHI_SYMBOLS),
                   "the rolling model has the two coordinates (theta, phi)", symmetric=False)


@item("a4", "G_phi", 2, REDUCED_NAMES)
def check_G_phi(G_phi):
    return _matrix("a4", "G_phi", G_phi, ref.rolling_terms_phi().G, _allowed(*PHI_SYMBOLS),
                   "G has one entry per coordinate of (theta, phi) (a column)", symmetric=False)


#: Hidden (robot, servo constraint) cases of the numeric checks of alpha, beta and gamma.
REDUCED_CASES = ("icra2015_level", "rig_fourier")


def _reduced_values(expression, name):
    """The expression on every hidden case, as one array (the symbols get the library's numbers)."""
    allowed = _allowed(*ref.REDUCED_SYMBOLS)
    expression = rename_to(as_expression(expression, name), allowed, name)
    function = sp.lambdify(allowed, expression, modules=["numpy"])
    values = []
    for key in REDUCED_CASES:
        data, _ = ref.reduced_data(key)
        result = np.asarray(function(*[data[str(s)] for s in allowed]), dtype=complex)
        values.append(np.broadcast_to(result, data["s_phi"].shape))
    return np.concatenate(values)


def _reduced_item(name, index, answer):
    values = _reduced_values(answer, name)
    expected = np.concatenate([ref.reduced_data(key)[1][index] for key in REDUCED_CASES])
    scale = float(np.max(np.abs(expected)))

    def close(v):
        return bool(np.all(np.isfinite(v)) and np.max(np.abs(v - expected)) <= 1e-8 * scale)

    if close(values):
        print(f"✓ {name} is correct on {len(REDUCED_CASES)} hidden robots and servo constraints")
        return 1.0
    reference = getattr(ref.reduced_terms(), name)
    S = ref.symbols()

    def matches(mistake):
        wrong = _reduced_values(mistake.produce(reference, S), name)
        return bool(np.max(np.abs(values - wrong)) <= 1e-8 * scale)

    message = _first_matching_mistake("a4", name, matches)
    print(f"✗ {name} does not match the reduced dynamics of the hidden cases" + (f": {message}" if message else ""))
    return 0.0


def _reduced_symbols_message(answer, name):
    """Theta and its derivatives replace theta and theta_d in alpha, beta, gamma: say so clearly."""
    if isinstance(answer, sp.Basic):
        used = {str(s) for s in answer.free_symbols}
        left = sorted(used & {"theta", "theta_d", "phi_d", "theta_dd", "phi"})
        if left:
            raise AnswerError(f"{name} must be written on the constraint, in Theta, Theta_1, Theta_2 and the curve "
                              f"data; it still contains {', '.join(left)}")


@item("a4", "alpha", 1, REDUCED_NAMES)
def check_alpha(alpha):
    _reduced_symbols_message(alpha, "alpha")
    return _reduced_item("alpha", 0, alpha)


@item("a4", "beta", 1, REDUCED_NAMES)
def check_beta(beta):
    _reduced_symbols_message(beta, "beta")
    return _reduced_item("beta", 1, beta)


@item("a4", "gamma", 1, REDUCED_NAMES)
def check_gamma(gamma):
    _reduced_symbols_message(gamma, "gamma")
    return _reduced_item("gamma", 2, gamma)


#: (case, phi_min, phi_max) for the zeros of alpha: two singular constraints and a regular one.
ZERO_CASES = (("icra2015_singular", 0.0, 2 * math.pi), ("icra2015_regular", 0.0, math.pi), ("rig_singular", 0.0, math.pi))


def _zeros_of(function, key, phi_min, phi_max):
    (alpha, _, _), _ = ref.reduced_functions(key)
    zeros = function(alpha, phi_min, phi_max)
    try:
        zeros = np.sort(np.asarray(zeros, dtype=float).ravel())
    except (TypeError, ValueError):
        raise AnswerError("alpha_zeros must return a list or array of numbers (the phi where alpha = 0)") from None
    return zeros


def _same_zeros(a, b):
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=0, atol=1e-7))


@item("a4", "alpha_zeros", 1, REDUCED_NAMES)
def check_alpha_zeros(alpha_zeros):
    if not callable(alpha_zeros):
        raise AnswerError(f"alpha_zeros must be a function of (alpha, phi_min, phi_max), got a {type(alpha_zeros).__name__}")
    answers = [_zeros_of(alpha_zeros, *case) for case in ZERO_CASES]
    expected = [ref.reduced_functions(key)[1].alpha_zeros(lo, hi) for key, lo, hi in ZERO_CASES]
    wrong = [k for k, (a, e) in enumerate(zip(answers, expected)) if not _same_zeros(a, e)]
    if not wrong:
        print(f"✓ alpha_zeros finds the zeros of alpha on {len(ZERO_CASES)} hidden servo constraints")
        return 1.0
    message = _first_matching_mistake("a4", "alpha_zeros", lambda m: all(
        _same_zeros(a, _zeros_of(m.produce(None, None), *case)) for a, case in zip(answers, ZERO_CASES)))
    counts = [f"{len(answers[k])} instead of {len(expected[k])}" for k in wrong if len(answers[k]) != len(expected[k])]
    print(f"✗ alpha_zeros is wrong on {len(wrong)} of {len(ZERO_CASES)} hidden servo constraints"
          + (f" (number of zeros: {', '.join(counts)})" if counts else "") + (f": {message}" if message else ""))
    return 0.0


#: (case, phi0, phi_d0, t_final) of the reduced-dynamics solutions.
MOTION_CASES = (("icra2015_level", 0.2, 1.6, 1.5), ("rig_fourier", 0.0, 2.0, 1.0))


def _final_state(function, key, phi0, phi_d0, t_final):
    (alpha, beta, gamma), _ = ref.reduced_functions(key)
    state = function(alpha, beta, gamma, phi0, phi_d0, t_final)
    try:
        state = np.asarray(state, dtype=float).ravel()
    except (TypeError, ValueError):
        raise AnswerError("integrate_reduced must return the pair (phi, phi_d) at t_final") from None
    if state.shape != (2,):
        raise AnswerError(f"integrate_reduced must return the pair (phi, phi_d) at t_final, got {state.size} numbers")
    return state


@item("a4", "integrate_reduced", 1, REDUCED_NAMES)
def check_integrate_reduced(integrate_reduced):
    if not callable(integrate_reduced):
        raise AnswerError("integrate_reduced must be a function of (alpha, beta, gamma, phi0, phi_d0, t_final)")
    answers = [_final_state(integrate_reduced, *case) for case in MOTION_CASES]
    expected = []
    for key, phi0, phi_d0, t_final in MOTION_CASES:
        _, reduced = ref.reduced_functions(key)
        expected.append(reduced.integrate(phi0, phi_d0, t_final).y[:, -1])
    if all(np.allclose(a, e, rtol=1e-6, atol=1e-8) for a, e in zip(answers, expected)):
        print(f"✓ integrate_reduced follows the reduced dynamics of {len(MOTION_CASES)} hidden servo constraints")
        return 1.0
    message = _first_matching_mistake("a4", "integrate_reduced", lambda m: all(
        np.allclose(a, _final_state(m.produce(None, None), *case), rtol=1e-6, atol=1e-8)
        for a, case in zip(answers, MOTION_CASES)))
    print("✗ integrate_reduced does not reproduce the hidden solutions" + (f": {message}" if message else ""))
    return 0.0


#: (case, phi0, phi_d0, t_final) along which I must be constant, and random (phi, phi_d) for the values.
INTEGRAL_CASES = (("icra2015_level", 0.2, 1.6, 1.2), ("rig_fourier", 0.0, 2.0, 0.8))


def _integral_values(function, key, phi0, phi_d0, t_final):
    (alpha, beta, gamma), reduced = ref.reduced_functions(key)
    path = reduced.integrate(phi0, phi_d0, t_final, t_eval=np.linspace(0.0, t_final, 4))
    rng = np.random.default_rng(20150526)
    random_phi = phi0 + rng.uniform(0.1, 2.0, 3)
    random_phi_d = rng.uniform(0.5, 3.0, 3)

    def integral(phi, phi_d):
        value = function(alpha, beta, gamma, phi0, float(phi), float(phi_d))
        return float(np.asarray(value, dtype=float).reshape(()))

    along = np.array([integral(a, b) for a, b in zip(*path.y)])
    at_random = np.array([integral(a, b) for a, b in zip(random_phi, random_phi_d)])
    return along, at_random, reduced.integral_of_motion(random_phi, random_phi_d, phi0)


@item("a4", "integral_of_motion", 2, REDUCED_NAMES)
def check_integral_of_motion(integral_of_motion):
    if not callable(integral_of_motion):
        raise AnswerError("integral_of_motion must be a function of (alpha, beta, gamma, phi0, phi, phi_d)")
    results = [_integral_values(integral_of_motion, *case) for case in INTEGRAL_CASES]
    conserved = all(np.ptp(along) <= 1e-6 * np.max(np.abs(along)) for along, _, _ in results)
    agrees = all(np.allclose(mine, library, rtol=1e-6) for _, mine, library in results)
    if conserved and agrees:
        print("✓ integral_of_motion is conserved along the hidden solutions and has the right values")
        return 1.0
    message = _first_matching_mistake("a4", "integral_of_motion", lambda m: all(
        np.allclose(mine, _integral_values(m.produce(None, None), *case)[1], rtol=1e-6)
        for (_, mine, _), case in zip(results, INTEGRAL_CASES)))
    print("✗ integral_of_motion " + ("is not constant along a solution of the reduced dynamics" if not conserved
                                     else "is conserved but does not equal phi_d^2 at phi0 as asked")
          + (f": {message}" if message else ""))
    return 0.5 if conserved else 0.0


# -- assignment 5: motion planning, judged by the library on the student's choice ----------
#: Items that grade another notebook variable than their own name (several items judge one answer).
ANSWER_OF = {name: "servo_choice" for name in ("alpha_margin", "closure", "normal_force_margin", "friction_margin",
                                               "torque_margin")}
PLANNER_NAMES = ("plan_orbit", "plan_cli")
#: The requirements of assignment 5 (the defaults of butterfly_edu.planning.PlanRequirements).
MIN_ALPHA_RATIO, MIN_NORMAL_FORCE_RATIO, MAX_FRICTION_USAGE = 0.1, 0.2, 0.7
ALPHA_MESSAGE = "alpha comes too close to zero on the orbit (the reduced dynamics are nearly singular)"
CLOSURE_MESSAGE = "the planned motion is not a closed one-directional orbit"
NORMAL_FORCE_MESSAGE = "the frame does not press the ball hard enough: F_n falls below 0.2 m g on the orbit"
FRICTION_MESSAGE = "the ball would slip: |F_t| exceeds 0.7 mu_eff F_n somewhere on the orbit"
TORQUE_MESSAGE = "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"


def _choice(servo_choice):
    """``(family, parameters, mean_speed)`` of a valid choice, or :class:`AnswerError`."""
    from butterfly_edu.planning import FAMILIES

    if not isinstance(servo_choice, dict):
        raise AnswerError(f"servo_choice must be a dict with family, parameters and mean_speed, got a "
                          f"{type(servo_choice).__name__}")
    missing = [k for k in ("family", "parameters", "mean_speed") if k not in servo_choice]
    if missing:
        raise AnswerError(f"servo_choice misses {', '.join(missing)}")
    family = servo_choice["family"]
    if family not in FAMILIES:
        raise AnswerError(f"servo_choice['family'] is {family!r}; choose one of {sorted(FAMILIES)}")
    try:
        parameters = tuple(float(v) for v in np.atleast_1d(np.asarray(servo_choice["parameters"], dtype=float)))
        speed = float(servo_choice["mean_speed"])
    except (TypeError, ValueError):
        raise AnswerError("servo_choice['parameters'] must be numbers and servo_choice['mean_speed'] a number") from None
    if not parameters or not all(math.isfinite(v) for v in parameters + (speed,)) or not speed > 0:
        raise AnswerError("the parameters must be finite numbers and the mean speed a positive number (rad/s)")
    return family, parameters, speed


_ORBITS = {}


def _planned_orbit(servo_choice):
    """The library's periodic orbit of the choice (cached), or the library's reason why there is none."""
    from butterfly_edu.planning import FAMILIES, NoPeriodicOrbitError, periodic_orbit

    key = _choice(servo_choice)
    if key not in _ORBITS:
        family, parameters, speed = key
        robot = ref.planning_robot()
        try:
            _ORBITS[key] = (periodic_orbit(robot, FAMILIES[family](robot, parameters), mean_speed=speed), None)
        except (NoPeriodicOrbitError, ValueError) as error:
            _ORBITS[key] = (None, str(error))
    return _ORBITS[key]


def _margin_item(servo_choice, name, passes, message, describe):
    orbit, error = _planned_orbit(servo_choice)
    if orbit is None:
        if name == "alpha_margin" and "alpha" in error:
            print(f"✗ {ALPHA_MESSAGE}: {error}")
        else:
            print(f"✗ no periodic orbit to check {name} on: {error}")
        return 0.0
    if passes(orbit):
        print(f"✓ {name}: {describe(orbit)}")
        return 1.0
    print(f"✗ {message} ({describe(orbit)})")
    return 0.0


@item("a5", "alpha_margin", 1, PLANNER_NAMES, anywhere=True)
def check_alpha_margin(servo_choice):
    return _margin_item(servo_choice, "alpha_margin", lambda o: o.margins["min_abs_alpha_ratio"] >= MIN_ALPHA_RATIO,
                        ALPHA_MESSAGE, lambda o: f"min |alpha| / max |alpha| = {o.margins['min_abs_alpha_ratio']:.3f}, "
                        f"at least {MIN_ALPHA_RATIO} required")


@item("a5", "closure", 1, PLANNER_NAMES, anywhere=True)
def check_closure(servo_choice):
    return _margin_item(servo_choice, "closure", lambda o: o.closure_error <= 1e-6 and float(np.min(o.phi_d)) > 0,
                        CLOSURE_MESSAGE, lambda o: f"relative closure error {o.closure_error:.1e}, "
                        f"min phi_d = {float(np.min(o.phi_d)):.3f} rad/s")


@item("a5", "normal_force_margin", 1, PLANNER_NAMES, anywhere=True)
def check_normal_force_margin(servo_choice):
    return _margin_item(servo_choice, "normal_force_margin",
                        lambda o: o.margins["min_normal_force_ratio"] >= MIN_NORMAL_FORCE_RATIO, NORMAL_FORCE_MESSAGE,
                        lambda o: f"min F_n = {o.margins['min_normal_force_ratio']:.3f} m g at phi = "
                        f"{o.margins['min_normal_force_at']:.3f} rad")


@item("a5", "friction_margin", 1, PLANNER_NAMES, anywhere=True)
def check_friction_margin(servo_choice):
    return _margin_item(servo_choice, "friction_margin",
                        lambda o: o.margins["max_friction_usage"] <= MAX_FRICTION_USAGE, FRICTION_MESSAGE,
                        lambda o: f"max |F_t| / (mu_eff F_n) = {o.margins['max_friction_usage']:.3f} at phi = "
                        f"{o.margins['max_friction_usage_at']:.3f} rad")


@item("a5", "torque_margin", 1, PLANNER_NAMES, anywhere=True)
def check_torque_margin(servo_choice):
    return _margin_item(servo_choice, "torque_margin", lambda o: o.margins["max_torque"] <= o.margins["torque_limit"],
                        TORQUE_MESSAGE, lambda o: f"max |u| = {o.margins['max_torque']:.4f} N m, limit "
                        f"{o.margins['torque_limit']:.3f} N m")



# -- assignment 6: lab preparation (checks in lab.py) ------------------------------------
from . import lab  # noqa: E402 - registered here so that grade() finds them

for _name in ("transverse_coordinates", "convergence", "robustness", "solution_file"):
    _check = getattr(lab, f"check_{_name}")
    _check.assignment, _check.item = "a6", _name
    POINTS[("a6", _name)] = _check.points
    globals()[f"check_{_name}"] = _check
ANSWER_OF.update(lab.ANSWER_OF)
FILE_ANSWERS = lab.FILE_ANSWERS


def grade(name, namespace):
    """The hidden test of item ``name``: look it up in the notebook's globals and check it.

    Looking the answer up here (not ``check_x(x)`` in the cell) turns a missing
    answer into a message instead of a NameError whose traceback would print
    the hidden test's source in the feedback.
    """
    check = globals()[f"check_{name}"]
    answer = ANSWER_OF.get(name, name)
    if answer not in namespace:
        print(f"✗ not implemented yet: {answer} is not defined")
        return 0.0
    return check(namespace[answer])


def checks_of(assignment):
    """``{item: check}`` of one assignment."""
    return {c.item: c for c in globals().values() if callable(c) and getattr(c, "assignment", None) == assignment}
