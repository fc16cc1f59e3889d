"""Motion planning: servo-constraint families and the periodic one-directional orbit.

For a servo constraint with ``Theta(phi + pi) = Theta(phi) + pi`` the
coefficients of ``alpha phi_dd + beta phi_d^2 + gamma = 0`` are pi-periodic.
With ``Y = phi_d^2`` the motion generator is linear in Y::

    dY/dphi = a(phi) Y + b(phi),   a = -2 beta/alpha,   b = -2 gamma/alpha

so ``Y(phi) = E(phi) (Y0 + int_0^phi b/E)`` with ``E = exp(int_0^phi a)``, and
the periodic solution has ``Y0 = E(pi) int_0^pi b/E / (1 - E(pi))``: unique
when ``E(pi) != 1``. It is a one-directional rolling when ``Y > 0``
everywhere. The reduced dynamics are time-reversible, so the same orbit is
travelled either way (``phi_d = +sqrt(Y)`` or ``-sqrt(Y)``) with the same
torque and forces; "forward" here means ``phi_d > 0``.

Examples
--------
>>> import butterfly_edu as be
>>> robot = be.ButterflyRobot()
>>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.03), mean_speed=2.0)
>>> bool(orbit.phi_d.min() > 0)
True
"""
from __future__ import annotations

import hashlib
import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq

from .reduced import ReducedDynamics, SingularServoConstraintError
from .servo import ServoConstraint

__all__ = [
    "sinusoidal_constraint",
    "fourier_constraint",
    "nearly_level_constraint",
    "tangent_angle",
    "PeriodicOrbit",
    "NoPeriodicOrbitError",
    "periodic_orbit",
    "orbit_margins",
    "PlanningError",
    "PlanRequirements",
    "Plan",
    "plan_orbit",
    "FAMILIES",
    "ConstraintFamily",
    "family_named",
    "feasible_speeds",
    "SPEED_SCAN",
    "OBJECTIVES",
    "BALL_INERTIA_POINTS",
    "documented_ball_inertia_range",
    "robust_requirements",
]


class NoPeriodicOrbitError(ValueError):
    """The servo constraint has no valid one-directional periodic orbit (says why)."""


# -- constraint families -----------------------------------------------------
def sinusoidal_constraint(c):
    """``Theta(phi) = phi + c sin 2phi``.

    Examples
    --------
    >>> vhc = sinusoidal_constraint(0.1)
    >>> [round(float(v), 4) for v in vhc.derivatives(np.pi / 4)]
    [0.8854, 1.0, -0.4]
    """
    return fourier_constraint([c], name=f"phi + {c:g} sin 2phi")


def fourier_constraint(coefficients, name=None, cosines=None):
    """``Theta(phi) = phi + sum_k c_k sin(2 k phi)``: the odd, pi-symmetric Fourier family.

    Parameters
    ----------
    coefficients : sequence of float
        ``c_1, c_2, ...``.
    cosines : sequence of float, optional
        ``b_1, b_2, ...`` of even terms ``+ sum_k b_k cos(2 k phi)``. Then ``Theta - phi`` is no
        longer odd, the reduced dynamics of a symmetric frame are no longer conservative, and
        a motion in general does not return to its speed after a half turn.

    Examples
    --------
    >>> vhc = fourier_constraint([0.1, 0.02])
    >>> round(float(vhc(1.0 + np.pi) - vhc(1.0)), 12) == round(np.pi, 12)
    True
    >>> skewed = fourier_constraint([0.1], cosines=[0.01])
    >>> round(float(skewed(0.0)), 6), skewed.parameters, skewed.cosines
    (0.01, (0.1,), (0.01,))
    """
    c = np.asarray(coefficients, dtype=float)
    if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
        raise ValueError(f"coefficients must be a non-empty 1-D sequence of finite numbers, got {coefficients!r}")
    b = np.asarray(() if cosines is None else cosines, dtype=float)
    if b.ndim != 1 or not np.all(np.isfinite(b)):
        raise ValueError(f"cosines must be a 1-D sequence of finite numbers, got {cosines!r}")
    size = max(c.size, b.size)
    c, b = np.pad(c, (0, size - c.size)), np.pad(b, (0, size - b.size))
    k = 2.0 * np.arange(1, size + 1)

    def theta(phi):
        phi = np.asarray(phi, dtype=float)
        angles = np.multiply.outer(phi, k)
        return phi + np.sin(angles) @ c + np.cos(angles) @ b

    def theta_1(phi):
        phi = np.asarray(phi, dtype=float)
        angles = np.multiply.outer(phi, k)
        return 1.0 + np.cos(angles) @ (c * k) - np.sin(angles) @ (b * k)

    def theta_2(phi):
        phi = np.asarray(phi, dtype=float)
        angles = np.multiply.outer(phi, k)
        return -(np.sin(angles) @ (c * k * k)) - np.cos(angles) @ (b * k * k)

    terms = [f"{v:g} sin {int(w)}phi" for v, w in zip(c, k) if v or not b.any()]
    terms += [f"{v:g} cos {int(w)}phi" for v, w in zip(b, k) if v]
    label = name or "phi + " + " + ".join(terms)
    vhc = ServoConstraint(theta, theta_1, theta_2, name=label)
    vhc.parameters = tuple(np.asarray(coefficients, dtype=float).tolist())
    vhc.cosines = tuple(b.tolist()) if cosines is not None else ()
    return vhc


