"""Rig adapter: the twin, the sensors, the estimator, the loop, the supervisor and fault injection."""
from __future__ import annotations

import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.rig import Fault, SimRig, load_log, orbit_start_state, run_loop
from butterfly_edu.rig.replay import ReplayRig, parse_text_log
from butterfly_edu.rig.sensors import CameraModel, Encoder

LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "rig-logs"
RELAXED = 0.05  # controller deadline for tests that are not about deadlines (CI machines get preempted)


def xi_of_truth(solution, log):
    states = log["true_state"]
    return np.array([solution.controller.transverse_state(*s)[0] for s in states[::10]])


# -- twin and sensors ------------------------------------------------------------------------
def test_encoder_quantizes_to_8192_counts():
    encoder = Encoder(8192)
    assert encoder.counts(2 * math.pi) == 8192
    assert encoder.counts(-1e-9) == -1
    assert abs(encoder.angle(encoder.counts(1.2345)) - 1.2345) <= encoder.resolution / 2


def test_ntnu2021_camera_rate_drops_and_latency():
    params = be.preset("ntnu2021")
    camera = CameraModel(params.sensors, np.random.default_rng(3))
    frames = []
    for k in range(20000):  # 20 s at 1 kHz
        t = k * 1e-3
        camera.capture(t, 0.0, 0.1)
        frames += camera.arrived(t)
    assert abs(camera.frames_captured / 20.0 - 165) < 2
    assert 0.04 <= camera.frames_dropped / camera.frames_captured <= 0.07 + 0.01
    latency = np.array([f.arrival_time - f.capture_time for f in frames])
    assert latency.min() >= 8.7e-3 - 1e-12 and latency.max() <= 18e-3 + 2e-3  # in-order arrival may add a little
    assert np.all(np.diff([f.arrival_time for f in frames]) >= 0)


def test_simrig_is_seeded_and_repeatable(solution):
    def run(seed):
        rig = SimRig(solution.robot, orbit_start_state(solution), seed=seed)
        out = []
        with rig:
            for _ in range(300):
                m = rig.read()
                out.append((m.encoder, m.camera_x))
                rig.write(0.01)
                rig.advance(1e-3)
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_simrig_clamps_torque_and_zeroes_on_exit():
    with SimRig("ntnu2021") as rig:
        assert rig.write(5.0) == pytest.approx(0.1)
        assert rig.write(float("nan")) == 0.0
        rig.write(-1.0)
        rig.advance(0.02)
        assert rig.applied_torque == pytest.approx(-0.1, rel=1e-3)  # current loop settled (1 ms lag)
    assert rig.last_command == 0.0 and rig.commanded_torque == 0.0


def test_big_torque_throws_the_ball_off():
    rig = SimRig("icra2015", (0.0, 0.3, 0.0, 0.0))
    with rig:
        for _ in range(2000):
            rig.write(-0.1)
            rig.advance(1e-3)
            if rig.fall_reason:
                break
        for _ in range(200):
            rig.advance(1e-3)
        m = rig.read()
    assert rig.fall_reason and m.faults & (Fault.SLIP | Fault.CONTACT_LOST)
    assert not m.camera_valid and math.isnan(m.camera_x)


# -- closed loop -----------------------------------------------------------------------------
def test_solution_rolls_on_twin_and_log_is_complete(solution_path, solution, tmp_path):
    log_path = tmp_path / "run.npz"
    report = run_loop(SimRig(solution.robot, orbit_start_state(solution), seed=1), solution_path, 4.0,
                      log_path=log_path, deadline=RELAXED)
    assert report.ok, report.summary()
    log, meta = load_log(log_path)
    assert meta["solution_sha256"] == report.solution_sha256 and len(report.solution_sha256) == 64
    assert len(log["t"]) == 4000 and log["transverse"].shape == (4000, 3)
    assert np.sqrt(np.mean(xi_of_truth(solution, log) ** 2)) < 0.3
    good = slice(200, None)  # estimator errors against the truth
    assert np.max(np.abs(log["phi_hat"][good] - log["true_state"][good, 1])) < 0.01
    assert np.sqrt(np.mean((log["phi_d_hat"][good] - log["true_state"][good, 3]) ** 2)) < 0.05
    assert log["phi_hat"][-1] - log["phi_hat"][200] > 4.0  # it rolls one way


@pytest.mark.realtime
def test_realtime_simrig_keeps_time(solution):
    report = run_loop(SimRig(solution.robot, orbit_start_state(solution), realtime=True), solution, 1.0,
                      deadline=RELAXED)
    assert report.ok, report.summary()
    assert report.lateness_p50 < 1e-3


