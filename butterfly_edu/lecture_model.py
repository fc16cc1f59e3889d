"""The lecture's 4-DOF model in ``q = (theta, s, w, psi)`` and its constraints.

Numeric counterpart of :func:`butterfly_edu.symbolic.lecture_model`, written
out by hand in Frenet terms (``rho_t = rho . tau``, ``rho_n = rho . n``, n
outward, w along n)::

    M = [[m(rho_t^2 + (rho_n + w)^2) + J_b + J_f, -m(rho_n + w)(1 + kappa w), m rho_t, J_b],
         [-m(rho_n + w)(1 + kappa w),              m(1 + kappa w)^2,          0,       0  ],
         [m rho_t,                                 0,                         m,       0  ],
         [J_b,                                     0,                         0,       J_b]]

C comes from the Christoffel symbols of the analytic ``dM/ds`` and ``dM/dw``.
The constrained models are Lagrange equations of the first kind: contact
``w = 0`` with multiplier ``F_n`` and no slip ``psi + s/R = 0`` with
multiplier ``R F_t``.

Examples
--------
>>> import numpy as np, butterfly_edu as be
>>> from butterfly_edu.lecture_model import LectureModel
>>> model = LectureModel(be.ButterflyRobot())
>>> q = np.array([0.0, 0.0, 0.0, 0.0]); dq = np.zeros(4)
>>> accel, forces = model.constrained_dynamics(q, dq, 0.0)
>>> bool(np.isclose(forces["F_n"], 3e-3 * 9.81))
True
"""
from __future__ import annotations

import numpy as np

__all__ = ["LectureModel", "CONSTRAINTS"]

#: Constraint rows ``A`` of ``A q_dd = 0`` (both are linear in q, so ``A_dot = 0``).
CONSTRAINTS = ("contact", "no_slip")


