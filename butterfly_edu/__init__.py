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
from .geometry import BallCurve, Butterfly, CosineSeries, GeometryError, PolarProfile, SampledContour
from .parameters import ActuatorSpec, ParameterError, RobotParameters, SensorSpec, preset
from .reduced import ReducedDynamics, SingularServoConstraintError, alpha_beta_gamma
from .robot import ButterflyRobot
from .servo import ServoConstraint, ServoConstraintError
from .simulation import SimulationError, SimulationResult, simulate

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
