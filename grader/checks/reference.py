"""Reference answers, derived from the library's primitives (never from the slides).

Numeric references come straight from ``butterfly_edu`` (geometry, presets,
contact forces). The symbolic ones are assembled from ``butterfly_edu.symbolic``
building blocks without its slow simplification; ``tests/test_grader_checks.py``
checks that they equal ``lecture_model()``, ``rolling_model()`` and the
library's numeric forces, so the grader and the library cannot drift apart.
This module is not shipped to students.
"""
from __future__ import annotations

import hashlib
import json
import math
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import sympy as sp

from butterfly_edu.parameters import preset
from butterfly_edu.symbolic import (
    christoffel_matrix,
    curve_derivative,
    curve_symbols,
    gravity_vector,
    inertia_matrix,
    rotation,
)

from . import hidden_values

J = sp.Matrix([[0, -1], [1, 0]])

# -- assignment 1: curve geometry, as functions of a parametrised curve -----------------


def unit_tangent(delta, p):
    velocity = delta.diff(p)
    return velocity / sp.sqrt(velocity.dot(velocity))


def outward_normal(delta, p):
    return J * unit_tangent(delta, p)


def signed_curvature(delta, p):
    velocity, acceleration = delta.diff(p), delta.diff(p, 2)
    cross = velocity[0] * acceleration[1] - velocity[1] * acceleration[0]
    # the butterfly runs clockwise, so a convex arc has a negative cross product
    return -cross / sp.sqrt(velocity.dot(velocity)) ** 3


def ball_centre(delta, p, R):
    return delta + R * outward_normal(delta, p)


def centre_speed(delta, p, R):
    velocity = ball_centre(delta, p, R).diff(p)
    return sp.sqrt(velocity.dot(velocity))


def ball_position(delta, p, R, theta, w):
    return rotation(theta) * (ball_centre(delta, p, R) + outward_normal(delta, p) * w)


#: Curves the students never see. Polar ones ``r(p) (sin p, cos p)``, given by the coefficients of
#: ``r = sum c_k cos 2kp`` (the icra2015 butterfly, a 4-term rig-like series), and non-polar ones, given
#: by name and numbers, whose parameter is not the polar angle ("any parametrised curve" in the task):
#: a clockwise ellipse ``(a sin p, b cos p)`` and an egg ``(a sin p, b cos p + c cos 2p)`` with convex
#: and concave arcs. A formula that holds for polar curves only fails on the last two.
HIDDEN_CURVES = ((0.1095, -0.0405), (0.1148, -0.04023, -0.001535, 0.001152),
                 ("ellipse", 0.12, 0.07), ("egg", 0.11, 0.05, 0.04))
HIDDEN_P = (0.05, 0.7, 1.5, 2.3, 3.9)
HIDDEN_R = 0.0108
HIDDEN_THETA, HIDDEN_W = 0.4, 0.002


def exact(value):
    """The exact rational of a decimal constant (``Rational("0.1095")``; ``nsimplify`` is 100x slower)."""
    return sp.Rational(repr(float(value)))


def is_polar(curve):
    """True for a hidden curve given by cosine coefficients (the library's profiles), False for a named one."""
    return not isinstance(curve[0], str)


@lru_cache(maxsize=None)
def symbolic_curve(curve, p):
    """``delta(p)`` of a hidden curve as a 2x1 sympy Matrix, with exact rational numbers.

    Polar: ``r(p) (sin p, cos p)`` with ``r = sum c_k cos 2kp``; ``("ellipse", a, b)``:
    ``(a sin p, b cos p)``; ``("egg", a, b, c)``: ``(a sin p, b cos p + c cos 2p)``. All run clockwise.
    """
    if is_polar(curve):
        r = sum(exact(c) * sp.cos(2 * k * p) for k, c in enumerate(curve))
        return sp.Matrix([r * sp.sin(p), r * sp.cos(p)])
    kind, *numbers = curve
    a, b, *rest = (exact(v) for v in numbers)
    if kind == "ellipse":
        return sp.Matrix([a * sp.sin(p), b * sp.cos(p)])
    if kind == "egg":
        return sp.Matrix([a * sp.sin(p), b * sp.cos(p) + rest[0] * sp.cos(2 * p)])
    raise ValueError(f"unknown hidden curve {kind!r}")