#: Per curve, the local geometry at the last few phi arrays asked (:func:`_points_at`).
_POINTS = weakref.WeakKeyDictionary()
_POINTS_KEPT = 6


def _points_at(curve, phi):
    """``curve.at_phi(phi)``, remembered for the last few phi arrays of each curve.

    A nearly-level constraint asks for the same geometry three times per evaluation (Theta and its
    two derivatives) and the planner asks for it on the same grid for every candidate and every
    ball: the curve's evaluation was half of an orbit's cost. The key is the array's exact bytes.
    """
    phi = np.asarray(phi, dtype=float)
    if phi.size < 16:  # scalars and short arrays: hashing would cost as much as evaluating
        return curve.at_phi(phi)
    kept = _POINTS.setdefault(curve, OrderedDict())
    key = (phi.shape, hashlib.blake2b(phi.tobytes(), digest_size=16).digest())
    point = kept.get(key)
    if point is None:
        point = kept[key] = curve.at_phi(phi.copy())
        while len(kept) > _POINTS_KEPT:
            kept.popitem(last=False)
    else:
        kept.move_to_end(key)
    return point


def tangent_angle(curve, phi):
    """Angle zeta of the ball-centre curve's tangent in frame coordinates, continuous in phi.

    The tangent turns clockwise with phi, so ``zeta ~ -phi``; the result is
    the branch with ``|zeta + phi| < pi``.
    """
    phi = np.asarray(phi, dtype=float)
    tangent = _points_at(curve, phi).tangent
    raw = np.arctan2(tangent[1], tangent[0])
    return -phi + np.remainder(raw + phi + np.pi, 2 * np.pi) - np.pi


def nearly_level_constraint(robot, c):
    """The 2015 constraint: the frame's tangent at the contact is inclined ``atan(c sin 2phi)``.

    The world tangent ``T(theta) tau`` has angle ``theta + zeta(phi)``, so
    ``Theta(phi) = atan(c sin 2phi) - zeta(phi)``, with
    ``zeta' = -kappa s_phi`` and ``zeta'' = -(kappa_s s_phi^2 + kappa s_phiphi)``.
    With ``c = 0`` the contact tangent is level and gamma vanishes identically.

    Parameters
    ----------
    robot : ButterflyRobot
    c : float
        Amplitude of the tangent's slope; ``|c| ~ 0.03`` in the 2015 paper.
    """
    curve = robot.curve
    c = float(c)

    def theta(phi):
        phi = np.asarray(phi, dtype=float)
        return np.arctan(c * np.sin(2 * phi)) - tangent_angle(curve, phi)

    def theta_1(phi):
        phi = np.asarray(phi, dtype=float)
        point = _points_at(curve, phi)
        slope = c * np.sin(2 * phi)
        return 2 * c * np.cos(2 * phi) / (1 + slope**2) + point.curvature * point.s_phi

    def theta_2(phi):
        phi = np.asarray(phi, dtype=float)
        point = _points_at(curve, phi)
        slope = c * np.sin(2 * phi)
        d_slope = 2 * c * np.cos(2 * phi)
        dd_slope = -4 * c * np.sin(2 * phi)
        d_atan = (dd_slope * (1 + slope**2) - 2 * slope * d_slope**2) / (1 + slope**2) ** 2
        return d_atan + point.curvature_ds * point.s_phi**2 + point.curvature * point.s_phiphi

    vhc = ServoConstraint(theta, theta_1, theta_2, name=f"nearly level, c = {c:g}")
    vhc.parameters = (c,)
    return vhc


# -- the periodic orbit ------------------------------------------------------
@dataclass
class PeriodicOrbit:
    """The periodic one-directional solution of a servo constraint's reduced dynamics.

    Attributes
    ----------
    vhc : ServoConstraint
    phi, phi_d : ndarray
        A grid over one period ``[0, phi_period]`` and ``phi_d = sqrt(Y) > 0`` on it.
    Y : ndarray
        ``phi_d^2`` on the grid.
    phi_period : float
        Period in phi (pi for pi-symmetric constraints).
    period : float
        Time (s) for phi to advance by ``phi_period``.
    t, theta_t, phi_t, theta_d_t, phi_d_t, torque_t : ndarray
        Uniform time samples over one period of the nominal motion.
    F_n, F_t : ndarray
        Contact forces on the phi grid.
    torque : ndarray
        Nominal torque ``u*`` on the phi grid.
    margins : dict
        See :func:`orbit_margins`.
    closure_error : float
        ``|Y(period) - Y(0)| / Y(0)`` before the grid was closed.
    conservative : bool
        True when every nearby solution is periodic too (``E(period) = 1``).
    """

    vhc: ServoConstraint
    phi: np.ndarray
    phi_d: np.ndarray
    Y: np.ndarray
    phi_period: float
    period: float
    time_of_phi: np.ndarray
    t: np.ndarray
    theta_t: np.ndarray
    phi_t: np.ndarray
    theta_d_t: np.ndarray
    phi_d_t: np.ndarray
    torque_t: np.ndarray
    F_n: np.ndarray
    F_t: np.ndarray
    torque: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    margins: dict = field(default_factory=dict)
    closure_error: float = 0.0
    conservative: bool = False

    @property
    def mean_speed(self):
        """Mean ``phi_d`` over a period (rad/s)."""
        return self.phi_period / self.period

    def Y_spline(self):
        """Periodic cubic spline of ``Y(phi)``."""
        return CubicSpline(self.phi, self.Y, bc_type="periodic")

    def phi_d_at(self, phi):
        """Nominal ``phi_d`` at any phi (periodic extension)."""
        reduced = np.mod(np.asarray(phi, dtype=float), self.phi_period)
        return np.sqrt(self.Y_spline()(reduced))


