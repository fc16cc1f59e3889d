"""The digital twin: the rolling model with motor, friction, sensors, slip and fall.

:class:`SimRig` integrates the rolling model in the edge angle p with a
fixed-step RK4 and a zero-order-hold torque (``substeps`` steps per control
period). The motor clamps the command to the torque limit and passes it
through the first-order current loop (solved exactly within a step); the axle
adds Coulomb and viscous friction (the ``ntnu2021`` values). At the start of
every step the exact contact forces are checked: slip
(``|F_t| >= mu_eff F_n``) or lift-off (``F_n <= 0``) ends the rolling, as on
hardware: the ball falls, the fault flag stays set, the camera sees no ball
any more and the frame spins on alone.

The sensors are the preset's (:mod:`butterfly_edu.rig.sensors`). All
randomness comes from one seeded generator, so a lock-step run is exactly
repeatable.

Lock-step (``realtime=False``, the default): time moves only by
:meth:`SimRig.advance`, as fast as the computer allows. Real time: the model
catches up with the wall clock at every :meth:`~SimRig.read` and
:meth:`~SimRig.write`.

Examples
--------
>>> from butterfly_edu.rig.sim import SimRig
>>> with SimRig("icra2015", initial_state=(0.0, 0.0, 0.0, 0.0), seed=1) as rig:
...     for _ in range(100):
...         _ = rig.write(0.0)
...         rig.advance(rig.spec.control_period)
...     m = rig.read()
>>> m.seq, round(m.time, 6), m.faults
(1, 0.1, 0)
>>> m.camera_valid, abs(m.camera_x) < 1e-3, round(m.camera_y, 3)
(True, True, 0.08)
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..parameters import RobotParameters
from ..robot import ButterflyRobot, contact_force_terms
from .base import Fault, Measurement, Rig, RigError, RigSpec
from .sensors import CameraModel, Encoder

__all__ = ["SimRig", "COULOMB_SMOOTHING", "robot_of"]

#: Frame speed (rad/s) below which Coulomb friction is ramped linearly instead
#: of switching sign, so the fixed-step integrator does not chatter at rest.
COULOMB_SMOOTHING = 0.01


def robot_of(robot):
    """The :class:`ButterflyRobot` of a robot, its parameters or a preset name (what a twin accepts).

    Examples
    --------
    >>> robot_of("ntnu2021").params.name
    'ntnu2021'
    """
    if isinstance(robot, ButterflyRobot):
        return robot
    if isinstance(robot, RobotParameters):
        return ButterflyRobot(robot)
    if isinstance(robot, str):
        return ButterflyRobot.preset(robot)
    raise RigError(f"robot must be a ButterflyRobot, RobotParameters or preset name, got {type(robot).__name__}")


class SimRig(Rig):
    """The digital twin of the butterfly rig.

    Parameters
    ----------
    robot : ButterflyRobot, RobotParameters or str
        Model and preset (sensors and actuator come from its parameters).
    initial_state : sequence of 4 floats
        ``(theta, phi, theta_d, phi_d)`` at t = 0.
    seed : int
        Seed of the noise, latency and drop generator.
    realtime : bool
        Run on the wall clock instead of lock-step.
    substeps : int, optional
        RK4 steps per control period; by default enough for steps <= 0.55 ms.
    noise : bool
        False gives an ideal camera (nominal latency, no noise or drops).

    Attributes
    ----------
    robot : ButterflyRobot
    fall_reason : str or None
        ``"slip"`` or ``"contact lost"`` with time and place, once the ball fell.
    """

    #: The twin knows its true state (the :class:`~butterfly_edu.rig.base.Rig` capability).
    has_true_state = True

    def __init__(self, robot="icra2015", initial_state=(0.0, 0.0, 0.0, 0.0), seed=0, realtime=False,
                 substeps=None, noise=True):
        self.robot = robot_of(robot)
        params = self.robot.params
        sensors, actuator = params.sensors, params.actuator
        rng = np.random.default_rng(seed)
        self.camera = CameraModel(sensors, rng, noise=noise)
        self.encoder = Encoder(sensors.encoder_counts)
        super().__init__(RigSpec(
            name=f"sim:{params.name}", control_period=actuator.control_period, torque_limit=actuator.torque_limit,
            encoder_counts=sensors.encoder_counts, camera_rate=sensors.camera_rate,
            camera_latency=self.camera.nominal_latency, realtime=bool(realtime),
        ))
        if substeps is None:
            substeps = max(1, math.ceil(actuator.control_period / 0.55e-3))
        self.step_size = actuator.control_period / int(substeps)
        self._actuator = actuator
        self._mu_eff = params.effective_friction
        state = np.asarray(initial_state, dtype=float)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise RigError(f"initial_state must be 4 finite numbers (theta, phi, theta_d, phi_d), got {initial_state!r}")
        point = self.robot.curve.at_phi(float(state[1]))
        self._y = [float(state[0]), float(point.p), float(state[2]), float(state[3] * point.s_phi / point.s_p)]
        self._state = None  # the true state in phi, once per step (see state)
        self._current = 0.0
        self._command = 0.0
        self.time = 0.0
        self._seq = 0
        self._faults = 0
        self.ball_on = True
        self.fall_reason = None
        self.fall_time = None
        self._frame = None
        self._wall_start = None
        self._capture_camera()

    # -- truth (for tests and plots) ---------------------------------------------
    @property
    def state(self):
        """True ``(theta, phi, theta_d, phi_d)`` (phi frozen after a fall)."""
        if self._state is None:  # computed once per step: the loop and its watchers ask several times
            theta, p, theta_d, p_d = self._y
            rho_x, rho_y, tau_x, tau_y, _, s_p, _ = self.robot.curve.terms_at_p_scalar(p)
            phi = p + math.remainder(math.atan2(rho_x, rho_y) - p, 2 * math.pi)
            c = tau_x * rho_y - tau_y * rho_x
            self._state = (theta, phi, theta_d, p_d * s_p * c / (rho_x * rho_x + rho_y * rho_y))
        return self._state

    @property
    def commanded_torque(self):
        """The command the drive holds now (N m): the last write, or 0 after a stop or a watchdog trip."""
        return self._command

    @property
    def applied_torque(self):
        """Motor torque now (after the limit and the current loop), N m."""
        return self._current

    def ball_position(self):
        """True ball centre in world coordinates (m)."""
        theta, p = self._y[0], self._y[1]
        rho_x, rho_y = self.robot.curve.terms_at_p_scalar(p)[:2]
        c, s = math.cos(theta), math.sin(theta)
        return c * rho_x - s * rho_y, s * rho_x + c * rho_y

    # -- Rig interface -----------------------------------------------------------
    def open(self):
        super().open()
        if self.spec.realtime:
            self._wall_start = time.perf_counter() - self.time

    def now(self):
        return self.time

    def read(self):
        if self.spec.realtime:
            self._catch_up()
        for frame in self.camera.arrived(self.time):
            self._frame = frame
        frame = self._frame
        self._seq += 1
        if frame is None:
            camera = (0, False, math.nan, math.nan, math.nan)
        else:
            camera = (frame.number, frame.valid, frame.x, frame.y, frame.arrival_time)
        return Measurement(self._seq, self.time, self.encoder.counts(self._y[0]), *camera, self._current,
                           self._faults)

    def _send(self, torque):
        if self.spec.realtime and self._wall_start is not None:
            self._catch_up()
        self._command = torque

    def advance(self, dt):
        """Integrate ``dt`` seconds (lock-step only) under the torque last written."""
        if self.spec.realtime:
            raise RigError("this SimRig runs in real time; it advances with the wall clock, not by advance()")
        steps = max(1, round(dt / self.step_size))
        h = dt / steps
        for _ in range(steps):
            self._step(h)

    def _catch_up(self):
        target = time.perf_counter() - self._wall_start
        h = self.step_size
        while self.time + h <= target:
            self._step(h)

    # -- dynamics ----------------------------------------------------------------
    def _capture_camera(self):
        if self.camera.due(self.time):
            x, y = self.ball_position()
            self.camera.capture(self.time, x, y, valid=self.ball_on)

    def _step(self, h):
        """One RK4 step of length h under the held command, then the sensors."""
        actuator = self._actuator
        u = self._command
        i0 = self._current
        T = actuator.current_loop_time_constant
        coulomb, viscous = actuator.coulomb_friction, actuator.viscous_friction
        J_f = self.robot.params.frame_inertia
        rhs = self.robot.edge_angle_dynamics
        ball_on = self.ball_on

        def motor(offset):
            # Exact first-order current loop under a held command.
            return u + (i0 - u) * math.exp(-offset / T) if T > 0 else u

        # The motor torque at the stages' times (0, h/2, h/2, h): one exponential each, not per call.
        torque_start, torque_half, torque_end = motor(0.0), motor(0.5 * h), motor(h)

        def accel(theta, p, theta_d, p_d, torque):
            ramp = theta_d / COULOMB_SMOOTHING
            sign = 1.0 if ramp > 1.0 else (-1.0 if ramp < -1.0 else ramp)
            net = torque - coulomb * sign - viscous * theta_d
            if ball_on:
                return rhs(theta, p, theta_d, p_d, net)
            return net / J_f, 0.0, None

        theta, p, theta_d, p_d = self._y
        a1, b1, geometry = accel(theta, p, theta_d, p_d, torque_start)
        if ball_on:
            rho_x, rho_y, tau_x, tau_y, kappa, s_p = geometry
            F_n, F_t = contact_force_terms(theta, theta_d, a1, s_p * p_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                           self.robot.params, math.sin, math.cos)
            if F_n <= 0 or abs(F_t) >= self._mu_eff * F_n:
                self._fall("contact lost" if F_n <= 0 else "slip", F_n, F_t)
                self._step(h)
                return
        half = 0.5 * h
        a2, b2, _ = accel(theta + half * theta_d, p + half * p_d, theta_d + half * a1, p_d + half * b1, torque_half)
        a3, b3, _ = accel(theta + half * (theta_d + half * a1), p + half * (p_d + half * b1),
                          theta_d + half * a2, p_d + half * b2, torque_half)
        a4, b4, _ = accel(theta + h * (theta_d + half * a2), p + h * (p_d + half * b2),
                          theta_d + h * a3, p_d + h * b3, torque_end)
        sixth = h / 6.0
        self._y = [
            theta + h * theta_d + h * sixth * (a1 + a2 + a3),
            p + h * p_d + h * sixth * (b1 + b2 + b3),
            theta_d + sixth * (a1 + 2 * a2 + 2 * a3 + a4),
            p_d + sixth * (b1 + 2 * b2 + 2 * b3 + b4),
        ]
        self._state = None
        self._current = torque_end
        self.time += h
        self._capture_camera()

    def _fall(self, reason, F_n, F_t):
        phi = self.state[1]
        self.ball_on = False
        self.fall_time = self.time
        self.fall_reason = (f"{reason} at t = {self.time:.4f} s, phi = {phi:.4f} rad "
                            f"(F_n = {F_n:.4g} N, F_t = {F_t:.4g} N, mu_eff F_n = {self._mu_eff * F_n:.4g} N)")
        self._faults |= int(Fault.SLIP if reason == "slip" else Fault.CONTACT_LOST)
        self._y[3] = 0.0
        self._state = None
