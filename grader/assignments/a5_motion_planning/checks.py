"""The hidden checks of assignment 5 (motion planning): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).

Three kinds of answer: ``phase_margins``, the student's own computation of the contact margins at
phase points of a constraint, called on hidden choices and points and compared with the library's
forces; ``servo_choice``, a plan judged by six requirements, one item each; ``fast_choice``, a
plan at 2.5 rad/s or more, judged by all of them at once. The requirements' numbers are
``butterfly_edu.planning.PlanRequirements``' defaults, the ones lecture 05 and its explorer show.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from checks import reference as ref
from checks.common import _first_matching_mistake, item
from checks.core import AnswerError


# -- assignment 5: motion planning, judged by the library on the student's choice ----------
#: Items that grade another notebook variable than their own name (several items judge one answer).
ANSWER_OF = {**{name: "servo_choice" for name in ("alpha_margin", "closure", "normal_force_margin", "friction_margin",
                                                  "torque_margin", "speed_margin")},
             "fast_plan": "fast_choice"}
#: The anti-copy rules (stated in the notebook's first cell): the library functions that compute the graded
#: quantity; calling anything that reaches them (derived from the library's source) costs the item, except the
#: notebook's own tool, ``periodic_orbit`` (behind ``orbit_of``, which hands the student only the phase curve).
#: The plan: the margins of an orbit, which the planner (plan_orbit, feasible_speeds) searches over.
PLANNER = ("butterfly_edu.planning.orbit_margins",)
#: phase_margins is the student's own computation of the contact forces and friction use at a phase point.
FORCES = ("butterfly_edu.terms.contact_force_terms", "butterfly_edu.robot.ButterflyRobot.friction_usage")
ORBIT_TOOL = ("butterfly_edu.planning.periodic_orbit",)


@functools.lru_cache(maxsize=None)
def _required():
    """``PlanRequirements()``, read at the first a5 check: importing the planner (scipy's splines, about 0.5 s)
    would otherwise be paid by every re-check of every assignment, since the registry loads all checks."""
    from butterfly_edu.planning import PlanRequirements

    return PlanRequirements()


#: The module's lazy attributes (:func:`__getattr__`): the requirements and the messages that state their numbers.
_LIMITS = {"MIN_ALPHA_RATIO": "min_alpha_ratio", "MIN_NORMAL_FORCE_RATIO": "min_normal_force_ratio",
           "MAX_FRICTION_USAGE": "max_friction_usage", "MIN_SPEED_RATIO": "min_speed_ratio"}
_MESSAGES = {
    "NORMAL_FORCE_MESSAGE": lambda r: f"the frame does not press the ball hard enough: F_n falls below "
                                      f"{r.min_normal_force_ratio:g} m g on the orbit",
    "FRICTION_MESSAGE": lambda r: f"the ball would slip: |F_t| exceeds {r.max_friction_usage:g} mu_eff F_n somewhere "
                                  "on the orbit",
    "SPEED_MESSAGE": lambda r: f"the ball all but stops: phi_d falls below {r.min_speed_ratio:g} of the mean speed on "
                               "the orbit",
}


def __getattr__(name):
    """``REQUIRED``, ``MIN_ALPHA_RATIO``, ... and the messages naming them: ``PlanRequirements()``' defaults."""
    if name == "REQUIRED":
        return _required()
    if name in _LIMITS:
        return getattr(_required(), _LIMITS[name])
    if name in _MESSAGES:
        return _MESSAGES[name](_required())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


ALPHA_MESSAGE = "alpha comes too close to zero on the orbit (the reduced dynamics are nearly singular)"
CLOSURE_MESSAGE = ("the motion is not a closed orbit: after a half turn phi_d does not return to its start, "
                   "so the speed drifts from turn to turn")
TORQUE_MESSAGE = "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"


def _choice(servo_choice, name="servo_choice"):
    """``(family, parameters, mean_speed)`` of a valid choice, or :class:`AnswerError`."""
    if not isinstance(servo_choice, dict):
        raise AnswerError(f"{name} must be a dict with family, parameters and mean_speed, got a "
                          f"{type(servo_choice).__name__}")
    missing = [k for k in ("family", "parameters", "mean_speed") if k not in servo_choice]
    if missing:
        raise AnswerError(f"{name} misses {', '.join(missing)}")
    family = servo_choice["family"]
    if family not in ref.A5_FAMILIES:
        raise AnswerError(f"{name}['family'] is {family!r}; choose one of {list(ref.A5_FAMILIES)}")
    try:
        values = np.asarray(servo_choice["parameters"], dtype=float)
        speed = float(servo_choice["mean_speed"])
    except (TypeError, ValueError):
        raise AnswerError(f"{name}['parameters'] must be a number or a sequence of numbers and "
                          f"{name}['mean_speed'] a number") from None
    if values.ndim > 1:
        raise AnswerError(f"{name}['parameters'] must be a number or a flat sequence of numbers")
    parameters = tuple(float(v) for v in np.atleast_1d(values))
    if not parameters or not all(math.isfinite(v) for v in parameters + (speed,)) or not speed > 0:
        raise AnswerError("the parameters must be finite numbers and the mean speed a positive number (rad/s)")
    count = ref.A5_PARAMETER_COUNT[family]
    if count is not None and len(parameters) != count:
        raise AnswerError(f"the {family} family takes {count} parameter{'s' if count > 1 else ''}, "
                          f"{name}['parameters'] has {len(parameters)}")
    return family, parameters, speed


_MOTIONS = {}


def _planned_motion(servo_choice, name="servo_choice"):
    """The motion judged for the choice (cached; :func:`reference.a5_motion`), or the library's reason for none."""
    from butterfly_edu.planning import NoPeriodicOrbitError

    key = _choice(servo_choice, name)
    if key not in _MOTIONS:
        try:
            _MOTIONS[key] = (ref.a5_motion(*key), None)
        except (NoPeriodicOrbitError, ValueError) as error:
            _MOTIONS[key] = (None, str(error))
    return _MOTIONS[key]


def _closure(m):
    return m.closes


def _describe_closure(m):
    return (f"phi_d^2 changes by {m.closure:.1e} of its value over a half turn, at most {ref.A5_CLOSURE_TOLERANCE:g} "
            "allowed")


#: The six requirements: item, passes(motion), message (text, or a function of the requirements), describe(motion).
#: The order is the report's.
REQUIREMENTS = (
    ("closure", _closure, CLOSURE_MESSAGE, _describe_closure),
    ("alpha_margin", lambda m: m.margins["min_abs_alpha_ratio"] >= _required().min_alpha_ratio, ALPHA_MESSAGE,
     lambda m: f"min |alpha| / max |alpha| = {m.margins['min_abs_alpha_ratio']:.3f}, at least "
               f"{_required().min_alpha_ratio:g} required"),
    ("normal_force_margin", lambda m: m.margins["min_normal_force_ratio"] >= _required().min_normal_force_ratio,
     _MESSAGES["NORMAL_FORCE_MESSAGE"], lambda m: f"min F_n = {m.margins['min_normal_force_ratio']:.3f} m g at phi = "
                                                  f"{m.margins['min_normal_force_at']:.3f} rad"),
    ("friction_margin", lambda m: m.margins["max_friction_usage"] <= _required().max_friction_usage,
     _MESSAGES["FRICTION_MESSAGE"], lambda m: f"max |F_t| / (mu_eff F_n) = {m.margins['max_friction_usage']:.3f} at "
                                              f"phi = {m.margins['max_friction_usage_at']:.3f} rad"),
    ("torque_margin", lambda m: m.margins["max_torque"] <= m.margins["torque_limit"], TORQUE_MESSAGE,
     lambda m: f"max |u| = {m.margins['max_torque']:.4f} N m, limit {m.margins['torque_limit']:.3f} N m"),
    ("speed_margin", lambda m: m.margins["min_speed_ratio"] >= _required().min_speed_ratio, _MESSAGES["SPEED_MESSAGE"],
     lambda m: f"min phi_d = {m.margins['min_speed_ratio']:.3f} of the mean speed at phi = "
               f"{m.margins['min_speed_at']:.3f} rad, at least {_required().min_speed_ratio:g} required"),
)


def _message(message):
    return message(_required()) if callable(message) else message


_BY_NAME = {entry[0]: entry for entry in REQUIREMENTS}


def _margin_item(servo_choice, name):
    _, passes, message, describe = _BY_NAME[name]
    motion, error = _planned_motion(servo_choice)
    if motion is None:
        if name == "alpha_margin" and "alpha" in error:
            print(f"✗ {ALPHA_MESSAGE}: {error}")
        else:
            print(f"✗ no one-directional motion to check {name} on: {error}")
        return 0.0
    if passes(motion):
        print(f"✓ {name}: {describe(motion)}")
        return 1.0
    print(f"✗ {_message(message)} ({describe(motion)})")
    return 0.0


@item("a5", "closure", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_closure(servo_choice):
    return _margin_item(servo_choice, "closure")


@item("a5", "alpha_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_alpha_margin(servo_choice):
    return _margin_item(servo_choice, "alpha_margin")


@item("a5", "normal_force_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_normal_force_margin(servo_choice):
    return _margin_item(servo_choice, "normal_force_margin")


@item("a5", "friction_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_friction_margin(servo_choice):
    return _margin_item(servo_choice, "friction_margin")


@item("a5", "torque_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_torque_margin(servo_choice):
    return _margin_item(servo_choice, "torque_margin")


@item("a5", "speed_margin", 1, computes=PLANNER, allowed=ORBIT_TOOL)
def check_speed_margin(servo_choice):
    return _margin_item(servo_choice, "speed_margin")


@item("a5", "fast_plan", 2, computes=PLANNER, allowed=ORBIT_TOOL)
def check_fast_plan(fast_choice):
    family, parameters, speed = _choice(fast_choice, "fast_choice")
    if speed < ref.A5_FAST_SPEED:
        print(f"✗ the fast plan must roll at a mean speed of at least {ref.A5_FAST_SPEED:g} rad/s, "
              f"fast_choice has {speed:g} rad/s")
        return 0.0
    motion, error = _planned_motion(fast_choice, "fast_choice")
    if motion is None:
        print(f"✗ no one-directional motion for fast_choice: {error}")
        return 0.0
    for name, passes, message, describe in REQUIREMENTS:
        if not passes(motion):
            print(f"✗ fast_choice fails {name}: {_message(message)} ({describe(motion)})")
            return 0.0
    print(f"✓ fast_choice meets all {len(REQUIREMENTS)} requirements at {speed:g} rad/s")
    return 1.0


# -- the student's contact margins at phase points ------------------------------------------
def _margins_of(function, choice, phi, phi_d):
    result = function(dict(choice), np.array(phi), np.array(phi_d))
    try:
        F_n_ratio, usage = result
        F_n_ratio = np.asarray(F_n_ratio, dtype=float).reshape(-1)
        usage = np.asarray(usage, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise AnswerError("phase_margins must return the pair (F_n / (m g), |F_t| / (mu_eff F_n)), "
                          "one array each") from None
    if F_n_ratio.shape != (len(phi),) or usage.shape != (len(phi),):
        raise AnswerError(f"phase_margins must return one value per phase point ({len(phi)} points given), "
                          f"got {F_n_ratio.size} and {usage.size}")
    return F_n_ratio, usage


def _close(a, b):
    return bool(np.all(np.isfinite(a))) and np.allclose(a, b, rtol=1e-6, atol=1e-9)


@item("a5", "phase_margins", 6, computes=FORCES, allowed=ORBIT_TOOL)
def check_phase_margins(phase_margins):
    if not callable(phase_margins):
        raise AnswerError("phase_margins must be a function of (choice, phi, phi_d)")
    answers = [_margins_of(phase_margins, *case) for case in ref.A5_PHASE_CASES]
    expected = [ref.a5_phase_margins(*case) for case in ref.A5_PHASE_CASES]
    right_n = [_close(a[0], e[0]) for a, e in zip(answers, expected)]
    right_t = [_close(a[1], e[1]) for a, e in zip(answers, expected)]
    cases = len(ref.A5_PHASE_CASES)
    earned = sum(right_n) + sum(right_t)
    if earned == 2 * cases:
        print(f"✓ phase_margins gives F_n / (m g) and |F_t| / (mu_eff F_n) on {cases} hidden constraints")
        return 1.0

    def matches(mistake):
        wrong = mistake.produce(None, None)
        return all(_close(a[0], w[0]) and _close(a[1], w[1])
                   for a, w in zip(answers, (wrong(*case) for case in ref.A5_PHASE_CASES)))

    message = _first_matching_mistake("a5", "phase_margins", matches)
    parts = []
    if not all(right_n):
        parts.append(f"F_n / (m g) is wrong on {cases - sum(right_n)} of {cases} hidden constraints")
    if not all(right_t):
        parts.append(f"|F_t| / (mu_eff F_n) is wrong on {cases - sum(right_t)} of {cases} hidden constraints")
    print("✗ " + "; ".join(parts) + (f": {message}" if message else ""))
    return earned / (2 * cases)
