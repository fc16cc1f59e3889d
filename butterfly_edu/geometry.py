"""Plane-curve geometry of the butterfly frame and of the ball-centre curve.

Conventions (``docs/conventions.md``):

* the frame edge is the polar profile ``delta(p) = r(p) (sin p, cos p)``; p is
  measured from the frame's +y axis towards +x, so it runs clockwise;
* ``t = delta'/|delta'|`` points along increasing p and the outward normal is
  ``n = J t`` with ``J = [[0, -1], [1, 0]]``;
* the signed curvature satisfies ``dt/ds = -kappa n``, so a convex arc has
  ``kappa > 0``;
* the ball centre runs on the offset curve ``rho = delta + R n``; s is the arc
  length of rho (not of the edge) and ``phi = atan2(rho_x, rho_y)``.

Everything is evaluated in closed form from ``r, r', r'', r'''``, so the only
numerical steps are the arc-length integral (spectral, via FFT) and the
inversion ``phi -> p`` (Newton's method from a tabulated first guess).
:meth:`BallCurve.terms_at_phi`, the force map's path, reads the edge from
quintic Hermite tables in phi instead, where those were measured to agree with
the closed forms to 1e-13 when the curve was built.

Examples
--------
>>> import numpy as np
>>> from butterfly_edu.geometry import Butterfly, BallCurve
>>> curve = BallCurve(Butterfly(0.1095, 0.0405), rolling_radius=0.01085)
>>> point = curve.at_phi(np.array([0.0, 0.5]))
>>> point.rho.shape
(2, 2)
>>> bool(np.allclose(curve.phi_from_p(curve.p_from_phi(0.7)), 0.7))
True
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "GeometryError",
    "PolarProfile",
    "CosineSeries",
    "Butterfly",
    "SampledContour",
    "EdgePoint",
    "CurvePoint",
    "BallCurve",
    "edge_geometry",
]

#: Number of samples per turn used for validation, tables and the FFT (a power of two: the
#: tables' index wraps by a bit mask).
_GRID = 4096
#: Largest error of the phi tables of the edge (relative to each quantity's largest size over a
#: turn) at which BallCurve.terms_at_phi uses them instead of the exact evaluation.
_EDGE_TABLE_TOLERANCE = 1e-13


class GeometryError(ValueError):
    """A frame shape or rolling radius that gives no valid ball-centre curve."""


def _as_float_array(value, name):
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    return array


class PolarProfile:
    """Base class of a frame edge ``r(p)``, ``2 pi``-periodic in p.

    Subclasses implement :meth:`radius`, which returns the ``order``-th
    derivative of r with respect to p for ``order`` in 0..3. A profile that
    also gives ``order = 4`` lets :class:`BallCurve` tabulate the edge on a
    uniform phi grid (the fast path of :meth:`BallCurve.terms_at_phi`).
    """

    def radius(self, p: ArrayLike, order: int = 0) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def derivatives(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(r, r', r'', r''')`` at p."""
        return self.radius(p, 0), self.radius(p, 1), self.radius(p, 2), self.radius(p, 3)

    def derivatives_up_to(self, p: ArrayLike, highest: int) -> list[np.ndarray]:
        """``[r, r', ..., r^(highest)]`` at p (what :meth:`radius` gives, order by order)."""
        return [np.asarray(self.radius(p, order), dtype=float) for order in range(highest + 1)]

    def derivatives_and_trig(self, p: ArrayLike) -> tuple[np.ndarray, ...]:
        """``(r, r', r'', r''', sin p, cos p)`` at p: the edge maps need both."""
        p = np.asarray(p, dtype=float)
        return (*self.derivatives(p), np.sin(p), np.cos(p))

    def derivatives_scalar(self, p: float) -> tuple[float, float, float, float]:
        """The same four derivatives at one float p, as floats (simulator fast path)."""
        r, r1, r2, r3 = self.derivatives(p)
        return float(r), float(r1), float(r2), float(r3)

    def edge_point(self, p: ArrayLike) -> np.ndarray:
        """Edge point ``delta(p)`` in frame coordinates, shape ``(2,) + p.shape``."""
        p = np.asarray(p, dtype=float)
        r = self.radius(p)
        return np.stack([r * np.sin(p), r * np.cos(p)])


