"""Symbolic derivations (sympy) against textbook cases, each other and the numeric models.

The key independent check is ``test_polar_route_agrees_with_robot_accelerations``: the
rolling model derived from scratch from the explicit edge ``r(p) = a - b cos 2p`` in
``(theta, p)`` (no Frenet shortcuts, no numeric geometry) predicts the same accelerations
as the numeric robot in ``(theta, phi)``, after converting the state with the polar angle
``phi = atan2(rho_x, rho_y)`` differentiated exactly by sympy.
"""
import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import butterfly_edu as be
from butterfly_edu.lecture_model import LectureModel
from butterfly_edu.symbolic import (
    christoffel_matrix,
    curve_derivative,
    gravity_vector,
    inertia_matrix,
    lecture_model,
    polar_rolling_model,
    rolling_model,
    rotation,
)

ROBOTS = {name: be.ButterflyRobot.preset(name) for name in ("icra2015", "ntnu2021")}
ICRA = ROBOTS["icra2015"]


# --------------------------------------------------------------------------------------
# Fixtures: derivations and lambdified functions, built once
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lecture():
    return lecture_model()


@pytest.fixture(scope="module")
def rolling():
    return rolling_model(coordinate="phi")


def _parameter_symbols(c):
    return (c.m, c.J_b, c.J_f, c.R, c.g)


def _numbers(params):
    return (params.mass, params.ball_inertia, params.frame_inertia, params.rolling_radius, params.gravity)


@pytest.fixture(scope="module")
def lecture_fn(lecture):
    """M, C, G and M_dot - 2C of the lecture model as functions of
    (q, qd, m, J_b, J_f, R, g, rho_t, rho_n, zeta, kappa, kappa_s)."""
    c = lecture.symbols
    q, qd = lecture.coordinates, lecture.velocities
    # d/dt M along the motion: sum_i dM/dq_i qd_i, with the Frenet rules for s
    M_dot = sum((lecture.M.applyfunc(lambda e, x=x: curve_derivative(e, c, x)) * xd for x, xd in zip(q, qd)), sp.zeros(4, 4))
    args = (*q, *qd, *_parameter_symbols(c), c.rho_t, c.rho_n, c.zeta, c.kappa, c.kappa_s)
    return {
        "M": sp.lambdify(args, lecture.M, "numpy"),
        "C": sp.lambdify(args, lecture.C, "numpy"),
        "G": sp.lambdify(args, lecture.G, "numpy"),
        "N": sp.lambdify(args, M_dot - 2 * lecture.C, "numpy"),
        "K": sp.lambdify(args, lecture.K, "numpy"),
        "M_dot": M_dot,
    }


@pytest.fixture(scope="module")
def rolling_fn(rolling):
    c = rolling.symbols
    args = (*rolling.coordinates, *rolling.velocities, *_parameter_symbols(c), c.rho_t, c.rho_n, c.zeta, c.kappa, c.s_phi, c.s_phiphi)
    return {name: sp.lambdify(args, getattr(rolling, name), "numpy") for name in ("M", "C", "G", "K")}


def _frenet_at_s(curve, s):
    """Frenet data of the numeric ball-centre curve, as the lecture's symbols expect."""
    pt = curve.at_s(s)
    tau = pt.tangent
    return (float(pt.rho_dot_tangent), float(pt.rho_dot_normal), math.atan2(tau[1], tau[0]), float(pt.curvature), float(pt.curvature_ds))


def _frenet_at_phi(curve, phi):
    pt = curve.at_phi(phi)
    tau = pt.tangent
    return (float(pt.rho_dot_tangent), float(pt.rho_dot_normal), math.atan2(tau[1], tau[0]), float(pt.curvature), float(pt.s_phi), float(pt.s_phiphi))