def _quad(q, name, size=4):
    array = np.asarray(q, dtype=float)
    if array.ndim == 0 or array.shape[0] != size:
        raise ValueError(f"{name} must have shape ({size}, ...) for (theta, s, w, psi), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


class LectureModel:
    """The free and constrained models of the lecture, numerically.

    Parameters
    ----------
    robot : ButterflyRobot
        Supplies parameters and the ball-centre curve.
    """

    def __init__(self, robot):
        self.robot = robot
        self.params = robot.params

    def _frenet(self, s):
        point = self.robot.curve.at_s(s)
        rho_t = point.rho_dot_tangent
        rho_n = point.rho_dot_normal
        return point, rho_t, rho_n, point.curvature, point.curvature_ds

    def M(self, q):
        """Inertia matrix, shape ``(4, 4) + trailing``."""
        theta, s, w, psi = _quad(q, "q")
        return self._M_and_derivatives(s, w)[0]

    def _M_and_derivatives(self, s, w):
        p = self.params
        m, J_b, J_f = p.mass, p.ball_inertia, p.frame_inertia
        point, rho_t, rho_n, kappa, kappa_s = self._frenet(s)
        zero = np.zeros_like(rho_t)
        one = np.ones_like(rho_t)
        stretch = 1 + kappa * w
        off = rho_n + w
        M = np.array([
            [m * (rho_t**2 + off**2) + J_b + J_f, -m * off * stretch, m * rho_t, J_b * one],
            [-m * off * stretch, m * stretch**2, zero, zero],
            [m * rho_t, zero, m * one, zero],
            [J_b * one, zero, zero, J_b * one],
        ])
        dM_ds = np.array([
            [2 * m * rho_t * stretch, -m * (kappa * rho_t * stretch + off * kappa_s * w), m * (1 - kappa * rho_n), zero],
            [-m * (kappa * rho_t * stretch + off * kappa_s * w), 2 * m * stretch * kappa_s * w, zero, zero],
            [m * (1 - kappa * rho_n), zero, zero, zero],
            [zero, zero, zero, zero],
        ])
        dM_dw = np.array([
            [2 * m * off, -m * (stretch + off * kappa), zero, zero],
            [-m * (stretch + off * kappa), 2 * m * stretch * kappa, zero, zero],
            [zero, zero, zero, zero],
            [zero, zero, zero, zero],
        ])
        return M, dM_ds, dM_dw, point, rho_t, rho_n, kappa

    def C(self, q, dq):
        """Christoffel matrix, so that the Coriolis term is ``C dq``."""
        theta, s, w, psi = _quad(q, "q")
        dq = _quad(dq, "dq")
        M, dM_ds, dM_dw, *_ = self._M_and_derivatives(s, w)
        zero = np.zeros_like(M)
        dM = np.stack([zero, dM_ds, dM_dw, zero])  # dM[i] = dM / dq_i
        # C_kj = 1/2 sum_i (dM_i[k,j] + dM_j[k,i] - dM_k[i,j]) dq_i
        term_1 = np.einsum("ikj...,i...->kj...", dM, dq)
        term_2 = np.einsum("jki...,i...->kj...", dM, dq)
        term_3 = np.einsum("kij...,i...->kj...", dM, dq)
        return 0.5 * (term_1 + term_2 - term_3)

    def G(self, q):
        """Gravity vector ``dU/dq``, shape ``(4,) + trailing``."""
        theta, s, w, psi = _quad(q, "q")
        p = self.params
        point, rho_t, rho_n, kappa, _ = self._frenet(s)
        tau = point.tangent
        sin_t, cos_t = np.sin(theta), np.cos(theta)
        up_tangent = sin_t * tau[0] + cos_t * tau[1]  # y^T T tau = sin(theta + zeta)
        up_normal = cos_t * tau[0] - sin_t * tau[1]  # y^T T n = cos(theta + zeta)
        mg = p.mass * p.gravity
        return np.array([
            mg * (rho_t * up_normal - (rho_n + w) * up_tangent),
            mg * (1 + kappa * w) * up_tangent,
            mg * up_normal,
            np.zeros_like(rho_t),
        ])

    def ball_position(self, q):
        """``T(theta)(rho(s) + n(s) w)`` in world coordinates."""
        theta, s, w, psi = _quad(q, "q")
        point = self.robot.curve.at_s(s)
        local = point.rho + point.normal * w
        c, si = np.cos(theta), np.sin(theta)
        return np.array([c * local[0] - si * local[1], si * local[0] + c * local[1]])

    def energy(self, q, dq):
        """``1/2 dq^T M dq + U``."""
        q = _quad(q, "q")
        dq = _quad(dq, "dq")
        M = self.M(q)
        kinetic = 0.5 * np.einsum("i...,ij...,j...->...", dq, M, dq)
        return kinetic + self.params.mass * self.params.gravity * self.ball_position(q)[1]

    def free_dynamics(self, q, dq, u):
        """``q_dd`` with no constraint (ball off the frame, spinning freely)."""
        accelerations, _ = self.constrained_dynamics(q, dq, u, constraints=())
        return accelerations

    def constrained_dynamics(self, q, dq, u, constraints=CONSTRAINTS):
        """Lagrange equations of the first kind.

        Solves ``M q_dd + C dq + G = f + A^T lambda``, ``A q_dd = 0``.

        Parameters
        ----------
        q, dq : array_like, shape (4, ...)
        u : float or array
            Motor torque on the frame (N m).
        constraints : sequence of {"contact", "no_slip"}
            ``contact`` is ``w = 0`` (its multiplier is ``F_n``); ``no_slip``
            is ``psi + s/R = 0`` (its multiplier is ``R F_t``).

        Returns
        -------
        accelerations : ndarray, shape (4, ...)
        forces : dict
            ``F_n`` and/or ``F_t`` (N).
        """
        unknown = set(constraints) - set(CONSTRAINTS)
        if unknown:
            raise ValueError(f"unknown constraints {sorted(unknown)}; choose from {CONSTRAINTS}")
        q = _quad(q, "q")
        dq = _quad(dq, "dq")
        R = self.params.rolling_radius
        M = self.M(q)
        rhs = -np.einsum("kj...,j...->k...", self.C(q, dq), dq) - self.G(q)
        rhs = rhs + np.array([1.0, 0, 0, 0]).reshape((4,) + (1,) * (rhs.ndim - 1)) * np.asarray(u, dtype=float)
        rows = {"contact": [0.0, 0.0, 1.0, 0.0], "no_slip": [0.0, 1.0 / R, 0.0, 1.0]}
        A = np.array([rows[c] for c in constraints]).reshape(len(constraints), 4)
        n = 4 + len(constraints)
        trailing = M.shape[2:]
        system = np.zeros(trailing + (n, n))
        system[..., :4, :4] = np.moveaxis(M, (0, 1), (-2, -1))
        system[..., :4, 4:] = -A.T
        system[..., 4:, :4] = A
        vector = np.zeros(trailing + (n,))
        vector[..., :4] = np.moveaxis(rhs, 0, -1)
        solution = np.moveaxis(np.linalg.solve(system, vector[..., None])[..., 0], -1, 0)
        forces = {}
        for i, name in enumerate(constraints):
            multiplier = solution[4 + i]
            forces["F_n" if name == "contact" else "F_t"] = multiplier if name == "contact" else multiplier / R
        return solution[:4], forces