@lru_cache(maxsize=None)
def library_geometry(curve):
    """Tangent, normal, curvature, rho, ds/dp and world position on HIDDEN_P.

    Polar curves: from the library's numerics (``edge_geometry``, ``BallCurve``). Non-polar ones, which
    the library cannot represent: the reference formulas above evaluated exactly by sympy (about 0.3 s
    per curve, so the values are read from the precomputed file when it is fresh);
    ``tests/test_grader_checks.py`` proves those equal to closed forms (ellipse) and to finite
    differences of the curve (egg), and the stored values equal to the derivation.
    """
    if not is_polar(curve):
        return _stored_geometry(curve) or _sympy_geometry(curve)
    from butterfly_edu.geometry import BallCurve, CosineSeries, edge_geometry  # scipy: only when needed

    profile = CosineSeries(curve)
    p = np.array(HIDDEN_P)
    edge = edge_geometry(profile, p)
    point = BallCurve(profile, HIDDEN_R).at_p(p)
    c, s = math.cos(HIDDEN_THETA), math.sin(HIDDEN_THETA)
    local = point.rho + HIDDEN_W * point.normal
    world = np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
    return {
        "unit_tangent": edge.tangent, "outward_normal": edge.normal, "signed_curvature": edge.curvature,
        "ball_centre": point.rho, "centre_speed": point.s_p, "ball_position": world,
    }


#: The quantities of :func:`library_geometry`, and which of them are 2-vectors.
GEOMETRY_NAMES = ("unit_tangent", "outward_normal", "signed_curvature", "ball_centre", "centre_speed", "ball_position")
VECTOR_NAMES = ("unit_tangent", "outward_normal", "ball_centre", "ball_position")


def _stored_geometry(curve):
    """The precomputed values of :func:`_sympy_geometry` for ``curve``, or None (no fresh, well-formed entry)."""
    stored = _precomputed_section("curve_geometry").get(repr(curve))
    if not isinstance(stored, dict) or set(stored) != set(GEOMETRY_NAMES):
        return None
    values = {}
    for name in GEOMETRY_NAMES:
        try:
            value = np.array(stored[name], dtype=float)
        except (TypeError, ValueError):
            return None
        shape = (2, len(HIDDEN_P)) if name in VECTOR_NAMES else (len(HIDDEN_P),)
        if value.shape != shape or not np.all(np.isfinite(value)):
            return None
        values[name] = value
    return values


def curve_geometry_values():
    """``{repr(curve): {name: nested list}}`` of every non-polar hidden curve, derived afresh (for the file)."""
    return {repr(curve): {name: value.tolist() for name, value in _sympy_geometry(curve).items()}
            for curve in HIDDEN_CURVES if not is_polar(curve)}


def _sympy_geometry(curve):
    p = sp.Symbol("p", real=True)
    delta, R = symbolic_curve(curve, p), exact(HIDDEN_R)
    expressions = {
        "unit_tangent": unit_tangent(delta, p), "outward_normal": outward_normal(delta, p),
        "signed_curvature": signed_curvature(delta, p), "ball_centre": ball_centre(delta, p, R),
        "centre_speed": centre_speed(delta, p, R),
        "ball_position": ball_position(delta, p, R, exact(HIDDEN_THETA), exact(HIDDEN_W)),
    }
    out = {}
    for name, expression in expressions.items():
        values = [np.array(sp.N(expression.subs(p, exact(v)), 30), dtype=float) for v in HIDDEN_P]
        out[name] = np.stack([v.reshape(-1) for v in values], axis=-1).reshape((2, len(HIDDEN_P)) if
                                                                               isinstance(expression, sp.MatrixBase)
                                                                               else (len(HIDDEN_P),))
    return out


@lru_cache(maxsize=None)
def icra2015_lengths():
    """Arc length of the ball-centre curve (and of the wrong curves) for the icra2015 preset."""
    from butterfly_edu.geometry import BallCurve, Butterfly

    params = preset("icra2015")
    shape = Butterfly(0.1095, 0.0405)
    return {
        "centre": BallCurve(shape, params.rolling_radius).length,
        "edge": BallCurve(shape, 0.0).length,
        "ball_radius": BallCurve(shape, params.ball_radius).length,
    }


# -- precomputed symbolic references ---------------------------------------------------------
#: The symbolic references (as record-format trees) and the exact values of the non-polar hidden curves' geometry,
#: written by ``build_sources.py``: every grading kernel and re-check would otherwise spend ~1 s deriving
#: them again. Used only when its key matches this file, the library's symbolic module and sympy's
#: version; otherwise the references are derived.
PRECOMPUTED_FILE = Path(__file__).with_name("precomputed_references.json")
_PRECOMPUTED = {}


def precomputed_key():
    """Hash of what the references are derived from."""
    import butterfly_edu.symbolic

    digest = hashlib.sha256(sp.__version__.encode())
    for path in (Path(__file__), Path(butterfly_edu.symbolic.__file__)):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _precomputed_section(section):
    """One section of the precomputed file (``terms``, ``curve_geometry``) if the file is fresh, else ``{}``."""
    if "data" not in _PRECOMPUTED:
        try:
            data = json.loads(PRECOMPUTED_FILE.read_text())
            _PRECOMPUTED["data"] = data if isinstance(data, dict) and data.get("key") == precomputed_key() else {}
        except (OSError, ValueError, KeyError, TypeError):
            _PRECOMPUTED["data"] = {}
    found = _PRECOMPUTED["data"].get(section)
    return found if isinstance(found, dict) else {}


