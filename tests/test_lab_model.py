"""The lab's model on the controller side (issue 14, session 7): the design ball in the solution file,
``rig check`` accepting that ball's orbit, and an estimator that never knows a Monte Carlo twin's truth.

The controllers here are built from tables (zero gains), not designed: these tests are about which
model and which orbit go where, and a periodic Riccati design would cost ~10-40 s.
"""
import json
import re

import numpy as np
import pytest

import butterfly_edu as be
import butterfly_edu.rig.loop as loop
from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
from butterfly_edu.rig import SimRig, orbit_start_state, run_loop
from butterfly_edu.rig.cli import recompute_plan
from butterfly_edu.rig.preflight import BALL_INERTIA_RATIO_RANGE, CASES, perturbed_parameters, run_seed
from butterfly_edu.solution import Solution, SolutionFileError, load_solution
from butterfly_edu.stabilization import OrbitalStabilizer

NTNU = be.ButterflyRobot.preset("ntnu2021")
C, SPEED, ROWS = 0.06, 2.0, 64


def _ratio(params):
    return params.ball_inertia / (params.mass * params.rolling_radius**2)


def _table_solution(ratio, Y_scale=1.0):
    """A solution on ntnu2021 (c = 0.06, 2 rad/s) whose controller tables are the orbit of a ball of
    ``ratio`` (None: the preset's), computed here from the ball's own robot, with zero gains."""
    orbit = periodic_orbit(NTNU, nearly_level_constraint(NTNU, C), mean_speed=SPEED)
    ball = NTNU if ratio is None else be.ButterflyRobot(NTNU.params.replace(
        ball_inertia=ratio * NTNU.params.mass * NTNU.params.rolling_radius**2))
    tracked = periodic_orbit(ball, nearly_level_constraint(ball, C), mean_speed=SPEED)
    phi = np.arange(ROWS) * orbit.phi_period / ROWS
    Theta, Theta_1, Theta_2 = (np.asarray(v, dtype=float) for v in orbit.vhc.derivatives(phi)[:3])
    Y = Y_scale * tracked.Y_spline()(phi)
    controller = OrbitalStabilizer(NTNU, orbit.phi_period, phi, np.zeros((ROWS, 3)), Theta, Theta_1, Theta_2, Y,
                                   torque_limit=0.1)
    controller.design_ball_inertia_ratio = ratio
    return Solution.from_orbit(NTNU, "nearly_level", (C,), orbit, controller)


@pytest.fixture(scope="module")
def design_ball_solution():
    return _table_solution(1.6)


@pytest.fixture
def estimator_models(monkeypatch):
    """The robot of every estimator run_loop builds."""
    seen = []

    class Recording(loop.StateEstimator):
        def __init__(self, *args, **kwargs):
            seen.append(kwargs.get("robot"))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(loop, "StateEstimator", Recording)
    return seen


def test_monte_carlo_estimator_has_the_lab_model_not_the_twins(design_ball_solution, estimator_models):
    """In a light-ball seed and a light-frame seed, the estimator's ball and frame are the lab's (preset
    frame, design ball 1.6), never the drawn ones; the twin itself has the drawn parameters."""
    params = NTNU.params
    for name in ("ball inertia 1.2-2.0", "J_f -20 %"):
        drawn, _ = perturbed_parameters(params, CASES[name], np.random.default_rng([3, 0xB077E]))
        run_seed(design_ball_solution, params, CASES[name], 3, 0.02)
        used = estimator_models.pop().params
        assert _ratio(used) == pytest.approx(1.6, rel=1e-12)
        assert used.frame_inertia == params.frame_inertia and used.rolling_radius == params.rolling_radius
        if name.startswith("ball"):
            assert abs(_ratio(drawn) - 1.6) > 1e-3 and used.ball_inertia != drawn.ball_inertia
        else:
            assert drawn.frame_inertia == pytest.approx(0.8 * params.frame_inertia)


