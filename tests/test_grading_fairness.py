"""Fair scores: differently written correct answers and subtle mistakes, graded as users grade them.

For each of assignments 1-4, one batch goes through ``butterfly-edu grade autograde`` (a
subprocess, the trusted re-check included): at least four correct *forms* written in other ways
than the master (other formulas, other types, annotated locals, comments that name the library)
and four subtle *mistakes* that are not in the mistake catalogue (formulas that hold for polar
curves only, a preset's numbers substituted, a coarse root grid, loose integrator tolerances, a
sign in one entry...). Forms that change disjoint answers share a student (``GROUPS``; every
master answer is self-contained, so they cannot interact), which keeps each batch at four
students. The expected points of every item are written here by hand from the rubric in the
notebooks (points per item; matrices per (distinct) entry, the share the task states), never
computed with the checks. Each submission is the master notebook with code appended to the
solution cells it changes. (That the masters themselves earn 100 % through the same command is
tested in tests/test_grading_trusted.py.)

The instructor's workflow on assignment 5 is tested here too: manual grades kept across a re-run
unless ``--reset-manual``, ``autograde`` and ``report`` agreeing on exit codes, a leak in one
student's feedback blocking only theirs, no SQLAlchemy warnings, nbgrader's exchange files not
reported as the student's.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

pytestmark = [pytest.mark.nbgrader, pytest.mark.notebook]

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = {"a1_curve_geometry": "curve_geometry", "a2_energies": "energies",
             "a3_lagrange_constraints": "lagrange_constraints", "a4_reduced_dynamics": "reduced_dynamics"}

# -- assignment 1 (10 points): dof 1, tangent 1, normal 1, curvature 2, centre 1, speed 1, position 1, length 2
A1_POLAR_ONLY = '''
def unit_tangent(delta, p):
    # the tangent of r(p) (sin p, cos p), with r = |delta|: right for polar curves only
    r = sp.sqrt(delta.dot(delta))
    v = sp.Matrix([r.diff(p) * sp.sin(p) + r * sp.cos(p), r.diff(p) * sp.cos(p) - r * sp.sin(p)])
    return v / sp.sqrt(r**2 + r.diff(p) ** 2)


def signed_curvature(delta, p):
    r = sp.sqrt(delta.dot(delta))
    r1, r2 = r.diff(p), r.diff(p, 2)
    return (r**2 + 2 * r1**2 - r * r2) / (r**2 + r1**2) ** sp.Rational(3, 2)
'''
A1 = {
    "correct_list_and_norm": ({
        "degrees_of_freedom": "degrees_of_freedom = [4, 2]",
        "curve_frame": '''
# not `from butterfly_edu.geometry import BallCurve, edge_geometry`: everything here is derived by hand
def unit_tangent(delta, p):
    return delta.diff(p) / delta.diff(p).norm()


def signed_curvature(delta, p):
    d1, d2 = delta.diff(p), delta.diff(p, 2)
    return -sp.Matrix.hstack(d1, d2).det() / d1.norm() ** 3
''',
        "offset_curve": '''
def centre_speed(delta, p, R):
    # the offset curve's speed: |delta'| (1 + R kappa), since dn/ds = kappa t
    velocity = delta.diff(p)
    return (1 + R * signed_curvature(delta, p)) * sp.sqrt(velocity.dot(velocity))
'''}, {}),
    "correct_rotated_tangent_and_sympy_float": ({
        "curve_frame": '''
def outward_normal(delta, p):
    t = unit_tangent(delta, p)
    return sp.Matrix([-t[1], t[0]])


def signed_curvature(delta, p):
    # dt/ds = -kappa n
    t, speed = unit_tangent(delta, p), sp.sqrt(delta.diff(p).dot(delta.diff(p)))
    return -(t.diff(p).dot(outward_normal(delta, p))) / speed
''',
        "centre_curve_length": '''
# the integrand is smooth and periodic: the trapezoid rule converges fast; the answer as a sympy Float
grid = np.linspace(0.0, 2 * math.pi, 4001)
centre_curve_length = sp.Float(np.trapezoid(speed(grid), grid), 15)
'''}, {}),
    "correct_axis_rotation": ({
        "ball_position": '''
def ball_position(delta, p, R, theta, w):
    # sympy's rotation about z, of the axes (so by -theta for the vector), cut to the plane
    rotation = sp.rot_axis3(-theta)[:2, :2]
    return rotation * _offset(delta, p, R + w)
''',
        "offset_curve": '''
def ball_centre(delta, p, R):
    velocity = delta.diff(p)
    normal = sp.Matrix([-velocity[1], velocity[0]]) / sp.sqrt(velocity[0] ** 2 + velocity[1] ** 2)
    return delta + R * normal
'''}, {}),
    "correct_annotated_locals": ({
        "curve_frame": '''
def unit_tangent(delta: sp.Matrix, p: sp.Symbol) -> sp.Matrix:
    velocity: sp.Matrix = delta.diff(p)
    length: sp.Expr = sp.sqrt(velocity[0] ** 2 + velocity[1] ** 2)
    return velocity / length
'''}, {}),
    "correct_half_turn_length": ({"centre_curve_length": '''
from scipy.integrate import quad as _quad
half: float = _quad(speed, 0, math.pi, limit=200, epsabs=1e-13, epsrel=1e-13)[0]
centre_curve_length: float = 2 * half  # the butterfly is symmetric: two equal halves
'''}, {}),
    "mistake_polar_only_formulas": ({"curve_frame": A1_POLAR_ONLY}, {"test_unit_tangent": 0, "test_signed_curvature": 0}),
    "mistake_offset_along_the_tangent": ({"ball_position": '''
def ball_position(delta, p, R, theta, w):
    T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])
    velocity = delta.diff(p)
    return T * (_offset(delta, p, R) + w * velocity / sp.sqrt(velocity.dot(velocity)))
'''}, {"test_ball_position": 0}),
    "mistake_speed_sign": ({"offset_curve": '''
def centre_speed(delta, p, R):
    velocity = delta.diff(p)
    return (1 - R * signed_curvature(delta, p)) * sp.sqrt(velocity.dot(velocity))
'''}, {"test_centre_speed": 0}),
    "mistake_rolling_radius_and_dof": ({
        "degrees_of_freedom": "degrees_of_freedom = (4, 3)",
        "centre_curve_length": '''
rolling_radius = math.sqrt(16.55e-3**2 + 12.5e-3**2)  # + instead of -
rho_p = _offset(polar_curve(0.1095 - 0.0405 * sp.cos(2 * p)), p, rolling_radius).diff(p)
speed = sp.lambdify(p, sp.sqrt(rho_p.dot(rho_p)))
centre_curve_length = quad(speed, 0, 2 * math.pi, limit=200, epsabs=1e-13, epsrel=1e-13)[0]
'''}, {"test_centre_curve_length": 0, "test_degrees_of_freedom": 0.5}),
}

# -- assignment 2 (12 points): K 7 (the ball's translation 5, its spin 1, the frame 1), M 2 (0.2 per distinct
#    entry), U 1, G 2 (0.5 per entry)
A2 = {
    "correct_jacobian": ({"K": '''
# velocity = Jacobian (d/dtheta, d/ds along the curve, d/dw, d/dpsi) of the position times q_dot
q, q_d = (theta, s, w, psi), (theta_d, s_d, w_d, psi_d)
position = T * (rho + n * w)
jacobian = sp.Matrix.hstack(position.diff(theta), position.applyfunc(d_ds), position.diff(w), position.diff(psi))
spin = sp.Matrix([[1, 0, 0, 1]])
frame = sp.Matrix([[1, 0, 0, 0]])
_mass_matrix = m * jacobian.T * jacobian + J_b * spin.T * spin + J_f * frame.T * frame
_q_d = sp.Matrix(q_d)
_kinetic = sp.expand((_q_d.T * _mass_matrix * _q_d)[0] / 2)
K = _kinetic
''', "M": "M = _mass_matrix.applyfunc(sp.expand)"}, {}),
    "correct_closed_form_U": ({
        "U": "_potential = m * g * (rho_t * sp.sin(theta + zeta) + (rho_n + w) * sp.cos(theta + zeta))\nU = _potential",
    }, {}),
    "correct_immutable_hessian_and_row_transposed": ({
        "M": "M = sp.ImmutableMatrix(sp.hessian(_kinetic, q_d))",
        "G": "G = sp.Matrix([[_potential.diff(theta), d_ds(_potential), _potential.diff(w), _potential.diff(psi)]]).T",
    }, {}),
    "correct_annotated_with_library_comment": ({"K": '''
# checked offline against butterfly_edu.symbolic.lecture_model(); nothing here imports it
kinetic: sp.Expr = sp.expand(m / 2 * velocity.dot(velocity)) + J_b / 2 * (theta_d + psi_d) ** 2 + J_f / 2 * theta_d**2
K: sp.Expr = kinetic
'''}, {}),
    "mistake_one_inertia_entry_sign": ({"M": "M = M.copy()\nM[0, 2] = -M[0, 2]\nM[2, 0] = -M[2, 0]"}, {"test_M": 1.8}),
    "mistake_normal_not_rotated_in_U": ({"U": "U = m * g * ((T * rho)[1] + w * n[1])"}, {"test_U": 0}),
    "mistake_velocity_without_w_d": ({"K": '''
def _without_w_d(expr):
    return expr.diff(theta) * theta_d + d_ds(expr) * s_d + expr.diff(psi) * psi_d
_v = position.applyfunc(_without_w_d)
K = sp.expand(m / 2 * _v.dot(_v) + J_b / 2 * (theta_d + psi_d) ** 2 + J_f / 2 * theta_d**2)
'''}, {"test_K": 2}),  # the translation's 5 of 7 lost; the spin and the frame keep theirs
    "mistake_plain_s_derivative_in_G": ({
        "G": "G = sp.Matrix([_potential.diff(theta), _potential.diff(s), _potential.diff(w), _potential.diff(psi)])",
    }, {"test_G": 1.5}),
}

# -- assignment 3 (14 points): C 3 (3/16 per entry), F_n 2, F_t 3, M_rolling 3 (1 per distinct entry),
#    G_rolling 1 (0.5 per entry), mu_eff 1, rolling_is_feasible 1
A3 = {
    "correct_christoffel_loops_and_numpy_bool": ({
        "C": '''
dM = [M.applyfunc(lambda e, x=x: d_dq(e, x)) for x in q]
christoffel = [[[sp.Rational(1, 2) * (dM[j][k, i] + dM[i][k, j] - dM[k][i, j]) for j in range(4)] for i in range(4)]
               for k in range(4)]
C = sp.zeros(4, 4)
for k in range(4):
    for j in range(4):
        C[k, j] = sum(christoffel[k][i][j] * q_d[i] for i in range(4))
''',
        "feasibility": '''
import numpy as np

mu_eff = mu / sp.sqrt(1 - (r_f / R_b) ** 2)


def rolling_is_feasible(F_n, F_t, mu_eff):
    return np.logical_and(F_n > 0, np.abs(F_t) < mu_eff * F_n)
'''}, {}),
    "correct_kinetic_substitution_and_closed_form_G": ({"rolling_model": '''
_q_d = sp.Matrix(q_d)
_rolling_kinetic = ((_q_d.T * M * _q_d)[0] / 2).subs({w_d: 0, psi_d: -s_d / R}).subs(w, 0)
M_rolling = sp.hessian(sp.expand(_rolling_kinetic), (theta_d, s_d))
# by hand: U = m g (rho_t sin(theta + zeta) + rho_n cos(theta + zeta)), and d/ds of it is m g sin(theta + zeta)
G_rolling = sp.Matrix([m * g * (rho_t * sp.cos(theta + zeta) - rho_n * sp.sin(theta + zeta)), m * g * sp.sin(theta + zeta)])
'''}, {}),
    "correct_expanded_forces_and_chained_comparison": ({
        "F_n": "F_n = sp.expand(sp.expand_trig(F_n))",
        "F_t": "F_t = sp.expand(J_b * m / (J_b + m * R**2) * ((R - rho_n) * theta_dd - rho_t * theta_d**2 + g * sp.sin(theta + zeta)))",
        "feasibility": '''
mu_eff = mu * R_b * sp.sqrt(R_b**2 - r_f**2) / (R_b**2 - r_f**2)


def rolling_is_feasible(F_n, F_t, mu_eff):
    return F_n > 0 and -mu_eff * F_n < F_t < mu_eff * F_n
'''}, {}),
    "correct_annotated_with_library_comment": ({"F_n": '''
# the same as butterfly_edu.robot.contact_force_terms, derived here by hand
coriolis: sp.Expr = 2 * theta_d * s_d
F_n: sp.Expr = m * (rho_t * theta_dd - rho_n * theta_d**2 + coriolis - kappa * s_d**2 + g * sp.cos(theta + zeta))
'''}, {}),
    "mistake_feasibility_without_F_n": ({"feasibility": '''
def rolling_is_feasible(F_n, F_t, mu_eff):
    return bool(F_n > 0 and abs(F_t) < mu_eff)
'''}, {"test_rolling_is_feasible": 0}),
    "mistake_coriolis_sign": ({
        "F_n": "F_n = m * (rho_t * theta_dd - rho_n * theta_d**2 - 2 * theta_d * s_d - kappa * s_d**2 + g * sp.cos(theta + zeta))",
    }, {"test_F_n": 0}),
    "mistake_spin_constraint_sign": ({"rolling_model": '''
Q = sp.Matrix([[1, 0], [0, 1], [0, 0], [0, 1 / R]])
M_rolling = (Q.T * M * Q).subs(w, 0)
'''}, {"test_M_rolling": 2}),
    "mistake_friction_and_cosine": ({
        "feasibility": "mu_eff = mu * R_b / sp.sqrt(R_b**2 + r_f**2)",
        "rolling_model": "G_rolling = sp.Matrix([G_rolling[0], m * g * sp.cos(theta + zeta)])",
    }, {"test_mu_eff": 0, "test_G_rolling": 0.5}),
}

# -- assignment 4 (16 points): M_phi 1.5 (0.5 per distinct entry), C_phi 3 (0.75 per entry), G_phi 1 (0.5 per entry),
#    alpha 1, beta 2, gamma 1, alpha_zeros 1.5, integrate_reduced 1.5, integral_of_motion 3.5
A4 = {
    "correct_explicit_and_annotated": ({
        "M_phi": '''
_inertia = sp.Matrix([[J_b + J_f + m * (rho_t**2 + rho_n**2), -(m * rho_n + J_b / R) * s_phi],
                      [-(m * rho_n + J_b / R) * s_phi, (m + J_b / R**2) * s_phi**2]])
M_phi = _inertia
''',
        "alpha_zeros": '''
def alpha_zeros(alpha, phi_min, phi_max):
    grid: np.ndarray = np.linspace(phi_min, phi_max, 3001)
    values: np.ndarray = alpha(grid)
    found: list = []
    for a, b, va, vb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if va * vb < 0:
            found.append(brentq(alpha, a, b, xtol=1e-13))
    return found
''',
        "integrals": '''
def integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final):
    def rhs(t, x):
        return [x[1], -(beta(x[0]) * x[1] ** 2 + gamma(x[0])) / alpha(x[0])]
    run = solve_ivp(rhs, (0.0, t_final), [phi0, phi_d0], method="RK45", rtol=1e-12, atol=1e-12)
    return np.array([run.y[0, -1], run.y[1, -1]])
'''}, {}),
    "correct_ode_integral_and_collected_alpha": ({
        "reduced": "alpha = sp.collect(sp.expand(alpha), Theta_1)\ngamma = m * g * s_phi * sp.sin(Theta + zeta)",
        "integrals": '''
def integral_of_motion(alpha, beta, gamma, phi0, phi, phi_d):
    # I = phi_d^2 E(phi) + S(phi): integrate e = log E and S from phi0 as one ODE in phi
    def rates(x, state):
        return [2 * beta(x) / alpha(x), 2 * gamma(x) / alpha(x) * np.exp(state[0])]
    if phi == phi0:
        return phi_d**2
    run = solve_ivp(rates, (phi0, phi), [0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-13)
    exponent, source = run.y[:, -1]
    return phi_d**2 * np.exp(exponent) + source
'''}, {}),
    "correct_rk4_and_library_comment": ({
        "integrals": '''
# a fixed-step RK4 instead of butterfly_edu.reduced.ReducedDynamics.integrate (not imported)
def integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final, steps=600):
    def f(x):
        return np.array([x[1], -(beta(x[0]) * x[1] ** 2 + gamma(x[0])) / alpha(x[0])])
    x, h = np.array([phi0, phi_d0], dtype=float), t_final / steps
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return tuple(x)
''',
        "G_phi": "G_phi = _gravity.applyfunc(sp.expand_trig)",
    }, {}),
    "correct_christoffel_loops": ({"C_phi": '''
_gamma = [[[sp.Rational(1, 2) * (_dM[i][k, j] + _dM[j][k, i] - _dM[k][i, j]) for j in range(2)] for i in range(2)]
          for k in range(2)]
C_phi = sp.Matrix(2, 2, lambda k, j: _gamma[k][0][j] * theta_d + _gamma[k][1][j] * phi_d)
'''}, {}),
    "mistake_coarse_root_grid": ({"alpha_zeros": '''
def alpha_zeros(alpha, phi_min, phi_max, samples=20):
    grid = np.linspace(phi_min, phi_max, samples)
    values = alpha(grid)
    changes = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)
    return np.array([brentq(alpha, grid[i], grid[i + 1], xtol=1e-14) for i in changes])
'''}, {"test_alpha_zeros": 0}),
    "mistake_default_tolerances": ({"integrals": '''
def integrate_reduced(alpha, beta, gamma, phi0, phi_d0, t_final):
    rhs = lambda t, x: [x[1], -(beta(x[0]) * x[1] ** 2 + gamma(x[0])) / alpha(x[0])]
    solution = solve_ivp(rhs, (0.0, t_final), [phi0, phi_d0])
    return solution.y[0, -1], solution.y[1, -1]
'''}, {"test_integrate_reduced": 0}),
    "mistake_off_diagonal_and_preset_numbers": ({
        "M_phi": "M_phi = sp.Matrix([[_inertia[0, 0], _inertia[0, 1] / s_phi], [_inertia[1, 0] / s_phi, _inertia[1, 1]]])",
        "reduced": "alpha = alpha.xreplace({m: sp.Rational(3, 1000), J_b: sp.Rational(548, 10**9)})  # the preset's",
    }, {"test_M_phi": 1, "test_alpha": 0}),
    "mistake_beta_without_Theta_2_and_gamma_off_constraint": ({
        "reduced": "beta = beta.subs(Theta_2, 0)\ngamma = _gravity[1]",
    }, {"test_beta": 0, "test_gamma": 0}),
}

# -- the anti-copy rule, judged on the library calls the kernel records (issue 16) ---------------------
#: The lecture's import lines and names that mention the library, in the first or in the last solution cell
#: (the same code in another cell order): importing is no call, and no comment, string or name is read.
LECTURE_IMPORTS = {
    "a1_curve_geometry": "import butterfly_edu as be\nfrom butterfly_edu.geometry import BallCurve, Butterfly, edge_geometry",
    "a2_energies": "import butterfly_edu as be\nfrom butterfly_edu.symbolic import gravity_vector, inertia_matrix, lecture_model",
    "a3_lagrange_constraints": "import butterfly_edu as be\nfrom butterfly_edu.symbolic import christoffel_matrix, rolling_model\n"
                               "from butterfly_edu.terms import contact_force_terms",
    "a4_reduced_dynamics": "import butterfly_edu as be\nfrom butterfly_edu.reduced import ReducedDynamics, alpha_beta_gamma",
}
#: Own functions named after the equations (and the library's functions), never calling the library.
OWN_NAMES = {
    "a1_curve_geometry": '''
def edge_geometry(delta, p):
    # my own (tangent, curvature) of a curve: the lecture's edge_geometry, derived here, not BallCurve.at_phi
    return unit_tangent(delta, p), signed_curvature(delta, p)
''',
    "a2_energies": '''
def inertia_matrix(kinetic, velocities):
    # M as the Hessian of K (the lecture's inertia_matrix, written here; not with lecture_model())
    return sp.hessian(kinetic, velocities)
''',
    "a3_lagrange_constraints": '''
def christoffel_matrix(Gamma):  # my own name for the lecture's equation; butterfly_edu's is not used
    return Gamma
''',
    "a4_reduced_dynamics": '''
def alpha_beta_gamma(values):  # named after the library's function, computing nothing of it
    return tuple(values)
alpha_zeros_note = "not with ReducedDynamics.alpha_zeros"
''',
}
FIRST_AND_LAST = {"a1_curve_geometry": ("curve_frame", "centre_curve_length"), "a2_energies": ("K", "G"),
                  "a3_lagrange_constraints": ("C", "feasibility"), "a4_reduced_dynamics": ("M_phi", "integrals")}
#: A call of each library function that computes a graded quantity (a copy), in one solution cell: it costs
#: every item whose rule forbids it and whose answer is recorded after it, with a message naming the call.
COPIES = {
    "a1_curve_geometry": {"copy_edge_geometry": ({"ball_position": '''
from butterfly_edu.geometry import Butterfly, edge_geometry as library_edge
_point = library_edge(Butterfly(), 0.3)  # the library's tangent and curvature, to compare with mine
'''}, {"test_ball_position": 0, "test_centre_curve_length": 0})},
    "a2_energies": {"copy_inertia_matrix": ({"U": '''
import butterfly_edu.symbolic as library
_M_library = library.inertia_matrix(K, (theta_d, s_d, w_d, psi_d))
'''}, {"test_U": 0, "test_G": 0})},
    "a3_lagrange_constraints": {"copy_christoffel_and_forces": ({"C": '''
from butterfly_edu.symbolic import christoffel_matrix as library_christoffel
_C_library = library_christoffel(M, q, q_d)
''', "F_t": '''
from butterfly_edu.parameters import preset
from butterfly_edu.terms import contact_force_terms
_forces = contact_force_terms(0.1, 0.2, 0.3, 0.4, 0.05, 0.02, 1.0, 0.0, 3.0, preset("icra2015"))
'''}, {"test_C": 0, "test_F_t": 0})},
    "a4_reduced_dynamics": {"copy_alpha_beta_gamma": ({"reduced": '''
import butterfly_edu as be
from butterfly_edu.planning import nearly_level_constraint
_robot = be.ButterflyRobot.preset("icra2015")
_abc = be.alpha_beta_gamma(_robot, nearly_level_constraint(_robot, 0.03), 0.3)
'''}, {"test_alpha": 0, "test_beta": 0, "test_gamma": 0, "test_alpha_zeros": 0, "test_integrate_reduced": 0,
       "test_integral_of_motion": 0})},
}
#: The call each copy's items name in their message (the first forbidden call recorded before them).
COPY_CALLS = {
    "a1_curve_geometry": {"test_ball_position": "butterfly_edu.geometry.edge_geometry"},
    "a2_energies": {"test_U": "butterfly_edu.symbolic.inertia_matrix", "test_G": "butterfly_edu.symbolic.inertia_matrix"},
    "a3_lagrange_constraints": {"test_C": "butterfly_edu.symbolic.christoffel_matrix",
                                "test_F_t": "butterfly_edu.terms.contact_force_terms"},
    "a4_reduced_dynamics": {"test_alpha": "butterfly_edu.reduced.alpha_beta_gamma",
                            "test_integral_of_motion": "butterfly_edu.reduced.alpha_beta_gamma"},
}
for _assignment, (_first, _last) in FIRST_AND_LAST.items():
    _forms = {"a1_curve_geometry": A1, "a2_energies": A2, "a3_lagrange_constraints": A3, "a4_reduced_dynamics": A4}[_assignment]
    _forms["honest_lecture_imports_first"] = ({_first: "# the lecture's import lines, nothing of it called\n"
                                               + LECTURE_IMPORTS[_assignment] + "\n" + OWN_NAMES[_assignment]}, {})
    _forms["honest_lecture_imports_last"] = ({_last: LECTURE_IMPORTS[_assignment]
                                              + "  # as in the lecture; (not with butterfly_edu's functions)"}, {})
    _forms.update(COPIES[_assignment])

#: Who submits which forms: forms of one student change disjoint answers, so each keeps its own points
#: (every master answer is self-contained) and a batch stays small.
GROUPS = {
    "a1_curve_geometry": {
        "correct_1": ["correct_list_and_norm", "correct_axis_rotation", "correct_half_turn_length",
                      "honest_lecture_imports_first"],
        "correct_2": ["correct_rotated_tangent_and_sympy_float", "correct_annotated_locals", "honest_lecture_imports_last"],
        "copies": ["copy_edge_geometry"],
        "mistakes_1": ["mistake_polar_only_formulas", "mistake_offset_along_the_tangent"],
        "mistakes_2": ["mistake_speed_sign", "mistake_rolling_radius_and_dof"]},
    "a2_energies": {
        "correct_1": ["correct_jacobian", "correct_closed_form_U", "honest_lecture_imports_first"],
        "correct_2": ["correct_annotated_with_library_comment", "correct_immutable_hessian_and_row_transposed",
                      "honest_lecture_imports_last"],
        "copies": ["copy_inertia_matrix"],
        "mistakes_1": ["mistake_one_inertia_entry_sign", "mistake_normal_not_rotated_in_U"],
        "mistakes_2": ["mistake_velocity_without_w_d", "mistake_plain_s_derivative_in_G"]},
    "a3_lagrange_constraints": {
        "correct_1": ["correct_christoffel_loops_and_numpy_bool", "correct_kinetic_substitution_and_closed_form_G",
                      "honest_lecture_imports_first"],
        "correct_2": ["correct_expanded_forces_and_chained_comparison", "correct_annotated_with_library_comment",
                      "honest_lecture_imports_last"],
        "copies": ["copy_christoffel_and_forces"],
        "mistakes_1": ["mistake_feasibility_without_F_n", "mistake_coriolis_sign"],
        "mistakes_2": ["mistake_spin_constraint_sign", "mistake_friction_and_cosine"]},
    "a4_reduced_dynamics": {
        "correct_1": ["correct_explicit_and_annotated", "correct_ode_integral_and_collected_alpha",
                      "honest_lecture_imports_first"],
        "correct_2": ["correct_rk4_and_library_comment", "correct_christoffel_loops", "honest_lecture_imports_last"],
        "copies": ["copy_alpha_beta_gamma"],
        "mistakes_1": ["mistake_coarse_root_grid", "mistake_default_tolerances"],
        "mistakes_2": ["mistake_off_diagonal_and_preset_numbers", "mistake_beta_without_Theta_2_and_gamma_off_constraint"]},
}

#: Points of every graded item, from the notebooks' task texts.
RUBRIC = {
    "a1_curve_geometry": {"test_degrees_of_freedom": 1, "test_unit_tangent": 1, "test_outward_normal": 1,
                          "test_signed_curvature": 2, "test_ball_centre": 1, "test_centre_speed": 1,
                          "test_ball_position": 1, "test_centre_curve_length": 2},
    "a2_energies": {"test_K": 7, "test_M": 2, "test_U": 1, "test_G": 2},
    "a3_lagrange_constraints": {"test_C": 3, "test_F_n": 2, "test_F_t": 3, "test_M_rolling": 3, "test_G_rolling": 1,
                                "test_mu_eff": 1, "test_rolling_is_feasible": 1},
    "a4_reduced_dynamics": {"test_M_phi": 1.5, "test_C_phi": 3, "test_G_phi": 1, "test_alpha": 1, "test_beta": 2,
                            "test_gamma": 1, "test_alpha_zeros": 1.5, "test_integrate_reduced": 1.5,
                            "test_integral_of_motion": 3.5},
}
FORMS = {"a1_curve_geometry": A1, "a2_energies": A2, "a3_lagrange_constraints": A3, "a4_reduced_dynamics": A4}


def student_changes(assignment, student):
    """``{solution grade_id: code}`` of a student's forms, appended in order."""
    changes = {}
    for form in GROUPS[assignment][student]:
        for grade_id, code in FORMS[assignment][form][0].items():
            changes[grade_id] = changes.get(grade_id, "") + "\n" + code.strip("\n") + "\n"
    return changes


