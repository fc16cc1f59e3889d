"""Fidelity of the rolling model to the rig, and calibration of the twin from logs.

Synthetic tests always run: logs are generated with the package's own twin
(:class:`SimRig`) under known parameters, written in the 2021 text format and
read back. Data tests use the 2021 rig's logs in ``../shared/data/rig-logs``
and skip without them.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.rig import RigError, SimRig
from butterfly_edu.rig.cli import main
from butterfly_edu.rig.fidelity import (DEFAULT_TORQUE_PATH, NTNU2021_TORQUE_PATH, RollingModel, TorquePath,
                                        fit_torque_path, load_recording, loop_clock, replay_fidelity, split_runs,
                                        unactuated_residual)
from butterfly_edu.rig.identify import (fit_rolling_radius, identify, identify_ball_inertia, identify_frame,
                                        load_preset_file, save_preset_file, with_rolling_radius)

LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "rig-logs"
NTNU = be.preset("ntnu2021")


def needs_logs(*names):
    missing = [n for n in names if not (LOGS / n).is_file()]
    if missing:
        pytest.skip(f"the 2021 rig logs are not available ({', '.join(missing)} missing under {LOGS})")
    return [LOGS / n for n in names]


# -- synthetic logs in the 2021 text format -----------------------------------------------------
def _line(t, torque, theta, x, y):
    phi = math.atan2(x, y) + theta if (x or y) else 0.0
    return (f"[inf] t={t:.6f},torque={torque:.6g},theta={theta:.6f},phi={phi:.6f},dtheta=0,dphi=0,"
            f"x={x:.7f},y={y:.7f}")


def _record(rig, seconds, torque_of_time, start=5.0, ball=True, logged_gain=1.0):
    """The twin's run as 2021 log lines; the line prints the command divided by ``logged_gain``."""
    lines = ["\x1b[32mScript started\x1b[0m", "[inf] initializing hardware.."]
    resolution = rig.spec.encoder_resolution if hasattr(rig.spec, "encoder_resolution") else 2 * math.pi / 8192
    period = rig.spec.control_period
    previous = None
    with rig:
        for _ in range(int(seconds / period)):
            m = rig.read()
            theta = (m.encoder + 0.5) * resolution
            speed = 0.0 if previous is None else (theta - previous) / period
            previous = theta
            u = torque_of_time(m.time, theta, speed)
            x, y = (m.camera_x, m.camera_y) if ball and m.camera_valid else (0.0, 0.0)
            lines.append(_line(start + m.time, u / logged_gain, (m.encoder + 0.5) * resolution, x, y))
            rig.write(u)
            rig.advance(period)
    return lines


@pytest.fixture(scope="module")
def step_log(tmp_path_factory):
    """Three 0.6 s torque steps of 0.05 N m without the ball (time restarts at 5 s each run)."""
    lines = []
    for run in range(3):
        rig = SimRig(NTNU, initial_state=(0.3 * run, 0.0, 0.0, 0.0), seed=run, noise=False)
        rig.ball_on = False
        lines += _record(rig, 0.6, lambda t, *_: 0.05, ball=False)
    path = tmp_path_factory.mktemp("logs") / "step.txt"
    path.write_text("\n".join(lines))
    return path


@pytest.fixture(scope="module")
def two_level_logs(tmp_path_factory):
    """Torque steps of 0.01 and 0.05 N m without the ball, three runs each, one log per level."""
    folder = tmp_path_factory.mktemp("levels")
    paths = []
    for level in (0.01, 0.05):
        lines = []
        for run in range(3):
            rig = SimRig(NTNU, initial_state=(0.3 * run, 0.0, 0.0, 0.0), seed=10 + run, noise=False)
            rig.ball_on = False
            lines += _record(rig, 0.6, lambda t, *_, u=level: u, ball=False)
        paths.append(folder / f"step_{level:g}.txt")
        paths[-1].write_text("\n".join(lines))
    return paths


