"""The catalogued mistakes of assignment 6 (lab preparation, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

import math


from checks.mistakes import Mistake, _other_orbit_file, _with_component


CATALOGUE = (
    Mistake("a6.xi_from_speeds", "transverse_coordinates",
            lambda right, S: _with_component(right, 0, lambda x, xi, y, y_d: x[3] - math.sqrt(x[3] ** 2 - xi)),
            "xi compares speeds; the orbit is described by phi_d squared, Y*(phi)"),
    Mistake("a6.y_d_without_chain_rule", "transverse_coordinates",
            lambda right, S: _with_component(right, 2, lambda x, xi, y, y_d: x[2] - (x[2] - y_d) / x[3]),
            "y_d misses the chain rule: Theta(phi) changes because phi moves, at the rate phi_d"),
    Mistake("a6.y_sign", "transverse_coordinates",
            lambda right, S: _with_component(right, 1, lambda x, xi, y, y_d: -y),
            "y has the wrong sign: it is the frame angle's excess over the constraint"),
    Mistake("a6.gains_too_high", "robustness", lambda right, S: 20.0 * right,
            "high gains amplify the camera's noise and delay"),
    Mistake("a6.solution_for_another_orbit", "solution_file", lambda right, S: _other_orbit_file(right),
            "the file is for another orbit"),
)
