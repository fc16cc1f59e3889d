"""How faithful is the rolling model to the real rig? Short-horizon replay of recorded torque.

A 2021 rig log (:func:`~butterfly_edu.rig.replay.parse_text_log`) is turned
into a :class:`Recording`: every line timed by the control loop's own clock
(:func:`loop_clock`; the printed times stall and burst, the encoder does
not), the encoder angle theta, the commanded torque, and the camera frames
(a frame is new when ``x, y`` change; capture time = arrival time - camera
latency). The ball in frame coordinates is ``T(theta(t_c))^T (x, y)``, its
polar angle ``phi = atan2(x, y) + theta(t_c)``.

Fidelity (:func:`replay_fidelity`): from many start times along the log the
state is taken from the log itself (theta, theta_d from a centred local
quadratic fit of the encoder angle; the edge angle p and p_d from a centred
local quadratic fit of the camera's p samples; the controller's logged
``dtheta``/``dphi`` are *not* used, :func:`check_logged_velocities` shows why),
then the model is integrated with the logged torque through a
:class:`TorquePath` (by default delayed by :data:`TORQUE_DELAY`, minus the
axle friction of the parameters; :data:`NTNU2021_TORQUE_PATH` is the 2021
rig's, fitted by :func:`fit_torque_path`), by a fixed-step RK4 vectorised
over all start times. The drift of theta, phi and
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

import dataclasses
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
    "TORQUE_DELAY", "TorquePath", "DEFAULT_TORQUE_PATH", "NTNU2021_TORQUE_PATH", "loop_clock", "HORIZONS", "Recording", "load_recording", "split_runs", "local_polynomial",
    "compensation_latency", "check_logged_velocities", "RollingModel", "replay_fidelity", "compare_variants",
    "FidelityResult", "fit_torque_path", "torque_informed_velocity", "TorquePathFit", "unactuated_residual", "format_fidelity_table", "load_contour", "camera_state",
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
    for lag in np.arange(0.0, 0.03, 0.0005):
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

    def simulate(self, state, torque_of_time, t0, horizons, step=1e-3, frame_fixed=False, ball_damping=0.0,
                 friction=None):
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
        friction : callable, optional
            Axle friction torque of ``(theta, theta_d)`` (default :meth:`friction` of theta_d).

        Returns
        -------
        dict horizon -> (4, N) array
        """
        y = np.array(state, dtype=float)
        t0 = np.asarray(t0, dtype=float)
        horizons = sorted(horizons)
        out = {}
        steps = [int(round(h / step)) for h in horizons]
        if friction is None:
            def friction(theta, theta_d):
                return self.friction(theta_d)

        def f(t, y):
            theta, p, theta_d, p_d = y
            if frame_fixed:
                M11, M12, M22, c1, c2, G1, G2, geo = self.terms(theta, p, 0.0, p_d)
                damping = ball_damping * geo["s_p"] ** 2 * p_d
                return np.array([np.zeros_like(p), p_d, np.zeros_like(p), -(c2 + G2 + damping) / M22])
            net = torque_of_time(t) - friction(theta, theta_d)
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