def orbit_margins(robot, phi, F_n, F_t, torque, alpha, phi_d=None):
    """Constraint margins along an orbit.

    Parameters
    ----------
    robot : ButterflyRobot
    phi, F_n, F_t, torque, alpha : ndarray
        On one grid over a period.
    phi_d : ndarray, optional
        The orbit's speed on the grid; with it the speed margin is given too.

    Returns
    -------
    dict
        ``min_normal_force`` (N), ``min_normal_force_ratio`` (``F_n / m g``),
        ``max_friction_usage`` (``|F_t| / mu_eff F_n``), ``max_torque`` (N m),
        ``torque_limit``, ``min_abs_alpha_ratio`` (``min|alpha| / max|alpha|``),
        with ``phi_d`` also ``min_speed_ratio`` (``min phi_d`` over the mean speed in time,
        ``period in phi / int dphi / phi_d``), and the phi where each binds (``*_at``).

    Examples
    --------
    >>> import butterfly_edu as be
    >>> robot = be.ButterflyRobot.preset("icra2015")
    >>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.1), mean_speed=0.5)
    >>> round(orbit.margins["min_speed_ratio"], 4)       # the ball all but stops once per half turn
    0.0014
    """
    params = robot.params
    usage = robot.friction_usage(F_n, F_t)
    weight = params.mass * params.gravity
    i_n, i_t, i_u, i_a = (int(np.argmin(F_n)), int(np.argmax(usage)), int(np.argmax(np.abs(torque))),
                          int(np.argmin(np.abs(alpha))))
    speed = {}
    if phi_d is not None:
        phi_d = np.asarray(phi_d, dtype=float)
        i_v = int(np.argmin(phi_d))
        mean_speed = float(phi[-1] - phi[0]) / float(np.trapezoid(1.0 / phi_d, phi))
        speed = {"min_speed_ratio": float(phi_d[i_v] / mean_speed), "min_speed_at": float(phi[i_v])}
    return {
        **speed,
        "min_normal_force": float(F_n[i_n]),
        "min_normal_force_ratio": float(F_n[i_n] / weight),
        "min_normal_force_at": float(phi[i_n]),
        "max_friction_usage": float(usage[i_t]),
        "max_friction_usage_at": float(phi[i_t]),
        "max_torque": float(np.abs(torque[i_u])),
        "max_torque_at": float(phi[i_u]),
        "torque_limit": float(params.actuator.torque_limit),
        "min_abs_alpha_ratio": float(np.abs(alpha[i_a]) / np.max(np.abs(alpha))),
        "min_abs_alpha_at": float(phi[i_a]),
    }


def _monodromy(reduced, phi_period, samples):
    phi = np.linspace(0.0, phi_period, samples)
    alpha, beta, gamma = reduced.coefficients(phi)
    if np.any(np.sign(alpha) != np.sign(alpha[0])) or np.any(alpha == 0):
        zeros = reduced.alpha_zeros(0.0, phi_period)
        raise NoPeriodicOrbitError(
            f"alpha(phi) vanishes at phi = {np.round(zeros, 4).tolist()} rad for {reduced.vhc.name}, so the "
            "reduced dynamics are singular there and no orbit passes through"
        ) from SingularServoConstraintError("alpha = 0", zeros)
    E = np.exp(CubicSpline(phi, -2 * beta / alpha).antiderivative()(phi))
    S = CubicSpline(phi, -2 * gamma / alpha / E).antiderivative()(phi)
    return phi, alpha, beta, gamma, E, S


