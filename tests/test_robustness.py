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
from butterfly_edu.solution import Solution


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
def ntnu_solution():
    robot = be.ButterflyRobot.preset("ntnu2021")
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0))
    return Solution.from_plan(robot, plan, samples=200)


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


def test_latency_spread_must_be_counted_as_camera_noise(ntnu_solution, tmp_path):
    """An estimator that trusts the 2021 camera's frames as if they were on time loses the ball.

    The loop's default estimator counts the frame-to-frame latency spread
    (std 2.7 ms at 2 rad/s: ~5 mrad) as camera noise; with only the camera's
    position noise the filter chases late frames and the ball slips.
    """
    robot = ntnu_solution.robot
    spec = SimRig(robot, orbit_start_state(ntnu_solution)).spec
    naive = StateEstimator(spec, frame_inertia=robot.params.frame_inertia,
                           camera_accuracy=robot.params.sensors.camera_accuracy, theta_accel_std=5.0,
                           phi_accel_std=5.0, initial_phi_d=ntnu_solution.mean_speed, robot=robot)
    report, _ = rolls_on(ntnu_solution, robot.params, 10.0, tmp_path, estimator=naive)
    assert report.status == "stopped" and "SLIP" in report.reason
