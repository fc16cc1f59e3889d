"""Errata of the lecture slides: each slide formula as printed against the exact result.

The exact values come from routes that do not use the slide formulas: the
4-DOF model's Lagrange multipliers, finite differences of the ball's motion
and of the potential energy. Each test shows the slide's form fails where the
corrected one holds. docs/errata.md lists the same errata.
"""
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.lecture_model import LectureModel

ROBOT = be.ButterflyRobot()
P = ROBOT.params
RNG = np.random.default_rng(2015)
Y = np.array([0.0, 1.0])


def rotation(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def random_rolling_state():
    theta, phi = RNG.uniform(-3, 3), RNG.uniform(-3, 3)
    theta_d, phi_d = RNG.uniform(-3, 3, 2)
    u = RNG.uniform(-0.1, 0.1)
    return theta, phi, theta_d, phi_d, u


def exact_rolling(theta, phi, theta_d, phi_d, u):
    """State in lecture coordinates and the multipliers of the 4-DOF model."""
    point = ROBOT.curve.at_phi(phi)
    s = ROBOT.curve.s_from_phi(phi)
    s_d = point.s_phi * phi_d
    R = P.rolling_radius
    q4 = np.array([theta, s, 0.0, -s / R])
    dq4 = np.array([theta_d, s_d, 0.0, -s_d / R])
    ddq, forces = LectureModel(ROBOT).constrained_dynamics(q4, dq4, u)
    return point, s_d, ddq, forces


def test_erratum_1_kinetic_energy_has_a_half():
    """K = 1/2 qd^T M qd: the slide's qd^T M qd is twice the energy of the moving ball and frame."""
    theta, phi, theta_d, phi_d, _ = random_rolling_state()
    h = 1e-6
    q, dq = np.array([theta, phi]), np.array([theta_d, phi_d])
    r_d = (ROBOT.ball_position(q + h * dq) - ROBOT.ball_position(q - h * dq)) / (2 * h)
    spin_d = (ROBOT.ball_angle(q + h * dq) - ROBOT.ball_angle(q - h * dq)) / (2 * h)
    kinetic = 0.5 * P.mass * r_d @ r_d + 0.5 * P.ball_inertia * spin_d**2 + 0.5 * P.frame_inertia * theta_d**2
    quadratic_form = dq @ ROBOT.M(q) @ dq
    assert 0.5 * quadratic_form == pytest.approx(kinetic, rel=1e-7)
    assert quadratic_form == pytest.approx(2 * kinetic, rel=1e-7)  # the slide's K


def test_erratum_2_slide_normal_force_with_inward_normal_is_minus_f_n():
    """Slide: F_n = m(-rho.tau th_dd - rho.n th_d^2 - tau x k s_d^2 - 2 s_d th_d + g y.T n), n inward.

    With the slide's inward n (and theta_d^2, erratum 5) it evaluates to -F_n:
    negative at rest, so only the outward orientation fits ``F_n > 0``.
    """
    for _ in range(10):
        theta, phi, theta_d, phi_d, u = random_rolling_state()
        point, s_d, ddq, forces = exact_rolling(theta, phi, theta_d, phi_d, u)
        tau, rho = point.tangent, point.rho
        n_in = np.array([tau[1], -tau[0]])  # n(s) = [[0, 1], [-1, 0]] rho'
        k = -point.curvature * point.normal  # d tau / ds
        tau_cross_k = tau[0] * k[1] - tau[1] * k[0]
        slide = P.mass * (-rho @ tau * ddq[0] - rho @ n_in * theta_d**2 - tau_cross_k * s_d**2
                          - 2 * s_d * theta_d + P.gravity * Y @ rotation(theta) @ n_in)
        assert slide == pytest.approx(-forces["F_n"], rel=1e-8, abs=1e-12)
    # at rest on the waist: the slide's form gives -m g
    _, _, ddq, forces = exact_rolling(0.0, 0.0, 0.0, 0.0, 0.0)
    assert forces["F_n"] == pytest.approx(P.mass * P.gravity)


def test_erratum_3_gravity_vector_needs_the_rotation():
    """G = m g (y^T T' rho, y^T T tau s_phi); the slides' m g (y^T rho, y^T tau s_phi) drops T."""
    theta, phi = 0.8, 0.4
    q = np.array([theta, phi])
    h = 1e-6
    dU = [(ROBOT.potential_energy(q + h * e) - ROBOT.potential_energy(q - h * e)) / (2 * h) for e in np.eye(2)]
    point = ROBOT.curve.at_phi(phi)
    T = rotation(theta)
    T_prime = np.array([[-np.sin(theta), -np.cos(theta)], [np.cos(theta), -np.sin(theta)]])
    corrected = P.mass * P.gravity * np.array([Y @ T_prime @ point.rho, Y @ T @ point.tangent * point.s_phi])
    slide = P.mass * P.gravity * np.array([Y @ point.rho, Y @ point.tangent * point.s_phi])
    assert np.allclose(corrected, dU, rtol=1e-7)
    assert np.allclose(ROBOT.G(q), dU, rtol=1e-7)
    assert not np.allclose(slide, dU, rtol=1e-2)


def test_erratum_4_tangential_force_denominator():
    """F_t = J_b m ((rho x tau + R) th_dd - tau.rho th_d^2 + g y.T tau)/(J_b + m R^2); not /(1 + m R)."""
    for _ in range(10):
        theta, phi, theta_d, phi_d, u = random_rolling_state()
        point, s_d, ddq, forces = exact_rolling(theta, phi, theta_d, phi_d, u)
        rho, tau = point.rho, point.tangent
        R = P.rolling_radius
        bracket = (point.rho_cross_tangent + R) * ddq[0] - tau @ rho * theta_d**2 + P.gravity * Y @ rotation(theta) @ tau
        corrected = P.ball_inertia * P.mass * bracket / (P.ball_inertia + P.mass * R**2)
        slide = P.ball_inertia * P.mass * bracket / (1 + P.mass * R)
        assert corrected == pytest.approx(forces["F_t"], rel=1e-8, abs=1e-13)
        assert abs(slide - forces["F_t"]) > 0.5 * abs(forces["F_t"])


def test_erratum_5_sliding_disk_equation_mixes_normalisations():
    """Slide: rho.n th_dd + m s_dd - rho.tau th_d^2 + g y.T tau = 0; the m must go (all divided by m)."""
    model = LectureModel(ROBOT)
    for _ in range(10):
        theta, s, psi = RNG.uniform(-3, 3), RNG.uniform(-0.4, 0.4), RNG.uniform(-3, 3)
        theta_d, s_d, psi_d = RNG.uniform(-2, 2), RNG.uniform(-0.2, 0.2), RNG.uniform(-5, 5)
        q, dq = np.array([theta, s, 0.0, psi]), np.array([theta_d, s_d, 0.0, psi_d])
        ddq, _ = model.constrained_dynamics(q, dq, 0.01, constraints=("contact",))
        point = ROBOT.curve.at_s(s)
        rho, tau = point.rho, point.tangent
        rest = point.rho_cross_tangent * ddq[0] - rho @ tau * theta_d**2 + P.gravity * Y @ rotation(theta) @ tau
        assert rest + ddq[1] == pytest.approx(0.0, abs=1e-10)  # corrected
        assert abs(rest + P.mass * ddq[1]) > 1e-3 * abs(ddq[1])  # as printed


def test_slide_inertia_matrix_is_right_with_inward_normal_and_inward_w():
    """The slide's 4x4 M (n inward, w inward) equals ours (n outward, w outward) after w -> -w."""
    model = LectureModel(ROBOT)
    for _ in range(5):
        s, w = RNG.uniform(-0.4, 0.4), RNG.uniform(-3e-3, 3e-3)
        point = ROBOT.curve.at_s(s)
        rho, tau = point.rho, point.tangent
        n_in = np.array([tau[1], -tau[0]])
        k = -point.curvature * point.normal
        w_in = -w
        tau_x_k = tau[0] * k[1] - tau[1] * k[0]
        m, J_b, J_f = P.mass, P.ball_inertia, P.frame_inertia
        M12 = rho @ n_in + w_in - rho @ k * w_in + tau_x_k * w_in**2
        slide = m * np.array([
            [rho @ rho + w_in**2 + 2 * rho @ n_in * w_in + J_f / m + J_b / m, M12, -rho @ tau, J_b / m],
            [M12, 1 + k @ k * w_in**2 + 2 * tau_x_k * w_in, 0, 0],
            [-rho @ tau, 0, 1, 0],
            [J_b / m, 0, 0, J_b / m],
        ])
        flip = np.diag([1.0, 1.0, -1.0, 1.0])  # w_in = -w
        ours = model.M(np.array([0.0, s, w, 0.0]))
        assert np.allclose(flip @ slide @ flip, ours, rtol=1e-10, atol=1e-15)