# --------------------------------------------------------------------------------------
# christoffel_matrix on textbook cases
# --------------------------------------------------------------------------------------
def test_christoffel_double_pendulum():
    """Planar double pendulum in absolute angles (q1, q2), point masses m1, m2 on rods
    l1, l2: M = [[(m1+m2) l1^2, m2 l1 l2 cos(q1-q2)], [., m2 l2^2]] and the textbook
    C = [[0, m2 l1 l2 sin(q1-q2) q2d], [-m2 l1 l2 sin(q1-q2) q1d, 0]]; M is derived here from
    the positions of the two masses."""
    q1, q2, q1d, q2d, m1, m2, l1, l2, g = sp.symbols("q1 q2 q1d q2d m1 m2 l1 l2 g", real=True)
    x1, y1 = l1 * sp.sin(q1), -l1 * sp.cos(q1)
    x2, y2 = x1 + l2 * sp.sin(q2), y1 - l2 * sp.cos(q2)
    vel = lambda e: sp.diff(e, q1) * q1d + sp.diff(e, q2) * q2d  # noqa: E731
    K = sp.Rational(1, 2) * m1 * (vel(x1) ** 2 + vel(y1) ** 2) + sp.Rational(1, 2) * m2 * (vel(x2) ** 2 + vel(y2) ** 2)
    M = inertia_matrix(sp.expand(K), (q1d, q2d)).applyfunc(sp.trigsimp)
    M_expected = sp.Matrix([[(m1 + m2) * l1**2, m2 * l1 * l2 * sp.cos(q1 - q2)], [m2 * l1 * l2 * sp.cos(q1 - q2), m2 * l2**2]])
    assert (M - M_expected).applyfunc(lambda e: sp.simplify(sp.expand_trig(e))) == sp.zeros(2, 2)
    C = christoffel_matrix(M_expected, (q1, q2), (q1d, q2d))
    S = m2 * l1 * l2 * sp.sin(q1 - q2)
    assert (C - sp.Matrix([[0, S * q2d], [-S * q1d, 0]])).applyfunc(sp.simplify) == sp.zeros(2, 2)
    G = gravity_vector(m1 * g * y1 + m2 * g * y2, (q1, q2))
    assert (G - sp.Matrix([(m1 + m2) * g * l1 * sp.sin(q1), m2 * g * l2 * sp.sin(q2)])).applyfunc(sp.simplify) == sp.zeros(2, 1)


def test_christoffel_point_mass_in_polar_coordinates():
    """A point mass in polar coordinates (r, theta): M = diag(m, m r^2),
    C q_d = (-m r thd^2, 2 m r rd thd) (centripetal and Coriolis terms), C = [[0, -m r thd], [m r thd, m r rd]]."""
    r, th, rd, thd, m = sp.symbols("r theta r_d theta_d m", real=True)
    C = christoffel_matrix(sp.diag(m, m * r**2), (r, th), (rd, thd))
    assert C == sp.Matrix([[0, -m * r * thd], [m * r * thd, m * r * rd]])
    assert sp.expand(C * sp.Matrix([rd, thd]) - sp.Matrix([-m * r * thd**2, 2 * m * r * rd * thd])) == sp.zeros(2, 1)


# --------------------------------------------------------------------------------------
# Structure of the lecture model
# --------------------------------------------------------------------------------------
LECTURE_STATE = dict(
    theta=st.floats(-7, 7), s=st.floats(-1, 1), w=st.floats(-0.02, 0.02), psi=st.floats(-7, 7),
    vel=st.lists(st.floats(-10, 10), min_size=4, max_size=4),
    m=st.floats(1e-3, 1.0), J_b=st.floats(1e-8, 1e-2), J_f=st.floats(1e-5, 1e-1), R=st.floats(1e-3, 0.05),
    rho_t=st.floats(-0.2, 0.2), rho_n=st.floats(-0.2, 0.2), zeta=st.floats(-7, 7),
    kappa=st.floats(-40, 40), kappa_s=st.floats(-2000, 2000),
)


