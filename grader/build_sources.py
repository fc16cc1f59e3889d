"""Build the master notebooks of the graded assignments from the cell sources below.

    python grader/build_sources.py            # write grader/source/*/ (masters + course_checks.py), checks/answer_specs/
    python grader/build_sources.py --release  # also regenerate ../exercises with nbgrader, in a temp copy

The cell sources live here so that a change to an assignment is a readable
diff; the generated notebooks are committed next to this script, and
``tests/test_grader_pipeline.py`` fails when either output drifts.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import nbformat

from butterfly_grading.protocol import VISIBLE_CHECKS, hidden_test_block, masters_root, specs_folder

HERE = Path(__file__).resolve().parent

SETUP_SYMBOLS = '''import sympy as sp
from course_checks import expect, require

# the lecture's coordinates q = (theta, s, w, psi), their rates, and the parameters
theta, s, w, psi = sp.symbols("theta s w psi", real=True)
theta_d, s_d, w_d, psi_d = sp.symbols("theta_d s_d w_d psi_d", real=True)
m, J_b, J_f, R, g = sp.symbols("m J_b J_f R g", positive=True)
# Frenet data of the ball-centre curve at s: rho = rho_t tau + rho_n n, tau = (cos zeta, sin zeta)
rho_t, rho_n, zeta, kappa, kappa_s = sp.symbols("rho_t rho_n zeta kappa kappa_s", real=True)
tau = sp.Matrix([sp.cos(zeta), sp.sin(zeta)])
n = sp.Matrix([-sp.sin(zeta), sp.cos(zeta)])      # outward normal, n = J tau
rho = rho_t * tau + rho_n * n
T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])


def d_ds(expr):
    """Derivative along the curve by the Frenet rules: zeta' = -kappa, rho_t' = 1 - kappa rho_n, rho_n' = kappa rho_t."""
    rules = {zeta: -kappa, rho_t: 1 - kappa * rho_n, rho_n: kappa * rho_t, kappa: kappa_s}
    return sp.diff(expr, s) + sum(sp.diff(expr, k) * v for k, v in rules.items())
