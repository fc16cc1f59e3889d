"""The finished solution: a plan and its controller in one versioned JSON file.

This file is what a lab session deploys to the rig. It holds the preset and
parameters, the servo constraint (family and parameters), the orbit, the
gains K on a grid in phi and the margins. Floats are written with 17
significant digits, so loading gives back exactly the saved numbers.

Examples
--------
>>> import tempfile, os, butterfly_edu as be
>>> from butterfly_edu.planning import plan_orbit, PlanRequirements
>>> robot = be.ButterflyRobot()
>>> plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=1.8), scan=9)
>>> solution = Solution.from_plan(robot, plan, samples=120)
>>> path = os.path.join(tempfile.mkdtemp(), "plan.json")
>>> solution.save(path)
>>> loaded = load_solution(path)
>>> bool((loaded.controller.gains == solution.controller.gains).all())
True
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .geometry import CosineSeries, SampledContour
from .parameters import ActuatorSpec, RobotParameters, SensorSpec
from .planning import FAMILIES
from .robot import ButterflyRobot
from .stabilization import OrbitalStabilizer

__all__ = ["SCHEMA", "SCHEMA_VERSION", "Solution", "SolutionFileError", "load_solution"]

SCHEMA = "butterfly-edu/solution"
SCHEMA_VERSION = 1


class SolutionFileError(ValueError):
    """A solution file that cannot be used; the message names the file and the field."""


def _shape_to_dict(shape):
    if isinstance(shape, CosineSeries):
        return {"type": "cosine_series", "coefficients": shape.coefficients.tolist()}
    if isinstance(shape, SampledContour):
        knots, coefficients, degree = shape.spline()
        return {"type": "periodic_spline", "knots": knots.tolist(), "coefficients": coefficients.tolist(),
                "degree": degree}
    raise SolutionFileError(f"cannot save a frame shape of type {type(shape).__name__}")


def _parameters_to_dict(params):
    return {
        "name": params.name,
        "shape": _shape_to_dict(params.shape),
        "ball_radius": params.ball_radius,
        "rail_half_gap": params.rail_half_gap,
        "mass": params.mass,
        "frame_inertia": params.frame_inertia,
        "ball_inertia": params.ball_inertia,
        "friction_coefficient": params.friction_coefficient,
        "gravity": params.gravity,
        "sensors": {
            "encoder_counts": params.sensors.encoder_counts,
            "camera_rate": params.sensors.camera_rate,
            "camera_accuracy": params.sensors.camera_accuracy,
            "camera_latency": list(params.sensors.camera_latency),
            "camera_drop_rate": list(params.sensors.camera_drop_rate),
        },
        "actuator": {
            "torque_limit": params.actuator.torque_limit,
            "coulomb_friction": params.actuator.coulomb_friction,
            "viscous_friction": params.actuator.viscous_friction,
            "current_loop_time_constant": params.actuator.current_loop_time_constant,
            "control_period": params.actuator.control_period,
        },
    }


class _Reader:
    """Field access that names the file and the path of what is missing or wrong."""

    def __init__(self, path, data):
        self.path = path
        self.data = data

    def error(self, field, problem):
        return SolutionFileError(f"{self.path}: field '{field}' {problem}")

    def get(self, field, kind=None):
        node = self.data
        for part in field.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.error(field, "is missing")
            node = node[part]
        if kind == "number":
            if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
                raise self.error(field, f"must be a finite number, got {node!r}")
        elif kind == "array":
            try:
                node = np.asarray(node, dtype=float)
            except (TypeError, ValueError):
                raise self.error(field, "must be an array of numbers") from None
            if node.size == 0:
                raise self.error(field, "is empty")
            if not np.all(np.isfinite(node)):
                bad = np.argwhere(~np.isfinite(node))[0].tolist()
                raise self.error(field, f"has a non-finite value at index {bad}")
        elif kind == "text" and not isinstance(node, str):
            raise self.error(field, f"must be text, got {node!r}")
        return node


def _parameters_from(reader):
    shape_type = reader.get("parameters.shape.type", "text")
    if shape_type == "cosine_series":
        shape = CosineSeries(reader.get("parameters.shape.coefficients", "array"))
    elif shape_type == "periodic_spline":
        shape = SampledContour.from_spline(reader.get("parameters.shape.knots", "array"),
                                           reader.get("parameters.shape.coefficients", "array"),
                                           int(reader.get("parameters.shape.degree", "number")))
    else:
        raise reader.error("parameters.shape.type",
                           f"is {shape_type!r}; this version reads 'cosine_series' and 'periodic_spline'")
    number = lambda name: reader.get(f"parameters.{name}", "number")  # noqa: E731
    sensors = SensorSpec(
        encoder_counts=int(number("sensors.encoder_counts")),
        camera_rate=number("sensors.camera_rate"),
        camera_accuracy=number("sensors.camera_accuracy"),
        camera_latency=tuple(reader.get("parameters.sensors.camera_latency", "array").tolist()),
        camera_drop_rate=tuple(reader.get("parameters.sensors.camera_drop_rate", "array").tolist()),
    )
    actuator = ActuatorSpec(**{k: number(f"actuator.{k}") for k in (
        "torque_limit", "coulomb_friction", "viscous_friction", "current_loop_time_constant", "control_period")})
    try:
        return RobotParameters(
            shape=shape, sensors=sensors, actuator=actuator, name=reader.get("parameters.name", "text"),
            **{k: number(k) for k in ("ball_radius", "rail_half_gap", "mass", "frame_inertia", "ball_inertia",
                                      "friction_coefficient", "gravity")},
        )
    except ValueError as error:
        raise SolutionFileError(f"{reader.path}: invalid parameters: {error}") from None


@dataclass
class Solution:
    """A deployable plan: robot parameters, servo constraint, orbit, controller and margins."""

    robot: ButterflyRobot
    family: str
    constraint_parameters: tuple
    orbit_phi: np.ndarray
    orbit_Y: np.ndarray
    phi_period: float
    period: float
    controller: OrbitalStabilizer
    margins: dict

    @property
    def mean_speed(self):
        return self.phi_period / self.period

    @property
    def vhc(self):
        """The servo constraint rebuilt from its family and parameters."""
        return FAMILIES[self.family](self.robot, self.constraint_parameters)

    @classmethod
    def from_plan(cls, robot, plan, samples=400, Q=None, R=10.0):
        """Design the orbital stabilizer for a :class:`~butterfly_edu.planning.Plan` and bundle both."""
        controller = OrbitalStabilizer.design(robot, plan.orbit, Q=Q, R=R, samples=samples)
        return cls.from_orbit(robot, plan.family, plan.parameters, plan.orbit, controller)

    @classmethod
    def from_orbit(cls, robot, family, parameters, orbit, controller):
        """Bundle an orbit of a constraint family with a controller of your own.

        Parameters
        ----------
        robot : ButterflyRobot
        family : str
            A key of :data:`butterfly_edu.planning.FAMILIES`.
        parameters : sequence of float
            The family's parameters (the orbit's constraint).
        orbit : PeriodicOrbit
        controller : OrbitalStabilizer
            e.g. from :meth:`OrbitalStabilizer.from_gains` with gains you designed.

        Returns
        -------
        Solution
        """
        if family not in FAMILIES:
            raise ValueError(f"family is {family!r}; known families are {sorted(FAMILIES)}")
        if not isinstance(controller, OrbitalStabilizer):
            raise TypeError(f"controller must be an OrbitalStabilizer, got a {type(controller).__name__}")
        return cls(robot, family, tuple(float(v) for v in parameters), orbit.phi, orbit.Y, orbit.phi_period,
                   orbit.period, controller, dict(orbit.margins))

    def to_dict(self):
        c = self.controller
        return {
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "preset": self.robot.params.name,
            "parameters": _parameters_to_dict(self.robot.params),
            "constraint": {"family": self.family, "parameters": list(self.constraint_parameters)},
            "orbit": {"phi_period": self.phi_period, "period": self.period, "mean_speed": self.mean_speed,
                      "phi": np.asarray(self.orbit_phi).tolist(), "Y": np.asarray(self.orbit_Y).tolist()},
            "controller": {
                "phi": c.phi.tolist(), "gains": c.gains.tolist(), "Theta": c.Theta.tolist(),
                "Theta_1": c.Theta_1.tolist(), "Theta_2": c.Theta_2.tolist(), "Y": c.Y.tolist(),
                "torque_limit": c.torque_limit,
            },
            "margins": {k: float(v) for k, v in self.margins.items()},
        }

    def save(self, path):
        """Write the JSON file (written to a temporary name first, so a crash never leaves half a file)."""
        path = Path(path)
        temporary = path.with_name(path.name + ".partial")
        temporary.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False))
        temporary.replace(path)


def load_solution(path):
    """Read a solution file and rebuild the robot and its controller.

    Raises
    ------
    SolutionFileError
        For a missing or unreadable file, another schema or version, a
        missing field, a non-finite number or inconsistent array sizes; the
        message names the file and the field.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise SolutionFileError(f"{path}: cannot read the solution file ({error.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise SolutionFileError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    reader = _Reader(path, data)
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise SolutionFileError(f"{path}: not a butterfly-edu solution file (schema {data.get('schema') if isinstance(data, dict) else None!r})")
    version = reader.get("version")
    if version != SCHEMA_VERSION:
        raise SolutionFileError(f"{path}: schema version {version!r}; this package reads version {SCHEMA_VERSION}")
    robot = ButterflyRobot(_parameters_from(reader))
    family = reader.get("constraint.family", "text")
    if family not in FAMILIES:
        raise reader.error("constraint.family", f"is {family!r}; known families are {sorted(FAMILIES)}")
    constraint_parameters = tuple(reader.get("constraint.parameters", "array").tolist())
    phi = reader.get("controller.phi", "array")
    gains = reader.get("controller.gains", "array")
    tables = {name: reader.get(f"controller.{name}", "array") for name in ("Theta", "Theta_1", "Theta_2", "Y")}
    if gains.shape != (phi.size, 3):
        raise reader.error("controller.gains", f"must have shape ({phi.size}, 3), got {gains.shape}")
    for name, table in tables.items():
        if table.shape != phi.shape:
            raise reader.error(f"controller.{name}", f"must have {phi.size} values like controller.phi, got {table.size}")
    limit = reader.get("controller.torque_limit")
    if limit is not None:
        limit = reader.get("controller.torque_limit", "number")
    phi_period = reader.get("orbit.phi_period", "number")
    controller = OrbitalStabilizer(robot, phi_period, phi, gains, tables["Theta"], tables["Theta_1"],
                                   tables["Theta_2"], tables["Y"], limit)
    orbit_phi = reader.get("orbit.phi", "array")
    orbit_Y = reader.get("orbit.Y", "array")
    if orbit_phi.shape != orbit_Y.shape:
        raise reader.error("orbit.Y", "must have as many values as orbit.phi")
    margins = {k: reader.get(f"margins.{k}", "number") for k in reader.get("margins")}
    return Solution(robot, family, constraint_parameters, orbit_phi, orbit_Y, phi_period,
                    reader.get("orbit.period", "number"), controller, margins)