@pytest.fixture(scope="module")
def oscillation_log(tmp_path_factory):
    """8 s of the ball oscillating about the waist with the frame (practically) still."""
    params = NTNU.replace(frame_inertia=50.0)
    rig = SimRig(params, initial_state=(0.0, 0.15, 0.0, 0.0), seed=4, noise=True)
    path = tmp_path_factory.mktemp("logs") / "free.txt"
    path.write_text("\n".join(_record(rig, 8.0, lambda t, *_: 0.0)))
    return path, params


@pytest.fixture(scope="module")
def rolling_log(tmp_path_factory):
    """3 s of the twin under a varying torque, with its latency and drop model but no noise."""
    rig = SimRig(NTNU, initial_state=(0.0, 0.15, 0.0, 0.0), seed=2, noise=False)

    def torque(t, theta, speed):  # the frame is rocked about theta = 0 by a PD law, the ball oscillates
        return float(np.clip(-0.05 * (theta - 0.1 * math.sin(3.0 * t)) - 0.003 * speed, -0.02, 0.02))

    lines = _record(rig, 3.0, torque)
    assert rig.ball_on, rig.fall_reason
    path = tmp_path_factory.mktemp("logs") / "rolling.txt"
    path.write_text("\n".join(lines))
    return path, rig.spec.camera_latency


# the twin behind a torque path different from the preset's: a 4 ms current loop, 3 mN m of Coulomb friction,
# and a motor that gives 4 % more torque than the logged command says
TORQUE_PATH_TRUTH = {"gain": 1.04, "coulomb": 3.0e-3, "lag": 4e-3}


@pytest.fixture(scope="module")
def torque_path_log(tmp_path_factory):
    """5 s of the twin with the ball under TORQUE_PATH_TRUTH: a PD law rocks the frame, and a 5 mN m square wave
    at 2.3 Hz on top gives the torque steps that tell a current-loop lag from a torque gain (with smooth
    excitation alone the two trade off, and the fit's lag was off by 2.6 standard errors)."""
    actuator = dataclasses.replace(NTNU.actuator, coulomb_friction=TORQUE_PATH_TRUTH["coulomb"],
                                   current_loop_time_constant=TORQUE_PATH_TRUTH["lag"])
    params = NTNU.replace(actuator=actuator)
    rig = SimRig(params, initial_state=(0.0, 0.15, 0.0, 0.0), seed=1, noise=True)

    def torque(t, theta, speed):
        square = 0.005 if math.sin(2 * math.pi * 2.3 * t) > 0 else -0.005
        return float(np.clip(-0.05 * (theta - 0.04 * math.sin(3.0 * t)) - 0.003 * speed + square, -0.025, 0.025))

    lines = _record(rig, 5.0, torque, logged_gain=TORQUE_PATH_TRUTH["gain"])
    assert rig.ball_on, rig.fall_reason
    path = tmp_path_factory.mktemp("logs") / "torque_path.txt"
    path.write_text("\n".join(lines))
    return path, params, rig.spec.camera_latency