'''


def md(text):
    return ("markdown", text, None)


def setup(code):
    return ("code", code, {"grade": False, "solution": False, "locked": True, "kind": "setup"})


def solution(grade_id, code):
    return ("code", code, {"grade": False, "solution": True, "locked": False, "grade_id": grade_id})


def written(grade_id, points, text):
    return ("markdown", text, {"grade": True, "solution": True, "locked": False, "grade_id": grade_id,
                               "points": points})


def test(item, points, visible):
    """A graded test cell: a visible shape check, then the hidden check whose value is the score."""
    source = f"{visible}\n{hidden_test_block(item)}"
    return ("code", source, {"grade": True, "solution": False, "locked": True, "grade_id": f"test_{item}",
                             "points": points})


def code_solution(body):
    return f"### BEGIN SOLUTION\n{body}\n### END SOLUTION"


A1 = [
    md("# Assignment 1: generalised coordinates and curve geometry\n\n"
       "Conventions (see the course notes): the edge is `delta(p) = r(p) (sin p, cos p)` in frame coordinates, "
       "p runs clockwise; `t = delta'/|delta'|`; the outward normal is `n = J t` with `J = [[0, -1], [1, 0]]`; "
       "the signed curvature satisfies `dt/ds = -kappa n`, so a convex arc has `kappa > 0`; the ball centre is "
       "`rho = delta + R n` and s is the arc length of rho. Work with sympy only: the library's geometry "
       "module must not be used for the graded answers. The hidden tests call your functions on curves you "
       "have not seen."),
    setup("import math\n\nimport numpy as np\nimport sympy as sp\nfrom course_checks import expect, require, vanishes\n\n"
          "p = sp.Symbol(\"p\", real=True)\ntheta, w = sp.symbols(\"theta w\", real=True)\n"
          "R = sp.Symbol(\"R\", positive=True)\nJ = sp.Matrix([[0, -1], [1, 0]])\n\n"
          "def polar_curve(radius):\n    \"\"\"delta(p) = r(p) (sin p, cos p) for an expression r(p).\"\"\"\n"
          "    return sp.Matrix([radius * sp.sin(p), radius * sp.cos(p)])\n\n"
          "circle = polar_curve(sp.Rational(1, 10))"),
    md("**1.1 (1 point)** How many degrees of freedom has the free system (frame and ball in the plane), and how "
       "many remain for the rolling model? Give the pair `degrees_of_freedom = (free, rolling)`."),
    solution("degrees_of_freedom", code_solution("degrees_of_freedom = (4, 2)")),
    test("degrees_of_freedom", 1, 'require("degrees_of_freedom", globals(), kind="pair")'),
    md("**1.2 (1 + 1 + 2 points)** Write `unit_tangent(delta, p)`, `outward_normal(delta, p)` (2×1 sympy "
       "matrices) and `signed_curvature(delta, p)` (an expression) for any parametrised curve `delta(p)`."),
    solution("curve_frame", code_solution(
        "# each answer is self-contained, so that one item's mistake cannot cost another item's points\n"
        "def unit_tangent(delta, p):\n    velocity = delta.diff(p)\n    return velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def outward_normal(delta, p):\n    velocity = delta.diff(p)\n    return J * velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def signed_curvature(delta, p):\n    velocity, acceleration = delta.diff(p), delta.diff(p, 2)\n"
        "    cross = velocity[0] * acceleration[1] - velocity[1] * acceleration[0]\n"
        "    # p runs clockwise, so a convex arc has a negative cross product\n"
        "    return -cross / sp.sqrt(velocity.dot(velocity)) ** 3")),
    test("unit_tangent", 1, 'require("unit_tangent", globals(), kind="function")\n'
         'expect(lambda: vanishes(unit_tangent(circle, p).dot(unit_tangent(circle, p)) - 1), "the tangent must have unit length")'),
    test("outward_normal", 1, 'require("outward_normal", globals(), kind="function")\n'
         'expect(lambda: vanishes(outward_normal(circle, p).dot(circle) - sp.Rational(1, 10)), "on a circle the outward normal is the outward radial direction")'),
    test("signed_curvature", 2, 'require("signed_curvature", globals(), kind="function")\n'
         'expect(lambda: vanishes(signed_curvature(circle, p) - 10), "a circle of radius 1/10, run clockwise, must have kappa = +10")'),
    md("**1.3 (1 + 2 points)** Write `ball_centre(delta, p, R)`, the offset curve rho, and `centre_speed(delta, p, R)`, "
       "its arc-length element `ds/dp`."),
    solution("offset_curve", code_solution(
        "def _offset(delta, p, distance):\n    velocity = delta.diff(p)\n"
        "    return delta + distance * J * velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def ball_centre(delta, p, R):\n    return _offset(delta, p, R)\n\n\n"
        "def centre_speed(delta, p, R):\n    velocity = _offset(delta, p, R).diff(p)\n"
        "    return sp.sqrt(velocity.dot(velocity))")),
    test("ball_centre", 1, 'require("ball_centre", globals(), kind="function")'),
    test("centre_speed", 2, 'require("centre_speed", globals(), kind="function")\n'
         'expect(lambda: abs(float(centre_speed(circle, p, sp.Rational(1, 100)).subs(p, 0.3)) - 0.11) < 1e-12, '
         '"on a circle of radius 0.1 the centre runs on a circle of radius 0.1 + R")'),
    md("**1.4 (1 point)** Write `ball_position(delta, p, R, theta, w)`: the ball centre in world coordinates, "
       "`r = T(theta)(rho + n w)`."),
    solution("ball_position", code_solution(
        "def ball_position(delta, p, R, theta, w):\n"
        "    T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])\n"
        "    return T * _offset(delta, p, R + w)")),
    test("ball_position", 1, 'require("ball_position", globals(), kind="function")'),
    md("**1.5 (1 point)** The butterfly `r(p) = a - b cos 2p` with `a = 0.1095 m`, `b = 0.0405 m` carries a ball of "
       "radius `R_b = 16.55 mm` on two plates with half-gap `r_f = 12.5 mm`. Compute, numerically, the length "
       "(metres) of one turn of the ball-centre curve, `centre_curve_length`, to at least 7 digits."),
    solution("centre_curve_length", code_solution(
        "from scipy.integrate import quad\n\n"
        "rolling_radius = math.sqrt(16.55e-3**2 - 12.5e-3**2)\n"
        "rho_p = _offset(polar_curve(0.1095 - 0.0405 * sp.cos(2 * p)), p, rolling_radius).diff(p)\n"
        "speed = sp.lambdify(p, sp.sqrt(rho_p.dot(rho_p)))\n"
        "centre_curve_length = quad(speed, 0, 2 * math.pi, limit=200, epsabs=1e-13, epsrel=1e-13)[0]")),
    test("centre_curve_length", 1, 'require("centre_curve_length", globals(), kind="number")\n'
         'expect(lambda: 0.3 < centre_curve_length < 1.0, "one turn of a frame ~0.2 m across is a few tenths of a metre")'),
]

A2 = [
    md("# Assignment 2: energies\n\nCoordinates `q = (theta, s, w, psi)`; the ball centre is "
       "`r = T(theta)(rho(s) + n(s) w)`; the ball's spin angle relative to the frame is psi; the ball has mass m "
       "and inertia `J_b`, the frame `J_f`; gravity is `(0, -g)`. The curve enters through its Frenet data at s "
       "(below); use `d_ds` to differentiate along the curve. Derive the answers yourself; the library's "
       "symbolic module must not be used."),
    setup(SETUP_SYMBOLS),
    md("**2.1 (2 points)** The kinetic energy `K` of ball and frame."),
    solution("K", code_solution(
        "q, q_d = (theta, s, w, psi), (theta_d, s_d, w_d, psi_d)\n"
        "position = T * (rho + n * w)\n"
        "def time_derivative(expr):\n"
        "    return expr.diff(theta) * theta_d + d_ds(expr) * s_d + expr.diff(w) * w_d + expr.diff(psi) * psi_d\n"
        "velocity = position.applyfunc(time_derivative)\n"
        "_kinetic = sp.expand(m / 2 * velocity.dot(velocity) + J_b / 2 * (theta_d + psi_d) ** 2 + J_f / 2 * theta_d**2)\n"
        "K = _kinetic  # later items use _kinetic, so each item is graded on its own")),
    test("K", 2, 'require("K", globals(), kind="expression")'),
    md("**2.2 (5 points, 0.5 per distinct entry)** The inertia matrix `M` (4×4), with `K = 1/2 q_dot^T M q_dot`."),
    solution("M", code_solution("M = sp.Matrix(4, 4, lambda i, j: sp.diff(_kinetic, q_d[i], q_d[j]))")),
    test("M", 5, 'require("M", globals(), kind="matrix", shape=(4, 4))'),
    md("**2.3 (1 point)** The potential energy `U`, zero at the motor axis."),
    solution("U", code_solution("_potential = m * g * position[1]\nU = _potential")),
    test("U", 1, 'require("U", globals(), kind="expression")'),
    md("**2.4 (2 points, 0.5 per entry)** The gravity vector `G = dU/dq` as a 4×1 column."),
    solution("G", code_solution("G = sp.Matrix([_potential.diff(theta), d_ds(_potential), _potential.diff(w), _potential.diff(psi)])")),
    test("G", 2, 'require("G", globals(), kind="matrix", shape=(4, 1))'),
]

A3 = [
    md("# Assignment 3: Lagrange equations, constraints and forces\n\nSame symbols as assignment 2 (the "
       "curvature's derivative `kappa_s` may appear). Derive everything yourself; the library's symbolic and "
       "robot modules must not be used for the graded answers."),
    setup(SETUP_SYMBOLS + '''
