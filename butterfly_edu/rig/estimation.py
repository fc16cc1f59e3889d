"""State estimation from raw measurements: encoder counts and delayed camera frames.

:class:`StateEstimator` turns :class:`~butterfly_edu.rig.base.Measurement`
samples into ``(theta, phi, theta_d, phi_d)`` for the controller:

* theta: the encoder count (middle of the count's cell); theta_d from a
  constant-velocity Kalman filter (:class:`KalmanCV`) at the loop rate, whose
  prediction uses the commanded torque over the frame inertia as known input;
* phi: each new camera frame is turned into frame coordinates with the frame
  angle *at the frame's capture time* (looked up in a short encoder history,
  capture time = arrival time - nominal latency), ``(x_f, y_f) = T(theta)^T (x, y)``,
  ``phi = atan2(x_f, y_f)``, unwrapped next to the prediction; a second
  Kalman filter runs on these phi samples at their capture times (a missing
  frame is simply a longer prediction);
* latency compensation: the delayed phi estimate is propagated forward to
  the present with the estimated velocity, ``phi(now) = phi_c + phi_d (now - t_c)``.

Examples
--------
>>> import math
>>> from butterfly_edu.rig.estimation import KalmanCV
>>> kf = KalmanCV(position=0.0, velocity=0.0, position_var=1.0, velocity_var=100.0, accel_std=1.0)
>>> for k in range(1, 50):
...     kf.predict(0.01)
...     kf.update(2.0 * 0.01 * k, 1e-6)
>>> round(kf.velocity, 2)
2.0
"""
from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

__all__ = ["KalmanCV", "KalmanBias", "Estimate", "StateEstimator", "frame_polar_angle", "PREDICTION_STEP"]

#: Longest step of :meth:`StateEstimator.predict` (s).
PREDICTION_STEP = 1e-3


def frame_polar_angle(x, y, theta):
    """Polar angle phi of a world point in frame coordinates: ``atan2(x_f, y_f)``, ``(x_f, y_f) = T(theta)^T (x, y)``.

    In ``(-pi, pi]``; unwrap it against a reference.

    Examples
    --------
    >>> round(frame_polar_angle(0.0, 0.1, 0.0), 6), round(frame_polar_angle(0.0, 0.1, 0.5), 6)
    (0.0, 0.5)
    """
    c, s = math.cos(theta), math.sin(theta)
    return math.atan2(c * x + s * y, -s * x + c * y)


class KalmanCV:
    """Constant-velocity Kalman filter of one angle, with variable time steps.

    State ``(position, velocity)``; process noise is white acceleration of
    standard deviation ``accel_std``; an optional known acceleration enters
    the prediction.

    Parameters
    ----------
    position, velocity : float
        Initial state.
    position_var, velocity_var : float
        Initial variances.
    accel_std : float
        Process noise (rad/s^2).
    """

    __slots__ = ("position", "velocity", "P00", "P01", "P11", "q")

    def __init__(self, position, velocity, position_var, velocity_var, accel_std):
        self.position = float(position)
        self.velocity = float(velocity)
        self.P00, self.P01, self.P11 = float(position_var), 0.0, float(velocity_var)
        self.q = float(accel_std) ** 2

    def predict(self, dt, accel=0.0):
        """Propagate by dt seconds (with a known acceleration)."""
        if dt <= 0:
            return
        self.position += dt * self.velocity + 0.5 * dt * dt * accel
        self.velocity += dt * accel
        q = self.q
        P00, P01, P11 = self.P00, self.P01, self.P11
        self.P00 = P00 + dt * (2 * P01 + dt * P11) + q * dt**4 / 4
        self.P01 = P01 + dt * P11 + q * dt**3 / 2
        self.P11 = P11 + q * dt * dt

    def update(self, measured_position, variance):
        """Correct with a position measurement of the given variance."""
        S = self.P00 + variance
        k0, k1 = self.P00 / S, self.P01 / S
        residual = measured_position - self.position
        self.position += k0 * residual
        self.velocity += k1 * residual
        P00, P01, P11 = self.P00, self.P01, self.P11
        self.P00 = (1 - k0) * P00
        self.P01 = (1 - k0) * P01
        self.P11 = P11 - k1 * P01


