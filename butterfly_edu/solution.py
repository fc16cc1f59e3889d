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

from .geometry import GeometryError
from .parameters import ParameterError, RobotParameters
from .planning import FAMILIES
from .robot import ButterflyRobot
from .stabilization import OrbitalStabilizer, design_ball_robot
from .untrusted import MiB, UntrustedFileError, find_non_finite, read_bounded

__all__ = ["SCHEMA", "SCHEMA_VERSION", "Solution", "SolutionFileError", "load_solution"]

SCHEMA = "butterfly-edu/solution"
#: Version 2 adds ``controller.design_ball_inertia_ratio``; version 1 files load as designed for the preset's ball.
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)


class SolutionFileError(ValueError):
    """A solution file that cannot be used; the message names the file and the field."""


#: Largest solution file accepted (a 400-sample design is about 170 kB).
MAX_FILE_BYTES = 8 * MiB
#: Bounds on the tables of a solution file (a design uses 400 rows and a 2001-point orbit grid).
MAX_CONTROLLER_ROWS = 20_000
MIN_CONTROLLER_ROWS = 8
MAX_ORBIT_SAMPLES = 200_001
MAX_CONSTRAINT_PARAMETERS = 64
MAX_CONSTRAINT_VALUE = 100.0
MAX_MARGINS = 64


def _parameters_to_dict(params):
    # kept for older callers; the public form is RobotParameters.to_dict
    return params.to_dict()


class _Reader:
    """Field access that names the file and the path of what is missing or wrong."""

    def __init__(self, path, data):
        self.path = path
        self.data = data

    def error(self, field, problem):
        return SolutionFileError(f"{self.path}: field '{field}' {problem}")

    def get(self, field, kind=None, max_size=None, ndim=None):
        node = self.data
        for part in field.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.error(field, "is missing")
            node = node[part]
        if kind == "number":
            if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
                raise self.error(field, f"must be a finite number, got {node!r:.40}")
            node = float(node)
        elif kind == "array":
            if not isinstance(node, list):
                raise self.error(field, "must be an array of numbers")
            if max_size is not None and len(node) > max_size:
                raise self.error(field, f"has {len(node)} rows; at most {max_size} are accepted")
            try:
                node = np.asarray(node, dtype=float)
            except (TypeError, ValueError, OverflowError):
                raise self.error(field, "must be an array of numbers") from None
            if node.size == 0:
                raise self.error(field, "is empty")
            if ndim is not None and node.ndim != ndim:
                raise self.error(field, f"must be a {ndim}-D array, got shape {node.shape}")
            if not np.all(np.isfinite(node)):
                bad = np.argwhere(~np.isfinite(node))[0].tolist()
                raise self.error(field, f"has a non-finite value at index {bad}")
        elif kind == "text" and not isinstance(node, str):
            raise self.error(field, f"must be text, got {node!r:.40}")
        return node


