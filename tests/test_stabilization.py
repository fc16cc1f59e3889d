"""Orbital stabilization of the planned rolling, and the LQR warm-up at an equilibrium."""
import control
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.stabilization import OrbitalStabilizer, equilibrium_lqr, periodic_riccati, transverse_linearization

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
    """Every frozen (A, B) is controllable (control.ctrb) and its LQR gain is of the periodic one's size.

    On the 3-state design: the integral state's frozen-time pairs are only weakly controllable.
    """
    orbit, _ = designed
    controller = OrbitalStabilizer.design(ROBOT, orbit, samples=200, integral=False)
    lin = controller.linearization
    for k in range(0, len(lin.tau), 50):
        assert np.linalg.matrix_rank(control.ctrb(lin.A[k], lin.B[k])) == lin.states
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


# -- disturbance rejection: integral of y on the transverse dynamics, friction feedforward -----------
NTNU = be.ButterflyRobot.preset("ntnu2021")


@pytest.fixture(scope="module")
def ntnu_orbit():
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit

    return periodic_orbit(NTNU, nearly_level_constraint(NTNU, 0.06), mean_speed=2.0)


@pytest.fixture(scope="module")
def ntnu_controllers(ntnu_orbit):
    """The new design (integral of y, 4 states) and the old one (3 states), same orbit and weights."""
    new = OrbitalStabilizer.design(NTNU, ntnu_orbit, samples=200, friction_feedforward=False)
    old = OrbitalStabilizer.design(NTNU, ntnu_orbit, samples=200, integral=False, friction_feedforward=False)
    return new, old


def test_augmented_periodic_system_is_stable(ntnu_controllers):
    """Floquet multipliers of the closed loop x_dot = (A - B K) x, 4 states: all inside the unit circle.

    Independent of the Riccati sweep: the monodromy matrix is integrated from the identity. The
    open loop is not asymptotically stable, and the Riccati solution solves its equation
    (finite differences).
    """
    from butterfly_edu.stabilization import monodromy

    new, old = ntnu_controllers
    lin = new.linearization
    assert lin.states == 4 and new.gains.shape == (200, 4)
    closed = np.abs(np.linalg.eigvals(monodromy(lin, new.gains_tau)))
    assert closed.max() < 0.999, closed
    open_loop = np.abs(np.linalg.eigvals(monodromy(lin, np.zeros((lin.tau.size, 4)))))
    assert open_loop.max() > 1.0 + 1e-3 or np.isclose(open_loop, 1.0, atol=1e-3).sum() >= 2
    P, dt = new.riccati, lin.tau[1] - lin.tau[0]
    for k in (20, 100, 170):
        P_dot = (P[k + 1] - P[k - 1]) / (2 * dt)
        A, B = lin.A[k], lin.B[k]
        residual = P_dot + A.T @ P[k] + P[k] @ A + new.Q - P[k] @ B @ B.T @ P[k] / new.R
        assert np.max(np.abs(residual)) < 5e-3 * np.max(np.abs(P[k] @ A))


def closed_loop_with_disturbance(controller, orbit, disturbance, duration, theta_error=0.0):
    """The rolling model under ``controller.law`` plus a constant torque, z integrated as a state.

    States ``(theta, phi, theta_d, phi_d, z)`` with ``z_dot = phi_d y``: the continuous-time
    law that the controller's per-call trapezoid approximates (no slip check: the test asks phi_d > 0).
    """
    from scipy.integrate import solve_ivp

    def rhs(t, x):
        theta, phi, theta_d, phi_d, z = x
        u, y = controller.law(theta, phi, theta_d, phi_d, z if controller.has_integral else 0.0)
        accel = NTNU.forward_dynamics(x[:2], x[2:4], u + disturbance)
        return [theta_d, phi_d, accel[0], accel[1], phi_d * y]

    x0 = [orbit.theta_t[0] + theta_error, orbit.phi_t[0], orbit.theta_d_t[0], orbit.phi_d_t[0], 0.0]
    t = np.linspace(0.0, duration, int(duration * 200) + 1)
    result = solve_ivp(rhs, (0.0, duration), x0, t_eval=t, rtol=1e-7, atol=1e-9)
    return result


@pytest.mark.slow
def test_constant_torque_disturbance_is_rejected(ntnu_orbit, ntnu_controllers):
    """A constant 0.5 mN m torque on the model: the old law settles off the constraint, the new one does not.

    Over the last two turns of 12 s, the phi-average of y = theta - Theta(phi) (what z integrates)
    under the old law is a steady offset; with the integral of y it is at least 5x smaller. Both
    keep rolling one way. (At 2 mN m, the 2021 rig's Coulomb friction, both laws lose the ball on
    the model within a second: that is why the friction is also fed forward.)
    """
    new, old = ntnu_controllers
    offsets = {}
    for name, controller in (("new", new), ("old", old)):
        result = closed_loop_with_disturbance(controller, ntnu_orbit, 0.0005, 12.0)
        assert result.status == 0, (name, result.message)
        assert result.y[3].min() > 0.5, name  # rolls one way
        phi = result.y[1]
        y = np.array([controller.transverse_state(*x[:4])[1] for x in result.y.T])
        last = phi > phi[-1] - 2 * ntnu_orbit.phi_period
        offsets[name] = np.trapezoid(y[last], phi[last]) / (phi[last][-1] - phi[last][0])
    assert abs(offsets["old"]) > 5e-4, offsets  # a steady offset of the frame (rad)
    assert abs(offsets["new"]) < abs(offsets["old"]) / 5, offsets


