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

Examples
--------
>>> import butterfly_edu as be
>>> from butterfly_edu.planning import periodic_orbit, nearly_level_constraint
>>> robot = be.ButterflyRobot()
>>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.05), mean_speed=1.5)
>>> controller = OrbitalStabilizer.design(robot, orbit, samples=200)
>>> controller.gains.shape
(200, 3)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from .robot import rolling_terms

__all__ = [
    "TransverseLinearization",
    "transverse_linearization",
    "periodic_riccati",
    "periodic_lqr_gains",
    "OrbitalStabilizer",
    "equilibrium_lqr",
    "EquilibriumController",
]


@dataclass
class TransverseLinearization:
    """``x_dot = A(tau) x + B(tau) v`` along an orbit, sampled at ``tau`` (s) and ``phi``."""

    tau: np.ndarray
    phi: np.ndarray
    A: np.ndarray  # (N, 3, 3)
    B: np.ndarray  # (N, 3, 1)
    period: float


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
    return TransverseLinearization(tau, phi, A, B, orbit.period)


def periodic_riccati(linearization, Q=None, R=10.0, tolerance=1e-8, max_sweeps=60):
    """Periodic solution of ``-P_dot = A'P + PA + Q - P B R^-1 B' P``.

    Starts from the frozen-time LQR of the period-averaged system
    (``control.lqr``) and sweeps backwards over the period until ``P(0)``
    stops changing.

    Returns
    -------
    P : ndarray, shape (N, 3, 3)
        On the linearization's ``tau`` grid.
    sweeps : int
    """
    Q = np.diag([1.0, 10.0, 1.0]) if Q is None else np.asarray(Q, dtype=float)
    R = float(R)
    tau = linearization.tau
    period = linearization.period
    closed_tau = np.append(tau, period)
    A = CubicSpline(closed_tau, np.concatenate([linearization.A, linearization.A[:1]]), bc_type="periodic")
    B = CubicSpline(closed_tau, np.concatenate([linearization.B, linearization.B[:1]]), bc_type="periodic")
    A_mean, B_mean = linearization.A.mean(axis=0), linearization.B.mean(axis=0)
    try:
        import control  # here: python-control loads matplotlib, which deploying a solution does not need

        _, P_end, _ = control.lqr(A_mean, B_mean, Q, R)
    except Exception:  # the averaged system may be uncontrollable: start from Q
        P_end = Q.copy()

    def rhs(t, p):
        P = p.reshape(3, 3)
        At, Bt = A(t), B(t)
        dP = -(At.T @ P + P @ At + Q - P @ Bt @ Bt.T @ P / R)
        return dP.ravel()

    for sweep in range(1, max_sweeps + 1):
        solution = solve_ivp(rhs, (period, 0.0), P_end.ravel(), method="DOP853", rtol=1e-10, atol=1e-12,
                             dense_output=True)
        P_start = solution.y[:, -1].reshape(3, 3)
        change = np.max(np.abs(P_start - P_end)) / max(np.max(np.abs(P_start)), 1e-300)
        P_end = 0.5 * (P_start + P_start.T)
        if change < tolerance:
            break
    P = solution.sol(tau).T.reshape(-1, 3, 3)
    return 0.5 * (P + np.transpose(P, (0, 2, 1))), sweep


def periodic_lqr_gains(linearization, Q=None, R=10.0):
    """``K(tau) = B^T P(tau) / R`` at the samples of ``linearization``, P from :func:`periodic_riccati`.

    Returns
    -------
    gains : ndarray, shape (N, 3)
    P : ndarray, shape (N, 3, 3)
    sweeps : int
    """
    P, sweeps = periodic_riccati(linearization, Q, R)
    return np.einsum("nji,njk->nik", linearization.B, P)[:, 0, :] / R, P, sweeps