def _parameters_from(reader):
    """The ``parameters`` block of a solution or preset file, strictly checked (SolutionFileError)."""
    try:
        return RobotParameters.from_dict(reader.get("parameters"), "parameters")
    except (ParameterError, GeometryError) as error:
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

    def lab_model(self, rig_params=None):
        """The model the controller side uses on the lab rig: the rig's preset with the design ball.

        The loop's estimator takes it (:func:`~butterfly_edu.rig.loop.run_loop`), never a twin's
        true (perturbed) parameters: on the real rig nothing else is known.

        Parameters
        ----------
        rig_params : RobotParameters, optional
            The lab rig's preset (a course setting); default the file's own parameters, which
            ``rig check`` requires to equal the rig's.

        Returns
        -------
        ButterflyRobot
            Those parameters with the ball inertia of the controller's
            ``design_ball_inertia_ratio`` when it records one, else the preset's ball.
        """
        robot = self.robot if rig_params is None else ButterflyRobot(rig_params)
        return design_ball_robot(robot, getattr(self.controller, "design_ball_inertia_ratio", None))

    @classmethod
    def from_plan(cls, robot, plan, samples=400, Q=None, R=10.0, ball_inertia_ratio=None):
        """Design the orbital stabilizer for a :class:`~butterfly_edu.planning.Plan` and bundle both.

        ``ball_inertia_ratio`` designs for a ball of that ``J_b / (m R^2)``
        (:meth:`OrbitalStabilizer.design`); the file records it.
        """
        controller = OrbitalStabilizer.design(robot, plan.orbit, Q=Q, R=R, samples=samples,
                                              ball_inertia_ratio=ball_inertia_ratio)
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
            "parameters": self.robot.params.to_dict(),
            "constraint": {"family": self.family, "parameters": list(self.constraint_parameters)},
            "orbit": {"phi_period": self.phi_period, "period": self.period, "mean_speed": self.mean_speed,
                      "phi": np.asarray(self.orbit_phi).tolist(), "Y": np.asarray(self.orbit_Y).tolist()},
            "controller": {
                "phi": c.phi.tolist(), "gains": c.gains.tolist(), "Theta": c.Theta.tolist(),
                "Theta_1": c.Theta_1.tolist(), "Theta_2": c.Theta_2.tolist(), "Y": c.Y.tolist(),
                "torque_limit": c.torque_limit,
                "integral_limit": getattr(c, "integral_limit", None),
                "friction_feedforward": list(getattr(c, "friction_feedforward", (0.0, 0.0))),
                "design_ball_inertia_ratio": getattr(c, "design_ball_inertia_ratio", None),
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

    The file is untrusted (it comes from a student): it is read with
    :func:`~butterfly_edu.untrusted.read_bounded` (regular files of at most
    :data:`MAX_FILE_BYTES`), every table is bounded in length before it is
    converted, every number anywhere must be finite, and every field is
    checked for what the controller needs (a uniform phi grid over one
    period, ``Y > 0``, matching sizes, ``phi_period`` pi or 2 pi). The
    file's ``margins`` are kept for display only; ``rig check`` recomputes them.

    Raises
    ------
    SolutionFileError
        For every bad input: a missing, unreadable, oversized or special
        file, text that is not UTF-8 JSON or is nested too deeply, another
        schema or version, a missing field, a non-finite number, an
        implausible parameter or inconsistent array sizes; the message names
        the file and the field.
    """
    path = Path(path)
    try:
        raw = read_bounded(path, MAX_FILE_BYTES, "solution file")
    except UntrustedFileError as error:
        raise SolutionFileError(str(error)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise SolutionFileError(f"{path}: not UTF-8 text (byte {error.start}); a solution file is JSON") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise SolutionFileError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    except RecursionError:
        raise SolutionFileError(f"{path}: not a solution file (JSON nested too deeply)") from None
    except ValueError as error:  # e.g. an integer literal of more than 4300 digits
        raise SolutionFileError(f"{path}: not valid JSON ({' '.join(str(error).split())[:120]})") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        schema = data.get("schema") if isinstance(data, dict) else None
        raise SolutionFileError(f"{path}: not a butterfly-edu solution file (schema {schema!r:.60})")
    reader = _Reader(path, data)
    version = reader.get("version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise SolutionFileError(f"{path}: schema version {version!r:.40}; this package reads versions "
                                f"{', '.join(map(str, READABLE_VERSIONS))}")
    bad = find_non_finite(data)
    if bad is not None:
        raise reader.error(bad, "must be a finite number, got NaN or infinity")
    try:
        return _solution_from(reader)
    except SolutionFileError:
        raise
    except (ValueError, ArithmeticError, TypeError, IndexError, np.linalg.LinAlgError) as error:
        # a last line of defence: whatever the checks above missed is still one line naming the file
        raise SolutionFileError(f"{path}: cannot be used ({type(error).__name__}: "
                                f"{' '.join(str(error).split())[:160]})") from None


def _solution_from(reader):
    robot = ButterflyRobot(_parameters_from(reader))
    family = reader.get("constraint.family", "text")
    if family not in FAMILIES:
        raise reader.error("constraint.family", f"is {family!r:.40}; known families are {sorted(FAMILIES)}")
    constraint_parameters = tuple(reader.get("constraint.parameters", "array", MAX_CONSTRAINT_PARAMETERS,
                                             ndim=1).tolist())
    if max(abs(v) for v in constraint_parameters) > MAX_CONSTRAINT_VALUE:
        raise reader.error("constraint.parameters", f"must lie within +-{MAX_CONSTRAINT_VALUE:g} (angles and "
                                                    "coefficients of a servo constraint)")
    try:
        with np.errstate(all="ignore"):
            Theta_check = np.asarray(FAMILIES[family](robot, constraint_parameters).derivatives(
                np.linspace(0.0, 2 * np.pi, 64))[0], dtype=float)
    except (ValueError, TypeError, IndexError, ArithmeticError) as error:
        raise reader.error("constraint.parameters", f"do not make a {family} constraint "
                                                    f"({' '.join(str(error).split())[:120]})") from None
    if not np.all(np.isfinite(Theta_check)):
        raise reader.error("constraint.parameters", f"make a {family} constraint that is not finite")
    phi_period = reader.get("orbit.phi_period", "number")
    if not any(abs(phi_period - k * math.pi) <= 1e-9 * math.pi for k in (1, 2)):
        raise reader.error("orbit.phi_period", f"is {phi_period!r}; it must be pi or 2 pi (one period of the frame)")
    period = reader.get("orbit.period", "number")
    if not 0 < period <= 1e4:
        raise reader.error("orbit.period", f"is {period!r}; it must be > 0 s (and at most 1e4 s)")
    if "mean_speed" in reader.data.get("orbit", {}):
        mean_speed = reader.get("orbit.mean_speed", "number")
        if abs(mean_speed - phi_period / period) > 1e-9 * (phi_period / period):
            raise reader.error("orbit.mean_speed", f"is {mean_speed!r} but phi_period / period is "
                                                   f"{phi_period / period!r}")
    phi = reader.get("controller.phi", "array", MAX_CONTROLLER_ROWS, ndim=1)
    n = phi.size
    if n < MIN_CONTROLLER_ROWS:
        raise reader.error("controller.phi", f"has {n} rows; a controller table needs at least {MIN_CONTROLLER_ROWS}")
    step = phi_period / n
    if abs(phi[0]) > 1e-12 or np.max(np.abs(np.diff(phi) - step)) > 1e-9 * step:
        raise reader.error("controller.phi", f"must be the uniform grid 0, T/{n}, ..., (n-1) T/{n} over one period "
                                             f"T = orbit.phi_period")
    gains = reader.get("controller.gains", "array", MAX_CONTROLLER_ROWS)
    if gains.ndim != 2 or gains.shape[0] != n or gains.shape[1] not in (3, 4):
        raise reader.error("controller.gains", f"must have shape ({n}, 3), or ({n}, 4) with the integral gain, "
                                               f"got {gains.shape}")
    tables = {name: reader.get(f"controller.{name}", "array", MAX_CONTROLLER_ROWS)
              for name in ("Theta", "Theta_1", "Theta_2", "Y")}
    for name, table in tables.items():
        if table.shape != phi.shape:
            raise reader.error(f"controller.{name}", f"must have {n} values like controller.phi, got {table.size}")
    if np.min(tables["Y"]) <= 0:
        raise reader.error("controller.Y", "must be > 0 everywhere (phi_d^2 on a one-directional orbit)")
    limit = reader.get("controller.torque_limit")
    if limit is not None:
        limit = reader.get("controller.torque_limit", "number")
        if not 0 < limit <= 1e3:
            raise reader.error("controller.torque_limit", f"is {limit!r}; it must be > 0 N m")
    extras = {}
    controller_data = reader.data.get("controller", {})
    if controller_data.get("integral_limit") is not None:
        extras["integral_limit"] = reader.get("controller.integral_limit", "number")
        if not 0 < extras["integral_limit"] <= 1e6:
            raise reader.error("controller.integral_limit", f"is {extras['integral_limit']!r}; it must be > 0")
    if controller_data.get("friction_feedforward") is not None:
        feedforward = reader.get("controller.friction_feedforward", "array", 2, ndim=1)
        if feedforward.size != 2 or np.any(feedforward < 0) or np.any(feedforward > 1e3):
            raise reader.error("controller.friction_feedforward", "must be [coulomb, viscous], each in [0, 1e3]")
        extras["friction_feedforward"] = tuple(float(v) for v in feedforward)
    design_ratio = None
    if controller_data.get("design_ball_inertia_ratio") is not None:
        from .rig.preflight import BALL_INERTIA_RATIO_RANGE  # the documented range of the lab rig's ball

        design_ratio = reader.get("controller.design_ball_inertia_ratio", "number")
        low, high = BALL_INERTIA_RATIO_RANGE
        if not low <= design_ratio <= high:
            raise reader.error("controller.design_ball_inertia_ratio",
                               f"is {design_ratio!r}; it must lie in the documented range {low:g}-{high:g}")
    orbit_phi = reader.get("orbit.phi", "array", MAX_ORBIT_SAMPLES, ndim=1)
    orbit_Y = reader.get("orbit.Y", "array", MAX_ORBIT_SAMPLES, ndim=1)
    if orbit_phi.shape != orbit_Y.shape or orbit_phi.size < MIN_CONTROLLER_ROWS:
        raise reader.error("orbit.Y", f"must have as many values as orbit.phi (at least {MIN_CONTROLLER_ROWS})")
    if np.any(np.diff(orbit_phi) <= 0) or np.min(orbit_Y) <= 0:
        raise reader.error("orbit", "must have increasing orbit.phi and orbit.Y > 0")
    margins = reader.data.get("margins", {})
    if not isinstance(margins, dict) or len(margins) > MAX_MARGINS:
        raise reader.error("margins", f"must be an object of at most {MAX_MARGINS} numbers")
    margins = {str(k)[:80]: reader.get(f"margins.{k}", "number") for k in margins}
    try:
        controller = OrbitalStabilizer(robot, phi_period, phi, gains, tables["Theta"], tables["Theta_1"],
                                       tables["Theta_2"], tables["Y"], limit, **extras)
    except (ValueError, ArithmeticError, IndexError) as error:
        raise reader.error("controller", f"cannot be built ({error})") from None
    controller.design_ball_inertia_ratio = design_ratio
    return Solution(robot, family, constraint_parameters, orbit_phi, orbit_Y, phi_period, period, controller, margins)