# -- the models ----------------------------------------------------------------------------------
def test_centre_variant_is_the_package_model():
    model = RollingModel(NTNU, "centre")
    robot = be.ButterflyRobot(NTNU)
    rng = np.random.default_rng(0)
    theta, p, theta_d, p_d, u = rng.uniform(-1, 1, (5, 20))
    a_theta, a_p = model.accelerations(theta, p, theta_d, p_d, 0.05 * u)
    for k in range(20):
        expected = robot.edge_angle_dynamics(theta[k], p[k], theta_d[k], p_d[k], 0.05 * u[k])[:2]
        assert np.allclose([a_theta[k], a_p[k]], expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("variant", ["centre", "edge"])
def test_both_variants_conserve_their_energy(variant):
    """The edge-arc equations come from a Lagrangian: without torque and friction K + U is conserved."""
    params = NTNU.replace(actuator=be.parameters.ActuatorSpec())
    model = RollingModel(params, variant)
    state = np.array([[0.2], [0.4], [1.5], [-2.0]])

    def energy(y):
        M11, M12, M22, *_ = model.terms(y[0], y[1], y[2], y[3])
        rho = model.ball_world(y[0], y[1])
        K = 0.5 * (M11 * y[2] ** 2 + 2 * M12 * y[2] * y[3] + M22 * y[3] ** 2)
        return K + params.mass * params.gravity * rho[1]

    out = model.simulate(state, lambda t: 0.0, np.array([0.0]), [0.3], step=5e-4)
    assert abs(energy(out[0.3])[0] - energy(state)[0]) < 1e-7 * abs(energy(state)[0])


def test_edge_variant_changes_the_spin_inertia_by_the_stretch():
    """In the arc length s of the ball centre the spin inertia is J_b / (R (1 + R kappa_e))^2."""
    model = RollingModel(NTNU, "edge")
    p = np.array([0.0, 0.7, 1.4])
    _, _, M22, *_rest, geo = model.terms(0.0, p, 0.0, 0.0)
    R, m, J_b = NTNU.rolling_radius, NTNU.mass, NTNU.ball_inertia
    assert np.allclose(M22 / geo["s_p"] ** 2, m + J_b / (R * geo["stretch"]) ** 2)


# -- preset files ----------------------------------------------------------------------------------
def test_preset_file_round_trip_and_errors(tmp_path):
    params = with_rolling_radius(NTNU.replace(ball_inertia=4.1e-7, name="x"), 10.35e-3)
    path = tmp_path / "p.json"
    save_preset_file(params, path, {"a": 1})
    loaded = load_preset_file(path)
    assert np.array_equal(loaded.shape.coefficients, params.shape.coefficients)
    assert loaded.replace(shape=params.shape) == params
    assert be.ButterflyRobot(loaded).params.rolling_radius == pytest.approx(10.35e-3, rel=1e-12)
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "other"}')
    with pytest.raises(ValueError, match="not a butterfly-edu preset"):
        load_preset_file(bad)


# -- identification on synthetic logs ------------------------------------------------------------
def test_frame_identification_recovers_the_twin(step_log):
    runs = split_runs(step_log)
    assert len(runs) == 3
    result = identify_frame(runs, coulomb=NTNU.actuator.coulomb_friction)
    assert result.frame_inertia == pytest.approx(NTNU.frame_inertia, rel=3e-3)
    assert result.viscous == pytest.approx(NTNU.actuator.viscous_friction, rel=0.25)
    low, high = result.interval()
    assert low < result.frame_inertia < high


def test_two_torque_levels_separate_inertia_and_coulomb_friction(two_level_logs):
    """A_k = (u_k - c)/J_f at 0.01 and 0.05 N m: the twin's J_f, c and b come back within their standard errors."""
    runs = [run for path in two_level_logs for run in split_runs(path)]
    result = identify_frame(runs)
    assert result.coulomb_identified and result.levels == (0.01, 0.05) and result.runs == 6
    truth = {"J_f": (NTNU.frame_inertia, result.frame_inertia, max(result.frame_inertia_se, result.spread_se)),
             "c": (NTNU.actuator.coulomb_friction, result.coulomb, max(result.coulomb_se, result.coulomb_spread_se)),
             "b": (NTNU.actuator.viscous_friction, result.viscous, result.viscous_se)}
    for name, (true, found, se) in truth.items():
        assert abs(found - true) <= 3 * se, (name, found, true, se)
    # and the errors are informative, not absurdly large: J_f to 0.1 %, c to 5 %, b to 10 %
    assert truth["J_f"][2] < 1e-3 * NTNU.frame_inertia
    assert truth["c"][2] < 0.05 * NTNU.actuator.coulomb_friction
    assert truth["b"][2] < 0.1 * NTNU.actuator.viscous_friction
    low, high = result.coulomb_interval()
    assert low < NTNU.actuator.coulomb_friction < high
    # an independent route: the per-run accelerations lie on the line A = (u - c)/J_f
    for (A, _), run in zip(result.per_run, runs):
        assert A == pytest.approx((run.torque[0] - result.coulomb) / result.frame_inertia, rel=2e-3)


