"""The hidden checks of assignment 4 (reduced dynamics): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

import math

import numpy as np
import sympy as sp

from checks import reference as ref
from checks.common import _allowed, _first_matching_mistake, _matrix, item
from checks.core import AnswerError, as_expression, rename_to


# -- assignment 4: the rolling model in (theta, phi) and the reduced dynamics --------------
PHI_SYMBOLS = ("theta", "phi", "theta_d", "phi_d", "m", "J_b", "J_f", "R", "g", "rho_t", "rho_n", "zeta", "kappa",
               "kappa_s", "s_phi", "s_phiphi")
#: The library functions that compute the rolling model in (theta, phi) and the reduced dynamics (the rule in
#: the notebook's first cell): calling anything that reaches them, derived from the library's source, costs the item.
REDUCED = ("butterfly_edu.reduced.alpha_beta_gamma", "butterfly_edu.symbolic.rolling_model")


@item("a4", "M_phi", 1.5, computes=REDUCED)
def check_M_phi(M_phi):
    return _matrix("a4", "M_phi", M_phi, ref.rolling_terms_phi().M, _allowed(*PHI_SYMBOLS),
                   "the rolling model has the two coordinates (theta, phi)", symmetric=True)


@item("a4", "C_phi", 3, computes=REDUCED)
def check_C_phi(C_phi):
    return _matrix("a4", "C_phi", C_phi, ref.rolling_terms_phi().C, _allowed(*PHI_SYMBOLS),
                   "the rolling model has the two coordinates (theta, phi)", symmetric=False)


@item("a4", "G_phi", 1, computes=REDUCED)
def check_G_phi(G_phi):
    return _matrix("a4", "G_phi", G_phi, ref.rolling_terms_phi().G, _allowed(*PHI_SYMBOLS),
                   "G has one entry per coordinate of (theta, phi) (a column)", symmetric=False)


#: Hidden (robot, servo constraint) cases of the numeric checks of alpha, beta and gamma.
REDUCED_CASES = ("icra2015_level", "rig_fourier")


def _reduced_values(expression, name):
    """The expression on every hidden case, as one array (the symbols get the library's numbers)."""
    allowed = _allowed(*ref.REDUCED_SYMBOLS)
    expression = rename_to(as_expression(expression, name), allowed, name)
    function = sp.lambdify(allowed, expression, modules=["numpy"], docstring_limit=0)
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


@item("a4", "alpha", 1, computes=REDUCED)
def check_alpha(alpha):
    _reduced_symbols_message(alpha, "alpha")
    return _reduced_item("alpha", 0, alpha)


@item("a4", "beta", 2, computes=REDUCED)
def check_beta(beta):
    _reduced_symbols_message(beta, "beta")
    return _reduced_item("beta", 1, beta)


@item("a4", "gamma", 1, computes=REDUCED)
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


@item("a4", "alpha_zeros", 1.5, computes=REDUCED)
def check_alpha_zeros(alpha_zeros):
    if not callable(alpha_zeros):
        raise AnswerError(f"alpha_zeros must be a function of (alpha, phi_min, phi_max), got a {type(alpha_zeros).__name__}")
    answers = [_zeros_of(alpha_zeros, *case) for case in ZERO_CASES]
    expected = [ref.reference_alpha_zeros(key, lo, hi) for key, lo, hi in ZERO_CASES]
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


#: (case, phi0, phi_d0, t_final) of the reduced-dynamics solutions. The nearly level constraint's coefficients cost
#: the library about 0.7 ms per phi (its Theta follows the curve's tangent), so its horizon is 0.75 s (1.5 s until
#: session 7: half the kernel's work of the item); solve_ivp's default tolerances still miss there by ~3e-3, thousands
#: of times the 1e-6 asked (tests/test_grader_checks.py).
MOTION_CASES = (("icra2015_level", 0.2, 1.6, 0.75), ("rig_fourier", 0.0, 2.0, 1.0))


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


@item("a4", "integrate_reduced", 1.5, computes=REDUCED)
def check_integrate_reduced(integrate_reduced):
    if not callable(integrate_reduced):
        raise AnswerError("integrate_reduced must be a function of (alpha, beta, gamma, phi0, phi_d0, t_final)")
    answers = [_final_state(integrate_reduced, *case) for case in MOTION_CASES]
    expected = [ref.reference_solution(*case, samples=1)[:, -1] for case in MOTION_CASES]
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
#: Significant digits of the states along a solution, hidden inputs of integral_of_motion: a numerical solve's
#: last digits differ between machines (CI: 4e-15 relative), these do not, so the answer spec regenerates the same
#: and the re-check looks up the inputs that the kernel was given. 1e-10 off the solution is far within the 1e-6
#: to which I must be constant.
PATH_DIGITS = 10


def _on_path(key, phi0, phi_d0, t_final):
    """The states ``(phi, phi_d)`` at 4 times along the library's solution, to :data:`PATH_DIGITS` digits."""
    path = ref.reference_solution(key, phi0, phi_d0, t_final, samples=4)
    return np.array([[float(format(v, f".{PATH_DIGITS}g")) for v in row] for row in path])


def _integral_values(function, key, phi0, phi_d0, t_final):
    (alpha, beta, gamma), _ = ref.reduced_functions(key)
    path = _on_path(key, phi0, phi_d0, t_final)
    rng = np.random.default_rng(20150526)
    random_phi = phi0 + rng.uniform(0.1, 2.0, 3)
    random_phi_d = rng.uniform(0.5, 3.0, 3)

    def integral(phi, phi_d):
        value = function(alpha, beta, gamma, phi0, float(phi), float(phi_d))
        return float(np.asarray(value, dtype=float).reshape(()))

    along = np.array([integral(a, b) for a, b in zip(*path)])
    at_random = np.array([integral(a, b) for a, b in zip(random_phi, random_phi_d)])
    return along, at_random, ref.reference_integral(key, random_phi, random_phi_d, phi0)


@item("a4", "integral_of_motion", 3.5, computes=REDUCED)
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
