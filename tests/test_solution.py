"""The deployable solution file and the plan / simulate command lines."""
import json
import re

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.cli import main
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.simulation import simulate_sampled
from butterfly_edu.solution import SCHEMA_VERSION, Solution, SolutionFileError, load_solution

ROBOT = be.ButterflyRobot()


@pytest.fixture(scope="module")
def solution_file(tmp_path_factory):
    plan = plan_orbit(ROBOT, "nearly_level", PlanRequirements(mean_speed=1.8), scan=21)
    solution = Solution.from_plan(ROBOT, plan, samples=200)
    path = tmp_path_factory.mktemp("solution") / "plan.json"
    solution.save(path)
    return solution, path


def test_round_trip_is_exact(solution_file):
    """Every array and number comes back bit for bit, and the controller gives the same torque."""
    solution, path = solution_file
    loaded = load_solution(path)
    assert loaded.family == solution.family and loaded.constraint_parameters == solution.constraint_parameters
    for name in ("gains", "Theta", "Theta_1", "Theta_2", "Y", "phi"):
        assert np.array_equal(getattr(loaded.controller, name), getattr(solution.controller, name))
    assert np.array_equal(loaded.orbit_Y, solution.orbit_Y) and loaded.period == solution.period
    assert loaded.margins == solution.margins
    assert loaded.robot.params.frame_inertia == ROBOT.params.frame_inertia
    state = (0.3, 0.4, 1.0, 1.9)
    assert loaded.controller.torque(*state) == solution.controller.torque(*state)
    # the constraint rebuilt from family and parameters matches the tabulated one
    assert np.allclose(loaded.vhc(loaded.controller.phi), loaded.controller.Theta, atol=1e-12)


def test_loaded_controller_stabilizes_in_sampled_time(solution_file):
    """The deployed file, run at the rig's 1 kHz with a zero-order hold, still converges."""
    _, path = solution_file
    loaded = load_solution(path)
    c = loaded.controller
    phi_d0 = float(np.sqrt(c.Y[0]))
    x0 = (float(c.Theta[0]) + 0.05, 0.0, float(c.Theta_1[0]) * phi_d0, 1.2 * phi_d0)
    result = simulate_sampled(loaded.robot, c, x0, 10.0, record_every=10)
    assert result.status == "completed", result.message
    start = np.abs(c.transverse_state(*result.states[:, 0]))
    end = np.abs(c.transverse_state(*result.states[:, -1]))
    assert np.all(end < start / 10 + 1e-3)


def _broken(path, tmp_path, edit, name="broken.json"):
    data = json.loads(path.read_text())
    edit(data)
    target = tmp_path / name
    target.write_text(json.dumps(data))
    return target


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(version=SCHEMA_VERSION + 1), "schema version 3; this package reads versions 1, 2"),
    (lambda d: d.update(schema="something/else"), "not a butterfly-edu solution file"),
    (lambda d: d["controller"].pop("gains"), "field 'controller.gains' is missing"),
    (lambda d: d["controller"]["gains"][3].__setitem__(1, None), "field 'controller.gains' has a non-finite value at index [3, 1]"),
    (lambda d: d["orbit"].update(period=float("inf")), "field 'orbit.period' must be a finite number"),
    (lambda d: d["controller"]["Y"].pop(), "field 'controller.Y' must have 200 values"),
    (lambda d: d["parameters"].update(mass=-1.0), "invalid parameters: field 'parameters.mass' is -1.0, outside"),
    (lambda d: d["constraint"].update(family="spline"), "field 'constraint.family' is 'spline'"),
])
def test_bad_files_fail_with_the_field_named(solution_file, tmp_path, edit, message):
    _, path = solution_file
    with pytest.raises(SolutionFileError, match=re.escape(message)):
        load_solution(_broken(path, tmp_path, edit))


def test_nan_and_unreadable_files(solution_file, tmp_path):
    _, path = solution_file
    text = path.read_text().replace('"period": ', '"period": NaN, "old_period": ', 1)
    nan_file = tmp_path / "nan.json"
    nan_file.write_text(text)
    with pytest.raises(SolutionFileError, match="orbit.period' must be a finite number"):
        load_solution(nan_file)
    (tmp_path / "cut.json").write_text(path.read_text()[:500])
    with pytest.raises(SolutionFileError, match="not valid JSON"):
        load_solution(tmp_path / "cut.json")
    with pytest.raises(SolutionFileError, match="cannot read"):
        load_solution(tmp_path / "missing.json")


def test_plan_and_simulate_commands(tmp_path, capsys):
    """butterfly-edu plan writes a file and a margins table; simulate runs it and saves the plots."""
    out = tmp_path / "plan.json"
    assert main(["plan", "--preset", "icra2015", "--speed", "1.8", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "min F_n / (m g)" in printed and "max |F_t| / (mu_eff F_n)" in printed
    assert load_solution(out).mean_speed == pytest.approx(1.8)
    png = tmp_path / "run.png"
    assert main(["simulate", str(out), "--duration", "3", "--noise", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_plan_command_reports_infeasible_requests(tmp_path, capsys):
    assert main(["plan", "--speed", "6", "--out", str(tmp_path / "x.json")]) == 1
    error = capsys.readouterr().err
    assert "normal force requirement" in error and "at phi =" in error
    assert not (tmp_path / "x.json").exists()


def test_a_measured_contour_survives_the_file(tmp_path):
    """A robot on a sampled contour: its spline is saved and rebuilt exactly."""
    p = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = 0.1095 - 0.0405 * np.cos(2 * p)
    contour = be.SampledContour(r * np.sin(p), r * np.cos(p), smoothing=0)  # symmetric samples: exactly symmetric fit
    robot = be.ButterflyRobot(be.preset().replace(shape=contour))
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=1.8), scan=7)
    path = tmp_path / "contour.json"
    Solution.from_plan(robot, plan, samples=60).save(path)
    loaded = load_solution(path)
    grid = np.linspace(0, 2 * np.pi, 50)
    assert np.array_equal(loaded.robot.params.shape.radius(grid, 2), contour.radius(grid, 2))
