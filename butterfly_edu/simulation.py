"""Simulation of the rolling model under a feedback torque, with contact events.

The integrator works in the edge angle p (no inversion ``phi -> p`` per step)
and reports the measurable state ``x = (theta, phi, theta_d, phi_d)``. The run
stops, with the reason, when the contact is lost (``F_n <= 0``) or when the
ball would slip (``|F_t| >= mu_eff F_n``): past either event the rolling
model no longer describes the ball.

Examples
--------
>>> import butterfly_edu as be
>>> robot = be.ButterflyRobot()
>>> result = simulate(robot, None, (0.0, 0.2, 0.0, 0.0), 1.0)
>>> result.status
'completed'
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from .terms import contact_force_terms

if TYPE_CHECKING:
    from .robot import ButterflyRobot

__all__ = ["simulate", "simulate_sampled", "rolling_right_hand_side", "SimulationResult", "SimulationError"]


class SimulationError(RuntimeError):
    """The controller or the integrator failed; the message says when and where."""


@dataclass
class SimulationResult:
    """A simulated run.

    Attributes
    ----------
    t : ndarray
    theta, phi, theta_d, phi_d : ndarray
        The measurable state at each time.
    torque : ndarray
        The torque applied (after saturation).
    F_n, F_t : ndarray
        Exact contact forces.
    status : str
        ``"completed"``, ``"contact lost"`` or ``"slip"``.
    message : str
    event_time : float or None
    """

    t: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    theta_d: np.ndarray
    phi_d: np.ndarray
    torque: np.ndarray
    F_n: np.ndarray
    F_t: np.ndarray
    status: str
    message: str
    event_time: float | None = None
    p: np.ndarray | None = field(default=None, repr=False)

    @property
    def states(self) -> np.ndarray:
        """``(4, N)`` array ``(theta, phi, theta_d, phi_d)``."""
        return np.array([self.theta, self.phi, self.theta_d, self.phi_d])

    @property
    def q(self) -> np.ndarray:
        return np.array([self.theta, self.phi])

    @property
    def dq(self) -> np.ndarray:
        return np.array([self.theta_d, self.phi_d])


def _controller_function(controller):
    if controller is None:
        return None
    if callable(controller):
        return controller
    value = float(controller)
    return lambda t, x: value


class _RollingSystem:
    """Scalar right-hand side in ``y = (theta, p, theta_d, p_d)``."""

    def __init__(self, robot, controller, torque_limit):
        self.robot = robot
        self.params = robot.params
        self.controller = _controller_function(controller)
        self.torque_limit = torque_limit
        self.mu_eff = robot.params.effective_friction

    def measurable(self, y, geometry):
        theta, p, theta_d, p_d = y
        rho_x, rho_y, tau_x, tau_y, _, s_p = geometry[:6]
        phi = p + math.remainder(math.atan2(rho_x, rho_y) - p, 2 * math.pi)
        # phi_p = s_p (tau x rho... ) = s_p c / |rho|^2 with c = t x rho
        c = tau_x * rho_y - tau_y * rho_x
        phi_d = p_d * s_p * c / (rho_x * rho_x + rho_y * rho_y)
        return theta, phi, theta_d, phi_d

    def torque(self, t, y, geometry):
        if self.controller is None:
            return 0.0
        return self.torque_from(self.controller, t, self.measurable(y, geometry))

    def torque_from(self, controller, t, x):
        try:
            u = float(controller(t, np.array(x)))
        except Exception as error:  # report where the student's controller failed
            raise SimulationError(
                f"controller raised {type(error).__name__} at t = {t:.4f} s, "
                f"x = {np.round(x, 4).tolist()}: {error}"
            ) from error
        if not math.isfinite(u):
            raise SimulationError(f"controller returned {u} at t = {t:.4f} s, x = {np.round(x, 4).tolist()}")
        if self.torque_limit is not None:
            u = min(max(u, -self.torque_limit), self.torque_limit)
        return u

    def evaluate(self, t, y):
        theta, p, theta_d, p_d = y
        geometry = self.robot.curve.terms_at_p_scalar(p)
        u = self.torque(t, y, geometry)
        rhs = self.robot.edge_angle_dynamics(theta, p, theta_d, p_d, u)
        return rhs[0], rhs[1], u, geometry

    def __call__(self, t, y):
        theta_dd, p_dd, _, _ = self.evaluate(t, y)
        return [y[2], y[3], theta_dd, p_dd]

    def forces(self, t, y):
        """Exact forces at state y under the controller's torque."""
        return self.forces_with(t, y, self.torque(t, y, self.robot.curve.terms_at_p_scalar(y[1])))

    def forces_with(self, t, y, u):
        """Exact forces at state y under a given (held) torque u."""
        theta_dd, _, geometry = self.robot.edge_angle_dynamics(y[0], y[1], y[2], y[3], u)
        rho_x, rho_y, tau_x, tau_y, kappa, s_p = geometry[:6]
        return contact_force_terms(
            y[0], y[2], theta_dd, s_p * y[3], rho_x, rho_y, tau_x, tau_y, kappa, self.params, math.sin, math.cos
        )

    def contact_margin(self, t, y):
        return self.forces(t, y)[0]

    def friction_margin(self, t, y):
        F_n, F_t = self.forces(t, y)
        return self.mu_eff * F_n - abs(F_t)


