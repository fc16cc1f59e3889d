"""The catalogue of common mistakes, as data.

Each :class:`Mistake` names the item it affects, a function that turns the
correct answer into the wrong one, and the message the student sees when the
answer matches it. The checks recognise a mistake by comparing the answer with
``produce(reference)``; the mutation tests submit ``produce(master answer)``
and expect exactly that item to lose its points and show the message.
Messages say what is wrong and where to look, never the correct expression.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import sympy as sp

from . import reference as ref


@dataclass(frozen=True)
class Mistake:
    """One recognised mistake.

    Attributes
    ----------
    id : str
        ``<assignment>.<short name>``.
    item : str
        Name of the graded answer (the notebook variable) it affects.
    produce : callable
        ``produce(right, S)``: the wrong answer from the right one; ``S`` holds
        the reference symbols by name (unused for functions and numbers).
    message : str
    """

    id: str
    item: str
    produce: Callable
    message: str

    @property
    def assignment(self):
        return self.id.split(".")[0]


def _negate_entries(matrix, entries):
    wrong = sp.Matrix(matrix)
    for i, j in entries:
        wrong[i, j] = -wrong[i, j]
    return wrong


def _set_entries(matrix, entries, value):
    wrong = sp.Matrix(matrix)
    for i, j in entries:
        wrong[i, j] = value(wrong[i, j])
    return wrong


def _with_component(right, index, wrong):
    """A transverse-coordinates function whose component ``index`` is ``wrong(x, xi, y, y_d)``."""

    def transverse_coordinates(*x):
        values = [float(v) for v in right(*x)]
        values[index] = wrong(x, *values)
        return tuple(values)

    return transverse_coordinates


def _other_orbit_file(path):
    """A copy of a solution file whose orbit is another one (the same constraint, at 1.2 rad/s)."""
    import json
    from pathlib import Path

    data = json.loads(Path(path).read_text())
    data["orbit"]["period"] *= 1.25
    data["orbit"]["mean_speed"] /= 1.25
    wrong = path + ".other-orbit.json"
    with open(wrong, "w") as handle:
        handle.write(json.dumps(data))
    return wrong


def _grid_sign_changes(alpha, phi_min, phi_max, samples=400):
    """Wrong on purpose: the grid points where alpha changes sign, not refined."""
    import numpy as np

    grid = np.linspace(phi_min, phi_max, samples)
    values = np.asarray(alpha(grid))
    return grid[np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)]


def _integrate_wrong(alpha, beta, gamma, phi0, phi_d0, t_final):
    """Wrong on purpose: phi_dd = -(beta phi_d + gamma)/alpha."""
    from scipy.integrate import solve_ivp

    solution = solve_ivp(lambda t, x: [x[1], -(beta(x[0]) * x[1] + gamma(x[0])) / alpha(x[0])], (0.0, t_final),
                         [phi0, phi_d0], method="DOP853", rtol=1e-10, atol=1e-12)
    return float(solution.y[0, -1]), float(solution.y[1, -1])


def _integral_wrong(alpha, beta, gamma, phi0, phi, phi_d, sign=1.0, source=True):
    """Wrong on purpose: the integral of motion with a flipped exponent or without the gamma term."""
    import numpy as np
    from scipy.interpolate import CubicSpline

    grid = np.linspace(min(phi0, phi), max(phi0, phi) + 1e-9, 2001)
    growth = CubicSpline(grid, sign * 2 * beta(grid) / alpha(grid)).antiderivative()
    total = phi_d**2 * np.exp(growth(phi) - growth(phi0))
    if source:
        gravity = CubicSpline(grid, 2 * gamma(grid) / alpha(grid) * np.exp(growth(grid) - growth(phi0))).antiderivative()
        total += gravity(phi) - gravity(phi0)
    return float(total)


def _function(transform):
    """Wrap a transformation of a correct function's output as a mistake producer."""
    return lambda right, S: (lambda *args: transform(right, *args))