def stored_terms(name):
    """The precomputed namespace ``name`` from the file, or None (not fresh, not there, or not in the record format).

    The file holds each sympy object as a tree of :mod:`butterfly_grading.records`, which its whitelist
    parser rebuilds without evaluating any text (0.06 s for ``lecture_terms``, whose derivation takes 0.8 s).
    """
    stored = _precomputed_section("terms").get(name)
    if not isinstance(stored, dict) or not stored:
        return None
    try:
        from butterfly_grading.records import RecordError, decode
    except ImportError:  # no strict parser here: derive, never evaluate the file's content
        return None
    try:
        return SimpleNamespace(**{field: decode(tree, path=f"{name}.{field}") for field, tree in stored.items()})
    except RecordError:
        return None


def precomputed(build):
    """Cache ``build()`` (a namespace of sympy objects) in memory, read from the precomputed file if fresh."""

    @lru_cache(maxsize=None)
    def terms():
        stored = stored_terms(build.__name__)
        return stored if stored is not None else build()

    terms.build = build
    terms.__doc__, terms.__name__ = build.__doc__, build.__name__
    return terms


def write_precomputed(path=PRECOMPUTED_FILE):
    """Derive every precomputed reference afresh and write them (called by ``build_sources.py``)."""
    from butterfly_grading.records import encode

    terms = {f.__name__: {name: encode(value) for name, value in vars(f.build()).items()} for f in PRECOMPUTED}
    Path(path).write_text(json.dumps({"key": precomputed_key(), "terms": terms, "curve_geometry": curve_geometry_values()},
                                     indent=0, sort_keys=True) + "\n")
    return Path(path)


# -- assignments 2 and 3: symbols and models in the lecture's coordinates ----------------


@lru_cache(maxsize=None)
def symbols():
    """Reference symbols by name (the library's curve symbols plus a few of assignment 3)."""
    c = curve_symbols()
    extra = dict(
        theta_dd=sp.Symbol("theta_dd", real=True),
        mu=sp.Symbol("mu", positive=True),
        R_b=sp.Symbol("R_b", positive=True),
        r_f=sp.Symbol("r_f", positive=True),
        Theta=sp.Symbol("Theta", real=True),
        Theta_1=sp.Symbol("Theta_1", real=True),
        Theta_2=sp.Symbol("Theta_2", real=True),
    )
    return SimpleNamespace(curve=c, **{f: getattr(c, f) for f in c.__dataclass_fields__}, **extra)


@precomputed
def lecture_terms():
    """K, M, U, G, C of the free model in (theta, s, w, psi), unsimplified."""
    S = symbols()
    c = S.curve
    coordinates, velocities = (c.theta, c.s, c.w, c.psi), (c.theta_d, c.s_d, c.w_d, c.psi_d)

    def derivative(expr, q):
        return curve_derivative(expr, c, q)

    position = rotation(c.theta) * (c.rho + c.normal * c.w)
    velocity = sp.zeros(2, 1)
    for q, q_d in zip(coordinates, velocities):
        velocity += position.applyfunc(lambda e, q=q: derivative(e, q)) * q_d
    K = sp.expand(
        sp.Rational(1, 2) * c.m * (velocity.T * velocity)[0]
        + sp.Rational(1, 2) * c.J_b * (c.theta_d + c.psi_d) ** 2
        + sp.Rational(1, 2) * c.J_f * c.theta_d**2
    )
    U = c.m * c.g * position[1]
    M = inertia_matrix(K, velocities)
    return SimpleNamespace(
        K=K, M=M, U=U, G=gravity_vector(U, coordinates, derivative),
        C=christoffel_matrix(M, coordinates, velocities, derivative),
    )


@precomputed
def rolling_terms_s():
    """M and G of the rolling model (w = 0, psi = -s/R) in (theta, s)."""
    c = symbols().curve
    position = rotation(c.theta) * c.rho
    velocity = position.diff(c.theta) * c.theta_d + rotation(c.theta) * c.tangent * c.s_d
    K = sp.expand(
        sp.Rational(1, 2) * c.m * (velocity.T * velocity)[0]
        + sp.Rational(1, 2) * c.J_b * (c.theta_d - c.s_d / c.R) ** 2
        + sp.Rational(1, 2) * c.J_f * c.theta_d**2
    )
    U = c.m * c.g * position[1]
    return SimpleNamespace(
        M=inertia_matrix(K, (c.theta_d, c.s_d)),
        G=gravity_vector(U, (c.theta, c.s), lambda e, q: curve_derivative(e, c, q)),
    )