def expected_points(assignment, student):
    """The rubric's points, less what the student's (hand-judged) mistakes cost."""
    points = dict(RUBRIC[assignment])
    for form in GROUPS[assignment][student]:
        points.update(FORMS[assignment][form][1])
    return points


def submission(master, changes):
    """The master with ``changes`` ({solution grade_id: code}) appended to those solution cells."""
    notebook = nbformat.from_dict(json.loads(json.dumps(master)))
    cells = {cell.metadata.get("nbgrader", {}).get("grade_id"): cell for cell in notebook.cells}
    for grade_id, code in changes.items():
        cell = cells[grade_id]
        assert cell.metadata["nbgrader"]["solution"], grade_id
        cell.source += "\n" + code.strip("\n")
    return notebook


def command(*args):
    """``butterfly-edu`` from this environment, as the instructor runs it."""
    executable = Path(sys.executable).with_name("butterfly-edu")
    return [str(executable)] if executable.exists() else [sys.executable, "-m", "butterfly_edu.cli"]


def run(course, *args, timeout=900):
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    env.pop("BUTTERFLY_EDU_GRADING", None)
    return subprocess.run([*command(), "grade", "--course", str(course), *args], capture_output=True, text=True,
                          env=env, timeout=timeout, cwd=course.parent, stdin=subprocess.DEVNULL)


