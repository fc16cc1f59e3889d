"""Symbolic derivations with sympy: energies and Lagrange equations.

Two independent routes, both from the Lagrangian, never from the slides:

* :func:`lecture_model` works for *any* curve in the lecture's coordinates
  ``q = (theta, s, w, psi)``. The ball-centre curve enters through its Frenet
  data: ``rho = rho_t tau + rho_n n`` with ``tau = (cos zeta, sin zeta)``,
  ``n = J tau``, and the Frenet rules ``d zeta/ds = -kappa``,
  ``d rho_t/ds = 1 - kappa rho_n``, ``d rho_n/ds = kappa rho_t``. The results
  print as LaTeX in the lecture's terms.
* :func:`polar_rolling_model` starts from an explicit edge ``r(p)`` and
  derives the rolling model in ``(theta, p)`` with no Frenet shortcuts.

Examples
--------
>>> model = lecture_model()
>>> model.M.shape
(4, 4)
>>> model.M[3, 3]
J_b
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

__all__ = [
    "CurveSymbols",
    "SymbolicModel",
    "curve_symbols",
    "curve_derivative",
    "christoffel_matrix",
    "gravity_vector",
    "inertia_matrix",
    "lecture_model",
    "rolling_model",
    "polar_rolling_model",
    "rotation",
]


def rotation(theta):
    """``T(theta)``, frame to world."""
    return sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])


@dataclass(frozen=True)
class CurveSymbols:
    """Symbols of the lecture: coordinates, velocities, parameters, Frenet data."""

    theta: sp.Symbol
    s: sp.Symbol
    w: sp.Symbol
    psi: sp.Symbol
    phi: sp.Symbol
    theta_d: sp.Symbol
    s_d: sp.Symbol
    w_d: sp.Symbol
    psi_d: sp.Symbol
    phi_d: sp.Symbol
    m: sp.Symbol
    J_b: sp.Symbol
    J_f: sp.Symbol
    R: sp.Symbol
    g: sp.Symbol
    rho_t: sp.Symbol  # rho . tau
    rho_n: sp.Symbol  # rho . n  (outward n)
    zeta: sp.Symbol  # angle of tau in frame coordinates
    kappa: sp.Symbol
    kappa_s: sp.Symbol
    kappa_ss: sp.Symbol
    s_phi: sp.Symbol
    s_phiphi: sp.Symbol
    s_phiphiphi: sp.Symbol

    @property
    def tangent(self):
        return sp.Matrix([sp.cos(self.zeta), sp.sin(self.zeta)])

    @property
    def normal(self):
        return sp.Matrix([-sp.sin(self.zeta), sp.cos(self.zeta)])

    @property
    def rho(self):
        return self.rho_t * self.tangent + self.rho_n * self.normal


def curve_symbols():
    """Fresh :class:`CurveSymbols` (real, masses and lengths positive)."""
    real = dict(real=True)
    positive = dict(positive=True)
    return CurveSymbols(
        *sp.symbols("theta s w psi phi", **real),
        *sp.symbols("theta_d s_d w_d psi_d phi_d", **real),
        *sp.symbols("m J_b J_f R g", **positive),
        *sp.symbols("rho_t rho_n zeta kappa kappa_s kappa_ss", **real),
        *sp.symbols("s_phi s_phiphi s_phiphiphi", **real),
    )


def curve_derivative(expr, symbols, coordinate):
    """Total derivative along the curve with respect to ``s`` or ``phi``.

    Applies the Frenet rules to the curve data. For ``phi``, ``d/dphi =
    s_phi d/ds`` on the curve data plus the chain rule on ``s_phi``, ``s_phiphi``.
    Any other symbol is differentiated as usual.
    """
    c = symbols
    if coordinate == c.s:
        rules = {
            c.rho_t: 1 - c.kappa * c.rho_n,
            c.rho_n: c.kappa * c.rho_t,
            c.zeta: -c.kappa,
            c.kappa: c.kappa_s,
            c.kappa_s: c.kappa_ss,
        }
        return sp.diff(expr, c.s) + sum(sp.diff(expr, k) * v for k, v in rules.items())
    if coordinate == c.phi:
        along_s = curve_derivative(expr, symbols, c.s) - sp.diff(expr, c.s)
        return (
            sp.diff(expr, c.phi)
            + c.s_phi * along_s
            + c.s_phiphi * sp.diff(expr, c.s_phi)
            + c.s_phiphiphi * sp.diff(expr, c.s_phiphi)
        )
    return sp.diff(expr, coordinate)


def inertia_matrix(kinetic_energy, velocities):
    """``M_ij = d^2 K / d qd_i d qd_j``."""
    n = len(velocities)
    return sp.Matrix(n, n, lambda i, j: sp.diff(kinetic_energy, velocities[i], velocities[j]))


def christoffel_matrix(M, coordinates, velocities, derivative=sp.diff):
    """``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i``.

    Parameters
    ----------
    M : sympy.Matrix
    coordinates, velocities : sequence of sympy.Symbol
    derivative : callable, optional
        ``derivative(expr, coordinate)``; pass a curve derivative when M
        depends on a curve coordinate through Frenet data.

    Examples
    --------
    A point on a rotating rod, ``M = diag(m r^2, m)`` in ``(theta, r)``:

    >>> th, r, thd, rd, m = sp.symbols("theta r theta_d r_d m")
    >>> christoffel_matrix(sp.diag(m * r**2, m), (th, r), (thd, rd))
    Matrix([
    [     m*r*r_d, m*r*theta_d],
    [-m*r*theta_d,           0]])
    """
    n = len(coordinates)
    dM = [M.applyfunc(lambda e, q=q: derivative(e, q)) for q in coordinates]
    return sp.Matrix(
        n,
        n,
        lambda k, j: sum(
            sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * velocities[i] for i in range(n)
        ),
    )


def gravity_vector(U, coordinates, derivative=sp.diff):
    """``G_i = dU/dq_i``."""
    return sp.Matrix([derivative(U, q) for q in coordinates])


@dataclass(frozen=True)
class SymbolicModel:
    """Energies and Lagrange terms ``M q_dd + C q_d + G = f`` of one model."""

    coordinates: tuple
    velocities: tuple
    position: sp.Matrix
    K: sp.Expr
    U: sp.Expr
    M: sp.Matrix
    C: sp.Matrix
    G: sp.Matrix
    symbols: object

    def equations(self):
        """``M q_dd + C q_d + G`` with ``q_dd`` as fresh symbols, and those symbols."""
        accelerations = sp.symbols(" ".join(f"{q}_dd" for q in self.coordinates), real=True)
        q_dd = sp.Matrix(accelerations)
        return self.M * q_dd + self.C * sp.Matrix(self.velocities) + self.G, accelerations


def _simplify(matrix):
    return matrix.applyfunc(lambda e: sp.trigsimp(sp.expand(e)))


def lecture_model(symbols=None):
    """The free 4-DOF model in ``q = (theta, s, w, psi)`` for any curve.

    Ball centre ``r = T(theta)(rho(s) + n(s) w)`` with w along the outward
    normal, ``K = 1/2 m |r_d|^2 + 1/2 J_b (theta_d + psi_d)^2 + 1/2 J_f theta_d^2``
    and ``U = m g y^T r``.

    Returns
    -------
    SymbolicModel
    """
    if symbols is None:
        return _cached_lecture_model()
    c = symbols
    coordinates = (c.theta, c.s, c.w, c.psi)
    velocities = (c.theta_d, c.s_d, c.w_d, c.psi_d)

    def derivative(expr, q):
        return curve_derivative(expr, c, q)

    position = rotation(c.theta) * (c.rho + c.normal * c.w)
    velocity = sum(
        (position.applyfunc(lambda e, q=q: derivative(e, q)) * qd for q, qd in zip(coordinates, velocities)),
        sp.zeros(2, 1),
    )
    return _ball_on_frame_model(c, coordinates, velocities, position, velocity, c.psi_d, derivative)


def rolling_model(symbols=None, coordinate="phi"):
    """The 2-DOF rolling model (``w = 0``, ``psi = -s/R``) in ``(theta, s)`` or ``(theta, phi)``.

    Derived from its own Lagrangian, not by projecting :func:`lecture_model`,
    so the two can be checked against each other.
    """
    if symbols is None:
        return _cached_rolling_model(coordinate)
    c = symbols
    if coordinate == "phi":
        x, x_d, s_x = c.phi, c.phi_d, c.s_phi
    elif coordinate == "s":
        x, x_d, s_x = c.s, c.s_d, sp.Integer(1)
    else:
        raise ValueError(f"coordinate must be 'phi' or 's', got {coordinate!r}")
    coordinates = (c.theta, x)
    velocities = (c.theta_d, x_d)

    def derivative(expr, q):
        return curve_derivative(expr, c, q)

    position = rotation(c.theta) * c.rho
    # r_d = T' rho theta_d + T tau s_d, with s_d = s_x x_d.
    velocity = position.diff(c.theta) * c.theta_d + rotation(c.theta) * c.tangent * s_x * x_d
    return _ball_on_frame_model(c, coordinates, velocities, position, velocity, -s_x * x_d / c.R, derivative)


def _ball_on_frame_model(c, coordinates, velocities, position, velocity, psi_d, derivative):
    """Energies and Lagrange terms from the ball centre's position and velocity and the spin rate."""
    K = (
        sp.Rational(1, 2) * c.m * (velocity.T * velocity)[0]
        + sp.Rational(1, 2) * c.J_b * (c.theta_d + psi_d) ** 2
        + sp.Rational(1, 2) * c.J_f * c.theta_d**2
    )
    U = c.m * c.g * position[1]
    M = _simplify(inertia_matrix(sp.expand(K), velocities))
    C = _simplify(christoffel_matrix(M, coordinates, velocities, derivative))
    G = _simplify(gravity_vector(U, coordinates, derivative))
    return SymbolicModel(coordinates, velocities, position, sp.trigsimp(sp.expand(K)), sp.trigsimp(U), M, C, G, c)