def test_one_torque_level_keeps_the_coulomb_assumption(step_log):
    result = identify_frame(split_runs(step_log))
    assert not result.coulomb_identified and result.levels == (0.05,)
    assert result.coulomb == NTNU.actuator.coulomb_friction and math.isnan(result.coulomb_se)
    with pytest.raises(RigError, match="positive torque"):
        identify_frame([run for run in split_runs(step_log)][:1] + [_negated(split_runs(step_log)[0])])


def _negated(run):
    import dataclasses

    return dataclasses.replace(run, torque=-run.torque)


def test_identify_cli_with_two_levels_says_so(two_level_logs, capsys):
    assert main(["identify", *map(str, two_level_logs), "--quick"]) == 0
    text = capsys.readouterr().out
    assert "Coulomb c (identified)" in text and "torque levels 0.01, 0.05 N m" in text
    assert "one torque level only" not in text
    # a given Coulomb friction is kept, and J_f still comes from both levels
    assert main(["identify", *map(str, two_level_logs), "--quick", "--coulomb", "0.0021"]) == 0
    text = capsys.readouterr().out
    assert "Coulomb c (given, not identified) | 0.0021 N m" in text and "given (--coulomb), not identified" in text
    runs = [run for path in two_level_logs for run in split_runs(path)]
    given = identify_frame(runs, coulomb=NTNU.actuator.coulomb_friction)
    assert not given.coulomb_identified and given.coulomb == NTNU.actuator.coulomb_friction
    assert abs(given.frame_inertia - NTNU.frame_inertia) <= 3 * max(given.frame_inertia_se, 1e-3 * NTNU.frame_inertia)


def test_ball_inertia_and_rolling_radius_recovered_from_a_free_oscillation(oscillation_log):
    path, params = oscillation_log
    recording = load_recording(path)
    assert recording.frame_still and recording.has_ball
    R, rms = fit_rolling_radius([recording], params.shape)
    assert R == pytest.approx(params.rolling_radius, abs=0.1e-3)
    assert rms < 0.2e-3
    ball = identify_ball_inertia(recording, params, "centre")
    true_ratio = params.ball_inertia / (params.mass * params.rolling_radius**2)
    assert ball.ratio == pytest.approx(true_ratio, rel=0.05)
    assert ball.period_model == pytest.approx(ball.period_measured, rel=0.02)


def test_identify_cli_writes_a_preset_the_twin_accepts(step_log, oscillation_log, tmp_path, capsys):
    out = tmp_path / "preset.json"
    assert main(["identify", str(step_log), str(oscillation_log[0]), "--out", str(out), "--quick"]) == 0
    text = capsys.readouterr().out
    assert "J_f" in text and "waist fit (preset)" in text
    assert "one torque level only (0.05 N m): J_f assumes Coulomb friction 0.0021 N m" in text
    params = load_preset_file(out)
    robot = be.ButterflyRobot(params)
    assert params.frame_inertia == pytest.approx(NTNU.frame_inertia, rel=3e-3)
    with SimRig(robot, (0.0, 0.0, 0.0, 0.0)) as rig:
        rig.write(0.0)
        rig.advance(0.01)


def test_fidelity_of_the_twin_against_its_own_log(rolling_log):
    path, latency = rolling_log
    recording = load_recording(path, latency=latency)
    result = replay_fidelity(recording, NTNU, "centre", horizons=(0.1, 0.2), spacing=0.1, delay=1e-3)
    assert len(result.starts) >= 15
    for h in (0.1, 0.2):
        model_ball = result.statistic("model", "ball", h)
        assert model_ball < 0.3e-3, model_ball
        assert model_ball < 0.5 * result.statistic("constant velocity", "ball", h)
        assert result.statistic("model", "theta", h) < 0.5 * result.statistic("constant velocity", "theta", h)
    residual = unactuated_residual(recording, NTNU, "centre")
    assert residual["relative"] < 0.1


