"""Delay compensation of the control loop: when a command acts, and the state predicted to then.

The claims of :mod:`butterfly_edu.rig.timing`: the learned clock offset is
the least-delayed sample and rises no faster than clocks drift; a rig that
applies commands at its next cycle gets a whole number of periods of
prediction; the estimator's prediction is the twin's own motion (integrated
independently, in the edge angle); and a lock-step twin whose commands act
one period late, once it says so, is held as well as one without the delay.
"""
from __future__ import annotations

import numpy as np
import pytest

from butterfly_edu.rig import SimRig, load_log, orbit_start_state, run_loop
from butterfly_edu.rig.loop import orbit_speed_prior
from butterfly_edu.rig.estimation import Estimate, StateEstimator
from butterfly_edu.rig.timing import CLOCK_DRIFT, MAX_HORIZON, CommandTiming


def test_clock_offset_is_the_least_delayed_sample_and_rises_only_at_the_drift_bound():
    timing = CommandTiming(period=1e-3, at_next_cycle=True)
    # Samples read 0.3 and 0.1 ms after the rig took them: the offset is the smaller delay.
    timing.observe(rig_time=0.000, wall=100.0003)
    timing.observe(rig_time=0.001, wall=100.0011)
    assert timing.offset == pytest.approx(100.0001, abs=1e-12)
    # A late sample (this side stalled 2 ms) moves it up only by the drift bound over the elapsed time.
    timing.observe(rig_time=0.002, wall=100.0040)
    assert timing.offset == pytest.approx(100.0001 + CLOCK_DRIFT * 0.0029, abs=1e-12)
    # A rig clock that runs slow: the offset follows upwards, at most CLOCK_DRIFT per second.
    before = timing.offset
    timing.observe(rig_time=10.0, wall=110.5040)
    assert timing.offset == pytest.approx(before + CLOCK_DRIFT * 10.5, abs=1e-12)


def test_horizon_is_whole_periods_for_a_rig_that_acts_at_its_next_cycle():
    timing = CommandTiming(period=1e-3, at_next_cycle=True)
    assert timing.horizon(0.0, 5.0) == 0.0  # clock not known yet
    timing.observe(rig_time=0.010, wall=5.010)
    assert timing.horizon(0.010, 5.0101) == pytest.approx(1e-3)  # sent 0.1 ms after: acts at 0.011
    assert timing.horizon(0.010, 5.0112) == pytest.approx(2e-3)  # sent after 0.011: acts at 0.012
    assert timing.horizon(0.010, 5.0500) == MAX_HORIZON  # a stall: no prediction beyond 10 ms
    immediate = CommandTiming(period=1e-3, at_next_cycle=False)
    immediate.observe(rig_time=0.010, wall=5.010)
    assert immediate.horizon(0.010, 5.0103) == pytest.approx(3e-4)


def test_the_torque_that_acted_is_the_newest_command_in_effect():
    timing = CommandTiming(period=1e-3, at_next_cycle=True)
    assert timing.torque_at(1.0) == 0.0
    for k, torque in enumerate([0.01, 0.02, 0.03]):
        timing.record(acts_at=0.001 * (k + 1), torque=torque)
    assert [timing.torque_at(t) for t in (0.0005, 0.001, 0.0025, 0.5)] == [0.0, 0.01, 0.02, 0.03]


@pytest.mark.parametrize("torque", [0.0, 0.05, -0.08])
def test_prediction_is_the_twins_motion(solution, torque):
    """The estimator's model (phi coordinates, midpoint rule) against the twin's RK4 in the edge angle p."""
    robot = solution.robot
    start = orbit_start_state(solution, phi=1.0)
    twin = SimRig(robot, start, noise=False)
    twin.open()
    twin.write(torque)
    horizon = 4e-3
    twin.advance(horizon)
    estimator = StateEstimator(twin.spec, frame_inertia=robot.params.frame_inertia, robot=robot)
    predicted = estimator.predict(Estimate(0.0, *start, 0.0, False), horizon, torque)
    assert predicted.time == horizon
    # Taylor steps of 1 ms over 4 ms: errors of order h^2 jerk in the speeds (measured <= 7e-5 rad/s).
    got = (predicted.theta, predicted.phi, predicted.theta_d, predicted.phi_d)
    assert np.allclose(got, twin.state, atol=2e-4), (got, twin.state)
    # And it is the motion, not the start: each error is under 5 % of how far that coordinate moved
    # (measured: at most 1 %; the motion in 4 ms is 0.004-0.2 in each coordinate).
    moved = np.abs(np.subtract(twin.state, start))
    assert np.all(np.abs(np.subtract(got, twin.state)) < 0.05 * moved), (got, twin.state, start)


class _LateTwin(SimRig):
    """A lock-step twin whose commands act one period late, as a rig computer's do."""

    def __init__(self, *args, declares=True, **kwargs):
        super().__init__(*args, **kwargs)
        self.applies_commands_at_next_cycle = declares
        self._pending = 0.0

    def _send(self, torque):
        super()._send(self._pending)
        self._pending = torque


