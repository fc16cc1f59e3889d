"""Geometry of the frame edge and of the ball-centre curve, checked by independent means.

Reference values never come from ``butterfly_edu.geometry`` itself: they come from
closed forms (the circle, the butterfly's waist), from sympy differentiation of the
explicit edge ``delta(p) = r(p) (sin p, cos p)``, from ``scipy.integrate.quad``, from
finite differences of positions, and from the conventions in
``docs/conventions.md``.
"""
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from butterfly_edu.geometry import (
    BallCurve,
    Butterfly,
    CosineSeries,
    GeometryError,
    SampledContour,
    edge_geometry,
)

# icra2015 preset values, typed in from the conventions table (not read from the package).
A_ICRA = 0.1095
B_ICRA = 0.0405
R_ICRA = math.sqrt(16.55e-3**2 - 12.5e-3**2)  # two-edge rolling radius, 10.847 mm
R_NTNU = math.sqrt(16.6e-3**2 - 13.5e-3**2)

RIG_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "rig-logs"
SHAPE_JSON = RIG_DATA / "shape.json"

ANGLES = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


def _rot90(v):
    """``J v`` with ``J = [[0, -1], [1, 0]]``."""
    return np.array([-v[1], v[0]])


# --------------------------------------------------------------------------------------
# Independent reference: sympy differentiation of the explicit butterfly edge
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sym():
    """Lambdified reference geometry of ``r = a - b cos 2p`` and its offset by R.

    Built only from ``delta(p) = r(p) (sin p, cos p)``, the definitions
    ``t = delta'/|delta'|``, ``n = J t``, ``dt/ds = -kappa n`` and ``rho = delta + R n``.
    """
    p, a, b, R = sp.symbols("p a b R", real=True)
    r = a - b * sp.cos(2 * p)
    delta = sp.Matrix([r * sp.sin(p), r * sp.cos(p)])
    d1 = delta.diff(p)
    speed = sp.sqrt(d1.dot(d1))
    t = d1 / speed
    n = sp.Matrix([-t[1], t[0]])
    kappa = -(t.diff(p).dot(n)) / speed
    kappa_p = kappa.diff(p)
    rho = delta + R * n
    rho_p = rho.diff(p)
    s_p = sp.sqrt(rho_p.dot(rho_p))
    tau = rho_p / s_p
    n_rho = sp.Matrix([-tau[1], tau[0]])
    kappa_rho = -(tau.diff(p).dot(n_rho)) / s_p
    kappa_rho_s = kappa_rho.diff(p) / s_p
    phi_p = sp.diff(sp.atan2(rho[0], rho[1]), p)
    s_phi = s_p / phi_p
    s_phiphi = s_phi.diff(p) / phi_p
    args = (p, a, b, R)
    f = lambda e: sp.lambdify(args, e, "numpy", cse=True)  # noqa: E731
    return {
        "delta": f(delta),
        "t": f(t),
        "n": f(n),
        "speed": f(speed),
        "speed_p": f(speed.diff(p)),
        "kappa": f(kappa),
        "kappa_p": f(kappa_p),
        "rho": f(rho),
        "s_p": f(s_p),
        "s_pp": f(s_p.diff(p)),
        "tau": f(tau),
        "kappa_rho": f(kappa_rho),
        "kappa_rho_s": f(kappa_rho_s),
        "s_phi": f(s_phi),
        "s_phiphi": f(s_phiphi),
        "phi_p": f(phi_p),
    }


@pytest.fixture(scope="module")
def icra_curve():
    return BallCurve(Butterfly(A_ICRA, B_ICRA), R_ICRA)


def _ref(sym, name, p, R=R_ICRA):
    return np.asarray(sym[name](p, A_ICRA, B_ICRA, R), dtype=float).reshape(-1)


# --------------------------------------------------------------------------------------
# Circle: closed forms
# --------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(p=ANGLES, r0=st.floats(0.02, 0.3), R=st.floats(0.0, 0.02))
def test_circle_closed_forms(p, r0, R):
    """A circle of radius r0 with a ball of rolling radius R on it: edge curvature 1/r0 > 0,
    outward normal = radial direction (sin p, cos p), phi = p, s_phi = r0 + R, s_phiphi = 0,
    ball-centre curvature 1/(r0 + R)."""
    circle = CosineSeries([r0])
    edge = edge_geometry(circle, p)
    assert float(edge.curvature) == pytest.approx(1 / r0, rel=1e-12)
    assert np.allclose(edge.normal, [math.sin(p), math.cos(p)], atol=1e-14)
    # the tangent along increasing p (clockwise): (cos p, -sin p)
    assert np.allclose(edge.tangent, [math.cos(p), -math.sin(p)], atol=1e-14)
    assert float(edge.curvature_dp) == pytest.approx(0.0, abs=1e-9)
    curve = BallCurve(circle, R)
    point = curve.at_p(p)
    assert float(point.phi) == pytest.approx(p, abs=1e-12)
    assert float(curve.phi_from_p(p)) == pytest.approx(p, abs=1e-12)
    assert float(curve.p_from_phi(p)) == pytest.approx(p, abs=1e-12)
    assert float(point.s_phi) == pytest.approx(r0 + R, rel=1e-12)
    assert float(point.s_phiphi) == pytest.approx(0.0, abs=1e-12)
    assert float(point.curvature) == pytest.approx(1 / (r0 + R), rel=1e-12)
    assert np.allclose(point.rho, (r0 + R) * np.array([math.sin(p), math.cos(p)]), atol=1e-14)
    assert float(point.s) == pytest.approx((r0 + R) * p, rel=1e-12, abs=1e-14)


