"""The catalogued mistakes of assignment 5 (motion planning, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

from checks.mistakes import Mistake


CATALOGUE = (
    Mistake("a5.too_fast_for_friction", "friction_margin",
            lambda right, S: {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 2.0},
            "the ball would slip: |F_t| exceeds 0.7 mu_eff F_n somewhere on the orbit"),
    Mistake("a5.torque_over_limit", "torque_margin",
            lambda right, S: {"family": "sinusoidal", "parameters": (-0.1,), "mean_speed": 1.5},
            "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"),
)