theta_dd = sp.Symbol("theta_dd", real=True)
mu, R_b, r_f = sp.symbols("mu R_b r_f", positive=True)
q, q_d = (theta, s, w, psi), (theta_d, s_d, w_d, psi_d)
# the free model's inertia matrix (the answer of assignment 2)
M = sp.Matrix([
    [J_b + J_f + m * (rho_t**2 + (rho_n + w) ** 2), -m * (rho_n + w) * (1 + kappa * w), m * rho_t, J_b],
    [-m * (rho_n + w) * (1 + kappa * w), m * (1 + kappa * w) ** 2, 0, 0],
    [m * rho_t, 0, m, 0],
    [J_b, 0, 0, J_b],
])

def d_dq(expr, coordinate):
    return d_ds(expr) if coordinate == s else sp.diff(expr, coordinate)'''),
    md("**3.1 (4 points, 0.25 per entry)** The matrix `C(q, q_dot)` from the Christoffel symbols, so that the "
       "Lagrange equations read `M q_dd + C q_dot + G = f`."),
    solution("C", code_solution(
        "dM = [M.applyfunc(lambda e, x=x: d_dq(e, x)) for x in q]\n"
        "C = sp.Matrix(4, 4, lambda k, j: sum(sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * q_d[i]\n"
        "                                      for i in range(4)))")),
    test("C", 4, 'require("C", globals(), kind="matrix", shape=(4, 4))'),
    md("**3.2 (2 points)** With the contact `w = 0` held by the multiplier `F_n` (positive when the frame pushes the "
       "ball outwards), write `F_n` in terms of `theta, theta_d, theta_dd, s_d` and the curve data (exact, "
       "no approximation of `theta_dd`)."),
    solution("F_n", code_solution(
        "# normal component of m r_dd + m g y, with w = 0\n"
        "F_n = m * (rho_t * theta_dd - rho_n * theta_d**2 + 2 * theta_d * s_d - kappa * s_d**2 + g * sp.cos(theta + zeta))")),
    test("F_n", 2, 'require("F_n", globals(), kind="expression")'),
    md("**3.3 (2 points)** No slip is the holonomic constraint `psi = -s/R`; its multiplier gives the tangential force "
       "`F_t` (along increasing s). Write `F_t` in the same variables."),
    solution("F_t", code_solution(
        "F_t = J_b * m * ((R - rho_n) * theta_dd - rho_t * theta_d**2 + g * sp.sin(theta + zeta)) / (J_b + m * R**2)")),
    test("F_t", 2, 'require("F_t", globals(), kind="expression")'),
    md("**3.4 (3 + 2 points)** The 2-DOF rolling model in `(theta, s)`: its inertia matrix `M_rolling` (2×2) and "
       "gravity vector `G_rolling` (2×1)."),
    solution("rolling_model", code_solution(
        "# substitute w = 0, psi = -s/R into the free model: q = Q (theta, s), Q the Jacobian\n"
        "Q = sp.Matrix([[1, 0], [0, 1], [0, 0], [0, -1 / R]])\n"
        "M_rolling = (Q.T * M * Q).subs(w, 0)\n"
        "U_rolling = m * g * (T * rho)[1]\n"
        "G_rolling = sp.Matrix([U_rolling.diff(theta), d_ds(U_rolling)])")),
    test("M_rolling", 3, 'require("M_rolling", globals(), kind="matrix", shape=(2, 2))'),
    test("G_rolling", 2, 'require("G_rolling", globals(), kind="matrix", shape=(2, 1))'),
    md("**3.5 (1 + 1 points)** The ball of radius `R_b` rests on two plates with half-gap `r_f`. Give the planar model's "
       "effective friction coefficient `mu_eff` in `mu, R_b, r_f`, and write `rolling_is_feasible(F_n, F_t, mu_eff)` "
       "(numbers in, `True`/`False` out)."),
    solution("feasibility", code_solution(
        "mu_eff = mu * R_b / sp.sqrt(R_b**2 - r_f**2)\n\n\n"
        "def rolling_is_feasible(F_n, F_t, mu_eff):\n    return bool(F_n > 0 and abs(F_t) < mu_eff * F_n)")),
    test("mu_eff", 1, 'require("mu_eff", globals(), kind="expression")'),
    test("rolling_is_feasible", 1, 'require("rolling_is_feasible", globals(), kind="function")\n'
         'expect(lambda: rolling_is_feasible(0.03, 0.0, 0.5) and not rolling_is_feasible(-0.03, 0.0, 0.5), "a resting ball on a pushing frame rolls; a pulling frame cannot hold it")'),
]

SETUP_PHI = '''import numpy as np
import sympy as sp
from scipy.integrate import quad, solve_ivp
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq
from course_checks import expect, require, vanishes