@settings(max_examples=60, deadline=None)
@given(**LECTURE_STATE)
def test_lecture_M_symmetric_positive_definite_and_passive(lecture_fn, theta, s, w, psi, vel, m, J_b, J_f, R, rho_t, rho_n, zeta, kappa, kappa_s):
    """At random values of every symbol (any curve, |kappa w| < 0.95): M is symmetric and
    positive definite, and M_dot - 2C is skew-symmetric, with M_dot = sum_i dM/dq_i qd_i
    taken with the curve derivative for s (Frenet rules, d kappa/ds = kappa_s)."""
    if abs(kappa * w) > 0.95:
        w = 0.95 * w / abs(kappa * w) * 0.9
    args = (theta, s, w, psi, *vel, m, J_b, J_f, R, 9.81, rho_t, rho_n, zeta, kappa, kappa_s)
    M = np.array(lecture_fn["M"](*args), dtype=float)
    assert np.allclose(M, M.T, rtol=0, atol=0)
    eigenvalues = np.linalg.eigvalsh(M)
    assert eigenvalues.min() > 0, eigenvalues
    N = np.array(lecture_fn["N"](*args), dtype=float)
    scale = max(1.0, np.max(np.abs(N)))
    assert np.max(np.abs(N + N.T)) < 1e-12 * scale
    # M_dot - 2C is a genuine (non-zero) skew matrix here, not trivially zero
    K = float(lecture_fn["K"](*args))
    assert K == pytest.approx(0.5 * np.asarray(vel) @ M @ np.asarray(vel), rel=1e-10, abs=1e-300)


def test_lecture_M_dot_minus_2C_is_skew_symbolically(lecture, lecture_fn):
    """The same passivity property as an identity in all symbols: expand(N + N^T) = 0."""
    N = lecture_fn["M_dot"] - 2 * lecture.C
    assert (N + N.T).applyfunc(lambda e: sp.expand(e)) == sp.zeros(4, 4)
    assert N != sp.zeros(4, 4)


def test_erratum_1_kinetic_energy_has_one_half(lecture):
    """Erratum 1: K = 1/2 qd^T M qd. The slide's K = qd^T M qd (no 1/2) is twice the
    kinetic energy."""
    qd = sp.Matrix(lecture.velocities)
    quadratic = (qd.T * lecture.M * qd)[0]
    assert sp.simplify(sp.expand(lecture.K - quadratic / 2)) == 0
    assert sp.simplify(sp.expand(quadratic - 2 * lecture.K)) == 0
    assert sp.simplify(sp.expand(quadratic - lecture.K)) != 0


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(-7, 7), s=st.floats(-1, 1), w=st.floats(-5e-3, 5e-3), vel=st.lists(st.floats(-5, 5), min_size=4, max_size=4))
def test_lecture_kinetic_energy_from_finite_difference_velocity(lecture_fn, theta, s, w, vel):
    """Physical meaning of M (and of the 1/2): on the icra2015 curve, the ball centre
    r = T(theta)(rho(s) + n(s) w) moved along q + t qd has a finite-difference velocity v with
    1/2 m |v|^2 + 1/2 J_b (thd + psid)^2 + 1/2 J_f thd^2 = 1/2 qd^T M qd."""
    params = ICRA.params
    curve = ICRA.curve
    qd = np.asarray(vel)

    def position(t):
        th, ss, ww = theta + t * qd[0], s + t * qd[1], w + t * qd[2]
        pt = curve.at_s(ss)
        local = pt.rho + pt.normal * ww
        return np.array([math.cos(th) * local[0] - math.sin(th) * local[1], math.sin(th) * local[0] + math.cos(th) * local[1]])

    h = 1e-5
    v = (-position(2 * h) + 8 * position(h) - 8 * position(-h) + position(-2 * h)) / (12 * h)
    K_true = 0.5 * params.mass * v @ v + 0.5 * params.ball_inertia * (qd[0] + qd[3]) ** 2 + 0.5 * params.frame_inertia * qd[0] ** 2
    args = (theta, s, w, 0.0, *qd, *_numbers(params), *_frenet_at_s(curve, s))
    M = np.array(lecture_fn["M"](*args), dtype=float)
    assert 0.5 * qd @ M @ qd == pytest.approx(K_true, rel=1e-7, abs=1e-14)


