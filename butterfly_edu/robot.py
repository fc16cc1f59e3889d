"""The rolling butterfly robot in the measurable coordinates ``q = (theta, phi)``.

With ``w = 0`` (contact) and ``psi = -s/R`` (no slip) imposed, the 4-DOF
lecture model (:mod:`butterfly_edu.lecture_model`) reduces to two degrees of
freedom. Reparametrised by any coordinate x of the ball-centre curve, with
``s_x = ds/dx`` and ``s_xx = d^2 s/dx^2``, its Lagrange equations are::

    M(x) q_dd + C(q, q_d) q_d + G(q) = (u, 0)

    M = [[m |rho|^2 + J_b + J_f,  h s_x],
         [h s_x,                  m_e s_x^2]],   h = m rho x tau - J_b / R,
                                                  m_e = m + J_b / R^2

with C from the Christoffel symbols and ``G = dU/dq``,
``U = m g y^T T(theta) rho``. The exact contact force of the frame on the
ball follows from the ball centre's acceleration (see :meth:`contact_forces`).

Arrays broadcast: ``q`` and ``dq`` have a leading axis of length 2 and any
trailing shape; matrices come back with shape ``(2, 2) + trailing``.

Examples
--------
>>> import numpy as np
>>> import butterfly_edu as be
>>> robot = be.ButterflyRobot()
>>> F_n, F_t = robot.contact_forces((0.0, 0.0), (0.0, 0.0), 0.0)
>>> bool(np.isclose(F_n, robot.params.mass * robot.params.gravity))   # at rest on the waist
True
"""
from __future__ import annotations

import math

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .geometry import BallCurve
from .parameters import RobotParameters, preset
from .terms import contact_force_terms, rolling_terms
from .terms import solve_2x2 as _solve_2x2

if TYPE_CHECKING:  # names in annotations only: reduced imports robot's terms at run time
    from .reduced import ReducedDynamics
    from .servo import ServoConstraint

__all__ = ["ButterflyRobot", "rolling_terms", "contact_force_terms"]  # the terms live in butterfly_edu.terms


#: Points per pass of the force map's kernel: its temporaries (128 kB each) stay in the cache
#: (4096 and 32768 were slower by 15 % and 5 % on the 2-core development machine).
_CHUNK = 16384


def _pair(value, name, what):
    """Split a ``(2, ...)`` state into its two broadcast components, or say what is wrong."""
    if isinstance(value, (tuple, list)) and len(value) == 2:
        first, second = np.broadcast_arrays(np.asarray(value[0], dtype=float), np.asarray(value[1], dtype=float))
    else:
        array = np.asarray(value, dtype=float)
        if array.ndim == 0 or array.shape[0] != 2:
            raise ValueError(f"{name} must have shape (2, ...) holding {what}, got shape {array.shape}")
        first, second = array[0], array[1]
    if not (np.all(np.isfinite(first)) and np.all(np.isfinite(second))):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return first, second