def _stalled(lines, period_lines=97, stall=6e-3):
    """The 2021 logs' printing: every ``period_lines`` lines the printed t stalls for ``stall`` s and then catches up."""
    out, k = [], 0
    stalled_until = None
    for line in lines:
        if not line.startswith("[inf] t="):
            out.append(line)
            continue
        head, rest = line[len("[inf] t="):].split(",", 1)
        t = float(head)
        if k % period_lines == 0:
            stalled_until = t + stall
        printed = max(t, stalled_until) if stalled_until is not None else t
        if stalled_until is not None and t > stalled_until:
            stalled_until = None
        out.append(f"[inf] t={printed:.6f},{rest}")
        k += 1
    return out


def test_loop_clock_undoes_print_stalls(rolling_log, tmp_path):
    """Stalls in the printed times (as in the 2021 logs) hurt the replay; the loop clock recovers the loop's times."""
    path, latency = rolling_log
    clean = load_recording(path, latency=latency, clock="logged")
    stalled_path = tmp_path / "stalled.txt"
    stalled_path.write_text("\n".join(_stalled(path.read_text().splitlines())))
    printed = load_recording(stalled_path, latency=latency, clock="logged")
    loop = load_recording(stalled_path, latency=latency)
    assert printed.t.size < loop.t.size == clean.t.size  # the printed clock drops lines that repeat a time
    assert np.ptp(np.diff(printed.t)) > 5e-3
    # a straight-line clock through the 1.08 ms loop, to a fifth of its period, up to the mean delay of the stalls
    # in its window (an offset common to encoder, torque and camera, so harmless)
    offset = loop.t - clean.t
    assert 0 < np.median(offset) < 1e-3 and np.abs(offset - np.median(offset)).max() < 0.2e-3
    errors = {}
    for name, recording in (("clean", clean), ("printed", printed), ("loop", loop)):
        result = replay_fidelity(recording, NTNU, horizons=(0.1,), spacing=0.1,
                                 torque_path=TorquePath(delay=0.0, lag=NTNU.actuator.current_loop_time_constant))
        errors[name] = np.array([result.statistic("model", "theta", 0.1, q) for q in (50, 90)])
    # median and 90th percentile: the loop clock is as good as the clean log; the stalls' tail is gone
    # (measured: clean 0.22 / 0.67 mrad, printed 0.36 / 1.87, loop clock 0.22 / 0.65)
    assert np.all(errors["loop"] < 1.2 * errors["clean"] + 0.05e-3), errors
    assert errors["printed"][0] > 1.4 * errors["loop"][0] and errors["printed"][1] > 2 * errors["loop"][1], errors
    # the same line index on either clock: the loop clock's times are a straight line through the printed ones
    assert loop_clock(np.array([1.0, 1.0, 1.0]), 5).tolist() == [1.0, 1.0, 1.0]


def test_torque_path_identified_from_a_twin_log(torque_path_log):
    """fit_torque_path recovers the twin's gain, Coulomb friction and current-loop lag within its standard errors."""
    path, params, latency = torque_path_log
    recording = load_recording(path, latency=latency)
    start = TorquePath(delay=0.0, lag=1e-3, coulomb=NTNU.actuator.coulomb_friction)
    fit = fit_torque_path(recording, params, ("gain", "coulomb", "lag"), initial=start)
    assert fit.starts >= 40
    for name, true in TORQUE_PATH_TRUTH.items():
        found, se = fit.values[name], fit.standard_errors[name]
        assert abs(found - true) <= 3 * se, (name, found, true, se)
    # informative standard errors (measured 0.9 %, 1.8 % and 0.46 ms): gain to 2 %, Coulomb friction to 4 %, lag to 1 ms
    assert fit.standard_errors["gain"] < 0.02 and fit.standard_errors["coulomb"] < 0.04 * TORQUE_PATH_TRUTH["coulomb"]
    assert fit.standard_errors["lag"] < 1e-3
    # the fitted path predicts the frame better than the preset's path on the same log
    default = replay_fidelity(recording, params, horizons=(0.1,), torque_path=start)
    fitted = replay_fidelity(recording, params, horizons=(0.1,), torque_path=fit.path)
    assert fitted.statistic("model", "theta", 0.1) < 0.7 * default.statistic("model", "theta", 0.1)


