"""The twin rehearsal of assignment 6 (butterfly_edu.rig.rehearsal) and the lab rig as a course setting."""
import json
import math

import numpy as np
import pytest

from butterfly_edu.parameters import preset
from butterfly_edu.rig.rehearsal import (DEGRADED_EXTRA_LATENCY, DEGRADED_NOISE_FACTOR, Rehearsal, cameras,
                                         degraded_camera, rehearse)


def test_the_degraded_camera_is_noisier_in_metres_and_later_and_nothing_else_changes():
    rig = preset("ntnu2021")
    camera = degraded_camera(rig.sensors)
    assert camera.camera_accuracy == pytest.approx(DEGRADED_NOISE_FACTOR * rig.sensors.camera_accuracy)
    assert camera.camera_accuracy == pytest.approx(2e-4)  # a standard deviation in metres, not radians
    assert np.allclose(np.subtract(camera.camera_latency, rig.sensors.camera_latency), DEGRADED_EXTRA_LATENCY)
    assert (camera.camera_rate, camera.camera_drop_rate, camera.encoder_counts) == (
        rig.sensors.camera_rate, rig.sensors.camera_drop_rate, rig.sensors.encoder_counts)
    (own_label, own), (label, degraded) = cameras(rig)
    assert own is rig and "noise" in label and "ms later" in label
    assert degraded.replace(sensors=rig.sensors).to_dict() == rig.to_dict()


def test_the_first_violation_is_the_first_in_time():
    """Rolled back, then slipped: the roll-back is named; a slip alone is a stop; then the error bound."""
    back_then_slip = Rehearsal(False, "slip at t = 3.70 s", -0.32, math.inf, 3.7, rolled_back_at=3.1)
    assert back_then_slip.first_violation(4.0).startswith("the ball rolled back at t = 3.10 s")
    assert "then: slip at t = 3.70 s" in back_then_slip.first_violation(4.0)
    assert Rehearsal(False, "slip at t = 0.7 s", 1.2, math.inf, 0.7).first_violation(4.0) == (
        "the run stopped: slip at t = 0.7 s")
    # the case: a run that looks fine by its error but rolled backwards
    assert "rolled back" in Rehearsal(True, "ran 6 s", -1.54, 0.3, 6.0, rolled_back_at=2.0).first_violation(4.0)
    assert "at most 4 required" in Rehearsal(True, "ran 6 s", 1.1, 7.1, 6.0).first_violation(4.0)
    assert Rehearsal(True, "ran 6 s", 1.1, 3.9, 6.0).first_violation(4.0) is None


def test_rehearse_measures_the_twins_true_state_at_every_cycle():
    """The slowest phi_d and the largest error over the second half, against a separate run of the same seed
    that records the twin's true state itself (the twin is deterministic given its seed)."""
    import butterfly_edu as be
    from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    from butterfly_edu.rig import SimRig, orbit_start_state, run_loop
    from butterfly_edu.rig.loop import orbit_speed_prior
    from butterfly_edu.stabilization import OrbitalStabilizer

    robot = be.ButterflyRobot.preset("icra2015")
    orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.03), mean_speed=1.5)
    controller = OrbitalStabilizer.design(robot, orbit, samples=100)
    offset, duration, seed = (0.02, 0.0, 0.0, 0.1), 2.0, 3
    run = rehearse(controller, robot.params, offset=offset, duration=duration, seed=seed)

    controller.reset()
    start = np.asarray(orbit_start_state(controller)) + offset
    rig = SimRig(be.ButterflyRobot(robot.params), tuple(start), seed=seed)
    truth = []

    def torque(*x):
        truth.append((rig.time, *rig.state))
        return controller.torque(*x)

    report = run_loop(rig, torque, duration, deadline=1.0, handle_signals=False,
                      initial_phi_d=orbit_speed_prior(controller, math.sqrt(orbit.Y_spline()(0.0))))
    truth = np.array(truth)
    late = truth[truth[:, 0] >= duration / 2]
    errors = [math.sqrt(sum(v * v for v in controller.transverse_state(*x))) for x in late[:, 1:]]
    assert report.ok and run.completed and run.rolled_back_at is None
    assert run.min_phi_d == pytest.approx(truth[:, 4].min(), rel=1e-12)
    assert run.error == pytest.approx(max(errors), rel=1e-12)
    assert run.rms_error == pytest.approx(math.sqrt(np.mean(np.square(errors))), rel=1e-9)
    assert run.first_violation(error_bound=run.error * 1.01) is None
    assert "reached" in run.first_violation(error_bound=run.error * 0.99)


def test_the_grading_kernels_get_the_lab_rig_setting(tmp_path, monkeypatch):
    """$BUTTERFLY_EDU_RIG_PRESET reaches the kernel's environment, sandboxed (where all else is cleared) or not."""
    from butterfly_grading.kernel import install_grading_kernel

    monkeypatch.setenv("BUTTERFLY_EDU_RIG_PRESET", "icra2015")
    plain = install_grading_kernel(tmp_path / "plain")
    assert json.loads((plain / "kernel.json").read_text())["env"]["BUTTERFLY_EDU_RIG_PRESET"] == "icra2015"
    boxed = install_grading_kernel(tmp_path / "boxed", sandbox={"root": tmp_path})
    assert json.loads((boxed / "sandbox.json").read_text())["env"]["BUTTERFLY_EDU_RIG_PRESET"] == "icra2015"
    monkeypatch.delenv("BUTTERFLY_EDU_RIG_PRESET")
    unset = install_grading_kernel(tmp_path / "unset", sandbox={"root": tmp_path})
    assert "BUTTERFLY_EDU_RIG_PRESET" not in json.loads((unset / "sandbox.json").read_text())["env"]
