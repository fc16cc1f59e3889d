"""The hidden checks of assignment 1 (curve geometry): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

import math

import numpy as np
import sympy as sp

from checks import reference as ref
from checks.common import _first_matching_mistake, item
from checks.core import AnswerError, as_expression, as_matrix, evaluate


#: The library functions that compute this assignment's curve geometry: calling anything that reaches them
#: (derived from the library's source) costs the item (the rule in the notebook's first cell).
GEOMETRY = ("butterfly_edu.geometry.edge_geometry", "butterfly_edu.geometry.BallCurve.at_phi")


# -- assignment 1: functions of a curve, tried on curves the student has not seen ----------
def _evaluate_curve_function(function, name, args_for, shape):
    """Values of a student's curve function on the hidden curves, as floats of ``shape`` per p."""
    p = sp.Symbol("p", real=True)
    results = []
    for curve in ref.HIDDEN_CURVES:
        delta = ref.symbolic_curve(curve, p)
        value = function(*args_for(delta, p))
        if shape == ():
            expression = as_expression(value, f"{name}(...)")
        else:
            expression = as_matrix(value, f"{name}(...)", shape, "a vector in the plane is a 2x1 column")
        extra = sorted(str(s) for s in expression.free_symbols if s != p)
        if extra:
            raise AnswerError(f"{name}(...) depends on {', '.join(extra)}; it may use only its arguments")
        points = {p: np.array(ref.HIDDEN_P, dtype=float)}
        if shape == ():
            values = np.asarray(evaluate(expression, points), dtype=complex)
        else:
            values = np.array([evaluate(entry, points) for entry in expression], dtype=complex).reshape(
                shape + (len(ref.HIDDEN_P),))
        results.append(values)
    return results


ARGUMENTS = {
    "unit_tangent": (lambda d, p: (d, p), (2, 1)),
    "outward_normal": (lambda d, p: (d, p), (2, 1)),
    "signed_curvature": (lambda d, p: (d, p), ()),
    "ball_centre": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R)), (2, 1)),
    "centre_speed": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R)), ()),
    "ball_position": (lambda d, p: (d, p, ref.exact(ref.HIDDEN_R), ref.exact(ref.HIDDEN_THETA),
                                    ref.exact(ref.HIDDEN_W)), (2, 1)),
}


def _curve_function(name, function):
    if not callable(function):
        raise AnswerError(f"{name} must be a function, got a {type(function).__name__}")
    args_for, shape = ARGUMENTS[name]
    values = _evaluate_curve_function(function, name, args_for, shape)
    wrong_curves = []
    for k, (curve, value) in enumerate(zip(ref.HIDDEN_CURVES, values)):
        expected = ref.library_geometry(curve)[name]
        expected = expected.reshape(value.shape)
        if not np.allclose(value, expected, rtol=1e-8, atol=1e-12):
            wrong_curves.append(k)
    if not wrong_curves:
        print(f"✓ {name} is correct on {len(values)} hidden curves")
        return 1.0

    def matches(mistake):
        wrong = _evaluate_curve_function(mistake.produce(getattr(ref, name), None), name, args_for, shape)
        return all(np.allclose(a, b, rtol=1e-8, atol=1e-12) for a, b in zip(values, wrong))

    message = _first_matching_mistake("a1", name, matches)
    print(f"✗ {name} is wrong on {len(wrong_curves)} of {len(values)} hidden curves" + (f": {message}" if message else ""))
    return 0.0


def _register_curve_item(name, points):
    check = item("a1", name, points, computes=GEOMETRY)(lambda function: _curve_function(name, function))
    check.__name__ = f"check_{name}"
    check.__doc__ = f"Points for the student's ``{name}`` on hidden curves."
    return check


check_unit_tangent = _register_curve_item("unit_tangent", 1)
check_outward_normal = _register_curve_item("outward_normal", 1)
check_signed_curvature = _register_curve_item("signed_curvature", 2)
check_ball_centre = _register_curve_item("ball_centre", 1)
check_centre_speed = _register_curve_item("centre_speed", 1)
check_ball_position = _register_curve_item("ball_position", 1)


@item("a1", "degrees_of_freedom", 1)
def check_degrees_of_freedom(degrees_of_freedom):
    if not isinstance(degrees_of_freedom, (tuple, list)) or len(degrees_of_freedom) != 2:
        raise AnswerError("degrees_of_freedom must be a pair (free system, rolling model) of integers")
    if not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in degrees_of_freedom):
        raise AnswerError("degrees_of_freedom must hold integers, e.g. (7, 5)")
    expected = (4, 2)
    right = [a == b for a, b in zip(degrees_of_freedom, expected)]
    if all(right):
        print("✓ degrees_of_freedom is correct")
        return 1.0
    message = _first_matching_mistake("a1", "degrees_of_freedom",
                                      lambda m: tuple(m.produce(expected, None)) == tuple(degrees_of_freedom))
    print("✗ degrees_of_freedom is not correct" + (f": {message}" if message else ""))
    return sum(right) / 2


@item("a1", "centre_curve_length", 2, computes=GEOMETRY)
def check_centre_curve_length(centre_curve_length):
    if isinstance(centre_curve_length, sp.Basic):
        if centre_curve_length.free_symbols:
            raise AnswerError("centre_curve_length must be a number (metres), not a symbolic expression")
        centre_curve_length = float(centre_curve_length)
    if isinstance(centre_curve_length, bool) or not isinstance(centre_curve_length, (int, float, np.floating)):
        raise AnswerError(f"centre_curve_length must be a number in metres, got a {type(centre_curve_length).__name__}")
    if not math.isfinite(centre_curve_length):
        raise AnswerError(f"centre_curve_length is {centre_curve_length}; it must be a finite length")
    lengths = ref.icra2015_lengths()
    if math.isclose(centre_curve_length, lengths["centre"], rel_tol=1e-6):
        print("✓ centre_curve_length is correct")
        return 1.0
    message = _first_matching_mistake("a1", "centre_curve_length", lambda m: math.isclose(
        centre_curve_length, m.produce(lengths["centre"], None), rel_tol=1e-6))
    if message is None and math.isclose(centre_curve_length, lengths["centre"], rel_tol=1e-3):
        message = ("close, but not to 6 significant digits (a relative error below 1e-6): integrate more accurately "
                   "(the integrand is smooth and periodic)")
    print("✗ centre_curve_length is not correct" + (f": {message}" if message else ""))
    return 0.0