def periodic_orbit(robot, vhc, mean_speed=None, phi_d0=None, phi_period=np.pi, samples=2001, time_samples=1001):
    """The periodic solution ``Y(phi)`` of the reduced dynamics, if it is one-directional.

    Two cases, told apart by the monodromy factor ``E(period)``:

    * ``E(period) != 1``: the periodic orbit is unique, ``Y0 = E S / (1 - E)``
      at the period's end (``S = int b/E``); ``mean_speed`` and ``phi_d0``
      must then be None.
    * ``E(period) = 1`` and ``S(period) = 0``: every solution is periodic (a
      conservative family, e.g. any odd ``Theta - phi`` on a frame that is
      symmetric about its y axis). Pick one with ``phi_d0`` (``phi_d`` at
      ``phi = 0``) or ``mean_speed``.

    Parameters
    ----------
    robot : ButterflyRobot
    vhc : ServoConstraint
        Must satisfy ``Theta(phi + phi_period) = Theta(phi) + phi_period``.
    mean_speed : float, optional
        Target mean ``phi_d`` (rad/s) for the conservative case.
    phi_d0 : float, optional
        ``phi_d`` at ``phi = 0`` for the conservative case.
    phi_period : float
        Period of the coefficients in phi: pi for the butterfly (default), or
        2 pi for frames without the pi-symmetry.
    samples : int
        Grid points over one period.

    Returns
    -------
    PeriodicOrbit

    Raises
    ------
    NoPeriodicOrbitError
        If alpha vanishes, if no periodic solution exists, if it is not
        positive everywhere (not one-directional), or if the conservative
        case is given no speed; the message says which and where.
    """
    reduced = ReducedDynamics(robot, vhc)
    phi, alpha, beta, gamma, E, S = _monodromy(reduced, phi_period, samples)
    E_end, S_end = E[-1], S[-1]
    conservative = abs(1 - E_end) < 1e-7
    if not conservative:
        if mean_speed is not None or phi_d0 is not None:
            raise ValueError(
                f"{vhc.name} has a unique periodic orbit (E(period) = {E_end:.6g}); its speed cannot be chosen, "
                "so pass neither mean_speed nor phi_d0"
            )
        Y0 = E_end * S_end / (1 - E_end)
    else:
        if abs(S_end) > 1e-6 * max(1.0, np.max(np.abs(S))):
            raise NoPeriodicOrbitError(
                f"no periodic orbit for {vhc.name}: E(period) = 1 but each period adds {S_end * E_end:.4g} "
                "rad^2/s^2 to phi_d^2, so the speed drifts"
            )
        Y_min = -np.min(S)  # Y = E (Y0 + S) > 0 needs Y0 > -min S
        if phi_d0 is not None:
            Y0 = float(phi_d0) ** 2
        elif mean_speed is not None:
            Y0 = _Y0_for_mean_speed(phi, E, S, float(mean_speed), phi_period, Y_min, vhc)
        else:
            raise NoPeriodicOrbitError(
                f"{vhc.name} has a family of periodic orbits (E(period) = 1): choose one with mean_speed or "
                f"phi_d0 (phi_d at phi = 0 must exceed {math.sqrt(max(Y_min, 0.0)):.4g} rad/s)"
            )
    Y = E * (Y0 + S)
    closure = abs(Y[-1] - Y[0]) / abs(Y[0])
    if closure > 1e-6:
        raise NoPeriodicOrbitError(f"the periodic solution for {vhc.name} does not close: relative error {closure:.3g}")
    Y[-1] = Y[0]  # exactly periodic for the splines; the closure error is kept on the orbit
    if np.min(Y) <= 0:
        i = int(np.argmin(Y))
        raise NoPeriodicOrbitError(
            f"no one-directional orbit for {vhc.name}: the periodic solution has phi_d^2 = {Y[i]:.4g} "
            f"<= 0 at phi = {phi[i]:.4f} rad (the ball would stop and roll back)"
        )
    orbit = _build_orbit(robot, reduced, phi, alpha, beta, gamma, Y, phi_period, time_samples)
    orbit.closure_error = float(closure)
    orbit.conservative = bool(conservative)
    return orbit


def _Y0_for_mean_speed(phi, E, S, mean_speed, phi_period, Y_min, vhc):
    def speed(Y0):
        return phi_period / np.trapezoid(1.0 / np.sqrt(E * (Y0 + S)), phi)

    low = max(Y_min, 0.0) * (1 + 1e-9) + 1e-12
    slowest = speed(low)
    if mean_speed <= slowest:
        raise NoPeriodicOrbitError(
            f"{vhc.name} cannot roll as slowly as {mean_speed:g} rad/s: its slowest one-directional orbit "
            f"has mean speed {slowest:.4g} rad/s"
        )
    high = max(4 * mean_speed**2, 2 * low)
    while speed(high) < mean_speed:
        high *= 4
    return float(brentq(lambda Y0: speed(Y0) - mean_speed, low, high, xtol=1e-14, rtol=1e-13))


def _build_orbit(robot, reduced, phi, alpha, beta, gamma, Y, phi_period, time_samples):
    vhc = reduced.vhc
    phi_d = np.sqrt(Y)
    time_of_phi = CubicSpline(phi, 1.0 / phi_d).antiderivative()(phi)
    period = float(time_of_phi[-1])
    if not np.all(np.diff(time_of_phi) > 0):
        # 1/phi_d is too sharp for the grid: the ball all but stops somewhere on the orbit.
        i = int(np.argmin(phi_d))
        raise NoPeriodicOrbitError(
            f"the orbit of {vhc.name} nearly stops (phi_d = {phi_d[i]:.3g} rad/s at phi = {phi[i]:.4f} rad): "
            "too slow to resolve; plan a faster orbit"
        )
    # Nominal signals on the phi grid, then resampled uniformly in time.
    q, dq, ddq = reduced.servo_state(phi, phi_d)
    torque = robot.inverse_dynamics(q, dq, ddq)[0]
    F_n, F_t = robot.contact_forces_from_acceleration(q, dq, ddq[0])
    t = np.linspace(0.0, period, time_samples)
    phi_t = CubicSpline(time_of_phi, phi)(t)
    phi_d_t = np.sqrt(CubicSpline(phi, Y, bc_type="periodic")(phi_t))
    Theta, Theta_1, _ = vhc.derivatives(phi_t)
    torque_t = reduced.servo_torque(phi_t, phi_d_t)
    margins = orbit_margins(robot, phi, F_n, F_t, torque, alpha, phi_d)
    return PeriodicOrbit(vhc, phi, phi_d, Y, float(phi_period), period, time_of_phi, t, Theta, phi_t,
                         Theta_1 * phi_d_t, phi_d_t, torque_t, F_n, F_t, torque, alpha, beta, gamma, margins)