def test_erratum_3_gravity_of_rolling_model(rolling):
    """Erratum 3: with the rotation, G = m g (y^T T'(theta) rho, y^T T(theta) tau s_phi)."""
    c = rolling.symbols
    y = sp.Matrix([0, 1])
    T = rotation(c.theta)
    expected = c.m * c.g * sp.Matrix([(y.T * T.diff(c.theta) * c.rho)[0], (y.T * T * c.tangent)[0] * c.s_phi])
    assert (rolling.G - expected).applyfunc(lambda e: sp.simplify(sp.expand_trig(e))) == sp.zeros(2, 1)


# --------------------------------------------------------------------------------------
# Symbolic versus numeric
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(ROBOTS))
@settings(max_examples=30, deadline=None)
@given(
    theta=st.floats(-7, 7), s=st.floats(-1.5, 1.5), w=st.floats(-4.9e-3, 4.9e-3), psi=st.floats(-7, 7),
    vel=st.lists(st.floats(-10, 10), min_size=4, max_size=4),
)
def test_lecture_model_symbolic_matches_numeric(lecture_fn, name, theta, s, w, psi, vel):
    """The lambdified lecture_model() with the Frenet data of the robot's ball-centre curve
    (rho_t = rho.tau, rho_n = rho.n, zeta = atan2(tau_y, tau_x), kappa, kappa_s) gives the same
    M, C and G as LectureModel(robot), for |w| < 5 mm."""
    robot = ROBOTS[name]
    model = LectureModel(robot)
    q = np.array([theta, s, w, psi])
    qd = np.asarray(vel)
    args = (*q, *qd, *_numbers(robot.params), *_frenet_at_s(robot.curve, s))
    M = np.array(lecture_fn["M"](*args), dtype=float)
    C = np.array(lecture_fn["C"](*args), dtype=float)
    G = np.array(lecture_fn["G"](*args), dtype=float).reshape(-1)
    assert np.allclose(model.M(q), M, rtol=1e-10, atol=1e-12 * np.max(np.abs(M)))
    assert np.allclose(model.C(q, qd), C, rtol=1e-9, atol=1e-11 * max(np.max(np.abs(C)), 1e-12))
    assert np.allclose(model.G(q), G, rtol=1e-10, atol=1e-12 * np.max(np.abs(G)))