class KalmanBias:
    """Kalman filter of one angle whose acceleration is a known input plus an unknown bias.

    State ``(position, velocity, bias)``: ``position_dd = accel + bias``, with
    white acceleration noise ``accel_std`` and a random-walk bias of intensity
    ``bias_std`` (rad/s^2 per sqrt(s)). On the frame the known input is the
    model's acceleration under the commanded torque; the bias takes what the
    model gets wrong (a frame inertia off by 20 % is ~20 rad/s^2 in the orbit's
    fast phase, the axle friction's error ~2.5 rad/s^2), so ``accel + bias`` is
    the acceleration the encoder shows.

    Examples
    --------
    >>> kf = KalmanBias(0.0, 0.0, 1e-8, 1.0, accel_std=1.0, bias_std=100.0)
    >>> for k in range(1, 400):             # true acceleration 3, the model says 1
    ...     kf.predict(1e-3, accel=1.0)
    ...     kf.update(0.5 * 3.0 * (1e-3 * k) ** 2, 1e-10)
    >>> round(kf.bias, 2), round(kf.velocity, 3)
    (2.0, 1.197)
    """

    __slots__ = ("position", "velocity", "bias", "P", "q", "q_bias")

    def __init__(self, position, velocity, position_var, velocity_var, accel_std, bias_std, bias_var=None):
        self.position = float(position)
        self.velocity = float(velocity)
        self.bias = 0.0
        bias_var = float(bias_std) ** 2 if bias_var is None else float(bias_var)
        self.P = [[float(position_var), 0.0, 0.0], [0.0, float(velocity_var), 0.0], [0.0, 0.0, bias_var]]
        self.q = float(accel_std) ** 2
        self.q_bias = float(bias_std) ** 2

    def predict(self, dt, accel=0.0):
        """Propagate by dt seconds under the known acceleration ``accel`` (plus the bias)."""
        if dt <= 0:
            return
        total = accel + self.bias
        self.position += dt * self.velocity + 0.5 * dt * dt * total
        self.velocity += dt * total
        h = 0.5 * dt * dt
        # F P F^T with F = [[1, dt, h], [0, 1, dt], [0, 0, 1]], written out (the loop's hottest
        # arithmetic): the products with F's ones and zeros dropped, the sums in the order of the
        # plain matrix product, so the result is the same to the last bit.
        P0, P1, P2 = self.P
        a0 = P0[0] + dt * P1[0] + h * P2[0]  # row 0 of F P
        a1 = P0[1] + dt * P1[1] + h * P2[1]
        a2 = P0[2] + dt * P1[2] + h * P2[2]
        b1 = P1[1] + dt * P2[1]  # row 1 of F P (its first entry is not needed)
        b2 = P1[2] + dt * P2[2]
        q, qb = self.q, self.q_bias
        # White acceleration noise q (on position/velocity) and the bias's random walk qb.
        n00 = a0 + dt * a1 + h * a2 + (q * dt**4 / 4 + qb * dt**5 / 20)
        n01 = a1 + dt * a2 + (q * dt**3 / 2 + qb * dt**4 / 8)
        n02 = a2 + qb * dt**3 / 6
        n11 = b1 + dt * b2 + (q * dt * dt + qb * dt**3 / 3)
        n12 = b2 + qb * dt * dt / 2
        n22 = P2[2] + qb * dt
        self.P = [[n00, n01, n02], [n01, n11, n12], [n02, n12, n22]]

    def update(self, measured_position, variance):
        """Correct with a position measurement of the given variance."""
        P = self.P
        S = P[0][0] + variance
        k = (P[0][0] / S, P[1][0] / S, P[2][0] / S)
        residual = measured_position - self.position
        self.position += k[0] * residual
        self.velocity += k[1] * residual
        self.bias += k[2] * residual
        row = P[0]
        self.P = [[P[i][j] - k[i] * row[j] for j in range(3)] for i in range(3)]


