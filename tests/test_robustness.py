"""Robustness of the orbital stabilizer on the digital twin with each preset's own sensors.

The runs are lock-step (as fast as the machine allows), so a busy CI machine
cannot change their outcome. The full table comes from ``benchmarks/robustness.py``.
"""
import math

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.rig import SimRig, load_log, orbit_start_state, run_loop
from butterfly_edu.rig.estimation import StateEstimator
from butterfly_edu.rig.preflight import (BALL_INERTIA_RATIO_RANGE, CASES, DEFAULT_CASES, perturbed_parameters,
                                         preflight, wilson_interval)
from butterfly_edu.solution import Solution
from butterfly_edu.stabilization import OrbitalStabilizer


def perturbed(params, frame_inertia=1.0, rolling_radius=1.0):
    radius = params.rolling_radius * rolling_radius
    return params.replace(frame_inertia=params.frame_inertia * frame_inertia,
                          rail_half_gap=math.sqrt(params.ball_radius**2 - radius**2))


def rolls_on(solution, twin_params, duration, tmp_path, estimator=None, seed=3):
    start = np.array(orbit_start_state(solution)) + np.array([0.02, 0.0, 0.0, 0.1])
    rig = SimRig(be.ButterflyRobot(twin_params), start, seed=seed)
    log_path = tmp_path / f"run-{seed}.npz"
    report = run_loop(rig, solution, duration, log_path=log_path, deadline=1.0, handle_signals=False,
                      estimator=estimator)
    arrays, _ = load_log(log_path)
    truth = arrays["true_state"]
    truth = truth[np.all(np.isfinite(truth), axis=1)]
    return report, truth


@pytest.fixture(scope="module")
def ntnu_plan():
    """The lab's reference plan, ``butterfly-edu plan --preset ntnu2021 --speed 2.0`` (c = 0.0096)."""
    robot = be.ButterflyRobot.preset("ntnu2021")
    return robot, plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0))


@pytest.fixture(scope="module")
def ntnu_solution(ntnu_plan):
    robot, plan = ntnu_plan
    return Solution.from_plan(robot, plan, samples=200)


@pytest.fixture(scope="module")
def ntnu_old_solution(ntnu_plan):
    """The same plan with the controller before issue 14: 3 states, no friction feedforward."""
    robot, plan = ntnu_plan
    old = OrbitalStabilizer.design(robot, plan.orbit, samples=200, integral=False, friction_feedforward=False)
    return Solution.from_orbit(robot, plan.family, plan.parameters, plan.orbit, old)


@pytest.mark.parametrize("frame_inertia, rolling_radius", [(1.0, 1.0), (1.2, 1.0), (1.0, 1.05), (1.0, 0.95)])
def test_lecture_rig_survives_model_errors(solution, tmp_path, frame_inertia, rolling_radius):
    """icra2015 with the lecture's sensors: +20 % error in J_f or 5 % in R, 10 s of rolling one way.

    (With J_f 20 % too small in the model the ball keeps rolling but runs back for a moment:
    see the table of benchmarks/robustness.py.)"""
    report, truth = rolls_on(solution, perturbed(solution.robot.params, frame_inertia, rolling_radius), 10.0,
                             tmp_path)
    assert report.status == "completed", report.reason
    assert truth[:, 3].min() > 0.5  # phi_d stays positive: one-directional


def test_2021_rig_with_its_camera_survives(ntnu_solution, tmp_path):
    """ntnu2021: 165 Hz camera, 4-7 % dropped frames, 9-18 ms latency, axle friction, 10 s of rolling."""
    report, truth = rolls_on(ntnu_solution, ntnu_solution.robot.params, 10.0, tmp_path)
    assert report.status == "completed", report.reason
    assert truth[:, 3].min() > 0.3


def test_latency_spread_must_be_counted_as_camera_noise(ntnu_old_solution, tmp_path):
    """An estimator that trusts the 2021 camera's frames as if they were on time loses the ball.

    The loop's default estimator counts the frame-to-frame latency spread
    (std 2.7 ms at 2 rad/s: ~5 mrad) as camera noise; with only the camera's
    position noise the filter chases late frames and the ball slips.
    """
    ntnu_solution = ntnu_old_solution
    robot = ntnu_solution.robot
    spec = SimRig(robot, orbit_start_state(ntnu_solution)).spec
    naive = StateEstimator(spec, frame_inertia=robot.params.frame_inertia,
                           camera_accuracy=robot.params.sensors.camera_accuracy, theta_accel_std=5.0,
                           phi_accel_std=5.0, initial_phi_d=ntnu_solution.mean_speed, robot=robot)
    report, _ = rolls_on(ntnu_solution, robot.params, 10.0, tmp_path, estimator=naive)
    assert report.status == "stopped" and "SLIP" in report.reason