# the rolling model's coordinates q = (theta, phi), their rates, and the parameters
theta, phi, theta_d, phi_d = sp.symbols("theta phi theta_d phi_d", real=True)
m, J_b, J_f, R, g = sp.symbols("m J_b J_f R g", positive=True)
# Frenet data of the ball-centre curve at the ball's position; s_phi = ds/dphi, s_phiphi = d^2 s/dphi^2
rho_t, rho_n, zeta, kappa, kappa_s = sp.symbols("rho_t rho_n zeta kappa kappa_s", real=True)
s_phi, s_phiphi, s_phiphiphi = sp.symbols("s_phi s_phiphi s_phiphiphi", real=True)
tau = sp.Matrix([sp.cos(zeta), sp.sin(zeta)])
n = sp.Matrix([-sp.sin(zeta), sp.cos(zeta)])      # outward normal, n = J tau
rho = rho_t * tau + rho_n * n
T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])
# a servo constraint theta = Theta(phi): its value and first two derivatives at phi
Theta, Theta_1, Theta_2 = sp.symbols("Theta Theta_1 Theta_2", real=True)


def d_dphi(expr):
    """Derivative along the curve with respect to phi: d/dphi = s_phi d/ds on the Frenet data."""
    along_s = {zeta: -kappa, rho_t: 1 - kappa * rho_n, rho_n: kappa * rho_t, kappa: kappa_s}
    chain = {s_phi: s_phiphi, s_phiphi: s_phiphiphi}
    return (sp.diff(expr, phi) + s_phi * sum(sp.diff(expr, k) * v for k, v in along_s.items())
            + sum(sp.diff(expr, k) * v for k, v in chain.items()))


# the rolling model in (theta, s) (the answer of assignment 3)
M_s = sp.Matrix([[J_b + J_f + m * (rho_t**2 + rho_n**2), -(m * rho_n + J_b / R)],
                 [-(m * rho_n + J_b / R), m + J_b / R**2]])