def _xi_rms(rig, solution, tmp_path):
    path = tmp_path / "run.npz"
    report = run_loop(rig, solution, 3.0, log_path=path, deadline=5.0)  # lock-step: not about deadlines
    assert report.ok, report.summary()
    arrays, _ = load_log(path)
    return float(np.sqrt(np.nanmean(arrays["transverse"][500:, 0] ** 2))), arrays


def test_a_late_twin_that_says_so_is_held_as_well_as_a_prompt_one(solution, tmp_path):
    start = orbit_start_state(solution)
    prompt, _ = _xi_rms(SimRig(solution.robot, start, seed=2), solution, tmp_path)
    blind, _ = _xi_rms(_LateTwin(solution.robot, start, seed=2, declares=False), solution, tmp_path)
    told, arrays = _xi_rms(_LateTwin(solution.robot, start, seed=2), solution, tmp_path)
    # Measured (seeds 0-3, these 3 s runs, the frame-bias estimator and q_xi = 30 of session 5): prompt
    # 0.055-0.060, one period late 0.096-0.101 (1.64-1.76x), late with the prediction 0.056-0.057
    # (0.94-1.03x); before them 0.11-0.12, 2.3-2.4x and 1.00-1.05x. The bounds sit between the groups.
    assert blind > 1.4 * prompt, (prompt, blind)
    assert told < 1.2 * prompt, (prompt, told)
    controlled = np.isfinite(arrays["phi_hat"])
    assert arrays["horizon"][controlled] == pytest.approx(solution.robot.params.actuator.control_period)


# -- the estimator's start: the orbit's speed at the first ball position --------------------
def test_a_callable_prior_gets_the_first_measured_phi(solution):
    robot = solution.robot
    start = orbit_start_state(solution, phi=2.0)
    twin = SimRig(robot, start, noise=False)
    twin.open()
    asked = []

    def prior(phi):
        asked.append(phi)
        return 1.234

    estimator = StateEstimator(twin.spec, frame_inertia=robot.params.frame_inertia, robot=robot, initial_phi_d=prior)
    estimate = None
    while estimate is None or not np.isfinite(estimate.phi):
        estimate = estimator.update(twin.read())
        twin.advance(1e-3)
    assert len(asked) == 1 and asked[0] == pytest.approx(start[1], abs=0.02)  # the first frame's phi
    assert estimate.phi_d == pytest.approx(1.234, abs=0.05)  # the prior, moved only by its latency step


def test_orbit_speed_prior_is_the_orbits_speed(solution):
    prior = orbit_speed_prior(solution.controller, solution.mean_speed)
    for phi in (0.0, 1.0, 2.5, 4.0):
        assert prior(phi) == pytest.approx(orbit_start_state(solution, phi)[3], rel=1e-12)
    assert prior.typical == solution.mean_speed


@pytest.fixture(scope="module")
def ntnu_reference():
    """The ntnu2021 reference orbit (nearly level, c = 0.0096, as ``plan --preset ntnu2021 --speed 2.0
    --nominal-ball`` prints: the preset's ball only; the plan command's default for ntnu2021 is now the
    robust plan for ball inertia ratios 1.2-2.0, c ~ 0.056) and its default controller, without the
    plan command. The test below is about this orbit: its start runs at 2.70 rad/s, far from the mean
    speed; on the robust plan the old prior's start holds (checked in session 6)."""
    import butterfly_edu as be
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    from butterfly_edu.solution import Solution
    from butterfly_edu.stabilization import OrbitalStabilizer

    robot = be.ButterflyRobot.preset("ntnu2021")
    orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.0096), mean_speed=2.0)
    return Solution.from_orbit(robot, "nearly_level", (0.0096,), orbit,
                               OrbitalStabilizer.design(robot, orbit, samples=200))


def test_the_mean_speed_prior_slipped_a_light_frame_at_once(ntnu_reference, monkeypatch):
    """Pre-flight seed 0 of 'J_f -20 %' on the reference plan starts where the orbit runs at 2.70 rad/s.
    From the mean speed (2.0) the filter's first phi_d was 0.7 rad/s low, the feedback pushed at full
    gain, and the ball slipped at t = 0.021 s (every seed of the case did, within 25 ms). From the
    orbit's speed there it rolls on (it slips later, at 0.92 s, in the orbit's fast phase: see
    docs/robustness.md)."""
    from butterfly_edu.rig import preflight as pf

    params = ntnu_reference.robot.params
    case = pf.CASES["J_f -20 %"]
    ran = pf.run_seed(ntnu_reference, params, case, seed=0, duration=0.3)
    assert ran["success"], ran
    # The old prior: the mean speed.
    monkeypatch.setattr("butterfly_edu.rig.loop.orbit_speed_prior", lambda controller, typical: typical)
    old = pf.run_seed(ntnu_reference, params, case, seed=0, duration=0.3)
    assert old["kind"] == "slip" and float(old["detail"].split("t = ")[1].split(" s")[0]) < 0.05, old