@dataclass(frozen=True)
class TorquePath:
    """From the logged torque command to the torque on the frame, as the replay models it.

    The motor torque is ``gain * y(t - delay)``, where y is the command
    (held between log lines) through a first-order lag of time constant
    ``lag`` (the current loop; 0 = none). The axle friction is
    ``coulomb * clip(theta_d / smoothing, -1, 1) + viscous * theta_d``
    (None: the parameters' own values), and a torque that depends on the frame
    angle at ``harmonic`` times per turn can be added in two forms: the
    Coulomb friction modulated, ``coulomb + coulomb_cos cos(n theta) +
    coulomb_sin sin(n theta)`` (dissipative), and a conservative ripple
    ``-(ripple_cos cos(n theta) + ripple_sin sin(n theta))`` subtracted like
    friction (N m).

    Examples
    --------
    >>> import numpy as np
    >>> path = TorquePath(delay=0.0, lag=0.01)
    >>> t = np.arange(0.0, 1.0, 1e-3)
    >>> torque = path.motor_torque(t, np.where(t >= 0.5, 0.05, 0.0))
    >>> round(float(torque(np.array([0.51]))[0]) / 0.05, 4), round(float(1 - np.exp(-1)), 4)
    (0.6321, 0.6321)
    """

    delay: float = TORQUE_DELAY
    lag: float = 0.0
    gain: float = 1.0
    coulomb: float | None = None
    viscous: float | None = None
    smoothing: float = 0.01
    harmonic: int = 2
    coulomb_cos: float = 0.0
    coulomb_sin: float = 0.0
    ripple_cos: float = 0.0
    ripple_sin: float = 0.0

    def __post_init__(self):
        for name in ("coulomb_cos", "coulomb_sin", "ripple_cos", "ripple_sin"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"TorquePath.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("delay", "lag", "gain", "smoothing"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TorquePath.{name} must be finite and >= 0, got {value!r}")
        if self.smoothing <= 0:
            raise ValueError("TorquePath.smoothing must be > 0")
        if not isinstance(self.harmonic, int) or self.harmonic < 1:
            raise ValueError(f"TorquePath.harmonic must be a positive integer, got {self.harmonic!r}")

    def friction(self, params):
        """The axle friction torque of ``(theta, theta_d)`` (a callable) with these values or the parameters'."""
        coulomb = params.actuator.coulomb_friction if self.coulomb is None else self.coulomb
        viscous = params.actuator.viscous_friction if self.viscous is None else self.viscous
        smoothing, n = self.smoothing, self.harmonic
        modulated = self.coulomb_cos != 0 or self.coulomb_sin != 0
        ripple = self.ripple_cos != 0 or self.ripple_sin != 0

        def friction(theta, theta_d):
            level = coulomb
            if modulated or ripple:
                c, s = np.cos(n * theta), np.sin(n * theta)
            if modulated:
                level = coulomb + self.coulomb_cos * c + self.coulomb_sin * s
            torque = level * np.clip(theta_d / smoothing, -1.0, 1.0) + viscous * theta_d
            if ripple:
                torque = torque + self.ripple_cos * c + self.ripple_sin * s
            return torque

        return friction

    def motor_torque(self, times, commands):
        """The motor torque (a callable of an array of times) for commands held from each of ``times``."""
        times = np.asarray(times, dtype=float)
        commands = np.asarray(commands, dtype=float)
        if self.lag > 0:
            # exact response of the lag to a held command: y_k at each line, relaxing towards u_k until the next
            decay = np.exp(-np.diff(times) / self.lag)
            start = np.empty_like(commands)
            start[0] = commands[0]
            for k in range(1, commands.size):
                start[k] = commands[k - 1] + (start[k - 1] - commands[k - 1]) * decay[k - 1]
        delay, lag, gain = self.delay, self.lag, self.gain

        def torque(t):
            s = np.asarray(t, dtype=float) - delay
            index = np.clip(np.searchsorted(times, s, side="right") - 1, 0, commands.size - 1)
            if lag <= 0:
                return gain * commands[index]
            since = np.maximum(s - times[index], 0.0)
            return gain * (commands[index] + (start[index] - commands[index]) * np.exp(-since / lag))

        return torque


#: The replay's torque path: the logged command delayed by :data:`TORQUE_DELAY`, the parameters' friction.
DEFAULT_TORQUE_PATH = TorquePath()
#: The 2021 rig's torque path as its closed-loop log asks for it (:func:`fit_torque_path` on the first half of
#: ``working_controller_for_check``, judged on the second half and on ``take_2``; FIDELITY.md): 4.2 +- 0.7 % more
#: torque per command than the step response's J_f and the preset's ball give, and a torque of 0.81 +- 0.15 mN m
#: twice per turn of the frame, ``0.36 cos 2 theta + 0.73 sin 2 theta`` mN m. The delay and the Coulomb friction
#: fitted there agree with the defaults (4.5 +- 0.4 ms, 2.2 +- 0.1 mN m); a current-loop lag on top of the delay is
#: 0.4 +- 0.5 ms, and fitted together the two trade off (only their sum, about 4.2 ms, is determined).
NTNU2021_TORQUE_PATH = TorquePath(gain=1.042, ripple_cos=-0.36e-3, ripple_sin=-0.73e-3)