U_s = m * g * (T * rho)[1]
'''

A4 = [
    md("# Assignment 4: reparametrization and reduced dynamics\n\n"
       "The camera measures phi, the polar angle of the ball centre in frame coordinates, not the arc length s. "
       "Along the ball-centre curve `s = s(phi)`, with `s_phi = ds/dphi` and `s_phiphi`; `d_dphi` differentiates "
       "the Frenet data by the chain rule. A servo constraint `theta = Theta(phi)` reduces the rolling model to "
       "`alpha(phi) phi_dd + beta(phi) phi_d^2 + gamma(phi) = 0`. Derive everything yourself: the library "
       "(`butterfly_edu`) must not be used for the graded answers. The hidden tests evaluate your alpha, beta and "
       "gamma on a robot and servo constraints you have not seen, and call your functions on them."),
    setup(SETUP_PHI),
    md("**4.1 (3 points, 1 per distinct entry)** The inertia matrix `M_phi` of the rolling model in "
       "`q = (theta, phi)`, with `K = 1/2 q_dot^T M_phi q_dot`."),
    solution("M_phi", code_solution(
        "# s_d = s_phi phi_d: q_dot in (theta, s) is Q (theta_d, phi_d)\n"
        "Q = sp.diag(1, s_phi)\n_inertia = Q.T * M_s * Q\nM_phi = _inertia")),
    test("M_phi", 3, 'require("M_phi", globals(), kind="matrix", shape=(2, 2))\n'
         'expect(lambda: vanishes(M_phi - M_phi.T), "an inertia matrix is symmetric")'),
    md("**4.2 (4 points, 1 per entry)** The matrix `C_phi(q, q_dot)` from the Christoffel symbols, so that "
       "`M_phi q_dd + C_phi q_dot + G_phi = (u, 0)`. Remember that `M_phi` depends on phi also through `s_phi`."),
    solution("C_phi", code_solution(
        "q, q_d = (theta, phi), (theta_d, phi_d)\n\n\n"
        "def d_dq(expr, coordinate):\n    return d_dphi(expr) if coordinate == phi else sp.diff(expr, coordinate)\n\n\n"
        "_dM = [_inertia.applyfunc(lambda e, x=x: d_dq(e, x)) for x in q]\n"
        "_christoffel = sp.Matrix(2, 2, lambda k, j: sum(sp.Rational(1, 2) * (_dM[i][k, j] + _dM[j][k, i] - _dM[k][i, j]) * q_d[i]\n"
        "                                                for i in range(2)))\n"
        "C_phi = _christoffel")),
    test("C_phi", 4, 'require("C_phi", globals(), kind="matrix", shape=(2, 2))'),
    md("**4.3 (2 points, 1 per entry)** The gravity vector `G_phi = dU/dq` as a 2×1 column."),
    solution("G_phi", code_solution("_gravity = sp.Matrix([U_s.diff(theta), d_dphi(U_s)])\nG_phi = _gravity")),
    test("G_phi", 2, 'require("G_phi", globals(), kind="matrix", shape=(2, 1))'),
    md("**4.4 (1 + 1 + 1 points)** Substitute `theta = Theta(phi)`, `theta_d = Theta_1 phi_d`, "
       "`theta_dd = Theta_1 phi_dd + Theta_2 phi_d^2` into the unactuated (second) row and write `alpha`, `beta` and "
       "`gamma` in `Theta, Theta_1, Theta_2` and the curve data (no theta, theta_d or phi_d left)."),
    solution("reduced", code_solution(
        "on_constraint = {theta_d: Theta_1 * phi_d}\n"
        "alpha = sp.expand(_inertia[1, 0] * Theta_1 + _inertia[1, 1])\n"
        "beta = sp.expand((_inertia[1, 0] * Theta_2 * phi_d**2\n"
        "                  + (_christoffel[1, :] * sp.Matrix([Theta_1 * phi_d, phi_d]))[0].subs(on_constraint)) / phi_d**2)\n"
        "gamma = _gravity[1].subs(theta, Theta)")),
    test("alpha", 1, 'require("alpha", globals(), kind="expression")'),
    test("beta", 1, 'require("beta", globals(), kind="expression")'),
    test("gamma", 1, 'require("gamma", globals(), kind="expression")\n'
         'expect(lambda: not gamma.has(theta), "gamma is evaluated on the constraint, theta = Theta")'),
    md("**4.5 (1 point)** Where alpha vanishes the reduced dynamics are singular. Write "
       "`alpha_zeros(alpha, phi_min, phi_max)`: `alpha` is a numpy-vectorised function of phi; return the sorted "
       "phi in `[phi_min, phi_max]` where alpha changes sign, each to at least 7 digits."),
    solution("alpha_zeros", code_solution(
        "def alpha_zeros(alpha, phi_min, phi_max, samples=2000):\n"
        "    grid = np.linspace(phi_min, phi_max, samples)\n    values = alpha(grid)\n"
        "    changes = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)\n"
        "    return np.array([brentq(alpha, grid[i], grid[i + 1], xtol=1e-14) for i in changes])")),
    test("alpha_zeros", 1, 'require("alpha_zeros", globals(), kind="function")\n'
         'expect(lambda: np.allclose(np.sort(np.asarray(alpha_zeros(np.cos, 0.0, 2 * np.pi), dtype=float).ravel()), '
         '[np.pi / 2, 3 * np.pi / 2]), '
         '"cos vanishes at pi/2 and 3 pi/2 on [0, 2 pi]")'),
    md("**4.6 (1 + 2 points)** With alpha, beta, gamma given as functions of phi, write "
       "`integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final)`, the state `(phi, phi_d)` at `t_final` (to "
       "6 digits), and `integral_of_motion(alpha, beta, gamma, phi0, phi, phi_d)`: the quantity conserved along "
       "every solution, normalised so that it equals `phi_d^2` at `phi = phi0`. Hint: with `Y = phi_d^2`, "
       "`dY/dphi = -2 (beta Y + gamma) / alpha` is linear in Y."),
    solution("integrals", code_solution(
        "def integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final):\n"
        "    rhs = lambda t, x: [x[1], -(beta(x[0]) * x[1] ** 2 + gamma(x[0])) / alpha(x[0])]\n"
        "    solution = solve_ivp(rhs, (0.0, t_final), [phi0, phi_d0], method=\"DOP853\", rtol=1e-11, atol=1e-12)\n"
        "    return solution.y[0, -1], solution.y[1, -1]\n\n\n"
        "def integral_of_motion(alpha, beta, gamma, phi0, phi, phi_d, samples=2001):\n"
        "    # I = Y E(phi) + int 2 gamma/alpha E, E = exp(int_phi0^phi 2 beta/alpha): dI/dphi = 0 along solutions\n"
        "    grid = np.linspace(min(phi0, phi), max(phi0, phi) + 1e-9, samples)\n"
        "    exponent = CubicSpline(grid, 2 * beta(grid) / alpha(grid)).antiderivative()\n"
        "    E = lambda x: np.exp(exponent(x) - exponent(phi0))\n"
        "    source = CubicSpline(grid, 2 * gamma(grid) / alpha(grid) * E(grid)).antiderivative()\n"
        "    return phi_d**2 * E(phi) + source(phi) - source(phi0)")),
    test("integrate_reduced", 1, 'require("integrate_reduced", globals(), kind="function")\n'
         '# alpha, beta, gamma are numpy-vectorised, as in the hidden tests: numbers or arrays in, the same out\n'
         'one, zero = (lambda x: np.ones_like(x, dtype=float)), (lambda x: np.zeros_like(x, dtype=float))\n'
         'expect(lambda: np.allclose(np.ravel(integrate_reduced(one, zero, zero, 0.0, 2.0, 1.5)), (3.0, 2.0)), '
         '"without beta and gamma the ball rolls at constant speed")'),
    test("integral_of_motion", 2, 'require("integral_of_motion", globals(), kind="function")\n'
         'one, zero = (lambda x: np.ones_like(x, dtype=float)), (lambda x: np.zeros_like(x, dtype=float))\n'
         'expect(lambda: np.isclose(float(np.ravel(integral_of_motion(one, zero, zero, 0.0, 1.0, 2.0))[0]), 4.0), '
         '"without beta and gamma, I is phi_d squared")'),
]

SETUP_PLANNING = '''import os

import numpy as np
import butterfly_edu as be
from butterfly_edu.planning import (NoPeriodicOrbitError, fourier_constraint, nearly_level_constraint,
                                    periodic_orbit, sinusoidal_constraint)
from course_checks import expect, require

# set by the grader: keep the notebook's own explorations short
GRADING = os.environ.get("BUTTERFLY_EDU_GRADING") == "1"
robot = be.ButterflyRobot.preset("icra2015")
FAMILY = {
    "nearly_level": lambda parameters: nearly_level_constraint(robot, *parameters),  # Theta = atan(c sin 2phi) - zeta
    "sinusoidal": lambda parameters: sinusoidal_constraint(*parameters),            # Theta = phi + c sin 2phi
    "fourier": lambda parameters: fourier_constraint(parameters),                   # phi + sum c_k sin 2k phi
}


