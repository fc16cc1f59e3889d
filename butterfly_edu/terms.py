"""The rolling model's terms as plain arithmetic, shared by the model, the reduced dynamics and the rig.

:func:`rolling_terms` gives the entries of ``M q_dd + C(q, q_d) q_d + G(q) = (u, 0)`` in
``(theta, x)`` for any coordinate x of the ball-centre curve; :func:`contact_force_terms` the
exact contact force from the frame's acceleration. Both work on floats (with ``math.sin`` and
``math.cos``, the simulators' scalar fast path) and on arrays. :mod:`butterfly_edu.robot`,
:mod:`butterfly_edu.reduced`, the simulators and :mod:`butterfly_edu.rig.fidelity` use these
functions, so the model is written once.

The ball's spin enters through ``psi_d = -k(x) x_d``. Rolling on the ball-centre arc (the
course's model) has ``k = s_x / R``; the rig-fidelity study's edge-arc variant passes the
edge's arc-length rate instead.

Examples
--------
A circle of radius a with the frame held: the unactuated row is a pendulum of length a (rho
turns with phi) whose inertia carries the ball's spin, ``m_e a^2``.

>>> import math
>>> from butterfly_edu.parameters import preset
>>> params = preset("icra2015")
>>> a, R = 0.1, params.rolling_radius
>>> terms = rolling_terms(0.0, 0.0, 0.0, a * math.sin(0.3), a * math.cos(0.3), math.cos(0.3), -math.sin(0.3),
...                       1 / a, a, 0.0, params, math.sin, math.cos)
>>> m_e = params.mass + params.ball_inertia / R**2
>>> math.isclose(terms[2], m_e * a * a)
True
"""
from __future__ import annotations

import numpy as np

__all__ = ["rolling_terms", "contact_force_terms", "solve_2x2"]


def rolling_terms(theta, theta_d, x_d, rho_x, rho_y, tau_x, tau_y, kappa, s_x, s_xx, params, sin=np.sin, cos=np.cos,
                  spin=None, spin_x=None, ball_inertia=None, sin_cos_theta=None):
    """Entries of M, C q_d and G of the rolling model in ``(theta, x)``.

    Parameters
    ----------
    theta, theta_d, x_d : float or array
        Frame angle and rate, and the rate of the curve coordinate x.
    rho_x, rho_y, tau_x, tau_y, kappa : float or array
        Ball centre, unit tangent and curvature of the ball-centre curve at x.
    s_x, s_xx : float or array
        ``ds/dx`` and ``d^2 s/dx^2``: x is phi (``s_phi``), the edge angle p (``s_p``), or s
        itself (``1, 0``).
    params : RobotParameters
    sin, cos : callables
        ``math.sin``/``math.cos`` for floats, numpy's (default) for arrays.
    spin, spin_x : float or array, optional
        ``k`` and ``dk/dx`` of the spin rate ``psi_d = -k x_d``; ``s_x / R`` and ``s_xx / R``
        (rolling on the ball-centre arc) by default.
    ball_inertia : float or array, optional
        ``J_b`` (the parameters' by default; the fidelity study varies it).
    sin_cos_theta : pair of float or array, optional
        ``(sin theta, cos theta)`` when the caller has them already (the force map computes
        them once for this function and :func:`contact_force_terms`); else from ``sin``, ``cos``.

    Returns
    -------
    tuple
        ``(M11, M12, M22, c1, c2, G1, G2)`` where ``(c1, c2) = C(q, q_d) q_d``.
    """
    m = params.mass
    J_b = params.ball_inertia if ball_inertia is None else ball_inertia
    rho_dot_tau = rho_x * tau_x + rho_y * tau_y
    rho_cross_tau = rho_x * tau_y - rho_y * tau_x
    s_x_sq = s_x * s_x
    # Christoffel symbols; M depends on x only: dM11/dx = 2 m rho.tau s_x, d(rho x tau)/dx = -kappa rho.tau s_x.
    if spin is None:  # k = s_x / R: the spin folds into h = m rho x tau - J_b/R and m_e = m + J_b/R^2
        R = params.rolling_radius
        h = m * rho_cross_tau - J_b / R
        m_e = m + J_b / (R * R)
        M12 = h * s_x
        M22 = m_e * s_x_sq
        dM12_without_kappa = h * s_xx
        half_dM22 = m_e * s_x * s_xx
    else:
        M12 = m * rho_cross_tau * s_x - J_b * spin
        M22 = m * s_x_sq + J_b * spin * spin
        dM12_without_kappa = m * rho_cross_tau * s_xx - J_b * spin_x
        half_dM22 = m * s_x * s_xx + J_b * spin * spin_x
    M11 = m * (rho_x * rho_x + rho_y * rho_y) + (J_b + params.frame_inertia)
    half_dM11 = m * s_x * rho_dot_tau
    dM12 = dM12_without_kappa - m * kappa * rho_dot_tau * s_x_sq
    c1 = (2.0 * (half_dM11 * theta_d) + dM12 * x_d) * x_d  # dM11 theta_d x_d + dM12 x_d^2
    c2 = half_dM22 * (x_d * x_d) - half_dM11 * (theta_d * theta_d)  # (dM22 x_d^2 - dM11 theta_d^2) / 2
    sin_t, cos_t = (sin(theta), cos(theta)) if sin_cos_theta is None else sin_cos_theta
    weight = m * params.gravity
    G1 = weight * (cos_t * rho_x - sin_t * rho_y)
    G2 = (weight * s_x) * (sin_t * tau_x + cos_t * tau_y)
    return M11, M12, M22, c1, c2, G1, G2