def torque_informed_velocity(recording, params, torque_path, times, half_window=0.015):
    """theta and theta_d at ``times`` from a centred quadratic fit of theta minus the torque path's own motion.

    A quadratic fit over ``+-half_window`` is biased where the acceleration
    changes inside the window (a torque that switches, friction that reverses).
    Here the double integral D of ``(motor torque - axle friction) / J_f``
    along the log is subtracted first, the remainder is fitted, and D's
    slope is added back: what is left for the quadratic to describe is only
    what the torque path does not explain (the ball's reaction, errors of the
    path). The friction's sign comes from the encoder's slope over 15 lines.

    Returns
    -------
    (theta, theta_d) : arrays
    """
    params = params if isinstance(params, RobotParameters) else preset(params)
    t, theta = recording.t, recording.theta
    slope = np.gradient(theta, t)
    slope = np.convolve(slope, np.ones(15) / 15, mode="same")
    torque = torque_path.motor_torque(t, recording.torque)(t) - torque_path.friction(params)(theta, slope)
    acceleration = torque / params.frame_inertia
    dt = np.diff(t)
    speed = np.r_[0.0, np.cumsum(0.5 * (acceleration[1:] + acceleration[:-1]) * dt)]
    travel = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)]
    value, rate, _ = local_polynomial(t, theta - travel, times, half_window)
    return value + np.interp(times, t, travel), rate + np.interp(times, t, speed)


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
    signed: dict = field(default_factory=dict)

    def statistic(self, predictor, quantity, horizon, q=50):
        """Percentile q of the errors (NaN-aware)."""
        values = self.errors[(predictor, quantity, horizon)]
        values = values[np.isfinite(values)]
        return float(np.percentile(values, q)) if values.size else math.nan