@pytest.mark.parametrize("name", sorted(ROBOTS))
@settings(max_examples=30, deadline=None)
@given(theta=st.floats(-7, 7), phi=st.floats(-7, 7), theta_d=st.floats(-10, 10), phi_d=st.floats(-10, 10))
def test_rolling_model_symbolic_matches_robot(rolling_fn, name, theta, phi, theta_d, phi_d):
    """rolling_model(coordinate="phi") lambdified with the geometry of robot.curve.at_phi
    (rho_t, rho_n, zeta, kappa, s_phi, s_phiphi) gives the robot's M, C and G in (theta, phi)."""
    robot = ROBOTS[name]
    q, qd = np.array([theta, phi]), np.array([theta_d, phi_d])
    args = (*q, *qd, *_numbers(robot.params), *_frenet_at_phi(robot.curve, phi))
    M = np.array(rolling_fn["M"](*args), dtype=float)
    C = np.array(rolling_fn["C"](*args), dtype=float)
    G = np.array(rolling_fn["G"](*args), dtype=float).reshape(-1)
    # Absolute tolerances from the model's own scales, not the value at this state: where a term
    # vanishes (phi = 1e-252, or zero speed) round-off of 1e-19 is exact to 16 digits of its scale.
    rho_max = float(np.max(np.linalg.norm(robot.curve.rho_at_p(np.linspace(0, 2 * np.pi, 64)), axis=0)))
    force_scale = robot.params.mass * robot.params.gravity * rho_max
    M_scale = float(np.max(np.abs(M)))
    assert np.allclose(robot.M(q), M, rtol=1e-10, atol=1e-13 * M_scale)
    assert np.allclose(robot.C(q, qd), C, rtol=1e-9, atol=1e-11 * M_scale * max(float(np.max(np.abs(qd))), 1.0))
    assert np.allclose(robot.G(q), G, rtol=1e-10, atol=1e-12 * force_scale)
    assert float(robot.kinetic_energy(q, qd)) == pytest.approx(float(rolling_fn["K"](*args)), rel=1e-10, abs=1e-15)


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(-7, 7), phi=st.floats(-7, 7), vel=st.lists(st.floats(-5, 5), min_size=2, max_size=2))
def test_rolling_kinetic_energy_from_finite_difference_velocity(rolling_fn, theta, phi, vel):
    """The rolling model's K in (theta, phi) is the ball's translational energy (finite
    differences of T(theta) rho(phi)) plus its spin J_b (thd + psid)^2 / 2 with
    psi = -s/R, plus the frame's J_f thd^2 / 2."""
    params, curve = ICRA.params, ICRA.curve
    qd = np.asarray(vel)

    def position(t):
        th = theta + t * qd[0]
        rho = curve.rho_at_p(curve.p_from_phi(phi + t * qd[1]))
        return np.array([math.cos(th) * rho[0] - math.sin(th) * rho[1], math.sin(th) * rho[0] + math.cos(th) * rho[1]])

    h = 1e-5
    d = lambda f: (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)  # noqa: E731
    v = d(position)
    s_d = d(lambda t: float(curve.s_from_phi(phi + t * qd[1])))
    spin = qd[0] - s_d / params.rolling_radius
    K_true = 0.5 * params.mass * v @ v + 0.5 * params.ball_inertia * spin**2 + 0.5 * params.frame_inertia * qd[0] ** 2
    args = (theta, phi, *qd, *_numbers(params), *_frenet_at_phi(curve, phi))
    assert float(rolling_fn["K"](*args)) == pytest.approx(K_true, rel=1e-7, abs=1e-14)


# --------------------------------------------------------------------------------------
# The two symbolic routes: polar model in (theta, p) versus the robot in (theta, phi)
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def polar_fn():
    """polar_rolling_model for the icra2015 butterfly, lambdified, with the exact
    phi(p) = atan2(rho_x, rho_y) of its own ball-centre position and two p-derivatives.

    The derivation runs once per module."""
    p = sp.Symbol("p", real=True)
    params = ICRA.params
    a, b = sp.Float(0.1095, 30), sp.Float(0.0405, 30)
    numbers = dict(zip(("m", "J_b", "J_f", "R", "g"), _numbers(params)))
    model = polar_rolling_model(a - b * sp.cos(2 * p), p, params=numbers)
    theta = model.coordinates[0]
    args = (*model.coordinates, *model.velocities)
    rho = model.position.subs({theta: 0})
    assert {x.name for x in rho.free_symbols} == {"p"}  # params reach the position too
    phi = sp.atan2(rho[0], rho[1])
    return {
        "MCG": sp.lambdify(args, [model.M, model.C, model.G], "numpy", cse=True),
        "phi": sp.lambdify(p, [phi, phi.diff(p), phi.diff(p, 2)], "numpy", cse=True),
        "model": model,
    }