# -- the planner ---------------------------------------------------------------
class PlanningError(ValueError):
    """No feasible orbit in the family; the message names the binding constraint and where."""


#: The planner's objectives (:attr:`PlanRequirements.objective`).
OBJECTIVES = {
    "slack": "the largest smallest normalised slack of the requirements",
    "friction": "the least friction use over the ball inertia ratios, every requirement met at each",
}


@dataclass(frozen=True)
class PlanRequirements:
    """What a feasible orbit must satisfy.

    Attributes
    ----------
    mean_speed : float
        Target mean ``phi_d`` (rad/s); alternatively give ``period``.
    period : float or None
        Target time per half turn of the ball relative to the frame (s).
    min_normal_force_ratio : float
        ``F_n >= ratio * m g`` everywhere (0.2 by default).
    max_friction_usage : float
        ``|F_t| <= usage * mu_eff F_n`` everywhere (0.7 by default).
    min_alpha_ratio : float
        ``|alpha| >= ratio * max|alpha|`` (bounded away from 0).
    min_speed_ratio : float
        ``phi_d >= ratio * mean speed`` everywhere (0.25 by default): a ball that all but stops
        once per half turn is not a rolling the rig's camera and estimator can follow (at
        0.001 rad/s the ball stands still for a second), and near a stop the slightest
        disturbance rolls it back.
    torque_limit : float or None
        Defaults to the preset's actuator limit.
    ball_inertia_ratios : tuple of float
        Values of ``J_b / (m R^2)`` other than the robot's at which the same
        constraint must also meet every requirement (a ball whose inertia is
        uncertain: the 2021 rig's logs put it near 1.24, its preset has 1.97).
        The orbit on such a ball is the one its own reduced dynamics give at
        the same mean speed. Empty by default.
    objective : {"slack", "friction"}
        What :func:`plan_orbit` maximises among the candidates: ``"slack"`` (default) the
        smallest normalised slack of all requirements; ``"friction"`` the least friction use
        over the robot's ball and every ``ball_inertia_ratios`` among the candidates that meet
        every requirement (the smallest slack while none does). On a ball whose inertia is
        uncertain the friction is what gives first (the light ball slips), and the smallest slack
        also weighs alpha and the normal force: on ntnu2021 over ratios 1.2-2.0 it picks
        c = 0.094, ``"friction"`` c = 0.056 (docs/robustness.md, session 5 and 6).

    Examples
    --------
    >>> PlanRequirements(objective="fastest")
    Traceback (most recent call last):
    ...
    butterfly_edu.planning.PlanningError: objective must be one of ['friction', 'slack'], got 'fastest'
    """

    mean_speed: float | None = 2.0
    period: float | None = None
    min_normal_force_ratio: float = 0.2
    max_friction_usage: float = 0.7
    min_alpha_ratio: float = 0.1
    min_speed_ratio: float = 0.25
    torque_limit: float | None = None
    ball_inertia_ratios: tuple = ()
    objective: str = "slack"

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise PlanningError(f"objective must be one of {sorted(OBJECTIVES)}, got {self.objective!r}")

    def score(self, slacks):
        """What the planner maximises for the slacks of one candidate (see ``objective``).

        Negative exactly when some requirement is violated, so a feasible candidate always
        scores above an infeasible one.
        """
        smallest = min(v[0] for v in slacks.values())
        if self.objective == "slack" or smallest < 0:
            return smallest
        return slacks["friction"][0]

    def target_speed(self):
        if self.period is not None:
            if not self.period > 0:
                raise PlanningError(f"period must be > 0, got {self.period}")
            return np.pi / self.period
        if self.mean_speed is None or not self.mean_speed > 0:
            raise PlanningError(f"mean_speed must be > 0, got {self.mean_speed}")
        return float(self.mean_speed)

    def slacks(self, orbit, robot):
        """Normalised slack of each requirement (>= 0 is satisfied) and where it binds."""
        m = orbit.margins
        limit = self.torque_limit if self.torque_limit is not None else robot.params.actuator.torque_limit
        return {
            "normal force": ((m["min_normal_force_ratio"] - self.min_normal_force_ratio), m["min_normal_force_at"]),
            "friction": ((self.max_friction_usage - m["max_friction_usage"]) / self.max_friction_usage,
                         m["max_friction_usage_at"]),
            "torque": ((limit - m["max_torque"]) / limit, m["max_torque_at"]),
            "alpha": ((m["min_abs_alpha_ratio"] - self.min_alpha_ratio), m["min_abs_alpha_at"]),
            "speed": ((m["min_speed_ratio"] - self.min_speed_ratio) / self.min_speed_ratio, m["min_speed_at"]),
        }