def orbit_of(choice):
    """The periodic orbit of a choice {"family", "parameters", "mean_speed"} (raises NoPeriodicOrbitError)."""
    return periodic_orbit(robot, FAMILY[choice["family"]](tuple(choice["parameters"])), mean_speed=choice["mean_speed"])
'''

EXPLORE_ORBIT = '''# Explore here (not graded): the margins of your choice, as the hidden tests will see them.
if "servo_choice" in globals():
    try:
        margins = orbit_of(servo_choice).margins
        print({k: round(v, 4) for k, v in margins.items() if not k.endswith("_at")})
    except NoPeriodicOrbitError as error:
        print("no orbit:", error)'''

GAMMA_ZERO_ANSWER = (
    "With gamma = 0 (`Theta = -zeta(phi)`, the contact tangent held level in the world) gravity no longer drives "
    "the ball along the tangent, and the reduced dynamics become `alpha phi_dd + beta phi_d^2 = 0`. On the "
    "constraint `Theta' = kappa s_phi`, so `alpha = s_phi^2 (m_e - kappa (m rho_n + J_b/R))`. For a point mass "
    "(`J_b = 0`) this is `m s_phi^2 (1 - kappa rho_n)`, and for a solid ball the spin term is too small to "
    "help: `kappa rho_n` exceeds 1 near the lobes, alpha changes sign (at phi of about 0.82 and 2.32 for a point mass, 1.36 and 1.78 for a solid ball) and the motion generator "
    "is singular, so no one-directional orbit exists.\n\n"
    "For the rig's hollow ball (`J_b / (m R^2) = 1.55`) the spin term `J_b/R^2 (1 - kappa R)` keeps alpha away "
    "from zero (`min |alpha| / max |alpha|` about 0.34 here), so the claim does not carry over: gamma = 0 is "
    "regular for the rig. It still fails the requirements for another reason: with the tangent exactly level "
    "the frame must turn fast at the waist, and at 1.2-1.5 rad/s the friction use exceeds 0.7 (and the normal "
    "force is lost at 2 rad/s); a small slope `c sin 2phi` with c about 0.03 fixes both.")

A5 = [
    md("# Assignment 5: motion planning\n\n"
       "Plan a one-directional periodic rolling of the ball (phi_d > 0 at all times) for the `icra2015` robot. "
       "Choose a servo-constraint family, its parameters and a mean speed (rad/s); `orbit_of(choice)` gives the "
       "library's periodic orbit with its margins. Every odd `Theta - phi` on this symmetric frame gives a "
       "conservative reduced dynamics (`E(pi) = 1`), so every orbit is periodic and the speed is yours to choose. "
       "The hidden tests check, each for 1 point: `|alpha| >= 0.1 max|alpha|`, closure of the orbit, "
       "`F_n >= 0.2 m g`, `|F_t| <= 0.7 mu_eff F_n` and the preset's torque limit. Find the parameters yourself: "
       "the library's automatic planner (`plan_orbit`) must not be used; a notebook that calls it earns no "
       "points for these items."),
    setup(SETUP_PLANNING),
    md("**5.1 (5 points, 1 per requirement)** Set `servo_choice = {\"family\": ..., \"parameters\": (...), "
       "\"mean_speed\": ...}`."),
    solution("servo_choice", code_solution(
        "# the 2015 constraint: the contact tangent is inclined atan(c sin 2phi) in the world; with these\n"
        "# conventions c > 0 rolls forward, and 1.5 rad/s leaves margin on friction and torque\n"
        "servo_choice = {\"family\": \"nearly_level\", \"parameters\": (0.03,), \"mean_speed\": 1.5}")),
    ("code", EXPLORE_ORBIT, None),
    test("alpha_margin", 1, 'require("servo_choice", globals(), kind="dict")'),
    test("closure", 1, 'require("servo_choice", globals(), kind="dict")'),
    test("normal_force_margin", 1, 'require("servo_choice", globals(), kind="dict")'),
    test("friction_margin", 1, 'require("servo_choice", globals(), kind="dict")'),
    test("torque_margin", 1, 'require("servo_choice", globals(), kind="dict")'),
    md("**5.2 (2 points, graded by hand)** The simplest idea keeps the contact tangent level, so that gamma = 0. "
       "Why does gamma = 0 fail (look at alpha on that constraint)? Is it true for the rig's hollow ball, "
       "`J_b / (m R^2) = 1.55`? Support your answer with numbers from `orbit_of`."),
    written("gamma_zero", 2, GAMMA_ZERO_ANSWER),
]

SETUP_LAB = '''import os

import control
import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

import butterfly_edu as be
from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
from butterfly_edu.simulation import simulate
from butterfly_edu.solution import Solution, load_solution
from butterfly_edu.stabilization import OrbitalStabilizer, transverse_linearization
from course_checks import expect, require

# set by the grader: keep the notebook's own explorations short
GRADING = os.environ.get("BUTTERFLY_EDU_GRADING") == "1"
robot = be.ButterflyRobot.preset("icra2015")
# the lab orbit: the reference plan of assignment 5
LAB = {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5}
orbit = periodic_orbit(robot, nearly_level_constraint(robot, *LAB["parameters"]), mean_speed=LAB["mean_speed"])
# x_dot = A(tau) x + B(tau) v for x = (xi, y, y_d), sampled at lin.tau (s) on one period
lin = transverse_linearization(robot, orbit, samples=200)