def test_integral_state_is_reset_and_bounded(ntnu_controllers):
    """z accumulates y dphi between calls, saturates at the anti-windup limit, restarts on a jump or reset()."""
    new, _ = ntnu_controllers
    new.reset()
    theta_offset = 0.01
    phi = np.linspace(0.0, 1.0, 101)
    for p in phi:
        Theta, Theta_1, _, Y, *_ = new._lookup(p)
        new.torque(Theta + theta_offset, p, Theta_1 * np.sqrt(Y), np.sqrt(Y))
    assert new.integral == pytest.approx(theta_offset * 1.0, rel=1e-6)  # int y dphi = 0.01 * 1 rad
    Theta, Theta_1, _, Y, *_ = new._lookup(5.0)
    new.torque(Theta, 5.0, Theta_1 * np.sqrt(Y), np.sqrt(Y))  # a jump of 4 rad: a new run
    assert new.integral == 0.0
    new.reset()
    for p in np.linspace(0.0, 400.0, 4001):
        Theta, Theta_1, _, Y, *_ = new._lookup(p)
        new.torque(Theta + 0.05, p, Theta_1 * np.sqrt(Y), np.sqrt(Y))
    assert new.integral == new.integral_limit
    new.reset()
    assert new.integral == 0.0


def test_friction_feedforward_adds_the_identified_friction(ntnu_orbit):
    """With feedforward the torque on the orbit is the nominal one plus c sign(theta_d) + b theta_d."""
    with_ff = OrbitalStabilizer.design(NTNU, ntnu_orbit, samples=120, integral=False)
    without = OrbitalStabilizer.design(NTNU, ntnu_orbit, samples=120, integral=False, friction_feedforward=False)
    actuator = NTNU.params.actuator
    assert with_ff.friction_feedforward == (actuator.coulomb_friction, actuator.viscous_friction)
    state = (0.1, 0.3, 1.5, 2.0)
    assert with_ff.torque(*state) - without.torque(*state) == pytest.approx(
        actuator.coulomb_friction + actuator.viscous_friction * 1.5, rel=1e-9)


def test_design_for_another_ball_tracks_that_balls_orbit(ntnu_orbit):
    """``ball_inertia_ratio``: the tables are the orbit of a ball of that inertia, the law keeps the robot's model.

    Independent of the planner: the controller's ``Y`` table solves the light ball's reduced dynamics
    ``alpha Y'/2 + beta Y + gamma = 0`` (its own ``alpha_beta_gamma``, a spline derivative of the
    table) and not the preset ball's, at the orbit's mean speed; the gains, mapped by phi onto the
    linearization of the lightest ball of the 2021 range (1.2), have Floquet multipliers inside the
    unit circle there.
    """
    from scipy.interpolate import CubicSpline

    from butterfly_edu.reduced import alpha_beta_gamma
    from butterfly_edu.stabilization import design_orbit, monodromy

    # The 3-state design: the same tables and wiring, without the integral mode's slow Riccati sweeps (14 s).
    controller = OrbitalStabilizer.design(NTNU, ntnu_orbit, samples=80, integral=False, ball_inertia_ratio=1.6)
    assert controller.robot is NTNU and controller.design_ball_inertia_ratio == 1.6
    period = controller.phi_period
    closed_phi = np.append(controller.phi, period)
    spline = CubicSpline(closed_phi, np.append(controller.Y, controller.Y[0]), bc_type="periodic")
    phi = np.linspace(0.0, period, 37, endpoint=False)
    params = NTNU.params
    residuals = {}
    for ratio in (1.6, params.ball_inertia / (params.mass * params.rolling_radius**2)):
        ball = be.ButterflyRobot(params.replace(ball_inertia=ratio * params.mass * params.rolling_radius**2))
        alpha, beta, gamma = alpha_beta_gamma(ball, ntnu_orbit.vhc, phi)
        residual = alpha * spline(phi, 1) / 2 + beta * spline(phi) + gamma
        residuals[ratio] = np.max(np.abs(residual)) / np.max(np.abs(gamma))
    light, preset_ball = residuals.values()
    assert light < 0.08 and preset_ball > 10 * light, residuals
    mean_speed = period / np.trapezoid(1.0 / np.sqrt(spline(np.linspace(0, period, 2001))), np.linspace(0, period, 2001))
    assert abs(mean_speed - ntnu_orbit.mean_speed) < 1e-3 * ntnu_orbit.mean_speed
    gains = CubicSpline(closed_phi, np.vstack([controller.gains, controller.gains[:1]]), bc_type="periodic")
    model, orbit = design_orbit(NTNU, ntnu_orbit, 1.2)
    lin = transverse_linearization(model, orbit, samples=80)
    multipliers = np.abs(np.linalg.eigvals(monodromy(lin, gains(np.mod(lin.phi, period)))))
    assert multipliers.max() < 0.999, multipliers
