"""Rig parameters and presets, against the conventions table and the rig's digitised contour.

Reference numbers are typed in from ``docs/conventions.md``; the data tests read
``../shared/data/rig-logs/shape.json`` (never copied into the project) and skip when it
is absent.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from butterfly_edu.geometry import Butterfly, CosineSeries, edge_geometry
from butterfly_edu.parameters import (
    NTNU2021_WAIST_FIT,
    PRESETS,
    ActuatorSpec,
    ParameterError,
    RobotParameters,
    SensorSpec,
    preset,
)

RIG_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "rig-logs"
SHAPE_JSON = RIG_DATA / "shape.json"

#: The unweighted 5-term fit quoted in the conventions.
FIVE_TERM_FIT = (0.1148, -0.04023, -0.001535, 0.001152, 0.0008215)


def _valid(**changes):
    base = dict(shape=Butterfly(0.1095, 0.0405), ball_radius=16.55e-3, rail_half_gap=12.5e-3, mass=3e-3, frame_inertia=1.581e-3)
    base.update(changes)
    return base


# --------------------------------------------------------------------------------------
# Presets against the conventions table
# --------------------------------------------------------------------------------------
def test_icra2015_rolling_radius_and_inertia_ratio():
    """icra2015: ball R_b = 16.55 mm on plates with half-gap 12.5 mm rolls at
    R = sqrt(16.55^2 - 12.5^2) mm = 10.847 mm; J_b/(m R^2) = 5.48e-7/(3 g R^2) ~ 1.55,
    so the ball's spin dominates its translational inertia."""
    params = preset("icra2015")
    R = math.sqrt(16.55**2 - 12.5**2) * 1e-3
    assert params.rolling_radius == pytest.approx(R, rel=1e-14)
    assert params.rolling_radius * 1e3 == pytest.approx(10.847, abs=5e-4)
    assert params.ball_inertia / (params.mass * params.rolling_radius**2) == pytest.approx(1.55, abs=0.005)
    assert params.ball_inertia == pytest.approx(5.48e-7, rel=1e-12)
    # 5.48e-7 is the hollow ball 2/3 m R_b^2 (conventions table)
    assert 2 / 3 * 3e-3 * 16.55e-3**2 == pytest.approx(5.48e-7, rel=2e-3)


def test_icra2015_values():
    """icra2015 table row: a = 0.1095 m, b = 0.0405 m, R_b 16.55 mm, r_f 12.5 mm, m 3.0 g,
    J_f 1.581e-3 kg m^2, g = 9.81; camera 200 fps, 20 um, 0.5 ms; encoder 8192 counts."""
    params = preset("icra2015")
    assert params.name == "icra2015"
    p = np.linspace(0, 2 * np.pi, 37)
    assert np.allclose(params.shape.radius(p), 0.1095 - 0.0405 * np.cos(2 * p), atol=1e-15)
    assert (params.ball_radius, params.rail_half_gap, params.mass) == pytest.approx((16.55e-3, 12.5e-3, 3.0e-3))
    assert params.frame_inertia == pytest.approx(1.581e-3)
    assert params.gravity == 9.81
    assert params.sensors.encoder_counts == 8192
    assert params.sensors.encoder_resolution == pytest.approx(2 * math.pi / 8192)
    assert params.sensors.camera_rate == 200.0
    assert params.sensors.camera_accuracy == pytest.approx(20e-6)
    assert params.sensors.camera_latency == pytest.approx((0.5e-3, 0.5e-3))


def test_default_preset_is_icra2015():
    """The default preset is icra2015 (conventions)."""
    assert preset().name == "icra2015"
    assert preset().as_dict() == preset("icra2015").as_dict()