@dataclass(frozen=True)
class ConstraintFamily:
    """One servo-constraint family: how to build it, where to search it, how to show it.

    The planner, the ``butterfly-edu plan`` command, the solution file and the lectures'
    explorers all read :data:`FAMILIES`, so a new family is one entry there.

    Attributes
    ----------
    name : str
        The key in :data:`FAMILIES` and in solution files (``"nearly_level"``).
    display_name : str
        How people read it (``"nearly level"``).
    build : callable
        ``build(robot, parameters) -> ServoConstraint``; ``parameters`` is a tuple.
    bounds : (float, float)
        The planner's search range of the first parameter.
    slider : (float, float, float, float)
        ``(min, max, step, default)`` of the first parameter in the lectures' explorers.
    formula : str
        ``Theta(phi)`` in words, for help texts.
    harmonics : bool
        True when the family takes any number of parameters (the planner starts from the
        sinusoidal family's best first parameter and adds the others by Nelder-Mead).

    Examples
    --------
    >>> family = FAMILIES["sinusoidal"]
    >>> family.display_name, family.bounds
    ('sinusoidal', (-0.7, 0.7))
    >>> import butterfly_edu as be
    >>> vhc = family(be.ButterflyRobot(), (0.1,))
    >>> round(float(vhc(0.5)), 6)
    0.584147
    """

    name: str
    display_name: str
    build: object = field(repr=False)
    bounds: tuple
    slider: tuple
    formula: str
    harmonics: bool = False

    def __call__(self, robot, parameters):
        return self.build(robot, tuple(parameters))


FAMILIES = {
    family.name: family
    for family in (
        ConstraintFamily(
            "nearly_level", "nearly level", lambda robot, p: nearly_level_constraint(robot, p[0]),
            bounds=(-0.15, 0.15), slider=(-0.12, 0.12, 0.005, 0.05),
            formula="Theta = atan(c sin 2phi) - zeta(phi): the contact tangent tilted by atan(c sin 2phi) "
                    "(Surov et al. 2015)"),
        ConstraintFamily(
            "sinusoidal", "sinusoidal", lambda robot, p: sinusoidal_constraint(p[0]),
            bounds=(-0.7, 0.7), slider=(-0.4, 0.4, 0.01, -0.2), formula="Theta = phi + c sin 2phi"),
        ConstraintFamily(
            "fourier", "odd Fourier", lambda robot, p: fourier_constraint(p),
            bounds=(-0.7, 0.7), slider=(-0.4, 0.4, 0.01, -0.2),
            formula="Theta = phi + sum_k c_k sin 2k phi", harmonics=True),
    )
}


def family_named(name):
    """The :class:`ConstraintFamily` called ``name`` (its key or its display name).

    Raises
    ------
    PlanningError
        For an unknown name; the message lists the known ones.
    """
    for family in FAMILIES.values():
        if name in (family.name, family.display_name):
            return family
    raise PlanningError(f"unknown family {name!r}; choose one of {sorted(FAMILIES)}")


@dataclass
class Plan:
    """A feasible orbit with the family and parameters that produced it."""

    family: str
    parameters: tuple
    orbit: PeriodicOrbit
    requirements: PlanRequirements
    slacks: dict
    #: ``{J_b / (m R^2): max |F_t| / (mu_eff F_n)}`` of the robot's own ball and of every
    #: ``requirements.ball_inertia_ratios``, each on its own orbit of the constraint.
    friction_use: dict = field(default_factory=dict)


#: Time samples of the orbits a search only scores (their margins are on the phi grid).
_SCORING_TIME_SAMPLES = 16


def _ball_variants(robot, ratios):
    """``{ratio: robot with that J_b / (m R^2)}``, built once per plan (each build fits the curve again)."""
    params = robot.params
    return {float(ratio): type(robot)(params.replace(ball_inertia=float(ratio) * params.mass * params.rolling_radius**2))
            for ratio in ratios}


def _own_ratio(robot):
    params = robot.params
    return float(params.ball_inertia / (params.mass * params.rolling_radius**2))


def _evaluate(robot, family, parameters, speed, requirements, variants=None, friction_use=None,
              feasibility_first=False, time_samples=1001):
    """The orbit, the slacks (worst over the ball variants) and an error message, or None.

    The margins are taken on the orbit's phi grid, so ``time_samples`` (of the returned orbit's
    time series) does not change them: a search that only scores candidates asks for few.

    ``friction_use``, a dict, receives each ball's largest friction use when given. With
    ``feasibility_first`` the other balls are not tried once a requirement is violated: the
    slacks are then those found so far, still negative, which is all a search that prefers any
    feasible candidate to every infeasible one needs.
    """
    try:
        vhc = FAMILIES[family](robot, parameters)
        orbit = periodic_orbit(robot, vhc, mean_speed=speed, time_samples=time_samples)
    except (NoPeriodicOrbitError, ValueError) as error:
        return None, {"orbit": (-1.0, float("nan"))}, str(error)
    slacks = requirements.slacks(orbit, robot)
    if friction_use is not None:
        friction_use[_own_ratio(robot)] = orbit.margins["max_friction_usage"]
    if variants is None:
        variants = _ball_variants(robot, requirements.ball_inertia_ratios)
    for ratio, other in variants.items():
        # The same constraint with another ball: the worst slack of each requirement counts.
        if feasibility_first and min(v[0] for v in slacks.values()) < 0:
            break
        try:
            other_orbit = periodic_orbit(other, vhc, mean_speed=speed, time_samples=_SCORING_TIME_SAMPLES)
        except (NoPeriodicOrbitError, ValueError) as error:
            return None, {"orbit": (-1.0, float("nan"))}, f"with J_b/(m R^2) = {ratio:g}: {error}"
        if friction_use is not None:
            friction_use[ratio] = other_orbit.margins["max_friction_usage"]
        for name, (slack, where) in requirements.slacks(other_orbit, other).items():
            if slack < slacks[name][0]:
                slacks[name] = (slack, where)
    return orbit, slacks, None