# -- Monte Carlo pre-flight ----------------------------------------------------------------------------
def test_wilson_interval_solves_the_score_equation():
    """Each bound p solves (p_hat - p)^2 = z^2 p (1 - p) / n (root finding, not the closed form)."""
    from scipy.optimize import brentq

    z = 1.959963984540054
    for successes, runs in [(0, 10), (3, 10), (10, 10), (47, 50), (50, 50)]:
        low, high = wilson_interval(successes, runs)
        p_hat = successes / runs
        score = lambda p: (p_hat - p) ** 2 - z * z * p * (1 - p) / runs  # noqa: E731
        expected_low = 0.0 if successes == 0 else brentq(score, 0.0, p_hat - 1e-12, xtol=1e-14)
        expected_high = 1.0 if successes == runs else brentq(score, p_hat + 1e-12, 1.0, xtol=1e-14)
        assert low == pytest.approx(expected_low, abs=1e-9) and high == pytest.approx(expected_high, abs=1e-9)
        assert low <= p_hat <= high


def test_cases_perturb_the_rig_preset_not_the_file():
    """The twin of a case is the lab preset's, with the documented ranges drawn per seed."""
    params = be.ButterflyRobot.preset("ntnu2021").params
    rng = np.random.default_rng(0)
    twin, _ = perturbed_parameters(params, CASES["J_f -20 %"], rng)
    assert twin.frame_inertia == pytest.approx(0.8 * params.frame_inertia)
    assert twin.ball_inertia == params.ball_inertia and twin.rolling_radius == pytest.approx(params.rolling_radius)
    twin, _ = perturbed_parameters(params, CASES["R +5 %"], rng)
    assert twin.rolling_radius == pytest.approx(1.05 * params.rolling_radius) and twin.ball_radius == params.ball_radius
    ratios, coulombs = [], []
    for _ in range(200):
        twin, draw = perturbed_parameters(params, CASES["ball inertia 1.2-2.0"], rng)
        ratios.append(twin.ball_inertia / (twin.mass * twin.rolling_radius**2))
        twin, draw = perturbed_parameters(params, CASES["Coulomb 0-2x"], rng)
        coulombs.append(twin.actuator.coulomb_friction / params.actuator.coulomb_friction)
    assert 1.2 <= min(ratios) < 1.3 and 1.9 < max(ratios) <= 2.0
    assert 0.0 <= min(coulombs) < 0.1 and 1.9 < max(coulombs) <= 2.0


def test_reference_plan_is_marginal_for_the_light_ball(ntnu_plan):
    """The reference constraint (c = 0.0096) needs more than the available friction on a ball of
    J_b/(m R^2) = 1.2 (the logs' value is ~1.24); c = 0.06 keeps it below 0.7 (docs/robustness.md)."""
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit

    robot, plan = ntnu_plan
    params = robot.params
    light = be.ButterflyRobot(params.replace(ball_inertia=min(BALL_INERTIA_RATIO_RANGE) * params.mass
                                             * params.rolling_radius**2))
    assert periodic_orbit(light, plan.orbit.vhc, mean_speed=2.0).margins["max_friction_usage"] > 1.0
    wider = periodic_orbit(light, nearly_level_constraint(robot, 0.06), mean_speed=2.0).margins
    assert wider["max_friction_usage"] <= 0.7