def test_ntnu2021_values():
    """ntnu2021 table row: R_b 16.6 mm, r_f 13.5 mm, m 3.0 g, J_b = 2/3 m R_b^2,
    J_f 8.56e-4 kg m^2 (inside its 95 % interval 8.553-8.573e-4), Coulomb 0.0021 N m,
    viscous 5.6e-5 N m s, torque limit 0.1 N m, control loop ~1.08 ms; camera 165 Hz,
    latency 8.7-18 ms, 4-7 % dropped frames; encoder 8192 counts."""
    params = preset("ntnu2021")
    assert params.name == "ntnu2021"
    assert params.ball_radius == pytest.approx(16.6e-3)
    assert params.rail_half_gap == pytest.approx(13.5e-3)
    assert params.mass == pytest.approx(3.0e-3)
    assert params.ball_inertia == pytest.approx(2 / 3 * 3.0e-3 * 16.6e-3**2, rel=1e-12)
    assert params.frame_inertia == pytest.approx(8.56e-4)
    assert 8.553e-4 <= params.frame_inertia <= 8.573e-4
    assert params.rolling_radius == pytest.approx(math.sqrt(16.6**2 - 13.5**2) * 1e-3, rel=1e-14)
    act = params.actuator
    assert act.coulomb_friction == pytest.approx(0.0021)
    assert act.viscous_friction == pytest.approx(5.6e-5)
    assert act.torque_limit == pytest.approx(0.1)
    assert act.control_period == pytest.approx(1.08e-3, rel=0.05)
    sens = params.sensors
    assert sens.camera_rate == pytest.approx(165.0, rel=0.01)
    assert 1 / sens.camera_rate == pytest.approx(6.05e-3, rel=0.01)  # a frame every ~6.05 ms
    assert sens.camera_latency == pytest.approx((8.7e-3, 18e-3))
    assert sens.camera_drop_rate == pytest.approx((0.04, 0.07))
    assert sens.encoder_counts == 8192
    assert isinstance(params.shape, CosineSeries)
    assert np.allclose(params.shape.coefficients, NTNU2021_WAIST_FIT, rtol=0, atol=0)


def test_ball_inertia_defaults_to_hollow_ball():
    """With no J_b given, the ball is a thin hollow sphere: J_b = 2/3 m R_b^2."""
    params = RobotParameters(**_valid(mass=5e-3, ball_radius=0.02, rail_half_gap=0.01))
    assert params.ball_inertia == pytest.approx(2 / 3 * 5e-3 * 0.02**2, rel=1e-14)
    given_inertia = RobotParameters(**_valid(ball_inertia=1e-7))
    assert given_inertia.ball_inertia == 1e-7


@settings(max_examples=50, deadline=None)
@given(R_b=st.floats(5e-3, 30e-3), frac=st.floats(0.0, 0.95), mu=st.floats(0.05, 1.0))
def test_effective_friction(R_b, frac, mu):
    """Two edge contacts push towards the ball centre, so the in-plane friction cone is
    mu_eff = mu R_b / R with R = sqrt(R_b^2 - r_f^2) >= mu (equal when r_f = 0)."""
    r_f = frac * R_b
    params = RobotParameters(**_valid(ball_radius=R_b, rail_half_gap=r_f, friction_coefficient=mu))
    R = math.sqrt(R_b**2 - r_f**2)
    assert params.rolling_radius == pytest.approx(R, rel=1e-12)
    assert params.effective_friction == pytest.approx(mu * R_b / R, rel=1e-12)
    assert params.effective_friction >= mu * (1 - 1e-12)


def test_effective_friction_icra2015():
    """icra2015 with the default mu = 0.4 (acrylic on plastic ~0.3-0.5): mu_eff = 0.4 * 16.55/10.847 ~ 0.61."""
    params = preset("icra2015")
    assert 0.3 <= params.friction_coefficient <= 0.5
    assert params.effective_friction == pytest.approx(params.friction_coefficient * 16.55 / math.sqrt(16.55**2 - 12.5**2))


def test_presets_are_fresh_and_replace_revalidates():
    """Each preset() call builds valid parameters; replace() gives a validated copy."""
    for name in PRESETS:
        assert preset(name).name == name
    heavier = preset("icra2015").replace(mass=6e-3)
    assert heavier.mass == 6e-3 and preset("icra2015").mass == 3e-3
    with pytest.raises(ParameterError, match="mass"):
        preset("icra2015").replace(mass=-1.0)


