"""Shared fixtures: one planned and stabilized solution file per test session."""
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.solution import Solution, load_solution


@pytest.fixture(scope="session")
def solution_path(tmp_path_factory):
    robot = be.ButterflyRobot()
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0))
    path = tmp_path_factory.mktemp("rig") / "plan.json"
    Solution.from_plan(robot, plan, samples=200).save(path)
    return path


@pytest.fixture(scope="session")
def solution(solution_path):
    return load_solution(solution_path)