def _violation(name, margins, requirements, robot):
    """The violated requirement in plain words, with the number that breaks it."""
    if name == "normal force":
        value = margins["min_normal_force_ratio"]
        lost = "the ball loses contact: " if value <= 0 else ""
        return (f"{lost}the frame presses the ball with only {value:.3g} m g somewhere "
                f"(at least {requirements.min_normal_force_ratio:g} m g needed)")
    if name == "friction":
        return (f"the ball would need {margins['max_friction_usage']:.3g} of the available friction "
                f"(at most {requirements.max_friction_usage:g} allowed)")
    if name == "torque":
        limit = requirements.torque_limit if requirements.torque_limit is not None else robot.params.actuator.torque_limit
        return f"the motor would need {margins['max_torque']:.3g} N m (its limit is {limit:g} N m)"
    if name == "speed":
        return (f"the ball all but stops: min phi_d is {margins['min_speed_ratio']:.3g} of the mean speed "
                f"(at least {requirements.min_speed_ratio:g} needed)")
    return (f"the reduced dynamics come close to singular: min |alpha| / max |alpha| = "
            f"{margins['min_abs_alpha_ratio']:.3g} (at least {requirements.min_alpha_ratio:g} needed)")


#: The mean speeds :func:`feasible_speeds` tries by default (rad/s): 16, geometrically spaced.
SPEED_SCAN = np.geomspace(0.25, 8.0, 16)


def feasible_speeds(robot, family="nearly_level", requirements=None, speeds=None, scan=13, progress=None):
    """The mean speeds at which some parameter of the family meets every requirement.

    A coarse search, for advice when a plan is refused: at each speed the family's first
    parameter is scanned on ``scan`` points of its bounds (no refinement, so a speed near the
    edge of the feasible range may be missed).

    Parameters
    ----------
    robot : ButterflyRobot
    family : str
    requirements : PlanRequirements, optional
        Everything but the speed is used.
    speeds : array_like, optional
        Mean speeds to try (rad/s); 16 values from 0.25 to 8 rad/s, geometrically spaced, by default.
    scan : int
    progress : callable, optional
        ``progress(done, total)`` after each speed.

    Returns
    -------
    list of float
        The feasible speeds among ``speeds``, ascending.
    """
    from dataclasses import replace

    requirements = requirements or PlanRequirements()
    family = family_named(family)
    first = "sinusoidal" if family.harmonics else family.name
    speeds = SPEED_SCAN if speeds is None else np.sort(np.asarray(speeds, dtype=float))
    grid = np.linspace(family.bounds[0], family.bounds[1], scan)
    variants = _ball_variants(robot, requirements.ball_inertia_ratios)
    found = []
    for done, speed in enumerate(speeds, 1):
        wanted = replace(requirements, mean_speed=float(speed), period=None)
        for c in grid:
            orbit, slacks, _ = _evaluate(robot, first, (c,), float(speed), wanted, variants, feasibility_first=True,
                                         time_samples=_SCORING_TIME_SAMPLES)
            if orbit is not None and min(v[0] for v in slacks.values()) >= 0:
                found.append(float(speed))
                break
        if progress is not None:
            progress(done, len(speeds))
    return found