def rolling_right_hand_side(robot: ButterflyRobot, controller: Callable | float | None = None,
                            torque_limit: float | None = None) -> Callable[[float, ArrayLike], list]:
    """The right-hand side ``f(t, y)`` that :func:`simulate` integrates, floats only.

    The state is ``y = (theta, p, theta_d, p_d)`` in the edge angle p (not phi); the
    controller, as in :func:`simulate`, sees the measurable ``x = (theta, phi, theta_d, phi_d)``.

    Examples
    --------
    >>> import butterfly_edu as be
    >>> f = rolling_right_hand_side(be.ButterflyRobot())
    >>> [round(v, 6) for v in f(0.0, [0.0, 0.0, 0.0, 0.0])]   # at rest on the waist: an equilibrium
    [0.0, 0.0, 0.0, 0.0]
    """
    return _RollingSystem(robot, controller, torque_limit)


def simulate(robot: ButterflyRobot, controller: Callable | float | None, initial_state: ArrayLike, t_final: float, *,
             t_eval: ArrayLike | None = None, method: str = "DOP853", rtol: float = 1e-9, atol: float = 1e-11,
             max_step: float = np.inf, torque_limit: float | None = None, stop_on_contact_loss: bool = True,
             stop_on_slip: bool = True) -> SimulationResult:
    """Simulate the rolling model from ``(theta, phi, theta_d, phi_d)``.

    Parameters
    ----------
    robot : ButterflyRobot
    controller : callable ``u(t, x)``, float or None
        Feedback torque (N m); ``x = (theta, phi, theta_d, phi_d)``. None is 0.
    initial_state : sequence of 4 floats
    t_final : float
        End time (s).
    t_eval : array_like, optional
        Output times; by default the integrator's own steps.
    method, rtol, atol, max_step
        Passed to :func:`scipy.integrate.solve_ivp`.
    torque_limit : float, optional
        Saturate the torque to ``+-torque_limit``.
    stop_on_contact_loss, stop_on_slip : bool
        Stop at the event (the default), or run past it (the model is then
        no longer valid; useful for plots only).

    Returns
    -------
    SimulationResult
    """
    state = np.asarray(initial_state, dtype=float)
    if state.shape != (4,) or not np.all(np.isfinite(state)):
        raise ValueError(f"initial_state must be 4 finite numbers (theta, phi, theta_d, phi_d), got {initial_state!r}")
    t_final = float(t_final)
    if not t_final > 0:
        raise ValueError(f"t_final must be > 0, got {t_final}")
    system = _RollingSystem(robot, controller, torque_limit)
    theta0, phi0, theta_d0, phi_d0 = state
    point = robot.curve.at_phi(phi0)
    p0 = float(point.p)
    y0 = [theta0, p0, theta_d0, phi_d0 * float(point.s_phi / point.s_p)]

    events = []
    names = []
    if stop_on_contact_loss:
        events.append(_event(system.contact_margin))
        names.append("contact lost")
    if stop_on_slip:
        events.append(_event(system.friction_margin))
        names.append("slip")

    initial_forces = system.forces(0.0, y0)
    for name, margin in zip(("contact lost", "slip"), (initial_forces[0],
                                                         system.mu_eff * initial_forces[0] - abs(initial_forces[1]))):
        if name in names and margin <= 0:
            return _result(system, np.array([0.0]), np.array(y0)[:, None], name,
                           f"{name} at the initial state (F_n = {initial_forces[0]:.4g} N, F_t = {initial_forces[1]:.4g} N)",
                           0.0)

    solution = solve_ivp(system, (0.0, t_final), y0, method=method, t_eval=t_eval, rtol=rtol, atol=atol,
                         max_step=max_step, events=events or None)
    if solution.status == -1:
        raise SimulationError(f"integration failed: {solution.message}")
    status, message, event_time = "completed", f"ran to t = {t_final:g} s", None
    t, y = solution.t, solution.y
    if solution.status == 1:
        for name, t_events, y_events in zip(names, solution.t_events, solution.y_events):
            if len(t_events):
                event_time = float(t_events[0])
                phi_event = system.measurable(y_events[0], robot.curve.terms_at_p_scalar(y_events[0][1]))[1]
                status = name
                message = f"{name} at t = {event_time:.4f} s, phi = {phi_event:.4f} rad"
                if t.size == 0 or t[-1] < event_time:
                    t = np.append(t, event_time)
                    y = np.column_stack([y, y_events[0]])
                break
    return _result(system, t, y, status, message, event_time)


def _event(function):
    def event(t, y):
        return function(t, y)

    event.terminal = True
    event.direction = -1
    return event


