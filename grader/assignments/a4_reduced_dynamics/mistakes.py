"""The catalogued mistakes of assignment 4 (reduced dynamics, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

import sympy as sp

from checks.mistakes import (Mistake, _grid_sign_changes, _integral_wrong, _integrate_wrong,
                             _set_entries)


CATALOGUE = (
    Mistake("a4.missing_s_phi", "M_phi",
            lambda right, S: _set_entries(_set_entries(right, [(0, 1), (1, 0)], lambda e: e / S.s_phi), [(1, 1)],
                                          lambda e: e / S.s_phi**2),
            "M_phi is M in (theta, s) unchanged: s_d = s_phi phi_d, so every s-velocity brings a factor s_phi"),
    Mistake("a4.s_phi_not_squared", "M_phi", lambda right, S: _set_entries(right, [(1, 1)], lambda e: e / S.s_phi),
            "the phi-phi entry has the factor s_phi once: it multiplies phi_d twice in K"),
    Mistake("a4.missing_s_phiphi", "C_phi", lambda right, S: right.subs(S.s_phiphi, 0),
            "the terms with s_phiphi are missing: M_phi depends on phi through s_phi too, so d/dphi acts on it"),
    Mistake("a4.christoffel_transposed_phi", "C_phi", lambda right, S: right.T,
            "C_phi is transposed: with C_kj (row k, column j), C q_dot must give the Coriolis terms of equation k"),
    Mistake("a4.missing_rotation_in_G_phi", "G_phi", lambda right, S: right.subs(S.theta, 0),
            "G_phi does not depend on theta: the rotation T(theta) is missing (a slide erratum)"),
    Mistake("a4.spin_sign_in_h", "alpha", lambda right, S: right + 2 * S.s_phi * S.J_b / S.R * S.Theta_1,
            "the ball's spin enters h = m rho x tau - J_b/R with the wrong sign: rolling without slip makes "
            "psi_d = -s_d/R"),
    Mistake("a4.alpha_edge_arc_length", "alpha", lambda right, S: right.subs(S.s_phi, S.s_phi * (1 - S.R * S.kappa)),
            "alpha uses the arc length of the edge; s is the arc length of the ball-centre curve rho"),
    Mistake("a4.beta_without_theta_1_squared", "beta", lambda right, S: right.subs(S.Theta_1, 0),
            "beta misses the centripetal term in Theta'^2: theta_d = Theta' phi_d enters C quadratically"),
    Mistake("a4.gamma_sin_cos_swapped", "gamma", lambda right, S: S.m * S.g * S.s_phi * sp.cos(S.Theta + S.zeta),
            "gamma has cos where sin belongs: gravity drives the ball along the tangent, y^T T(Theta) tau"),
    Mistake("a4.zeros_on_grid", "alpha_zeros",
            lambda right, S: (lambda alpha, phi_min, phi_max: _grid_sign_changes(alpha, phi_min, phi_max)),
            "the zeros are located only to the grid spacing: refine each sign change (bisection or "
            "scipy.optimize.brentq)"),
    Mistake("a4.beta_linear_in_speed", "integrate_reduced",
            lambda right, S: (lambda alpha, beta, gamma, phi0, phi_d0, t_final: _integrate_wrong(
                alpha, beta, gamma, phi0, phi_d0, t_final)),
            "the solution drifts from the reduced dynamics: check that beta multiplies phi_d squared"),
    Mistake("a4.integrating_factor_sign", "integral_of_motion",
            lambda right, S: (lambda alpha, beta, gamma, phi0, phi, phi_d: _integral_wrong(
                alpha, beta, gamma, phi0, phi, phi_d, sign=-1.0)),
            "the integrating factor has the wrong sign in its exponent: differentiate I along "
            "dY/dphi = -2 (beta Y + gamma)/alpha and make it vanish"),
    Mistake("a4.integral_without_source", "integral_of_motion",
            lambda right, S: (lambda alpha, beta, gamma, phi0, phi, phi_d: _integral_wrong(
                alpha, beta, gamma, phi0, phi, phi_d, source=False)),
            "I is not conserved: the gravity term gamma must enter through its own integral"),
)