# -- fault injection -------------------------------------------------------------------------
def _assert_safe(report, rig, log_path):
    assert rig.last_command == 0.0 and rig.commanded_torque == 0.0
    log, meta = load_log(log_path)
    assert meta["status"] == report.status and meta["reason"] == report.reason
    assert log["command"][-1] == 0.0
    return log


def test_controller_exception_stops_safely(solution, tmp_path):
    calls = []

    def bad(theta, phi, theta_d, phi_d):
        calls.append(1)
        if len(calls) > 100:
            raise RuntimeError("student bug")
        return solution.controller.torque(theta, phi, theta_d, phi_d)

    rig = SimRig(solution.robot, orbit_start_state(solution))
    report = run_loop(rig, bad, 2.0, log_path=tmp_path / "r.npz", deadline=RELAXED)
    assert report.status == "stopped" and "RuntimeError: student bug" in report.reason
    _assert_safe(report, rig, tmp_path / "r.npz")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "0.1"])
def test_bad_torque_value_stops_safely(solution, tmp_path, value):
    rig = SimRig(solution.robot, orbit_start_state(solution))
    report = run_loop(rig, lambda *x: value, 1.0, log_path=tmp_path / "r.npz", deadline=RELAXED)
    assert report.status == "stopped" and "controller returned" in report.reason
    _assert_safe(report, rig, tmp_path / "r.npz")


@pytest.mark.parametrize("realtime", [False, pytest.param(True, marks=pytest.mark.realtime)])
def test_sleeping_controller_is_caught_at_its_deadline(solution, tmp_path, realtime):
    def sleepy(theta, phi, theta_d, phi_d):
        if phi > 0.1:
            time.sleep(10.0)  # far past any deadline: must be interrupted, not waited for
        return solution.controller.torque(theta, phi, theta_d, phi_d)

    rig = SimRig(solution.robot, orbit_start_state(solution), realtime=realtime)
    start = time.perf_counter()
    report = run_loop(rig, sleepy, 2.0, log_path=tmp_path / "r.npz", deadline=0.005)
    assert time.perf_counter() - start < 3.0
    assert report.status == "stopped" and "deadline" in report.reason
    _assert_safe(report, rig, tmp_path / "r.npz")


def test_controller_that_swallows_the_interrupt_is_still_caught(tmp_path):
    def stubborn(*x):
        end = time.perf_counter() + 0.02
        while time.perf_counter() < end:
            try:
                time.sleep(0.001)
            except BaseException:  # noqa: BLE001
                pass
        return 0.0

    rig = SimRig("icra2015")
    report = run_loop(rig, stubborn, 0.5, log_path=tmp_path / "r.npz", deadline=0.005)
    assert report.status == "stopped" and "deadline" in report.reason


def test_camera_dropout_stops_with_ball_lost(solution, tmp_path):
    rig = SimRig(solution.robot, orbit_start_state(solution))
    original = rig.camera.capture
    rig.camera.capture = lambda t, x, y, valid=True: original(t, x, y, valid=valid and t < 0.5)
    report = run_loop(rig, solution, 2.0, log_path=tmp_path / "r.npz", deadline=RELAXED)
    assert report.status == "stopped" and report.reason.startswith("ball lost")
    assert report.faults == Fault.BALL_LOST
    log = _assert_safe(report, rig, tmp_path / "r.npz")
    assert 0.5 < log["t"][-1] < 0.6


def test_torque_demand_above_limit_is_clamped(tmp_path):
    rig = SimRig("icra2015", (0.0, 0.0, 0.0, 0.0))
    report = run_loop(rig, lambda *x: 3.0, 0.2, log_path=tmp_path / "r.npz", deadline=RELAXED)
    log, _ = load_log(tmp_path / "r.npz")
    assert np.nanmax(np.abs(log["command"])) <= 0.1
    assert np.any(log["demand"] == 3.0) and report.saturation_share > 0.9


def test_plan_that_loses_contact_ends_with_the_ball_fallen(tmp_path):
    # The ball at rest off the waist, pushed hard: it slips or lifts off, as a bad plan would.
    rig = SimRig("icra2015", (0.0, 0.3, 0.0, 0.0))
    report = run_loop(rig, lambda *x: -0.1, 3.0, log_path=tmp_path / "r.npz", deadline=RELAXED)
    assert report.status == "stopped" and "rig reports fault" in report.reason
    assert report.faults & (Fault.SLIP | Fault.CONTACT_LOST)
    assert rig.fall_reason in report.extra["fall_reason"]
    _assert_safe(report, rig, tmp_path / "r.npz")


