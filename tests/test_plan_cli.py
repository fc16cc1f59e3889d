"""``butterfly-edu plan``: the plan it writes, checked against the library's orbits (issue 14)."""
import re

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.plan_cli import plan_main
from butterfly_edu.planning import PlanRequirements, nearly_level_constraint, periodic_orbit
from butterfly_edu.solution import load_solution
from butterfly_edu.stabilization import OrbitalStabilizer, transverse_linearization


@pytest.fixture
def quick_controller(monkeypatch):
    """The plan command with a fixed-gain controller: the periodic Riccati design takes ~40 s and does
    not enter the orbit these tests check."""
    asked = []

    def design(cls, robot, orbit, *args, **kwargs):
        asked.append(kwargs.get("ball_inertia_ratio"))
        linearization = transverse_linearization(robot, orbit, samples=40)
        controller = cls.from_gains(robot, orbit, linearization, np.tile([0.0, 10.0, 3.0], (40, 1)))
        controller.design_ball_inertia_ratio = kwargs.get("ball_inertia_ratio")
        return controller

    monkeypatch.setattr(OrbitalStabilizer, "design", classmethod(design))
    return asked


def _friction_use(robot, c, mean_speed):
    """Largest ``|F_t| / (mu R_b/R F_n)`` on the robot's own orbit of the nearly-level constraint c,
    with the friction cone written out here (docs/conventions.md), not taken from the orbit's margins."""
    orbit = periodic_orbit(robot, nearly_level_constraint(robot, c), mean_speed=mean_speed)
    params = robot.params
    mu_eff = params.friction_coefficient * params.ball_radius / params.rolling_radius
    assert np.all(orbit.F_n > 0)
    return float(np.max(np.abs(orbit.F_t) / (mu_eff * orbit.F_n)))


def test_ntnu2021_plan_holds_the_friction_for_every_ball_of_its_range(tmp_path, quick_controller, capsys):
    """The written ntnu2021 plan needs at most 0.7 of the friction on balls of J_b/(m R^2) 1.2, 1.6
    and 2.0 (the reference plan, planned for the preset's 1.97 only, needs 2.6 at 1.2), and the command
    says so in the numbers it prints."""
    out = tmp_path / "plan.json"
    assert plan_main(["--preset", "ntnu2021", "--speed", "2.0", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    solution = load_solution(out)
    assert solution.family == "nearly_level" and solution.mean_speed == pytest.approx(2.0)
    (c,) = solution.constraint_parameters
    params = solution.robot.params
    uses = {}
    for ratio in (1.2, 1.6, 2.0):
        ball = be.ButterflyRobot(params.replace(ball_inertia=ratio * params.mass * params.rolling_radius**2))
        uses[ratio] = _friction_use(ball, c, solution.mean_speed)
    assert max(uses.values()) <= 0.7, uses
    said = re.search(r"planned for ball inertia ratios 1\.2-2\.0: c = ([-0-9.e]+), worst friction use ([0-9.]+)",
                     printed)
    assert said, printed
    assert float(said.group(1)) == pytest.approx(c, abs=1e-5)
    # The printed worst is over 5 ratios and the preset's: at least what the three here need.
    assert float(said.group(2)) >= max(uses.values()) - 1e-3
    # The controller is designed for the middle of the documented range, and the file says so.
    assert quick_controller == [1.6] and solution.controller.design_ball_inertia_ratio == 1.6
    assert "designed for a ball of inertia ratio 1.6" in printed


@pytest.mark.parametrize("preset, argv", [("icra2015", []), ("ntnu2021", ["--nominal-ball"])])
def test_a_trusted_ball_gets_the_reference_plan(tmp_path, quick_controller, capsys, monkeypatch, preset, argv):
    """icra2015 (no documented inertia range) and ntnu2021 with --nominal-ball ask the planner for the
    reference plan, the largest smallest slack on the preset's ball only, as before issue 14's change,
    and write what it returns."""
    import butterfly_edu.planning as planning

    asked, planned = [], []

    def spy(robot, family, requirements, **kwargs):
        asked.append(requirements)
        planned.append(real(robot, family, requirements, **kwargs))
        return planned[-1]

    real = planning.plan_orbit
    monkeypatch.setattr(planning, "plan_orbit", spy)
    out = tmp_path / "plan.json"
    assert plan_main(["--preset", preset, "--speed", "2.0", "--out", str(out), "--quiet", *argv]) == 0
    assert "planned for ball inertia ratios" not in capsys.readouterr().out
    assert quick_controller == [None] and load_solution(out).controller.design_ball_inertia_ratio is None
    assert asked == [PlanRequirements(mean_speed=2.0)]
    assert load_solution(out).constraint_parameters == pytest.approx(planned[0].parameters, abs=1e-12)
