"""The hidden checks of assignment 3 (Lagrange equations, constraints and forces): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

import math

import numpy as np
import sympy as sp

from checks import reference as ref
from checks.common import (LECTURE_SYMBOLS, _allowed, _first_matching_mistake,
                           _matrix, _scalar, item)
from checks.core import AnswerError, as_expression, equivalent, rename_to

#: The library functions that compute each graded quantity (the rule in the notebook's first cell): calling
#: anything that reaches them, derived from the library's source, costs the item.
CHRISTOFFEL = ("butterfly_edu.symbolic.christoffel_matrix",)
FORCES = ("butterfly_edu.terms.contact_force_terms",)
ROLLING_MODEL = ("butterfly_edu.symbolic.rolling_model", "butterfly_edu.symbolic.polar_rolling_model")
FRICTION = ("butterfly_edu.parameters.RobotParameters.effective_friction",)
FEASIBILITY = ("butterfly_edu.robot.ButterflyRobot.is_feasible", "butterfly_edu.robot.ButterflyRobot.friction_usage")


@item("a3", "C", 3, computes=CHRISTOFFEL)
def check_C(C):
    return _matrix("a3", "C", C, ref.lecture_terms().C, _allowed(*LECTURE_SYMBOLS, "kappa_s"),
                   "q = (theta, s, w, psi) has four coordinates", symmetric=False)


FORCE_SYMBOLS = ("theta", "theta_d", "theta_dd", "s_d", "m", "J_b", "R", "g", "rho_t", "rho_n", "zeta", "kappa")


@item("a3", "F_n", 2, computes=FORCES)
def check_F_n(F_n):
    return _scalar("a3", "F_n", F_n, ref.contact_forces()[0], _allowed(*FORCE_SYMBOLS))


@item("a3", "F_t", 3, computes=FORCES)
def check_F_t(F_t):
    return _scalar("a3", "F_t", F_t, ref.contact_forces()[1], _allowed(*FORCE_SYMBOLS))


ROLLING_SYMBOLS = ("theta", "s", "theta_d", "s_d", "m", "J_b", "J_f", "R", "g", "rho_t", "rho_n", "zeta", "kappa")


@item("a3", "M_rolling", 3, computes=ROLLING_MODEL)
def check_M_rolling(M_rolling):
    return _matrix("a3", "M_rolling", M_rolling, ref.rolling_terms_s().M, _allowed(*ROLLING_SYMBOLS),
                   "the rolling model has the two coordinates (theta, s)", symmetric=True)


@item("a3", "G_rolling", 1, computes=ROLLING_MODEL)
def check_G_rolling(G_rolling):
    return _matrix("a3", "G_rolling", G_rolling, ref.rolling_terms_s().G, _allowed(*ROLLING_SYMBOLS),
                   "G has one entry per coordinate of (theta, s) (a column)", symmetric=False)


@item("a3", "mu_eff", 1, computes=FRICTION)
def check_mu_eff(mu_eff):
    allowed = _allowed("mu", "R_b", "r_f")
    expression = rename_to(as_expression(mu_eff, "mu_eff"), allowed, "mu_eff")
    # Numeric layer against the library's own parameters class, at physical radii (r_f < R_b).
    f = sp.lambdify(allowed, expression, docstring_limit=0)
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


@item("a3", "rolling_is_feasible", 1, computes=FEASIBILITY)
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