def test_torque_path_model():
    """The lag's response to a held step is the closed form; the 2-per-turn terms enter as documented."""
    path = TorquePath(delay=2e-3, lag=5e-3, gain=1.1)
    times = np.arange(0.0, 0.2, 1.1e-3)
    commands = np.where(times >= 0.05, 0.02, 0.0)
    torque = path.motor_torque(times, commands)
    t_step = times[np.argmax(commands > 0)]
    t = t_step + 2e-3 + np.array([0.0, 3e-3, 17e-3])
    assert np.allclose(torque(t), 1.1 * 0.02 * (1 - np.exp(-(t - t_step - 2e-3) / 5e-3)), rtol=1e-9, atol=1e-12)
    assert torque(np.array([t_step + 1.9e-3]))[0] == 0.0
    friction = TorquePath(coulomb=2e-3, viscous=0.0, coulomb_sin=1e-3, ripple_cos=0.5e-3).friction(NTNU)
    theta = np.array([math.pi / 4, 0.0])
    assert np.allclose(friction(theta, np.array([1.0, -1.0])), [3e-3 + 0.5e-3 * math.cos(math.pi / 2), -2e-3 + 0.5e-3])
    with pytest.raises(ValueError, match="lag"):
        TorquePath(lag=-1.0)
    with pytest.raises(ValueError, match="names"):
        fit_torque_path(None, NTNU, ("mass",))