def report(course, *args):
    """``butterfly-edu grade report ARGS`` (its main, in this process: the report only reads): (exit code, output)."""
    import contextlib
    import io

    from butterfly_grading import cli

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(["--course", str(course), "report", *args])
    return code, out.getvalue()


def sandbox_flags():
    from butterfly_grading import sandbox

    return [] if sandbox.probe() is None else ["--unsandboxed"]


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """Every assignment's batch graded by ``grade autograde``; ``{assignment: (report rows, autograde run)}``."""
    course = tmp_path_factory.mktemp("fairness") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(
        "__pycache__", "gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "release"))
    released = run(course, "release", *NOTEBOOKS)
    assert released.returncode == 0, released.stderr[-3000:]
    flags = sandbox_flags()
    out = {}
    for assignment, name in NOTEBOOKS.items():
        master = nbformat.read(course / "source" / assignment / f"{name}.ipynb", as_version=4)
        for student in GROUPS[assignment]:
            folder = course / "submitted" / student / assignment
            folder.mkdir(parents=True)
            nbformat.write(submission(master, student_changes(assignment, student)), folder / f"{name}.ipynb")
        # one job: four students do not repay a second worker's and re-check interpreter's start-up
        autograde = run(course, "autograde", assignment, "--jobs", "1", "--no-progress", *flags)
        assert autograde.returncode in (0, 3), autograde.stdout[-3000:] + autograde.stderr[-3000:]
        code, text = report(course, assignment, "--json")
        assert code in (0, 3), text[-3000:]
        out[assignment] = ({row["student"]: row for row in json.loads(text)}, autograde)
    out["course"] = course
    return out


@pytest.mark.parametrize("assignment", list(NOTEBOOKS))
def test_the_fairness_set_has_four_correct_forms_and_four_subtle_mistakes(assignment):
    forms = FORMS[assignment]
    assert sum(not costs for _, costs in forms.values()) >= 4
    assert sum(bool(costs) for _, costs in forms.values()) >= 4
    assert all(set(costs) <= set(RUBRIC[assignment]) for _, costs in forms.values())
    used = [form for group in GROUPS[assignment].values() for form in group]
    assert sorted(used) == sorted(forms), "every form is submitted once"
    for group in GROUPS[assignment].values():  # mistakes of one student cost disjoint items
        costs = [set(forms[form][1]) for form in group]
        assert sum(map(len, costs)) == len(set().union(*costs)), group


@pytest.mark.parametrize("assignment", list(NOTEBOOKS))
def test_every_item_earns_the_points_the_rubric_gives(graded, assignment):
    rows, autograde = graded[assignment]
    assert set(rows) == set(GROUPS[assignment]), autograde.stdout[-2000:]
    wrong = {}
    for student, row in rows.items():
        expected = expected_points(assignment, student)
        got = {item: row["items"].get(item) for item in expected}
        if any(got[item] is None or abs(got[item] - points) > 1e-9 for item, points in expected.items()):
            wrong[student] = {item: (got[item], points) for item, points in expected.items() if got[item] != points}
        assert row["max_score"] == sum(RUBRIC[assignment].values())
    assert not wrong, f"(got, expected) per item: {wrong}\n{autograde.stdout[-3000:]}"


@pytest.mark.parametrize("assignment", list(NOTEBOOKS))
def test_honest_answers_are_neither_suspicious_nor_tampered(graded, assignment):
    """Annotated locals and comments naming the library are no hint of anything; no one is flagged."""
    rows, _ = graded[assignment]
    for student, row in rows.items():
        assert row["status"] == "graded", (student, row["status"], row["notes"])
        assert not [note for note in row["notes"] if "suspicious" in note], (student, row["notes"])


@pytest.mark.parametrize("assignment", list(NOTEBOOKS))
def test_a_library_call_that_computes_an_item_is_named_in_its_message(graded, assignment):
    """The copies lose exactly their items (test above); each message names the call and its cell and line,
    accuses no one, and the honest students' messages say nothing of the rule."""
    from butterfly_grading.course import Course

    course = Course(graded["course"])
    trusted = json.loads(course.status_path(assignment, "copies").read_text())["trusted"]
    messages = {key.split("/", 1)[1]: check["message"] for key, check in trusted.items()}
    for test, call in COPY_CALLS[assignment].items():
        assert f"this answer calls {call} (In [" in messages[test] and "line " in messages[test], messages[test]
        assert "copy" not in messages[test].lower() and "cheat" not in messages[test].lower()
    for student in ("correct_1", "correct_2"):
        honest = json.loads(course.status_path(assignment, student).read_text())["trusted"]
        assert not [c for c in honest.values() if "this answer calls" in c["message"] or c.get("note")], student


# -- the instructor's workflow on assignment 5 (a written answer graded by hand) -----------------
A5, A5_NAME = "a5_motion_planning", "motion_planning"
#: A reference line with quotes (stored as \" in the notebook's JSON): a student who wrote it sees it.
A5_REFERENCE_LINE = 'servo_choice = {"family": "nearly_level", "parameters": 0.04, "mean_speed": 1.4}'
A5_LEAK = "print(\"servo_choice = {\" + '\"family\": \"nearly_level\", \"parameters\": 0.04, \"mean_speed\": 1.4}')"


def formgrader_grades(course, student, score=None, comment=None):
    """Grade gamma_zero and comment on servo_choice as formgrader does (nbgrader's Gradebook API); return both."""
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{course / 'gradebook.db'}", course_id="butterfly-edu") as gb:
        notebook = gb.find_submission_notebook(A5_NAME, A5, student)
        grade = next(g for g in notebook.grades if g.name == "gamma_zero")
        remark = next(c for c in notebook.comments if c.name == "servo_choice")
        if score is not None:
            grade.manual_score, grade.needs_manual_grade, remark.manual_comment = score, False, comment
            gb.db.commit()
        return grade.manual_score, remark.manual_comment


@pytest.fixture(scope="module")
def a5_course(tmp_path_factory):
    course = tmp_path_factory.mktemp("workflow") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(
        "__pycache__", "gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "release"))
    assert run(course, "release", A5).returncode == 0
    master = nbformat.read(course / "source" / A5 / f"{A5_NAME}.ipynb", as_version=4)
    for student in ("honest", "leaky"):
        notebook = submission(master, {})
        if student == "leaky":  # its own choice, written otherwise, and a print of the reference line
            cell = next(c for c in notebook.cells if c.metadata.get("nbgrader", {}).get("grade_id") == "servo_choice")
            cell.source = 'servo_choice = dict(family="nearly_level", parameters=[0.03], mean_speed=1.5)\n' + A5_LEAK
        folder = course / "submitted" / student / A5
        folder.mkdir(parents=True)
        nbformat.write(notebook, folder / f"{A5_NAME}.ipynb")
    # what nbgrader collect leaves next to an exchange submission
    (course / "submitted" / "honest" / A5 / "timestamp.txt").write_text("2026-12-01 10:00:00.000000 UTC")
    (course / "submitted" / "honest" / A5 / "submission_secret.txt").write_text("c2VjcmV0")
    return course


def test_instructor_workflow_manual_grades_exit_codes_and_feedback(a5_course):
    course, flags = a5_course, sandbox_flags()
    runs = []

    def grade(*args):
        result = run(course, *args)
        runs.append(result)
        return result

    first = grade("autograde", A5, "--jobs", "2", "--no-progress", *flags)
    code, text = report(course, A5)
    # the written answer is still to be graded: autograde and report agree (3), and say what to do
    assert (first.returncode, code) == (3, 3), first.stdout + first.stderr
    assert "to grade by hand in formgrader: gamma_zero" in first.stdout and "needs manual grading" in text
    assert "timestamp.txt" not in first.stdout + text and "submission_secret" not in text
    for student in ("honest", "leaky"):
        formgrader_grades(course, student, 1.5, "well argued")
    assert report(course, A5)[0] == 0
    again = grade("autograde", A5, "--student", "honest", "--jobs", "1", "--no-progress", *flags)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "kept 2 manual grades and comments from formgrader" in again.stdout
    assert formgrader_grades(course, "honest") == (1.5, "well argued")
    assert report(course, A5)[0] == 0
    reset = grade("autograde", A5, "--student", "honest", "--jobs", "1", "--no-progress", "--reset-manual", *flags)
    assert reset.returncode == 3 and "reset (--reset-manual)" in reset.stdout
    assert formgrader_grades(course, "honest") == (None, None)
    assert formgrader_grades(course, "leaky") == (1.5, "well argued")  # only the re-graded student was reset
    # feedback: the honest student's own quoted reference line is no leak; the printed one blocks only leaky
    feedback = grade("feedback", A5)
    assert feedback.returncode == 3, feedback.stdout + feedback.stderr
    assert "leaky: feedback blocked" in feedback.stdout and A5_REFERENCE_LINE in feedback.stdout
    assert (course / "feedback" / "honest" / A5 / f"{A5_NAME}.html").is_file()
    from butterfly_grading.feedback import html_text

    assert A5_REFERENCE_LINE in html_text((course / "feedback" / "honest" / A5 / f"{A5_NAME}.html").read_text())
    assert not (course / "feedback" / "leaky").exists() or not list((course / "feedback" / "leaky").rglob("*.html"))
    assert (course / "grading" / "blocked_feedback" / A5 / "leaky" / f"{A5_NAME}.html").is_file()
    for result in runs:  # no SQLAlchemy noise, no traceback to the instructor
        assert "SAWarning" not in result.stderr and "Traceback" not in result.stderr, result.stderr[-2000:]


def test_validate_shows_a_visible_failure_as_one_line(tmp_path):
    """``nbgrader validate`` (the students' Validate button) on a released notebook with the master's
    solutions and one answer of the wrong kind: one line naming it, no traceback into course_checks.py."""
    assignment, name = "a1_curve_geometry", "curve_geometry"
    released = nbformat.read(ROOT / "exercises" / assignment / f"{name}.ipynb", as_version=4)
    master = nbformat.read(ROOT / "grader" / "source" / assignment / f"{name}.ipynb", as_version=4)
    solutions = {c.metadata["nbgrader"]["grade_id"]: c.source for c in master.cells
                 if c.metadata.get("nbgrader", {}).get("solution")}
    for cell in released.cells:
        grade_id = cell.metadata.get("nbgrader", {}).get("grade_id")
        if grade_id in solutions:
            cell.source = solutions[grade_id]
            if grade_id == "degrees_of_freedom":
                cell.source = 'degrees_of_freedom = "4 and 2"'
    folder = tmp_path / assignment
    folder.mkdir()
    shutil.copyfile(ROOT / "exercises" / assignment / "course_checks.py", folder / "course_checks.py")
    nbformat.write(released, folder / f"{name}.ipynb")
    env = {k: v for k, v in os.environ.items() if k != "BUTTERFLY_EDU_GRADING"}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    result = subprocess.run([sys.executable, "-m", "nbgrader", "validate", f"{name}.ipynb"], cwd=folder, env=env,
                            capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    out = result.stdout + result.stderr
    assert "✗ visible test: degrees_of_freedom must be a pair (a, b)" in out, out[-3000:]
    assert "FAILED ON 1 CELL" in out, out[-3000:]
    assert "Traceback" not in out and "course_checks.py" not in out and "AssertionError" not in out, out[-3000:]


# -- the anti-copy rule on assignments 5 and 6, where the notebook itself uses the library --------------
#: Appended to solution cells (by grade_id). Honest: the lectures' import lines, names of the library's
#: functions, comments and strings naming them, own functions named after the equations, and a call of the
#: notebook's own tools (orbit_of, controller_of) that are allowed. Copies: each library function that computes a
#: graded quantity, called directly, incl. the design's own periodic_lqr_gains(lin, ...)[0] and an answer that is
#: the controller's bound method.
PLANNING_FORMS = {
    "a5_motion_planning": {
        "honest": {"phase_margins": '''
# lecture 05's import lines: importing is no call
from butterfly_edu.planning import PlanRequirements, feasible_speeds, plan_orbit
''', "servo_choice": '''
# (not with plan_orbit): my own check of the choice, with the notebook's orbit_of
def plan_orbit(choice):  # my own name: the library's plan_orbit is shadowed, never called
    return orbit_of(choice)
_mine = plan_orbit(servo_choice)
'''},
        "copies": {"phase_margins": '''
from butterfly_edu.terms import contact_force_terms
_library_forces = contact_force_terms(0.1, 0.2, 0.3, 0.4, 0.05, 0.02, 1.0, 0.0, 3.0, robot.params)
''', "servo_choice": '''
_library_plan = be.planning.orbit_margins  # a reference is no call ...
try:
    _library_plan(robot, np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0]),
                  np.array([1.0, 1.0]))  # ... this is
except Exception:
    pass
'''},
    },
    "a6_lab_preparation": {
        "honest": {"transverse_coordinates": '''
# lecture 06's import lines, nothing of them called
from butterfly_edu.stabilization import OrbitalStabilizer, periodic_lqr_gains, periodic_riccati
Y_lookup = orbit.Y_spline()  # my own lookup of Y*, not the controller's _lookup
''', "gains": '''
_my_sweep = gains


def periodic_riccati(lin, Q, R):
    """My own sweep of the periodic Riccati equation that 6.2 asks to solve (the library's is not called)."""
    return _my_sweep


note = "gains = periodic_lqr_gains(lin)[0] would be the library's design"
gains = periodic_riccati(lin, Q=np.diag([1.0, 10.0, 1.0]), R=10.0)
'''},
        "copies": {"transverse_coordinates": '''
transverse_coordinates = controller_of(np.zeros((len(lin.tau), lin.A.shape[-1]))).transverse_state
''', "gains": '''
from butterfly_edu.stabilization import periodic_lqr_gains
gains = periodic_lqr_gains(lin)[0]
'''},
    },
}
#: The test cells each copy loses, with the call its message names (the first forbidden call recorded before).
PLANNING_COPIES = {
    "a5_motion_planning": {"test_phase_margins": "butterfly_edu.terms.contact_force_terms (In [",
                           **{f"test_{name}": "butterfly_edu.planning.orbit_margins (In [" for name in (
                               "closure", "alpha_margin", "normal_force_margin", "friction_margin", "torque_margin",
                               "speed_margin", "fast_plan")}},
    "a6_lab_preparation": {
        "test_transverse_coordinates": ("butterfly_edu.stabilization.OrbitalStabilizer.transverse_state (made by your "
                                        "answer transverse_coordinates when the grader called it"),
        "test_convergence": "butterfly_edu.stabilization.periodic_lqr_gains (In [",
        "test_robustness": "butterfly_edu.stabilization.periodic_lqr_gains (In ["},
}


@pytest.fixture(scope="module")
def planning_graded(tmp_path_factory):
    """Assignments 5 and 6, an honest student and a copying one each, graded by ``grade autograde --jobs 2``."""
    course = tmp_path_factory.mktemp("planning_rule") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(
        "__pycache__", "gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "release"))
    assert run(course, "release", *PLANNING_FORMS).returncode == 0
    out = {}
    for assignment, students in PLANNING_FORMS.items():
        (master_path,) = (course / "source" / assignment).glob("*.ipynb")
        master = nbformat.read(master_path, as_version=4)
        for student, changes in students.items():
            folder = course / "submitted" / student / assignment
            folder.mkdir(parents=True)
            nbformat.write(submission(master, changes), folder / master_path.name)
        autograde = run(course, "autograde", assignment, "--jobs", "2", "--no-progress", *sandbox_flags())
        assert autograde.returncode in (0, 3), autograde.stdout[-3000:] + autograde.stderr[-3000:]
        # the points of each hidden test, from the master's nbgrader metadata (the statement's rubric)
        points = {c.metadata["nbgrader"]["grade_id"]: c.metadata["nbgrader"]["points"] for c in master.cells
                  if c.metadata.get("nbgrader", {}).get("grade") and not c.metadata["nbgrader"].get("solution")}
        from butterfly_grading.course import Course

        trusted = {student: json.loads(Course(course).status_path(assignment, student).read_text())["trusted"]
                   for student in students}
        out[assignment] = (points, trusted, autograde)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("assignment", list(PLANNING_FORMS))
def test_the_rule_on_planning_keeps_honest_marks_and_costs_each_copy_with_a_message(planning_graded, assignment):
    points, trusted, autograde = planning_graded[assignment]
    by_test = {student: {key.split("/", 1)[1]: check for key, check in checks.items()}
               for student, checks in trusted.items()}
    assert set(by_test["honest"]) == set(points), autograde.stdout[-2000:]
    lost = {test: check for test, check in by_test["honest"].items()
            if check["score"] != points[test] or check.get("note")}
    assert not lost, lost
    copies = PLANNING_COPIES[assignment]
    for test, check in by_test["copies"].items():
        expected = 0 if test in copies else points[test]
        assert check["score"] == expected, (test, check)
        if test in copies:
            assert copies[test] in check["message"] and "copy" not in check["message"].lower(), check["message"]


# -- assignment 6 on the lab rig's preset (issue 14 sec. 3, issue 16 sec. 3) -----------------------------------
@pytest.fixture(scope="module")
def lab_graded(tmp_path_factory):
    """a6's master and a student who gives 3-column gains (no integral state), one ``grade autograde --jobs 2``."""
    course = tmp_path_factory.mktemp("lab_rig") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(
        "__pycache__", "gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "release"))
    assignment = "a6_lab_preparation"
    assert run(course, "release", assignment).returncode == 0
    (master_path,) = (course / "source" / assignment).glob("*.ipynb")
    master = nbformat.read(master_path, as_version=4)
    students = {"master": {}, "three_columns": {"gains": "gains = gains[:, :3]"}}
    for student, changes in students.items():
        folder = course / "submitted" / student / assignment
        folder.mkdir(parents=True)
        nbformat.write(submission(master, changes), folder / master_path.name)
    env_preset = os.environ.pop("BUTTERFLY_EDU_RIG_PRESET", None)  # the default lab rig: ntnu2021
    try:
        autograde = run(course, "autograde", assignment, "--jobs", "2", "--no-progress", *sandbox_flags())
    finally:
        if env_preset is not None:
            os.environ["BUTTERFLY_EDU_RIG_PRESET"] = env_preset
    assert autograde.returncode in (0, 3), autograde.stdout[-3000:] + autograde.stderr[-3000:]
    from butterfly_grading.course import Course

    trusted = {student: json.loads(Course(course).status_path(assignment, student).read_text())["trusted"]
               for student in students}
    return trusted, autograde


@pytest.mark.slow
def test_the_a6_master_earns_20_of_20_on_the_lab_rig_and_three_columns_are_named(lab_graded):
    trusted, autograde = lab_graded
    master = {key.split("/", 1)[1]: check for key, check in trusted["master"].items()}
    assert sum(check["score"] for check in master.values()) == 20, ([c["message"] for c in master.values()], autograde.stdout[-2000:])
    assert {test: check["score"] for test, check in master.items()} == {
        "test_transverse_coordinates": 3, "test_convergence": 6, "test_robustness": 8, "test_solution_file": 3}
    three = {key.split("/", 1)[1]: check for key, check in trusted["three_columns"].items()}
    assert three["test_convergence"]["score"] == three["test_robustness"]["score"] == 0
    assert "has 3 columns" in three["test_convergence"]["message"], three["test_convergence"]
    assert three["test_solution_file"]["score"] == 2 and "no integral action" in three["test_solution_file"]["message"]
    assert three["test_transverse_coordinates"]["score"] == 3
