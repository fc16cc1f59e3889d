"""How faithful is the rolling model to the real rig? Short-horizon replay of recorded torque.

A 2021 rig log (:func:`~butterfly_edu.rig.replay.parse_text_log`) is turned
into a :class:`Recording`: strictly increasing log times (repeated lines are
dropped), the encoder angle theta, the commanded torque, and the camera frames
(a frame is new when ``x, y`` change; capture time = arrival time - camera
latency). The ball in frame coordinates is ``T(theta(t_c))^T (x, y)``, its
polar angle ``phi = atan2(x, y) + theta(t_c)``.

Fidelity (:func:`replay_fidelity`): from many start times along the log the
state is taken from the log itself (theta, theta_d from a centred local
quadratic fit of the encoder angle; the edge angle p and p_d from a centred
local quadratic fit of the camera's p samples; the controller's logged
``dtheta``/``dphi`` are *not* used, :func:`check_logged_velocities` shows why),
then the model is integrated with the logged torque, delayed by
:data:`TORQUE_DELAY` and minus the axle friction of the parameters, by a
fixed-step RK4 vectorised over all start times. The drift of theta, phi and
the ball position from the recording after each horizon is compared with a
constant-velocity predictor started from the same state.

Two rolling models are compared (:class:`RollingModel`):

* ``"centre"``, the package's model: ``psi = -s/R`` with s the arc length of
  the ball-centre curve;
* ``"edge"``: ``psi = -s_e/R`` with s_e the arc length of the *edge*. Since
  ``ds = (1 + R kappa_e) ds_e``, the ball's absolute spin rate is
  ``theta_d - s_e_d / R = theta_d - s_d / (R (1 + R kappa_e))``: the spin part
  of the kinetic energy, ``J_b/2 (theta_d - k(p) p_d)^2``, has
  ``k = s_p / R`` (centre) or ``k = |delta_p| / R`` (edge), and in the arc
  length s of the ball centre the spin inertia ``J_b / R^2`` becomes
  ``J_b / (R (1 + R kappa_e))^2``. The Lagrange equations of
  ``K = 1/2 q_d^T M(p) q_d`` in ``q = (theta, p)`` are then (primes are d/dp)::

      M11 = m |rho|^2 + J_b + J_f,  M12 = m (rho x tau) s_p - J_b k,  M22 = m s_p^2 + J_b k^2
      c1 = M11' theta_d p_d + M12' p_d^2,  c2 = -M11' theta_d^2 / 2 + M22' p_d^2 / 2

  with ``M11' = 2 m (rho . tau) s_p`` and
  ``M12' = -m kappa (rho . tau) s_p^2 + m (rho x tau) s_pp - J_b k'``; for
  ``"centre"`` these are exactly the defaults of :func:`butterfly_edu.terms.rolling_terms`, and both
  variants are computed by it (``spin=k, spin_x=k'``).

:func:`unactuated_residual` checks row 2 (``M12 theta_dd + M22 p_dd + c2 + G2 = 0``,
written per unit arc length of the ball centre, in N) on the recorded data
(local cubic fits for the accelerations) and reports its RMS relative to the
RMS size of its terms.

Examples
--------
The edge-arc variant differs from the package's model only through the
ball's spin; on a circle ``1 + R kappa_e`` is constant:

>>> import numpy as np, butterfly_edu as be
>>> from butterfly_edu.rig.fidelity import RollingModel
>>> params = be.preset("ntnu2021")
>>> centre, edge = RollingModel(params, "centre"), RollingModel(params, "edge")
>>> robot = be.ButterflyRobot(params)
>>> a = centre.accelerations(0.1, np.array([0.3]), 0.5, np.array([1.0]), 0.01)
>>> b = robot.edge_angle_dynamics(0.1, 0.3, 0.5, 1.0, 0.01)[:2]
>>> bool(np.allclose([a[0][0], a[1][0]], b))
True
>>> bool(np.allclose(edge.accelerations(0.1, np.array([0.3]), 0.5, np.array([1.0]), 0.01), a))
False
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import BallCurve, edge_geometry
from ..parameters import RobotParameters, preset
from ..terms import rolling_terms, solve_2x2
from .base import RigError
from .replay import parse_text_log

__all__ = [
    "TORQUE_DELAY", "HORIZONS", "Recording", "load_recording", "split_runs", "local_polynomial",
    "compensation_latency", "check_logged_velocities", "RollingModel", "replay_fidelity", "compare_variants",
    "FidelityResult", "unactuated_residual", "format_fidelity_table", "load_contour", "camera_state",
]

#: Best delay from a torque command to the frame's motion on the 2021 rig (conventions), s.
TORQUE_DELAY = 4e-3
#: Prediction horizons of the fidelity tables, s.
HORIZONS = (0.1, 0.2, 0.5)
#: Half width (log lines) of :func:`loop_clock`'s straight-line fit; the fidelity is flat from 50 to 1000 lines.
LOOP_CLOCK_HALF_WINDOW = 100
#: Camera latency assumed when a log does not show its own compensation (middle of 8.7-18 ms), s.
DEFAULT_LATENCY = 13e-3


def _wrap(angle):
    return np.remainder(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi


@dataclass
class Recording:
    """A 2021 rig log in arrays.

    Attributes
    ----------
    name : str
    t, theta, torque : ndarray
        Log lines (strictly increasing t; theta is the encoder angle, torque the command).
    phi_logged, dtheta_logged, dphi_logged : ndarray
        The controller's own estimates, for checks only.
    frame_time, frame_x, frame_y : ndarray
        Camera frames: arrival time (first log line showing the frame) and
        world position of the ball centre (m); empty when the ball is absent.
    latency : float
        Camera latency used for the capture times (s).
    clock : {"loop", "logged"}
        ``"loop"``: ``t`` is :func:`loop_clock` of the printed times (every
        line kept); ``"logged"``: the printed times, lines that repeat a time dropped.
    """

    name: str
    t: np.ndarray
    theta: np.ndarray
    torque: np.ndarray
    phi_logged: np.ndarray
    dtheta_logged: np.ndarray
    dphi_logged: np.ndarray
    frame_time: np.ndarray
    frame_x: np.ndarray
    frame_y: np.ndarray
    latency: float = DEFAULT_LATENCY
    clock: str = "loop"

    @property
    def capture_time(self):
        """Capture times of the camera frames, ``arrival - latency``."""
        return self.frame_time - self.latency

    @property
    def has_ball(self):
        """True when the camera saw a ball (the step-response log has ``x = y = 0`` throughout)."""
        return self.frame_time.size > 10

    @property
    def frame_still(self):
        """True when the encoder angle spans less than 10 counts (free-oscillation runs)."""
        return float(np.ptp(self.theta)) < 10 * 2 * np.pi / 8192

    def theta_at(self, times):
        """Encoder angle interpolated at the given times."""
        return np.interp(times, self.t, self.theta)

    def frame_coordinates(self):
        """Ball centre in frame coordinates at the capture times, ``T(theta)^T (x, y)``, shape ``(2, N)``."""
        theta = self.theta_at(self.capture_time)
        c, s = np.cos(theta), np.sin(theta)
        x, y = self.frame_x, self.frame_y
        return np.array([c * x + s * y, -s * x + c * y])

    def phi_frames(self):
        """Ball polar angle in frame coordinates at the capture times, unwrapped like the logged phi."""
        theta = self.theta_at(self.capture_time)
        return np.unwrap(np.arctan2(self.frame_x, self.frame_y)) + theta


def loop_clock(logged_time, half_window=LOOP_CLOCK_HALF_WINDOW):
    """The control loop's own clock: a centred straight-line fit of the logged times against the line index.

    The 2021 logs print ``t`` when the line is written, not when the encoder
    was read: the printed times stall for up to 7 ms and then catch up in
    bursts of lines 0.01-0.1 ms apart, while the encoder angle advances by the
    same step per line through the stall (one loop period, 1.09 ms). So the
    line index is the better clock, and its rate comes from the printed times
    averaged over ``2 half_window + 1`` lines (a local least-squares line,
    one-sided near the ends).

    Parameters
    ----------
    logged_time : array
        The printed times of consecutive log lines (non-decreasing).
    half_window : int
        Half width of the fit, in lines.

    Returns
    -------
    ndarray
        Strictly increasing times (s), one per line.

    Examples
    --------
    A uniform 1 ms loop whose printing stalls for 7 ms every 100 lines and
    then catches up in a burst: the printed steps are 0 to 8 ms, the loop
    clock's stay within 0.04 ms of the true 1 ms:

    >>> import numpy as np
    >>> k = np.arange(600)
    >>> true = 5.0 + 1e-3 * k
    >>> printed = np.maximum(true, np.where(k % 100 >= 90, 5.0 + 1e-3 * (k // 100 * 100 + 97), 0.0))
    >>> float(np.ptp(np.diff(printed))) * 1e3 > 7
    True
    >>> bool(np.abs(np.diff(loop_clock(printed, 100)) - 1e-3).max() < 0.04e-3)
    True
    """
    t = np.asarray(logged_time, dtype=float)
    n = t.size
    if n < 3:
        return t.copy()
    half = int(max(1, min(half_window, (n - 1) // 2)))
    k = np.arange(n)
    lo = np.clip(k - half, 0, n - 2 * half - 1)
    hi = lo + 2 * half + 1
    index = np.arange(n, dtype=float)
    s_t = np.r_[0.0, np.cumsum(t)]
    s_kt = np.r_[0.0, np.cumsum(index * t)]
    count = float(2 * half + 1)
    centre = (lo + hi - 1) / 2.0
    # least-squares line t = a + slope (k - centre) over the window lo..hi-1 (sums of k and k^2 in closed form)
    sum_t = s_t[hi] - s_t[lo]
    sum_kt = s_kt[hi] - s_kt[lo] - centre * sum_t
    sum_kk = count * (count**2 - 1) / 12.0
    slope = sum_kt / sum_kk
    return sum_t / count + slope * (k - centre)


def _recording_from_columns(name, data, latency, clock="loop"):
    if clock not in ("loop", "logged"):
        raise ValueError(f"clock must be 'loop' or 'logged', got {clock!r}")
    if clock == "loop":
        data = dict(data)
        data["t"] = loop_clock(data["t"])
    t = data["t"]
    keep = np.r_[True, np.diff(t) > 0] & (t >= np.maximum.accumulate(t))
    data = {k: v[keep] for k, v in data.items()}
    x, y = data["x"], data["y"]
    new = np.r_[True, (np.diff(x) != 0) | (np.diff(y) != 0)] & ((x != 0) | (y != 0)) & np.isfinite(x) & np.isfinite(y)
    index = np.flatnonzero(new)
    recording = Recording(name, data["t"], data["theta"], data["torque"], data["phi"], data["dtheta"], data["dphi"],
                          data["t"][index], x[index], y[index], clock=clock)
    if latency is None:
        latency = compensation_latency(recording)
        latency = DEFAULT_LATENCY if latency is None else latency
    recording.latency = float(latency)
    return recording


def load_recording(path, latency=None, discard_before=5.0, allow_restarts=False, clock="loop"):
    """Read a 2021 text log into a :class:`Recording`.

    Parameters
    ----------
    latency : float, optional
        Camera latency (s). By default the latency that the rig's own
        controller compensated in its logged phi (:func:`compensation_latency`),
        or :data:`DEFAULT_LATENCY` when the frame does not turn.
    clock : {"loop", "logged"}
        The time base: :func:`loop_clock` (default) or the printed times.
    """
    return _recording_from_columns(Path(path).name, parse_text_log(path, discard_before, allow_restarts), latency,
                                   clock)


def split_runs(path, discard_before=0.0, clock="loop"):
    """A log holding several runs (its time restarts) as one :class:`Recording` per run (``clock`` as in :func:`load_recording`)."""
    data = parse_text_log(path, discard_before, allow_restarts=True)
    cuts = np.flatnonzero(np.diff(data["t"]) < 0) + 1
    runs = []
    for k, index in enumerate(np.split(np.arange(data["t"].size), cuts)):
        if index.size > 20:
            runs.append(_recording_from_columns(f"{Path(path).name}#{k + 1}", {n: v[index] for n, v in data.items()},
                                                DEFAULT_LATENCY, clock))
    return runs


def compensation_latency(recording, candidates=np.arange(0.0, 0.030, 1e-4)):
    """The latency L for which the logged phi equals ``atan2(x, y) + theta(t - L)`` best (s), or None.

    None when the frame hardly turns (the logged phi does not depend on L then).
    """
    if not recording.has_ball or np.ptp(recording.theta) < 0.5:
        return None
    index = np.searchsorted(recording.t, recording.frame_time)
    angle = np.arctan2(recording.frame_x, recording.frame_y)
    logged = recording.phi_logged[index]
    errors = [np.median(np.abs(_wrap(logged - angle - recording.theta_at(recording.frame_time - L)))) for L in candidates]
    return float(candidates[int(np.argmin(errors))])


def local_polynomial(t, y, t_eval, half_window, degree=2):
    """Centred local polynomial fits: value, first and second derivative at ``t_eval``.

    Each evaluation point gets a least-squares polynomial of ``degree``
    through the samples within ``half_window`` of it (NaN with fewer than
    ``degree + 2`` samples).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 1, 201)
    >>> v, d1, d2 = local_polynomial(t, 3 * t**2, np.array([0.5]), 0.05)
    >>> [round(float(a[0]), 6) for a in (v, d1, d2)]
    [0.75, 3.0, 6.0]
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    t_eval = np.atleast_1d(np.asarray(t_eval, dtype=float))
    lo = np.searchsorted(t, t_eval - half_window)
    hi = np.searchsorted(t, t_eval + half_window, side="right")
    out = np.full((3, t_eval.size), np.nan)
    for k, (a, b) in enumerate(zip(lo, hi)):
        if b - a < degree + 2:
            continue
        tau = (t[a:b] - t_eval[k]) / half_window
        coefficients = np.polynomial.polynomial.polyfit(tau, y[a:b], degree)
        out[0, k] = coefficients[0]
        out[1, k] = coefficients[1] / half_window
        out[2, k] = 2 * coefficients[2] / half_window**2 if degree >= 2 else 0.0
    return out[0], out[1], out[2]


def check_logged_velocities(recording, half_window=0.015):
    """How the controller's logged ``dtheta`` compares with a centred fit of the encoder angle.

    Returns
    -------
    dict
        ``rms`` (rad/s) of logged minus fitted at zero lag, and ``best_lag``
        (s) and ``rms_at_best_lag``: the logged estimate is a delayed, filtered one.
    """
    step = float(np.median(np.diff(recording.t)))
    stride = max(1, int(0.005 / step))
    index = np.arange(0, recording.t.size, stride)
    _, fitted, _ = local_polynomial(recording.t, recording.theta, recording.t[index], half_window)
    result = {}
    best = (math.inf, 0.0)
    for lag in np.arange(0.0, 0.03, 0.001):
        logged = np.interp(recording.t[index] + lag, recording.t, recording.dtheta_logged)
        rms = float(np.sqrt(np.nanmean((logged - fitted) ** 2)))
        if lag == 0.0:
            result["rms"] = rms
        best = min(best, (rms, float(lag)))
    result["rms_at_best_lag"], result["best_lag"] = best
    return result


def load_contour(path):
    """The digitised contour of a ``shape.json`` (flat x, y list in m) as a :class:`~butterfly_edu.geometry.SampledContour`."""
    import json

    from ..geometry import GeometryError, SampledContour
    from ..untrusted import MiB, UntrustedFileError, read_bounded

    try:
        data = json.loads(read_bounded(path, 16 * MiB, "contour file").decode("utf-8"))
        flat = data["shape"]
        if not isinstance(flat, list) or not 32 <= len(flat) <= 400_000 or len(flat) % 2:
            raise ValueError("'shape' must be a flat x, y list of 16 to 200000 points")
        flat = np.asarray(flat, dtype=float)
        if not np.all(np.isfinite(flat)):
            raise ValueError("'shape' has a non-finite value")
        return SampledContour(flat[0::2], flat[1::2])
    except UntrustedFileError as error:
        raise RigError(str(error)) from None
    except (ValueError, TypeError, KeyError, RecursionError, GeometryError) as error:
        raise RigError(f"{path}: not a contour file ({type(error).__name__}: {' '.join(str(error).split())[:120]})") from None


class RollingModel:
    """The rolling model in ``(theta, p)``, vectorised over many states, in two no-slip variants.

    Parameters
    ----------
    params : RobotParameters or str
    variant : {"centre", "edge"}
        ``"centre"``: ``psi = -s/R`` (the package's model); ``"edge"``: ``psi = -s_e/R``.
    """

    def __init__(self, params, variant="centre"):
        if isinstance(params, str):
            params = preset(params)
        if not isinstance(params, RobotParameters):
            raise TypeError(f"params must be RobotParameters or a preset name, got {type(params).__name__}")
        if variant not in ("centre", "edge"):
            raise ValueError(f"variant must be 'centre' or 'edge', got {variant!r}")
        self.params = params
        self.variant = variant
        self.curve = BallCurve(params.shape, params.rolling_radius)
        #: Ball inertia used by the equations; may be set to an array that broadcasts with the states.
        self.ball_inertia = params.ball_inertia

    def geometry(self, p):
        """Ball-centre point, tangent and the p-derivatives needed by the equations (dict of arrays)."""
        p = np.asarray(p, dtype=float)
        R = self.params.rolling_radius
        e = edge_geometry(self.params.shape, p)
        stretch = 1 + R * e.curvature
        rho = e.delta + R * e.normal
        s_p = e.speed * stretch
        s_pp = e.speed_dp * stretch + e.speed * R * e.curvature_dp
        if self.variant == "centre":
            k, k_p = s_p / R, s_pp / R
        else:
            k, k_p = e.speed / R, e.speed_dp / R
        return dict(rho_x=rho[0], rho_y=rho[1], tau_x=e.tangent[0], tau_y=e.tangent[1],
                    kappa=e.curvature / stretch, s_p=s_p, s_pp=s_pp, k=k, k_p=k_p, stretch=stretch)

    def terms(self, theta, p, theta_d, p_d):
        """``(M11, M12, M22, c1, c2, G1, G2, geometry)`` of ``M q_dd + c + G = (u, 0)`` in ``(theta, p)``.

        The package's :func:`~butterfly_edu.terms.rolling_terms` with the variant's spin ratio
        ``k(p)``, ``k'(p)`` and this model's :attr:`ball_inertia`.
        """
        geo = self.geometry(p)
        terms = rolling_terms(theta, theta_d, p_d, geo["rho_x"], geo["rho_y"], geo["tau_x"], geo["tau_y"],
                              geo["kappa"], geo["s_p"], geo["s_pp"], self.params, spin=geo["k"], spin_x=geo["k_p"],
                              ball_inertia=self.ball_inertia)
        return (*terms, geo)

    def accelerations(self, theta, p, theta_d, p_d, net_torque):
        """``(theta_dd, p_dd)`` under the net torque on the frame (motor minus axle friction)."""
        M11, M12, M22, c1, c2, G1, G2, _ = self.terms(theta, p, theta_d, p_d)
        return solve_2x2(M11, M12, M22, net_torque - c1 - G1, -c2 - G2)

    def friction(self, theta_d, smoothing=0.01):
        """Axle friction torque of the parameters (Coulomb ramped below ``smoothing`` rad/s, as in SimRig)."""
        a = self.params.actuator
        return a.coulomb_friction * np.clip(theta_d / smoothing, -1.0, 1.0) + a.viscous_friction * theta_d

    def ball_world(self, theta, p):
        """Ball centre in world coordinates, shape ``(2, ...)``."""
        geo = self.geometry(p)
        c, s = np.cos(theta), np.sin(theta)
        return np.array([c * geo["rho_x"] - s * geo["rho_y"], s * geo["rho_x"] + c * geo["rho_y"]])

    def ball_world_velocity(self, theta, p, theta_d, p_d):
        """Time derivative of :meth:`ball_world`."""
        geo = self.geometry(p)
        rx, ry = geo["rho_x"], geo["rho_y"]
        vx, vy = geo["tau_x"] * geo["s_p"] * p_d, geo["tau_y"] * geo["s_p"] * p_d
        c, s = np.cos(theta), np.sin(theta)
        return np.array([c * vx - s * vy - theta_d * (s * rx + c * ry), s * vx + c * vy + theta_d * (c * rx - s * ry)])

    def simulate(self, state, torque_of_time, t0, horizons, step=1e-3, frame_fixed=False, ball_damping=0.0):
        """RK4 from many states at once; the states at ``t0 + horizon`` for each horizon.

        Parameters
        ----------
        state : (4, N) array
            ``(theta, p, theta_d, p_d)`` at the start times ``t0`` (N,).
        torque_of_time : callable
            Motor torque at an array of times (the delay already applied).
        frame_fixed : bool
            Hold the frame (theta_d = 0); only the ball moves.
        ball_damping : float
            Viscous rolling resistance on the ball centre's speed (N s/m), frame held only.

        Returns
        -------
        dict horizon -> (4, N) array
        """
        y = np.array(state, dtype=float)
        t0 = np.asarray(t0, dtype=float)
        horizons = sorted(horizons)
        out = {}
        steps = [int(round(h / step)) for h in horizons]

        def f(t, y):
            theta, p, theta_d, p_d = y
            if frame_fixed:
                M11, M12, M22, c1, c2, G1, G2, geo = self.terms(theta, p, 0.0, p_d)
                damping = ball_damping * geo["s_p"] ** 2 * p_d
                return np.array([np.zeros_like(p), p_d, np.zeros_like(p), -(c2 + G2 + damping) / M22])
            net = torque_of_time(t) - self.friction(theta_d)
            a_theta, a_p = self.accelerations(theta, p, theta_d, p_d, net)
            return np.array([theta_d, p_d, a_theta, a_p])

        t = t0.copy()
        for n in range(1, steps[-1] + 1):
            k1 = f(t, y)
            k2 = f(t + step / 2, y + step / 2 * k1)
            k3 = f(t + step / 2, y + step / 2 * k2)
            k4 = f(t + step, y + step * k3)
            y = y + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t = t0 + n * step
            for h, count in zip(horizons, steps):
                if count == n:
                    out[h] = y.copy()
        return out


def _held_torque(recording, delay):
    times, values = recording.t, recording.torque

    def torque(t):
        index = np.searchsorted(times, np.asarray(t) - delay, side="right") - 1
        return values[np.clip(index, 0, values.size - 1)]

    return torque


def camera_state(recording, curve, t_eval, half_window, degree=2):
    """The edge angle p and its rates at ``t_eval`` from a local polynomial fit of the camera's p samples.

    Parameters
    ----------
    recording : Recording
    curve : BallCurve
        Maps the camera's ball angle phi to the edge angle p.
    t_eval : array
        Times (s) to evaluate at.
    half_window : float
        Half width of the fitting window (s).
    degree : int
        Degree of the local polynomial (2 for p, p_d; 3 also for a usable p_dd).

    Returns
    -------
    (p, p_d, p_dd) : arrays
        As :func:`local_polynomial`, NaN where the window has too few frames.
    """
    p_frames = curve.p_from_phi(recording.phi_frames())
    return local_polynomial(recording.capture_time, p_frames, t_eval, half_window, degree)


def _interp_frames(recording, values, times, gap=0.015):
    """Camera quantity interpolated at times; NaN where no frame is within ``gap``."""
    tc = recording.capture_time
    out = np.interp(times, tc, values)
    index = np.clip(np.searchsorted(tc, times), 1, tc.size - 1)
    near = np.minimum(np.abs(tc[index] - times), np.abs(tc[index - 1] - times))
    return np.where((near <= gap) & (times >= tc[0]) & (times <= tc[-1]), out, np.nan)


@dataclass
class FidelityResult:
    """Prediction errors of the model and of constant velocity.

    Attributes
    ----------
    label : str
    starts : ndarray
        Start times (s).
    errors : dict
        ``errors[(predictor, quantity, horizon)]``: absolute errors per start;
        predictor ``"model"`` or ``"constant velocity"``, quantity ``"theta"``
        (rad), ``"phi"`` (rad) or ``"ball"`` (m).
    """

    label: str
    starts: np.ndarray
    errors: dict = field(default_factory=dict)

    def statistic(self, predictor, quantity, horizon, q=50):
        """Percentile q of the errors (NaN-aware)."""
        values = self.errors[(predictor, quantity, horizon)]
        values = values[np.isfinite(values)]
        return float(np.percentile(values, q)) if values.size else math.nan


def replay_fidelity(recording, params="ntnu2021", variant="centre", horizons=HORIZONS, spacing=0.1,
                    delay=TORQUE_DELAY, step=1e-3, theta_window=0.015, camera_window=0.03, label=None):
    """Replay the logged torque through the model from many start times (see the module docstring).

    Returns
    -------
    FidelityResult
    """
    model = params if isinstance(params, RollingModel) else RollingModel(params, variant)
    if not recording.has_ball:
        raise RigError(f"{recording.name}: no camera frames (no ball), nothing to replay")
    curve = model.curve
    tc = recording.capture_time
    first = max(recording.t[0], tc[0]) + camera_window + 0.05
    last = min(recording.t[-1], tc[-1]) - max(horizons) - 0.02
    if last <= first:
        raise RigError(f"{recording.name}: too short for a {max(horizons)} s horizon")
    starts = np.arange(first, last, spacing)
    theta0, theta_d0, _ = local_polynomial(recording.t, recording.theta, starts, theta_window)
    p0, p_d0, _ = camera_state(recording, curve, starts, camera_window)
    ok = np.isfinite(theta0) & np.isfinite(theta_d0) & np.isfinite(p0) & np.isfinite(p_d0)
    starts, theta0, theta_d0, p0, p_d0 = (a[ok] for a in (starts, theta0, theta_d0, p0, p_d0))
    if recording.frame_still:
        theta_d0 = np.zeros_like(theta_d0)
    state = np.array([theta0, p0, theta_d0, p_d0])
    predicted = model.simulate(state, _held_torque(recording, delay), starts, horizons, step,
                               frame_fixed=recording.frame_still)
    result = FidelityResult(label or f"{recording.name} [{model.params.name}, {model.variant}]", starts)
    phi_frames = recording.phi_frames()
    phi0 = curve.phi_from_p(p0)
    phi_d0 = p_d0 * (curve.phi_from_p(p0 + 1e-6) - curve.phi_from_p(p0 - 1e-6)) / 2e-6
    for h in horizons:
        times = starts + h
        theta_true = recording.theta_at(times)
        phi_true = _interp_frames(recording, phi_frames, times)
        xy_true = np.array([_interp_frames(recording, recording.frame_x, times),
                            _interp_frames(recording, recording.frame_y, times)])
        theta_m, p_m = predicted[h][0], predicted[h][1]
        xy_m = model.ball_world(theta_m, p_m)
        result.errors[("model", "theta", h)] = np.abs(theta_m - theta_true)
        result.errors[("model", "phi", h)] = np.abs(curve.phi_from_p(p_m) - phi_true)
        result.errors[("model", "ball", h)] = np.hypot(*(xy_m - xy_true))
        result.errors[("constant velocity", "theta", h)] = np.abs(theta0 + theta_d0 * h - theta_true)
        result.errors[("constant velocity", "phi", h)] = np.abs(phi0 + phi_d0 * h - phi_true)
        # Constant velocity in (theta, phi), mapped through the ball-centre curve.
        xy_cv = model.ball_world(theta0 + theta_d0 * h, curve.p_from_phi(phi0 + phi_d0 * h))
        result.errors[("constant velocity", "ball", h)] = np.hypot(*(xy_cv - xy_true))
    return result


def unactuated_residual(recording, params="ntnu2021", variant="centre", theta_window=0.02, camera_window=0.04,
                        spacing=0.005):
    """How well row 2 of the equations of motion holds on the recorded data.

    Row 2 (``M12 theta_dd + M22 p_dd + c2 + G2``) is divided by ``s_p``
    (a tangential force, N) and evaluated at points ``spacing`` apart with
    derivatives from centred local cubic fits (encoder and camera).

    Returns
    -------
    dict
        ``relative`` = RMS(residual) / RMS(sqrt(sum of its terms squared)),
        ``rms`` (N), ``term_rms`` (N), ``samples``.
    """
    model = params if isinstance(params, RollingModel) else RollingModel(params, variant)
    tc = recording.capture_time
    times = np.arange(max(tc[0], recording.t[0]) + camera_window, min(tc[-1], recording.t[-1]) - camera_window, spacing)
    theta, theta_d, theta_dd = local_polynomial(recording.t, recording.theta, times, theta_window, 3)
    p, p_d, p_dd = camera_state(recording, model.curve, times, camera_window, 3)
    ok = np.isfinite(theta) & np.isfinite(p) & np.isfinite(theta_dd) & np.isfinite(p_dd)
    theta, theta_d, theta_dd, p, p_d, p_dd = (a[ok] for a in (theta, theta_d, theta_dd, p, p_d, p_dd))
    if recording.frame_still:
        theta_d = theta_dd = np.zeros_like(theta)
    M11, M12, M22, c1, c2, G1, G2, geo = model.terms(theta, p, theta_d, p_d)
    parts = np.array([M12 * theta_dd, M22 * p_dd, c2, G2]) / geo["s_p"]
    residual = parts.sum(axis=0)
    size = np.sqrt(np.mean(np.sum(parts**2, axis=0)))
    rms = float(np.sqrt(np.mean(residual**2)))
    return {"relative": rms / float(size), "rms": rms, "term_rms": float(size), "samples": int(residual.size)}


def compare_variants(centre, edge, quantity="ball", horizon=0.2):
    """Share of start times at which the centre-arc model's error is below the edge-arc one's."""
    a = centre.errors[("model", quantity, horizon)]
    b = edge.errors[("model", quantity, horizon)]
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.mean(a[ok] < b[ok])) if ok.any() else math.nan


def format_fidelity_table(results, horizons=HORIZONS):
    """Markdown table of the median and 90th percentile errors (theta, phi in mrad; ball in mm)."""
    lines = ["| run / model | predictor | " + " | ".join(
        f"{q} {h:g} s" for h in horizons for q in ("theta", "phi", "ball")) + " |",
             "|---|---|" + "---|" * (3 * len(horizons))]
    for result in results:
        for predictor in ("model", "constant velocity"):
            cells = []
            for h in horizons:
                for quantity, scale in (("theta", 1e3), ("phi", 1e3), ("ball", 1e3)):
                    median = result.statistic(predictor, quantity, h) * scale
                    p90 = result.statistic(predictor, quantity, h, 90) * scale
                    cells.append(f"{median:.3g} / {p90:.3g}")
            lines.append(f"| {result.label} | {predictor} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("cells: median / 90th percentile; theta and phi in mrad, ball position in mm; "
                 f"{len(results[0].starts) if results else 0} start times in the first run")
    return "\n".join(lines)