def test_circle_length_and_sign_convention_by_finite_differences():
    """Circle r0 = 0.1, R = 0.01: length 2 pi (r0 + R); and dt/ds = -kappa n with
    n = J t is checked on finite differences of the tangent of the explicit circle,
    so a convex arc has kappa > 0 (conventions)."""
    r0, R = 0.1, 0.01
    curve = BallCurve(CosineSeries([r0]), R)
    assert curve.length == pytest.approx(2 * math.pi * (r0 + R), rel=1e-13)
    assert curve.waist_radius_of_curvature() == math.inf
    p, h = 0.7, 1e-5
    tangent = lambda q: np.array([math.cos(q), -math.sin(q)])  # d/dp (sin, cos) normalised  # noqa: E731
    dt_ds = (tangent(p + h) - tangent(p - h)) / (2 * h) / r0
    n = _rot90(tangent(p))
    kappa_fd = -dt_ds @ n
    assert kappa_fd == pytest.approx(1 / r0, rel=1e-8)
    assert float(edge_geometry(CosineSeries([r0]), p).curvature) == pytest.approx(kappa_fd, rel=1e-8)


# --------------------------------------------------------------------------------------
# Butterfly against sympy
# --------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(p=ANGLES)
def test_butterfly_edge_matches_sympy(sym, p):
    """icra2015 butterfly r = 0.1095 - 0.0405 cos 2p: tangent, outward normal, signed
    curvature, d kappa/dp, |delta'| and its derivative equal sympy's differentiation of
    delta(p) = r(p)(sin p, cos p)."""
    edge = edge_geometry(Butterfly(A_ICRA, B_ICRA), p)
    assert np.allclose(edge.delta, _ref(sym, "delta", p), atol=1e-15)
    assert np.allclose(edge.tangent, _ref(sym, "t", p), atol=1e-13)
    assert np.allclose(edge.normal, _ref(sym, "n", p), atol=1e-13)
    assert float(edge.curvature) == pytest.approx(_ref(sym, "kappa", p)[0], rel=1e-10, abs=1e-10)
    assert float(edge.curvature_dp) == pytest.approx(_ref(sym, "kappa_p", p)[0], rel=1e-9, abs=1e-8)
    assert float(edge.speed) == pytest.approx(_ref(sym, "speed", p)[0], rel=1e-12)
    assert float(edge.speed_dp) == pytest.approx(_ref(sym, "speed_p", p)[0], rel=1e-10, abs=1e-14)


@settings(max_examples=60, deadline=None)
@given(p=ANGLES)
def test_ball_curve_matches_sympy(sym, icra_curve, p):
    """Ball centre of the icra2015 robot (R = 10.85 mm): rho, its tangent, curvature,
    d kappa/ds, ds/dp, d^2s/dp^2, ds/dphi and d^2s/dphi^2 equal sympy's differentiation of
    rho = delta + R J delta'/|delta'| and phi = atan2(rho_x, rho_y)."""
    pt = icra_curve.at_p(p)
    assert np.allclose(pt.rho, _ref(sym, "rho", p), atol=1e-15)
    assert np.allclose(pt.tangent, _ref(sym, "tau", p), atol=1e-12)
    assert float(pt.curvature) == pytest.approx(_ref(sym, "kappa_rho", p)[0], rel=1e-9, abs=1e-9)
    assert float(pt.curvature_ds) == pytest.approx(_ref(sym, "kappa_rho_s", p)[0], rel=1e-8, abs=1e-7)
    assert float(pt.s_p) == pytest.approx(_ref(sym, "s_p", p)[0], rel=1e-12)
    assert float(pt.s_pp) == pytest.approx(_ref(sym, "s_pp", p)[0], rel=1e-9, abs=1e-13)
    assert float(pt.s_phi) == pytest.approx(_ref(sym, "s_phi", p)[0], rel=1e-11)
    assert float(pt.s_phiphi) == pytest.approx(_ref(sym, "s_phiphi", p)[0], rel=1e-9, abs=1e-12)
    rho = _ref(sym, "rho", p)
    phi_ref = math.atan2(rho[0], rho[1])
    assert math.remainder(float(pt.phi) - phi_ref, 2 * math.pi) == pytest.approx(0.0, abs=1e-13)


def test_butterfly_waist_radius_of_curvature_closed_form(sym, icra_curve):
    """At the waist p = 0 of r = a - b cos 2p we have r' = 0, r'' = 4b, so
    kappa = (r - r'')/r^2 and the radius of curvature is r0^2/(4b - r0), r0 = a - b:
    about 51.2 mm for the icra2015 frame, concave (kappa < 0)."""
    r0 = A_ICRA - B_ICRA
    expected = r0**2 / (4 * B_ICRA - r0)
    assert expected == pytest.approx(0.0512, abs=1e-4)
    assert _ref(sym, "kappa", 0.0)[0] == pytest.approx(-1 / expected, rel=1e-12)  # sympy agrees
    for p in (0.0, math.pi):
        assert float(edge_geometry(Butterfly(A_ICRA, B_ICRA), p).curvature) == pytest.approx(-1 / expected, rel=1e-12)
    assert icra_curve.waist_radius_of_curvature() == pytest.approx(expected, rel=1e-10)


