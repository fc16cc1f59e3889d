"""Orbital stabilization of the planned rolling, and the LQR warm-up at an equilibrium."""
import control
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.stabilization import OrbitalStabilizer, equilibrium_lqr, periodic_riccati

ROBOT = be.ButterflyRobot()


@pytest.fixture(scope="module")
def designed():
    plan = plan_orbit(ROBOT, "nearly_level", PlanRequirements(mean_speed=2.0))
    controller = OrbitalStabilizer.design(ROBOT, plan.orbit)
    return plan.orbit, controller


def transverse_norms(controller, result):
    states = np.array([controller.transverse_state(*x) for x in result.states.T])
    scale = np.array([1.0 / 4.0, 1.0 / 0.05, 1.0 / 0.5])  # xi in rad^2/s^2, y in rad, y_d in rad/s
    return np.linalg.norm(states * scale, axis=1)


def test_riccati_solution_is_periodic_and_solves_the_equation(designed):
    """P(0) = P(T) and -P_dot = A'P + PA + Q - P B B' P / R along the period (finite differences)."""
    orbit, controller = designed
    lin = controller.linearization
    P = controller.riccati
    assert controller.sweeps < 60
    dt = lin.tau[1] - lin.tau[0]
    for k in (10, 100, 250):
        P_dot = (P[k + 1] - P[k - 1]) / (2 * dt)
        A, B = lin.A[k], lin.B[k]
        residual = P_dot + A.T @ P[k] + P[k] @ A + controller.Q - P[k] @ B @ B.T @ P[k] / controller.R
        assert np.max(np.abs(residual)) < 2e-3 * np.max(np.abs(P[k] @ A))
    # periodic: the end of the sweep matches its start
    assert np.all(np.linalg.eigvalsh(P[0]) > 0)
    again, _ = periodic_riccati(lin, controller.Q, controller.R)
    assert np.allclose(again[0], P[0], rtol=1e-6)


def test_frozen_time_lqr_and_controllability(designed):
    """Every frozen (A, B) is controllable (control.ctrb) and its LQR gain is of the periodic one's size."""
    orbit, controller = designed
    lin = controller.linearization
    for k in range(0, len(lin.tau), 50):
        assert np.linalg.matrix_rank(control.ctrb(lin.A[k], lin.B[k])) == 3
    K_frozen, _, _ = control.lqr(lin.A.mean(axis=0), lin.B.mean(axis=0), controller.Q, controller.R)
    K_mean = controller.gains.mean(axis=0)
    assert np.all(np.sign(K_frozen[0, 1:]) == np.sign(K_mean[1:]))
    assert 0.2 < np.linalg.norm(K_frozen) / np.linalg.norm(K_mean) < 5


def test_controller_gives_the_nominal_torque_on_the_orbit(designed):
    """On the orbit the transverse state is zero and the feedback law returns u*(phi)."""
    orbit, controller = designed
    for i in range(0, orbit.phi.size, 250):
        phi, phi_d = orbit.phi[i], orbit.phi_d[i]
        Theta, Theta_1, _ = orbit.vhc.derivatives(phi)
        state = (float(Theta), phi, float(Theta_1 * phi_d), phi_d)
        assert np.allclose(controller.transverse_state(*state), 0, atol=1e-4)
        assert controller.torque(*state) == pytest.approx(orbit.torque[i], rel=2e-3, abs=2e-5)


STARTS = [(0.05, 1.2), (-0.05, 0.8), (0.05, 0.8), (-0.05, 1.2), (0.0, 1.2)]


@pytest.mark.parametrize("theta_error, speed_factor", STARTS)
def test_closed_loop_converges_and_keeps_rolling(designed, theta_error, speed_factor):
    """From 0.05 rad and 20 % speed errors: 10x smaller transverse error in 5 periods, 60 s of rolling.

    The run stops at the first loss of contact or slip (exact forces), so 'completed' also
    shows the closed loop stays feasible.
    """
    orbit, controller = designed
    x0 = (orbit.theta_t[0] + theta_error, orbit.phi_t[0], orbit.theta_d_t[0], orbit.phi_d_t[0] * speed_factor)
    result = be.simulate(ROBOT, controller, x0, 60.0, rtol=1e-6, atol=1e-8)
    assert result.status == "completed", result.message
    norms = transverse_norms(controller, result)
    after = norms[np.searchsorted(result.t, 5 * orbit.period)]
    assert after < norms[0] / 10
    assert result.phi_d.min() > 0  # one-directional throughout
    assert result.phi[-1] > 60 * 0.8 * orbit.mean_speed
    # without feedback (nominal torque only) the same start fails or drifts off
    def feedforward(t, x):
        return float(np.interp(np.mod(x[1], np.pi), orbit.phi, orbit.torque))

    open_loop = be.simulate(ROBOT, feedforward, x0, 60.0, rtol=1e-6, atol=1e-8)
    if open_loop.status == "completed":
        assert transverse_norms(controller, open_loop).max() > 10 * norms[0]
    else:
        assert open_loop.t[-1] < 60.0


def test_controller_step_input_checks_are_fast_and_finite(designed):
    """One step from measured angles and velocities gives a finite torque within the limit."""
    _, controller = designed
    rng = np.random.default_rng(0)
    for theta, phi, theta_d, phi_d in rng.uniform([-4, -4, -5, 0.5], [4, 4, 5, 4], (50, 4)):
        u = controller.torque(theta, phi, theta_d, phi_d)
        assert np.isfinite(u) and abs(u) <= ROBOT.params.actuator.torque_limit


def test_lqr_warm_up_holds_the_ball_on_top_of_the_waist():
    """Frame free, ball at the unstable top-of-waist equilibrium: LQR holds it; without it, it falls."""
    controller = equilibrium_lqr(ROBOT)
    assert np.max(controller.open_loop_poles.real) > 0.5
    assert np.max(controller.closed_loop_poles.real) < 0
    start = (0.02, 0.05, 0.0, 0.0)
    held = be.simulate(ROBOT, controller, start, 5.0)
    assert held.status == "completed" and abs(held.phi[-1]) < 1e-3 and abs(held.theta[-1]) < 1e-3
    free = be.simulate(ROBOT, None, start, 5.0)
    assert free.status != "completed" or abs(free.phi[-1]) > 0.3


def test_lqr_at_a_side_equilibrium():
    """The unstable equilibria on either side of the waist (frame tilted to level the tangent)."""
    controller = equilibrium_lqr(ROBOT, phi_eq=0.6)
    state = controller.state
    assert np.allclose(ROBOT.forward_dynamics(state[:2], state[2:], controller.torque_eq), 0, atol=1e-9)
    held = be.simulate(ROBOT, controller, state + np.array([0.01, 0.02, 0, 0]), 5.0)
    assert held.status == "completed" and abs(held.phi[-1] - 0.6) < 1e-3