def replay_fidelity(recording, params="ntnu2021", variant="centre", horizons=HORIZONS, spacing=0.1,
                    delay=None, step=1e-3, theta_window=0.015, camera_window=0.03, label=None, torque_path=None,
                    starts=None, velocity="fit", velocity_lag=None):
    """Replay the logged torque through the model from many start times (see the module docstring).

    Parameters
    ----------
    delay : float, optional
        Torque delay (s); overrides ``torque_path.delay``.
    torque_path : TorquePath, optional
        Command to frame torque and axle friction (default :data:`DEFAULT_TORQUE_PATH`).
    starts : array, optional
        Start times to use instead of every ``spacing`` s (those too close to
        the ends, or without camera frames, are dropped).
    velocity : {"fit", "model", "logged"}
        The initial theta_d: from the centred quadratic fit of the encoder
        (default); from the same fit after the frame's acceleration under the
        torque path has been taken out (:func:`torque_informed_velocity`); or
        the controller's logged ``dtheta`` read ``velocity_lag`` later
        (default: its best lag, :func:`check_logged_velocities`).

    Returns
    -------
    FidelityResult
        Its ``signed`` dict holds the signed theta errors (model minus log).
    """
    path = DEFAULT_TORQUE_PATH if torque_path is None else torque_path
    if delay is not None:
        path = dataclasses.replace(path, delay=float(delay))
    model = params if isinstance(params, RollingModel) else RollingModel(params, variant)
    if not recording.has_ball:
        raise RigError(f"{recording.name}: no camera frames (no ball), nothing to replay")
    curve = model.curve
    tc = recording.capture_time
    first = max(recording.t[0], tc[0]) + camera_window + 0.05
    last = min(recording.t[-1], tc[-1]) - max(horizons) - 0.02
    if last <= first:
        raise RigError(f"{recording.name}: too short for a {max(horizons)} s horizon")
    if starts is None:
        starts = np.arange(first, last, spacing)
    else:
        starts = np.asarray(starts, dtype=float)
        starts = starts[(starts >= first) & (starts < last)]
    theta0, theta_d0, _ = local_polynomial(recording.t, recording.theta, starts, theta_window)
    if velocity == "logged":
        lag = check_logged_velocities(recording)["best_lag"] if velocity_lag is None else float(velocity_lag)
        theta_d0 = np.interp(starts + lag, recording.t, recording.dtheta_logged)
    elif velocity == "model":
        theta0, theta_d0 = torque_informed_velocity(recording, model.params, path, starts, theta_window)
    elif velocity != "fit":
        raise ValueError(f"velocity must be 'fit', 'model' or 'logged', got {velocity!r}")
    p0, p_d0, _ = camera_state(recording, curve, starts, camera_window)
    ok = np.isfinite(theta0) & np.isfinite(theta_d0) & np.isfinite(p0) & np.isfinite(p_d0)
    starts, theta0, theta_d0, p0, p_d0 = (a[ok] for a in (starts, theta0, theta_d0, p0, p_d0))
    if recording.frame_still:
        theta_d0 = np.zeros_like(theta_d0)
    state = np.array([theta0, p0, theta_d0, p_d0])
    predicted = model.simulate(state, path.motor_torque(recording.t, recording.torque), starts, horizons, step,
                               frame_fixed=recording.frame_still, friction=path.friction(model.params))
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
        result.signed[h] = theta_m - theta_true
        result.errors[("model", "theta", h)] = np.abs(theta_m - theta_true)
        result.errors[("model", "phi", h)] = np.abs(curve.phi_from_p(p_m) - phi_true)
        result.errors[("model", "ball", h)] = np.hypot(*(xy_m - xy_true))
        result.errors[("constant velocity", "theta", h)] = np.abs(theta0 + theta_d0 * h - theta_true)
        result.errors[("constant velocity", "phi", h)] = np.abs(phi0 + phi_d0 * h - phi_true)
        # Constant velocity in (theta, phi), mapped through the ball-centre curve.
        xy_cv = model.ball_world(theta0 + theta_d0 * h, curve.p_from_phi(phi0 + phi_d0 * h))
        result.errors[("constant velocity", "ball", h)] = np.hypot(*(xy_cv - xy_true))
    return result


@dataclass
class TorquePathFit:
    """Result of :func:`fit_torque_path`: the fitted path, and per fitted name its value and standard error.

    ``rms`` is the RMS theta error at the horizon (rad) over the fitting starts, ``starts`` their number.
    """

    path: TorquePath
    values: dict
    standard_errors: dict
    rms: float
    starts: int