def test_butterfly_stretch_range(sym, icra_curve):
    """The edge-arc/centre-arc factor 1 + R kappa on the icra2015 butterfly with
    R = 10.85 mm ranges over about 0.79 .. 1.15 (conventions), and it is the ratio of
    finite-difference arc elements |d rho| / |d delta| of the explicit curves."""
    p = np.linspace(0, 2 * np.pi, 4001)
    stretch = 1 + R_ICRA * _ref(sym, "kappa", p)
    assert stretch.min() == pytest.approx(0.79, abs=0.005)
    assert stretch.max() == pytest.approx(1.15, abs=0.005)
    assert icra_curve.min_stretch == pytest.approx(stretch.min(), rel=1e-6)
    # |d rho| / |d delta| by finite differences of explicit positions, rho = delta + R n_fd.
    h = 1e-4
    for q in (0.0, 0.4, math.pi / 2, 2.5):
        d_rho = _rho_fd(q + h) - _rho_fd(q - h)
        d_delta = _delta(q + h) - _delta(q - h)
        ratio = np.linalg.norm(d_rho) / np.linalg.norm(d_delta)
        pt = icra_curve.at_p(q)
        assert ratio == pytest.approx(1 + R_ICRA * _ref(sym, "kappa", q)[0], rel=1e-6)
        assert float(pt.s_p / edge_geometry(Butterfly(A_ICRA, B_ICRA), q).speed) == pytest.approx(ratio, rel=1e-6)


def _delta(p, a=A_ICRA, b=B_ICRA):
    """Explicit butterfly edge point, written out by hand."""
    r = a - b * np.cos(2 * p)
    return np.array([r * np.sin(p), r * np.cos(p)])


def _rho_fd(p, R=R_ICRA, h=1e-6):
    """Ball centre from the explicit edge with the normal from a central difference."""
    d = _delta(p + h) - _delta(p - h)
    t = d / np.linalg.norm(d, axis=0)
    return _delta(p) + R * _rot90(t)


# --------------------------------------------------------------------------------------
# Arc length
# --------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(p=st.floats(-7.0, 7.0))
def test_arc_length_matches_quadrature(sym, icra_curve, p):
    """Arc length of the icra2015 ball-centre curve from p = 0: the spectral s_from_p
    equals scipy quad of |d rho/dp| (sympy), also for negative p and past a turn."""
    integrand = lambda q: float(sym["s_p"](q, A_ICRA, B_ICRA, R_ICRA))  # noqa: E731
    expected, _ = integrate.quad(integrand, 0.0, p, epsabs=1e-14, epsrel=1e-13, limit=400)
    assert float(icra_curve.s_from_p(p)) == pytest.approx(expected, rel=1e-11, abs=1e-13)


def test_length_matches_quadrature_and_polyline(sym, icra_curve):
    """Length of the icra2015 ball-centre curve: quad of |d rho/dp| over one turn,
    and the length of a dense polyline through finite-difference ball centres."""
    integrand = lambda q: float(sym["s_p"](q, A_ICRA, B_ICRA, R_ICRA))  # noqa: E731
    expected, _ = integrate.quad(integrand, 0.0, 2 * math.pi, epsabs=1e-14, epsrel=1e-13, limit=400)
    assert icra_curve.length == pytest.approx(expected, rel=1e-12)
    p = np.linspace(0, 2 * np.pi, 40001)
    rho = _rho_fd(p)
    polyline = np.sum(np.linalg.norm(np.diff(rho, axis=1), axis=0))
    assert icra_curve.length == pytest.approx(polyline, rel=1e-7)
    # the ball-centre length is not the edge length (coin-rotation effect)
    edge_length, _ = integrate.quad(lambda q: float(sym["speed"](q, A_ICRA, B_ICRA, 0.0)), 0, 2 * math.pi)
    assert abs(icra_curve.length - edge_length) > 1e-3


@settings(max_examples=30, deadline=None)
@given(p=st.floats(-7.0, 7.0), turns=st.integers(-3, 3))
def test_arc_length_continues_past_a_turn(icra_curve, p, turns):
    """Going once more around the frame adds one curve length: s(p + 2 pi k) = s(p) + k L.
    By the frame's left-right symmetry r(-p) = r(p), s is odd: s(-p) = -s(p)."""
    L = icra_curve.length
    assert float(icra_curve.s_from_p(p + 2 * math.pi * turns)) == pytest.approx(
        float(icra_curve.s_from_p(p)) + turns * L, rel=1e-12, abs=1e-12
    )
    assert float(icra_curve.s_from_p(-p)) == pytest.approx(-float(icra_curve.s_from_p(p)), abs=1e-13)


