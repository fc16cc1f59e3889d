"""Physics checks of the rolling model in (theta, phi), by independent means.

Each test names the physical example it checks. None of them re-uses the
formula under test: energy balance, Newton-Euler with finite-differenced
ball motion, closed-form special cases and the 4-DOF model with multipliers.
"""
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import cumulative_simpson
from hypothesis import given, settings
from hypothesis import strategies as st

import butterfly_edu as be
from butterfly_edu.lecture_model import LectureModel
from butterfly_edu.simulation import simulate

ROBOT = be.ButterflyRobot()
NTNU = be.ButterflyRobot.preset("ntnu2021")
PHI = sp.Symbol("phi")

angles = st.floats(-np.pi, np.pi)
speeds = st.floats(-4.0, 4.0)
torques = st.floats(-0.1, 0.1)


def rotation(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


@pytest.mark.parametrize("robot", [ROBOT, NTNU], ids=["icra2015", "ntnu2021"])
def test_energy_is_conserved_without_torque(robot):
    """Free frame, no torque: 10 s of rolling keep K + U constant to 1e-8."""
    result = simulate(robot, None, (0.0, 0.3, 0.0, 0.0), 10.0, rtol=1e-12, atol=1e-14,
                      stop_on_contact_loss=False, stop_on_slip=False)
    assert result.t[-1] == pytest.approx(10.0)
    energy = robot.energy(result.q, result.dq)
    scale = robot.params.mass * robot.params.gravity * 0.15  # m g times the frame's size
    assert np.max(np.abs(energy - energy[0])) / scale < 1e-8
    # the motion is not trivial: the ball moved and the frame turned
    assert np.ptp(result.phi) > 0.5 and np.ptp(result.theta) > 0.05


def test_power_balance_with_torque():
    """A damping-plus-bias torque: E(t) - E(0) equals the work of u on the frame."""
    def controller(t, x):
        return 0.004 * np.sin(3 * t) - 0.002 * x[2]

    t_eval = np.linspace(0.0, 3.0, 6001)
    result = simulate(ROBOT, controller, (0.0, 0.2, 0.5, 0.0), 3.0, t_eval=t_eval, rtol=1e-12, atol=1e-14,
                      stop_on_contact_loss=False, stop_on_slip=False)
    energy = ROBOT.energy(result.q, result.dq)
    power = result.torque * result.theta_d
    work = cumulative_simpson(power, x=result.t, initial=0.0)
    assert np.max(np.abs(energy - energy[0] - work)) < 1e-7 * np.max(np.abs(work))
    assert np.max(np.abs(work)) > 1e-4  # the torque did real work


def test_instantaneous_power_equals_torque_times_frame_speed():
    """dE/dt = u theta_d at random states, with dE/dt from a finite difference along the flow."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform([-3, -3], [3, 3])
        dq = rng.uniform([-3, -3], [3, 3])
        u = rng.uniform(-0.1, 0.1)
        ddq = ROBOT.forward_dynamics(q, dq, u)
        h = 1e-5
        forward = ROBOT.energy(q + h * dq + 0.5 * h * h * ddq, dq + h * ddq)
        backward = ROBOT.energy(q - h * dq + 0.5 * h * h * ddq, dq - h * ddq)
        assert (forward - backward) / (2 * h) == pytest.approx(u * dq[0], rel=1e-5, abs=1e-9)


def _finite_difference_motion(robot, state, torque, h=2e-4):
    """Ball centre, frame angle and ball spin angle at t = 0, +-h, +-2h by simulation."""
    t_eval = np.array([0, h, 2 * h, 3 * h, 4 * h])
    result = simulate(robot, lambda t, x: torque, state, 4 * h, t_eval=t_eval, rtol=1e-13, atol=1e-15,
                      stop_on_contact_loss=False, stop_on_slip=False)
    position = robot.ball_position(result.q)
    spin = robot.ball_angle(result.q)
    weights = np.array([-1, 16, -30, 16, -1]) / (12 * h * h)  # 4th-order second derivative at t = 2h
    return result, 2, position @ weights, result.theta @ weights, spin @ weights


@settings(max_examples=15, deadline=None)
@given(angles, st.floats(-1.5, 1.5), speeds, speeds, torques)
def test_newton_euler_cross_check(theta, phi, theta_d, phi_d, u):
    """Contact force = m r_dd - m g_vec; frame torque and ball spin balances hold with it."""
    params = ROBOT.params
    result, i, r_dd, theta_dd, spin_dd = _finite_difference_motion(ROBOT, (theta, phi, theta_d, phi_d), u)
    q = result.q[:, i]
    dq = result.dq[:, i]
    force = params.mass * r_dd + params.mass * params.gravity * np.array([0.0, 1.0])
    point = ROBOT.curve.at_phi(q[1])
    T = rotation(q[0])
    normal, tangent = T @ point.normal, T @ point.tangent
    F_n, F_t = ROBOT.contact_forces(q, dq, u)
    scale = params.mass * params.gravity
    assert force @ normal == pytest.approx(F_n, abs=2e-6 * scale)
    assert force @ tangent == pytest.approx(F_t, abs=2e-6 * scale)
    # Frame: J_f theta_dd = u + torque of the ball's reaction -force at the contact point.
    contact = T @ (point.rho - params.rolling_radius * point.normal)
    assert params.frame_inertia * theta_dd == pytest.approx(u + cross(contact, -force), abs=1e-8)
    # Ball: J_b (d^2/dt^2 of its absolute angle) = torque of the force about its centre.
    lever = -params.rolling_radius * normal
    assert params.ball_inertia * spin_dd == pytest.approx(cross(lever, force), abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(angles, st.floats(-6, 6), speeds, speeds, torques)
def test_rolling_model_equals_constrained_lecture_model(theta, phi, theta_d, phi_d, u):
    """2-DOF (theta, phi) = 4-DOF with w = 0, psi = -s/R imposed; multipliers = (F_n, F_t)."""
    R = ROBOT.params.rolling_radius
    point = ROBOT.curve.at_phi(phi)
    s = ROBOT.curve.s_from_phi(phi)
    s_d = point.s_phi * phi_d
    q4 = np.array([theta, s, 0.0, -s / R])
    dq4 = np.array([theta_d, s_d, 0.0, -s_d / R])
    accelerations, forces = LectureModel(ROBOT).constrained_dynamics(q4, dq4, u)
    theta_dd, phi_dd = ROBOT.forward_dynamics((theta, phi), (theta_d, phi_d), u)
    assert accelerations[0] == pytest.approx(theta_dd, rel=1e-9, abs=1e-9)
    assert accelerations[1] == pytest.approx(point.s_phi * phi_dd + point.s_phiphi * phi_d**2, rel=1e-9, abs=1e-9)
    assert accelerations[2] == pytest.approx(0.0, abs=1e-9)
    assert accelerations[3] == pytest.approx(-accelerations[1] / R, rel=1e-9)
    F_n, F_t = ROBOT.contact_forces((theta, phi), (theta_d, phi_d), u)
    assert forces["F_n"] == pytest.approx(F_n, rel=1e-8, abs=1e-12)
    assert forces["F_t"] == pytest.approx(F_t, rel=1e-8, abs=1e-12)


def test_mass_matrix_derivative_minus_two_c_is_skew():
    """M_dot - 2 C is skew-symmetric (passivity), M_dot by a finite difference along phi."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-3, 3, 2)
        dq = rng.uniform(-3, 3, 2)
        h = 1e-6
        M_dot = (ROBOT.M(q + h * dq) - ROBOT.M(q - h * dq)) / (2 * h)
        N = M_dot - 2 * ROBOT.C(q, dq)
        roundoff = 1e-9 * np.abs(ROBOT.M(q)).max() * np.abs(dq).max()  # of the finite difference
        assert np.abs(N).max() > 1e3 * roundoff
        assert np.allclose(N + N.T, 0, atol=roundoff)


def test_arrays_broadcast_like_scalars():
    """A (phi, phi_d) grid gives the same forces as point-by-point calls."""
    phi = np.linspace(-1, 1, 7)[:, None]
    phi_d = np.linspace(-2, 2, 5)[None, :]
    theta = 0.1 * phi
    q = (theta, phi)
    dq = (np.zeros_like(phi_d) + 0.3, phi_d)
    F_n, F_t = ROBOT.contact_forces(q, dq, 0.01)
    assert F_n.shape == (7, 5)
    i, j = 4, 2
    single = ROBOT.contact_forces((theta[i, 0], phi[i, 0]), (0.3, phi_d[0, j]), 0.01)
    assert F_n[i, j] == pytest.approx(single[0]) and F_t[i, j] == pytest.approx(single[1])
    assert ROBOT.M((theta, np.broadcast_to(phi, (7, 5)))).shape == (2, 2, 7, 5)


def test_bad_state_shapes_are_named():
    with pytest.raises(ValueError, match=r"q must have shape \(2, ...\)"):
        ROBOT.M([0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="non-finite"):
        ROBOT.contact_forces((0.0, np.nan), (0.0, 0.0), 0.0)


def test_static_normal_force_on_top_of_waist():
    """At rest on top of the waist (theta = phi = 0) the frame carries the ball's weight."""
    F_n, F_t = ROBOT.contact_forces((0.0, 0.0), (0.0, 0.0), 0.0)
    assert F_n == pytest.approx(ROBOT.params.mass * ROBOT.params.gravity, rel=1e-12)
    assert F_t == pytest.approx(0.0, abs=1e-15)


def test_circular_frame_held_still_is_a_rolling_pendulum():
    """b = 0: a ball rolling on a held circle obeys (m + J_b/R^2) L phi_dd = m g sin(phi), L = a + R."""
    params = be.preset("icra2015").replace(shape=be.Butterfly(0.1, 0.0))
    robot = be.ButterflyRobot(params)
    L = 0.1 + params.rolling_radius
    held = robot.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    phi = np.linspace(-3, 3, 13)
    m_e = params.mass + params.ball_inertia / params.rolling_radius**2
    assert np.allclose(held.phi_dd(phi, 1.7), params.mass * params.gravity * np.sin(phi) / (m_e * L), rtol=1e-10)
    # The centripetal balance gives the normal force: F_n = m g cos(phi) - m L phi_d^2.
    F_n, F_t = held.contact_forces(phi, 1.7)
    assert np.allclose(F_n, params.mass * (params.gravity * np.cos(phi) - L * 1.7**2), rtol=1e-10, atol=1e-14)
    # Ball spin: J_b omega_dot = R F_t with omega = -L phi_dd / R (no slip on a held circle).
    assert np.allclose(F_t, -params.ball_inertia * L * held.phi_dd(phi, 1.7) / params.rolling_radius**2, rtol=1e-9)


def test_ball_on_held_frame_has_effective_mass():
    """Held frame, any shape: s_dd = -g tau_y / (1 + J_b/(m R^2)) (rolling down a fixed curve)."""
    held = ROBOT.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    phi = np.linspace(-2.5, 2.5, 21)
    phi_d = 1.3
    point = ROBOT.curve.at_phi(phi)
    s_dd = point.s_phi * held.phi_dd(phi, phi_d) + point.s_phiphi * phi_d**2
    params = ROBOT.params
    expected = -params.gravity * point.tangent[1] / (1 + params.ball_inertia / (params.mass * params.rolling_radius**2))
    assert np.allclose(s_dd, expected, rtol=1e-10, atol=1e-12)


def test_point_mass_limit_needs_no_friction():
    """J_b -> 0: F_t -> 0 and, on a held frame, F_n = m (g n_y - kappa s_d^2) (bead on a wire)."""
    params = ROBOT.params.replace(ball_inertia=1e-15)
    robot = be.ButterflyRobot(params)
    held = robot.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    phi = np.linspace(-2.0, 2.0, 17)
    phi_d = 2.1
    F_n, F_t = held.contact_forces(phi, phi_d)
    point = robot.curve.at_phi(phi)
    s_d = point.s_phi * phi_d
    assert np.max(np.abs(F_t)) < 1e-6 * params.mass * params.gravity
    assert np.allclose(F_n, params.mass * (params.gravity * point.normal[1] - point.curvature * s_d**2), rtol=1e-9)


def test_equilibria_with_the_frame_held_at_zero():
    """theta held at 0: stable at phi = 0 (top of the waist), unstable on either side."""
    held = ROBOT.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    phi = np.linspace(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 20001)
    gamma = held.coefficients(phi)[2]
    zeros = phi[:-1][np.sign(gamma[:-1]) != np.sign(gamma[1:])]
    assert len(zeros) == 3
    left, middle, right = zeros
    assert middle == pytest.approx(0.0, abs=1e-3) and left == pytest.approx(-right, abs=1e-3)
    h = 1e-5
    for phi_eq, stable in ((middle, True), (left, False), (right, False)):
        alpha = held.coefficients(phi_eq)[0]
        stiffness = (held.coefficients(phi_eq + h)[2] - held.coefficients(phi_eq - h)[2]) / (2 * h) / alpha
        assert (stiffness > 0) == stable


def test_top_of_waist_is_unstable_with_the_frame_free():
    """u = 0, frame free: (0, 0) is an equilibrium, unstable since U_theta_theta = -m g rho_y < 0."""
    q0 = np.zeros(2)
    assert np.allclose(ROBOT.forward_dynamics(q0, q0, 0.0), 0.0, atol=1e-14)
    h = 1e-6
    stiffness = np.column_stack([(ROBOT.G(q0 + h * e) - ROBOT.G(q0 - h * e)) / (2 * h) for e in np.eye(2)])
    rho_y = ROBOT.curve.at_phi(0.0).rho[1]
    assert stiffness[0, 0] == pytest.approx(-ROBOT.params.mass * ROBOT.params.gravity * rho_y, rel=1e-6)
    eigenvalues = np.linalg.eigvals(np.linalg.solve(ROBOT.M(q0), -stiffness))  # q_dd = -M^-1 K q
    assert np.max(eigenvalues.real) > 0


def test_centre_arc_length_against_edge_arc_length():
    """The edge-arc variant (psi = -s_edge/R) misstates the ball's spin by the factor 1 + R kappa.

    Over one lap the centre-arc model spins the ball L_rho / R times; the
    edge-arc variant L_edge / R. In the waist the local rate differs by
    1 + R kappa ~ 0.79, which changes the small-oscillation period there.
    """
    curve = ROBOT.curve
    R = ROBOT.params.rolling_radius
    edge_length = 0.0
    p = np.linspace(0, 2 * np.pi, 20001)
    edge_speed = be.geometry.edge_geometry(ROBOT.params.shape, p).speed
    edge_length = np.trapezoid(edge_speed, p)
    # Coin rotation: the centre curve is longer by 2 pi R for a closed convex-on-average curve.
    assert curve.length - edge_length == pytest.approx(2 * np.pi * R, rel=1e-6)
    # Local spin-rate ratio at the waist and at the lobes.
    stretch = 1 + R * be.geometry.edge_geometry(ROBOT.params.shape, p).curvature
    assert stretch.min() == pytest.approx(0.788, abs=2e-3) and stretch.max() == pytest.approx(1.15, abs=1e-2)
    # Small oscillations in the waist, frame held: omega^2 = gamma'(0) / alpha(0).
    params = ROBOT.params
    point = curve.at_phi(0.0)
    m_centre = params.mass + params.ball_inertia / R**2
    m_edge = params.mass + params.ball_inertia / (R * stretch[0]) ** 2
    period_ratio = np.sqrt(m_edge / m_centre)
    assert period_ratio == pytest.approx(1.17, abs=0.01)  # the edge variant is ~17 % slow in the waist
    assert point.s_phi > 0


# -- the force map on grids of arbitrary states (chunked kernel, phi tables) -------------------------
def _random_states(shape, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-1, 1, shape), rng.uniform(-7, 7, shape), rng.uniform(-2, 2, shape),
            rng.uniform(-4, 4, shape))


@pytest.mark.parametrize("robot", [ROBOT, NTNU], ids=["icra2015", "ntnu2021"])
def test_force_map_on_a_grid_of_arbitrary_states_matches_the_lecture_model(robot):
    """37500 states over two turns of phi (three passes of the chunked kernel, the last one
    partial) and a torque per row: forces and accelerations at 40 points, among them both sides
    of the chunk boundaries (16384 points), against the 4-DOF lecture model with multipliers."""
    theta, phi, theta_d, phi_d = _random_states((150, 250), seed=11)
    u = np.linspace(-0.05, 0.05, 150)[:, None]
    F_n, F_t = robot.contact_forces((theta, phi), (theta_d, phi_d), u)
    theta_dd, phi_dd = robot.forward_dynamics((theta, phi), (theta_d, phi_d), u)
    assert F_n.shape == F_t.shape == theta_dd.shape == (150, 250)
    R = robot.params.rolling_radius
    model = LectureModel(robot)
    flat = [np.ravel(x) for x in (theta, phi, theta_d, phi_d, np.broadcast_to(u, (150, 250)))]
    picked = [0, 16383, 16384, 32767, 32768, 37499] + list(np.random.default_rng(3).integers(0, 37500, 34))
    ours, reference = [], []
    for i in picked:
        th, ph, th_d, ph_d, torque = (x[i] for x in flat)
        point = robot.curve.at_phi(float(ph))
        s = float(robot.curve.s_from_phi(float(ph)))
        s_d = float(point.s_phi) * ph_d
        accelerations, forces = model.constrained_dynamics(np.array([th, s, 0.0, -s / R]),
                                                           np.array([th_d, s_d, 0.0, -s_d / R]), torque)
        reference.append((forces["F_n"], forces["F_t"], accelerations[0]))
        ours.append((F_n.flat[i], F_t.flat[i], theta_dd.flat[i]))
    ours, reference = np.array(ours), np.array(reference)
    scale = np.max(np.abs(reference), axis=0)
    assert np.all(np.max(np.abs(ours - reference), axis=0) < 1e-10 * scale), np.max(np.abs(ours - reference), axis=0) / scale


def test_force_map_on_a_circle_is_newtons_law_in_closed_form():
    """Circle of radius a: M is constant, so with ell = a + R and chi = phi - theta (the ball
    centre's polar angle in the world) the Lagrangian gives the accelerations by one 2x2 solve,
    and Newton's law for the ball centre the forces: F_n = m (g cos chi - ell chi_d^2),
    F_t = m (ell chi_dd - g sin chi). 40000 arbitrary states, three passes of the kernel."""
    params = be.preset("icra2015").replace(shape=be.CosineSeries([0.1]))
    robot = be.ButterflyRobot(params)
    m, J_b, J_f, R, g = params.mass, params.ball_inertia, params.frame_inertia, params.rolling_radius, params.gravity
    ell = 0.1 + R
    theta, phi, theta_d, phi_d = _random_states(40000, seed=4)
    u = 0.02
    F_n, F_t = robot.contact_forces((theta, phi), (theta_d, phi_d), u)
    theta_dd, phi_dd = robot.forward_dynamics((theta, phi), (theta_d, phi_d), u)
    # L = m ell^2 (phi_d - theta_d)^2 / 2 + J_b (theta_d - ell phi_d / R)^2 / 2 + J_f theta_d^2 / 2 - m g ell cos chi
    M = np.array([[m * ell**2 + J_b + J_f, -m * ell**2 - J_b * ell / R],
                  [-m * ell**2 - J_b * ell / R, m * ell**2 + J_b * ell**2 / R**2]])
    chi = phi - theta
    gravity = m * g * ell * np.sin(chi)  # dU/dtheta = -dU/dphi
    expected_dd = np.linalg.solve(M, np.array([u - gravity, gravity]))
    assert np.allclose(theta_dd, expected_dd[0], rtol=0, atol=1e-11 * np.max(np.abs(expected_dd[0])))
    assert np.allclose(phi_dd, expected_dd[1], rtol=0, atol=1e-11 * np.max(np.abs(expected_dd[1])))
    chi_d, chi_dd = phi_d - theta_d, expected_dd[1] - expected_dd[0]
    expected_F_n = m * (g * np.cos(chi) - ell * chi_d**2)
    expected_F_t = m * (ell * chi_dd - g * np.sin(chi))
    assert np.max(np.abs(F_n - expected_F_n)) < 1e-11 * np.max(np.abs(expected_F_n))
    assert np.max(np.abs(F_t - expected_F_t)) < 1e-11 * np.max(np.abs(expected_F_t))
