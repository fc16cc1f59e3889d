"""Reduced dynamics of servo constraints, checked against the full rolling model."""
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import butterfly_edu as be
from butterfly_edu.reduced import SingularServoConstraintError

ROBOT = be.ButterflyRobot()
PHI = sp.Symbol("phi")
GENTLE = be.ServoConstraint.from_expression(PHI + sp.Rational(1, 10) * sp.sin(2 * PHI), PHI)


@settings(max_examples=40, deadline=None)
@given(st.floats(-6, 6), st.floats(-4, 4), st.floats(-0.4, 0.4))
def test_reduced_phi_dd_matches_full_model(phi, phi_d, c):
    """Along theta = phi + c sin 2phi, the full model under the servo torque has the reduced phi_dd."""
    vhc = be.ServoConstraint.from_expression(PHI + c * sp.sin(2 * PHI), PHI)
    reduced = ROBOT.reduced_dynamics(vhc)
    alpha = reduced.coefficients(phi)[0]
    if abs(alpha) < 1e-6:
        return
    u = reduced.servo_torque(phi, phi_d)
    Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
    theta_dd, phi_dd = ROBOT.forward_dynamics((Theta, phi), (Theta_1 * phi_d, phi_d), u)
    expected = reduced.phi_dd(phi, phi_d)
    assert phi_dd == pytest.approx(expected, rel=1e-8, abs=1e-8)
    # and the constraint is kept to second order: theta_dd = Theta' phi_dd + Theta'' phi_d^2
    assert theta_dd == pytest.approx(Theta_1 * phi_dd + Theta_2 * phi_d**2, rel=1e-8, abs=1e-8)


def test_integral_of_motion_is_conserved_along_reduced_solutions():
    """I(phi, phi_d) stays at its initial value along a solution of the motion generator."""
    reduced = ROBOT.reduced_dynamics(GENTLE)
    solution = reduced.integrate(0.3, 2.5, 6.0, t_eval=np.linspace(0, 6, 301))
    phi, phi_d = solution.y
    assert np.ptp(phi) > 0.5 and np.ptp(phi_d) > 1  # a real motion, not a rest point
    invariant = reduced.integral_of_motion(phi, phi_d, phi0=0.3)
    assert np.max(np.abs(invariant - 2.5**2)) < 1e-7 * 2.5**2


def test_integral_of_motion_separates_different_orbits():
    """The invariant is not a constant function: other initial speeds give other values."""
    reduced = ROBOT.reduced_dynamics(GENTLE)
    values = reduced.integral_of_motion(np.full(3, 0.3), np.array([1.0, 2.0, 3.0]), phi0=0.3)
    assert np.allclose(values, [1.0, 4.0, 9.0])


def test_alpha_zero_is_an_error_that_says_where():
    """theta = 2.6 phi turns the frame so fast that alpha vanishes; the error gives the phi values."""
    steep = be.ServoConstraint.from_expression(sp.Rational(13, 5) * PHI, PHI)
    reduced = ROBOT.reduced_dynamics(steep)
    zeros = reduced.alpha_zeros(0, 2 * np.pi)
    assert zeros.size >= 2
    assert np.allclose(reduced.coefficients(zeros)[0], 0, atol=1e-12)
    with pytest.raises(SingularServoConstraintError, match=r"alpha\(phi\) = 0 at phi = ") as caught:
        reduced.check_alpha()
    assert np.allclose(caught.value.locations, zeros)
    with pytest.raises(SingularServoConstraintError):
        reduced.integral_of_motion(np.linspace(0, 6, 5), 1.0)


def test_gentle_constraint_has_alpha_bounded_away_from_zero():
    reduced = ROBOT.reduced_dynamics(GENTLE)
    minimum = reduced.check_alpha(0, 2 * np.pi, relative_margin=0.05)
    assert minimum > 0


def test_reduced_integration_stops_where_alpha_vanishes():
    steep = be.ServoConstraint.from_expression(sp.Rational(13, 5) * PHI, PHI)
    reduced = ROBOT.reduced_dynamics(steep)
    zeros = reduced.alpha_zeros(0, 2 * np.pi)
    solution = reduced.integrate(0.05, 3.0, 5.0)
    assert solution.status == 1 and "alpha = 0" in solution.message
    assert np.min(np.abs(solution.y_events[0][0][0] - zeros)) < 1e-3


def test_forbidden_regions_on_a_grid():
    """Fast rolling over the lobes lifts the ball off (F_n <= 0); rest on the waist is allowed."""
    held = ROBOT.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    phi = np.linspace(-np.pi, np.pi, 61)
    phi_d = np.linspace(-8, 8, 41)
    regions = held.forbidden_regions(phi[:, None], phi_d[None, :])
    assert regions["contact_lost"].shape == (61, 41)
    assert not regions["forbidden"][30, 20]  # phi = 0, phi_d = 0: ball at rest in the waist
    assert regions["contact_lost"][45, 0]  # phi = pi/2 at 8 rad/s: it flies off the lobe
    # Each region agrees with the pointwise forces.
    i, j = 40, 35
    F_n, F_t = held.contact_forces(phi[i], phi_d[j])
    assert regions["F_n"][i, j] == pytest.approx(F_n)
    assert regions["contact_lost"][i, j] == (F_n <= 0)


def test_phase_portrait_level_sets_are_trajectories():
    """A reduced solution stays on one level set of the phase-portrait function."""
    reduced = ROBOT.reduced_dynamics(GENTLE)
    phi_grid = np.linspace(-1, 7, 50)
    values = reduced.phase_portrait(phi_grid, np.linspace(0.5, 4, 30), phi0=0.0)
    assert values.shape == (50, 30)
    solution = reduced.integrate(0.0, 2.0, 2.0)
    level = reduced.integral_of_motion(solution.y[0], solution.y[1], phi0=0.0)
    assert np.allclose(level, 4.0, rtol=1e-7)


def test_equilibria_with_the_frame_held():
    """theta = 0 held: a stable rest point in the waist and saddles on either side (frame held)."""
    held = ROBOT.reduced_dynamics(be.ServoConstraint.from_expression(0 * PHI, PHI))
    points = held.equilibria(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)
    assert [stable for _, stable in points] == [False, True, False]
    assert points[1][0] == pytest.approx(0.0, abs=1e-9)
    assert points[0][0] == pytest.approx(-points[2][0], abs=1e-9)
    for phi, _ in points:  # a rest point: no acceleration at phi_d = 0
        assert held.phi_dd(phi, 0.0) == pytest.approx(0.0, abs=1e-9)
