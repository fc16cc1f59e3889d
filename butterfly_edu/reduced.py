"""Reduced dynamics ``alpha phi_dd + beta phi_d^2 + gamma = 0`` of a servo constraint.

Substituting ``theta = Theta(phi)``, ``theta_d = Theta' phi_d`` and
``theta_dd = Theta' phi_dd + Theta'' phi_d^2`` into the unactuated row of the
rolling model gives (``h = m rho x tau - J_b/R``, ``m_e = m + J_b/R^2``)::

    alpha = s_phi (h Theta' + m_e s_phi)
    beta  = s_phi (h Theta'' - m rho.tau Theta'^2 + m_e s_phiphi)
    gamma = m g s_phi y^T T(Theta) tau

With ``Y = phi_d^2`` the equation is linear, ``dY/dphi = -2 (beta Y + gamma)/alpha``,
so ``I = Y E(phi) + int_{phi0}^{phi} 2 gamma/alpha E`` with
``E = exp(int_{phi0}^{phi} 2 beta/alpha)`` is conserved: the integral of motion.

Examples
--------
>>> import numpy as np, sympy as sp, butterfly_edu as be
>>> robot = be.ButterflyRobot()
>>> x = sp.Symbol("phi")
>>> reduced = robot.reduced_dynamics(be.ServoConstraint.from_expression(x + 0.1 * sp.sin(2 * x), x))
>>> alpha, beta, gamma = reduced.coefficients(np.linspace(0, np.pi, 5))
>>> bool(np.all(alpha > 0))
True
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from .terms import contact_force_terms
from .servo import ServoConstraint, ServoConstraintError

if TYPE_CHECKING:
    from .robot import ButterflyRobot

__all__ = ["alpha_beta_gamma", "ReducedDynamics", "SingularServoConstraintError"]


class SingularServoConstraintError(ServoConstraintError):
    """``alpha`` vanishes: the reduced dynamics are singular there.

    Attributes
    ----------
    locations : numpy.ndarray
        The phi values (rad) where alpha changes sign or vanishes.
    """

    def __init__(self, message, locations):
        super().__init__(message)
        self.locations = np.asarray(locations)


def alpha_beta_gamma(robot: ButterflyRobot, vhc: ServoConstraint,
                     phi: ArrayLike) -> tuple[Any, Any, Any]:  # floats for a float phi, else arrays
    """``alpha, beta, gamma`` of the servo constraint ``vhc`` at phi (arrays).

    Parameters
    ----------
    robot : ButterflyRobot
    vhc : ServoConstraint
    phi : array_like
    """
    if not isinstance(vhc, ServoConstraint):
        raise TypeError(f"vhc must be a ServoConstraint, got {type(vhc).__name__}")
    params = robot.params
    sin: Any
    cos: Any
    Theta: Any
    if np.ndim(phi) == 0:  # scalar fast path (the reduced-dynamics integrator)
        angle = float(np.asarray(phi))
        rho_x, rho_y, tau_x, tau_y, _, s_phi, s_phiphi = robot.curve.terms_at_phi_scalar(angle)
        Theta, Theta_1, Theta_2 = vhc.derivatives_scalar(angle)
        sin, cos = math.sin, math.cos
    else:
        rho_x, rho_y, tau_x, tau_y, _, s_phi, s_phiphi = robot.curve.terms_at_phi(np.asarray(phi, dtype=float))
        Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
        sin, cos = np.sin, np.cos
    m = params.mass
    h = m * (rho_x * tau_y - rho_y * tau_x) - params.ball_inertia / params.rolling_radius
    m_e = m + params.ball_inertia / params.rolling_radius**2
    alpha = s_phi * (h * Theta_1 + m_e * s_phi)
    beta = s_phi * (h * Theta_2 - m * (rho_x * tau_x + rho_y * tau_y) * Theta_1**2 + m_e * s_phiphi)
    gamma = m * params.gravity * s_phi * (sin(Theta) * tau_x + cos(Theta) * tau_y)
    return alpha, beta, gamma


def _sign_change_roots(function, grid):
    """Roots of ``function`` where it changes sign between grid points, refined by bisection."""
    values = function(grid)
    roots = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0):
        low, high, f_low = grid[i], grid[i + 1], values[i]
        for _ in range(60):
            mid = 0.5 * (low + high)
            f_mid = function(mid)
            if np.sign(f_mid) == np.sign(f_low) and f_mid != 0:
                low, f_low = mid, f_mid
            else:
                high = mid
        roots.append(0.5 * (low + high))
    return roots


class ReducedDynamics:
    """The motion generator of one servo constraint on one robot.

    Parameters
    ----------
    robot : ButterflyRobot
    vhc : ServoConstraint
    """

    def __init__(self, robot: ButterflyRobot, vhc: ServoConstraint) -> None:
        self.robot = robot
        self.vhc = vhc

    def coefficients(self, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(alpha, beta, gamma)`` at phi."""
        return alpha_beta_gamma(self.robot, self.vhc, phi)

    def coefficient_functions(self) -> tuple[Callable, Callable, Callable]:
        """Callables ``alpha(phi)``, ``beta(phi)``, ``gamma(phi)`` that share one evaluation per float phi.

        A right-hand side of the reduced dynamics asks for the three at the same phi in turn;
        for a scalar phi they are computed once (arrays are evaluated each time).

        Examples
        --------
        >>> import butterfly_edu as be
        >>> from butterfly_edu.planning import nearly_level_constraint
        >>> robot = be.ButterflyRobot()
        >>> reduced = robot.reduced_dynamics(nearly_level_constraint(robot, 0.05))
        >>> alpha, beta, gamma = reduced.coefficient_functions()
        >>> [float(f(0.3)) for f in (alpha, beta, gamma)] == [float(c) for c in reduced.coefficients(0.3)]
        True
        """
        last: dict = {}

        def coefficient(phi, k):
            if isinstance(phi, float) or np.ndim(phi) == 0:
                phi = float(phi)
                if last.get("phi") != phi:
                    last.update(phi=phi, values=self.coefficients(phi))
                return last["values"][k]
            return self.coefficients(phi)[k]

        return tuple((lambda phi, k=k: coefficient(phi, k)) for k in range(3))  # type: ignore[return-value]

    # -- singularity -------------------------------------------------------
    def alpha_zeros(self, phi_min: float = 0.0, phi_max: float = 2 * np.pi, samples: int = 4096) -> np.ndarray:
        """Phi values in ``[phi_min, phi_max]`` where alpha changes sign (refined by bisection)."""
        zeros = _sign_change_roots(lambda x: self.coefficients(x)[0], np.linspace(phi_min, phi_max, samples))
        return np.unique(np.round(zeros, 12))

    def equilibria(self, phi_min: float = -np.pi, phi_max: float = np.pi, samples: int = 4096) -> list:
        """Rest points ``(phi, 0)`` of the reduced dynamics and their stability.

        Equilibria are the zeros of gamma (with ``phi_d = 0``); one is stable
        (a centre of the conservative reduced system) when ``gamma'/alpha > 0``
        there, and a saddle otherwise.

        Returns
        -------
        list of (float, bool)
            ``(phi, stable)`` pairs, sorted by phi.
        """
        result: list[tuple[float, bool]] = []
        for root in _sign_change_roots(lambda x: self.coefficients(x)[2], np.linspace(phi_min, phi_max, samples)):
            if result and abs(root - result[-1][0]) < 1e-9:
                continue
            h = 1e-6
            slope = (self.coefficients(root + h)[2] - self.coefficients(root - h)[2]) / (2 * h)
            result.append((float(root), bool(slope / self.coefficients(root)[0] > 0)))
        return result

    def check_alpha(self, phi_min: float = 0.0, phi_max: float = 2 * np.pi, samples: int = 4096,
                    relative_margin: float = 0.0) -> float:
        """Raise :class:`SingularServoConstraintError` if alpha vanishes on the range.

        ``relative_margin`` also rejects ``|alpha| < margin * max|alpha|``.
        Returns ``min |alpha|`` otherwise.
        """
        zeros = self.alpha_zeros(phi_min, phi_max, samples)
        if zeros.size:
            shown = ", ".join(f"{z:.4f}" for z in zeros[:6])
            raise SingularServoConstraintError(
                f"alpha(phi) = 0 at phi = {shown} rad for {self.vhc.name}: the reduced dynamics "
                "alpha phi_dd + beta phi_d^2 + gamma = 0 cannot be solved for phi_dd there "
                "(Picard-Lindelof needs alpha != 0)",
                zeros,
            )
        phi = np.linspace(phi_min, phi_max, samples)
        alpha = np.abs(self.coefficients(phi)[0])
        if relative_margin and alpha.min() < relative_margin * alpha.max():
            where = phi[int(np.argmin(alpha))]
            raise SingularServoConstraintError(
                f"|alpha| = {alpha.min():.3g} at phi = {where:.4f} rad is below {relative_margin:g} of its maximum",
                [where],
            )
        return float(alpha.min())

    # -- motion along the constraint ----------------------------------------
    def phi_dd(self, phi: ArrayLike, phi_d: ArrayLike) -> np.ndarray:
        """``phi_dd = -(beta phi_d^2 + gamma) / alpha``."""
        alpha, beta, gamma = self.coefficients(phi)
        return -(beta * np.asarray(phi_d) ** 2 + gamma) / alpha

    def servo_state(self, phi: ArrayLike, phi_d: ArrayLike) -> tuple:
        """``q, dq, ddq`` of the full model when the constraint holds exactly."""
        phi = np.asarray(phi, dtype=float)
        phi_d = np.asarray(phi_d, dtype=float)
        phi, phi_d = np.broadcast_arrays(phi, phi_d)
        Theta, Theta_1, Theta_2 = self.vhc.derivatives(phi)
        phi_dd = self.phi_dd(phi, phi_d)
        q = np.array([Theta, phi])
        dq = np.array([Theta_1 * phi_d, phi_d])
        ddq = np.array([Theta_1 * phi_dd + Theta_2 * phi_d**2, phi_dd])
        return q, dq, ddq

    def servo_torque(self, phi: ArrayLike, phi_d: ArrayLike) -> np.ndarray:
        """Nominal torque u that keeps ``theta = Theta(phi)`` at ``(phi, phi_d)``."""
        q, dq, ddq = self.servo_state(phi, phi_d)
        return self.robot.inverse_dynamics(q, dq, ddq)[0]

    def contact_forces(self, phi: ArrayLike, phi_d: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(F_n, F_t)`` along the constraint at ``(phi, phi_d)``.

        Geometry and coefficients are evaluated on phi's own shape and then
        broadcast against phi_d, so a ``phi[:, None]`` by ``phi_d[None, :]``
        grid costs one geometry evaluation per phi.
        """
        phi = np.asarray(phi, dtype=float)
        phi_d = np.asarray(phi_d, dtype=float)
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, _ = self.robot.curve.terms_at_phi(phi)
        Theta, Theta_1, Theta_2 = self.vhc.derivatives(phi)
        alpha, beta, gamma = self.coefficients(phi)
        phi_dd = -(beta * phi_d**2 + gamma) / alpha
        theta_d = Theta_1 * phi_d
        theta_dd = Theta_1 * phi_dd + Theta_2 * phi_d**2
        return contact_force_terms(Theta, theta_d, theta_dd, s_phi * phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                   self.robot.params)

    def forbidden_regions(self, phi: ArrayLike, phi_d: ArrayLike) -> dict:
        """Masks of the ``(phi, phi_d)`` plane where rolling under the constraint fails.

        Parameters
        ----------
        phi, phi_d : array_like
            Broadcast together; pass ``phi[:, None]`` and ``phi_d[None, :]``
            for a grid (geometry is then evaluated once per phi).

        Returns
        -------
        dict
            ``contact_lost`` (``F_n <= 0``), ``slip`` (``|F_t| >= mu_eff F_n``),
            ``forbidden`` (either), and the forces ``F_n``, ``F_t``.
        """
        F_n, F_t = self.contact_forces(phi, phi_d)
        contact_lost = F_n <= 0
        slip = np.abs(F_t) >= self.robot.params.effective_friction * F_n
        return {"contact_lost": contact_lost, "slip": slip & ~contact_lost, "forbidden": contact_lost | slip,
                "F_n": F_n, "F_t": F_t}

    def integrate(self, phi0: float, phi_d0: float, t_final: float, rtol: float = 1e-10, atol: float = 1e-12,
                  max_step: float = np.inf, t_eval: ArrayLike | None = None,
                  singular_fraction: float = 1e-4) -> Any:
        """Solve the reduced dynamics from ``(phi0, phi_d0)`` over ``[0, t_final]``.

        Stops early, with ``status == 1`` and a message, where ``|alpha|``
        falls below ``singular_fraction`` of its largest value on a turn:
        ``phi_dd`` grows without bound as alpha approaches zero.
        """
        scale = float(np.max(np.abs(self.coefficients(np.linspace(0, 2 * np.pi, 721))[0])))

        def rhs(t, x):
            alpha, beta, gamma = self.coefficients(float(x[0]))
            return [x[1], -(beta * x[1] * x[1] + gamma) / alpha]

        def near_singular(t, x):
            return abs(self.coefficients(float(x[0]))[0]) / scale - singular_fraction

        near_singular.terminal = True  # type: ignore[attr-defined]  # solve_ivp reads event attributes
        solution = solve_ivp(rhs, (0.0, float(t_final)), [float(phi0), float(phi_d0)], method="DOP853",
                             rtol=rtol, atol=atol, max_step=max_step, t_eval=t_eval, events=near_singular)
        if solution.status == 1:
            solution.message = (
                f"alpha = 0 reached: |alpha| fell to {singular_fraction:g} of its maximum at "
                f"phi = {solution.y_events[0][0][0]:.4f} rad, t = {solution.t_events[0][0]:.4f} s"
            )
        return solution

    # -- integral of motion --------------------------------------------------
    def _tables(self, phi_low, phi_high, phi0):
        n = int(max(2001, 600 * (phi_high - phi_low)))
        grid = np.linspace(phi_low, phi_high, n)
        alpha, beta, gamma = self.coefficients(grid)
        if np.any(np.sign(alpha) != np.sign(alpha[0])) or np.any(alpha == 0):
            zeros = self.alpha_zeros(phi_low, phi_high)
            raise SingularServoConstraintError(
                f"alpha vanishes at phi = {np.round(zeros, 4).tolist()} inside [{phi_low:.3f}, {phi_high:.3f}]; "
                "the integral of motion is not defined across it",
                zeros,
            )
        exponent = CubicSpline(grid, 2 * beta / alpha).antiderivative()
        growth = np.exp(exponent(grid) - exponent(phi0))
        source = CubicSpline(grid, 2 * gamma / alpha * growth).antiderivative()
        return exponent, source

    def integral_of_motion(self, phi: ArrayLike, phi_d: ArrayLike, phi0: float = 0.0) -> np.ndarray:
        """``I(phi, phi_d)``, constant along solutions; equals ``phi_d^2`` at ``phi0``."""
        phi = np.asarray(phi, dtype=float)
        phi_d = np.asarray(phi_d, dtype=float)
        low = min(float(np.min(phi)), phi0) - 1e-3
        high = max(float(np.max(phi)), phi0) + 1e-3
        exponent, source = self._tables(low, high, phi0)
        growth = np.exp(exponent(phi) - exponent(phi0))
        return phi_d**2 * growth + (source(phi) - source(phi0))

    def phase_portrait(self, phi: ArrayLike, phi_d: ArrayLike, phi0: float = 0.0) -> np.ndarray:
        """Integral of motion on a grid: its level sets are the phase curves.

        Returns ``I`` with shape ``(len(phi), len(phi_d))``.
        """
        phi = np.asarray(phi, dtype=float)
        phi_d = np.asarray(phi_d, dtype=float)
        return self.integral_of_motion(phi[:, None], phi_d[None, :], phi0)