class OrbitalStabilizer:
    """``u = u_pfl(v)``, ``v = -K(phi) (xi, y, y_d)``: the orbit's feedback law.

    Build with :meth:`design`. Call as ``controller(t, x)`` with
    ``x = (theta, phi, theta_d, phi_d)``, or :meth:`torque` with the four
    measured values; both are plain-Python fast paths (tables in phi).

    Attributes
    ----------
    phi : ndarray
        Uniform grid over one period in phi.
    gains : ndarray, shape (N, 3)
        K on that grid.
    Theta, Theta_1, Theta_2, Y : ndarray
        The constraint and the orbit's ``phi_d^2`` on the grid.
    torque_limit : float or None
    """

    def __init__(self, robot, phi_period, phi, gains, Theta, Theta_1, Theta_2, Y, torque_limit=None):
        self.robot = robot
        self.params = robot.params
        self.phi_period = float(phi_period)
        self.phi = np.asarray(phi, dtype=float)
        self.gains = np.asarray(gains, dtype=float)
        self.Theta = np.asarray(Theta, dtype=float)
        self.Theta_1 = np.asarray(Theta_1, dtype=float)
        self.Theta_2 = np.asarray(Theta_2, dtype=float)
        self.Y = np.asarray(Y, dtype=float)
        self.torque_limit = torque_limit
        self._step = self.phi[1] - self.phi[0]
        n = self.phi.size
        # Rows of floats for the plain-Python interpolation in torque().
        self._rows = [
            (float(self.Theta[i] - self.phi[i]), float(self.Theta_1[i]), float(self.Theta_2[i]), float(self.Y[i]),
             *map(float, self.gains[i]))
            for i in range(n)
        ]
        self._rows.append(self._rows[0])

    @classmethod
    def design(cls, robot, orbit, Q=None, R=10.0, samples=400, torque_limit="preset"):
        """Linearize, solve the periodic Riccati equation and tabulate K on a phi grid."""
        linearization = transverse_linearization(robot, orbit, samples)
        gains_tau, P, sweeps = periodic_lqr_gains(linearization, Q, R)
        controller = cls.from_gains(robot, orbit, linearization, gains_tau, torque_limit)
        controller.riccati = P
        controller.sweeps = sweeps
        controller.Q = np.diag([1.0, 10.0, 1.0]) if Q is None else np.asarray(Q, dtype=float)
        controller.R = R
        return controller

    @classmethod
    def from_gains(cls, robot, orbit, linearization, gains, torque_limit="preset"):
        """The feedback law of gains ``K(tau)`` given at the samples of ``linearization``.

        Parameters
        ----------
        robot : ButterflyRobot
        orbit : PeriodicOrbit
        linearization : TransverseLinearization
            Of ``orbit``; its ``tau``/``phi`` samples are where ``gains`` are given.
        gains : array_like, shape (N, 3)
            ``K`` in ``v = -K (xi, y, y_d)`` at each sample.
        torque_limit : float, None or "preset"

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
        if gains_tau.shape != (samples, 3):
            raise ValueError(f"gains must have shape ({samples}, 3), one row (k_xi, k_y, k_yd) per sample of the "
                             f"linearization, got {gains_tau.shape}")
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
        controller = cls(robot, orbit.phi_period, phi, gains, Theta, Theta_1, Theta_2, Y, limit)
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

    def torque(self, theta, phi, theta_d, phi_d):
        """Feedback torque (N m) from measured angles and estimated velocities."""
        Theta, Theta_1, Theta_2, Y, k_xi, k_y, k_yd = self._lookup(phi)
        xi = phi_d * phi_d - Y
        y = theta - Theta
        y_d = theta_d - Theta_1 * phi_d
        v = -(k_xi * xi + k_y * y + k_yd * y_d)
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi = self.robot.curve.terms_at_phi_scalar(phi)
        M11, M12, M22, c1, c2, G1, G2 = rolling_terms(theta, theta_d, phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                                      s_phi, s_phiphi, self.params, math.sin, math.cos)
        # y_dd = theta_dd - Theta' phi_dd - Theta'' phi_d^2 is affine in u; solve y_dd = v.
        det = M11 * M22 - M12 * M12
        b2 = -c2 - G2
        b1 = (det * (v + Theta_2 * phi_d * phi_d) + (M12 + Theta_1 * M11) * b2) / (M22 + Theta_1 * M12)
        u = b1 + c1 + G1
        if self.torque_limit is not None:
            u = min(max(u, -self.torque_limit), self.torque_limit)
        return u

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
