"""Physical, sensor and actuator parameters of the butterfly rig, with presets.

The presets follow ``docs/conventions.md``:

* ``icra2015`` (default): Surov, Shiriaev, Freidovich, Gusev, Paramonov,
  "Case study in non-prehensile manipulation: planning and orbital
  stabilization of one-directional rollings for the butterfly robot",
  ICRA 2015; the values as used in G. Often's NTNU MSc thesis code (2021).
* ``ntnu2021``: G. Often, "Planning and Performing Dynamic Manipulations: A
  Case Study of the Butterfly Robot", NTNU MSc thesis 2021, its code and its
  rig logs (frame inertia and axle friction identified from torque steps).

Examples
--------
>>> from butterfly_edu.parameters import preset
>>> params = preset("icra2015")
>>> round(params.rolling_radius * 1000, 3)    # mm, from the two-edge contact
10.847
>>> round(params.ball_inertia / (params.mass * params.rolling_radius**2), 2)
1.55
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from .geometry import Butterfly, CosineSeries, PolarProfile, SampledContour

__all__ = [
    "ParameterError",
    "SensorSpec",
    "ActuatorSpec",
    "RobotParameters",
    "preset",
    "PRESETS",
    "NTNU2021_WAIST_FIT",
    "MAX_SHAPE_TERMS",
    "MAX_SPLINE_KNOTS",
    "PLAUSIBLE_RANGES",
    "shape_to_dict",
    "shape_from_dict",
]

#: Longest cosine series and spline a parameter file may hold (the presets use 16 terms; a fitted
#: contour spline has a few hundred knots). Longer ones are refused before anything is built.
MAX_SHAPE_TERMS = 64
MAX_SPLINE_KNOTS = 4096

#: Ranges (inclusive) of what a parameter file may carry: far wider than any tabletop rig, but they keep
#: numbers like ``ball_radius = 1e308`` out of the arithmetic (SI units; ``None``: no bound).
PLAUSIBLE_RANGES = {
    "ball_radius": (1e-4, 1.0), "rail_half_gap": (0.0, 1.0), "mass": (1e-6, 100.0),
    "frame_inertia": (1e-9, 100.0), "ball_inertia": (1e-15, 10.0), "friction_coefficient": (1e-3, 10.0),
    "gravity": (0.1, 100.0),
    "sensors.encoder_counts": (1, 1 << 24), "sensors.camera_rate": (0.1, 1e5),
    "sensors.camera_accuracy": (0.0, 1.0), "sensors.camera_latency": (0.0, 1.0),
    "sensors.camera_drop_rate": (0.0, 1.0),
    "actuator.torque_limit": (1e-6, 1e3), "actuator.coulomb_friction": (0.0, 1e3),
    "actuator.viscous_friction": (0.0, 1e3), "actuator.current_loop_time_constant": (0.0, 1.0),
    "actuator.control_period": (1e-6, 1.0),
    "shape.radius": (1e-3, 10.0),
}


class ParameterError(ValueError):
    """An invalid physical parameter (names the field and the value)."""


def _check_positive(name, value, allow_zero=False):
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    if math.isnan(value) or math.isinf(value):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be {bound}, got {value!r}")


@dataclass(frozen=True)
class SensorSpec:
    """What the rig measures, and how well.

    Attributes
    ----------
    encoder_counts : int
        Encoder counts per revolution of the frame.
    camera_rate : float
        Camera frames per second (Hz).
    camera_accuracy : float
        Standard deviation of the ball-position estimate (m).
    camera_latency : tuple of float
        Range (min, max) of the delay of a camera sample behind the encoder (s).
    camera_drop_rate : tuple of float
        Range of the fraction of camera frames that never arrive.
    """

    encoder_counts: int = 8192
    camera_rate: float = 200.0
    camera_accuracy: float = 20e-6
    camera_latency: tuple = (0.5e-3, 0.5e-3)
    camera_drop_rate: tuple = (0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.encoder_counts, int) or self.encoder_counts <= 0:
            raise ParameterError(f"encoder_counts must be a positive integer, got {self.encoder_counts!r}")
        _check_positive("camera_rate", self.camera_rate)
        _check_positive("camera_accuracy", self.camera_accuracy, allow_zero=True)
        for name in ("camera_latency", "camera_drop_rate"):
            low, high = getattr(self, name)
            _check_positive(f"{name}[0]", low, allow_zero=True)
            _check_positive(f"{name}[1]", high, allow_zero=True)
            if high < low:
                raise ParameterError(f"{name} must be (min, max) with min <= max, got {(low, high)!r}")

    @property
    def encoder_resolution(self) -> float:
        """Frame angle per encoder count (rad)."""
        return 2 * math.pi / self.encoder_counts


@dataclass(frozen=True)
class ActuatorSpec:
    """The motor that turns the frame (torque is the control input).

    Attributes
    ----------
    torque_limit : float
        Saturation of the torque command (N m).
    coulomb_friction, viscous_friction : float
        Axle friction: ``coulomb * sign(theta_d) + viscous * theta_d`` (N m, N m s).
    current_loop_time_constant : float
        First-order lag of the current (torque) loop (s).
    control_period : float
        Period of the rig's control loop (s).
    """

    torque_limit: float = 0.1
    coulomb_friction: float = 0.0
    viscous_friction: float = 0.0
    current_loop_time_constant: float = 0.0
    control_period: float = 1e-3

    def __post_init__(self):
        _check_positive("torque_limit", self.torque_limit)
        _check_positive("coulomb_friction", self.coulomb_friction, allow_zero=True)
        _check_positive("viscous_friction", self.viscous_friction, allow_zero=True)
        _check_positive("current_loop_time_constant", self.current_loop_time_constant, allow_zero=True)
        _check_positive("control_period", self.control_period)


@dataclass(frozen=True)
class RobotParameters:
    """All parameters of the butterfly robot.

    Attributes
    ----------
    shape : PolarProfile
        The frame edge ``r(p)``.
    ball_radius : float
        ``R_b``, the ball's own radius (m).
    rail_half_gap : float
        ``r_f``, half the distance between the two plates (m).
    mass : float
        Ball mass m (kg).
    frame_inertia : float
        ``J_f``, inertia of the frame about the motor axis (kg m^2).
    ball_inertia : float, optional
        ``J_b`` (kg m^2). Defaults to a thin hollow ball, ``2/3 m R_b^2``.
    friction_coefficient : float
        Ball-plate friction mu (not published; acrylic on plastic is about
        0.3-0.5, default 0.4).
    gravity : float
        g (m/s^2).
    sensors : SensorSpec
    actuator : ActuatorSpec
    name : str
        Preset name, for display.
    """

    shape: PolarProfile
    ball_radius: float
    rail_half_gap: float
    mass: float
    frame_inertia: float
    ball_inertia: float = None  # type: ignore[assignment]  # None means 2/3 m R_b^2, set in __post_init__
    friction_coefficient: float = 0.4
    gravity: float = 9.81
    sensors: SensorSpec = field(default_factory=SensorSpec)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)
    name: str = "custom"

    def __post_init__(self):
        if not isinstance(self.shape, PolarProfile):
            raise ParameterError(f"shape must be a PolarProfile, got {type(self.shape).__name__}")
        for name in ("ball_radius", "mass", "frame_inertia", "friction_coefficient", "gravity"):
            _check_positive(name, getattr(self, name))
        _check_positive("rail_half_gap", self.rail_half_gap, allow_zero=True)
        if self.rail_half_gap >= self.ball_radius:
            raise ParameterError(
                f"rail_half_gap r_f = {self.rail_half_gap!r} m must be smaller than ball_radius "
                f"R_b = {self.ball_radius!r} m, or the ball falls between the plates"
            )
        if self.ball_inertia is None:
            object.__setattr__(self, "ball_inertia", 2.0 / 3.0 * self.mass * self.ball_radius**2)
        _check_positive("ball_inertia", self.ball_inertia)

    @property
    def rolling_radius(self) -> float:
        """``R = sqrt(R_b^2 - r_f^2)``: ball centre to the line through both edge contacts."""
        return math.sqrt(self.ball_radius**2 - self.rail_half_gap**2)

    @property
    def effective_friction(self) -> float:
        """``mu_eff = mu R_b / R`` for the planar model of the two-edge contact."""
        return self.friction_coefficient * self.ball_radius / self.rolling_radius

    def replace(self, **changes: Any) -> RobotParameters:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """Every parameter as plain JSON data (the ``parameters`` block of solution and preset files).

        Examples
        --------
        >>> params = preset("ntnu2021")
        >>> RobotParameters.from_dict(params.to_dict()).to_dict() == params.to_dict()
        True
        >>> RobotParameters.from_dict(dict(params.to_dict(), ball_radius=1e308))
        Traceback (most recent call last):
        ...
        butterfly_edu.parameters.ParameterError: field 'parameters.ball_radius' is 1e+308, outside the plausible range [0.0001, 1]
        """
        return {
            "name": self.name,
            "shape": shape_to_dict(self.shape),
            **{name: getattr(self, name) for name in ("ball_radius", "rail_half_gap", "mass", "frame_inertia",
                                                      "ball_inertia", "friction_coefficient", "gravity")},
            "sensors": {
                "encoder_counts": self.sensors.encoder_counts,
                "camera_rate": self.sensors.camera_rate,
                "camera_accuracy": self.sensors.camera_accuracy,
                "camera_latency": list(self.sensors.camera_latency),
                "camera_drop_rate": list(self.sensors.camera_drop_rate),
            },
            "actuator": {name: getattr(self.actuator, name) for name in (
                "torque_limit", "coulomb_friction", "viscous_friction", "current_loop_time_constant",
                "control_period")},
        }

    @classmethod
    def from_dict(cls, data: dict, prefix: str = "parameters") -> RobotParameters:
        """Parameters from :meth:`to_dict` data, strictly checked (data from a file is untrusted).

        Every number must be finite and within :data:`PLAUSIBLE_RANGES`, the
        encoder counts an integer, the shape a cosine series of at most
        :data:`MAX_SHAPE_TERMS` terms or a periodic spline of at most
        :data:`MAX_SPLINE_KNOTS` knots with a positive, bounded radius.

        Parameters
        ----------
        data : dict
        prefix : str
            How the block is named in messages (``parameters.mass``).

        Raises
        ------
        ParameterError
            Naming the field (``prefix.field``) and what is wrong with it.
        """
        return _parameters_from_dict(data, prefix)

    def as_dict(self) -> dict:
        """Scalar parameters by name (shape and specs omitted)."""
        skip = {"shape", "sensors", "actuator"}
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in skip}
        values.update(rolling_radius=self.rolling_radius, effective_friction=self.effective_friction)
        return values


# -- plain data, strictly read (files from students are untrusted) ------------------------------------
def shape_to_dict(shape):
    """A frame shape as plain data: a cosine series, or the periodic spline of a sampled contour."""
    if isinstance(shape, CosineSeries):
        return {"type": "cosine_series", "coefficients": shape.coefficients.tolist()}
    if isinstance(shape, SampledContour):
        knots, coefficients, degree = shape.spline()
        return {"type": "periodic_spline", "knots": knots.tolist(), "coefficients": coefficients.tolist(),
                "degree": degree}
    raise ParameterError(f"cannot write a frame shape of type {type(shape).__name__} (only cosine series and "
                         "sampled contours)")


def _field(data, name, prefix):
    node = data
    for part in name.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ParameterError(f"field '{prefix}.{name}' is missing")
        node = node[part]
    return node


def _number(data, name, prefix, integer=False):
    value = _field(data, name, prefix)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"field '{prefix}.{name}' must be a finite number, got {value!r:.40}")
    if integer and value != int(value):
        raise ParameterError(f"field '{prefix}.{name}' must be an integer, got {value!r}")
    low, high = PLAUSIBLE_RANGES.get(name, (None, None))
    if (low is not None and value < low) or (high is not None and value > high):
        raise ParameterError(f"field '{prefix}.{name}' is {value!r}, outside the plausible range [{low:g}, {high:g}]")
    return int(value) if integer else float(value)


def _numbers(data, name, prefix, length=None, max_length=None):
    values = _field(data, name, prefix)
    if not isinstance(values, list) or not values:
        raise ParameterError(f"field '{prefix}.{name}' must be a non-empty list of numbers")
    if length is not None and len(values) != length:
        raise ParameterError(f"field '{prefix}.{name}' must have {length} values, got {len(values)}")
    if max_length is not None and len(values) > max_length:
        raise ParameterError(f"field '{prefix}.{name}' has {len(values)} values; at most {max_length} are accepted")
    for i, value in enumerate(values):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParameterError(f"field '{prefix}.{name}' has a non-number or non-finite value at index {i}")
    low, high = PLAUSIBLE_RANGES.get(name, (None, None))
    if low is not None and not all(low <= v <= high for v in values):
        raise ParameterError(f"field '{prefix}.{name}' has values outside the plausible range [{low:g}, {high:g}]")
    return [float(v) for v in values]


def shape_from_dict(data, prefix="parameters.shape"):
    """A frame shape from :func:`shape_to_dict` data, bounded in size and checked to be a sane edge.

    Raises
    ------
    ParameterError
        Naming the field: unknown type, too many terms or knots, a radius that
        is not positive and finite or outside :data:`PLAUSIBLE_RANGES` anywhere.
    """
    import numpy as np

    if not isinstance(data, dict):
        raise ParameterError(f"field '{prefix}' must be an object")
    kind = data.get("type")
    if kind == "cosine_series":
        shape = CosineSeries(_numbers(data, "coefficients", prefix, max_length=MAX_SHAPE_TERMS))
    elif kind == "periodic_spline":
        degree = _number(data, "degree", prefix, integer=True)
        if not 1 <= degree <= 5:
            raise ParameterError(f"field '{prefix}.degree' must be 1 to 5, got {degree}")
        knots = _numbers(data, "knots", prefix, max_length=MAX_SPLINE_KNOTS)
        coefficients = _numbers(data, "coefficients", prefix, max_length=MAX_SPLINE_KNOTS)
        if len(knots) < 2 * degree + 2 or len(coefficients) > len(knots) or np.any(np.diff(knots) < 0):
            raise ParameterError(f"field '{prefix}.knots' must be >= {2 * degree + 2} non-decreasing knots, with no "
                                 "more coefficients than knots")
        shape = SampledContour.from_spline(knots, coefficients, degree)
    else:
        raise ParameterError(f"field '{prefix}.type' is {kind!r:.40}; this version reads 'cosine_series' and "
                             "'periodic_spline'")
    p = np.linspace(0.0, 2 * np.pi, 1441)
    with np.errstate(all="ignore"):
        radius = np.asarray(shape.radius(p), dtype=float)
        slope = np.asarray(shape.radius(p, 1), dtype=float)
    low, high = PLAUSIBLE_RANGES["shape.radius"]
    if not (np.all(np.isfinite(radius)) and np.all(np.isfinite(slope))) or radius.min() < low or radius.max() > high:
        raise ParameterError(f"field '{prefix}' gives an edge radius outside [{low:g}, {high:g}] m (from "
                             f"{np.nanmin(radius):.3g} to {np.nanmax(radius):.3g} m)")
    return shape


def _parameters_from_dict(data, prefix):
    if not isinstance(data, dict):
        raise ParameterError(f"field '{prefix}' must be an object")
    name = _field(data, "name", prefix)
    if not isinstance(name, str) or len(name) > 200:
        raise ParameterError(f"field '{prefix}.name' must be text of at most 200 characters")
    shape = shape_from_dict(_field(data, "shape", prefix), f"{prefix}.shape")
    number = lambda key, **kw: _number(data, key, prefix, **kw)  # noqa: E731
    try:
        sensors = SensorSpec(
            encoder_counts=number("sensors.encoder_counts", integer=True),
            camera_rate=number("sensors.camera_rate"),
            camera_accuracy=number("sensors.camera_accuracy"),
            camera_latency=tuple(_numbers(data, "sensors.camera_latency", prefix, length=2)),
            camera_drop_rate=tuple(_numbers(data, "sensors.camera_drop_rate", prefix, length=2)),
        )
        actuator = ActuatorSpec(**{key: number(f"actuator.{key}") for key in (
            "torque_limit", "coulomb_friction", "viscous_friction", "current_loop_time_constant", "control_period")})
        return RobotParameters(
            shape=shape, sensors=sensors, actuator=actuator, name=name,
            **{key: number(key) for key in ("ball_radius", "rail_half_gap", "mass", "frame_inertia", "ball_inertia",
                                            "friction_coefficient", "gravity")})
    except ParameterError as error:
        message = str(error)
        raise ParameterError(message if message.startswith("field '") else f"{prefix}: {message}") from None


#: Cosine series ``r(p) = sum_k c_k cos(2 k p)`` (m) of the 2021 rig's edge: a
#: 16-term least-squares fit to the digitised contour in which the residuals
#: of points within 0.35 rad of either waist are scaled by 50 (their squares
#: weigh 2500 times more), so that the waist's shallow dip keeps its radius of
#: curvature: the contour's is 174-178 mm over the dip, this fit's 166-178 mm
#: (the unweighted 5-term fit gives ~360 mm). Largest radius error 0.03 mm.
#: ``tests/test_parameters.py`` refits it from ``../shared/data`` when present;
#: the contour itself is not in the package.
NTNU2021_WAIST_FIT = (
    1.148034e-01, -4.023382e-02, -1.519265e-03, 1.159432e-03,
    8.218544e-04, 2.174648e-04, -1.077463e-04, -1.472593e-04,
    -5.717845e-05, 2.353233e-05, 4.218564e-05, 1.783409e-05,
    -8.798480e-06, -1.471425e-05, -3.713420e-06, 6.946335e-06,
)


def _icra2015():
    return RobotParameters(
        shape=Butterfly(a=0.1095, b=0.0405),
        ball_radius=16.55e-3,
        rail_half_gap=12.5e-3,
        mass=3.0e-3,
        ball_inertia=5.48e-7,
        frame_inertia=1.581e-3,
        sensors=SensorSpec(
            encoder_counts=8192,
            camera_rate=200.0,
            camera_accuracy=20e-6,
            camera_latency=(0.5e-3, 0.5e-3),
            camera_drop_rate=(0.0, 0.0),
        ),
        # The 2015 paper publishes no torque limit; the 2021 rig's +-0.1 N m is assumed.
        actuator=ActuatorSpec(torque_limit=0.1, control_period=1e-3),
        name="icra2015",
    )


def _ntnu2021():
    return RobotParameters(
        shape=CosineSeries(NTNU2021_WAIST_FIT),
        ball_radius=16.6e-3,
        rail_half_gap=13.5e-3,
        mass=3.0e-3,
        frame_inertia=8.56e-4,
        sensors=SensorSpec(
            encoder_counts=8192,
            camera_rate=165.0,
            # Not published; a camera of this class resolves ~0.1 mm.
            camera_accuracy=1e-4,
            camera_latency=(8.7e-3, 18e-3),
            camera_drop_rate=(0.04, 0.07),
        ),
        actuator=ActuatorSpec(
            torque_limit=0.1,
            coulomb_friction=0.0021,
            viscous_friction=5.6e-5,
            current_loop_time_constant=1e-3,
            control_period=1.08e-3,
        ),
        name="ntnu2021",
    )


PRESETS = {"icra2015": _icra2015, "ntnu2021": _ntnu2021}


def preset(name: str = "icra2015") -> RobotParameters:
    """Parameters of a named rig.

    Parameters
    ----------
    name : {"icra2015", "ntnu2021"}

    Returns
    -------
    RobotParameters
    """
    try:
        return PRESETS[name]()
    except KeyError:
        raise ParameterError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