def contact_forces():
    """F_n and F_t in Frenet symbols (w = 0, no slip): the library's formulas, rho = rho_t tau + rho_n n."""
    S = symbols()
    c = S.curve
    up_normal, up_tangent = sp.cos(c.theta + c.zeta), sp.sin(c.theta + c.zeta)  # y^T T n, y^T T tau
    F_n = c.m * (c.rho_t * S.theta_dd - c.rho_n * c.theta_d**2 + 2 * c.theta_d * c.s_d
                 - c.kappa * c.s_d**2 + c.g * up_normal)
    F_t = (c.J_b * c.m * ((c.R - c.rho_n) * S.theta_dd - c.rho_t * c.theta_d**2 + c.g * up_tangent)
           / (c.J_b + c.m * c.R**2))
    return F_n, F_t


def effective_friction():
    S = symbols()
    return S.mu * S.R_b / sp.sqrt(S.R_b**2 - S.r_f**2)


def library_effective_friction(mu, R_b, r_f):
    """mu_eff from the library's parameters class."""
    return preset("icra2015").replace(friction_coefficient=mu, ball_radius=R_b, rail_half_gap=r_f).effective_friction


def rolling_is_feasible(F_n, F_t, mu_eff):
    return bool(F_n > 0 and abs(F_t) < mu_eff * F_n)


#: (F_n, F_t, mu_eff) cases for the feasibility function, chosen so each wrong rule fails one.
FEASIBILITY_CASES = (
    (0.03, 0.001, 0.5), (0.03, -0.001, 0.5), (0.03, -0.02, 0.5), (0.03, 0.02, 0.5),
    (-0.01, 0.0, 0.5), (0.0, 0.0, 0.5), (0.02, 0.0099, 0.5), (0.02, -0.0101, 0.5),
)


# -- assignment 4: the rolling model in (theta, phi) and the reduced dynamics --------------


@precomputed
def rolling_terms_phi():
    """M, C and G of the rolling model in (theta, phi), from the library's primitives, unsimplified.

    ``tests/test_grader_checks.py`` proves them equal to ``rolling_model(coordinate="phi")``.
    """
    c = symbols().curve
    position = rotation(c.theta) * c.rho
    # |r_d| is the same in frame coordinates: T^T T' = J, so r_d = T (J rho theta_d + tau s_phi phi_d)
    velocity = J * c.rho * c.theta_d + c.tangent * c.s_phi * c.phi_d
    K = sp.expand(
        sp.Rational(1, 2) * c.m * (velocity.T * velocity)[0]
        + sp.Rational(1, 2) * c.J_b * (c.theta_d - c.s_phi * c.phi_d / c.R) ** 2
        + sp.Rational(1, 2) * c.J_f * c.theta_d**2
    )
    U = c.m * c.g * position[1]

    def derivative(e, q):
        return curve_derivative(e, c, q)

    M = inertia_matrix(K, (c.theta_d, c.phi_d)).applyfunc(lambda e: sp.expand(sp.trigsimp(e)))
    return SimpleNamespace(
        M=M, C=christoffel_matrix(M, (c.theta, c.phi), (c.theta_d, c.phi_d), derivative).applyfunc(sp.expand),
        G=gravity_vector(U, (c.theta, c.phi), derivative).applyfunc(lambda e: sp.trigsimp(sp.expand(e))),
    )


@lru_cache(maxsize=None)
def reduced_terms():
    """alpha, beta, gamma in Frenet symbols and Theta, Theta_1, Theta_2 (for the mistake catalogue only).

    The graded values come from ``robot.alpha_beta_gamma``; the test suite checks these against it.
    """
    S = symbols()
    c = S.curve
    terms = rolling_terms_phi()
    on_constraint = {c.theta_d: S.Theta_1 * c.phi_d}
    alpha = terms.M[1, 0] * S.Theta_1 + terms.M[1, 1]
    quadratic = (terms.M[1, 0] * S.Theta_2 * c.phi_d**2
                 + (terms.C[1, :] * sp.Matrix([S.Theta_1 * c.phi_d, c.phi_d]))[0].xreplace(on_constraint))
    beta = sp.expand(quadratic / c.phi_d**2)
    gamma = terms.G[1].xreplace({c.theta: S.Theta})
    return SimpleNamespace(alpha=sp.expand(alpha), beta=beta, gamma=gamma)


REDUCED_SYMBOLS = ("m", "J_b", "J_f", "R", "g", "rho_t", "rho_n", "zeta", "kappa", "s_phi", "s_phiphi",
                   "Theta", "Theta_1", "Theta_2")