def test_as_dict_has_derived_values():
    """as_dict lists the scalars and the derived rolling radius and mu_eff, not the shape."""
    values = preset("icra2015").as_dict()
    assert "shape" not in values and "sensors" not in values
    assert values["rolling_radius"] == pytest.approx(math.sqrt(16.55**2 - 12.5**2) * 1e-3)
    assert values["mass"] == 3e-3


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field, value",
    [
        ("mass", -3e-3),
        ("mass", 0.0),
        ("mass", float("nan")),
        ("ball_radius", float("nan")),
        ("ball_radius", -0.01),
        ("frame_inertia", 0.0),
        ("frame_inertia", float("inf")),
        ("ball_inertia", -1e-7),
        ("ball_inertia", 0.0),
        ("friction_coefficient", -0.1),
        ("gravity", 0.0),
        ("rail_half_gap", -1e-3),
        ("mass", "3 g"),
        ("mass", True),
    ],
)
def test_invalid_scalar_names_the_field(field, value):
    """A non-positive, non-finite or non-numeric physical value is a ParameterError
    whose message names the offending field."""
    with pytest.raises(ParameterError, match=field):
        RobotParameters(**_valid(**{field: value}))


@pytest.mark.parametrize("r_f", [16.55e-3, 20e-3])
def test_rail_gap_not_smaller_than_ball_is_rejected(r_f):
    """If the plates' half-gap r_f reaches the ball radius R_b, the ball falls through."""
    with pytest.raises(ParameterError, match="rail_half_gap"):
        RobotParameters(**_valid(rail_half_gap=r_f))


def test_unknown_preset():
    """An unknown preset name is a ParameterError listing the known ones."""
    with pytest.raises(ParameterError, match="icra2015") as info:
        preset("ntnu2020")
    assert "ntnu2020" in str(info.value) and "ntnu2021" in str(info.value)


@pytest.mark.parametrize("shape", [lambda p: 0.1, [0.1095, -0.0405], None])
def test_shape_must_be_a_polar_profile(shape):
    """The shape must be a PolarProfile (e.g. CosineSeries), not a function or a list."""
    with pytest.raises(ParameterError, match="shape"):
        RobotParameters(**_valid(shape=shape))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(encoder_counts=0), "encoder_counts"),
        (dict(encoder_counts=8192.0), "encoder_counts"),
        (dict(camera_rate=-1.0), "camera_rate"),
        (dict(camera_latency=(0.02, 0.01)), "camera_latency"),
        (dict(camera_drop_rate=(-0.1, 0.1)), "camera_drop_rate"),
    ],
)
def test_invalid_sensor_spec(kwargs, field):
    """Bad sensor specifications name the field."""
    with pytest.raises(ParameterError, match=field):
        SensorSpec(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(torque_limit=0.0), "torque_limit"),
        (dict(coulomb_friction=-1e-3), "coulomb_friction"),
        (dict(viscous_friction=float("nan")), "viscous_friction"),
        (dict(control_period=0.0), "control_period"),
    ],
)
def test_invalid_actuator_spec(kwargs, field):
    """Bad actuator specifications name the field."""
    with pytest.raises(ParameterError, match=field):
        ActuatorSpec(**kwargs)


def test_parameter_error_is_a_value_error():
    """ParameterError subclasses ValueError, so generic handlers catch it."""
    assert issubclass(ParameterError, ValueError)


# --------------------------------------------------------------------------------------
# The ntnu2021 shape against the rig's digitised contour
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def contour():
    if not SHAPE_JSON.is_file():
        pytest.skip(f"rig data not found at ../shared/data/rig-logs: {SHAPE_JSON} is absent")
    data = json.loads(SHAPE_JSON.read_text())
    xy = np.asarray(data["shape"], dtype=float).reshape(-1, 2)
    x, y = xy[:, 0], xy[:, 1]
    return np.arctan2(x, y), np.hypot(x, y)


def _circle_radius_of_curvature(p, r, centre, half_width=0.2):
    """Radius of the least-squares circle through the contour points (in the plane) within
    half_width rad of the polar angle ``centre``: an independent estimate of the dip's
    radius of curvature straight from the points (Kasa fit)."""
    near = np.abs(np.angle(np.exp(1j * (p - centre)))) < half_width
    x, y = r[near] * np.sin(p[near]), r[near] * np.cos(p[near])
    A = np.column_stack([x, y, np.ones_like(x)])
    (cx2, cy2, c), *_ = np.linalg.lstsq(A, x**2 + y**2, rcond=None)
    cx, cy = cx2 / 2, cy2 / 2
    return math.sqrt(c + cx**2 + cy**2), (cx, cy)