class ButterflyRobot:
    """The ball rolling without slip on the butterfly frame.

    Parameters
    ----------
    params : RobotParameters, optional
        Defaults to the ``icra2015`` preset.

    Attributes
    ----------
    params : RobotParameters
    curve : BallCurve
        The ball-centre curve for the preset's rolling radius.

    Examples
    --------
    >>> robot = ButterflyRobot.preset("ntnu2021")
    >>> robot.M((0.0, 0.3)).shape
    (2, 2)
    """

    def __init__(self, params: RobotParameters | None = None) -> None:
        self.params = preset("icra2015") if params is None else params
        if not isinstance(self.params, RobotParameters):
            raise TypeError(f"params must be RobotParameters, got {type(self.params).__name__}")
        self.curve = BallCurve(self.params.shape, self.params.rolling_radius)

    @classmethod
    def preset(cls, name: str = "icra2015") -> ButterflyRobot:
        """A robot with the named parameter preset (``icra2015`` or ``ntnu2021``)."""
        return cls(preset(name))

    def __repr__(self):
        return f"ButterflyRobot(preset={self.params.name!r})"

    # -- internal ---------------------------------------------------------
    def _terms(self, q, dq=None):
        theta, phi = _pair(q, "q", "(theta, phi)")
        theta_d, phi_d = (0.0, 0.0) if dq is None else _pair(dq, "dq", "(theta_d, phi_d)")
        theta, phi, theta_d, phi_d = np.broadcast_arrays(theta, phi, theta_d, phi_d)
        geometry = self.curve.terms_at_phi(phi)  # (rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi)
        terms = rolling_terms(theta, theta_d, phi_d, *geometry, self.params)
        return (theta, phi, theta_d, phi_d, geometry), terms

    def _accelerations_or_forces(self, theta, phi, theta_d, phi_d, u, forces):
        """``(F_n, F_t)`` if ``forces``, else ``(theta_dd, phi_dd)``, at broadcast states: the kernel
        of the force map."""
        geometry = self.curve.terms_at_phi(phi)
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, _ = geometry
        trig = (np.sin(theta), np.cos(theta))  # once for both term functions
        M11, M12, M22, c1, c2, G1, G2 = rolling_terms(theta, theta_d, phi_d, *geometry, self.params,
                                                      sin_cos_theta=trig)
        theta_dd, phi_dd = _solve_2x2(M11, M12, M22, u - c1 - G1, -c2 - G2)
        if not forces:
            return theta_dd, phi_dd
        return contact_force_terms(theta, theta_d, theta_dd, s_phi * phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                   self.params, sin_cos_theta=trig)

    # -- Lagrange equations ------------------------------------------------
    def M(self, q: ArrayLike) -> np.ndarray:
        """Inertia matrix in ``(theta, phi)``, shape ``(2, 2, ...)``."""
        _, (M11, M12, M22, *_rest) = self._terms(q)
        return np.array([[M11, M12], [M12, M22]])

    def C(self, q: ArrayLike, dq: ArrayLike) -> np.ndarray:
        """Coriolis/centrifugal matrix from the Christoffel symbols, ``C(q, dq) dq``-ready."""
        (theta, phi, theta_d, phi_d, geometry), _ = self._terms(q, dq)
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi = geometry
        rho_dot_tau = rho_x * tau_x + rho_y * tau_y
        p = self.params
        a = p.mass * s_phi * rho_dot_tau
        h = p.mass * (rho_x * tau_y - rho_y * tau_x) - p.ball_inertia / p.rolling_radius
        m_e = p.mass + p.ball_inertia / p.rolling_radius**2
        C12 = a * theta_d + (-p.mass * kappa * rho_dot_tau * s_phi**2 + h * s_phiphi) * phi_d
        return np.array([[a * phi_d, C12], [-a * theta_d, m_e * s_phi * s_phiphi * phi_d]])

    def G(self, q: ArrayLike) -> np.ndarray:
        """Gravity vector ``dU/dq``, shape ``(2, ...)``."""
        _, (*_rest, G1, G2) = self._terms(q)
        return np.array([G1, G2])

    def forward_dynamics(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike) -> np.ndarray:
        """Accelerations ``(theta_dd, phi_dd)`` under the frame torque u (N m)."""
        theta_dd, phi_dd = self._state_map(q, dq, u, forces=False)
        return np.array([theta_dd, phi_dd])

    def inverse_dynamics(self, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Torque u and residual of the unactuated row for given accelerations.

        Returns
        -------
        u, residual : arrays
            ``residual`` is zero iff ``ddq`` is reachable (the second row of
            the Lagrange equations holds).
        """
        _, (M11, M12, M22, c1, c2, G1, G2) = self._terms(q, dq)
        theta_dd, phi_dd = _pair(ddq, "ddq", "(theta_dd, phi_dd)")
        return M11 * theta_dd + M12 * phi_dd + c1 + G1, M12 * theta_dd + M22 * phi_dd + c2 + G2

    # -- energy and kinematics ------------------------------------------------
    def kinetic_energy(self, q: ArrayLike, dq: ArrayLike) -> np.ndarray:
        """``K = 1/2 dq^T M dq`` (the slides drop the 1/2, erratum 1)."""
        (theta, phi, theta_d, phi_d, _), (M11, M12, M22, *_r) = self._terms(q, dq)
        return 0.5 * (M11 * theta_d**2 + 2 * M12 * theta_d * phi_d + M22 * phi_d**2)

    def potential_energy(self, q: ArrayLike) -> np.ndarray:
        """``U = m g y^T T(theta) rho(phi)``, zero at the axis height."""
        return self.params.mass * self.params.gravity * self.ball_position(q)[1]

    def energy(self, q: ArrayLike, dq: ArrayLike) -> np.ndarray:
        """Total mechanical energy ``K + U`` (J)."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)

    def ball_position(self, q: ArrayLike) -> np.ndarray:
        """Ball centre ``T(theta) rho(phi)`` in world coordinates, shape ``(2, ...)``."""
        theta, phi = _pair(q, "q", "(theta, phi)")
        rho = self.curve.rho_at_p(self.curve.p_from_phi(phi))
        c, s = np.cos(theta), np.sin(theta)
        return np.array([c * rho[0] - s * rho[1], s * rho[0] + c * rho[1]])

    def ball_angle(self, q: ArrayLike) -> np.ndarray:
        """Absolute spin angle of the ball, ``theta + psi`` with ``psi = -s/R`` (0 at phi = 0)."""
        theta, phi = _pair(q, "q", "(theta, phi)")
        return theta - self.curve.s_from_phi(phi) / self.params.rolling_radius

    # -- contact forces ------------------------------------------------------
    def contact_forces(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Exact normal and tangential force of the frame on the ball (N).

        ``F_n > 0`` when the frame pushes the ball outwards; ``F_t`` is along
        increasing phi. Both come from the true ``theta_dd`` under torque u.
        """
        return self._state_map(q, dq, u, forces=True)

    def _state_map(self, q, dq, u, forces):
        """:meth:`_accelerations_or_forces` over any broadcast shape, in cache-sized chunks.

        A 500 x 500 grid runs through the kernel 16384 points at a time: its thirty-odd
        temporaries then stay in the cache instead of streaming 2 MB arrays through memory.
        """
        theta, phi = _pair(q, "q", "(theta, phi)")
        theta_d, phi_d = _pair(dq, "dq", "(theta_d, phi_d)")
        inputs = (theta, phi, theta_d, phi_d, np.asarray(u, dtype=float))
        shape = np.broadcast_shapes(*(value.shape for value in inputs))
        size = math.prod(shape)
        if size <= _CHUNK:
            return self._accelerations_or_forces(*np.broadcast_arrays(*inputs), forces)
        flat = [value if value.ndim == 0 else np.broadcast_to(value, shape).ravel() for value in inputs]
        outputs = (np.empty(size), np.empty(size))
        for start in range(0, size, _CHUNK):
            part = slice(start, start + _CHUNK)
            results = self._accelerations_or_forces(*(value if value.ndim == 0 else value[part] for value in flat),
                                                    forces)
            for output, result in zip(outputs, results):
                output[part] = result
        return tuple(output.reshape(shape) for output in outputs)

    def contact_forces_approx(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """APPROXIMATION of the slides: ``theta_dd ~ u / J_f`` (heavy frame).

        Only valid when the frame inertia dominates; use :meth:`contact_forces`
        for exact values.
        """
        theta, phi = _pair(q, "q", "(theta, phi)")
        theta_d, phi_d = _pair(dq, "dq", "(theta_d, phi_d)")
        theta_dd = np.asarray(u, dtype=float) / self.params.frame_inertia
        return self._forces(theta, theta_d, theta_dd, phi_d, self.curve.terms_at_phi(phi))

    def contact_forces_from_acceleration(self, q: ArrayLike, dq: ArrayLike,
                                         theta_dd: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(F_n, F_t)`` for a known frame acceleration (e.g. along a servo constraint)."""
        theta, phi = _pair(q, "q", "(theta, phi)")
        theta_d, phi_d = _pair(dq, "dq", "(theta_d, phi_d)")
        return self._forces(theta, theta_d, np.asarray(theta_dd, dtype=float), phi_d, self.curve.terms_at_phi(phi))

    def _forces(self, theta, theta_d, theta_dd, phi_d, geometry):
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, _ = geometry
        return contact_force_terms(theta, theta_d, theta_dd, s_phi * phi_d, rho_x, rho_y, tau_x, tau_y, kappa,
                                   self.params)

    def friction_usage(self, F_n: ArrayLike, F_t: ArrayLike) -> np.ndarray:
        """``|F_t| / (mu_eff F_n)``: below 1 means no slip (inf where ``F_n <= 0``)."""
        F_n = np.asarray(F_n, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            usage = np.abs(F_t) / (self.params.effective_friction * F_n)
        return np.where(F_n > 0, usage, np.inf)

    def is_feasible(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike) -> np.ndarray:
        """True where rolling holds: ``F_n > 0`` and ``|F_t| < mu_eff F_n``."""
        F_n, F_t = self.contact_forces(q, dq, u)
        return (F_n > 0) & (np.abs(F_t) < self.params.effective_friction * F_n)

    # -- servo constraints ---------------------------------------------------
    def alpha_beta_gamma(self, vhc: ServoConstraint, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coefficients of ``alpha phi_dd + beta phi_d^2 + gamma = 0`` for ``theta = Theta(phi)``."""
        from .reduced import alpha_beta_gamma

        return alpha_beta_gamma(self, vhc, phi)

    def reduced_dynamics(self, vhc: ServoConstraint) -> ReducedDynamics:
        """The :class:`~butterfly_edu.reduced.ReducedDynamics` of a servo constraint."""
        from .reduced import ReducedDynamics

        return ReducedDynamics(self, vhc)

    # -- fast scalar path for the simulator (edge angle p as coordinate) -----
    def edge_angle_dynamics(self, theta: float, p: float, theta_d: float, p_d: float,
                            u: float) -> tuple[float, float, tuple]:
        """Accelerations in the edge angle p, floats only: the simulators' fast path.

        The edge angle p (not the ball angle phi) is the coordinate, so no
        phi-to-p inversion is needed per step.

        Returns
        -------
        (theta_dd, p_dd, geometry)
            ``geometry`` is ``(rho_x, rho_y, tau_x, tau_y, kappa, s_p)`` at p, for the contact forces.

        Examples
        --------
        >>> robot = ButterflyRobot.preset("icra2015")
        >>> point = robot.curve.at_phi(0.3)
        >>> p, p_d = float(point.p), 1.0 * float(point.s_phi / point.s_p)
        >>> theta_dd, p_dd, _ = robot.edge_angle_dynamics(0.1, p, 0.5, p_d, 0.01)
        >>> bool(np.isclose(theta_dd, robot.forward_dynamics([0.1, 0.3], [0.5, 1.0], 0.01)[0]))
        True
        """
        rho_x, rho_y, tau_x, tau_y, kappa, s_p, s_pp = self.curve.terms_at_p_scalar(p)
        M11, M12, M22, c1, c2, G1, G2 = rolling_terms(
            theta, theta_d, p_d, rho_x, rho_y, tau_x, tau_y, kappa, s_p, s_pp, self.params, math.sin, math.cos
        )
        theta_dd, p_dd = _solve_2x2(M11, M12, M22, u - c1 - G1, -c2 - G2)
        return theta_dd, p_dd, (rho_x, rho_y, tau_x, tau_y, kappa, s_p)