@lru_cache(maxsize=None)
def hidden_robots():
    """Robots and servo constraints the students never see, for the numeric checks of assignments 4-6."""
    from butterfly_edu.planning import fourier_constraint, nearly_level_constraint, sinusoidal_constraint
    from butterfly_edu.robot import ButterflyRobot

    from butterfly_edu.geometry import CosineSeries

    icra = ButterflyRobot.preset("icra2015")
    # every parameter differs from the preset's (mass, inertias, radii, gravity, shape), so an answer with
    # the preset's numbers substituted for m, J_b, J_f, R or g fails here
    rig = ButterflyRobot(preset("icra2015").replace(
        shape=CosineSeries((0.1148, -0.04023, -0.001535, 0.001152)), ball_radius=0.0166, rail_half_gap=0.0135,
        mass=0.0047, ball_inertia=1.31e-06, frame_inertia=0.00213, gravity=9.79))
    return {
        "icra2015_level": (icra, nearly_level_constraint(icra, 0.03)),
        "rig_fourier": (rig, fourier_constraint((0.06, -0.012))),
        "icra2015_singular": (icra, sinusoidal_constraint(0.7)),
        "icra2015_regular": (icra, sinusoidal_constraint(0.3)),
        "rig_singular": (rig, fourier_constraint((1.3, 0.04))),  # alpha vanishes near 0.21 and 2.93
    }


REDUCED_PHI = (0.1, 0.8, 1.9, 2.6, 4.0, 5.5)


def reduced_data(key):
    """``(values by symbol name, (alpha, beta, gamma) from the library)`` on REDUCED_PHI for one hidden case.

    Kept by :mod:`checks.hidden_values` (the same numbers for every record).
    """
    return hidden_values.value(f"reduced_data {key} {REDUCED_PHI}", lambda: _reduced_data(key))


def _reduced_data(key):
    robot, vhc = hidden_robots()[key]
    phi = np.array(REDUCED_PHI)
    point = robot.curve.at_phi(phi)
    tau, rho = point.tangent, point.rho
    normal = np.array([-tau[1], tau[0]])
    Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
    params = robot.params
    values = {
        "m": params.mass, "J_b": params.ball_inertia, "J_f": params.frame_inertia, "R": params.rolling_radius,
        "g": params.gravity, "rho_t": np.sum(rho * tau, axis=0), "rho_n": np.sum(rho * normal, axis=0),
        "zeta": np.arctan2(tau[1], tau[0]), "kappa": point.curvature, "s_phi": point.s_phi,
        "s_phiphi": point.s_phiphi, "Theta": Theta, "Theta_1": Theta_1, "Theta_2": Theta_2,
    }
    return values, tuple(robot.alpha_beta_gamma(vhc, phi))


class _HiddenCase:
    """The library's reduced dynamics of one hidden case, built at its first use (the planner's import is 0.75 s)."""

    def __init__(self, key):
        self.key = key
        self._reduced = None
        self._functions = None

    @property
    def reduced(self):
        if self._reduced is None:
            robot, vhc = hidden_robots()[self.key]
            self._reduced = robot.reduced_dynamics(vhc)
        return self._reduced

    @property
    def functions(self):
        if self._functions is None:
            self._functions = self.reduced.coefficient_functions()
        return self._functions


@lru_cache(maxsize=None)
def _hidden_case(key):
    return _HiddenCase(key)


class _Coefficient:
    """alpha, beta or gamma (``index`` 0, 1, 2) of a hidden case: the library's vectorised callable, built when called.

    A re-check that finds the references in :mod:`checks.hidden_values` only passes these to the
    replay of a student's function, which encodes them by their description and never calls them.
    """

    def __init__(self, case, index):
        self._built, self._index = case, index  # (``case`` and ``record_as`` are hidden_calls' tags)

    def __call__(self, phi):
        return self._built.functions[self._index](phi)


class _LazyReduced:
    """The case's ``ReducedDynamics``, built at the first attribute read."""

    def __init__(self, case):
        self._case = case

    def __getattr__(self, name):
        return getattr(self._case.reduced, name)


def reduced_functions(key):
    """Vectorised callables alpha(phi), beta(phi), gamma(phi) of one hidden case, and its reduced dynamics.

    Both are the library's, built at their first use.
    """
    case = _hidden_case(key)
    return tuple(_Coefficient(case, index) for index in range(3)), _LazyReduced(case)


def reference_alpha_zeros(key, phi_min, phi_max):
    """The library's zeros of alpha in ``[phi_min, phi_max]`` for one hidden case (kept by :mod:`checks.hidden_values`)."""
    return hidden_values.value(f"alpha_zeros {key} {phi_min!r} {phi_max!r}",
                               lambda: _hidden_case(key).reduced.alpha_zeros(phi_min, phi_max))