def solve_2x2(M11, M12, M22, b1, b2):
    """``M^-1 (b1, b2)`` for the symmetric 2x2 ``M = [[M11, M12], [M12, M22]]``, elementwise."""
    det = M11 * M22 - M12 * M12
    return (M22 * b1 - M12 * b2) / det, (M11 * b2 - M12 * b1) / det


def contact_force_terms(theta, theta_d, theta_dd, s_d, rho_x, rho_y, tau_x, tau_y, kappa, params, sin=np.sin, cos=np.cos,
                        sin_cos_theta=None):
    """Exact ``(F_n, F_t)`` from the frame's acceleration and the state.

    The arguments are those of :func:`rolling_terms` (``s_d`` is the arc-length rate
    ``ds/dt``), ``sin_cos_theta`` included.

    ``F_n = m (rho.tau theta_dd - rho.n theta_d^2 + 2 theta_d s_d - kappa s_d^2 + g y^T T n)``
    is the normal part of ``m r_dd - m g_vec``; ``F_t`` follows from the same
    balance along tau together with the ball's spin balance
    ``J_b (theta_dd + psi_dd) = R F_t`` and ``psi = -s/R``.
    """
    m = params.mass
    J_b = params.ball_inertia
    R = params.rolling_radius
    g = params.gravity
    sin_t, cos_t = (sin(theta), cos(theta)) if sin_cos_theta is None else sin_cos_theta
    rho_dot_tau = rho_x * tau_x + rho_y * tau_y
    rho_cross_tau = rho_x * tau_y - rho_y * tau_x
    # n = J tau = (-tau_y, tau_x), so rho.n = -rho x tau.
    gravity_n = sin_t * (-tau_y) + cos_t * tau_x
    gravity_t = sin_t * tau_x + cos_t * tau_y
    F_n = m * (
        rho_dot_tau * theta_dd
        + rho_cross_tau * theta_d * theta_d
        + 2 * theta_d * s_d
        - kappa * s_d * s_d
        + g * gravity_n
    )
    F_t = (
        J_b * m * ((rho_cross_tau + R) * theta_dd - rho_dot_tau * theta_d * theta_d + g * gravity_t)
        / (J_b + m * R * R)
    )
    return F_n, F_t