def _polar_states():
    rng = np.random.default_rng(20150526)
    for _ in range(12):
        theta, p = rng.uniform(-7, 7, size=2)
        theta_d, p_d = rng.uniform(-6, 6, size=2)
        u = rng.uniform(-0.1, 0.1)
        yield theta, p, theta_d, p_d, u
    yield 0.0, 0.0, 0.0, 0.0, 0.0  # resting on the waist
    yield 0.3, math.pi / 2, 0.0, 3.0, 0.05  # on top of a lobe


@pytest.mark.slow
def test_polar_route_agrees_with_robot_accelerations(polar_fn):
    """The key independent check of the (theta, phi) model. The polar model for
    r = 0.1095 - 0.0405 cos 2p, derived from scratch in (theta, p), gives (theta_dd, p_dd)
    under a torque u. The numeric robot, in phi = phi(p) with phi_d = phi_p p_d, must give
    the same theta_dd and phi_dd = phi_p p_dd + phi_pp p_d^2 (phi_p, phi_pp exact by sympy,
    and cross-checked against finite differences of curve.phi_from_p), to 1e-9."""
    curve = ICRA.curve
    for theta, p, theta_d, p_d, u in _polar_states():
        M, C, G = (np.array(x, dtype=float) for x in polar_fn["MCG"](theta, p, theta_d, p_d))
        theta_dd, p_dd = np.linalg.solve(M, np.array([u, 0.0]) - C @ np.array([theta_d, p_d]) - G.reshape(-1))
        phi_ref, phi_p, phi_pp = (float(x) for x in polar_fn["phi"](p))
        phi = float(curve.phi_from_p(p))
        assert math.remainder(phi - phi_ref, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        h = 1e-3
        f = lambda x: float(curve.phi_from_p(x))  # noqa: E731
        fd_p = (-f(p + 2 * h) + 8 * f(p + h) - 8 * f(p - h) + f(p - 2 * h)) / (12 * h)
        fd_pp = (-f(p + 2 * h) + 16 * f(p + h) - 30 * f(p) + 16 * f(p - h) - f(p - 2 * h)) / (12 * h * h)
        assert fd_p == pytest.approx(phi_p, rel=1e-9)
        assert fd_pp == pytest.approx(phi_pp, abs=1e-7)
        pt = curve.at_p(p)
        assert float(pt.s_p / pt.s_phi) == pytest.approx(phi_p, rel=1e-12)  # phi_d = p_d s_p / s_phi
        phi_d = phi_p * p_d
        robot_theta_dd, robot_phi_dd = ICRA.forward_dynamics((theta, phi), (theta_d, phi_d), u)
        expected_phi_dd = phi_p * p_dd + phi_pp * p_d**2
        state = dict(theta=theta, p=p, theta_d=theta_d, p_d=p_d, u=u)
        # the two routes agree to ~1e-14; 1e-9 leaves room for rounding only (a 0.1 % change
        # of J_b shows up as ~1e-2, dropping phi_pp p_d^2 as ~1)
        assert float(robot_theta_dd) == pytest.approx(theta_dd, rel=1e-9, abs=1e-12), state
        assert float(robot_phi_dd) == pytest.approx(expected_phi_dd, rel=1e-9, abs=1e-12), state


@pytest.mark.slow
def test_polar_route_energy_matches_robot(polar_fn):
    """The polar model's K and U at (theta, p) equal the robot's energy at the same physical
    state (theta, phi(p)), (theta_d, phi_p p_d)."""
    model = polar_fn["model"]
    energy = sp.lambdify((*model.coordinates, *model.velocities), model.K + model.U, "numpy", cse=True)
    for theta, p, theta_d, p_d, _ in _polar_states():
        _, phi_p, _ = (float(x) for x in polar_fn["phi"](p))
        phi = float(ICRA.curve.phi_from_p(p))
        expected = float(energy(theta, p, theta_d, p_d))
        assert float(ICRA.energy((theta, phi), (theta_d, phi_p * p_d))) == pytest.approx(expected, rel=1e-9, abs=1e-12)