def test_identify_cli_reports_the_torque_path_of_a_closed_loop_twin_log(rolling_log, tmp_path, capsys):
    """The twin has no torque gain and a 1 ms current loop: gain 1 and a delay of about the lag's 1 ms, within
    their standard errors (this smooth log hardly determines the delay: measured 0 +- 0.9 ms). The frame only
    rocks there, so the 2-per-turn torque is not fitted."""
    out = tmp_path / "preset.json"
    assert main(["identify", str(rolling_log[0]), "--quick", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Torque path from closed-loop logs" in text and "| rolling.txt | ripple" not in text
    import json

    fit = json.loads(out.read_text())["identification"]["torque_path"]["rolling.txt"]
    values, errors = fit["values"], fit["standard_errors"]
    assert set(values) == {"gain", "delay"}
    assert abs(values["gain"] - 1.0) <= 3 * errors["gain"] and errors["gain"] < 0.03, fit
    lag = NTNU.actuator.current_loop_time_constant
    assert abs(values["delay"] - lag) <= 3 * errors["delay"] and errors["delay"] < 2e-3, fit


def test_fidelity_cli_prints_tables(rolling_log, capsys):
    assert main(["fidelity", str(rolling_log[0]), "--latency", str(rolling_log[1])]) == 0
    text = capsys.readouterr().out
    assert "constant velocity" in text and "row-2 residual" in text


def test_identify_refuses_a_step_log_without_a_time_span(tmp_path, capsys):
    """40 lines printed at one time: the loop clock cannot time them, and identify says so in one line."""
    path = tmp_path / "frozen.txt"
    path.write_text("\n".join(_line(5.0, 0.05, 1e-3 * k, 0.0, 0.0) for k in range(40)))
    assert main(["identify", str(path)]) == 1
    err = capsys.readouterr().err
    assert "frozen.txt#1: a torque-step run needs at least 20 log lines over a positive time span" in err
    assert len(err.strip().splitlines()) == 1


def test_cli_reports_a_missing_log(capsys):
    assert main(["fidelity", "/no/such/log.txt"]) == 1
    assert "error" in capsys.readouterr().err


# -- the 2021 rig's logs -----------------------------------------------------------------------------
def test_frame_inertia_from_the_rig_step_response():
    (path,) = needs_logs("step_response_tau_005.txt")
    result = identify_frame(split_runs(path))
    # The conventions' 95 % interval is 8.553-8.573e-4. With the same assumed Coulomb friction our
    # fit may differ from theirs by its own 95 % half-width (two independent estimates) plus
    # 0.1 % for the printing precision of theta in the logs (1e-3 rad at 50-85 rad).
    tolerance = 1.96 * max(result.frame_inertia_se, result.spread_se) + 1e-3 * result.frame_inertia
    assert 8.553e-4 - tolerance <= result.frame_inertia <= 8.573e-4 + tolerance
    assert 0 < result.viscous < 2e-4


def test_free_oscillation_period_and_ball_inertia():
    (path,) = needs_logs("rolling_data.txt")
    recording = load_recording(path)
    params = with_rolling_radius(NTNU, 10.35e-3)
    ball = identify_ball_inertia(recording, params, "centre")
    assert 1.2 <= ball.period_measured <= 1.35
    assert ball.period_model == pytest.approx(ball.period_measured, rel=0.03)
    assert 0.8 < ball.ratio < 3.0


def test_centre_arc_residual_is_smaller_than_edge_arc_on_the_free_oscillation():
    (path,) = needs_logs("rolling_data.txt")
    recording = load_recording(path)
    for params in (NTNU, with_rolling_radius(NTNU, 10.35e-3)):
        centre = unactuated_residual(recording, params, "centre")["relative"]
        edge = unactuated_residual(recording, params, "edge")["relative"]
        assert centre < edge


def test_model_beats_constant_velocity_on_the_rig():
    (path,) = needs_logs("working_controller_for_check.txt")
    result = replay_fidelity(load_recording(path), NTNU, "centre", horizons=(0.1, 0.2), spacing=0.25)
    for h in (0.1, 0.2):
        assert result.statistic("model", "ball", h) < result.statistic("constant velocity", "ball", h)
    assert result.statistic("model", "ball", 0.1) < 2.5e-3


def test_frame_prediction_meets_the_targets_on_the_controlled_run():
    """Issue 14's targets on working_controller (medians over start times): theta <= 5 mrad at 0.1 s, ball <= 2.5 mm at 0.2 s.

    Measured with the loop clock and NTNU2021_TORQUE_PATH: 3.44 and 2.02 (block-bootstrap standard errors of the
    medians 0.19 and 0.16, 1 s blocks); the bounds are those plus about 3 standard errors. Before (printed clock,
    preset torque path): 6.3 and 3.3.
    """
    (path,) = needs_logs("working_controller_for_check.txt")
    recording = load_recording(path)
    result = replay_fidelity(recording, NTNU, horizons=(0.1, 0.2), spacing=0.1, torque_path=NTNU2021_TORQUE_PATH)
    assert len(result.starts) >= 220
    assert result.statistic("model", "theta", 0.1) < 4.0e-3
    assert result.statistic("model", "ball", 0.2) < 2.5e-3
    before = replay_fidelity(load_recording(path, clock="logged"), NTNU, horizons=(0.1, 0.2), spacing=0.1,
                             torque_path=DEFAULT_TORQUE_PATH)
    assert before.statistic("model", "theta", 0.1) > 6e-3 and before.statistic("model", "ball", 0.2) > 3e-3


def test_rig_torque_path_fitted_on_one_half_holds_on_the_other_and_on_take_2():
    """The gain and 2-per-turn torque fitted on the first half of the controlled run are NTNU2021_TORQUE_PATH's, and
    they improve the held-out half and the other log (take_2), not only the half they were fitted on."""
    paths = needs_logs("working_controller_for_check.txt", "take_2.txt")
    controlled, overturn = (load_recording(p) for p in paths)
    middle = 0.5 * (controlled.t[0] + controlled.t[-1])
    fit = fit_torque_path(controlled, NTNU, ("gain", "ripple_cos", "ripple_sin"), start=(controlled.t[0], middle))
    for name, value in fit.values.items():
        assert abs(value - getattr(NTNU2021_TORQUE_PATH, name)) < 0.5 * fit.standard_errors[name], name
    assert fit.values["gain"] - 1 > 4 * fit.standard_errors["gain"]
    assert math.hypot(fit.values["ripple_cos"], fit.values["ripple_sin"]) > 4 * fit.standard_errors["ripple_sin"]
    for recording, starts in ((controlled, np.arange(middle, controlled.t[-1], 0.1)), (overturn, None)):
        medians = [replay_fidelity(recording, NTNU, horizons=(0.1,), starts=starts, spacing=0.1,
                                   torque_path=p).statistic("model", "theta", 0.1)
                   for p in (DEFAULT_TORQUE_PATH, fit.path)]
        assert medians[1] < 0.8 * medians[0], (recording.name, medians)


def test_identify_cli_finds_the_rig_torque_path(capsys, tmp_path):
    """`rig identify` on the controlled run: the gain and 2-per-turn torque of NTNU2021_TORQUE_PATH, and the 4 ms delay."""
    paths = needs_logs("working_controller_for_check.txt")
    out = tmp_path / "rig.json"
    assert main(["identify", *map(str, paths), "--quick", "--out", str(out)]) == 0
    assert "| working_controller_for_check.txt | gain | 1.04" in capsys.readouterr().out
    import json

    fit = json.loads(out.read_text())["identification"]["torque_path"]["working_controller_for_check.txt"]
    values, errors = fit["values"], fit["standard_errors"]
    assert values["gain"] - 1 > 5 * errors["gain"]
    # fitted on the whole log; NTNU2021_TORQUE_PATH on its first half (the other half judged it)
    for name in ("gain", "ripple_cos", "ripple_sin"):
        assert abs(values[name] - getattr(NTNU2021_TORQUE_PATH, name)) < 2.5 * errors[name], (name, fit)
    assert abs(values["delay"] - 4e-3) < 0.5e-3


def test_identify_from_the_rig_logs(tmp_path):
    paths = needs_logs("step_response_tau_005.txt", "rolling_data.txt")
    result = identify(paths, shapes=("waist fit (preset)",), variants=("centre",))
    out = tmp_path / "rig.json"
    save_preset_file(result.params, out, result.report())
    params = load_preset_file(out)
    assert 9.0e-3 < params.rolling_radius < 11.5e-3
    be.ButterflyRobot(params)


def test_rig_fidelity_command_replays_with_the_identified_torque_path(capsys):
    """``rig fidelity`` on the controlled run: the identified torque path is the ntnu2021 default and
    predicts the frame better than the nominal one (the command a TA runs, not just the library)."""
    path = needs_logs("working_controller_for_check.txt")[0]

    def theta_median(*options):
        assert main(["fidelity", str(path), *options]) == 0
        out = capsys.readouterr().out
        row = next(line for line in out.splitlines() if line.endswith("|") and " centre | model |" in line)
        return out.splitlines()[0], float(row.split("|")[3].split("/")[0])

    header, identified = theta_median()
    assert "torque path identified (gain 1.042)" in header
    nominal_header, nominal = theta_median("--torque-path", "nominal")
    assert "torque path nominal (gain 1)" in nominal_header
    assert identified < 4.0 < nominal, (identified, nominal)


def test_replay_rig_runs_on_the_loop_clock(rolling_log, tmp_path):
    """``ReplayRig.from_text_log`` (``--rig replay:LOG``): an estimator replayed on a stalled log sees the
    loop's steady period, not the printed 6 ms jumps (``clock="logged"`` keeps them)."""
    from butterfly_edu.rig.replay import ReplayRig

    path, _ = rolling_log
    stalled_path = tmp_path / "stalled.txt"
    stalled_path.write_text("\n".join(_stalled(path.read_text().splitlines())))

    def steps(clock):
        rig = ReplayRig.from_text_log(stalled_path, discard_before=0.0, clock=clock)
        times = []
        for _ in range(rig.samples):
            times.append(rig.read().time)
            rig.advance()
        return np.diff(times)

    loop, printed = steps("loop"), steps("logged")
    assert loop.min() > 0 and np.ptp(loop) < 0.2e-3, (loop.min(), np.ptp(loop))
    assert np.ptp(printed) > 5e-3
    with pytest.raises(ValueError, match="clock must be"):
        ReplayRig.from_text_log(stalled_path, clock="wall")
