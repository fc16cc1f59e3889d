"""Calibration of the twin from rig logs: frame inertia, axle friction, rolling radius, ball inertia.

* :func:`identify_frame`, from torque steps without the ball: under a
  constant torque u with ``theta_d > 0``,
  ``J_f theta_dd = u - c - b theta_d``, so
  ``theta(t) = theta_0 + (A/B) tau - (A/B^2)(1 - exp(-B tau))`` with
  ``tau = t - t_0``, ``A = (u - c)/J_f`` and ``B = b/J_f``. One nonlinear
  least-squares fit of the encoder angle (A, B shared, ``theta_0, t_0`` per
  run) gives A and B with residual-based standard errors, and fits of each run
  alone give their spread. A single torque level identifies only A and B:
  J_f and b follow for a Coulomb friction c that must come from elsewhere
  (default: the preset's 0.0021 N m), and ``dJ_f/dc = -1/A`` is reported.
  Two or more levels u_k (e.g. 0.01 and 0.05 N m) separate them:
  ``A_k = (u_k - c)/J_f``, and the joint fit is made directly in
  ``(J_f, c, b)``, so all three come with standard errors; a straight line
  through the runs' own A against u gives a second, independent standard error.
* :func:`fit_rolling_radius`: the rolling radius R for which the camera's
  ball centres (in frame coordinates) lie best on the offset curve
  ``delta + R n`` of a shape (radial residuals).
* :func:`identify_ball_inertia`, from a free oscillation with the frame
  still: row 2 of the equations of motion per unit arc length with
  ``theta_d = theta_dd = 0`` and a viscous rolling resistance d,
  ``J_b (k^2 p_dd + k k_p p_d^2) / s_p + d s_p p_d = -(m s_p^2 p_dd + m s_p s_pp p_d^2 + G2) / s_p``,
  is linear in ``(J_b, d)``; the derivatives come from centred local cubic
  fits of the camera's p samples (block-bootstrap standard errors, 2 s
  blocks). Noise in ``p_dd`` biases that J_b low, so d is kept from it and
  J_b is then set by the period: the mean zero-crossing period of the
  smoothed log over up to 10 s is matched by the simulated one from the same
  start (a grid of ratios simulated at once), and the period's standard
  error is propagated.
* :func:`identify_torque_path`, from a closed-loop log with the ball (the
  frame turning): the torque gain and delay of the path from the logged
  command to the frame, and, where the frame turns at least two full turns,
  a torque twice per turn, fitted by
  :func:`~butterfly_edu.rig.fidelity.fit_torque_path` to the replay's
  frame-angle errors at 0.1 s (standard errors from the residuals). The
  preset has no field for them; they are reported, and a
  :class:`~butterfly_edu.rig.fidelity.TorquePath` made from them is what the
  replay uses (FIDELITY.md).
* :func:`identify`: all of it from a set of logs (each used for what it
  holds) and the preset that results; :func:`save_preset_file` /
  :func:`load_preset_file` write and read it (JSON, the parameter block of
  the solution file format, so ``ButterflyRobot(load_preset_file(path))``
  gives the identified twin).

Examples
--------
>>> import tempfile, os, butterfly_edu as be
>>> from butterfly_edu.rig.identify import save_preset_file, load_preset_file
>>> path = os.path.join(tempfile.mkdtemp(), "preset.json")
>>> params = be.preset("ntnu2021").replace(frame_inertia=8.6e-4, name="my-rig")
>>> save_preset_file(params, path, identification={"note": "example"})
>>> loaded = load_preset_file(path)
>>> loaded.frame_inertia, loaded.name, round(loaded.rolling_radius * 1e3, 3)
(0.00086, 'my-rig', 9.66)
>>> be.ButterflyRobot(loaded).params.actuator.coulomb_friction
0.0021
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from ..geometry import BallCurve, CosineSeries, GeometryError
from ..parameters import NTNU2021_WAIST_FIT, ParameterError, RobotParameters, preset
from ..solution import SolutionFileError
from ..untrusted import MiB, UntrustedFileError, find_non_finite, read_bounded
from .base import RigError
from .fidelity import (RollingModel, TorquePath, camera_state, fit_torque_path, load_contour, load_recording,
                       split_runs)

__all__ = [
    "PRESET_SCHEMA", "FrameIdentification", "identify_frame", "fit_rolling_radius", "BallIdentification",
    "identify_ball_inertia", "oscillation_period", "waist_shapes", "identify", "Identification", "identify_torque_path",
    "save_preset_file", "load_preset_file", "with_rolling_radius",
]

PRESET_SCHEMA = "butterfly-edu/preset"
PRESET_VERSION = 1

#: The 5-term cosine fit of the 2021 contour (conventions), m.
NTNU2021_FIVE_TERM = (0.1148, -0.04023, -0.001535, 0.001152, 0.0008215)


# -- preset files ---------------------------------------------------------------------------
def save_preset_file(params, path, identification=None):
    """Write parameters (and an optional identification report) as a preset JSON file."""
    data = {"schema": PRESET_SCHEMA, "version": PRESET_VERSION, "parameters": params.to_dict(),
            "identification": identification or {}}
    path = Path(path)
    temporary = path.with_name(path.name + ".partial")
    temporary.write_text(json.dumps(data, indent=1, allow_nan=False, default=float))
    temporary.replace(path)


def load_preset_file(path):
    """Read a preset file (or the parameters of a solution file) back into :class:`RobotParameters`.

    Raises
    ------
    SolutionFileError
        Missing or unreadable file, another schema, or a bad field (named).
    """
    path = Path(path)
    try:
        data = json.loads(read_bounded(path, 8 * MiB, "preset file").decode("utf-8"))
    except UntrustedFileError as error:
        raise SolutionFileError(str(error)) from None
    except UnicodeDecodeError as error:
        raise SolutionFileError(f"{path}: not UTF-8 text (byte {error.start}); a preset file is JSON") from None
    except json.JSONDecodeError as error:
        raise SolutionFileError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    except RecursionError:
        raise SolutionFileError(f"{path}: not a preset file (JSON nested too deeply)") from None
    except ValueError as error:
        raise SolutionFileError(f"{path}: not valid JSON ({' '.join(str(error).split())[:120]})") from None
    if not isinstance(data, dict) or data.get("schema") not in (PRESET_SCHEMA, "butterfly-edu/solution"):
        raise SolutionFileError(f"{path}: not a butterfly-edu preset file (schema "
                                f"{data.get('schema') if isinstance(data, dict) else None!r})")
    if data["schema"] == PRESET_SCHEMA and data.get("version") != PRESET_VERSION:
        raise SolutionFileError(f"{path}: preset version {data.get('version')!r}; this package reads {PRESET_VERSION}")
    if not isinstance(data.get("parameters"), dict):
        raise SolutionFileError(f"{path}: field 'parameters' is missing or not an object")
    bad = find_non_finite(data["parameters"], "parameters")
    if bad is not None:
        raise SolutionFileError(f"{path}: field '{bad}' must be a finite number, got NaN or infinity")
    try:
        return RobotParameters.from_dict(data.get("parameters"), "parameters")
    except (ParameterError, GeometryError) as error:
        raise SolutionFileError(f"{path}: invalid parameters: {error}") from None


def with_rolling_radius(params, rolling_radius):
    """The parameters with the rail half-gap set so that ``sqrt(R_b^2 - r_f^2)`` is the given R."""
    return params.replace(rail_half_gap=float(math.sqrt(params.ball_radius**2 - rolling_radius**2)))


# -- frame inertia and axle friction ----------------------------------------------------------
@dataclass
class FrameIdentification:
    """Result of :func:`identify_frame` (SI units; ``*_se`` are standard errors).

    ``levels`` are the distinct torque levels of the runs. With two or more,
    the Coulomb friction ``coulomb`` is identified (``coulomb_identified``,
    with ``coulomb_se``) together with J_f and b; with one it is assumed
    (``coulomb_se`` is NaN) and ``dJ_dc`` says how J_f moves with it.
    ``A`` and ``A_se`` are then per level (tuples). ``per_run`` holds
    ``(A, B)`` of each run fitted alone; ``spread_se`` is the standard error
    of J_f from their scatter (one level: std / sqrt(runs); several: the
    standard error of a straight-line fit ``A = (u - c)/J_f`` through the runs'
    A, which also gives ``coulomb_spread_se``).
    """

    torque: float
    A: float
    B: float
    A_se: float
    B_se: float
    coulomb: float
    frame_inertia: float
    frame_inertia_se: float
    viscous: float
    viscous_se: float
    dJ_dc: float
    rms: float
    runs: int
    per_run: list = field(default_factory=list)
    spread_se: float = math.nan
    levels: tuple = ()
    coulomb_se: float = math.nan
    coulomb_identified: bool = False
    coulomb_spread_se: float = math.nan

    def interval(self, z=1.96):
        """Approximate 95 % interval of J_f from the larger of the two standard errors."""
        se = max(self.frame_inertia_se, self.spread_se if math.isfinite(self.spread_se) else 0.0)
        return self.frame_inertia - z * se, self.frame_inertia + z * se

    def coulomb_interval(self, z=1.96):
        """Approximate 95 % interval of the Coulomb friction (NaN, NaN when it was assumed)."""
        if not self.coulomb_identified:
            return math.nan, math.nan
        se = max(self.coulomb_se, self.coulomb_spread_se if math.isfinite(self.coulomb_spread_se) else 0.0)
        return self.coulomb - z * se, self.coulomb + z * se


def _step_model(x, t, A, B):
    theta_0, t_0 = x
    tau = np.maximum(t - t_0, 0.0)
    return theta_0 + A / B * tau - A / B**2 * -np.expm1(-B * tau)


def _fit_steps(runs, guess):
    def residuals(x):
        A, B = x[:2]
        return np.concatenate([_step_model(x[2 + 2 * j:4 + 2 * j], r.t, A, B) - r.theta for j, r in enumerate(runs)])

    x0 = list(guess) + [v for r in runs for v in (r.theta[0], r.t[0])]
    fit = least_squares(residuals, x0, x_scale="jac")
    dof = max(1, fit.fun.size - fit.x.size)
    covariance = np.linalg.pinv(fit.jac.T @ fit.jac) * float(np.sum(fit.fun**2)) / dof
    return fit.x, covariance, float(np.sqrt(np.mean(fit.fun**2)))


def _fit_levels(runs, torques, guess, fixed_coulomb=None):
    """Joint fit in ``(J_f, c, b)`` and ``(theta_0, t_0)`` per run: ``A_k = (u_k - c)/J_f``, ``B = b/J_f``.

    With ``fixed_coulomb`` c is held there (its row and column of the covariance are zero).
    """
    def residuals(x):
        J, c, b = x[:3]
        return np.concatenate([_step_model(x[3 + 2 * j:5 + 2 * j], r.t, (u - c) / J, b / J) - r.theta
                               for j, (r, u) in enumerate(zip(runs, torques))])

    if fixed_coulomb is not None:
        def fixed(x):
            return residuals(np.concatenate([x[:1], [fixed_coulomb], x[1:]]))

        x0 = [guess[0], guess[2]] + [v for r in runs for v in (r.theta[0], r.t[0])]
        fit = least_squares(fixed, x0, x_scale="jac")
        dof = max(1, fit.fun.size - fit.x.size)
        reduced = np.linalg.pinv(fit.jac.T @ fit.jac) * float(np.sum(fit.fun**2)) / dof
        x = np.concatenate([fit.x[:1], [fixed_coulomb], fit.x[1:]])
        covariance = np.zeros((x.size, x.size))
        keep = np.r_[0, np.arange(2, x.size)]
        covariance[np.ix_(keep, keep)] = reduced
        return x, covariance, float(np.sqrt(np.mean(fit.fun**2)))

    x0 = list(guess) + [v for r in runs for v in (r.theta[0], r.t[0])]
    fit = least_squares(residuals, x0, x_scale="jac")
    dof = max(1, fit.fun.size - fit.x.size)
    covariance = np.linalg.pinv(fit.jac.T @ fit.jac) * float(np.sum(fit.fun**2)) / dof
    return fit.x, covariance, float(np.sqrt(np.mean(fit.fun**2)))


def _levels(torques, tolerance=1e-6):
    levels = []
    for u in sorted(torques):
        if not levels or u - levels[-1] > tolerance:
            levels.append(u)
    return tuple(levels)


def identify_frame(runs, coulomb=None):
    """Frame inertia, viscous and (with two torque levels) Coulomb friction from torque-step runs without the ball.

    Under a constant torque u with ``theta_d > 0``, ``J_f theta_dd = u - c - b theta_d``.
    One torque level determines only ``A = (u - c)/J_f`` and ``B = b/J_f``,
    so c must be assumed. Runs at two or more levels ``u_k`` separate them:
    ``A_k = (u_k - c)/J_f``, and one joint least-squares fit in
    ``(J_f, c, b)`` (with ``theta_0, t_0`` per run) gives all three with
    standard errors from the residuals and the Jacobian.

    Parameters
    ----------
    runs : list of Recording
        Runs, each under one constant positive torque (for example
        :func:`~butterfly_edu.rig.fidelity.split_runs` of each log).
    coulomb : float, optional
        Coulomb friction (N m) to assume with one level (default the
        ``ntnu2021`` preset's). With two levels, giving it fixes c instead of
        identifying it.

    Returns
    -------
    FrameIdentification
    """
    if not runs:
        raise RigError("no torque-step runs to identify the frame from")
    for r in runs:
        if r.t.size < 20 or not np.ptp(r.t) > 0:
            raise RigError(f"{r.name}: a torque-step run needs at least 20 log lines over a positive time span, "
                           f"got {r.t.size}")
    if any(np.ptp(r.torque) > 1e-9 for r in runs):
        raise RigError("identify_frame needs runs each under one constant torque")
    torques = [float(r.torque[0]) for r in runs]
    if min(torques) <= 0:
        raise RigError("identify_frame needs positive torque steps (the frame turning forwards)")
    levels = _levels(torques)
    if len(levels) >= 2:
        return _identify_two_levels(runs, torques, levels, coulomb)
    torque = float(np.median(np.concatenate([r.torque for r in runs])))
    coulomb = preset("ntnu2021").actuator.coulomb_friction if coulomb is None else float(coulomb)
    span = np.ptp(runs[0].theta) / np.ptp(runs[0].t)
    guess = (2 * span / np.ptp(runs[0].t), 0.05)
    x, covariance, rms = _fit_steps(runs, guess)
    A, B = float(x[0]), float(x[1])
    A_se, B_se = (float(math.sqrt(max(covariance[i, i], 0.0))) for i in (0, 1))
    J = (torque - coulomb) / A
    J_se = J * A_se / A
    b = B * J
    b_se = abs(b) * math.sqrt((B_se / B) ** 2 + (J_se / J) ** 2)
    per_run = [tuple(float(v) for v in _fit_steps([r], (A, B))[0][:2]) for r in runs] if len(runs) > 1 else []
    spread = (float(np.std([(torque - coulomb) / a for a, _ in per_run], ddof=1) / math.sqrt(len(per_run)))
              if len(per_run) > 1 else math.nan)
    return FrameIdentification(torque, A, B, A_se, B_se, coulomb, J, J_se, b, b_se, -1.0 / A, rms, len(runs),
                               per_run, spread, levels)


def _identify_two_levels(runs, torques, levels, coulomb=None):
    # Start from a straight line through each run's own (A, B): A = (u - c)/J_f.
    per_run = []
    for r in runs:
        span = np.ptp(r.theta) / np.ptp(r.t)
        per_run.append(tuple(float(v) for v in _fit_steps([r], (2 * span / np.ptp(r.t), 0.05))[0][:2]))
    A_runs = np.array([a for a, _ in per_run])
    design = np.stack([np.asarray(torques), -np.ones(len(runs))], axis=1)
    line, *_ = np.linalg.lstsq(design, A_runs, rcond=None)
    J0 = 1.0 / line[0]
    c0 = line[1] * J0
    b0 = float(np.median([B for _, B in per_run])) * J0
    if coulomb is not None:  # c given: only J_f and b are fitted, through all levels at once
        c0 = float(coulomb)
    x, covariance, rms = _fit_levels(runs, torques, (J0, c0, max(b0, 1e-9)), fixed_coulomb=coulomb)
    J, c, b = (float(v) for v in x[:3])
    J_se, c_se, b_se = (float(math.sqrt(max(covariance[i, i], 0.0))) for i in range(3))
    # the runs' scatter about the straight line, an independent standard error (needs more runs than 2)
    spread_J = spread_c = math.nan
    if len(runs) > 2:
        residual = A_runs - design @ line
        sigma2 = float(residual @ residual) / (len(runs) - 2)
        cov = sigma2 * np.linalg.inv(design.T @ design)  # of (1/J, c/J)
        gradient_J = np.array([-1.0 / line[0] ** 2, 0.0])
        gradient_c = np.array([-line[1] / line[0] ** 2, 1.0 / line[0]])
        spread_J = float(math.sqrt(max(gradient_J @ cov @ gradient_J, 0.0)))
        spread_c = float(math.sqrt(max(gradient_c @ cov @ gradient_c, 0.0)))
    A = tuple((u - c) / J for u in levels)
    # A_k's standard error from the joint covariance of (J, c)
    A_se = []
    for u in levels:
        g = np.array([-(u - c) / J**2, -1.0 / J])
        A_se.append(float(math.sqrt(max(g @ covariance[:2, :2] @ g, 0.0))))
    B = b / J
    g = np.array([-b / J**2, 0.0, 1.0 / J])
    B_se = float(math.sqrt(max(g @ covariance[:3, :3] @ g, 0.0)))
    identified = coulomb is None
    return FrameIdentification(float(np.median(torques)), A, B, tuple(A_se), B_se, c, J, J_se, b, b_se,
                               -1.0 / A[0], rms, len(runs), per_run, spread_J, levels,
                               c_se if identified else math.nan, identified, spread_c if identified else math.nan)


# -- shapes, rolling radius and ball inertia --------------------------------------------------------
def waist_shapes(contour=None):
    """Candidate frame shapes by name: the preset's weighted waist fit, 2- and 5-term cosine fits, the contour.

    The 2-term fit is a least-squares fit of ``c0 + c1 cos 2p`` to the given
    contour, or to the weighted fit (which follows the contour to 0.03 mm)
    when there is none.
    """
    waist = CosineSeries(NTNU2021_WAIST_FIT)
    p = np.linspace(0, 2 * np.pi, 2048, endpoint=False)
    source = contour if contour is not None else waist
    r = source.radius(p)
    two = np.linalg.lstsq(np.stack([np.ones_like(p), np.cos(2 * p)], axis=1), r, rcond=None)[0]
    shapes = {"waist fit (preset)": waist, "2-term": CosineSeries(two), "5-term": CosineSeries(NTNU2021_FIVE_TERM)}
    if contour is not None:
        shapes["digitised contour"] = contour
    return shapes


def _radial_residual(points, shape, R):
    curve = BallCurve(shape, R)
    phi = np.arctan2(points[0], points[1])
    rho = curve.rho_at_p(curve.p_from_phi(phi))
    return np.hypot(points[0], points[1]) - np.hypot(rho[0], rho[1])


def fit_rolling_radius(recordings, shape, bounds=(6e-3, 14e-3)):
    """Rolling radius (m) that puts the camera's ball centres on the shape's offset curve.

    Returns
    -------
    (R, rms) : floats
        The fitted R and the RMS radial residual (m).
    """
    points = np.concatenate([r.frame_coordinates() for r in recordings if r.has_ball], axis=1)
    if points.shape[1] < 10:
        raise RigError("no camera frames to fit the rolling radius to")
    result = minimize_scalar(lambda R: float(np.mean(_radial_residual(points, shape, R) ** 2)), bounds=bounds,
                             method="bounded", options={"xatol": 1e-6})
    return float(result.x), float(math.sqrt(result.fun))


@dataclass
class BallIdentification:
    """Result of :func:`identify_ball_inertia` (SI units).

    Attributes
    ----------
    ratio, ratio_se : J_b / (m R^2) from the period, and its standard error (from the period's)
    ratio_equation, ratio_equation_se : the equation-error estimate and its block-bootstrap standard error
    ball_inertia : J_b (kg m^2)
    damping : viscous rolling resistance d (N s/m)
    relative_residual : RMS equation residual / RMS of the right-hand side
    period_measured, period_model : mean oscillation period of the log and of the identified model (s)
    """

    ratio: float
    ratio_se: float
    ball_inertia: float
    damping: float
    relative_residual: float
    period_measured: float
    period_model: float
    rolling_radius: float
    variant: str
    ratio_equation: float = math.nan
    ratio_equation_se: float = math.nan


def oscillation_period(t, y, spread=False):
    """Mean period from the upward crossings of y through its median (s); NaN with fewer than 2 crossings.

    With ``spread=True`` also the standard error of the mean period.
    y should be smooth (one crossing per cycle).
    """
    y = np.asarray(y) - np.median(y)
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if up.size < 2:
        return (math.nan, math.nan) if spread else math.nan
    crossings = t[up] - y[up] * (t[up + 1] - t[up]) / (y[up + 1] - y[up])
    periods = np.diff(crossings)
    mean = float(np.mean(periods))
    if spread:
        return mean, float(np.std(periods, ddof=1) / math.sqrt(periods.size)) if periods.size > 1 else math.nan
    return mean


def identify_ball_inertia(recording, params, variant="centre", spacing=0.005, window=0.04, seed=0,
                          simulate_seconds=10.0):
    """Ball inertia ratio from a free oscillation with the frame still (see the module docstring).

    Parameters
    ----------
    recording : Recording
        A log in which the frame stays still and the ball oscillates.
    params : RobotParameters
        Shape, rolling radius and mass to use (its ball inertia is ignored).
    """
    if not recording.frame_still or not recording.has_ball:
        raise RigError(f"{recording.name}: the ball-inertia fit needs a free oscillation with the frame still")
    model = RollingModel(params, variant)
    tc = recording.capture_time
    times = np.arange(tc[0] + window, tc[-1] - window, spacing)
    p, p_d, p_dd = camera_state(recording, model.curve, times, window, 3)
    ok = np.isfinite(p) & np.isfinite(p_dd)
    times, p, p_d, p_dd = times[ok], p[ok], p_d[ok], p_dd[ok]
    theta = np.full_like(p, float(np.median(recording.theta)))
    _, _, _, _, _, _, G2, geo = model.terms(theta, p, 0.0, p_d)
    m = params.mass
    s_p, s_pp, k, k_p = geo["s_p"], geo["s_pp"], geo["k"], geo["k_p"]
    X = np.stack([(k * k * p_dd + k * k_p * p_d * p_d) / s_p, s_p * p_d], axis=1)
    y = -(m * s_p * s_p * p_dd + m * s_p * s_pp * p_d * p_d + G2) / s_p
    coefficients = np.linalg.lstsq(X, y, rcond=None)[0]
    residual = y - X @ coefficients
    R = params.rolling_radius
    # Block bootstrap over 2 s blocks.
    rng = np.random.default_rng(seed)
    blocks = np.floor((times - times[0]) / 2.0).astype(int)
    labels = np.unique(blocks)
    ratios = []
    for _ in range(200):
        chosen = rng.choice(labels, labels.size)
        rows = np.concatenate([np.flatnonzero(blocks == b) for b in chosen])
        ratios.append(np.linalg.lstsq(X[rows], y[rows], rcond=None)[0][0] / (m * R * R))
    J_b_equation, d = float(coefficients[0]), float(coefficients[1])
    # The equation-error J_b is biased low (noise in p_dd attenuates its regressor). The period is
    # not: match the simulated period over the same span to the measured one, on a grid of ratios.
    span = min(simulate_seconds, float(times[-1] - times[0]))
    in_span = times <= times[0] + span
    measured, spread = oscillation_period(times[in_span], p[in_span], spread=True)
    grid = np.linspace(0.3, 4.0, 38)
    model.ball_inertia = grid * m * R * R
    step = 4e-3
    horizons = list(np.arange(1, int(span / step)) * step)
    ones = np.ones_like(grid)
    out = model.simulate(np.array([theta[0] * ones, p[0] * ones, 0 * ones, p_d[0] * ones]), lambda t: 0.0,
                         times[0] * ones, horizons, step, frame_fixed=True, ball_damping=max(d, 0.0))
    model.ball_inertia = params.ball_inertia
    h = np.array(sorted(out))
    trajectories = np.array([out[k][1] for k in h])
    periods = np.array([oscillation_period(h, trajectories[:, j]) for j in range(grid.size)])
    good = np.isfinite(periods)
    order = np.argsort(periods[good])
    ratio = float(np.interp(measured, periods[good][order], grid[good][order], left=np.nan, right=np.nan))
    slope = np.gradient(grid[good][order], periods[good][order])
    ratio_se = float(abs(np.interp(measured, periods[good][order], slope)) * spread)
    J_b = ratio * m * R * R
    period_model = math.nan
    if math.isfinite(ratio):
        model.ball_inertia = J_b
        out = model.simulate(np.array([[theta[0]], [p[0]], [0.0], [p_d[0]]]), lambda t: 0.0, np.array([times[0]]),
                             horizons, step, frame_fixed=True, ball_damping=max(d, 0.0))
        model.ball_inertia = params.ball_inertia
        period_model = oscillation_period(h, np.array([out[k][1, 0] for k in h]))
    return BallIdentification(ratio, ratio_se, J_b, d,
                              float(np.sqrt(np.mean(residual**2)) / np.sqrt(np.mean(y**2))), measured, period_model,
                              R, variant, J_b_equation / (m * R * R), float(np.std(ratios, ddof=1)))


# -- everything from a set of logs -----------------------------------------------------------------
@dataclass
class Identification:
    """Result of :func:`identify`: the preset and the tables behind it."""

    params: RobotParameters
    frame: FrameIdentification | None
    radius: dict
    ball: dict
    notes: list
    #: log name -> TorquePathFit of :func:`identify_torque_path` (closed-loop logs; not stored in the preset).
    torque_paths: dict = field(default_factory=dict)

    def report(self):
        """A JSON-ready summary (stored in the preset file)."""
        out = {"notes": self.notes, "rolling_radius_fit": self.radius,
               "ball_inertia_fit": {f"{k[0]} / {k[1]}": vars(v) for k, v in self.ball.items()}}
        if self.frame is not None:
            out["frame"] = {k: v for k, v in vars(self.frame).items()}
        if self.torque_paths:
            out["torque_path"] = {name: {"values": fit.values, "standard_errors": fit.standard_errors,
                                         "rms": fit.rms, "starts": fit.starts}
                                  for name, fit in self.torque_paths.items()}
        return _json_ready(out)

    def tables(self):
        """Markdown tables of the identification."""
        lines = []
        f = self.frame
        if f is not None:
            low, high = f.interval()
            if len(f.levels) > 1:
                c_low, c_high = f.coulomb_interval()
                coulomb_row = (f"| Coulomb c (identified) | {f.coulomb:.4g} N m | {f.coulomb_se:.2g} (residual), "
                               f"{f.coulomb_spread_se:.2g} (runs); 95 %: {c_low:.4g} - {c_high:.4g} |"
                               if f.coulomb_identified else f"| Coulomb c (given, not identified) | {f.coulomb:g} N m | |")
                lines += [
                    "Frame (torque steps without the ball, several levels: A_k = (u_k - c)/J_f):", "",
                    "| quantity | value | standard error |", "|---|---|---|",
                    f"| runs, torque levels | {f.runs}, {', '.join(f'{u:g}' for u in f.levels)} N m | |",
                    *(f"| A at {u:g} N m | {a:.5g} rad/s^2 | {se:.2g} |" for u, a, se in zip(f.levels, f.A, f.A_se)),
                    f"| B = b/J_f | {f.B:.4g} 1/s | {f.B_se:.2g} |",
                    coulomb_row,
                    f"| J_f | {f.frame_inertia:.5g} kg m^2 | {f.frame_inertia_se:.2g} (residual), {f.spread_se:.2g} "
                    f"(runs); 95 %: {low:.5g} - {high:.5g} |",
                    f"| viscous b | {f.viscous:.3g} N m s | {f.viscous_se:.2g} |",
                    f"| fit RMS | {f.rms * 1e3:.3g} mrad | |", ""]
            else:
                lines += [
                    "Frame (torque steps without the ball, one level: c assumed):", "",
                    "| quantity | value | standard error |", "|---|---|---|",
                    f"| runs, torque | {f.runs}, {f.torque:g} N m | |",
                    f"| A = (u - c)/J_f | {f.A:.5g} rad/s^2 | {f.A_se:.2g} (residual), per-run spread "
                    f"{np.std([a for a, _ in f.per_run], ddof=1) if len(f.per_run) > 1 else math.nan:.2g} |",
                    f"| B = b/J_f | {f.B:.4g} 1/s | {f.B_se:.2g} |",
                    f"| Coulomb c (assumed) | {f.coulomb:g} N m | dJ_f/dc = {f.dJ_dc:.3g} kg m^2 per N m |",
                    f"| J_f | {f.frame_inertia:.5g} kg m^2 | {f.frame_inertia_se:.2g} (residual), {f.spread_se:.2g} "
                    f"(runs); 95 %: {low:.5g} - {high:.5g} |",
                    f"| viscous b | {f.viscous:.3g} N m s | {f.viscous_se:.2g} |",
                    f"| fit RMS | {f.rms * 1e3:.3g} mrad | |", ""]
        if self.radius:
            lines += ["Rolling radius and ball inertia by waist shape (free oscillation, frame still):", "",
                      "| shape | waist dip radius (mm) | R fit (mm) | radial RMS (mm) | J_b/(m R^2) centre | "
                      "rel. residual | period model / measured (s) | J_b/(m R^2) edge-arc |",
                      "|---|---|---|---|---|---|---|---|"]
            for name, (R, rms, dip) in self.radius.items():
                centre, edge = self.ball.get((name, "centre")), self.ball.get((name, "edge"))
                if centre is None:
                    lines.append(f"| {name} | {dip * 1e3:.0f} | {R * 1e3:.3f} | {rms * 1e3:.2f} | - | - | - | - |")
                    continue
                lines.append(
                    f"| {name} | {dip * 1e3:.0f} | {R * 1e3:.3f} | {rms * 1e3:.2f} | {centre.ratio:.3f} +- "
                    f"{centre.ratio_se:.3f} | {centre.relative_residual:.3f} | {centre.period_model:.3f} / "
                    f"{centre.period_measured:.3f} | "
                    + (f"{edge.ratio:.3f} +- {edge.ratio_se:.3f} |" if edge else "- |"))
            lines.append("")
        if self.torque_paths:
            units = {"gain": (1.0, ""), "delay": (1e3, " ms"), "ripple_cos": (1e3, " mN m"), "ripple_sin": (1e3, " mN m")}
            lines += ["Torque path from closed-loop logs (replay errors at 0.1 s; not stored in the preset; the 2-per-turn "
                      "torque adds -(ripple_cos cos 2 theta + ripple_sin sin 2 theta)):", "",
                      "| log | quantity | value | standard error |", "|---|---|---|---|"]
            for name, fit in self.torque_paths.items():
                for key, value in fit.values.items():
                    scale, unit = units[key]
                    lines.append(f"| {name} | {key} | {value * scale:.4g}{unit} | {fit.standard_errors[key] * scale:.2g} |")
                lines.append(f"| {name} | theta RMS at 0.1 s, starts | {fit.rms * 1e3:.3g} mrad, {fit.starts} | |")
            lines.append("")
        p = self.params
        lines += ["Resulting preset:", "",
                  f"J_f = {p.frame_inertia:.5g} kg m^2, Coulomb {p.actuator.coulomb_friction:g} N m, viscous "
                  f"{p.actuator.viscous_friction:.3g} N m s, R = {p.rolling_radius * 1e3:.3f} mm "
                  f"(r_f = {p.rail_half_gap * 1e3:.3f} mm), J_b = {p.ball_inertia:.4g} kg m^2 "
                  f"(J_b/(m R^2) = {p.ball_inertia / (p.mass * p.rolling_radius**2):.3f})"]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


#: Least frame travel (rad) for the 2-per-turn torque to be fitted: below it, cos/sin 2 theta act like a spring.
RIPPLE_MIN_TRAVEL = 4 * math.pi


def identify_torque_path(recording, params, initial=None):
    """The torque path (gain, delay, and a 2-per-turn torque) from a closed-loop log with the ball.

    Parameters
    ----------
    recording : Recording
        A log with camera frames in which the frame turns (not ``frame_still``).
    params : RobotParameters
        The model replayed (J_f, the ball, the axle friction).
    initial : TorquePath, optional
        Where the fit starts, and what it keeps (default: the preset's path).

    Returns
    -------
    TorquePathFit
        The ``ripple_cos``/``ripple_sin`` terms are fitted only when the
        frame's travel is at least :data:`RIPPLE_MIN_TRAVEL`; over a smaller
        travel they would act like a spring on theta and trade off with the
        controller's own position feedback.
    """
    if not recording.has_ball or recording.frame_still:
        raise RigError(f"{recording.name}: the torque path needs a log with the ball and the frame turning")
    names = ("gain", "delay")
    if float(np.ptp(recording.theta)) >= RIPPLE_MIN_TRAVEL:
        names += ("ripple_cos", "ripple_sin")
    return fit_torque_path(recording, params, names, initial=TorquePath() if initial is None else initial)


def _dip_radius(shape):
    return BallCurve(shape, 0.0).waist_radius_of_curvature()


def _json_ready(value):
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def identify(paths, contour=None, base="ntnu2021", coulomb=None, preset_shape="waist fit (preset)", shapes=None,
             variants=("centre", "edge"), torque_path=True):
    """Identify a preset from rig logs; each log is used for what it holds.

    Logs without a ball (``x = y = 0``) are torque steps (frame inertia and
    friction); logs with the frame still are free oscillations (ball
    inertia); every log with a ball enters the rolling-radius fit; logs with
    the ball and the frame turning give the torque path
    (:func:`identify_torque_path`, with the preset identified from the others).

    Parameters
    ----------
    paths : list of path
    contour : PolarProfile or path, optional
        The digitised contour (``shape.json``), one more candidate shape.
    base : str or RobotParameters
        What is not identified comes from here.
    preset_shape : str
        Which candidate shape the preset keeps (it must be a cosine series).
    shapes : sequence of str, optional
        Only these candidate shapes (:func:`waist_shapes` names); default all.
    variants : sequence of str
        Rolling models for the ball-inertia fit (``"centre"`` is the package's).
    torque_path : bool
        Fit the torque path on the closed-loop logs (a few seconds per log).

    Returns
    -------
    Identification
    """
    params = preset(base) if isinstance(base, str) else base
    if contour is not None and not hasattr(contour, "radius"):
        contour = load_contour(contour)
    notes = []
    steps, balls, still = [], [], []
    for path in paths:
        recording = load_recording(path, discard_before=0.0, allow_restarts=True)
        if not recording.has_ball:
            steps += split_runs(path)
        else:
            recording = load_recording(path)
            balls.append(recording)
            if recording.frame_still:
                still.append(recording)
    frame = None
    if steps:
        frame = identify_frame(steps, coulomb)
        actuator = dataclasses.replace(params.actuator, coulomb_friction=max(frame.coulomb, 0.0),
                                       viscous_friction=max(frame.viscous, 0.0))
        params = params.replace(frame_inertia=frame.frame_inertia, actuator=actuator)
        if frame.coulomb_identified:
            notes.append(f"torque levels {', '.join(f'{u:g}' for u in frame.levels)} N m: J_f, Coulomb and viscous "
                         "friction identified together")
        elif len(frame.levels) > 1:
            notes.append(f"Coulomb friction {frame.coulomb:g} N m given (--coulomb), not identified")
        else:
            notes.append(f"one torque level only ({frame.levels[0]:g} N m): J_f assumes Coulomb friction "
                         f"{frame.coulomb:g} N m; a second level (e.g. 0.01 and 0.05 N m) would identify it")
    else:
        notes.append("no torque-step log: frame inertia and axle friction kept from the base preset")
    radius, ball = {}, {}
    if balls:
        for name, shape in waist_shapes(contour).items():
            if shapes is not None and name not in shapes and name != preset_shape:
                continue
            R, rms = fit_rolling_radius(balls, shape)
            radius[name] = (R, rms, _dip_radius(shape))
            for recording in still:
                trial = with_rolling_radius(params.replace(shape=shape), R)
                for variant in variants:
                    ball[(name, variant)] = identify_ball_inertia(recording, trial, variant)
        if preset_shape not in radius:
            raise RigError(f"unknown preset shape {preset_shape!r}; choose one of {sorted(radius)}")
        R = radius[preset_shape][0]
        params = with_rolling_radius(params.replace(shape=waist_shapes(contour)[preset_shape]), R)
        if (preset_shape, "centre") in ball:
            params = params.replace(ball_inertia=ball[(preset_shape, "centre")].ball_inertia)
        else:
            notes.append("no free-oscillation log: ball inertia kept as 2/3 m R_b^2")
    else:
        notes.append("no log with a ball: shape, rolling radius and ball inertia kept from the base preset")
    torque_paths = {}
    if torque_path:
        for recording in balls:
            if not recording.frame_still:
                torque_paths[recording.name] = identify_torque_path(recording, params)
    params = params.replace(name=f"{params.name}-identified")
    return Identification(params, frame, radius, ball, notes, torque_paths)