def reference_solution(key, phi0, phi_d0, t_final, samples):
    """``(phi, phi_d)`` of the library's solution at ``samples`` times evenly from 0 to ``t_final`` (samples = 1:
    at ``t_final`` only), shape (2, samples); kept by :mod:`checks.hidden_values`."""
    def solve():
        reduced = _hidden_case(key).reduced
        if samples == 1:
            return reduced.integrate(phi0, phi_d0, t_final).y[:, -1:]
        return reduced.integrate(phi0, phi_d0, t_final, t_eval=np.linspace(0.0, t_final, samples)).y

    return hidden_values.value(f"solution {key} {phi0!r} {phi_d0!r} {t_final!r} {samples}", solve)


def reference_integral(key, phi, phi_d, phi0):
    """The library's integral of motion at the points ``(phi, phi_d)`` (kept by :mod:`checks.hidden_values`)."""
    phi, phi_d = np.asarray(phi, dtype=float), np.asarray(phi_d, dtype=float)
    name = f"integral {key} {phi.tolist()!r} {phi_d.tolist()!r} {phi0!r}"
    return hidden_values.value(name, lambda: np.asarray(_hidden_case(key).reduced.integral_of_motion(phi, phi_d, phi0),
                                                        dtype=float))


# -- assignments 5 and 6: the rig the students plan for --------------------------------------


@lru_cache(maxsize=None)
def planning_robot():
    """The robot of assignment 5 (the notebook uses the same preset); assignment 6 uses :func:`lab_robot`."""
    from butterfly_edu.robot import ButterflyRobot

    return ButterflyRobot.preset("icra2015")


#: Assignment 5's families: the library's (``planning.FAMILIES``) and ``skewed``, ``Theta = phi + c sin 2phi +
#: b cos 2phi``, whose even term makes the reduced dynamics non-conservative (closure can fail). The notebook
#: builds the same constraints (``constraint_of``; ``tests/test_grader_checks.py`` compares them).
A5_FAMILIES = ("nearly_level", "sinusoidal", "fourier", "skewed")
#: How many parameters each family takes (None: any number, at least one).
A5_PARAMETER_COUNT = {"nearly_level": 1, "sinusoidal": 1, "fourier": None, "skewed": 2}
#: Closure: ``phi_d^2`` after a half turn within this fraction of its start.
A5_CLOSURE_TOLERANCE = 1e-3
#: The mean speed (rad/s) of assignment 5's fast plan.
A5_FAST_SPEED = 2.5


def a5_constraint(robot, family, parameters):
    """The servo constraint of one of :data:`A5_FAMILIES` (``parameters`` a tuple of floats)."""
    from butterfly_edu.planning import FAMILIES, fourier_constraint

    if family == "skewed":
        return fourier_constraint([parameters[0]], cosines=[parameters[1]])
    return FAMILIES[family](robot, tuple(parameters))


def a5_half_turn(robot, vhc, mean_speed, samples=4001):
    """The motion over the first half turn whose mean speed over it is ``mean_speed``, when no orbit closes.

    ``Y = phi_d^2`` solves ``dY/dphi = -2 (beta Y + gamma) / alpha`` from ``Y(0) = Y0``: ``Y = E (Y0 + S)`` with
    ``E = exp(-2 int beta/alpha)``, ``S = int -2 gamma / (alpha E)`` (trapezoids on ``samples`` points),
    ``Y0`` chosen so that ``pi / int dphi / phi_d = mean_speed``. Returns ``(phi, phi_d, closure)`` with
    ``closure = |Y(pi) - Y(0)| / Y(0)``, or raises ``NoPeriodicOrbitError`` when ``alpha`` vanishes or no
    ``Y0`` gives that speed.
    """
    from scipy.integrate import cumulative_trapezoid
    from scipy.optimize import brentq

    from butterfly_edu.planning import NoPeriodicOrbitError

    phi = np.linspace(0.0, np.pi, samples)
    alpha, beta, gamma = robot.alpha_beta_gamma(vhc, phi)
    if np.any(np.sign(alpha) != np.sign(alpha[0])):
        zeros = robot.reduced_dynamics(vhc).alpha_zeros(0.0, np.pi)
        raise NoPeriodicOrbitError(f"alpha(phi) vanishes at phi = {np.round(zeros, 4).tolist()} rad")
    E = np.exp(cumulative_trapezoid(-2 * beta / alpha, phi, initial=0.0))
    S = cumulative_trapezoid(-2 * gamma / alpha / E, phi, initial=0.0)
    low = max(-float(np.min(S)), 0.0) * (1 + 1e-9) + 1e-12

    def speed(Y0):
        return np.pi / np.trapezoid(1.0 / np.sqrt(E * (Y0 + S)), phi)

    if speed(low) >= mean_speed:
        raise NoPeriodicOrbitError(f"no motion of {vhc.name} rolls as slowly as {mean_speed:g} rad/s over a half turn")
    high = max(4 * mean_speed**2, 2 * low)
    while speed(high) < mean_speed:
        high *= 4
    Y = E * (brentq(lambda Y0: speed(Y0) - mean_speed, low, high, xtol=1e-14, rtol=1e-13) + S)
    return phi, np.sqrt(Y), float(abs(Y[-1] - Y[0]) / Y[0])