def controller_of(gains):
    """The feedback law u(v), v = -K(tau) (xi, y, y_d), of gains K given at the samples lin.tau (shape (200, 3))."""
    return OrbitalStabilizer.from_gains(robot, orbit, lin, gains)
'''

EXPLORE_LAB = '''# Explore here (not graded): one closed-loop run from a perturbed start, with your gains.
if "gains" in globals() and "transverse_coordinates" in globals() and not GRADING:
    controller = controller_of(gains)
    Theta, Theta_1, _ = orbit.vhc.derivatives(0.0)
    start = np.array([Theta + 0.04, 0.0, Theta_1 * orbit.phi_d_at(0.0), orbit.phi_d_at(0.0) + 0.2])
    run = simulate(robot, controller, start, 3 * orbit.period)
    error = [np.linalg.norm(transverse_coordinates(*x)) for x in zip(run.theta, run.phi, run.theta_d, run.phi_d)]
    print(f"{run.status}: transverse error {error[0]:.3f} -> {error[-1]:.5f} in 3 periods")'''

PERIODIC_GAINS = (
    "def periodic_gains(lin, Q, R, sweeps=30):\n"
    "    \"\"\"K(tau) = B^T P(tau) / R, P the periodic solution of -P' = A^T P + P A - P B B^T P / R + Q.\"\"\"\n"
    "    tau = np.append(lin.tau, lin.period)\n"
    "    A = CubicSpline(tau, np.concatenate([lin.A, lin.A[:1]]), bc_type=\"periodic\")\n"
    "    B = CubicSpline(tau, np.concatenate([lin.B, lin.B[:1]]), bc_type=\"periodic\")\n\n"
    "    def minus_P_dot(t, p):\n"
    "        P, a, b = p.reshape(3, 3), A(t), B(t)\n"
    "        return -(a.T @ P + P @ a - P @ b @ b.T @ P / R + Q).ravel()\n\n"
    "    # start from the averaged system's LQR, then sweep backwards over periods until P(0) = P(T)\n"
    "    P_end = control.lqr(lin.A.mean(axis=0), lin.B.mean(axis=0), Q, R)[1]\n"
    "    for _ in range(sweeps):\n"
    "        sweep = solve_ivp(minus_P_dot, (lin.period, 0.0), P_end.ravel(), dense_output=True, rtol=1e-8, atol=1e-10)\n"
    "        P_start = sweep.y[:, -1].reshape(3, 3)\n"
    "        converged = np.allclose(P_start, P_end, rtol=1e-6, atol=1e-9)\n"
    "        P_end = P_start\n"
    "        if converged:\n"
    "            break\n"
    "    P = sweep.sol(lin.tau).T.reshape(-1, 3, 3)\n"
    "    return np.einsum(\"nji,njk->nik\", B(lin.tau), P)[:, 0, :] / R\n\n\n"
    "# weights: the frame's deviation y matters most; R trades speed of convergence for noise and delay\n"
    "gains = periodic_gains(lin, Q=np.diag([1.0, 10.0, 1.0]), R=10.0)")

A6 = [
    md("# Assignment 6: lab preparation\n\n"
       "Before the lab session you stabilize the orbit you planned and save it as the solution file that the rig "
       "adapter deploys: at the lab, `butterfly-edu rig check lab_solution.json` rehearses it on the digital twin, "
       "then `butterfly-edu rig run lab_solution.json --rig udp://HOST:PORT` runs it on the rig. The lab orbit is the reference plan of "
       "assignment 5 (`nearly_level`, $c = 0.03$, 1.5 rad/s on `icra2015`), given below with the linearized "
       "transverse dynamics $\\dot x = A(\\tau) x + B(\\tau) v$ of $x = (\\xi, y, \\dot y)$, where the servo loop "
       "realises $\\ddot y = v$ by partial feedback linearization. The hidden tests judge your controller by what it does: "
       "closed-loop runs from perturbed starts on the model, and on the digital twin with camera noise and "
       "delay. Design it yourself: the library's own design (`OrbitalStabilizer.design`, `periodic_riccati`, "
       "`Solution.from_plan`) must not be used; a notebook that calls it earns no points for the gains."),
    setup(SETUP_LAB),
    md("**6.1 (3 points, 1 per coordinate)** Write `transverse_coordinates(theta, phi, theta_d, phi_d)` returning "
       "$(\\xi, y, \\dot y)$ for the lab orbit: $\\xi = \\dot\\varphi^2 - Y^*(\\varphi)$ with $Y^*$ the orbit's "
       "$\\dot\\varphi^2$ (`orbit.Y_spline()` on one period `orbit.phi_period`; the orbit repeats), "
       "$y = \\theta - \\Theta(\\varphi)$ and $\\dot y$ its time derivative (`orbit.vhc.derivatives(phi)` gives "
       "$\\Theta, \\Theta', \\Theta''$)."),
    solution("transverse_coordinates", code_solution(
        "Y_star = orbit.Y_spline()\n\n\n"
        "def transverse_coordinates(theta, phi, theta_d, phi_d):\n"
        "    Theta, Theta_1, _ = (float(v) for v in orbit.vhc.derivatives(phi))\n"
        "    xi = phi_d**2 - float(Y_star(np.mod(phi, orbit.phi_period)))\n"
        "    return xi, theta - Theta, theta_d - Theta_1 * phi_d")),
    test("transverse_coordinates", 3, 'require("transverse_coordinates", globals(), kind="function")\n'
         'expect(lambda: abs(transverse_coordinates(float(orbit.vhc(0.0)), 0.0, 0.0, orbit.phi_d_at(0.0))[0]) < 1e-6, '
         '"on the orbit, at its own speed, xi is zero")'),
    md("**6.2 (2 + 2 points)** Design `gains`, a `(200, 3)` array: the row `i` holds "
       "$K(\\tau_i) = (k_\\xi, k_y, k_{\\dot y})$ "
       "at `lin.tau[i]`, for $v = -K(\\tau) x$. A time-varying LQR of the periodic system is the classic choice: "
       "solve the periodic Riccati equation $-\\dot P = A^\\top P + P A - P B R^{-1} B^\\top P + Q$ (backwards in "
       "time, sweep after sweep, until $P(0) = P(T)$) and take $K = R^{-1} B^\\top P$. The hidden tests check (2 points) that the "
       "transverse error shrinks at least 10 times in 4 periods from three perturbed starts on the model, and "
       "(2 points) that on the digital twin through the rig loop the ball keeps rolling for 6 s with the "
       "preset's camera and with a noisier camera of 3.5-6.5 ms latency. High gains converge fast on the model "
       "but amplify noise and delay: choose your weights with both in mind. `controller_of(gains)` gives the "
       "feedback law."),
    solution("gains", code_solution(PERIODIC_GAINS)),
    ("code", EXPLORE_LAB, None),
    test("convergence", 2, 'require("gains", globals(), kind="array")'),
    test("robustness", 2, 'require("gains", globals(), kind="array")'),
    md("**6.3 (1 point)** Save the lab orbit with your controller as a solution file (`Solution.from_orbit(robot, "
       "family, parameters, orbit, controller)` and its `save`), set `solution_file` to its path, and check that "
       "`load_solution` reads it back. This is the file you bring to the lab."),
    solution("solution_file", code_solution(
        "solution_file = \"lab_solution.json\"\n"
        "Solution.from_orbit(robot, LAB[\"family\"], LAB[\"parameters\"], orbit, controller_of(gains)).save(solution_file)\n"
        "print(load_solution(solution_file).margins)")),
    test("solution_file", 1, 'require("solution_file", globals(), kind="path")'),
]

#: assignment id -> (notebook name, cells)
ASSIGNMENTS = {
    "a1_curve_geometry": ("curve_geometry", A1),
    "a2_energies": ("energies", A2),
    "a3_lagrange_constraints": ("lagrange_constraints", A3),
    "a4_reduced_dynamics": ("reduced_dynamics", A4),
    "a5_motion_planning": ("motion_planning", A5),
    "a6_lab_preparation": ("lab_preparation", A6),
}


def build_notebook(cells):
    notebook = nbformat.v4.new_notebook()
    notebook.metadata = {
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python"},
    }
    for index, (cell_type, source, meta) in enumerate(cells):
        cell = nbformat.v4.new_markdown_cell(source) if cell_type == "markdown" else nbformat.v4.new_code_cell(source)
        cell.id = f"cell-{index:02d}"
        if meta is not None:
            grade_id = meta.get("grade_id", f"setup-{index:02d}")
            cell.metadata["nbgrader"] = {
                "grade": meta["grade"], "solution": meta["solution"], "locked": meta["locked"],
                "grade_id": grade_id, "schema_version": 3, "task": False,
                **({"points": meta["points"]} if meta["grade"] else {}),
            }
        notebook.cells.append(cell)
    return notebook


def write_sources(target=masters_root(HERE), precomputed=HERE / "checks" / "precomputed_references.json"):
    """Write every master notebook and its ``course_checks.py``, and the precomputed references; return the paths."""
    sys.path.insert(0, str(HERE))
    from checks import reference

    written = [reference.write_precomputed(precomputed)]
    for assignment, (name, cells) in ASSIGNMENTS.items():
        folder = target / assignment
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.ipynb"
        nbformat.write(build_notebook(cells), path)
        shutil.copyfile(HERE / "checks" / "visible.py", folder / VISIBLE_CHECKS)
        written += [path, folder / VISIBLE_CHECKS]
    # what the grading kernel records per item, with the hidden inputs of function answers (checks/hidden_calls.py)
    from checks import hidden_calls

    written += hidden_calls.write_specs(specs_folder(HERE), list(ASSIGNMENTS))
    return written


def nbgrader_env():
    """Environment for nbgrader subprocesses: ``alembic`` from this venv's bin (first on PATH), grading flag set."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env["BUTTERFLY_EDU_GRADING"] = "1"  # notebooks shorten their own explorations under grading
    return env


def release(exercises=HERE.parent / "exercises"):
    """Regenerate the student versions with ``nbgrader generate_assignment`` in a temporary course copy."""
    with tempfile.TemporaryDirectory() as tmp:
        course = Path(tmp) / "grader"
        shutil.copytree(HERE, course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db", "*.pyc"))
        for assignment in ASSIGNMENTS:
            subprocess.run([sys.executable, "-m", "nbgrader", "generate_assignment", assignment, "--force"],
                           cwd=course, check=True, capture_output=True, text=True, env=nbgrader_env())
        if exercises.exists():
            shutil.rmtree(exercises)
        shutil.copytree(Path(tmp) / "exercises", exercises)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--release", action="store_true", help="also regenerate ../exercises with nbgrader")
    arguments = parser.parse_args()
    for path in write_sources():
        print(path.relative_to(HERE.parent))
    if arguments.release:
        release()
        print("exercises/ regenerated")