@dataclass(frozen=True, slots=True)
class Estimate:
    """The estimated state at a time, and how old the ball information is.

    Attributes
    ----------
    time : float
    theta, phi, theta_d, phi_d : float
    ball_age : float
        Time since the capture of the last camera frame used (s); inf before the first.
    new_frame : bool
        True if this sample brought a new valid camera frame.
    """

    time: float
    theta: float
    phi: float
    theta_d: float
    phi_d: float
    ball_age: float
    new_frame: bool


class StateEstimator:
    """Estimator of ``(theta, phi, theta_d, phi_d)`` from raw rig measurements.

    Parameters
    ----------
    spec : RigSpec
        Encoder resolution and nominal camera latency.
    frame_inertia : float
        Inertia about the axis (kg m^2) for the torque-driven theta prediction;
        None predicts without it.
    camera_accuracy : float
        Position noise of the camera (m).
    ball_radius_guess : float
        Typical distance of the ball from the axis (m), to turn the camera
        noise into an angle.
    theta_accel_std, phi_accel_std : float
        Process noise of the two filters (rad/s^2).
    latency : float, optional
        Camera latency to compensate (s); defaults to ``spec.camera_latency``.
    initial_phi_d : float or callable(phi)
        Prior ball speed (rad/s), e.g. the orbit's when starting on it; a
        callable gets the first measured phi (the orbit's speed there).
    robot : ButterflyRobot, optional
        With a model, both filters predict with the model's accelerations
        under the commanded torque (and the axle friction) instead of the
        rough ``torque / frame_inertia``; this removes most of the filters'
        lag, which matters more to the orbit than noise. The process noise
        then only covers the model error.
    frame_bias_std : float, optional
        With a ``robot``: the frame filter gets a bias state (:class:`KalmanBias`,
        random-walk intensity in rad/s^2 per sqrt(s)) for what the model's frame
        acceleration gets wrong (frame inertia, axle friction, torque gain), and
        phi is propagated by the ball's own row with the frame acceleration so
        estimated, integrated over the accelerations of each loop interval
        since the frame's capture. That row holds no frame inertia or torque:
        on the ntnu2021 twin with ``J_f`` 20 % low the old prediction biased
        ``phi`` across the camera's 9-18 ms latency and the ball slipped within
        1 s (docs/robustness.md). None: the plain model prediction.
    initial_phi_d_std : float
        Standard deviation of the prior ball speed (rad/s). The loop gives 0.2 with the
        orbit's own speed as the prior: with 1.0 the first frames pulled phi_d 0.29 rad/s
        off on a start 3 % off the orbit, and the feedback slipped the ball at 0.03 s.
    """

    def __init__(self, spec, frame_inertia=None, camera_accuracy=1e-4, ball_radius_guess=0.09,
                 theta_accel_std=30.0, phi_accel_std=15.0, latency=None, initial_phi_d=0.0, robot=None,
                 frame_bias_std=None, initial_phi_d_std=1.0):
        self.robot = robot
        self._phi_dd = 0.0
        self.frame_bias_std = None if frame_bias_std is None or robot is None else float(frame_bias_std)
        # With the bias: (start time, phi_dd) of each loop interval, to integrate the ball over the
        # camera's 9-18 ms latency with the accelerations it really had then, not the newest one.
        self._phi_dd_history = deque(maxlen=64)
        self._last = None
        self.resolution = spec.encoder_resolution
        self.latency = spec.camera_latency if latency is None else float(latency)
        self.frame_inertia = frame_inertia
        self.theta_var = self.resolution**2 / 12
        self.phi_var = max((camera_accuracy / ball_radius_guess) ** 2, 1e-10)
        self.theta_accel_std = theta_accel_std
        self.phi_accel_std = phi_accel_std
        self.initial_phi_d = initial_phi_d if callable(initial_phi_d) else float(initial_phi_d)
        self.initial_phi_d_var = float(initial_phi_d_std) ** 2
        self._theta = None
        self._phi = None
        self._time = None
        self._phi_time = None
        self._camera_seq = 0
        self._history_t = deque(maxlen=256)
        self._history_theta = deque(maxlen=256)
        self.frames_used = 0

    def _theta_at(self, t):
        """Encoder angle at an earlier time, linearly interpolated in the history."""
        times, thetas = self._history_t, self._history_theta
        if not times or t >= times[-1]:
            return thetas[-1] if thetas else 0.0
        if t <= times[0]:
            return thetas[0]
        i = bisect_left(times, t)
        t0, t1 = times[i - 1], times[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return thetas[i - 1] + w * (thetas[i] - thetas[i - 1])

    def update(self, m, torque=0.0):
        """Fold in one measurement; ``torque`` is the torque commanded since the previous one.

        Returns
        -------
        Estimate
        """
        t = m.time
        theta_measured = (m.encoder + 0.5) * self.resolution
        if self._theta is None:
            if self.frame_bias_std is not None:
                self._theta = KalmanBias(theta_measured, 0.0, self.theta_var, 1.0, self.theta_accel_std,
                                         self.frame_bias_std)
            else:
                self._theta = KalmanCV(theta_measured, 0.0, self.theta_var, 1.0, self.theta_accel_std)
        elif self.frame_bias_std is not None:
            accel = 0.0
            if self._last is not None:
                theta, phi, theta_d, phi_d = self._last
                # The ball's own row with the frame acceleration the encoder shows (model + bias):
                # no frame inertia, torque or axle friction in it.
                accel, self._phi_dd = self._model_accel(theta, phi, theta_d, phi_d, torque, self._theta.bias)
            self._phi_dd_history.append((self._time, self._phi_dd))
            self._theta.predict(t - self._time, accel)
            self._theta.update(theta_measured, self.theta_var)
        else:
            if self.robot is not None and self._phi is not None:
                age = self._time - self._phi_time
                accel, self._phi_dd = self._model_accel(
                    self._theta.position, self._phi.position + self._phi.velocity * age, self._theta.velocity,
                    self._phi.velocity + self._phi_dd * age, torque)
            else:
                accel = torque / self.frame_inertia if self.frame_inertia else 0.0
            self._theta.predict(t - self._time, accel)
            self._theta.update(theta_measured, self.theta_var)
        self._time = t
        self._history_t.append(t)
        self._history_theta.append(theta_measured)

        new_frame = False
        if m.camera_seq != self._camera_seq:
            self._camera_seq = m.camera_seq
            if m.camera_valid and math.isfinite(m.camera_x) and math.isfinite(m.camera_y):
                capture = m.camera_time - self.latency
                raw = frame_polar_angle(m.camera_x, m.camera_y, self._theta_at(capture))
                if self._phi is None:
                    prior = self.initial_phi_d(raw) if callable(self.initial_phi_d) else self.initial_phi_d
                    self._phi = KalmanCV(raw, prior, self.phi_var, self.initial_phi_d_var, self.phi_accel_std)
                else:
                    if self.frame_bias_std is not None:
                        for dt, a in self._segments(self._phi_time, capture):
                            self._phi.predict(dt, a)
                    else:
                        self._phi.predict(capture - self._phi_time, self._phi_dd)
                    predicted = self._phi.position
                    self._phi.update(predicted + math.remainder(raw - predicted, 2 * math.pi), self.phi_var)
                self._phi_time = capture
                self.frames_used += 1
                new_frame = True
        if self._phi is None:
            return Estimate(t, self._theta.position, math.nan, self._theta.velocity, math.nan, math.inf, new_frame)
        age = t - self._phi_time
        # Latency compensation: the delayed estimate propagated to now.
        if self.frame_bias_std is not None:
            phi, phi_d = self._phi.position, self._phi.velocity
            for dt, a in self._segments(self._phi_time, t):
                phi += dt * (phi_d + 0.5 * dt * a)
                phi_d += dt * a
            self._last = (self._theta.position, phi, self._theta.velocity, phi_d)
        else:
            phi = self._phi.position + (self._phi.velocity + 0.5 * self._phi_dd * age) * age
            phi_d = self._phi.velocity + self._phi_dd * age
        return Estimate(t, self._theta.position, phi, self._theta.velocity, phi_d, age, new_frame)

    def predict(self, estimate, horizon, torque=0.0):
        """The estimate propagated ``horizon`` seconds ahead under a held ``torque``.

        What the controller of a real-time rig needs: the state when its
        command will act (:class:`~butterfly_edu.rig.timing.CommandTiming`),
        not when the measurement was taken. With a ``robot`` the rolling
        model (and its axle friction) gives the accelerations, one model
        evaluation per step of at most :data:`PREDICTION_STEP` (a Taylor
        step: over the rig's 1-2 periods the acceleration barely changes, and
        the loop has no time for more); without one, theta accelerates by
        ``torque / frame_inertia`` and phi keeps its speed.

        Examples
        --------
        >>> from butterfly_edu.rig.base import RigSpec
        >>> estimator = StateEstimator(RigSpec("r", 1e-3, 0.1, 8192, 100.0, 0.01, True), frame_inertia=0.01)
        >>> now = Estimate(1.0, 0.0, 0.5, 2.0, 3.0, 0.01, False)
        >>> later = estimator.predict(now, 0.002, torque=0.01)
        >>> round(later.time, 6), round(later.theta, 6), round(later.theta_d, 6), round(later.phi, 6)
        (1.002, 0.004002, 2.002, 0.506)
        """
        if not horizon > 0 or not math.isfinite(estimate.phi):
            return estimate
        theta, phi, theta_d, phi_d = estimate.theta, estimate.phi, estimate.theta_d, estimate.phi_d
        steps = max(1, math.ceil(horizon / PREDICTION_STEP - 1e-9))
        h = horizon / steps
        bias = self._theta.bias if self.frame_bias_std is not None and self._theta is not None else None
        for _ in range(steps):
            if bias is not None:
                a, b = self._model_accel(theta, phi, theta_d, phi_d, torque, bias)
                a += bias
            elif self.robot is not None:
                a, b = self._model_accel(theta, phi, theta_d, phi_d, torque)
            else:
                a, b = (torque / self.frame_inertia if self.frame_inertia else 0.0), 0.0
            theta += h * theta_d + 0.5 * h * h * a
            phi += h * phi_d + 0.5 * h * h * b
            theta_d += h * a
            phi_d += h * b
        return Estimate(estimate.time + horizon, theta, phi, theta_d, phi_d, estimate.ball_age + horizon,
                        estimate.new_frame)

    def _segments(self, start, end):
        """``(dt, phi_dd)`` pieces covering ``[start, end]``, oldest first, from the loop's phi_dd history.

        Entry ``(begin, value)`` holds from ``begin`` to the next entry's begin (the newest: to now);
        before the oldest entry its value holds.
        """
        pieces = []
        if end <= start:
            return pieces
        history = self._phi_dd_history
        upper = end
        value = self._phi_dd
        for begin, value in reversed(history):
            lower = begin if begin > start else start
            if upper > lower:
                pieces.append((upper - lower, value))
                upper = lower
            if begin <= start:
                break
        if upper > start:
            pieces.append((upper - start, value))
        pieces.reverse()
        return pieces

    def _model_accel(self, theta, phi, theta_d, phi_d, torque, frame_bias=None):
        """``(theta_dd, phi_dd)`` of the rolling model (scalar fast path), with the axle friction.

        With ``frame_bias``, phi_dd comes from the ball's own row, ``M12 theta_dd + M22 phi_dd + c2 + G2 = 0``,
        with ``theta_dd`` the model's plus that bias (the acceleration the encoder shows).
        """
        from ..robot import rolling_terms

        params = self.robot.params
        actuator = params.actuator
        net = torque - actuator.coulomb_friction * max(-1.0, min(1.0, theta_d / 0.01)) - actuator.viscous_friction * theta_d
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi = self.robot.curve.terms_at_phi_scalar(phi)
        M11, M12, M22, c1, c2, G1, G2 = rolling_terms(theta, theta_d, phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                                      s_phi, s_phiphi, params, math.sin, math.cos)
        det = M11 * M22 - M12 * M12
        b1, b2 = net - c1 - G1, -c2 - G2
        theta_dd = (M22 * b1 - M12 * b2) / det
        if frame_bias is not None:
            return theta_dd, (b2 - M12 * (theta_dd + frame_bias)) / M22
        return theta_dd, (M11 * b2 - M12 * b1) / det