def test_run_loop_takes_the_solutions_lab_model_over_the_twins(design_ball_solution, estimator_models):
    """``rig run``'s path on a twin of other parameters: the solution's model with its design ball.
    A bare callable (no model of its own) gets the rig's; an explicit model wins over both."""
    heavy = NTNU.params.replace(ball_inertia=1.95 * NTNU.params.mass * NTNU.params.rolling_radius**2,
                                frame_inertia=1.2 * NTNU.params.frame_inertia)
    start = orbit_start_state(design_ball_solution)
    run_loop(SimRig(be.ButterflyRobot(heavy), start, seed=1), design_ball_solution, 0.01, deadline=1.0,
             handle_signals=False)
    used = estimator_models.pop().params
    assert _ratio(used) == pytest.approx(1.6) and used.frame_inertia == NTNU.params.frame_inertia
    run_loop(SimRig(be.ButterflyRobot(heavy), start, seed=1), lambda *x: 0.0, 0.01, deadline=1.0, handle_signals=False)
    assert estimator_models.pop().params.frame_inertia == heavy.frame_inertia
    run_loop(SimRig(be.ButterflyRobot(heavy), start, seed=1), design_ball_solution, 0.01, deadline=1.0,
             handle_signals=False, model=NTNU.params)
    assert estimator_models.pop().params.ball_inertia == NTNU.params.ball_inertia


def test_design_ratio_round_trips_and_old_files_mean_the_presets_ball(design_ball_solution, tmp_path):
    path = tmp_path / "design.json"
    design_ball_solution.save(path)
    data = json.loads(path.read_text())
    assert data["version"] == 2 and data["controller"]["design_ball_inertia_ratio"] == 1.6
    loaded = load_solution(path)
    assert loaded.controller.design_ball_inertia_ratio == 1.6
    assert _ratio(loaded.lab_model().params) == pytest.approx(1.6)
    assert np.array_equal(loaded.controller.Y, design_ball_solution.controller.Y)
    # a version-1 file has no such field: the preset's ball
    del data["controller"]["design_ball_inertia_ratio"]
    data["version"] = 1
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    loaded = load_solution(old)
    assert loaded.controller.design_ball_inertia_ratio is None
    assert loaded.lab_model().params.ball_inertia == NTNU.params.ball_inertia


@pytest.mark.parametrize("value, problem", [
    (1.0, "it must lie in the documented range 1.2-2"),
    (2.5, "it must lie in the documented range 1.2-2"),
    ("1.6", "must be a finite number"),
    (True, "must be a finite number"),
    (1e400, "must be a finite number"),  # json writes inf as Infinity
])
def test_a_bad_design_ratio_is_one_line_naming_file_and_field(design_ball_solution, tmp_path, value, problem):
    path = tmp_path / "design.json"
    design_ball_solution.save(path)
    text = path.read_text().replace('"design_ball_inertia_ratio": 1.6', '"design_ball_inertia_ratio": '
                                    + ("1e400" if value == 1e400 else json.dumps(value)))
    path.write_text(text)
    with pytest.raises(SolutionFileError) as error:
        load_solution(path)
    message = str(error.value)
    assert "\n" not in message and str(path) in message and "design_ball_inertia_ratio" in message
    assert problem in message, message


def test_rig_check_accepts_the_design_balls_orbit_and_nothing_else():
    """The tables of the ratio-1.6 orbit pass for a file that records 1.6; the preset ball's tables pass
    for a file without a ratio. A file recording 1.6 with the preset ball's (or a scaled) Y, or a
    ratio outside the documented range, is refused by name."""
    assert recompute_plan(_table_solution(1.6), NTNU)[1] is None
    assert recompute_plan(_table_solution(None), NTNU)[1] is None
    claims = _table_solution(None)
    claims.controller.design_ball_inertia_ratio = 1.6  # the preset ball's Y under a 1.6 label
    assert re.match(r"controller\.Y is not the plan's", recompute_plan(claims, NTNU)[1])
    assert re.match(r"controller\.Y is not the plan's", recompute_plan(_table_solution(1.6, 1.001), NTNU)[1])
    low, high = BALL_INERTIA_RATIO_RANGE
    outside = _table_solution(1.6)
    for ratio in (low - 0.05, high + 0.05, float("nan")):
        outside.controller.design_ball_inertia_ratio = ratio
        assert "outside the rig's documented range" in recompute_plan(outside, NTNU)[1]
