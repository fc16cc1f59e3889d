"""Simulation with contact events and controller failures."""
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.simulation import SimulationError, simulate

ROBOT = be.ButterflyRobot()


def test_strong_torque_throws_the_ball_off():
    """A full-scale torque step spins the frame away under the ball: the run stops at the event."""
    result = simulate(ROBOT, -0.1, (0.0, 0.0, 0.0, 0.0), 2.0)
    assert result.status in ("contact lost", "slip")
    assert result.event_time == pytest.approx(result.t[-1]) and result.t[-1] < 2.0
    margin = result.F_n[-1] if result.status == "contact lost" else (
        ROBOT.params.effective_friction * result.F_n[-1] - abs(result.F_t[-1]))
    assert margin == pytest.approx(0.0, abs=1e-9)
    assert str(round(result.event_time, 4)) in result.message


def test_slip_is_detected_with_low_friction():
    """mu = 0.05 and a small torque step: the friction needed grows until the ball slips."""
    robot = be.ButterflyRobot(be.preset().replace(friction_coefficient=0.05))
    result = simulate(robot, 0.002, (0.0, 0.0, 0.0, 0.0), 3.0)
    assert 0.1 < result.event_time < 3.0
    assert result.status == "slip"
    usage = robot.friction_usage(result.F_n, result.F_t)
    assert usage[-1] == pytest.approx(1.0, abs=1e-6) and np.all(usage[:-1] < 1.0 + 1e-9)


def test_run_without_events_when_asked():
    result = simulate(ROBOT, -0.1, (0.0, 0.0, 0.0, 0.0), 0.5, stop_on_contact_loss=False, stop_on_slip=False)
    assert result.status == "completed" and result.t[-1] == pytest.approx(0.5)


def test_infeasible_initial_state_is_reported_at_once():
    """Spinning the frame at 60 rad/s flings the ball: contact is lost at t = 0."""
    result = simulate(ROBOT, None, (0.0, 1.2, 60.0, 0.0), 1.0)
    assert result.status == "contact lost" and result.t.size == 1 and "initial state" in result.message


def test_held_ball_at_rest_stays_at_rest():
    """Ball at the top of the waist, frame at rest, u = 0: an equilibrium (unstable, but exact)."""
    result = simulate(ROBOT, None, (0.0, 0.0, 0.0, 0.0), 1.0)
    assert result.status == "completed"
    assert np.max(np.abs(result.states)) < 1e-12


def test_torque_limit_saturates():
    result = simulate(ROBOT, lambda t, x: 5.0, (0.0, 0.0, 0.0, 0.0), 0.01, torque_limit=0.1,
                      stop_on_contact_loss=False, stop_on_slip=False)
    assert np.all(result.torque == 0.1)


def test_controller_errors_name_time_and_state():
    def broken(t, x):
        if t > 0.05:
            raise ZeroDivisionError("student bug")
        return 0.0

    with pytest.raises(SimulationError, match=r"controller raised ZeroDivisionError at t = 0\.05"):
        simulate(ROBOT, broken, (0.0, 0.1, 0.0, 0.0), 1.0)
    with pytest.raises(SimulationError, match="controller returned nan"):
        simulate(ROBOT, lambda t, x: float("nan"), (0.0, 0.1, 0.0, 0.0), 1.0)


def test_bad_initial_state_is_named():
    with pytest.raises(ValueError, match="initial_state must be 4 finite numbers"):
        simulate(ROBOT, None, (0.0, 0.1, 0.0), 1.0)
    with pytest.raises(ValueError, match="t_final must be > 0"):
        simulate(ROBOT, None, (0.0, 0.1, 0.0, 0.0), 0.0)


def test_measured_phi_matches_the_geometry():
    """The reported phi and phi_d agree with the ball position and its finite difference."""
    t_eval = np.linspace(0, 0.5, 501)
    result = simulate(ROBOT, lambda t, x: 0.01 * np.sin(5 * t), (0.2, 0.3, 0.5, 1.0), 0.5, t_eval=t_eval,
                      rtol=1e-11, atol=1e-13, stop_on_contact_loss=False, stop_on_slip=False)
    position = ROBOT.ball_position(result.q)
    c, s = np.cos(result.theta), np.sin(result.theta)
    local = np.array([c * position[0] + s * position[1], -s * position[0] + c * position[1]])
    assert np.allclose(np.unwrap(np.arctan2(local[0], local[1])), result.phi, atol=1e-12)
    phi_d = np.gradient(result.phi, result.t)
    assert np.allclose(phi_d[1:-1], result.phi_d[1:-1], atol=1e-3)  # O(dt^2) of the central difference