class CosineSeries(PolarProfile):
    """Edge ``r(p) = sum_k c_k cos(2 k p)``: symmetric in x and y.

    Parameters
    ----------
    coefficients : sequence of float
        ``c_0, c_1, ...`` in metres. ``c_0`` is the mean radius.

    Examples
    --------
    >>> round(float(CosineSeries([0.1095, -0.0405]).radius(0.0)), 6)
    0.069
    """

    def __init__(self, coefficients: ArrayLike) -> None:
        coefficients = _as_float_array(coefficients, "cosine coefficients")
        if coefficients.ndim != 1 or coefficients.size == 0:
            raise GeometryError(
                f"cosine coefficients must be a non-empty 1-D sequence, got shape {coefficients.shape}"
            )
        self.coefficients = coefficients
        self._frequencies = 2.0 * np.arange(coefficients.size)
        self._terms = [(float(c), float(w)) for c, w in zip(coefficients, self._frequencies) if c != 0.0]
        # (c_k, c_k w_k, c_k w_k^2, c_k w_k^3) for every k, zero terms included (the recurrence steps through them)
        self._scalar_terms = [(float(c), float(c * w), float(c * w * w), float(c * w * w * w))
                              for c, w in zip(coefficients, self._frequencies)]

    def radius(self, p: ArrayLike, order: int = 0) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        if not (isinstance(order, (int, np.integer)) and 0 <= order <= 8):
            raise ValueError(f"order must be an integer 0..8, got {order!r}")
        phase = np.multiply.outer(p, self._frequencies) + order * np.pi / 2
        weights = self.coefficients * self._frequencies**order
        return np.cos(phase) @ weights

    def derivatives(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r, r1, r2, r3, _, _ = self.derivatives_and_trig(p)
        return r, r1, r2, r3

    def derivatives_up_to(self, p: ArrayLike, highest: int) -> list[np.ndarray]:
        p = np.asarray(p, dtype=float)
        if not (isinstance(highest, (int, np.integer)) and 0 <= highest <= 8):
            raise ValueError(f"highest must be an integer 0..8, got {highest!r}")
        phase = np.multiply.outer(p, self._frequencies)
        cosine, sine = np.cos(phase), np.sin(phase)
        # d^k/dp^k cos(w p) = w^k cos(w p + k pi/2): cos, -sin, -cos, sin, ...
        signed = (cosine, -sine, -cosine, sine)
        return [signed[order % 4] @ (self.coefficients * self._frequencies**order) for order in range(highest + 1)]

    def derivatives_and_trig(self, p: ArrayLike) -> tuple[np.ndarray, ...]:
        # The hot path of every map: cos 2kp and sin 2kp by angle addition from sin p and cos p,
        # two transcendental calls per point instead of 2 + 2K (rounding grows like k eps).
        p = np.asarray(p, dtype=float)
        sin_p, cos_p = np.sin(p), np.cos(p)
        cos_2p = (cos_p - sin_p) * (cos_p + sin_p)
        sin_2p = 2.0 * sin_p * cos_p
        r = np.full_like(p, self.coefficients[0])
        r1, r2, r3 = np.zeros_like(p), np.zeros_like(p), np.zeros_like(p)
        cosine, sine = cos_2p, sin_2p
        last = self.coefficients.size - 1
        for k in range(1, last + 1):
            c = self.coefficients[k]
            if c != 0.0:
                w = 2.0 * k
                r += c * cosine
                r1 -= (c * w) * sine
                r2 -= (c * w * w) * cosine
                r3 += (c * w * w * w) * sine
            if k < last:
                cosine, sine = cosine * cos_2p - sine * sin_2p, sine * cos_2p + cosine * sin_2p
        return r, r1, r2, r3, sin_p, cos_p

    def derivatives_scalar(self, p: float) -> tuple[float, float, float, float]:
        # The simulators' hot path: cos 2kp, sin 2kp by angle addition, as in derivatives_and_trig.
        cos_2p, sin_2p = math.cos(2.0 * p), math.sin(2.0 * p)
        r = r1 = r2 = r3 = 0.0
        cosine, sine = 1.0, 0.0
        for c, w, w2, w3 in self._scalar_terms:
            if c:
                r += c * cosine
                r1 -= w * sine
                r2 -= w2 * cosine
                r3 += w3 * sine
            cosine, sine = cosine * cos_2p - sine * sin_2p, sine * cos_2p + cosine * sin_2p
        return r, r1, r2, r3

    def __repr__(self):
        return f"CosineSeries({self.coefficients.tolist()!r})"


def Butterfly(a: float = 0.1095, b: float = 0.0405) -> CosineSeries:
    """The butterfly edge ``r(p) = a - b cos 2p`` (Surov et al., ICRA 2015).

    Examples
    --------
    >>> float(Butterfly(0.1, 0.03).radius(np.pi / 2))
    0.13
    """
    a = float(a)
    b = float(b)
    if not (np.isfinite(a) and np.isfinite(b)) or a <= abs(b):
        raise GeometryError(f"butterfly needs a > |b| for a positive radius, got a={a}, b={b}")
    return CosineSeries([a, -b])


class SampledContour(PolarProfile):
    """A measured edge, given as points ``(x, y)`` in frame coordinates.

    The points are turned into polar form ``r(p)`` and fitted by a periodic
    quintic smoothing spline (``scipy.interpolate.splrep`` with ``per=1``),
    whose third derivative is still continuous.

    Parameters
    ----------
    x, y : array_like
        Contour points in metres, in any order, star-shaped about the axis.
    smoothing : float, optional
        Mean squared radius residual allowed, in m^2; the spline's ``s`` is
        ``smoothing * len(x)``. 0 interpolates. The default (1 um rms) keeps
        the 2021 rig's waist curvature (a 1e-10 m^2 setting bends it by 10 %).
    """

    def __init__(self, x: ArrayLike, y: ArrayLike, smoothing: float = 1e-12) -> None:
        x = _as_float_array(x, "contour x")
        y = _as_float_array(y, "contour y")
        if x.shape != y.shape or x.ndim != 1 or x.size < 16:
            raise GeometryError(
                f"contour needs two 1-D arrays of equal length >= 16, got shapes {x.shape} and {y.shape}"
            )
        p = np.mod(np.arctan2(x, y), 2 * np.pi)
        r = np.hypot(x, y)
        if np.any(r <= 0):
            raise GeometryError("contour passes through the motor axis")
        order = np.argsort(p)
        p, r = p[order], r[order]
        keep = np.concatenate([[True], np.diff(p) > 1e-9])
        p, r = p[keep], r[keep]
        # Close the period explicitly for splrep(per=1).
        p = np.append(p, p[0] + 2 * np.pi)
        r = np.append(r, r[0])
        from scipy import interpolate  # here, so that importing the geometry does not load scipy

        self._use_spline(*interpolate.splrep(p, r, k=5, s=smoothing * p.size, per=1))

    @classmethod
    def from_spline(cls, knots: ArrayLike, coefficients: ArrayLike, degree: int = 5) -> SampledContour:
        """Rebuild a contour from its fitted spline ``r(p)`` (as saved by :meth:`spline`).

        Examples
        --------
        >>> p = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        >>> contour = SampledContour(0.1 * np.sin(p), 0.1 * np.cos(p), smoothing=0)
        >>> bool(np.allclose(SampledContour.from_spline(*contour.spline()).radius(p), 0.1))
        True
        """
        contour = cls.__new__(cls)  # no points to fit: the spline is the whole state
        contour._use_spline(knots, coefficients, degree)
        return contour

    def _use_spline(self, knots, coefficients, degree):
        """Set this contour's spline ``(knots, coefficients, degree)``, checked (both constructors)."""
        knots = _as_float_array(knots, "spline knots")
        coefficients = _as_float_array(coefficients, "spline coefficients")
        degree = int(degree)
        if knots.ndim != 1 or coefficients.ndim != 1 or knots.size < 2 * degree + 2:
            raise GeometryError(f"a degree-{degree} spline needs 1-D knots (>= {2 * degree + 2}) and coefficients")
        self._tck = (knots, coefficients, degree)

    def spline(self) -> tuple[np.ndarray, np.ndarray, int]:
        """``(knots, coefficients, degree)`` of the fitted periodic spline ``r(p)``."""
        knots, coefficients, degree = self._tck
        return np.asarray(knots), np.asarray(coefficients), int(degree)

    def radius(self, p: ArrayLike, order: int = 0) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        from scipy import interpolate

        return np.asarray(interpolate.splev(np.mod(p, 2 * np.pi), self._tck, der=order))


def _quintic_hermite_coefficients(values, first, second, step):
    """Monomial coefficients, shape ``(6, n)``, of the quintic Hermite interpolant on each of the
    n intervals of a uniform grid, in the fraction ``t in [0, 1)`` of the interval.

    ``values``, ``first`` and ``second`` are the function and its two derivatives at the n + 1
    nodes; the interpolant matches all three at both ends of every interval.
    """
    f0, f1 = values[:-1], values[1:]
    d0, d1 = step * first[:-1], step * first[1:]
    e0, e1 = 0.5 * step * step * second[:-1], 0.5 * step * step * second[1:]
    return np.ascontiguousarray(np.stack([
        f0, d0, e0,
        10 * (f1 - f0) - 6 * d0 - 4 * d1 - 3 * e0 + e1,
        15 * (f0 - f1) + 8 * d0 + 7 * d1 + 3 * e0 - 2 * e1,
        6 * (f1 - f0) - 3 * (d0 + d1) - e0 + e1,
    ]))


def _horner(coefficients, index, fraction):
    """The piecewise polynomial of :func:`_quintic_hermite_coefficients` at (interval, fraction)."""
    value = coefficients[5].take(index) * fraction
    for power in (4, 3, 2, 1):
        value += coefficients[power].take(index)
        value *= fraction
    value += coefficients[0].take(index)
    return value


@dataclass(frozen=True)
class EdgePoint:
    """Geometry of the edge ``delta`` at parameter p (arrays broadcast over p)."""

    p: np.ndarray
    delta: np.ndarray  # (2, ...) edge point
    tangent: np.ndarray  # (2, ...) unit tangent t, along increasing p
    normal: np.ndarray  # (2, ...) outward unit normal n = J t
    curvature: np.ndarray  # signed, dt/ds_edge = -kappa n
    curvature_dp: np.ndarray  # d kappa / dp
    speed: np.ndarray  # |d delta / dp|
    speed_dp: np.ndarray  # d |d delta/dp| / dp


def _edge_terms(r, r1, r2, r3, sin_p, cos_p, sqrt):
    """Edge quantities from ``r`` and its p-derivatives, by plain arithmetic.

    Works on floats (with ``math.sqrt``) and on arrays (with ``np.sqrt``), so
    the simulator's scalar fast path and the vectorised maps share one formula.
    Returns ``(delta_x, delta_y, t_x, t_y, kappa, kappa_p, speed, speed_p)``.
    """
    speed = sqrt(r * r + r1 * r1)
    # t = (r' e_r + r e_p) / |delta'|, e_r = (sin p, cos p), e_p = (cos p, -sin p)
    t_x = (r1 * sin_p + r * cos_p) / speed
    t_y = (r1 * cos_p - r * sin_p) / speed
    numerator = r * r + 2 * r1 * r1 - r * r2
    kappa = numerator / speed**3
    speed_p = r1 * (r + r2) / speed
    numerator_p = 2 * r * r1 + 3 * r1 * r2 - r * r3
    kappa_p = numerator_p / speed**3 - 3 * numerator * speed_p / speed**4
    return r * sin_p, r * cos_p, t_x, t_y, kappa, kappa_p, speed, speed_p


def _ball_terms(sin_p, cos_p, r, r1, r2, R, sqrt):
    """``(rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi)`` from the edge's ``sin p, cos p, r, r', r''``.

    Closed forms in the polar basis (``rho . tau = r r'/|delta'|``, ``tau x rho = r^2/|delta'| + R``),
    on floats (``math.sqrt``) or arrays (``np.sqrt``): :meth:`BallCurve.terms_at_phi` and its
    scalar twin share them.
    """
    r_sq = r * r
    r1_sq = r1 * r1
    inverse_speed = 1.0 / sqrt(r_sq + r1_sq)  # 1 / |delta'|
    delta_x, delta_y = r * sin_p, r * cos_p
    t_x = (r1 * sin_p + delta_y) * inverse_speed
    t_y = (r1 * cos_p - delta_x) * inverse_speed
    kappa_edge = (r_sq + 2.0 * r1_sq - r * r2) * (inverse_speed * inverse_speed * inverse_speed)
    kappa = kappa_edge / (1.0 + R * kappa_edge)
    rho_x = delta_x - R * t_y
    rho_y = delta_y + R * t_x
    delta_dot_n = r_sq * inverse_speed
    c = delta_dot_n + R  # tau x rho, which is also rho . n
    rho_sq = r_sq + R * (2.0 * delta_dot_n + R)
    s_phi = rho_sq / c
    s_phiphi = rho_sq * (r * r1 * inverse_speed) * (2.0 * c - rho_sq * kappa) / (c * c * c)
    return rho_x, rho_y, t_x, t_y, kappa, s_phi, s_phiphi


def edge_geometry(profile: PolarProfile, p: ArrayLike) -> EdgePoint:
    """Tangent, outward normal and signed curvature of the edge at p.

    Parameters
    ----------
    profile : PolarProfile
    p : array_like
        Edge polar angles (rad).

    Returns
    -------
    EdgePoint

    Examples
    --------
    A circle of radius 0.1 has curvature 10 everywhere and outward normal
    equal to the radial direction:

    >>> e = edge_geometry(CosineSeries([0.1]), 0.3)
    >>> round(float(e.curvature), 12)
    10.0
    >>> bool(np.allclose(e.normal, [np.sin(0.3), np.cos(0.3)]))
    True
    """
    p = np.asarray(p, dtype=float)
    r, r1, r2, r3, sin_p, cos_p = profile.derivatives_and_trig(p)
    d_x, d_y, t_x, t_y, kappa, kappa_p, speed, speed_p = _edge_terms(r, r1, r2, r3, sin_p, cos_p, np.sqrt)
    tangent = np.stack([t_x, t_y])
    normal = np.stack([-t_y, t_x])
    return EdgePoint(p, np.stack([d_x, d_y]), tangent, normal, kappa, kappa_p, speed, speed_p)


@dataclass(frozen=True)
class CurvePoint:
    """Geometry of the ball-centre curve rho at a set of points.

    All arrays broadcast over the shape of the query. Vectors have a leading
    axis of length 2 (x, y in frame coordinates).

    Attributes
    ----------
    p, phi, s : edge angle, ball-centre polar angle, arc length of rho
    rho, tangent, normal : ball centre, unit tangent tau, outward normal n
    curvature : signed curvature of rho, ``d tau/ds = -kappa n``
    curvature_ds : ``d kappa / ds``
    s_phi, s_phiphi : ``ds/dphi`` and ``d^2 s/dphi^2``
    s_p, s_pp : ``ds/dp`` and ``d^2 s/dp^2``
    """

    p: np.ndarray
    phi: np.ndarray
    s: np.ndarray | None
    rho: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    curvature: np.ndarray
    curvature_ds: np.ndarray
    s_p: np.ndarray
    s_pp: np.ndarray
    s_phi: np.ndarray
    s_phiphi: np.ndarray

    @property
    def rho_dot_tangent(self):
        """``rho . tau``."""
        return self.rho[0] * self.tangent[0] + self.rho[1] * self.tangent[1]

    @property
    def rho_cross_tangent(self):
        """``rho x tau = rho_x tau_y - rho_y tau_x`` (equals ``rho . n_in`` of the slides)."""
        return self.rho[0] * self.tangent[1] - self.rho[1] * self.tangent[0]

    @property
    def rho_dot_normal(self):
        """``rho . n``."""
        return self.rho[0] * self.normal[0] + self.rho[1] * self.normal[1]

    @property
    def rho_squared(self):
        """``|rho|^2``."""
        return self.rho[0] ** 2 + self.rho[1] ** 2


class BallCurve:
    """The curve ``rho = delta + R n`` traced by the ball centre on a frame edge.

    Parameters
    ----------
    profile : PolarProfile
        The frame edge.
    rolling_radius : float
        R, the distance from the ball centre to the contact line (m). For the
        two-edge contact of the rig this is ``sqrt(R_b^2 - r_f^2)``.

    Raises
    ------
    GeometryError
        If the edge radius is not positive, if R reaches the radius of
        curvature of a concave part (the offset curve cusps there), or if the
        offset curve is not star-shaped about the axis (phi not monotone).

    Examples
    --------
    >>> curve = BallCurve(Butterfly(), 0.01085)
    >>> round(curve.waist_radius_of_curvature(), 4)
    0.0512
    >>> BallCurve(Butterfly(), 0.06)
    Traceback (most recent call last):
    ...
    butterfly_edu.geometry.GeometryError: rolling radius R = 0.06 m makes the ball-centre curve cusp: ...
    """

    def __init__(self, profile: PolarProfile, rolling_radius: float) -> None:
        if not isinstance(profile, PolarProfile):
            raise GeometryError(f"profile must be a PolarProfile, got {type(profile).__name__}")
        R = float(rolling_radius)
        if not np.isfinite(R) or R < 0:
            raise GeometryError(f"rolling radius must be finite and >= 0, got {rolling_radius!r}")
        self.profile = profile
        self.rolling_radius = R
        self._validate_and_tabulate()

    # -- construction ------------------------------------------------------
    def _validate_and_tabulate(self):
        R = self.rolling_radius
        p = np.linspace(0.0, 2 * np.pi, _GRID, endpoint=False)
        r = self.profile.radius(p)
        if np.any(r <= 0) or not np.all(np.isfinite(r)):
            bad = p[np.argmin(r)]
            raise GeometryError(f"edge radius must be positive; r(p) = {r.min():.4g} m at p = {bad:.4f} rad")
        edge = edge_geometry(self.profile, p)
        stretch = 1 + R * edge.curvature
        worst = int(np.argmin(edge.curvature))
        if np.min(stretch) <= 1e-3:
            p_bad = p[int(np.argmin(stretch))]
            raise GeometryError(
                f"rolling radius R = {R:.4g} m makes the ball-centre curve cusp: "
                f"the concave part of the edge near p = {p_bad:.4f} rad "
                f"(edge point {np.round(edge.delta[:, int(np.argmin(stretch))], 4).tolist()} m) has radius of curvature {1 / abs(edge.curvature[worst]):.4g} m, "
                f"and R must stay below it"
            )
        rho = edge.delta + R * edge.normal
        phi = np.unwrap(np.arctan2(rho[0], rho[1]))
        dphi = np.diff(np.append(phi, phi[0] + 2 * np.pi))
        if np.any(dphi <= 0):
            p_bad = p[int(np.argmin(dphi))]
            raise GeometryError(
                f"the ball-centre curve is not star-shaped about the axis near p = {p_bad:.4f} rad "
                "(its polar angle phi turns back), so phi cannot be used as a coordinate"
            )
        self._table_p = np.append(p, 2 * np.pi)
        self._table_phi = np.append(phi, phi[0] + 2 * np.pi)
        # Spectral arc length: s(p) = L p / 2 pi + periodic part, s(0) = 0.
        s_p = edge.speed * stretch
        coefficients = np.fft.rfft(s_p) / _GRID
        mean = coefficients[0].real
        k = np.arange(1, coefficients.size)
        keep = np.abs(coefficients[1:]) > 1e-17 * max(mean, 1e-300)
        self._arc_k = k[keep]
        self._arc_c = 2 * coefficients[1:][keep]
        self._arc_mean = mean
        self.length = 2 * np.pi * mean
        self.min_stretch = float(np.min(stretch))
        self._tabulate_p_of_phi()

    def _tabulate_p_of_phi(self):
        # p(phi) on a uniform phi grid with dp/dphi and d2p/dphi2, for a quintic Hermite first
        # guess of p_from_phi: its error (~1e-15 rad on the presets) leaves Newton one step to
        # take, where a linear guess needed several (the force map on arbitrary states).
        phi0 = self._table_phi[0]
        self._uniform_phi0 = phi0
        self._uniform_step = 2 * np.pi / _GRID
        phi = phi0 + self._uniform_step * np.arange(_GRID + 1)
        p = self._newton_p_from_phi(phi, np.interp(phi, self._table_phi, self._table_p), 1e-12)
        p = self._newton_p_from_phi(phi, p, np.inf)  # one more step: quadratic convergence reaches rounding
        point = self.at_p(p, with_s=False)
        p_phi = point.s_phi / point.s_p  # dp/dphi = (ds/dphi) / (ds/dp)
        p_phiphi = point.s_phiphi / point.s_p - point.s_phi**2 * point.s_pp / point.s_p**3
        # Tabulate the periodic part q = p - phi, so every turn shares one table; the Hermite
        # polynomials in monomial form, so a lookup is one gather per power and Horner's rule.
        self._q_table = _quintic_hermite_coefficients(p - phi, p_phi - 1.0, p_phiphi, self._uniform_step)
        # The guess's worst error, measured against Newton at points inside every interval: where
        # it is below the tolerance asked for, p_from_phi needs no Newton step at all.
        inside = (phi[:-1, None] + self._uniform_step * np.array([0.25, 0.5, 0.75])).ravel()
        guess = self._first_guess_p(inside)
        # Newton from the guess: two steps reach rounding (a 1e-16 tolerance would never stop early)
        exact = self._newton_p_from_phi(inside, self._newton_p_from_phi(inside, guess, np.inf), np.inf)
        self._first_guess_error = float(np.max(np.abs(guess - exact)))
        # The same coefficients as Python floats, one tuple per interval: a scalar lookup then
        # indexes a list (numpy's scalar indexing costs more than the whole polynomial).
        self._q_rows = self._q_table.T.tolist()
        self._tabulate_edge_of_phi(p, p_phi, p_phiphi, inside, exact)

    def _tabulate_edge_of_phi(self, p, p_phi, p_phiphi, inside, exact):
        # sin p, cos p, r, r' and r'' as functions of phi on the same grid (their phi derivatives
        # by the chain rule, which needs the profile's fourth derivative): terms_at_phi then costs
        # five table lookups instead of the inversion, two sines and the profile's series at every
        # point. Used only where the tables agree with the exact evaluation to _EDGE_TABLE_TOLERANCE.
        self._edge_tables = None
        self._edge_rows = None
        self.edge_table_error = np.inf
        try:
            r = self.profile.derivatives_up_to(p, 4)
        except (ValueError, NotImplementedError):  # no fourth derivative: terms_at_phi stays exact
            return
        if not all(values.shape == p.shape and np.all(np.isfinite(values)) for values in r):
            return
        sin_p, cos_p = np.sin(p), np.cos(p)
        h = self._uniform_step
        p_phi_sq = p_phi * p_phi
        tables = [
            _quintic_hermite_coefficients(sin_p, cos_p * p_phi, -sin_p * p_phi_sq + cos_p * p_phiphi, h),
            _quintic_hermite_coefficients(cos_p, -sin_p * p_phi, -cos_p * p_phi_sq - sin_p * p_phiphi, h),
        ]
        tables += [_quintic_hermite_coefficients(r[k], r[k + 1] * p_phi, r[k + 2] * p_phi_sq + r[k + 1] * p_phiphi, h)
                   for k in range(3)]
        index, fraction = self._table_index(inside)
        looked_up = [_horner(table, index, fraction) for table in tables]
        r0, r1, r2, _, sin_exact, cos_exact = self.profile.derivatives_and_trig(exact)
        errors = [np.max(np.abs(looked_up[0] - sin_exact)), np.max(np.abs(looked_up[1] - cos_exact))]
        errors += [np.max(np.abs(got - want)) / max(float(np.max(np.abs(want))), 1e-300)
                   for got, want in zip(looked_up[2:], (r0, r1, r2))]
        self.edge_table_error = float(max(errors))
        if self.edge_table_error <= _EDGE_TABLE_TOLERANCE:
            self._edge_tables = tables
            # interval -> the 30 coefficients of (sin p, cos p, r, r', r''), for terms_at_phi_scalar
            self._edge_rows = np.concatenate(tables).T.tolist()

    def _table_index(self, phi):
        """Interval index (within one turn) and fraction in [0, 1) of phi on the uniform phi grid."""
        x = (phi - self._uniform_phi0) * (1.0 / self._uniform_step)
        whole = np.floor(x)
        index = whole.astype(np.intp)
        index &= _GRID - 1  # _GRID is a power of two: a bit mask is the mod, also for negative turns
        return index, x - whole

    def _table_index_scalar(self, phi):
        """:meth:`_table_index` of one float phi (the same operations, so the same result)."""
        x = (phi - self._uniform_phi0) * (1.0 / self._uniform_step)
        whole = math.floor(x)
        return whole & (_GRID - 1), x - whole

    def _first_guess_p(self, phi):
        """p at phi (any turn) from the quintic Hermite table of ``p - phi``, to ``_first_guess_error``."""
        index, fraction = self._table_index(phi)
        return _horner(self._q_table, index, fraction) + phi

    # -- maps between p, s and phi ----------------------------------------------
    def s_from_p(self, p: ArrayLike) -> np.ndarray:
        """Arc length of rho from p = 0 to p (any real p, continues past a turn)."""
        p = np.asarray(p, dtype=float)
        phase = np.multiply.outer(p, self._arc_k)
        periodic = (np.sin(phase) * self._arc_c.real + (np.cos(phase) - 1) * self._arc_c.imag) / self._arc_k
        return self._arc_mean * p + periodic.sum(axis=-1)

    def p_from_s(self, s: ArrayLike, tolerance: float = 1e-13) -> np.ndarray:
        """Inverse of :meth:`s_from_p` by Newton's method."""
        s = np.asarray(s, dtype=float)
        p = s / self._arc_mean
        for _ in range(50):
            step = (self.s_from_p(p) - s) / self._s_p(p)
            p = p - step
            if np.all(np.abs(step) < tolerance):
                break
        return p

    def _s_p(self, p):
        edge = edge_geometry(self.profile, p)
        return edge.speed * (1 + self.rolling_radius * edge.curvature)

    def rho_at_p(self, p: ArrayLike) -> np.ndarray:
        """Ball centre ``rho(p)`` in frame coordinates."""
        edge = edge_geometry(self.profile, p)
        return edge.delta + self.rolling_radius * edge.normal

    def phi_from_p(self, p: ArrayLike) -> np.ndarray:
        """Polar angle of the ball centre, continuous in p (``phi(p + 2pi) = phi(p) + 2pi``)."""
        p = np.asarray(p, dtype=float)
        return self._phi_from_rho(p, self.rho_at_p(p))

    def _phi_from_rho(self, p, rho):
        turns = np.floor(p / (2 * np.pi))
        phi = np.arctan2(rho[0], rho[1])
        first_guess = np.interp(p - 2 * np.pi * turns, self._table_p, self._table_phi)
        phi = phi + 2 * np.pi * np.round((first_guess - phi) / (2 * np.pi))
        return phi + 2 * np.pi * turns

    def p_from_phi(self, phi: ArrayLike, tolerance: float = 1e-14) -> np.ndarray | float:
        """Inverse of :meth:`phi_from_p`: the edge angle under the ball at phi."""
        if np.ndim(phi) == 0:
            return self._p_from_phi_scalar(float(np.asarray(phi)), tolerance)
        phi = np.asarray(phi, dtype=float)
        guess = self._first_guess_p(phi)  # the table holds the periodic part p - phi: any turn works
        if 2 * self._first_guess_error > tolerance:  # a rough shape or a tight tolerance: refine
            guess = self._newton_p_from_phi(phi, guess, tolerance)
        return guess

    def _newton_p_from_phi(self, reduced, p, tolerance):
        R = self.rolling_radius
        for _ in range(20):
            r, r1, r2, r3, sin_p, cos_p = self.profile.derivatives_and_trig(p)
            d_x, d_y, t_x, t_y, kappa, _, speed, _ = _edge_terms(r, r1, r2, r3, sin_p, cos_p, np.sqrt)
            rho_x, rho_y = d_x - R * t_y, d_y + R * t_x
            residual = np.remainder(np.arctan2(rho_x, rho_y) - reduced + np.pi, 2 * np.pi) - np.pi
            # dphi/dp = s_p (t x rho) / |rho|^2
            step = residual * (rho_x**2 + rho_y**2) / ((t_x * rho_y - t_y * rho_x) * speed * (1 + R * kappa))
            p = p - step
            if np.all(np.abs(step) < tolerance):
                break
        return p

    def _p_from_phi_scalar(self, phi, tolerance):
        turns = math.floor((phi - self._table_phi[0]) / (2 * math.pi))
        reduced = phi - 2 * math.pi * turns
        # The quintic Hermite guess (as in p_from_phi): Newton's first step is already below 1e-14
        # on the presets, where the linear guess took three or four.
        index, t = self._table_index_scalar(reduced)
        c0, c1, c2, c3, c4, c5 = self._q_rows[index]
        p = reduced + (((((c5 * t + c4) * t + c3) * t + c2) * t + c1) * t + c0)
        for _ in range(20):
            rho_x, rho_y, t_x, t_y, _, s_p, _ = self.terms_at_p_scalar(p)
            residual = math.remainder(math.atan2(rho_x, rho_y) - reduced, 2 * math.pi)
            step = residual * (rho_x * rho_x + rho_y * rho_y) / ((t_x * rho_y - t_y * rho_x) * s_p)
            p -= step
            if abs(step) < tolerance:
                break
        return p + 2 * math.pi * turns

    def s_from_phi(self, phi: ArrayLike) -> np.ndarray:
        """Arc length of rho at polar angle phi."""
        return self.s_from_p(self.p_from_phi(phi))

    def phi_from_s(self, s: ArrayLike) -> np.ndarray:
        """Polar angle of the ball centre at arc length s."""
        return self.phi_from_p(self.p_from_s(s))

    # -- local geometry ----------------------------------------------------
    def at_p(self, p: ArrayLike, with_s: bool = True, phi: ArrayLike | None = None) -> CurvePoint:
        """All local quantities of rho at edge angles p. See :class:`CurvePoint`.

        ``phi``, when the caller knows it (:meth:`at_phi`), is used as it is instead of being
        recomputed from rho.
        """
        p = np.asarray(p, dtype=float)
        R = self.rolling_radius
        edge = edge_geometry(self.profile, p)
        stretch = 1 + R * edge.curvature
        rho = edge.delta + R * edge.normal
        s_p = edge.speed * stretch
        s_pp = edge.speed_dp * stretch + edge.speed * R * edge.curvature_dp
        curvature = edge.curvature / stretch
        # d kappa_rho/ds = (d kappa_edge/dp) / (s_p * stretch^2)
        curvature_ds = edge.curvature_dp / (s_p * stretch**2)
        rho_dot_t = rho[0] * edge.tangent[0] + rho[1] * edge.tangent[1]
        # c = t x rho > 0 for a star-shaped curve; phi_p = s_p c / |rho|^2.
        c = edge.tangent[0] * rho[1] - edge.tangent[1] * rho[0]
        rho_sq = rho[0] ** 2 + rho[1] ** 2
        s_phi = rho_sq / c
        # d/dp(|rho|^2 / c) / phi_p, with dc/dp = kappa_edge * speed * (rho . t).
        s_phiphi = rho_sq * rho_dot_t * (2 * s_p * c - rho_sq * edge.curvature * edge.speed) / (s_p * c**3)
        phi = self._phi_from_rho(p, rho) if phi is None else np.broadcast_to(phi, p.shape)
        s = self.s_from_p(p) if with_s else None
        return CurvePoint(
            p, phi, s, rho, edge.tangent, edge.normal, curvature, curvature_ds, s_p, s_pp, s_phi, s_phiphi
        )

    def terms_at_phi(self, phi: ArrayLike) -> tuple[np.ndarray, ...]:
        """``(rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi)`` at ball angles phi (arrays).

        What the rolling model and the contact forces need, and nothing else: the fast path of
        :class:`~butterfly_edu.robot.ButterflyRobot` on large grids of arbitrary states. The
        edge's ``sin p, cos p, r, r', r''`` come from quintic Hermite tables on a uniform phi
        grid where those agree with the exact evaluation to 1e-13 (``edge_table_error`` holds
        the measured worst error, about 1e-15 on the presets), else from :meth:`p_from_phi` and
        the profile. The rest is closed form in the polar basis: ``rho . tau = r r'/|delta'|``
        and ``tau x rho = r^2/|delta'| + R``.

        Examples
        --------
        >>> curve = BallCurve(Butterfly(), 0.01085)
        >>> phi = np.array([0.3, 2.0])
        >>> rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi = curve.terms_at_phi(phi)
        >>> point = curve.at_phi(phi)
        >>> bool(np.allclose(s_phi, point.s_phi, rtol=1e-13) and np.allclose(kappa, point.curvature, rtol=1e-13))
        True
        """
        phi = np.asarray(phi, dtype=float)
        if self._edge_tables is not None:
            index, fraction = self._table_index(phi)
            sin_p, cos_p, r, r1, r2 = (_horner(table, index, fraction) for table in self._edge_tables)
        else:
            r, r1, r2, _, sin_p, cos_p = self.profile.derivatives_and_trig(self.p_from_phi(phi))
        return _ball_terms(sin_p, cos_p, r, r1, r2, self.rolling_radius, np.sqrt)

    def terms_at_phi_scalar(self, phi: float) -> tuple[float, float, float, float, float, float, float]:
        """``(rho_x, rho_y, tau_x, tau_y, kappa, s_phi, s_phiphi)`` at one float phi.

        The same evaluation as :meth:`terms_at_phi` on one float (the tables where they are in
        use, with the same operations, so the two agree to the last bit), in plain floats: the
        path of the controllers, the estimator and the reduced-dynamics integrator.

        Examples
        --------
        >>> curve = BallCurve(Butterfly(), 0.01085)
        >>> curve.terms_at_phi_scalar(0.3) == tuple(float(v[0]) for v in curve.terms_at_phi(np.array([0.3])))
        True
        """
        rows = self._edge_rows
        if rows is not None:
            index, t = self._table_index_scalar(phi)
            row = rows[index]
            # Horner's rule on each of the five quintics, in the order _horner uses.
            sin_p, cos_p, r, r1, r2 = (((((row[k + 5] * t + row[k + 4]) * t + row[k + 3]) * t + row[k + 2]) * t
                                        + row[k + 1]) * t + row[k] for k in (0, 6, 12, 18, 24))
            return _ball_terms(sin_p, cos_p, r, r1, r2, self.rolling_radius, math.sqrt)
        rho_x, rho_y, t_x, t_y, kappa, s_p, _ = self.terms_at_p_scalar(self._p_from_phi_scalar(phi, 1e-14))
        rho_sq = rho_x * rho_x + rho_y * rho_y
        c = t_x * rho_y - t_y * rho_x
        s_phi = rho_sq / c
        # kappa_edge * |delta'| = kappa_rho * s_p, so s_p cancels from at_p's formula.
        s_phiphi = rho_sq * (rho_x * t_x + rho_y * t_y) * (2 * c - rho_sq * kappa) / c**3
        return rho_x, rho_y, t_x, t_y, kappa, s_phi, s_phiphi

    def terms_at_p_scalar(self, p: float) -> tuple[float, float, float, float, float, float, float]:
        """``(rho_x, rho_y, tau_x, tau_y, kappa, s_p, s_pp)`` at one float p.

        The simulator's fast path: plain floats and ``math``, same formulas as
        :meth:`at_p`.
        """
        R = self.rolling_radius
        r, r1, r2, r3 = self.profile.derivatives_scalar(p)
        d_x, d_y, t_x, t_y, kappa, kappa_p, speed, speed_p = _edge_terms(
            r, r1, r2, r3, math.sin(p), math.cos(p), math.sqrt
        )
        stretch = 1 + R * kappa
        return (
            d_x - R * t_y,
            d_y + R * t_x,
            t_x,
            t_y,
            kappa / stretch,
            speed * stretch,
            speed_p * stretch + speed * R * kappa_p,
        )

    def at_phi(self, phi: ArrayLike, with_s: bool = False) -> CurvePoint:
        """Local quantities of rho at ball polar angles phi."""
        phi = np.asarray(phi, dtype=float)
        return self.at_p(self.p_from_phi(phi), with_s=with_s, phi=phi)

    def at_s(self, s: ArrayLike) -> CurvePoint:
        """Local quantities of rho at arc lengths s."""
        return self.at_p(self.p_from_s(s))

    # -- diagnostics -------------------------------------------------------
    def waist_radius_of_curvature(self) -> float:
        """Smallest radius of curvature of a concave part of the edge (inf if convex)."""
        p = self._table_p[:-1]
        kappa = edge_geometry(self.profile, p).curvature
        most_concave = kappa.min()
        return float(1 / -most_concave) if most_concave < 0 else float("inf")

    def __repr__(self):
        return f"BallCurve({self.profile!r}, rolling_radius={self.rolling_radius!r})"