def fit_torque_path(recording, params="ntnu2021", names=("gain",), start=None, horizon=0.1, spacing=None,
                    initial=DEFAULT_TORQUE_PATH, iterations=4, free_start=False, **replay_options):
    """Fit fields of :class:`TorquePath` to the signed frame-angle errors of the replay, with standard errors.

    Gauss-Newton on the signed theta errors at ``horizon`` from start times
    ``spacing`` apart (default: the horizon, so the predicted stretches do not
    overlap and the errors are close to independent), with a finite-difference
    Jacobian; the standard errors are ``sqrt(diag(sigma^2 (J^T J)^-1))``.

    Parameters
    ----------
    names : tuple of str
        Fields to fit, among ``"gain"``, ``"coulomb"``, ``"viscous"``, ``"delay"``, ``"lag"``,
        ``"coulomb_cos"``, ``"coulomb_sin"``, ``"ripple_cos"``, ``"ripple_sin"``.
    start : (float, float), optional
        Time range of the start times to fit on (default: the whole log), so
        that the rest can judge the fit.
    free_start : bool
        Let every start's own theta and theta_d be free: the errors at five
        horizons up to ``horizon`` are fitted, after their straight line in
        the horizon (what an error of the initial angle and velocity gives) is
        projected out start by start. Less information, but no bias from the
        initial-velocity estimate (on the twin's log its bias reaches 2-3
        standard errors of the plain fit).

    Returns
    -------
    TorquePathFit
    """
    model = params if isinstance(params, RollingModel) else RollingModel(params)
    allowed = ("gain", "coulomb", "viscous", "delay", "lag", "coulomb_cos", "coulomb_sin", "ripple_cos", "ripple_sin")
    if not names or any(n not in allowed for n in names):
        raise ValueError(f"names must be among {allowed}, got {names!r}")
    if int(iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations!r}")
    spacing = horizon if spacing is None else spacing
    lo, hi = (recording.t[0], recording.t[-1]) if start is None else start
    starts = np.arange(lo, hi, spacing)
    defaults = {"coulomb": model.params.actuator.coulomb_friction, "viscous": model.params.actuator.viscous_friction}
    x = np.array([getattr(initial, n) if getattr(initial, n) is not None else defaults[n] for n in names], dtype=float)
    scale = {"gain": 1e-3, "coulomb": 1e-5, "viscous": 1e-6, "delay": 1e-3, "lag": 1e-3, "coulomb_cos": 1e-5,
             "coulomb_sin": 1e-5, "ripple_cos": 1e-5, "ripple_sin": 1e-5}
    # delay and lag stay inside [0, 20 ms]: outside, the replay's torque path is not physical
    bounds = {"gain": (0.5, 2.0), "coulomb": (0.0, 0.05), "viscous": (0.0, 1e-3), "delay": (0.0, 0.02), "lag": (0.0, 0.02),
              "coulomb_cos": (-0.05, 0.05), "coulomb_sin": (-0.05, 0.05), "ripple_cos": (-0.05, 0.05),
              "ripple_sin": (-0.05, 0.05)}

    horizons = tuple(horizon * k / 5 for k in range(1, 6)) if free_start else (horizon,)
    if free_start:  # projector onto the complement of span{1, h}, applied to each start's errors
        basis = np.stack([np.ones(5), np.asarray(horizons)], axis=1)
        projector = np.eye(5) - basis @ np.linalg.pinv(basis)

    def errors(values):
        path = dataclasses.replace(initial, **dict(zip(names, (float(v) for v in values))))
        result = replay_fidelity(recording, model, horizons=horizons, starts=starts, torque_path=path,
                                 **replay_options)
        if not free_start:
            return result.starts, result.signed[horizon]
        stacked = np.stack([result.signed[h] for h in horizons], axis=1)
        return result.starts, (stacked @ projector.T).ravel()

    for _ in range(iterations):
        kept, e0 = errors(x)
        jac = []
        for j, name in enumerate(names):
            dx = np.zeros_like(x)
            dx[j] = scale[name]
            jac.append((errors(x + dx)[1] - e0) / scale[name])
        jac = np.array(jac).T
        ok = np.isfinite(e0) & np.all(np.isfinite(jac), axis=1)
        step, *_ = np.linalg.lstsq(jac[ok], -e0[ok], rcond=None)
        x = np.array([np.clip(v + d, *bounds[n]) for v, d, n in zip(x, step, names)])
        if np.all(np.abs(step) < 0.01 * np.array([scale[n] for n in names])):
            break
    kept, e = errors(x)
    ok = np.isfinite(e)
    # with free starts each start keeps 3 of its 5 errors' degrees of freedom
    dof = max(1, (int(ok.sum()) * 3) // 5 - len(names) if free_start else int(ok.sum()) - len(names))
    sigma2 = float(np.sum(e[ok] ** 2)) / dof
    covariance = sigma2 * np.linalg.pinv(jac[ok].T @ jac[ok]) if jac.shape[0] == e.size else np.full((len(names),) * 2, np.nan)
    path = dataclasses.replace(initial, **dict(zip(names, (float(v) for v in x))))
    return TorquePathFit(path, dict(zip(names, (float(v) for v in x))),
                         dict(zip(names, (float(math.sqrt(max(c, 0.0))) for c in np.diag(covariance)))),
                         float(np.sqrt(np.mean(e[ok] ** 2))), int(ok.sum()) // (5 if free_start else 1))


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