def a5_motion(family, parameters, mean_speed):
    """The motion that assignment 5 judges for a choice: ``SimpleNamespace(margins, closure, closes)``.

    A conservative choice (``E(pi) = 1``, the odd families on the symmetric frame) has the library's
    periodic orbit at that mean speed (``planning.periodic_orbit``), closed to 1e-6. Any other
    (``skewed``) is judged on its first half turn (:func:`a5_half_turn`): its margins there, and its
    closure, ``|phi_d^2(pi) - phi_d^2(0)| / phi_d^2(0)``, which must stay below
    :data:`A5_CLOSURE_TOLERANCE`. Raises ``NoPeriodicOrbitError`` (alpha vanishes, the ball would
    stop: no one-directional motion) with the library's reason.
    """
    from butterfly_edu.planning import NoPeriodicOrbitError, orbit_margins, periodic_orbit

    robot = planning_robot()
    vhc = a5_constraint(robot, family, parameters)
    try:
        orbit = periodic_orbit(robot, vhc, mean_speed=mean_speed)
    except (NoPeriodicOrbitError, ValueError) as error:
        text = str(error)
        if "unique periodic orbit" not in text and "drifts" not in text and "does not close" not in text:
            raise NoPeriodicOrbitError(text) from None
    else:
        return SimpleNamespace(margins=orbit.margins, closure=orbit.closure_error, phi=orbit.phi,
                               phi_d=orbit.phi_d, closes=True)
    phi, phi_d, closure = a5_half_turn(robot, vhc, mean_speed)
    reduced = robot.reduced_dynamics(vhc)
    F_n, F_t = reduced.contact_forces(phi, phi_d)
    alpha = robot.alpha_beta_gamma(vhc, phi)[0]
    margins = orbit_margins(robot, phi, F_n, F_t, reduced.servo_torque(phi, phi_d), alpha, phi_d)
    return SimpleNamespace(margins=margins, closure=closure, phi=phi, phi_d=phi_d,
                           closes=closure <= A5_CLOSURE_TOLERANCE)


#: Hidden choices and phase points of a5's ``phase_margins`` (F_n > 0 at every point; off the orbits).
A5_PHASE_CASES = (
    ({"family": "nearly_level", "parameters": (0.045,), "mean_speed": 1.8},
     (0.15, 0.7, 1.3, 1.62, 2.2, 2.95), (0.6, 1.9, 2.7, 1.1, 2.3, 0.9)),
    ({"family": "sinusoidal", "parameters": (-0.25,), "mean_speed": 2.0},
     (0.05, 0.52, 1.1, 1.7, 2.45, 3.05), (1.2, 0.8, 2.1, 1.6, 0.7, 2.6)),
    ({"family": "skewed", "parameters": (-0.15, 0.02), "mean_speed": 2.0},
     (0.3, 0.95, 1.45, 2.05, 2.6, 4.0), (1.4, 2.2, 0.9, 1.7, 1.1, 2.0)),
)


def a5_phase_margins(choice, phi, phi_d, curvature_term=True, phi_dd_term=True, friction=None):
    """``(F_n / (m g), |F_t| / (mu_eff F_n))`` at phase points ``(phi, phi_d)`` of a choice's constraint.

    The reference of a5's ``phase_margins``: the library's forces along the constraint
    (``ReducedDynamics.contact_forces``). The keywords build the catalogued mistakes:
    ``curvature_term=False`` drops ``Theta'' phi_d^2`` from ``theta_dd``, ``phi_dd_term=False`` drops
    ``Theta' phi_dd`` (phi_dd taken as 0), ``friction`` replaces ``mu_eff``.
    """
    from butterfly_edu.terms import contact_force_terms

    robot = planning_robot()
    family, parameters = choice["family"], tuple(float(v) for v in np.atleast_1d(choice["parameters"]))
    vhc = a5_constraint(robot, family, parameters)
    reduced = robot.reduced_dynamics(vhc)
    phi, phi_d = np.asarray(phi, dtype=float), np.asarray(phi_d, dtype=float)
    params = robot.params
    if curvature_term and phi_dd_term:
        F_n, F_t = reduced.contact_forces(phi, phi_d)
    else:
        rho_x, rho_y, tau_x, tau_y, kappa, s_phi, _ = robot.curve.terms_at_phi(phi)
        Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
        phi_dd = reduced.phi_dd(phi, phi_d) if phi_dd_term else 0.0
        theta_dd = Theta_1 * phi_dd + (Theta_2 * phi_d**2 if curvature_term else 0.0)
        F_n, F_t = contact_force_terms(Theta, Theta_1 * phi_d, theta_dd, s_phi * phi_d, rho_x, rho_y, tau_x, tau_y,
                                       kappa, params)
    mu = params.effective_friction if friction is None else friction
    return F_n / (params.mass * params.gravity), np.abs(F_t) / (mu * F_n)


