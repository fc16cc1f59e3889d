"""The hidden checks of assignment 5 (motion planning): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

import math

import numpy as np

from checks import reference as ref
from checks.common import (item)
from checks.core import AnswerError


# -- assignment 5: motion planning, judged by the library on the student's choice ----------
#: Items that grade another notebook variable than their own name (several items judge one answer).
ANSWER_OF = {name: "servo_choice" for name in ("alpha_margin", "closure", "normal_force_margin", "friction_margin",
                                               "torque_margin")}
#: The anti-copy rules (stated in the notebook's first cell): the library functions that compute the graded
#: quantity; calling anything that reaches them (derived from the library's source) costs the item, except the
#: notebook's own tool, ``periodic_orbit`` (behind ``orbit_of``), which computes an orbit's margins for the student.
#: The plan: the margins of an orbit, which the planner (plan_orbit, feasible_speeds) searches over.
PLANNER = ("butterfly_edu.planning.orbit_margins",)
ORBIT_TOOL = ("butterfly_edu.planning.periodic_orbit",)
#: The requirements of assignment 5 (the defaults of butterfly_edu.planning.PlanRequirements).
MIN_ALPHA_RATIO, MIN_NORMAL_FORCE_RATIO, MAX_FRICTION_USAGE = 0.1, 0.2, 0.7
ALPHA_MESSAGE = "alpha comes too close to zero on the orbit (the reduced dynamics are nearly singular)"
CLOSURE_MESSAGE = "the planned motion is not a closed one-directional orbit"
NORMAL_FORCE_MESSAGE = "the frame does not press the ball hard enough: F_n falls below 0.2 m g on the orbit"
FRICTION_MESSAGE = "the ball would slip: |F_t| exceeds 0.7 mu_eff F_n somewhere on the orbit"
TORQUE_MESSAGE = "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"


def _choice(servo_choice):
    """``(family, parameters, mean_speed)`` of a valid choice, or :class:`AnswerError`."""
    from butterfly_edu.planning import FAMILIES

    if not isinstance(servo_choice, dict):
        raise AnswerError(f"servo_choice must be a dict with family, parameters and mean_speed, got a "
                          f"{type(servo_choice).__name__}")
    missing = [k for k in ("family", "parameters", "mean_speed") if k not in servo_choice]
    if missing:
        raise AnswerError(f"servo_choice misses {', '.join(missing)}")
    family = servo_choice["family"]
    if family not in FAMILIES:
        raise AnswerError(f"servo_choice['family'] is {family!r}; choose one of {sorted(FAMILIES)}")
    try:
        parameters = tuple(float(v) for v in np.atleast_1d(np.asarray(servo_choice["parameters"], dtype=float)))
        speed = float(servo_choice["mean_speed"])
    except (TypeError, ValueError):
        raise AnswerError("servo_choice['parameters'] must be numbers and servo_choice['mean_speed'] a number") from None
    if not parameters or not all(math.isfinite(v) for v in parameters + (speed,)) or not speed > 0:
        raise AnswerError("the parameters must be finite numbers and the mean speed a positive number (rad/s)")
    return family, parameters, speed


_ORBITS = {}


def _planned_orbit(servo_choice):
    """The library's periodic orbit of the choice (cached), or the library's reason why there is none."""
    from butterfly_edu.planning import FAMILIES, NoPeriodicOrbitError, periodic_orbit

    key = _choice(servo_choice)
    if key not in _ORBITS:
        family, parameters, speed = key
        robot = ref.planning_robot()
        try:
            _ORBITS[key] = (periodic_orbit(robot, FAMILIES[family](robot, parameters), mean_speed=speed), None)
        except (NoPeriodicOrbitError, ValueError) as error:
            _ORBITS[key] = (None, str(error))
    return _ORBITS[key]


def _margin_item(servo_choice, name, passes, message, describe):
    orbit, error = _planned_orbit(servo_choice)
    if orbit is None:
        if name == "alpha_margin" and "alpha" in error:
            print(f"✗ {ALPHA_MESSAGE}: {error}")
        else:
            print(f"✗ no periodic orbit to check {name} on: {error}")
        return 0.0
    if passes(orbit):
        print(f"✓ {name}: {describe(orbit)}")
        return 1.0
    print(f"✗ {message} ({describe(orbit)})")
    return 0.0


@item("a5", "alpha_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_alpha_margin(servo_choice):
    return _margin_item(servo_choice, "alpha_margin", lambda o: o.margins["min_abs_alpha_ratio"] >= MIN_ALPHA_RATIO,
                        ALPHA_MESSAGE, lambda o: f"min |alpha| / max |alpha| = {o.margins['min_abs_alpha_ratio']:.3f}, "
                        f"at least {MIN_ALPHA_RATIO} required")


@item("a5", "closure", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_closure(servo_choice):
    return _margin_item(servo_choice, "closure", lambda o: o.closure_error <= 1e-6 and float(np.min(o.phi_d)) > 0,
                        CLOSURE_MESSAGE, lambda o: f"relative closure error {o.closure_error:.1e}, "
                        f"min phi_d = {float(np.min(o.phi_d)):.3f} rad/s")


@item("a5", "normal_force_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_normal_force_margin(servo_choice):
    return _margin_item(servo_choice, "normal_force_margin",
                        lambda o: o.margins["min_normal_force_ratio"] >= MIN_NORMAL_FORCE_RATIO, NORMAL_FORCE_MESSAGE,
                        lambda o: f"min F_n = {o.margins['min_normal_force_ratio']:.3f} m g at phi = "
                        f"{o.margins['min_normal_force_at']:.3f} rad")


@item("a5", "friction_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_friction_margin(servo_choice):
    return _margin_item(servo_choice, "friction_margin",
                        lambda o: o.margins["max_friction_usage"] <= MAX_FRICTION_USAGE, FRICTION_MESSAGE,
                        lambda o: f"max |F_t| / (mu_eff F_n) = {o.margins['max_friction_usage']:.3f} at phi = "
                        f"{o.margins['max_friction_usage_at']:.3f} rad")


@item("a5", "torque_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_torque_margin(servo_choice):
    return _margin_item(servo_choice, "torque_margin", lambda o: o.margins["max_torque"] <= o.margins["torque_limit"],
                        TORQUE_MESSAGE, lambda o: f"max |u| = {o.margins['max_torque']:.4f} N m, limit "
                        f"{o.margins['torque_limit']:.3f} N m")