CATALOGUE = (
    # -- assignment 1 --------------------------------------------------------------
    Mistake("a1.ball_only_dof", "degrees_of_freedom", lambda right, S: (right[0] - 1, right[1]),
            "the free system's count leaves out one body: count the coordinates of every moving part"),
    Mistake("a1.constraints_not_removed", "degrees_of_freedom", lambda right, S: (right[0], right[0]),
            "the rolling model's count ignores the constraints: each holonomic constraint removes one coordinate"),
    Mistake("a1.unnormalised_tangent", "unit_tangent", _function(lambda f, d, p: d.diff(p)),
            "the tangent is not of unit length: divide by the speed |d delta/dp|"),
    Mistake("a1.inward_normal", "outward_normal", _function(lambda f, d, p: -f(d, p)),
            "the normal points into the frame: the outward normal turns the tangent by +90 degrees with J"),
    Mistake("a1.unnormalised_normal", "outward_normal", _function(lambda f, d, p: ref.J * d.diff(p)),
            "the normal is not of unit length: rotate the unit tangent, not d delta/dp"),
    Mistake("a1.curvature_sign", "signed_curvature", _function(lambda f, d, p: -f(d, p)),
            "the curvature has the opposite sign: with dt/ds = -kappa n_out a convex arc must give kappa > 0"),
    Mistake("a1.unsigned_curvature", "signed_curvature", _function(lambda f, d, p: sp.Abs(f(d, p))),
            "the curvature is never negative: the butterfly's waist is concave, so the signed curvature changes sign"),
    Mistake("a1.curvature_per_parameter", "signed_curvature",
            _function(lambda f, d, p: f(d, p) * sp.sqrt(d.diff(p).dot(d.diff(p)))),
            "this is the rate of turn per unit of p, not per unit of arc length: divide by the speed once more"),
    Mistake("a1.inward_offset", "ball_centre", _function(lambda f, d, p, R: 2 * d - f(d, p, R)),
            "the ball centre is offset to the wrong side of the edge: the ball sits outside the frame"),
    Mistake("a1.edge_arc_length", "centre_speed",
            _function(lambda f, d, p, R: sp.sqrt(d.diff(p).dot(d.diff(p)))),
            "this is the arc-length element of the edge, not of the ball-centre curve rho"),
    Mistake("a1.missing_rotation", "ball_position",
            _function(lambda f, d, p, R, theta, w: f(d, p, R, 0, w)),
            "the position is in frame coordinates: the frame has turned by theta"),
    Mistake("a1.inverse_rotation", "ball_position",
            _function(lambda f, d, p, R, theta, w: f(d, p, R, -theta, w)),
            "the frame is turned the wrong way: T(theta) maps frame to world coordinates, counter-clockwise positive"),
    Mistake("a1.edge_length", "centre_curve_length", lambda right, S: ref.icra2015_lengths()["edge"],
            "this is the length of the edge; s is the arc length of the ball-centre curve"),
    Mistake("a1.ball_radius_for_rolling_radius", "centre_curve_length",
            lambda right, S: ref.icra2015_lengths()["ball_radius"],
            "the offset uses the ball's own radius: on two plates the centre runs at the rolling radius"),
    # -- assignment 2 --------------------------------------------------------------
    Mistake("a2.missing_half", "K", lambda right, S: 2 * right,
            "K is twice the kinetic energy: each body contributes one half of mass times speed squared"),
    Mistake("a2.missing_frame_inertia", "K", lambda right, S: right - S.J_f * S.theta_d**2 / 2,
            "the kinetic energy of the frame is missing"),
    Mistake("a2.spin_relative_to_frame", "K",
            lambda right, S: right - S.J_b * S.theta_d * S.psi_d - S.J_b * S.theta_d**2 / 2,
            "the ball's spin energy uses its angle relative to the frame; its absolute angular velocity is needed"),
    Mistake("a2.cross_term_sign", "M", lambda right, S: _negate_entries(right, [(0, 1), (1, 0)]),
            "the coupling of theta and s has the wrong sign: check the sign of the theta_d s_d cross term in |r_dot|^2"),
    Mistake("a2.half_mass_matrix", "M", lambda right, S: right / 2,
            "every entry is half as large as it should be: K = 1/2 q_dot^T M q_dot"),
    Mistake("a2.missing_spin_coupling", "M", lambda right, S: _set_entries(right, [(0, 3), (3, 0)], lambda e: 0),
            "theta and psi are not coupled: the ball's absolute angular velocity involves both"),
    Mistake("a2.potential_sign", "U", lambda right, S: -right,
            "U has the wrong sign: gravity points along -y, so U grows with height"),
    Mistake("a2.missing_rotation_in_G", "G", lambda right, S: right.subs(S.theta, 0),
            "G does not depend on theta: the height of the ball depends on how far the frame has turned"),
    # -- assignment 3 --------------------------------------------------------------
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
    # -- assignment 4 --------------------------------------------------------------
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
    # -- assignment 5 (the messages are the checks' own, see items.py) --------------------
    Mistake("a5.too_fast_for_friction", "friction_margin",
            lambda right, S: {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 2.0},
            "the ball would slip: |F_t| exceeds 0.7 mu_eff F_n somewhere on the orbit"),
    Mistake("a5.torque_over_limit", "torque_margin",
            lambda right, S: {"family": "sinusoidal", "parameters": (-0.1,), "mean_speed": 1.5},
            "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"),
    # -- assignment 6 ---------------------------------------------------------------------
    Mistake("a6.xi_from_speeds", "transverse_coordinates",
            lambda right, S: _with_component(right, 0, lambda x, xi, y, y_d: x[3] - math.sqrt(x[3] ** 2 - xi)),
            "xi compares speeds; the orbit is described by phi_d squared, Y*(phi)"),
    Mistake("a6.y_d_without_chain_rule", "transverse_coordinates",
            lambda right, S: _with_component(right, 2, lambda x, xi, y, y_d: x[2] - (x[2] - y_d) / x[3]),
            "y_d misses the chain rule: Theta(phi) changes because phi moves, at the rate phi_d"),
    Mistake("a6.y_sign", "transverse_coordinates",
            lambda right, S: _with_component(right, 1, lambda x, xi, y, y_d: -y),
            "y has the wrong sign: it is the frame angle's excess over the constraint"),
    Mistake("a6.gains_too_high", "robustness", lambda right, S: 20.0 * right,
            "high gains amplify the camera's noise and delay"),
    Mistake("a6.solution_for_another_orbit", "solution_file", lambda right, S: _other_orbit_file(right),
            "the file is for another orbit"),
)

BY_ID = {mistake.id: mistake for mistake in CATALOGUE}


def for_item(assignment, item):
    """The catalogued mistakes of one item."""
    return [m for m in CATALOGUE if m.assignment == assignment and m.item == item]


def mutate(mistake_id, right):
    """The wrong answer of a catalogued mistake (used by the mutation submissions)."""
    return BY_ID[mistake_id].produce(right, ref.symbols())
