"""The catalogued mistakes of assignment 3 (Lagrange equations, constraints and forces, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

from checks.mistakes import Mistake, _set_entries


CATALOGUE = (
    Mistake("a3.christoffel_transposed", "C", lambda right, S: right.T,
            "C is transposed: with C_kj (row k, column j), C q_dot must give the Coriolis terms of equation k"),
    Mistake("a3.christoffel_missing_half", "C", lambda right, S: 2 * right,
            "C is twice too large: the Christoffel symbols carry a factor 1/2"),
    Mistake("a3.normal_force_inward", "F_n", lambda right, S: -right,
            "F_n has the wrong sign: it is positive when the frame pushes the ball outwards (negative here at rest)"),
    Mistake("a3.normal_force_theta_dd_squared", "F_n",
            lambda right, S: right.subs(S.theta_d**2, S.theta_dd**2),
            "the centripetal term uses the wrong variable: check the squared rate in F_n (a slide typo)"),
    Mistake("a3.tangential_force_slide_denominator", "F_t",
            lambda right, S: right * (S.J_b + S.m * S.R**2) / (1 + S.m * S.R),
            "the denominator of F_t is dimensionally wrong (the slide's typo): check the units of each term"),
    Mistake("a3.missing_spin_coupling_rolling", "M_rolling",
            lambda right, S: _set_entries(right, [(0, 1), (1, 0)], lambda e: e + S.J_b / S.R),
            "the coupling of theta and s misses the ball's spin: rolling without slip (psi = -s/R) couples the spin to s as well"),
    Mistake("a3.missing_spin_inertia_rolling", "M_rolling",
            lambda right, S: _set_entries(right, [(1, 1)], lambda e: e - S.J_b / S.R**2),
            "the inertia of s misses the ball's spin: rolling without slip spins the ball as it moves along s"),
    Mistake("a3.missing_rotation_in_G_rolling", "G_rolling", lambda right, S: right.subs(S.theta, 0),
            "G does not depend on theta: the rotation T(theta) is missing (a slide erratum)"),
    Mistake("a3.plain_friction_coefficient", "mu_eff", lambda right, S: S.mu,
            "this is the friction coefficient of one contact; the two edge contacts push towards the ball centre"),
    Mistake("a3.inverted_friction_ratio", "mu_eff", lambda right, S: S.mu**2 / right,
            "the ratio of the radii is upside down: the two-plate contact makes the planar friction larger"),
    Mistake("a3.feasibility_without_abs", "rolling_is_feasible",
            lambda right, S: (lambda F_n, F_t, mu_eff: bool(F_n > 0 and F_t < mu_eff * F_n)),
            "a large negative F_t is accepted: the friction limit bounds the magnitude of F_t"),
)