# -- assignment 6: the lab rig ------------------------------------------------------------------
#: The lab orbit of each lab rig (assignment 6), by preset name. ntnu2021: c = 0.06 at 2.0 rad/s, a plan
#: that meets the friction limit for every ball inertia ratio the rig's logs allow (1.2-2.0) and for R +-5 %
#: (at most 0.28 of it, docs/robustness.md); the reference plan of ``butterfly-edu plan --preset ntnu2021``
#: (c = 0.0096) needs 2.58 of the friction with a ball of ratio 1.2, and ``rig check`` refused the master's
#: file of it on that case. icra2015: a5's former plan.
LAB_ORBITS = {
    "ntnu2021": {"family": "nearly_level", "parameters": (0.06,), "mean_speed": 2.0},
    "icra2015": {"family": "nearly_level", "parameters": (0.03,), "mean_speed": 1.5},
}
#: Samples of one period at which the students give their gains K(tau).
LAB_SAMPLES = 200


def lab_preset():
    """The lab rig's preset name: the rig's course setting ``$BUTTERFLY_EDU_RIG_PRESET``, ntnu2021 by default.

    The same setting ``butterfly-edu rig check`` and ``rig run`` use (``butterfly_edu.rig.cli``); the
    notebook reads it the same way (``rig_parameters()``).
    """
    import os

    from butterfly_edu.rig.cli import DEFAULT_RIG_PRESET, RIG_PRESET_VARIABLE

    name = os.environ.get(RIG_PRESET_VARIABLE) or DEFAULT_RIG_PRESET
    if name not in LAB_ORBITS:
        raise ValueError(f"${RIG_PRESET_VARIABLE} = {name!r}: assignment 6 has a lab orbit only for "
                         f"{', '.join(sorted(LAB_ORBITS))} (grader/checks/reference.py LAB_ORBITS)")
    return name


def lab_choice():
    """``{"family", "parameters", "mean_speed"}`` of the lab orbit on the lab rig."""
    return LAB_ORBITS[lab_preset()]


def lab_robot():
    """The lab rig (assignment 6): the preset of :func:`lab_preset`."""
    return _lab_robot(lab_preset())


@lru_cache(maxsize=None)
def _lab_robot(name):
    from butterfly_edu.robot import ButterflyRobot

    return ButterflyRobot.preset(name)


def lab_orbit():
    """The periodic orbit that assignment 6 stabilizes, on the lab rig."""
    return _lab_orbit(lab_preset())


@lru_cache(maxsize=None)
def _lab_orbit(name):
    from butterfly_edu.planning import FAMILIES, periodic_orbit

    robot, choice = _lab_robot(name), LAB_ORBITS[name]
    vhc = FAMILIES[choice["family"]](robot, choice["parameters"])
    return periodic_orbit(robot, vhc, mean_speed=choice["mean_speed"])


def lab_linearization():
    """``A(tau), B(tau)`` of ``x = (xi, y, y_d, z)`` on :data:`LAB_SAMPLES` samples (the notebook builds the same).

    The 3-state transverse linearization augmented with the integral ``z = int y dphi``.
    """
    return _lab_linearization(lab_preset())


@lru_cache(maxsize=None)
def _lab_linearization(name):
    from butterfly_edu.stabilization import transverse_linearization, with_integral_of_y

    return with_integral_of_y(transverse_linearization(_lab_robot(name), _lab_orbit(name), LAB_SAMPLES))


def lab_friction():
    """``(coulomb, viscous)``: the lab rig's identified axle friction, which deployment feeds forward."""
    actuator = lab_robot().params.actuator
    return actuator.coulomb_friction, actuator.viscous_friction


def lab_transverse(theta, phi, theta_d, phi_d):
    """``(xi, y, y_d)`` of a state relative to the lab orbit, from the constraint and Y(phi) directly."""
    orbit = lab_orbit()
    Theta, Theta_1, _ = (float(v) for v in orbit.vhc.derivatives(phi))
    Y = float(orbit.Y_spline()(np.mod(phi, orbit.phi_period)))
    return phi_d**2 - Y, theta - Theta, theta_d - Theta_1 * phi_d


#: The references that ``write_precomputed`` stores.
PRECOMPUTED = (lecture_terms, rolling_terms_s, rolling_terms_phi)