def plan_orbit(robot, family="nearly_level", requirements=None, bounds=None, terms=2, scan=61, progress=None):
    """Search a constraint family for a feasible one-directional orbit.

    The orbit's speed is set to the target (these families are conservative:
    every orbit is periodic, see :func:`periodic_orbit`); the family's
    parameters are chosen to maximise the requirements' objective
    (:attr:`PlanRequirements.objective`: by default the smallest normalised slack of the
    requirements). One-parameter families are scanned and then refined;
    ``fourier`` starts from the best sinusoidal ``c_1`` and adds ``terms - 1``
    harmonics by Nelder-Mead.

    Parameters
    ----------
    robot : ButterflyRobot
    family : str
        A key of :data:`FAMILIES` (``"nearly_level"``, ``"sinusoidal"``, ``"fourier"``).
    requirements : PlanRequirements, optional
    bounds : (float, float), optional
        Range of the first parameter (the family's ``bounds`` by default).
    terms : int
        Number of parameters of a family with ``harmonics``.
    scan : int
        Grid points of the first parameter's scan.
    progress : callable, optional
        ``progress(done, total)`` after each scanned candidate (the command line shows it).

    Returns
    -------
    Plan

    Raises
    ------
    PlanningError
        If no parameter satisfies every requirement; the message names the
        requirement that binds at the best candidate and the phi where it does.
    """
    from scipy.optimize import minimize, minimize_scalar

    requirements = requirements or PlanRequirements()
    family = family_named(family).name
    speed = requirements.target_speed()
    bounds = bounds or FAMILIES[family].bounds
    # A family with harmonics starts from the sinusoidal family's best first parameter.
    first = "sinusoidal" if FAMILIES[family].harmonics else family

    variants = _ball_variants(robot, requirements.ball_inertia_ratios)

    # The "friction" objective ranks every feasible candidate above every infeasible one.
    feasibility_first = requirements.objective == "friction"

    def worst(parameters, family=family):
        return requirements.score(_evaluate(robot, family, parameters, speed, requirements, variants,
                                            feasibility_first=feasibility_first,
                                            time_samples=_SCORING_TIME_SAMPLES)[1])

    grid = np.linspace(bounds[0], bounds[1], scan)
    scores = []
    for c in grid:
        scores.append(worst((c,), first))
        if progress is not None:
            progress(len(scores), scan)
    best = int(np.argmax(scores))
    low, high = grid[max(best - 1, 0)], grid[min(best + 1, scan - 1)]
    refined = minimize_scalar(lambda c: -worst((c,), first), bounds=(low, high), method="bounded",
                              options={"xatol": 1e-5})
    parameters = (float(refined.x),) if -refined.fun >= scores[best] else (float(grid[best]),)
    if FAMILIES[family].harmonics and terms > 1:
        start = np.concatenate([parameters, np.zeros(terms - 1)])
        result = minimize(lambda p: -worst(tuple(p)), start, method="Nelder-Mead",
                          options={"xatol": 1e-5, "fatol": 1e-6, "maxiter": 400})
        if -result.fun > worst(tuple(start)):
            parameters = tuple(float(v) for v in result.x)
        else:
            parameters = tuple(float(v) for v in start)
    friction_use = {}
    orbit, slacks, error = _evaluate(robot, family, parameters, speed, requirements, variants, friction_use)
    if orbit is None or min(v[0] for v in slacks.values()) < 0:
        if orbit is None:
            raise PlanningError(f"no {family} constraint gives a periodic orbit at {speed:g} rad/s: {error}")
        # A lost contact also makes the friction use infinite: name the cause, not the symptom.
        if slacks["normal force"][0] < 0:
            name, (slack, where) = "normal force", slacks["normal force"]
        else:
            name, (slack, where) = min(slacks.items(), key=lambda item: item[1][0])
        raise PlanningError(
            f"no feasible {family} orbit at mean speed {speed:g} rad/s: at the best parameters "
            f"{np.round(parameters, 5).tolist()} {_violation(name, orbit.margins, requirements, robot)}, "
            f"so they violate the {name} requirement at phi = {where:.3f} rad"
        )
    return Plan(family, tuple(parameters), orbit, requirements, slacks, dict(sorted(friction_use.items())))


#: How many ball inertia ratios, evenly spaced over a documented range with its ends,
#: :func:`robust_requirements` asks a plan to meet (the friction use is not monotonic in the ratio
#: for every constraint: on ntnu2021 c = 0.04 needs more at 1.6 than at 2.0).
BALL_INERTIA_POINTS = 5


def documented_ball_inertia_range(preset):
    """The documented range of a preset's ball inertia ratio ``J_b / (m R^2)``, or None.

    None when the preset's own value is trusted (icra2015). For ntnu2021 it is the range the
    pre-flight's Monte Carlo draws from (:data:`butterfly_edu.rig.preflight.BALL_INERTIA_RATIO_RANGE`):
    the rig's logs put the ratio near 1.24, the preset has 1.97 (docs/conventions.md).

    Examples
    --------
    >>> documented_ball_inertia_range("ntnu2021"), documented_ball_inertia_range("icra2015")
    ((1.2, 2.0), None)
    """
    if preset == "ntnu2021":
        from .rig.preflight import BALL_INERTIA_RATIO_RANGE  # one range for the planner and the pre-flight

        return tuple(float(v) for v in BALL_INERTIA_RATIO_RANGE)
    return None


def robust_requirements(requirements, ratio_range, points=BALL_INERTIA_POINTS):
    """``requirements`` met over a whole range of ball inertia ratios, with the least friction use.

    Parameters
    ----------
    requirements : PlanRequirements
    ratio_range : (float, float)
        ``(low, high)`` of ``J_b / (m R^2)``, e.g. :func:`documented_ball_inertia_range`'s.
    points : int
        Ratios checked, evenly spaced with both ends.

    Returns
    -------
    PlanRequirements
        With ``ball_inertia_ratios`` over the range and ``objective="friction"``.

    Examples
    --------
    >>> robust = robust_requirements(PlanRequirements(mean_speed=2.0), (1.2, 2.0))
    >>> [round(v, 2) for v in robust.ball_inertia_ratios], robust.objective
    ([1.2, 1.4, 1.6, 1.8, 2.0], 'friction')
    """
    from dataclasses import replace

    low, high = (float(v) for v in ratio_range)
    if not (0 < low <= high and np.isfinite(high)):
        raise PlanningError(f"a ball inertia range must be 0 < low <= high, got {ratio_range!r}")
    ratios = tuple(float(v) for v in np.linspace(low, high, max(int(points), 2 if high > low else 1)))
    return replace(requirements, ball_inertia_ratios=ratios, objective="friction")
