"""butterfly-edu: physics, planning and control of the butterfly robot, for teaching.

The library is organised one concept per module:

- :mod:`~butterfly_edu.geometry`: the frame edge and the ball-centre curve;
- :mod:`~butterfly_edu.parameters`: rig parameters and presets;
- :mod:`~butterfly_edu.symbolic`: sympy derivations (energies, Lagrange equations);
- :mod:`~butterfly_edu.lecture_model`: the 4-DOF model in ``(theta, s, w, psi)`` and its constraints;
- :mod:`~butterfly_edu.robot`: the rolling model in ``(theta, phi)`` and the contact forces;
- :mod:`~butterfly_edu.servo` and :mod:`~butterfly_edu.reduced`: servo constraints and reduced dynamics;
- :mod:`~butterfly_edu.simulation`: simulation of the rolling model with contact events;
- :mod:`~butterfly_edu.drawing`: pictures, phase portraits and animations.

Examples
--------
>>> import butterfly_edu as be
>>> robot = be.ButterflyRobot()
>>> robot.params.name
'icra2015'
"""
import importlib

#: Public name -> module that defines it. Imported on first use (PEP 562), so that
#: ``import butterfly_edu.symbolic`` does not pay for scipy (graders start many kernels).
_EXPORTS = {
    "geometry": ("BallCurve", "Butterfly", "CosineSeries", "GeometryError", "PolarProfile", "SampledContour"),
    "parameters": ("ActuatorSpec", "ParameterError", "RobotParameters", "SensorSpec", "preset"),
    "reduced": ("ReducedDynamics", "SingularServoConstraintError", "alpha_beta_gamma"),
    "robot": ("ButterflyRobot",),
    "servo": ("ServoConstraint", "ServoConstraintError"),
    "simulation": ("SimulationError", "SimulationResult", "simulate"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'butterfly_edu' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_MODULE_OF))


__version__ = "0.1.0"

__all__ = [
    "ActuatorSpec",
    "BallCurve",
    "Butterfly",
    "ButterflyRobot",
    "CosineSeries",
    "GeometryError",
    "ParameterError",
    "PolarProfile",
    "ReducedDynamics",
    "RobotParameters",
    "SampledContour",
    "SensorSpec",
    "ServoConstraint",
    "ServoConstraintError",
    "SimulationError",
    "SimulationResult",
    "SingularServoConstraintError",
    "alpha_beta_gamma",
    "preset",
    "simulate",
]
