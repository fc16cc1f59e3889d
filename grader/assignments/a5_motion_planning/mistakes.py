"""The catalogued mistakes of assignment 5 (motion planning, the format: ``checks.mistakes``).

Registered by ``checks.mistakes`` from this folder.
"""
from __future__ import annotations

from checks import reference as ref
from checks.mistakes import Mistake


def _phase(**wrong):
    """A ``phase_margins`` with one catalogued mistake (the reference with a term left out)."""
    return lambda right, S: (lambda choice, phi, phi_d: ref.a5_phase_margins(choice, phi, phi_d, **wrong))


CATALOGUE = (
    Mistake("a5.too_fast_for_friction", "friction_margin",
            lambda right, S: {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 2.0},
            "the ball would slip: |F_t| exceeds 0.7 mu_eff F_n somewhere on the orbit"),
    Mistake("a5.torque_over_limit", "torque_margin",
            lambda right, S: {"family": "sinusoidal", "parameters": (-0.12,), "mean_speed": 3.0},
            "the motor cannot deliver the nominal torque: it exceeds the preset's torque limit"),
    Mistake("a5.crawling_orbit", "speed_margin",
            lambda right, S: {"family": "nearly_level", "parameters": (0.1,), "mean_speed": 0.5},
            "the ball all but stops: phi_d falls below 0.25 of the mean speed on the orbit"),
    Mistake("a5.even_term_drifts", "closure",
            lambda right, S: {"family": "skewed", "parameters": (-0.3, 0.005), "mean_speed": 2.0},
            "the motion is not a closed orbit: after a half turn phi_d does not return to its start, "
            "so the speed drifts from turn to turn"),
    Mistake("a5.theta_dd_without_curvature", "phase_margins", _phase(curvature_term=False),
            "theta_dd misses Theta'' phi_d^2: differentiate theta_d = Theta'(phi) phi_d once more"),
    Mistake("a5.phi_dd_ignored", "phase_margins", _phase(phi_dd_term=False),
            "theta_dd misses Theta' phi_dd: the ball accelerates along the constraint, "
            "phi_dd = -(beta phi_d^2 + gamma) / alpha"),
    Mistake("a5.mu_not_effective", "phase_margins",
            _phase(friction=ref.planning_robot().params.friction_coefficient),
            "the friction use divides by mu, not by the two plates' mu_eff (assignment 3.5)"),
)
