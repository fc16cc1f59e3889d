"""Orbital stabilization of a planned rolling, and an LQR warm-up at an equilibrium.

Transverse coordinates along the orbit (a documented equivalent of the
integral-of-motion choice)::

    xi = phi_d^2 - Y*(phi),   y = theta - Theta(phi),   y_d = theta_d - Theta'(phi) phi_d

All three vanish on the orbit and are periodic in phi; ``xi`` is the
deviation of the integral of motion rescaled by ``E(phi)``. With the
actuated row linearized by partial feedback linearization (``y_dd = v``),
the unactuated row gives, to first order,
``alpha phi_dd + beta phi_d^2 + gamma = -(R_y y + R_yd y_d + R_ydd v)`` and
therefore ``d xi/dt = (2 phi_d / alpha)(-beta xi - R_y y - R_yd y_d - R_ydd v)``:
the linear periodic system ``x_dot = A(tau) x + B(tau) v``. Its periodic
Riccati equation is solved by backward sweeps to convergence, and the
feedback is ``v = -K(phi) x``, ``u = u_pfl(v)``. ``R_ydd = M_21`` exactly; the
other partials come from central differences of the model's residual.

Disturbance rejection (the default design): the state is augmented with
``z = int y dphi`` (``z_dot = phi_d y``), the periodic Riccati equation is
solved for the 4-state system, and the identified axle friction is fed
forward. Axle friction, a wrong frame inertia or a torque offset act on the
actuated row like a (nearly) constant torque; without ``z`` the frame settles
off the constraint, with it ``y`` has zero mean over a turn. The closed loop's
monodromy matrix (:func:`monodromy`) has all its eigenvalues inside the unit
circle; ``tests/test_stabilization.py`` checks that and the rejection of a
constant torque on the model.

Examples
--------
>>> import numpy as np, butterfly_edu as be
>>> from butterfly_edu.planning import periodic_orbit, nearly_level_constraint
>>> robot = be.ButterflyRobot()
>>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.05), mean_speed=1.5)
>>> controller = OrbitalStabilizer.design(robot, orbit, samples=200)
>>> controller.gains.shape       # k_xi, k_y, k_yd and k_z of the integral state
(200, 4)
>>> multipliers = np.linalg.eigvals(monodromy(controller.linearization, controller.gains_tau))
>>> bool(np.all(np.abs(multipliers) < 1))
True
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from .robot import rolling_terms

#: Default bound of the integral state ``|z|`` (rad^2): ~10 turns of a 0.01 rad offset.
DEFAULT_INTEGRAL_LIMIT = 0.5
#: Frame speed (rad/s) below which the friction feedforward ramps linearly instead of switching sign.
FRICTION_SMOOTHING = 0.05

__all__ = [
    "TransverseLinearization",
    "transverse_linearization",
    "periodic_riccati",
    "periodic_lqr_gains",
    "with_integral_of_y",
    "monodromy",
    "default_weights",
    "design_ball_robot",
    "design_orbit",
    "OrbitalStabilizer",
    "equilibrium_lqr",
    "EquilibriumController",
]


@dataclass
class TransverseLinearization:
    """``x_dot = A(tau) x + B(tau) v`` along an orbit, sampled at ``tau`` (s) and ``phi``."""

    tau: np.ndarray
    phi: np.ndarray
    A: np.ndarray  # (N, n, n): n = 3, or 4 with the integral of y
    B: np.ndarray  # (N, n, 1)
    period: float
    phi_d: np.ndarray | None = None  # the orbit's phi_d at the samples

    @property
    def states(self):
        """Number of transverse states: 3 ``(xi, y, y_d)``, or 4 with ``z``, the integral of y over phi."""
        return self.A.shape[1]


def _residual_partials(robot, vhc, phi, phi_d, step=1e-6):
    """``R_y, R_yd, R_ydd`` of the unactuated row at ``y = y_d = y_dd = 0`` along the orbit."""
    Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
    alpha, beta, gamma = robot.alpha_beta_gamma(vhc, phi)
    phi_dd = -(beta * phi_d**2 + gamma) / alpha

    def residual(y, y_d, y_dd):
        q = (Theta + y, phi)
        dq = (Theta_1 * phi_d + y_d, phi_d)
        ddq = (Theta_1 * phi_dd + Theta_2 * phi_d**2 + y_dd, phi_dd)
        return robot.inverse_dynamics(q, dq, ddq)[1]

    partials = []
    for axis in range(3):
        plus = [0.0, 0.0, 0.0]
        minus = [0.0, 0.0, 0.0]
        plus[axis], minus[axis] = step, -step
        partials.append((residual(*plus) - residual(*minus)) / (2 * step))
    return alpha, beta, partials


def transverse_linearization(robot, orbit, samples=400):
    """Linearized transverse dynamics ``A(tau), B(tau)`` on ``samples`` points of one period."""
    tau = np.linspace(0.0, orbit.period, samples, endpoint=False)
    phi = CubicSpline(orbit.time_of_phi, orbit.phi)(tau)
    phi_d = orbit.phi_d_at(phi)
    alpha, beta, (R_y, R_yd, R_ydd) = _residual_partials(robot, orbit.vhc, phi, phi_d)
    scale = 2 * phi_d / alpha
    A = np.zeros((samples, 3, 3))
    A[:, 0, 0] = -scale * beta
    A[:, 0, 1] = -scale * R_y
    A[:, 0, 2] = -scale * R_yd
    A[:, 1, 2] = 1.0
    B = np.zeros((samples, 3, 1))
    B[:, 0, 0] = -scale * R_ydd
    B[:, 2, 0] = 1.0
    return TransverseLinearization(tau, phi, A, B, orbit.period, phi_d)


def with_integral_of_y(linearization):
    """The linearization augmented with ``z = int y dphi``, so ``z_dot = phi_d y`` to first order.

    Integrating over phi instead of time keeps the controller free of a clock: it
    only needs the phi step between two calls. With ``v = -K (xi, y, y_d, z)`` a
    periodic steady state has ``z`` periodic, i.e. ``y`` of zero mean over each
    turn: a constant torque disturbance (axle friction, a wrong frame inertia's
    mean effect) can no longer hold the frame off the constraint.

    Parameters
    ----------
    linearization : TransverseLinearization
        The 3-state one from :func:`transverse_linearization`.

    Returns
    -------
    TransverseLinearization
        4 states ``(xi, y, y_d, z)``.

    Examples
    --------
    >>> import butterfly_edu as be
    >>> from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    >>> robot = be.ButterflyRobot()
    >>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.05), mean_speed=1.5)
    >>> augmented = with_integral_of_y(transverse_linearization(robot, orbit, samples=40))
    >>> augmented.A.shape, augmented.states
    ((40, 4, 4), 4)
    """
    if linearization.states != 3 or linearization.phi_d is None:
        raise ValueError("with_integral_of_y needs the 3-state linearization of transverse_linearization()")
    samples = linearization.tau.size
    A = np.zeros((samples, 4, 4))
    A[:, :3, :3] = linearization.A
    A[:, 3, 1] = linearization.phi_d
    B = np.zeros((samples, 4, 1))
    B[:, :3] = linearization.B
    return TransverseLinearization(linearization.tau, linearization.phi, A, B, linearization.period,
                                   linearization.phi_d)


def _periodic_splines(linearization):
    closed_tau = np.append(linearization.tau, linearization.period)
    A = CubicSpline(closed_tau, np.concatenate([linearization.A, linearization.A[:1]]), bc_type="periodic")
    B = CubicSpline(closed_tau, np.concatenate([linearization.B, linearization.B[:1]]), bc_type="periodic")
    return A, B


def default_weights(states):
    """``Q`` of the design: ``diag(1, 10, 1)`` on ``(xi, y, y_d)``; ``diag(30, 100, 10, 1e4)`` with the integral state.

    A small ``q_z`` leaves the integral mode nearly undamped (Floquet multiplier
    0.96-0.98 per period with ``q_z`` = 0.1-10 on the ntnu2021 reference orbit:
    the integral takes tens of seconds to act, and the Riccati sweeps converge as
    slowly); ``q_z = 1e4`` brings it to about 0.5 per period. The other weights
    of the 4-state design are stiffer than the 3-state ones: on the ntnu2021 twin
    with a 20 % lighter frame the partial feedback linearization's inertia error
    let ``y`` reach 0.065 rad rms and the ball speed up until it slipped after
    7-9 s, even fed the true state; ``q_y = 100, q_yd = 10`` keep the frame on the
    constraint, and ``q_xi = 30`` holds the speed over 60 s runs (with
    ``q_xi = 10``, 3 of 5 light-frame runs slipped at 11-57 s; with 100 one slipped at
    the start). Measured in docs/robustness.md, "Session 5". The 3-state design
    keeps the weights the lectures and assignments start from.
    """
    if states == 4:
        return np.diag([30.0, 100.0, 10.0, 1e4])
    return np.diag([1.0, 10.0, 1.0][:states])


def monodromy(linearization, gains):
    """Monodromy matrix of the closed loop ``x_dot = (A - B K) x`` over one period.

    Its eigenvalues (Floquet multipliers) lie inside the unit circle exactly
    when the linear periodic closed loop is asymptotically stable.

    Parameters
    ----------
    linearization : TransverseLinearization
    gains : array_like, shape (N, n)
        K at the samples of ``linearization`` (periodic spline in between).

    Returns
    -------
    ndarray, shape (n, n)

    Examples
    --------
    >>> import numpy as np
    >>> lin = TransverseLinearization(np.linspace(0, 1, 8, endpoint=False), np.zeros(8),
    ...                               np.tile(-np.eye(3), (8, 1, 1)), np.zeros((8, 3, 1)), 1.0)
    >>> bool(np.allclose(monodromy(lin, np.zeros((8, 3))), np.exp(-1) * np.eye(3)))
    True
    """
    n = linearization.states
    gains = np.asarray(gains, dtype=float)
    A, B = _periodic_splines(linearization)
    closed_tau = np.append(linearization.tau, linearization.period)
    K = CubicSpline(closed_tau, np.concatenate([gains, gains[:1]]), bc_type="periodic")

    def rhs(t, flat):
        closed = A(t) - B(t) @ K(t)[None, :]
        return (closed @ flat.reshape(n, n)).ravel()

    solution = solve_ivp(rhs, (0.0, linearization.period), np.eye(n).ravel(), method="DOP853", rtol=1e-10,
                         atol=1e-12)
    return solution.y[:, -1].reshape(n, n)


def periodic_riccati(linearization, Q=None, R=10.0, tolerance=1e-8, max_sweeps=60):
    """Periodic solution of ``-P_dot = A'P + PA + Q - P B R^-1 B' P``.

    Starts from the frozen-time LQR of the period-averaged system
    (``control.lqr``) and sweeps backwards over the period until ``P(0)``
    stops changing.

    Returns
    -------
    P : ndarray, shape (N, n, n)
        On the linearization's ``tau`` grid (n = 3 or 4 states).
    sweeps : int
    """
    n = linearization.states
    Q = default_weights(n) if Q is None else np.asarray(Q, dtype=float)
    R = float(R)
    tau = linearization.tau
    period = linearization.period
    A, B = _periodic_splines(linearization)
    A_mean, B_mean = linearization.A.mean(axis=0), linearization.B.mean(axis=0)
    try:
        import control  # here: python-control loads matplotlib, which deploying a solution does not need

        _, P_end, _ = control.lqr(A_mean, B_mean, Q, R)
        P_end = np.asarray(P_end, dtype=float)
        if not (np.all(np.isfinite(P_end)) and np.linalg.eigvalsh(0.5 * (P_end + P_end.T)).min() > 0):
            raise ValueError("the frozen-time Riccati solution is not positive definite")
    except Exception:  # noqa: BLE001 - the averaged system may be (nearly) uncontrollable: start from Q
        P_end = Q.copy()

    def rhs(t, p):
        P = p.reshape(n, n)
        At, Bt = A(t), B(t)
        dP = -(At.T @ P + P @ At + Q - P @ Bt @ Bt.T @ P / R)
        return dP.ravel()

    for sweep in range(1, max_sweeps + 1):
        solution = solve_ivp(rhs, (period, 0.0), P_end.ravel(), method="DOP853", rtol=1e-10, atol=1e-12,
                             dense_output=True)
        if (solution.status != 0 or not np.all(np.isfinite(solution.y[:, -1]))) and sweep == 1:
            # A poor frozen-time start (weakly controllable integral state): start again from Q,
            # from which the backward sweep cannot escape.
            P_end = Q.copy()
            solution = solve_ivp(rhs, (period, 0.0), P_end.ravel(), method="DOP853", rtol=1e-10, atol=1e-12,
                                 dense_output=True)
        if solution.status != 0 or not np.all(np.isfinite(solution.y[:, -1])):
            raise ValueError(f"the periodic Riccati sweep {sweep} failed: {solution.message}")
        P_start = solution.y[:, -1].reshape(n, n)
        change = np.max(np.abs(P_start - P_end)) / max(np.max(np.abs(P_start)), 1e-300)
        P_end = 0.5 * (P_start + P_start.T)
        if change < tolerance:
            break
    P = solution.sol(tau).T.reshape(-1, n, n)
    return 0.5 * (P + np.transpose(P, (0, 2, 1))), sweep


def periodic_lqr_gains(linearization, Q=None, R=10.0):
    """``K(tau) = B^T P(tau) / R`` at the samples of ``linearization``, P from :func:`periodic_riccati`.

    Returns
    -------
    gains : ndarray, shape (N, n)
    P : ndarray, shape (N, n, n)
    sweeps : int
    """
    P, sweeps = periodic_riccati(linearization, Q, R)
    return np.einsum("nji,njk->nik", linearization.B, P)[:, 0, :] / R, P, sweeps


def design_ball_robot(robot, ball_inertia_ratio):
    """``robot`` with a ball of inertia ratio ``J_b / (m R^2)`` (``R`` its rolling radius); itself for None.

    The model a controller designed for that ball assumes: :func:`design_orbit` plans on it,
    and the loop's estimator on the lab rig uses it (:meth:`butterfly_edu.solution.Solution.lab_model`).

    Parameters
    ----------
    robot : ButterflyRobot
    ball_inertia_ratio : float or None
        Finite and > 0; None keeps the robot's own ball.

    Returns
    -------
    ButterflyRobot

    Examples
    --------
    >>> import butterfly_edu as be
    >>> robot = be.ButterflyRobot.preset("ntnu2021")
    >>> p = design_ball_robot(robot, 1.6).params
    >>> round(p.ball_inertia / (p.mass * p.rolling_radius**2), 12), design_ball_robot(robot, None) is robot
    (1.6, True)
    """
    from .robot import ButterflyRobot

    if ball_inertia_ratio is None:
        return robot
    ratio = float(ball_inertia_ratio)
    if not (math.isfinite(ratio) and ratio > 0):
        raise ValueError(f"ball_inertia_ratio must be a finite number > 0, got {ball_inertia_ratio!r}")
    params = robot.params
    return ButterflyRobot(params.replace(ball_inertia=ratio * params.mass * params.rolling_radius**2))


def design_orbit(robot, orbit, ball_inertia_ratio):
    """The orbit of ``orbit``'s constraint on ``robot`` with another ball inertia: what a design for that ball tracks.

    Parameters
    ----------
    robot : ButterflyRobot
    orbit : PeriodicOrbit
        Planned on ``robot``; a conservative one keeps its mean speed.
    ball_inertia_ratio : float
        ``J_b / (m R^2)`` of the design ball (``R`` the robot's rolling radius), > 0.

    Returns
    -------
    (ButterflyRobot, PeriodicOrbit)
        The design robot and its orbit.
    """
    from .planning import periodic_orbit

    light = design_ball_robot(robot, ball_inertia_ratio)
    speed = orbit.mean_speed if orbit.conservative else None
    return light, periodic_orbit(light, orbit.vhc, mean_speed=speed, phi_period=orbit.phi_period)


class OrbitalStabilizer:
    """``u = u_pfl(v) + u_friction``, ``v = -K(phi) (xi, y, y_d[, z])``: the orbit's feedback law.

    Build with :meth:`design`. Call as ``controller(t, x)`` with
    ``x = (theta, phi, theta_d, phi_d)``, or :meth:`torque` with the four
    measured values; both are plain-Python fast paths (tables in phi).

    With four gain columns the law has integral action: ``z = int y dphi`` is
    accumulated from one call to the next (trapezoid in the phi step, so the
    law needs no clock), bounded by ``integral_limit`` (anti-windup), and reset
    by :meth:`reset` or by a phi jump larger than :data:`MAX_INTEGRATION_STEP`
    (a new run). ``friction_feedforward = (c, b)`` adds the identified axle
    friction ``c sign(theta_d) + b theta_d`` to the torque.

    Attributes
    ----------
    phi : ndarray
        Uniform grid over one period in phi.
    gains : ndarray, shape (N, 3) or (N, 4)
        K on that grid.
    Theta, Theta_1, Theta_2, Y : ndarray
        The constraint and the orbit's ``phi_d^2`` on the grid.
    torque_limit : float or None
    integral_limit : float or None
        Bound of ``|z|`` (rad^2); None: unbounded.
    friction_feedforward : tuple of float
        ``(coulomb, viscous)`` in N m and N m s.
    integral : float
        The current ``z``.
    """

    #: Largest phi step (rad) between two calls that is integrated; a larger one restarts z.
    MAX_INTEGRATION_STEP = 0.5

    def __init__(self, robot, phi_period, phi, gains, Theta, Theta_1, Theta_2, Y, torque_limit=None,
                 integral_limit=None, friction_feedforward=(0.0, 0.0)):
        self.robot = robot
        self.params = robot.params
        self.phi_period = float(phi_period)
        self.phi = np.asarray(phi, dtype=float)
        self.gains = np.asarray(gains, dtype=float)
        if self.gains.ndim != 2 or self.gains.shape[1] not in (3, 4):
            raise ValueError(f"gains must have 3 columns (k_xi, k_y, k_yd) or 4 (and k_z), got shape {self.gains.shape}")
        self.Theta = np.asarray(Theta, dtype=float)
        self.Theta_1 = np.asarray(Theta_1, dtype=float)
        self.Theta_2 = np.asarray(Theta_2, dtype=float)
        self.Y = np.asarray(Y, dtype=float)
        self.torque_limit = torque_limit
        self.integral_limit = None if integral_limit is None else float(integral_limit)
        coulomb, viscous = (float(v) for v in friction_feedforward)
        self.friction_feedforward = (coulomb, viscous)
        self.has_integral = self.gains.shape[1] == 4
        # The ball the tables were designed for (None: the robot's own); design() and a solution file set it.
        self.design_ball_inertia_ratio = None
        self._step = self.phi[1] - self.phi[0]
        n = self.phi.size
        gains4 = self.gains if self.has_integral else np.column_stack([self.gains, np.zeros(n)])
        # Rows of floats for the plain-Python interpolation in torque().
        self._rows = [
            (float(self.Theta[i] - self.phi[i]), float(self.Theta_1[i]), float(self.Theta_2[i]), float(self.Y[i]),
             *map(float, gains4[i]))
            for i in range(n)
        ]
        self._rows.append(self._rows[0])
        self.reset()

    def reset(self):
        """Forget the integral state (start of a run)."""
        self.integral = 0.0
        self._last_phi = None
        self._last_y = 0.0

    @classmethod
    def design(cls, robot, orbit, Q=None, R=10.0, samples=400, torque_limit="preset", integral=True,
               friction_feedforward=True, integral_limit=DEFAULT_INTEGRAL_LIMIT, ball_inertia_ratio=None):
        """Linearize, solve the periodic Riccati equation and tabulate K on a phi grid.

        Parameters
        ----------
        robot : ButterflyRobot
        orbit : PeriodicOrbit
        Q : array_like, optional
            State weight, 3x3 or (with ``integral``) 4x4; default :func:`default_weights`.
        R : float
        samples : int
        torque_limit : float, None or "preset"
        integral : bool
            Augment the transverse state with ``z = int y dphi`` (:func:`with_integral_of_y`)
            and design the periodic LQR on the 4-state system.
        friction_feedforward : bool
            Add the robot's axle friction (its ``actuator.coulomb_friction`` and
            ``viscous_friction``) to the torque.
        integral_limit : float or None
        ball_inertia_ratio : float, optional
            Design for a ball of this inertia ratio ``J_b / (m R^2)`` instead of the robot's
            (:func:`design_orbit`): the same constraint's orbit on that ball (the same mean speed)
            gives the tables ``Y`` and the gains. The partial feedback linearization keeps
            ``robot``, as a solution file rebuilds it. For a ball whose inertia is uncertain: on
            the 2021 twin, designed for 1.6 (the middle of its 1.2-2.0) the lightest balls held
            where the preset's ball (1.97) lost them (docs/robustness.md, "Session 6"). Kept as
            ``design_ball_inertia_ratio``: a solution file records it, ``rig check`` compares the
            ``Y`` table with that ball's orbit, and the loop's estimator uses that ball.

        Examples
        --------
        >>> import butterfly_edu as be
        >>> from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
        >>> robot = be.ButterflyRobot.preset("ntnu2021")
        >>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.06), mean_speed=2.0)
        >>> light = OrbitalStabilizer.design(robot, orbit, samples=60, integral=False, ball_inertia_ratio=1.6)
        >>> light.robot is robot, bool(light.Y.min() < orbit.Y.min())  # a lighter ball is slower at the waist
        (True, True)
        """
        if ball_inertia_ratio is not None:
            model, orbit = design_orbit(robot, orbit, ball_inertia_ratio)
            linearization = transverse_linearization(model, orbit, samples)
        else:
            linearization = transverse_linearization(robot, orbit, samples)
        if integral:
            linearization = with_integral_of_y(linearization)
        gains_tau, P, sweeps = periodic_lqr_gains(linearization, Q, R)
        actuator = robot.params.actuator
        friction = (actuator.coulomb_friction, actuator.viscous_friction) if friction_feedforward else (0.0, 0.0)
        controller = cls.from_gains(robot, orbit, linearization, gains_tau, torque_limit,
                                    integral_limit=integral_limit if integral else None,
                                    friction_feedforward=friction)
        controller.riccati = P
        controller.sweeps = sweeps
        controller.Q = default_weights(linearization.states) if Q is None else np.asarray(Q, dtype=float)
        controller.R = R
        controller.gains_tau = gains_tau
        controller.design_ball_inertia_ratio = None if ball_inertia_ratio is None else float(ball_inertia_ratio)
        return controller

    @classmethod
    def from_gains(cls, robot, orbit, linearization, gains, torque_limit="preset", integral_limit=None,
                   friction_feedforward=(0.0, 0.0)):
        """The feedback law of gains ``K(tau)`` given at the samples of ``linearization``.

        Parameters
        ----------
        robot : ButterflyRobot
        orbit : PeriodicOrbit
        linearization : TransverseLinearization
            Of ``orbit``; its ``tau``/``phi`` samples are where ``gains`` are given.
        gains : array_like, shape (N, 3) or (N, 4)
            ``K`` in ``v = -K (xi, y, y_d)`` (or ``(xi, y, y_d, z)``) at each sample.
        torque_limit : float, None or "preset"
        integral_limit : float or None
            Bound of ``|z|`` with four gain columns.
        friction_feedforward : (float, float)
            ``(coulomb, viscous)`` axle friction added to the torque.

        Returns
        -------
        OrbitalStabilizer
            With ``K`` re-tabulated on a uniform phi grid (periodic spline).

        Examples
        --------
        >>> import numpy as np, butterfly_edu as be
        >>> from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
        >>> robot = be.ButterflyRobot.preset("icra2015")
        >>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.03), mean_speed=1.5)
        >>> lin = transverse_linearization(robot, orbit, samples=50)
        >>> controller = OrbitalStabilizer.from_gains(robot, orbit, lin, np.tile([0.0, 10.0, 3.0], (50, 1)))
        >>> controller.gains.shape
        (50, 3)
        """
        gains_tau = np.asarray(gains, dtype=float)
        samples = linearization.phi.size
        if gains_tau.ndim != 2 or gains_tau.shape[0] != samples or gains_tau.shape[1] not in (3, 4):
            raise ValueError(f"gains must have shape ({samples}, 3), one row (k_xi, k_y, k_yd) per sample of the "
                             f"linearization (or ({samples}, 4) with k_z of the integral state), got {gains_tau.shape}")
        if not np.all(np.isfinite(gains_tau)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(gains_tau), axis=1))[0])
            raise ValueError(f"gains must be finite; row {bad} (tau = {linearization.tau[bad]:.4f} s) is not")
        phi = np.linspace(0.0, orbit.phi_period, samples, endpoint=False)
        order = np.argsort(linearization.phi)
        closed_phi = np.append(linearization.phi[order], linearization.phi[order][0] + orbit.phi_period)
        closed_K = np.concatenate([gains_tau[order], gains_tau[order][:1]])
        gains = CubicSpline(closed_phi, closed_K, bc_type="periodic")(np.mod(phi - closed_phi[0], orbit.phi_period)
                                                                     + closed_phi[0])
        Theta, Theta_1, Theta_2 = orbit.vhc.derivatives(phi)
        Y = orbit.Y_spline()(phi)
        limit = robot.params.actuator.torque_limit if torque_limit == "preset" else torque_limit
        controller = cls(robot, orbit.phi_period, phi, gains, Theta, Theta_1, Theta_2, Y, limit,
                         integral_limit=integral_limit, friction_feedforward=friction_feedforward)
        controller.linearization = linearization
        return controller

    def _lookup(self, phi):
        turns = math.floor(phi / self.phi_period)
        local = phi - turns * self.phi_period
        position = local / self._step
        index = min(int(position), len(self._rows) - 2)
        weight = position - index
        low, high = self._rows[index], self._rows[index + 1]
        values = [a + weight * (b - a) for a, b in zip(low, high)]
        values[0] += phi  # Theta = phi + periodic part
        return values

    def transverse_state(self, theta, phi, theta_d, phi_d):
        """``(xi, y, y_d)`` of a measured state."""
        Theta, Theta_1, _, Y, *_ = self._lookup(phi)
        return phi_d * phi_d - Y, theta - Theta, theta_d - Theta_1 * phi_d

    def law(self, theta, phi, theta_d, phi_d, z=0.0):
        """Torque (N m) of the feedback law at a state and a given integral ``z``; no state is kept.

        Returns
        -------
        u : float
            After the feedforward and the torque limit.
        y : float
            ``theta - Theta(phi)``, the integrand of ``z``.
        """
        Theta, Theta_1, Theta_2, Y, k_xi, k_y, k_yd, k_z = self._lookup(phi)
        xi = phi_d * phi_d - Y
        y = theta - Theta
        y_d = theta_d - Theta_1 * phi_d
        v = -(k_xi * xi + k_y * y + k_yd * y_d + k_z * z)
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi = self.robot.curve.terms_at_phi_scalar(phi)
        M11, M12, M22, c1, c2, G1, G2 = rolling_terms(theta, theta_d, phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                                      s_phi, s_phiphi, self.params, math.sin, math.cos)
        # y_dd = theta_dd - Theta' phi_dd - Theta'' phi_d^2 is affine in u; solve y_dd = v.
        det = M11 * M22 - M12 * M12
        b2 = -c2 - G2
        b1 = (det * (v + Theta_2 * phi_d * phi_d) + (M12 + Theta_1 * M11) * b2) / (M22 + Theta_1 * M12)
        u = b1 + c1 + G1
        coulomb, viscous = self.friction_feedforward
        if coulomb or viscous:
            # The motor also has to overcome the axle friction (a smooth sign near rest).
            ramp = theta_d / FRICTION_SMOOTHING
            u += coulomb * (1.0 if ramp > 1.0 else (-1.0 if ramp < -1.0 else ramp)) + viscous * theta_d
        if self.torque_limit is not None:
            u = min(max(u, -self.torque_limit), self.torque_limit)
        return u, y

    def torque(self, theta, phi, theta_d, phi_d):
        """Feedback torque (N m) from measured angles and estimated velocities.

        With integral action, ``z`` advances by the trapezoid ``(y + y_prev)/2 (phi - phi_prev)``
        first (a phi jump beyond :attr:`MAX_INTEGRATION_STEP` restarts it from 0).
        """
        if not self.has_integral:
            return self.law(theta, phi, theta_d, phi_d)[0]
        y = theta - self._lookup(phi)[0]
        if self._last_phi is not None:
            step = phi - self._last_phi
            if abs(step) > self.MAX_INTEGRATION_STEP or not math.isfinite(step):
                self.integral = 0.0
            else:
                z = self.integral + 0.5 * (y + self._last_y) * step
                limit = self.integral_limit
                self.integral = z if limit is None else min(max(z, -limit), limit)
        self._last_phi, self._last_y = phi, y
        return self.law(theta, phi, theta_d, phi_d, self.integral)[0]

    def __call__(self, t, x):
        return self.torque(float(x[0]), float(x[1]), float(x[2]), float(x[3]))


# -- warm-up: LQR at an equilibrium ---------------------------------------------
class EquilibriumController:
    """``u = u_eq - K (x - x_eq)`` about an equilibrium of the rolling model."""

    def __init__(self, state, torque, gain, torque_limit=None):
        self.state = np.asarray(state, dtype=float)
        self.torque_eq = float(torque)
        self.gain = np.asarray(gain, dtype=float).ravel()
        self.torque_limit = torque_limit

    def __call__(self, t, x):
        u = self.torque_eq - float(self.gain @ (np.asarray(x, dtype=float) - self.state))
        if self.torque_limit is not None:
            u = min(max(u, -self.torque_limit), self.torque_limit)
        return u


def equilibrium_lqr(robot, phi_eq=0.0, Q=None, R=1e3, torque_limit="preset"):
    """LQR (``control.lqr``) that holds the ball at an equilibrium ``phi_eq``.

    The frame angle is chosen so that the contact tangent is level in the
    world (``theta_eq = -zeta(phi_eq)``), the torque ``u_eq = G_1`` holds it
    there. The linearization ``x_dot = A x + B u`` is taken by central
    differences of :meth:`ButterflyRobot.forward_dynamics`; its
    controllability is checked with ``control.ctrb``.

    Returns
    -------
    EquilibriumController
        With attributes ``A``, ``B``, ``closed_loop_poles``, ``open_loop_poles``.
    """
    from .planning import tangent_angle

    theta_eq = float(-tangent_angle(robot.curve, phi_eq))
    q_eq = np.array([theta_eq, float(phi_eq)])
    u_eq = float(robot.G(q_eq)[0])
    x_eq = np.concatenate([q_eq, [0.0, 0.0]])

    def f(x, u):
        return np.concatenate([x[2:], robot.forward_dynamics(x[:2], x[2:], u)])

    h = 1e-6
    A = np.column_stack([(f(x_eq + h * e, u_eq) - f(x_eq - h * e, u_eq)) / (2 * h) for e in np.eye(4)])
    B = ((f(x_eq, u_eq + h) - f(x_eq, u_eq - h)) / (2 * h))[:, None]
    import control

    rank = np.linalg.matrix_rank(control.ctrb(A, B))
    if rank < 4:
        raise ValueError(f"the linearization at phi = {phi_eq} is not controllable (rank {rank} of 4)")
    Q = np.diag([1.0, 100.0, 0.1, 1.0]) if Q is None else Q
    K, _, poles = control.lqr(A, B, Q, R)
    limit = robot.params.actuator.torque_limit if torque_limit == "preset" else torque_limit
    controller = EquilibriumController(x_eq, u_eq, K, limit)
    controller.A, controller.B = A, B
    controller.closed_loop_poles = poles
    controller.open_loop_poles = np.linalg.eigvals(A)
    return controller