def test_frame_bias_estimator_follows_a_light_frame():
    """On a twin whose frame is 20 % lighter than the model's, the loop's estimator (frame-bias state,
    phi propagated by the ball's row) estimates phi_d 5x better than the plain model prediction.

    Both estimators see the same measurements of one run (the controller is fed the twin's true state)
    and are judged against the twin's true state: rms 0.020 against 0.116 rad/s here.
    """
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    from butterfly_edu.rig.loop import FRAME_BIAS_STD

    robot = be.ButterflyRobot.preset("ntnu2021")
    orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.06), mean_speed=2.0)
    controller = OrbitalStabilizer.design(robot, orbit, samples=150)
    solution = Solution.from_orbit(robot, "nearly_level", (0.06,), orbit, controller)
    light = robot.params.replace(frame_inertia=0.8 * robot.params.frame_inertia)
    rig = SimRig(be.ButterflyRobot(light), orbit_start_state(solution), seed=4)
    sensors = robot.params.sensors
    accuracy = math.hypot(sensors.camera_accuracy,
                          0.09 * 2.0 * (sensors.camera_latency[1] - sensors.camera_latency[0]) / math.sqrt(12))
    estimators = {bias: StateEstimator(rig.spec, frame_inertia=robot.params.frame_inertia, camera_accuracy=accuracy,
                                       theta_accel_std=5.0, phi_accel_std=5.0, initial_phi_d=2.0, robot=robot,
                                       frame_bias_std=bias) for bias in (None, FRAME_BIAS_STD)}
    errors = {bias: [] for bias in estimators}
    torque = 0.0
    controller.reset()
    for k in range(3000):
        m = rig.read()
        truth = rig.state
        for bias, estimator in estimators.items():
            estimate = estimator.update(m, torque)
            if k >= 500:  # after the start-up transient
                errors[bias].append((estimate.phi - truth[1], estimate.phi_d - truth[3]))
        torque = rig.write(max(-0.1, min(0.1, controller.torque(*truth))))
        rig.advance(rig.spec.control_period)
    assert rig.fall_reason is None
    rms = {bias: np.sqrt(np.mean(np.square(values), axis=0)) for bias, values in errors.items()}
    old, new = rms[None], rms[FRAME_BIAS_STD]
    assert new[1] < 0.05 and new[1] < 0.3 * old[1], (old, new)
    assert new[0] < old[0], (old, new)


@pytest.fixture(scope="module")
def ntnu_robust_solution():
    """The new set-up of benchmarks/robustness.py: nearly level c = 0.06 (friction use <= 0.26 for every
    ball inertia ratio 1.2-2.0) at 2 rad/s, the default design (4 states, friction feedforward) for a
    ball of inertia ratio 1.6, the middle of the rig's range (session 6)."""
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit

    robot = be.ButterflyRobot.preset("ntnu2021")
    orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.06), mean_speed=2.0)
    return Solution.from_orbit(robot, "nearly_level", (0.06,), orbit,
                               OrbitalStabilizer.design(robot, orbit, samples=200, ball_inertia_ratio=1.6))


SUITE_SEEDS, SUITE_DURATION = 3, 10.0


@pytest.mark.slow
def test_monte_carlo_new_controller_against_old(ntnu_robust_solution, ntnu_old_solution):
    """Reduced Monte Carlo on the ntnu2021 twin (its camera, estimated velocities), every case, both set-ups.

    The full version (>= 50 seeds x 60 s) is benchmarks/robustness.py. Lock-step and seeded, so the
    outcome does not depend on the machine. The estimator has the lab's model (the preset with the
    controller's design ball), never the twin's drawn parameters (session 7). The new set-up (robust plan,
    4-state design for a ball of ratio 1.6, frame-bias estimator) holds every case in every seed; the old one (reference plan, 3-state design, no
    friction feedforward, the estimator without the bias state) fails some, and the report names a
    failure kind for every failed run.
    """
    new = preflight(ntnu_robust_solution, "ntnu2021", seeds=SUITE_SEEDS, duration=SUITE_DURATION, processes=2)
    old = preflight(ntnu_old_solution, "ntnu2021", seeds=SUITE_SEEDS, duration=SUITE_DURATION, processes=2,
                    estimator_options={"frame_bias_std": None})
    assert [c.name for c in new.cases] == [c.name for c in DEFAULT_CASES]
    for b in new.cases + old.cases:
        assert b.runs == SUITE_SEEDS and b.low <= b.rate <= b.high
        assert (b.first_failure is None) == (b.successes == b.runs)
        assert sum(b.failures.values()) == b.runs - b.successes
    assert all(c.rate == 1.0 for c in new.cases), new.lines()
    assert sum(c.successes for c in old.cases) < sum(c.successes for c in new.cases), (new.lines(), old.lines())
    assert all(run["kind"] in (None, "slip", "lift-off", "rolled back", "saturation", "stopped") for run in old.runs)