def test_contour_waist_is_a_175_mm_dip(contour):
    """The digitised contour's waist is a shallow concave dip of radius ~175 mm
    (conventions), measured by a circle fit to the contour points near p = 0 and p = pi,
    with the circle's centre outside the frame (concave)."""
    p, r = contour
    for centre in (0.0, math.pi):
        radius, (cx, cy) = _circle_radius_of_curvature(p, r, centre)
        assert radius == pytest.approx(0.175, rel=0.05)
        # concave: the circle's centre lies beyond the waist, away from the axis
        direction = np.array([math.sin(centre), math.cos(centre)])
        assert np.dot([cx, cy], direction) > 0.075


def test_ntnu2021_shape_matches_contour(contour):
    """The ntnu2021 preset shape lies within 0.2 mm (in radius) of every point of the
    rig's digitised contour."""
    p, r = contour
    shape = preset("ntnu2021").shape
    assert np.max(np.abs(shape.radius(p) - r)) < 2e-4


def test_ntnu2021_waist_curvature_matches_contour_and_5_term_fit_does_not(contour):
    """Why the preset uses a weighted fit: its waist radius of curvature (closed form at
    p = 0: r^2/(r'' - r) since r' = 0) is within 10 % of the contour's ~175 mm dip, while
    the conventions' unweighted 5-term fit gives ~360 mm (more than 1.5 times too flat)."""
    p, r = contour
    contour_radius, _ = _circle_radius_of_curvature(p, r, 0.0)

    def waist_radius(coefficients):
        c = np.asarray(coefficients)
        k = np.arange(c.size)
        r0 = np.sum(c)  # r(0)
        r2 = -np.sum(c * (2 * k) ** 2)  # r''(0)
        return r0**2 / (r2 - r0)

    preset_radius = waist_radius(NTNU2021_WAIST_FIT)
    assert preset_radius == pytest.approx(contour_radius, rel=0.10)
    assert preset_radius == pytest.approx(0.175, rel=0.10)
    # the package's own curvature agrees with the closed form
    assert -1 / float(edge_geometry(CosineSeries(NTNU2021_WAIST_FIT), 0.0).curvature) == pytest.approx(preset_radius, rel=1e-10)
    five = waist_radius(FIVE_TERM_FIT)
    assert five == pytest.approx(0.36, rel=0.10)
    assert abs(five / contour_radius - 1) > 0.5
    # the 5-term fit is nonetheless a good fit in radius (0.5 mm): the error is in the dip's curvature
    assert np.max(np.abs(CosineSeries(FIVE_TERM_FIT).radius(p) - r)) < 5e-4


def test_ntnu2021_waist_fit_can_be_refitted(contour):
    """Refit the preset: an N-term least-squares fit (N = len(NTNU2021_WAIST_FIT), at least
    12; the constant was 12 terms and is now 16) of r(p) = hypot(x, y), p = atan2(x, y), on
    cos(2 k p), k = 0..N-1, where points within 0.35 rad of p = 0 and p = pi have weight 50
    and the rest weight 1, reproduces NTNU2021_WAIST_FIT to 1e-6 m.

    The weight multiplies each point's residual (rows of the design matrix scaled by 50), i.e.
    its squared residual counts 2500 times; with the squared-residual convention (rows scaled
    by sqrt 50) the coefficients differ by ~2e-6 m (16 terms) or ~2e-5 m (12 terms)."""
    p, r = contour
    near_waist = (np.abs(np.angle(np.exp(1j * p))) < 0.35) | (np.abs(np.angle(np.exp(1j * (p - np.pi)))) < 0.35)
    weight = np.where(near_waist, 50.0, 1.0)
    n_terms = len(NTNU2021_WAIST_FIT)
    assert n_terms >= 12
    basis = np.cos(2 * np.outer(p, np.arange(n_terms)))
    coefficients, *_ = np.linalg.lstsq(basis * weight[:, None], r * weight, rcond=None)
    assert np.max(np.abs(coefficients - np.asarray(NTNU2021_WAIST_FIT))) < 1e-6