def _result(system, t, y, status, message, event_time):
    samples = t.size
    theta, phi, theta_d, phi_d = (np.empty(samples) for _ in range(4))
    torque, F_n, F_t = np.empty(samples), np.empty(samples), np.empty(samples)
    for i in range(samples):
        yi = y[:, i]
        geometry = system.robot.curve.terms_at_p_scalar(yi[1])
        theta[i], phi[i], theta_d[i], phi_d[i] = system.measurable(yi, geometry)
        torque[i] = system.torque(t[i], yi, geometry)
        F_n[i], F_t[i] = system.forces(t[i], yi)
    return SimulationResult(t, theta, phi, theta_d, phi_d, torque, F_n, F_t, status, message, event_time, p=y[1])


def simulate_sampled(robot: ButterflyRobot, controller: Callable | float | None, initial_state: ArrayLike,
                     duration: float, *, dt: float | None = None, substeps: int = 2, measure: Callable | None = None,
                     torque_limit: float | None = None, stop_on_contact_loss: bool = True, stop_on_slip: bool = True,
                     record_every: int = 1) -> SimulationResult:
    """Sampled-data simulation: the controller runs every ``dt`` with a zero-order hold.

    This is how a digital controller meets the rig (1 kHz by default, the
    preset's control period), and it stays fast when the torque is
    discontinuous (quantized sensors), where an adaptive integrator would
    crawl. The plant is integrated by classical Runge-Kutta with
    ``substeps`` steps per control period; contact and friction are checked
    after every step.

    Parameters
    ----------
    robot : ButterflyRobot
    controller : callable ``u(t, x)`` or None
    initial_state : sequence of 4 floats
        ``(theta, phi, theta_d, phi_d)``.
    duration : float
        Simulated time (s).
    dt : float, optional
        Control period (s); the preset's ``actuator.control_period`` by default.
    measure : callable ``x_measured = measure(t, x)``, optional
        Sensor model and estimator between the plant and the controller.
    record_every : int
        Keep every k-th sample in the result.

    Returns
    -------
    SimulationResult
        ``torque`` is the torque held over the step that starts at ``t``.
    """
    state = np.asarray(initial_state, dtype=float)
    if state.shape != (4,) or not np.all(np.isfinite(state)):
        raise ValueError(f"initial_state must be 4 finite numbers (theta, phi, theta_d, phi_d), got {initial_state!r}")
    dt = float(robot.params.actuator.control_period if dt is None else dt)
    if not dt > 0 or not duration > 0:
        raise ValueError(f"dt and duration must be > 0, got dt = {dt}, duration = {duration}")
    system = _RollingSystem(robot, None, torque_limit)
    law = _controller_function(controller)
    point = robot.curve.at_phi(state[1])
    y = [float(state[0]), float(point.p), float(state[2]), float(state[3] * point.s_phi / point.s_p)]
    steps = int(round(duration / dt))
    h = dt / substeps
    rhs = robot.edge_angle_dynamics
    mu_eff = system.mu_eff
    times, states, torques = [], [], []
    status, message, event_time = "completed", f"ran to t = {steps * dt:g} s", None

    def derivative(y, u):
        theta_dd, p_dd, _ = rhs(y[0], y[1], y[2], y[3], u)
        return (y[2], y[3], theta_dd, p_dd)

    for step in range(steps + 1):
        t = step * dt
        x = system.measurable(y, robot.curve.terms_at_p_scalar(y[1]))
        seen = x if measure is None else measure(t, np.array(x))
        u = 0.0 if law is None else system.torque_from(law, t, seen)
        if step % record_every == 0 or step == steps:
            times.append(t)
            states.append(list(y))
            torques.append(u)
        if step == steps:
            break
        for _ in range(substeps):
            k1 = derivative(y, u)
            k2 = derivative([a + 0.5 * h * b for a, b in zip(y, k1)], u)
            k3 = derivative([a + 0.5 * h * b for a, b in zip(y, k2)], u)
            k4 = derivative([a + h * b for a, b in zip(y, k3)], u)
            y = [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4)]
        F_n, F_t = system.forces_with(t + dt, y, u)
        lost = stop_on_contact_loss and F_n <= 0
        slipped = stop_on_slip and abs(F_t) >= mu_eff * F_n
        if lost or slipped:
            status = "contact lost" if lost else "slip"
            event_time = t + dt
            phi = system.measurable(y, robot.curve.terms_at_p_scalar(y[1]))[1]
            message = f"{status} at t = {event_time:.4f} s, phi = {phi:.4f} rad"
            times.append(event_time)
            states.append(list(y))
            torques.append(u)
            break
    result = _result(system, np.array(times), np.array(states).T, status, message, event_time)
    result.torque = np.array(torques)
    # forces under the held torque, not under a re-evaluated controller
    for i, (yi, ui) in enumerate(zip(states, torques)):
        result.F_n[i], result.F_t[i] = system.forces_with(times[i], yi, ui)
    return result