@pytest.mark.realtime
def test_sigterm_zeroes_the_torque(solution, tmp_path):
    rig = SimRig(solution.robot, orbit_start_state(solution), realtime=True)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        report = run_loop(rig, solution, 3.0, log_path=tmp_path / "r.npz", deadline=RELAXED)
    finally:
        timer.cancel()
    assert report.status == "interrupted" and "SIGTERM" in report.reason
    _assert_safe(report, rig, tmp_path / "r.npz")


def test_loop_failure_keeps_the_log(tmp_path):
    class BrokenRig(SimRig):
        def read(self):
            if self.time > 0.1:
                raise OSError("cable pulled")
            return super().read()

    rig = BrokenRig("icra2015")
    report = run_loop(rig, lambda *x: 0.0, 1.0, log_path=tmp_path / "r.npz")
    assert report.status == "error" and "cable pulled" in report.reason
    assert load_log(tmp_path / "r.npz")[1]["status"] == "error"


# -- replay ----------------------------------------------------------------------------------
def test_replay_of_own_log_reproduces_the_estimates(solution, tmp_path):
    log_path = tmp_path / "run.npz"
    run_loop(SimRig(solution.robot, orbit_start_state(solution), seed=2), solution, 1.0, log_path=log_path,
             deadline=RELAXED)
    original, _ = load_log(log_path)
    replay = ReplayRig.from_run_log(log_path)
    from butterfly_edu.rig.estimation import StateEstimator
    from butterfly_edu.rig.loop import FRAME_BIAS_STD

    estimator = StateEstimator(replay.spec, camera_accuracy=20e-6, theta_accel_std=5.0, phi_accel_std=5.0,
                               initial_phi_d=solution.mean_speed, robot=solution.robot, frame_bias_std=FRAME_BIAS_STD)
    phi = []
    for i in range(replay.samples):
        phi.append(estimator.update(replay.read(), original["command"][i - 1] if i else 0.0).phi)
        replay.advance()
    assert np.allclose(np.array(phi)[50:], original["phi_hat"][50:], atol=1e-9)


def test_synthetic_text_log_is_parsed_by_line(tmp_path):
    path = tmp_path / "log.txt"
    lines = ["\x1b[1;32m[ 50%] Building CXX object\x1b[0m", "user@rig:~$ ./run", "[obs] q1 : 1 q2: 2 dq1: 3 dq2: 4"]
    for k in range(-100, 200):
        t = 5.0 + k * 1e-3
        lines.append(f"\x1b[0m[inf] t={t:.5f},torque=0.02,theta={0.5 * k * 1e-3:.6f},phi=0.1,dtheta=0.5,dphi=0,"
                     f"x={0.0001 * (k // 6):.7f},y=0.085")
    lines.append("[inf] t=9.0,torque=0.1,theta=bad")  # a broken line is skipped
    path.write_text("\n".join(lines))
    data = parse_text_log(path)
    assert len(data["t"]) == 200 and data["t"][0] == 5.0 and data["torque"][0] == 0.02
    rig = ReplayRig.from_text_log(path)
    seqs = []
    for _ in range(rig.samples):
        seqs.append(rig.read().camera_seq)
        rig.advance()
    assert seqs[-1] == len(set(seqs)) and seqs[-1] in (33, 34)


def test_2021_logs_replay_through_the_estimator():
    path = LOGS / "working_controller_for_check.txt"
    if not path.exists():
        pytest.skip(f"2021 rig logs not found at {LOGS} (optional data, see shared/data/rig-logs/README.md)")
    data = parse_text_log(path)
    rig = ReplayRig.from_text_log(path)
    from butterfly_edu.rig.estimation import StateEstimator

    estimator = StateEstimator(rig.spec, camera_accuracy=1e-4)
    theta, phi = [], []
    for i in range(min(rig.samples, 8000)):
        estimate = estimator.update(rig.read(), rig.recorded_torque)
        theta.append(estimate.theta)
        phi.append(estimate.phi)
        rig.advance()
    n = len(phi)
    # Our phi estimate (from x, y and theta) follows the rig's own phi estimate.
    error = np.abs(np.array(phi)[100:] - data["phi"][100:n])
    assert np.median(error) < 0.05
    assert np.max(np.abs(np.array(theta) - data["theta"][:n])) < 0.02  # filtered, torque-driven prediction