# --------------------------------------------------------------------------------------
# Maps between p, phi and s
# --------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(p=st.floats(-20.0, 20.0))
def test_phi_from_p_is_polar_angle_of_explicit_ball_centre(icra_curve, p):
    """phi is the polar angle atan2(rho_x, rho_y) of the ball centre (from the explicit
    edge, normal by finite differences), continued so that phi(p + 2pi) = phi(p) + 2pi."""
    rho = _rho_fd(p)
    phi = float(icra_curve.phi_from_p(p))
    assert math.remainder(phi - math.atan2(rho[0], rho[1]), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert float(icra_curve.phi_from_p(p + 2 * math.pi)) == pytest.approx(phi + 2 * math.pi, abs=1e-12)
    # continuity: the unwrapped branch stays within a small step of p
    assert abs(phi - p) < 0.5


def test_phi_from_p_is_continuous_over_turns(icra_curve):
    """Over three turns forwards and backwards, phi(p) increases monotonically with no 2 pi jumps."""
    p = np.linspace(-3 * 2 * np.pi, 3 * 2 * np.pi, 20001)
    phi = icra_curve.phi_from_p(p)
    steps = np.diff(phi)
    assert np.all(steps > 0)
    assert steps.max() < 10 * (p[1] - p[0])
    assert phi[-1] - phi[0] == pytest.approx(12 * np.pi, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(x=st.floats(-20.0, 20.0))
def test_round_trips(icra_curve, x):
    """p -> phi -> p, phi -> s -> phi and s -> p -> s are identities, over several turns
    and for negative angles."""
    assert float(icra_curve.p_from_phi(icra_curve.phi_from_p(x))) == pytest.approx(x, abs=1e-11)
    assert float(icra_curve.phi_from_s(icra_curve.s_from_phi(x))) == pytest.approx(x, abs=1e-11)
    s = x * 0.1
    assert float(icra_curve.s_from_p(icra_curve.p_from_s(s))) == pytest.approx(s, abs=1e-12)


def test_maps_preserve_array_shapes(icra_curve):
    """A (3, 4) grid of angles gives (3, 4) arrays from every map, and (2, 3, 4) vectors."""
    x = np.linspace(-9, 9, 12).reshape(3, 4)
    for f in (
        icra_curve.phi_from_p, icra_curve.p_from_phi, icra_curve.s_from_p,
        icra_curve.p_from_s, icra_curve.s_from_phi, icra_curve.phi_from_s,
    ):
        assert f(x).shape == (3, 4), f.__name__
    assert np.allclose(icra_curve.p_from_phi(icra_curve.phi_from_p(x)), x, atol=1e-11)
    pt = icra_curve.at_phi(x)
    assert pt.rho.shape == (2, 3, 4)
    assert pt.curvature.shape == (3, 4)
    assert pt.s_phiphi.shape == (3, 4)
    assert icra_curve.at_s(x * 0.1).s.shape == (3, 4)
    # entry-wise equal to scalar evaluation
    assert float(pt.s_phi[1, 2]) == pytest.approx(float(icra_curve.at_phi(x[1, 2]).s_phi), rel=1e-13)


def _d1(f, x, h):
    return (-f(x + 2 * h) + 8 * f(x + h) - 8 * f(x - h) + f(x - 2 * h)) / (12 * h)


def _d2(f, x, h):
    return (-f(x + 2 * h) + 16 * f(x + h) - 30 * f(x) + 16 * f(x - h) - f(x - 2 * h)) / (12 * h * h)


@settings(max_examples=30, deadline=None)
@given(phi=st.floats(-7.0, 7.0))
def test_s_phi_and_s_phiphi_match_finite_differences(icra_curve, phi):
    """ds/dphi and d^2s/dphi^2 of the icra2015 ball-centre curve (closed forms) equal
    5-point finite differences of the arc length s(phi) (quadrature + Newton inversion)."""
    s = lambda x: float(icra_curve.s_from_phi(x))  # noqa: E731
    pt = icra_curve.at_phi(phi)
    assert float(pt.s_phi) == pytest.approx(_d1(s, phi, 1e-3), rel=1e-8)
    assert float(pt.s_phiphi) == pytest.approx(_d2(s, phi, 2e-3), abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(s=st.floats(-1.5, 1.5))
def test_curvature_ds_matches_finite_differences(icra_curve, s):
    """d kappa/ds of the ball-centre curve equals a finite difference of kappa(s) along s."""
    kappa = lambda x: float(icra_curve.at_s(x).curvature)  # noqa: E731
    expected = _d1(kappa, s, 2e-4)
    assert float(icra_curve.at_s(s).curvature_ds) == pytest.approx(expected, rel=1e-5, abs=1e-3)


@settings(max_examples=30, deadline=None)
@given(s=st.floats(-1.5, 1.5))
def test_frenet_rules_along_s(icra_curve, s):
    """Frenet rules used by the symbolic model, on the numeric curve by finite differences:
    d rho/ds = tau, d tau/ds = -kappa n (so d zeta/ds = -kappa), d(rho.tau)/ds = 1 - kappa rho.n,
    d(rho.n)/ds = kappa rho.tau."""
    pt = icra_curve.at_s(s)
    h = 1e-4
    rho = lambda x: icra_curve.at_s(x).rho  # noqa: E731
    tau = lambda x: icra_curve.at_s(x).tangent  # noqa: E731
    assert np.allclose(_d1(rho, s, h), pt.tangent, atol=1e-9)
    assert np.allclose(_d1(tau, s, h), -pt.curvature * pt.normal, atol=1e-6)
    rt = lambda x: float(icra_curve.at_s(x).rho_dot_tangent)  # noqa: E731
    rn = lambda x: float(icra_curve.at_s(x).rho_dot_normal)  # noqa: E731
    assert _d1(rt, s, h) == pytest.approx(float(1 - pt.curvature * pt.rho_dot_normal), rel=1e-7, abs=1e-7)
    assert _d1(rn, s, h) == pytest.approx(float(pt.curvature * pt.rho_dot_tangent), rel=1e-7, abs=1e-7)


# --------------------------------------------------------------------------------------
# The offset curve
# --------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(p=ANGLES)
def test_rho_is_the_offset_curve(icra_curve, p):
    """The ball centre is R from the edge along the outward normal: |rho - delta| = R,
    (rho - delta) is perpendicular to a finite-difference edge tangent and points away
    from the curve's inside (same side as J t), and the tangent of rho (finite
    differences of rho) is parallel to the edge tangent."""
    rho = icra_curve.rho_at_p(p)
    delta = _delta(p)
    offset = rho - delta
    assert np.linalg.norm(offset) == pytest.approx(R_ICRA, rel=1e-12)
    h = 1e-6
    t_fd = _delta(p + h) - _delta(p - h)
    t_fd /= np.linalg.norm(t_fd)
    assert offset @ t_fd == pytest.approx(0.0, abs=1e-11)
    assert offset @ _rot90(t_fd) == pytest.approx(R_ICRA, rel=1e-9)
    tau_fd = icra_curve.rho_at_p(p + h) - icra_curve.rho_at_p(p - h)
    tau_fd /= np.linalg.norm(tau_fd)
    assert np.allclose(tau_fd, t_fd, atol=1e-8)


def test_outward_normal_points_away_from_axis_on_butterfly(icra_curve):
    """On the butterfly (star-shaped about the axis), the outward normal has a positive
    radial component everywhere: n . delta > 0."""
    p = np.linspace(0, 2 * np.pi, 721)
    edge = edge_geometry(Butterfly(A_ICRA, B_ICRA), p)
    assert np.all(np.sum(edge.normal * _delta(p), axis=0) > 0)


# --------------------------------------------------------------------------------------
# terms_at_phi: the force map's geometry (phi tables where they are exact enough)
# --------------------------------------------------------------------------------------
TERM_NAMES = ("rho_x", "rho_y", "tau_x", "tau_y", "kappa", "s_phi", "s_phiphi")


def _assert_terms_close(got, expected, rtol, where):
    """Each of the seven terms to ``rtol`` of its largest size over the points."""
    for name, value, reference in zip(TERM_NAMES, got, expected):
        error = np.max(np.abs(np.asarray(value) - reference)) / np.max(np.abs(reference))
        assert error < rtol, f"{name} {where}: {error:.2e} of its size"


def test_terms_at_phi_match_the_symbolic_butterfly_over_several_turns(sym, icra_curve):
    """The seven terms at phi of 4001 edge angles p in [-7, 7], against sympy's derivatives of
    the explicit edge at the same p (phi from rho by atan2): no p(phi) inversion in the
    reference. The butterfly's tables are in use (measured error below 1e-13)."""
    assert icra_curve.edge_table_error < 1e-13
    p = np.linspace(-7.0, 7.0, 4001)
    rho = np.asarray(sym["rho"](p, A_ICRA, B_ICRA, R_ICRA), dtype=float).reshape(2, -1)
    phi = p + np.remainder(np.arctan2(rho[0], rho[1]) - p + np.pi, 2 * np.pi) - np.pi  # phi - p is small
    tau = np.asarray(sym["tau"](p, A_ICRA, B_ICRA, R_ICRA), dtype=float).reshape(2, -1)
    expected = (rho[0], rho[1], tau[0], tau[1], _ref(sym, "kappa_rho", p), _ref(sym, "s_phi", p),
                _ref(sym, "s_phiphi", p))
    _assert_terms_close(icra_curve.terms_at_phi(phi), expected, 1e-12, "against sympy")


def test_terms_at_phi_match_the_exact_path_on_the_ntnu2021_series():
    """The 16-term ntnu2021 edge: the tables against at_phi of each phi alone (a scalar Newton
    inversion from a linear guess and the closed-form maps), 2000 random phi over three turns."""
    from butterfly_edu import preset

    params = preset("ntnu2021")
    curve = BallCurve(params.shape, params.rolling_radius)
    assert curve.edge_table_error < 1e-13
    phi = np.random.default_rng(5).uniform(-3 * np.pi, 3 * np.pi, 2000)
    points = [curve.at_phi(float(x)) for x in phi]
    expected = (np.array([pt.rho[0] for pt in points]), np.array([pt.rho[1] for pt in points]),
                np.array([pt.tangent[0] for pt in points]), np.array([pt.tangent[1] for pt in points]),
                np.array([pt.curvature for pt in points]), np.array([pt.s_phi for pt in points]),
                np.array([pt.s_phiphi for pt in points]))
    _assert_terms_close(curve.terms_at_phi(phi), expected, 1e-12, "against at_phi")


@settings(max_examples=20, deadline=None)
@given(r0=st.floats(0.02, 0.3), R=st.floats(0.0, 0.02))
def test_terms_at_phi_on_a_circle_are_its_closed_forms(r0, R):
    """Circle r0 with a ball of rolling radius R: rho = (r0 + R)(sin phi, cos phi),
    tau = (cos phi, -sin phi), kappa = 1/(r0 + R), s_phi = r0 + R, s_phiphi = 0."""
    curve = BallCurve(CosineSeries([r0]), R)
    phi = np.linspace(-8.0, 8.0, 1001)
    ell = r0 + R
    got = curve.terms_at_phi(phi)
    expected = (ell * np.sin(phi), ell * np.cos(phi), np.cos(phi), -np.sin(phi), np.full_like(phi, 1 / ell),
                np.full_like(phi, ell))
    _assert_terms_close(got[:6], expected, 1e-13, "on a circle")
    assert np.max(np.abs(got[6])) < 1e-13 * ell


def test_terms_at_phi_fall_back_to_the_exact_path_where_the_tables_are_not_exact_enough(sampled_icra):
    """A quintic spline's fourth derivative jumps at its knots, so its phi tables miss the
    1e-13 bar (a cubic spline has no fourth derivative at all): terms_at_phi then inverts
    phi -> p and evaluates the spline, and still agrees with at_phi's closed forms."""
    q = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    quintic = SampledContour(*_delta(q), smoothing=0.0)
    from scipy import interpolate

    cubic_tck = interpolate.splrep(np.append(q, 2 * np.pi), np.append(np.hypot(*_delta(q)), A_ICRA - B_ICRA),
                                   k=3, s=0, per=1)
    cubic = SampledContour.from_spline(cubic_tck[0], cubic_tck[1], 3)
    phi = np.linspace(-4.0, 4.0, 777)
    for profile in (quintic, cubic):
        curve = BallCurve(profile, R_ICRA)
        assert curve.edge_table_error > 1e-13  # the fallback is what this test exercises
        point = curve.at_phi(phi)
        expected = (point.rho[0], point.rho[1], point.tangent[0], point.tangent[1], point.curvature,
                    point.s_phi, point.s_phiphi)
        _assert_terms_close(curve.terms_at_phi(phi), expected, 1e-13, f"degree-{profile.spline()[2]} spline")


def test_terms_at_phi_scalar_is_the_array_path_to_the_last_bit(icra_curve):
    """The controllers' and the estimator's scalar terms_at_phi_scalar reads the same phi tables
    with the same operations as terms_at_phi (whose error against the exact evaluation the two
    tests above bound): equal bit for bit at 3000 phi over six turns, on both presets."""
    from butterfly_edu import preset

    params = preset("ntnu2021")
    phi = np.random.default_rng(7).uniform(-6 * np.pi, 6 * np.pi, 3000)
    for curve in (icra_curve, BallCurve(params.shape, params.rolling_radius)):
        assert curve.edge_table_error < 1e-13
        scalar = np.array([curve.terms_at_phi_scalar(float(x)) for x in phi]).T
        assert np.array_equal(scalar, np.array(curve.terms_at_phi(phi)))


def test_terms_at_phi_scalar_without_tables_inverts_phi_exactly(sampled_icra):
    """Without phi tables (a quintic spline, whose fourth derivative jumps) the scalar path inverts
    phi -> p by Newton's method from the quintic Hermite guess: the seven terms against at_phi's
    array inversion and closed forms, and p against phi_from_p, to rounding."""
    q = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    curve = BallCurve(SampledContour(*_delta(q), smoothing=0.0), R_ICRA)
    assert curve.edge_table_error > 1e-13
    phi = np.linspace(-4.0, 4.0, 97)
    point = curve.at_phi(phi)
    expected = (point.rho[0], point.rho[1], point.tangent[0], point.tangent[1], point.curvature,
                point.s_phi, point.s_phiphi)
    scalar = np.array([curve.terms_at_phi_scalar(float(x)) for x in phi]).T
    _assert_terms_close(scalar, expected, 1e-13, "scalar, no tables")
    p = np.array([curve.p_from_phi(float(x)) for x in phi])
    assert np.max(np.abs(curve.phi_from_p(p) - phi)) < 1e-13


def test_p_from_phi_inverts_phi_from_p_over_many_turns(icra_curve):
    """The p table holds the periodic part of p(phi): far turns (|phi| up to 60) invert to 1e-13."""
    p = np.linspace(-60.0, 60.0, 20001)
    assert np.max(np.abs(icra_curve.p_from_phi(icra_curve.phi_from_p(p)) - p)) < 1e-13


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------
def test_rolling_radius_beyond_waist_curvature_is_rejected():
    """A ball with R = 60 mm cannot roll over the icra2015 waist (radius of curvature
    51.2 mm): the offset curve cusps, and the error names p near the waist and the radius."""
    with pytest.raises(GeometryError) as info:
        BallCurve(Butterfly(A_ICRA, B_ICRA), 0.06)
    message = str(info.value)
    match = re.search(r"p = (-?[\d.]+) rad", message)
    assert match, message
    p_bad = float(match.group(1))
    assert abs(math.remainder(p_bad, math.pi)) < 0.05, message  # a waist: p = 0 or pi
    match = re.search(r"radius of curvature (-?[\d.eE+-]+) m", message)
    assert match, message
    assert float(match.group(1)) == pytest.approx(0.0512, rel=2e-3), message


def test_rolling_radius_just_below_waist_curvature_is_accepted():
    """R = 50 mm is still below the 51.2 mm waist radius: a valid (if extreme) curve
    whose smallest stretch 1 - R/51.2 mm is positive."""
    curve = BallCurve(Butterfly(A_ICRA, B_ICRA), 0.050)
    r0 = A_ICRA - B_ICRA
    assert curve.min_stretch == pytest.approx(1 - 0.050 / (r0**2 / (4 * B_ICRA - r0)), rel=1e-6)


@pytest.mark.parametrize("R", [-1e-3, float("nan"), float("inf")])
def test_bad_rolling_radius_is_rejected(R):
    """A negative, NaN or infinite rolling radius is a GeometryError naming the rolling radius."""
    with pytest.raises(GeometryError, match="rolling radius"):
        BallCurve(Butterfly(A_ICRA, B_ICRA), R)


def test_negative_radius_profile_is_rejected():
    """r(p) = 0.05 - 0.1 cos 2p is negative around p = 0 (r(0) = -0.05): not a frame edge."""
    with pytest.raises(GeometryError, match="positive") as info:
        BallCurve(CosineSeries([0.05, -0.1]), 0.01)
    assert "-0.05" in str(info.value)


@pytest.mark.parametrize("a, b", [(0.04, 0.05), (0.05, 0.05), (0.05, -0.06), (float("nan"), 0.01)])
def test_butterfly_needs_a_greater_than_b(a, b):
    """Butterfly(a, b) with a <= |b| would pass through the axis: GeometryError naming a and b."""
    with pytest.raises(GeometryError, match="a > ") as info:
        Butterfly(a, b)
    assert f"a={float(a)}" in str(info.value) and f"b={float(b)}" in str(info.value)


def test_profile_must_be_a_polar_profile():
    """A plain function is not accepted as a frame shape."""
    with pytest.raises(GeometryError, match="PolarProfile"):
        BallCurve(lambda p: 0.1, 0.01)


@pytest.mark.parametrize("coefficients", [[], [[0.1, 0.01]], [0.1, float("nan")]])
def test_bad_cosine_coefficients_are_rejected(coefficients):
    """An empty, 2-D or NaN coefficient list is a GeometryError."""
    with pytest.raises(GeometryError, match="cosine coefficients"):
        CosineSeries(coefficients)


# --------------------------------------------------------------------------------------
# SampledContour
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sampled_icra():
    """The icra2015 butterfly sampled at 2000 points, as from a digitised contour."""
    q = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    x, y = _delta(q)
    return x, y


def test_sampled_contour_interpolating_matches_butterfly(sampled_icra):
    """An interpolating spline (smoothing = 0) through 2000 exact samples of the icra2015
    butterfly reproduces its radius to 1e-12 m and its curvature to 1e-6 (relative to the
    largest |kappa|) everywhere, including the waist's -1/51.2 mm."""
    contour = SampledContour(*sampled_icra, smoothing=0.0)
    p = np.linspace(-1.0, 2 * np.pi + 1.0, 3001)
    assert np.allclose(contour.radius(p), A_ICRA - B_ICRA * np.cos(2 * p), atol=1e-12)
    k_ref = edge_geometry(Butterfly(A_ICRA, B_ICRA), p).curvature
    k = edge_geometry(contour, p).curvature
    assert np.max(np.abs(k - k_ref)) < 1e-6 * np.max(np.abs(k_ref))
    r0 = A_ICRA - B_ICRA
    assert BallCurve(contour, R_ICRA).waist_radius_of_curvature() == pytest.approx(r0**2 / (4 * B_ICRA - r0), rel=1e-6)


def test_sampled_contour_default_smoothing_matches_butterfly(sampled_icra):
    """With the default smoothing (1e-10 m^2 mean-squared residual, i.e. ~10 um RMS), the
    spline through the 2000 exact icra2015 samples stays within 50 um of the radius, and
    its curvature within 0.5 % of the analytic one at the waists (p = 0, pi) and the lobe
    tops (p = pi/2, 3 pi/2), and within 1 % of the largest |kappa| everywhere."""
    contour = SampledContour(*sampled_icra)
    p = np.linspace(0, 2 * np.pi, 3001)
    assert np.max(np.abs(contour.radius(p) - (A_ICRA - B_ICRA * np.cos(2 * p)))) < 5e-5
    k_ref = edge_geometry(Butterfly(A_ICRA, B_ICRA), p).curvature
    assert np.max(np.abs(edge_geometry(contour, p).curvature - k_ref)) < 1e-2 * np.max(np.abs(k_ref))
    special = np.array([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    k_ref = edge_geometry(Butterfly(A_ICRA, B_ICRA), special).curvature
    assert np.allclose(edge_geometry(contour, special).curvature, k_ref, rtol=5e-3)
    r0 = A_ICRA - B_ICRA
    assert float(edge_geometry(contour, 0.0).curvature) == pytest.approx(-(4 * B_ICRA - r0) / r0**2, rel=5e-3)


def test_sampled_contour_order_and_duplicates_do_not_matter(sampled_icra):
    """The same points shuffled, with the closing point repeated, give the same spline."""
    x, y = sampled_icra
    rng = np.random.default_rng(1)
    order = rng.permutation(x.size)
    xs, ys = np.append(x[order], x[0]), np.append(y[order], y[0])
    p = np.linspace(0, 2 * np.pi, 101)
    assert np.allclose(SampledContour(xs, ys, smoothing=0).radius(p), SampledContour(x, y, smoothing=0).radius(p), atol=1e-12)


@pytest.mark.parametrize(
    "x, y",
    [
        (np.ones(20), np.ones(21)),  # mismatched lengths
        (np.ones(10), np.ones(10)),  # too few points
        (np.append(np.ones(19), np.nan), np.ones(20)),  # NaN
        (np.ones((4, 5)), np.ones((4, 5))),  # not 1-D
    ],
    ids=["mismatched", "too-few", "nan", "2d"],
)
def test_sampled_contour_bad_inputs(x, y):
    """Mismatched, too short, non-finite or 2-D contour arrays are GeometryErrors."""
    with pytest.raises(GeometryError, match="contour"):
        SampledContour(x, y)


def test_sampled_contour_through_axis_is_rejected():
    """A contour point on the motor axis (r = 0) has no polar angle: GeometryError."""
    q = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    x, y = _delta(q)
    x[3], y[3] = 0.0, 0.0
    with pytest.raises(GeometryError, match="axis"):
        SampledContour(x, y)


# --------------------------------------------------------------------------------------
# Rig data
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rig_contour():
    if not SHAPE_JSON.is_file():
        pytest.skip(f"rig data not found at ../shared/data/rig-logs: {SHAPE_JSON} is absent")
    data = json.loads(SHAPE_JSON.read_text())
    xy = np.asarray(data["shape"], dtype=float).reshape(-1, 2)
    return xy[:, 0], xy[:, 1]


def test_rig_contour_waist_radius_of_curvature(rig_contour):
    """The 2021 rig's digitised contour has a shallow waist dip of radius of curvature
    ~175 mm (conventions): at both waists, p = 0 and p = pi, within 10 %, for the
    default smoothing and for an interpolating spline."""
    for smoothing in (1e-10, 0.0):
        contour = SampledContour(*rig_contour, smoothing=smoothing)
        kappa = edge_geometry(contour, np.array([0.0, math.pi])).curvature
        assert np.all(kappa < 0), "the waist must be concave"
        assert -1 / kappa == pytest.approx([0.175, 0.175], rel=0.10)


def test_rig_contour_interpolated_waist_is_a_175_mm_arc(rig_contour):
    """Interpolating the rig contour (smoothing = 0): across the whole waist dip
    (|p| < 0.35 rad around p = 0 and p = pi) the radius of curvature is 175-177 mm,
    and the ball curve's waist diagnostic (smallest concave radius) is ~175.7 mm."""
    contour = SampledContour(*rig_contour, smoothing=0.0)
    p = np.concatenate([np.linspace(-0.35, 0.35, 141), np.linspace(math.pi - 0.35, math.pi + 0.35, 141)])
    radius = -1 / edge_geometry(contour, p).curvature
    assert radius.min() > 0.174 and radius.max() < 0.178
    assert BallCurve(contour, R_NTNU).waist_radius_of_curvature() == pytest.approx(0.1757, rel=5e-3)


def test_rig_contour_default_smoothing_keeps_waist_curvature(rig_contour):
    """A user builds ``SampledContour(x, y)`` from the rig contour with the default
    smoothing. The contour's waist is a ~175.7 mm arc (see the interpolating test), and the
    free-oscillation period depends directly on it (conventions), so across the dip
    (|p| < 0.35 rad around both waists) the spline's radius of curvature should stay within
    5 % of 175.7 mm, and ``waist_radius_of_curvature`` within 5 % as well.

    Fails with the library's default smoothing = 1e-10 m^2: the radius of curvature ripples
    between ~157 and ~191 mm and waist_radius_of_curvature() reports ~157 mm (-10.5 %);
    smoothing = 1e-12 keeps it within 175-177 mm."""
    contour = SampledContour(*rig_contour)
    p = np.concatenate([np.linspace(-0.35, 0.35, 141), np.linspace(math.pi - 0.35, math.pi + 0.35, 141)])
    radius = -1 / edge_geometry(contour, p).curvature
    assert radius.min() > 0.95 * 0.1757 and radius.max() < 1.05 * 0.1757, (radius.min(), radius.max())
    assert BallCurve(contour, R_NTNU).waist_radius_of_curvature() == pytest.approx(0.1757, rel=0.05)


def test_rig_contour_is_reproduced_by_spline(rig_contour):
    """The default-smoothing spline of the rig contour passes within 0.1 mm of every
    contour point (the smoothing budget is ~10 um RMS)."""
    x, y = rig_contour
    contour = SampledContour(x, y)
    assert np.max(np.abs(contour.radius(np.arctan2(x, y)) - np.hypot(x, y))) < 1e-4


@pytest.mark.parametrize("preset", ["icra2015", "ntnu2021"])
def test_p_from_phi_on_many_turns_matches_newton_and_inverts_phi_from_p(preset):
    """The fast map (quintic Hermite table, no Newton step when the table is accurate enough)
    against two independent answers: plain Newton iterations from a crude first guess, and the
    forward map phi_from_p, on 20,000 random angles over five turns either way."""
    from butterfly_edu.robot import ButterflyRobot

    curve = ButterflyRobot.preset(preset).curve
    phi = np.random.default_rng(3).uniform(-5 * 2 * np.pi, 5 * 2 * np.pi, 20_000)
    p = curve.p_from_phi(phi)
    assert np.max(np.abs(curve.phi_from_p(p) - phi)) < 1e-12
    newton = phi.copy()  # Newton on the public forward map from the crude guess p = phi
    for _ in range(40):
        point = curve.at_p(newton, with_s=False)
        newton = newton - (curve.phi_from_p(newton) - phi) * point.s_phi / point.s_p  # dp/dphi = s_phi / s_p
    assert np.max(np.abs(p - newton)) < 1e-13


def test_cosine_series_derivatives_by_recurrence_match_direct_trig():
    """cos 2kp, sin 2kp by angle addition against numpy's trig, on a 40-term series."""
    coefficients = np.random.default_rng(5).normal(0, 1e-3, 40)
    coefficients[0] = 0.2
    series = CosineSeries(coefficients)
    p = np.linspace(-20, 20, 2001)
    w = 2.0 * np.arange(coefficients.size)
    phase = np.multiply.outer(p, w)
    direct = (np.cos(phase) @ coefficients, -(np.sin(phase) @ (coefficients * w)),
              -(np.cos(phase) @ (coefficients * w**2)), np.sin(phase) @ (coefficients * w**3))
    for ours, expected in zip(series.derivatives(p), direct):
        assert np.allclose(ours, expected, rtol=0, atol=1e-12 * np.max(np.abs(expected)))


def test_cosine_series_scalar_derivatives_match_the_vector_path():
    """The simulators' float path (angle addition in pure Python) against the array path."""
    coefficients = np.random.default_rng(6).normal(0, 1e-3, 17)
    coefficients[0], coefficients[3] = 0.15, 0.0  # a zero term in the middle is stepped through
    series = CosineSeries(coefficients)
    w = 2.0 * np.arange(coefficients.size)
    scale = [np.sum(np.abs(coefficients) * w**n) for n in range(4)]  # the size of the terms that cancel
    for p in np.linspace(-12, 12, 97):
        scalar = series.derivatives_scalar(float(p))
        vector = [float(v) for v in series.derivatives(np.array(p))]
        for n in range(4):
            assert abs(scalar[n] - vector[n]) <= 1e-14 * scale[n], (p, n)
