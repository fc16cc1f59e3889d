"""Servo-constraint families, periodic orbits and the planner."""
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.planning import (
    NoPeriodicOrbitError,
    PlanningError,
    PlanRequirements,
    fourier_constraint,
    nearly_level_constraint,
    periodic_orbit,
    plan_orbit,
    sinusoidal_constraint,
)
from butterfly_edu.servo import ServoConstraint

ROBOT = be.ButterflyRobot()
NTNU = be.ButterflyRobot.preset("ntnu2021")
PHI = np.linspace(-4, 4, 41)


def rotation(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


@pytest.mark.parametrize("vhc", [sinusoidal_constraint(0.2), fourier_constraint([0.1, -0.03, 0.01]),
                                 nearly_level_constraint(ROBOT, 0.03)], ids=["sin", "fourier", "level"])
def test_families_respect_the_pi_symmetry_and_their_derivatives(vhc):
    """Theta(phi + pi) = Theta(phi) + pi, and Theta', Theta'' match finite differences."""
    vhc.check_symmetry()
    vhc.check_derivatives()


def test_nearly_level_constraint_inclines_the_world_tangent_by_atan():
    """The frame tangent at the contact, T(Theta) tau, is inclined atan(c sin 2phi) in the world."""
    c = 0.03
    vhc = nearly_level_constraint(ROBOT, c)
    for phi in PHI:
        tangent = rotation(vhc(phi)) @ ROBOT.curve.at_phi(phi).tangent
        assert np.arctan(tangent[1] / tangent[0]) == pytest.approx(np.arctan(c * np.sin(2 * phi)), abs=1e-10)


def test_gamma_zero_design_and_where_alpha_vanishes():
    """gamma = 0 (contact tangent level) makes alpha = s_phi^2 (m_e + h kappa); it vanishes where
    kappa = (m + J_b/R^2)/(m rho_n + J_b/R). For a point mass or a solid ball this happens on the
    lobes (the lecture's claim); for the rig's hollow ball on two edges (J_b/(m R^2) = 1.55) it does not.
    """
    level = nearly_level_constraint(ROBOT, 0.0)
    phi = np.linspace(0, np.pi, 721)
    alpha, _, gamma = ROBOT.alpha_beta_gamma(level, phi)
    assert np.max(np.abs(gamma)) < 1e-15
    assert np.all(alpha > 0.3 * alpha.max())  # hollow ball: no zero
    for J_b in (0.4 * 3e-3 * 16.55e-3**2, 1e-12):  # solid ball, point mass
        robot = be.ButterflyRobot(be.preset().replace(ball_inertia=J_b))
        reduced = robot.reduced_dynamics(nearly_level_constraint(robot, 0.0))
        zeros = reduced.alpha_zeros(0, np.pi)
        assert zeros.size == 2
        point = robot.curve.at_phi(zeros)
        p = robot.params
        critical = (p.mass + p.ball_inertia / p.rolling_radius**2) / (
            p.mass * point.rho_dot_normal + p.ball_inertia / p.rolling_radius)
        assert np.allclose(point.curvature, critical, rtol=1e-6)


def test_orbit_is_periodic_one_directional_and_solves_the_reduced_dynamics():
    """Y returns to its start (1e-8), phi_d > 0, and integrating the reduced ODE reproduces it."""
    vhc = nearly_level_constraint(ROBOT, 0.05)
    orbit = periodic_orbit(ROBOT, vhc, mean_speed=1.8)
    assert orbit.closure_error < 1e-8
    assert orbit.phi_d.min() > 0 and orbit.mean_speed == pytest.approx(1.8, rel=1e-9)
    reduced = ROBOT.reduced_dynamics(vhc)
    solution = reduced.integrate(0.0, orbit.phi_d[0], orbit.period * 1.0000001, rtol=1e-11, atol=1e-13)
    assert solution.y[0, -1] == pytest.approx(np.pi, abs=1e-5)
    assert solution.y[1, -1] == pytest.approx(orbit.phi_d[0], rel=1e-6)
    assert np.allclose(solution.y[1], orbit.phi_d_at(solution.y[0]), rtol=1e-6)


def test_orbit_margins_match_the_exact_forces_under_the_nominal_torque():
    """Forces recomputed by forward dynamics under u* agree with the orbit's margins."""
    orbit = periodic_orbit(ROBOT, nearly_level_constraint(ROBOT, 0.05), mean_speed=1.8)
    vhc = orbit.vhc
    Theta, Theta_1, _ = vhc.derivatives(orbit.phi)
    q = (Theta, orbit.phi)
    dq = (Theta_1 * orbit.phi_d, orbit.phi_d)
    F_n, F_t = ROBOT.contact_forces(q, dq, orbit.torque)
    weight = ROBOT.params.mass * ROBOT.params.gravity
    assert F_n.min() / weight == pytest.approx(orbit.margins["min_normal_force_ratio"], rel=1e-8)
    usage = np.abs(F_t) / (ROBOT.params.effective_friction * F_n)
    assert usage.max() == pytest.approx(orbit.margins["max_friction_usage"], rel=1e-8)
    assert np.abs(orbit.torque).max() == pytest.approx(orbit.margins["max_torque"], rel=1e-12)


def test_odd_constraints_give_a_family_and_others_a_unique_orbit_or_none():
    """Odd Theta - phi on the symmetric frame: every orbit is periodic (E(pi) = 1), speed is free."""
    vhc = nearly_level_constraint(ROBOT, 0.05)
    slow = periodic_orbit(ROBOT, vhc, mean_speed=1.5)
    fast = periodic_orbit(ROBOT, vhc, mean_speed=2.2)
    assert slow.conservative and fast.conservative and fast.period < slow.period
    with pytest.raises(NoPeriodicOrbitError, match="family of periodic orbits"):
        periodic_orbit(ROBOT, vhc)
    # A cos 2phi term breaks the reflection symmetry: the orbit is unique or absent.
    skew = ServoConstraint(lambda x: x + 0.1 * np.sin(2 * x) + 0.05 * np.cos(2 * x),
                           lambda x: 1 + 0.2 * np.cos(2 * x) - 0.1 * np.sin(2 * x),
                           lambda x: -0.4 * np.sin(2 * x) - 0.2 * np.cos(2 * x), name="skew")
    with pytest.raises(NoPeriodicOrbitError, match="phi_d\\^2 = .* <= 0"):
        periodic_orbit(ROBOT, skew)


def test_singular_requests_are_explained():
    with pytest.raises(NoPeriodicOrbitError, match="alpha\\(phi\\) vanishes"):
        periodic_orbit(ROBOT, sinusoidal_constraint(0.7), mean_speed=2.0)


@pytest.mark.parametrize("robot", [ROBOT, NTNU], ids=["icra2015", "ntnu2021"])
def test_reference_plan_is_feasible_with_margins(robot):
    """The planner finds a nearly-level orbit at 2 rad/s with F_n >= 20 % m g and <= 70 % friction."""
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0))
    m = plan.orbit.margins
    assert plan.orbit.mean_speed == pytest.approx(2.0)
    assert m["min_normal_force_ratio"] >= 0.2 and m["max_friction_usage"] <= 0.7
    assert m["max_torque"] <= robot.params.actuator.torque_limit and m["min_abs_alpha_ratio"] >= 0.1
    assert all(slack >= 0 for slack, _ in plan.slacks.values())


def test_infeasible_request_names_the_binding_constraint():
    """A 5 rad/s rolling needs more friction than mu = 0.4 gives: the error says so and where."""
    with pytest.raises(PlanningError, match=r"violate the (friction|normal force|torque) requirement at phi = "):
        plan_orbit(ROBOT, "nearly_level", PlanRequirements(mean_speed=5.0), scan=15)
    with pytest.raises(PlanningError, match="unknown family"):
        plan_orbit(ROBOT, "spline")


def test_an_orbit_that_nearly_stops_is_refused_with_a_message():
    """At 0.3 rad/s the ball would all but stop on the lobes: a clear refusal, not a spline error."""
    with pytest.raises(NoPeriodicOrbitError, match="nearly stops .* at phi = 1.5708"):
        periodic_orbit(ROBOT, nearly_level_constraint(ROBOT, 0.03), mean_speed=0.3)