@lru_cache(maxsize=None)
def _cached_lecture_model():
    return lecture_model(curve_symbols())


@lru_cache(maxsize=None)
def _cached_rolling_model(coordinate):
    return rolling_model(curve_symbols(), coordinate)


def polar_rolling_model(radius, p, params=None):
    """Rolling model in ``(theta, p)`` for an explicit edge ``r(p)``, from scratch.

    Parameters
    ----------
    radius : sympy.Expr
        ``r(p)``, e.g. ``a - b*cos(2*p)``.
    p : sympy.Symbol
    params : dict, optional
        Numbers to substitute for ``m, J_b, J_f, R, g`` (keys are names).

    Returns
    -------
    SymbolicModel
        In coordinates ``(theta, p)``; ``s_p = |rho_p|`` enters via a square root.
    """
    theta, theta_d, p_d = sp.symbols("theta theta_d p_d", real=True)
    m, J_b, J_f, R, g = sp.symbols("m J_b J_f R g", positive=True)
    # Derive with an undefined r(p), whose derivatives stay compact, and put the
    # explicit edge in only at the end: same result, far less work for sympy.
    r = sp.Function("r")(p)
    delta = r * sp.Matrix([sp.sin(p), sp.cos(p)])
    delta_p = delta.diff(p)
    tangent = delta_p / sp.sqrt(delta_p.dot(delta_p))
    normal = sp.Matrix([-tangent[1], tangent[0]])
    rho = delta + R * normal
    rho_p = rho.diff(p)
    s_p = sp.sqrt(rho_p.dot(rho_p))
    position = rotation(theta) * rho
    velocity = position.diff(theta) * theta_d + position.diff(p) * p_d
    K = (
        sp.Rational(1, 2) * m * velocity.dot(velocity)
        + sp.Rational(1, 2) * J_b * (theta_d - s_p * p_d / R) ** 2
        + sp.Rational(1, 2) * J_f * theta_d**2
    )
    U = m * g * position[1]
    M = inertia_matrix(K, (theta_d, p_d))
    C = christoffel_matrix(M, (theta, p), (theta_d, p_d))
    G = gravity_vector(U, (theta, p))
    values = {r: radius}
    if params:
        names = {"m": m, "J_b": J_b, "J_f": J_f, "R": R, "g": g}
        values.update({names[k]: v for k, v in params.items()})

    def concrete(expr):
        return expr.subs(values).doit()

    position, K, U = position.applyfunc(concrete), concrete(K), concrete(U)
    M, C, G = M.applyfunc(concrete), C.applyfunc(concrete), G.applyfunc(concrete)
    return SymbolicModel((theta, p), (theta_d, p_d), position, K, U, M, C, G, None)
