"""The catalogued mistakes of assignment 1 (curve geometry, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

import sympy as sp

from checks import reference as ref
from checks.mistakes import Mistake, _function


CATALOGUE = (
    Mistake("a1.ball_only_dof", "degrees_of_freedom", lambda right, S: (right[0] - 1, right[1]),
            "the free system's count leaves out one body: count the coordinates of every moving part"),
    Mistake("a1.constraints_not_removed", "degrees_of_freedom", lambda right, S: (right[0], right[0]),
            "the rolling model's count ignores the constraints: each holonomic constraint removes one coordinate"),
    Mistake("a1.unnormalised_tangent", "unit_tangent", _function(lambda f, d, p: d.diff(p)),
            "the tangent is not of unit length: divide by the speed |d delta/dp|"),
    Mistake("a1.inward_normal", "outward_normal", _function(lambda f, d, p: -f(d, p)),
            "the normal points into the frame: the outward normal turns the tangent by +90 degrees with J"),
    Mistake("a1.unnormalised_normal", "outward_normal", _function(lambda f, d, p: ref.J * d.diff(p)),
            "the normal is not of unit length: rotate the unit tangent, not d delta/dp"),
    Mistake("a1.curvature_sign", "signed_curvature", _function(lambda f, d, p: -f(d, p)),
            "the curvature has the opposite sign: with dt/ds = -kappa n_out a convex arc must give kappa > 0"),
    Mistake("a1.unsigned_curvature", "signed_curvature", _function(lambda f, d, p: sp.Abs(f(d, p))),
            "the curvature is never negative: the butterfly's waist is concave, so the signed curvature changes sign"),
    Mistake("a1.curvature_per_parameter", "signed_curvature",
            _function(lambda f, d, p: f(d, p) * sp.sqrt(d.diff(p).dot(d.diff(p)))),
            "this is the rate of turn per unit of p, not per unit of arc length: divide by the speed once more"),
    Mistake("a1.inward_offset", "ball_centre", _function(lambda f, d, p, R: 2 * d - f(d, p, R)),
            "the ball centre is offset to the wrong side of the edge: the ball sits outside the frame"),
    Mistake("a1.edge_arc_length", "centre_speed",
            _function(lambda f, d, p, R: sp.sqrt(d.diff(p).dot(d.diff(p)))),
            "this is the arc-length element of the edge, not of the ball-centre curve rho"),
    Mistake("a1.missing_rotation", "ball_position",
            _function(lambda f, d, p, R, theta, w: f(d, p, R, 0, w)),
            "the position is in frame coordinates: the frame has turned by theta"),
    Mistake("a1.inverse_rotation", "ball_position",
            _function(lambda f, d, p, R, theta, w: f(d, p, R, -theta, w)),
            "the frame is turned the wrong way: T(theta) maps frame to world coordinates, counter-clockwise positive"),
    Mistake("a1.edge_length", "centre_curve_length", lambda right, S: ref.icra2015_lengths()["edge"],
            "this is the length of the edge; s is the arc length of the ball-centre curve"),
    Mistake("a1.ball_radius_for_rolling_radius", "centre_curve_length",
            lambda right, S: ref.icra2015_lengths()["ball_radius"],
            "the offset uses the ball's own radius: on two plates the centre runs at the rolling radius"),
)
