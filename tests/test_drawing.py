"""Tests of butterfly_edu.drawing: the pictures show the right geometry, not just "something"."""
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402  (after selecting the backend)
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import sympy as sp  # noqa: E402
from matplotlib.animation import FuncAnimation  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402
from matplotlib.quiver import Quiver  # noqa: E402

import butterfly_edu as be  # noqa: E402
from butterfly_edu import drawing  # noqa: E402
from butterfly_edu.reduced import SingularServoConstraintError  # noqa: E402
from butterfly_edu.simulation import SimulationResult, simulate  # noqa: E402

PHI = sp.Symbol("phi")

# Animations made only to inspect their frames are never rendered; matplotlib
# warns about that when they are garbage-collected (in whichever test runs then).
pytestmark = pytest.mark.filterwarnings("ignore:Animation was deleted")


@pytest.fixture(scope="module")
def robot():
    return be.ButterflyRobot()


@pytest.fixture(scope="module")
def regular(robot):
    """A servo constraint whose alpha has no zero."""
    return robot.reduced_dynamics(be.ServoConstraint.from_expression(PHI + 0.1 * sp.sin(2 * PHI), PHI))


@pytest.fixture(scope="module")
def both_regions(robot):
    """``theta = -phi``: alpha has no zero, and both contact loss and slip occur for |phi_d| <= 4."""
    return robot.reduced_dynamics(be.ServoConstraint.from_expression(-PHI, PHI))


@pytest.fixture(scope="module")
def singular(robot):
    """``theta = 3 phi + 0.5 sin 2phi``: alpha vanishes four times on (-pi, pi)."""
    return robot.reduced_dynamics(be.ServoConstraint.from_expression(3 * PHI + 0.5 * sp.sin(2 * PHI), PHI))


@pytest.fixture(autouse=True)
def no_stray_pyplot_figures():
    """Every test must leave pyplot's figure registry as it found it (we close what we open)."""
    before = set(plt.get_fignums())
    yield
    leaked = set(plt.get_fignums()) - before
    for number in leaked:
        plt.close(number)


def new_ax():
    # A figure outside pyplot: drawing functions given an ax must not need pyplot.
    return Figure().subplots()


def by_gid(ax, gid):
    return ax.findobj(lambda artist: artist.get_gid() == gid)


def one(ax, gid):
    found = by_gid(ax, gid)
    assert len(found) == 1, f"expected one artist with gid {gid!r}, found {len(found)}"
    return found[0]


def rotation(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def mark_angle(mark):
    """Angle of the ball mark, measured CCW from +y (its direction at spin 0)."""
    x, y = mark.get_data()
    dx, dy = x[1] - x[0], y[1] - y[0]
    return np.arctan2(-dx, dy)


def wrap(angle):
    return np.angle(np.exp(1j * angle))


def fake_result(t, theta, phi):
    """A SimulationResult with a known state history (no integration needed)."""
    zeros = np.zeros_like(t)
    return SimulationResult(t, theta, phi, zeros, zeros, zeros, zeros, zeros, "completed", "synthetic")


# -- draw_robot ---------------------------------------------------------------
@pytest.mark.parametrize("q", [(0.0, 0.0), (0.4, 0.8), (-1.3, 2.9), (2.0, -0.6)])
def test_ball_is_true_radius_at_ball_position(robot, q):
    ax = drawing.draw_robot(robot, q, ax=new_ax())
    ball = one(ax, "ball")
    assert isinstance(ball, Circle)
    # the true radius R_b, not the (smaller) rolling radius R
    assert ball.radius == pytest.approx(robot.params.ball_radius, rel=1e-14)
    assert robot.params.rolling_radius < 0.9 * robot.params.ball_radius
    assert np.allclose(ball.center, robot.ball_position(q), rtol=0, atol=1e-15)


@pytest.mark.parametrize("theta", [0.0, 0.7, -2.2])
def test_frame_polygon_is_rotated_edge(robot, theta):
    ax = drawing.draw_robot(robot, (theta, 0.3), ax=new_ax())
    frame = one(ax, "frame")
    assert isinstance(frame, Polygon)
    vertices = frame.get_xy()
    closed = np.allclose(vertices[0], vertices[-1])
    vertices = vertices[:-1] if closed else vertices
    p = np.linspace(0.0, 2 * np.pi, len(vertices), endpoint=False)
    expected = rotation(theta) @ robot.params.shape.edge_point(p)
    assert np.allclose(vertices, expected.T, rtol=0, atol=1e-15)


def test_ball_curve_is_rotated_rho_and_contains_ball_centre(robot):
    q = (0.9, -0.4)
    ax = drawing.draw_robot(robot, q, ax=new_ax())
    x, y = one(ax, "ball_curve").get_data()
    points = np.array([x, y])
    frame_coords = rotation(-q[0]) @ points
    # every vertex lies on rho: its distance from the edge along the normal is R
    p = robot.curve.p_from_phi(np.arctan2(frame_coords[0], frame_coords[1]))
    assert np.allclose(robot.curve.rho_at_p(p), frame_coords, atol=1e-12)
    # and the ball centre lies on (a fine sampling of) that curve
    centre = robot.ball_position(q)
    assert np.min(np.hypot(points[0] - centre[0], points[1] - centre[1])) < 2e-3


def test_mark_turns_with_spin_angle(robot):
    ax0 = drawing.draw_robot(robot, (0.0, 0.0), ax=new_ax())
    mark0 = one(ax0, "ball_mark")
    # at q = 0 the spin is 0 and the mark points straight up, with length R_b
    assert robot.ball_angle((0.0, 0.0)) == pytest.approx(0.0)
    assert mark_angle(mark0) == pytest.approx(0.0, abs=1e-12)
    x, y = mark0.get_data()
    assert np.hypot(x[1] - x[0], y[1] - y[0]) == pytest.approx(robot.params.ball_radius)
    assert (x[0], y[0]) == pytest.approx(tuple(robot.ball_position((0.0, 0.0))))
    for phi in (0.05, 0.3, 1.2, -0.8):
        q = (0.0, phi)
        mark = one(drawing.draw_robot(robot, q, ax=new_ax()), "ball_mark")
        change = mark_angle(mark) - mark_angle(mark0)
        assert wrap(change - robot.ball_angle(q)) == pytest.approx(0.0, abs=1e-10)
        # rolling to increasing phi over the top turns the ball clockwise: psi = -s/R
        if 0 < phi < 0.3:
            assert wrap(change) < 0


def test_mark_turns_with_frame(robot):
    # turning the frame by d with the ball fixed on it turns the ball by d too
    base = one(drawing.draw_robot(robot, (0.0, 0.5), ax=new_ax()), "ball_mark")
    turned = one(drawing.draw_robot(robot, (0.6, 0.5), ax=new_ax()), "ball_mark")
    assert wrap(mark_angle(turned) - mark_angle(base)) == pytest.approx(0.6, abs=1e-12)


def test_draw_robot_options_axis_and_aspect(robot):
    ax = drawing.draw_robot(robot, (0.2, 0.1), ax=new_ax())
    assert ax.get_aspect() == 1.0
    axis = one(ax, "motor_axis")
    assert np.allclose(axis.get_data(), [[0.0], [0.0]])
    # the rig fits inside the limits at any frame angle
    reach = np.max(np.hypot(*robot.params.shape.edge_point(np.linspace(0, 2 * np.pi, 200))))
    assert -ax.get_xlim()[0] > reach and ax.get_ylim()[1] > reach
    bare = drawing.draw_robot(robot, (0.2, 0.1), ax=new_ax(), show_axis=False, show_curve=False)
    assert by_gid(bare, "motor_axis") == [] and by_gid(bare, "ball_curve") == []
    assert len(by_gid(bare, "ball")) == 1


def test_draw_robot_uses_given_axes_and_makes_one_otherwise(robot):
    ax = new_ax()
    before = plt.get_fignums()
    assert drawing.draw_robot(robot, np.array([0.1, 0.2]), ax=ax) is ax
    assert plt.get_fignums() == before
    made = drawing.draw_robot(robot, [0.1, 0.2])
    assert made.figure.number in plt.get_fignums()
    made.figure.canvas.draw()  # renders headless
    plt.close(made.figure)


@pytest.mark.parametrize("q", [(0.1,), (0.1, 0.2, 0.3), np.zeros((2, 3)), 0.5])
def test_draw_robot_rejects_wrong_shape(robot, q):
    with pytest.raises(ValueError, match=r"\(theta, phi\).*\(2,\)"):
        drawing.draw_robot(robot, q, ax=new_ax())


def test_draw_robot_rejects_non_finite(robot):
    with pytest.raises(ValueError, match="finite"):
        drawing.draw_robot(robot, (np.nan, 0.0), ax=new_ax())


# -- animation ----------------------------------------------------------------
@pytest.fixture
def history():
    t = np.linspace(0.0, 2.0, 41)
    return fake_result(t, 0.3 * np.sin(3 * t), 0.2 + 0.8 * t)


@pytest.mark.parametrize("fps, duration, frames", [(25, None, 51), (10, 1.0, 11), (7, 0.5, 5), (1000, None, 250)])
def test_animation_frame_count(robot, history, fps, duration, frames):
    anim = drawing.animate(robot, history, fps=fps, duration=duration, ax=new_ax())
    assert isinstance(anim, FuncAnimation)
    assert len(anim.frame_times) == frames == min(250, round(fps * (duration or 2.0)) + 1)
    assert anim.frame_times[0] == 0.0
    assert anim.frame_times[-1] == pytest.approx(2.0 if duration is None else duration)
    # real-time playback, also when the cap thinned the frames out
    assert anim._interval * (frames - 1) == pytest.approx(1000 * (duration or 2.0))


def test_animation_max_frames(robot, history):
    anim = drawing.animate(robot, history, fps=25, ax=new_ax(), max_frames=12)
    assert len(anim.frame_times) == 12
    assert np.allclose(np.diff(anim.frame_times), 2.0 / 11)


def test_animation_frames_show_interpolated_state(robot, history):
    anim = drawing.animate(robot, history, fps=10, ax=new_ax())
    artists = anim.artists
    for k in (0, 7, 13, len(anim.frame_times) - 1):
        anim.show_frame(k)
        t = anim.frame_times[k]
        q = (np.interp(t, history.t, history.theta), np.interp(t, history.t, history.phi))
        assert np.allclose(artists["ball"].center, robot.ball_position(q), atol=1e-14)
        assert artists["ball"].radius == robot.params.ball_radius
        vertices = artists["frame"].get_xy()
        p = np.linspace(0.0, 2 * np.pi, len(vertices) - 1, endpoint=False)
        assert np.allclose(vertices[:-1], (rotation(q[0]) @ robot.params.shape.edge_point(p)).T, atol=1e-15)
        assert wrap(mark_angle(artists["ball_mark"]) - robot.ball_angle(q)) == pytest.approx(0.0, abs=1e-10)
        assert artists["time_label"].get_text() == f"t = {t:6.2f} s"
    # the artists are updated in place, not redrawn
    ax = artists["ball"].axes
    assert len(by_gid(ax, "ball")) == 1 and len(by_gid(ax, "frame")) == 1


def test_animation_holds_last_state_past_the_run(robot, history):
    anim = drawing.animate(robot, history, fps=5, duration=3.0, ax=new_ax())
    anim.show_frame(len(anim.frame_times) - 1)
    q_end = (history.theta[-1], history.phi[-1])
    assert np.allclose(anim.artists["ball"].center, robot.ball_position(q_end))


def test_animation_of_single_sample(robot):
    anim = drawing.animate(robot, fake_result(np.array([0.0]), np.array([0.1]), np.array([0.2])), ax=new_ax())
    assert len(anim.frame_times) == 1


@pytest.mark.parametrize(
    "kw, message",
    [({"fps": 0}, "fps"), ({"fps": -5}, "fps"), ({"duration": -1.0}, "duration"), ({"max_frames": 0}, "max_frames")],
)
def test_animate_rejects_bad_arguments(robot, history, kw, message):
    with pytest.raises(ValueError, match=message):
        drawing.animate(robot, history, ax=new_ax(), **kw)


def test_animate_rejects_bad_results(robot):
    with pytest.raises(TypeError, match="SimulationResult"):
        drawing.animate(robot, object(), ax=new_ax())
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="shapes"):
        drawing.animate(robot, fake_result(t, np.zeros(4), np.zeros(5)), ax=new_ax())
    with pytest.raises(ValueError, match="non-decreasing"):
        drawing.animate(robot, fake_result(t[::-1], np.zeros(5), np.zeros(5)), ax=new_ax())


def test_animation_html_of_a_simulation(robot):
    run = simulate(robot, None, (0.0, 0.3, 0.0, 0.0), 0.4)
    before = plt.get_fignums()
    html = drawing.animation_html(robot, run, fps=10)
    assert isinstance(html, str)
    assert "<script" in html
    assert html.count("data:image/png;base64") == 5  # round(10 * 0.4) + 1 frames
    # the figure is closed: no stray static copy in a notebook
    assert plt.get_fignums() == before


# -- phase portrait -----------------------------------------------------------
def legend_texts(ax):
    legend = ax.get_legend()
    assert legend is not None
    return [text.get_text() for text in legend.get_texts()]


def test_phase_portrait_shades_both_regions_where_they_are(both_regions):
    n = 80
    ax = drawing.plot_phase_portrait(both_regions, n=n, ax=new_ax())
    phi = np.linspace(-np.pi, np.pi, n)
    phi_d = np.linspace(-4, 4, n)
    with np.errstate(all="ignore"):
        regions = both_regions.forbidden_regions(phi[:, None], phi_d[None, :])
    for key in ("contact_lost", "slip"):
        shading = one(ax, key)
        paths = shading.get_paths()
        assert paths, f"no filled region for {key}"
        mask = regions[key]
        # grid points well inside (all 8 neighbours agree) are inside / outside the fill
        interior = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
        exterior = ~mask[1:-1, 1:-1] & ~mask[:-2, 1:-1] & ~mask[2:, 1:-1] & ~mask[1:-1, :-2] & ~mask[1:-1, 2:]
        i, j = np.nonzero(interior)
        k, m = np.nonzero(exterior)
        assert i.size > 20 and k.size > 20

        def inside(a, b):
            point = (phi[a + 1], phi_d[b + 1])
            return any(path.contains_point(point) for path in paths)

        rng = np.random.default_rng(0)
        for s in rng.choice(i.size, 15, replace=False):
            assert inside(i[s], j[s]), f"{key}: forbidden point not shaded"
        for s in rng.choice(k.size, 15, replace=False):
            assert not inside(k[s], m[s]), f"{key}: allowed point shaded"
    texts = " ".join(legend_texts(ax))
    assert "contact lost" in texts and "slip" in texts
    assert ax.get_xlabel().startswith(r"$\phi$") and ax.get_ylabel().startswith(r"$\dot\phi$")
    assert by_gid(ax, "alpha_zero") == []


def test_phase_portrait_legend_has_both_even_if_one_absent(regular):
    ax = drawing.plot_phase_portrait(regular, n=60, ax=new_ax())
    assert by_gid(ax, "contact_lost") == []  # no contact loss for this constraint in |phi_d| <= 4
    assert len(by_gid(ax, "slip")) == 1
    texts = " ".join(legend_texts(ax))
    assert "contact lost" in texts and "slip" in texts


def test_phase_curves_are_level_sets_of_integral_of_motion(regular):
    # n = 300: the small closed orbits about phi = 0 are only ~0.1 rad wide, and the
    # contour interpolation error falls off like 1/n^2
    ax = drawing.plot_phase_portrait(regular, n=300, ax=new_ax(), shade_forbidden=False)
    curves = one(ax, "phase_curves")
    assert len(curves.levels) == 30
    checked = 0
    for level, path in zip(curves.levels, curves.get_paths()):
        vertices = path.vertices
        if len(vertices) < 5:
            continue
        value = regular.integral_of_motion(vertices[:, 0], vertices[:, 1], phi0=0.0)
        # levels are in sign(I) sqrt|I| (about speed); grid-interpolation error only
        assert np.allclose(np.sign(value) * np.sqrt(np.abs(value)), level, atol=0.02 * max(1.0, abs(level)))
        checked += 1
    assert checked > 10


def test_phase_portrait_explicit_levels(regular):
    ax = drawing.plot_phase_portrait(regular, n=60, ax=new_ax(), shade_forbidden=False, levels=[1.0, 4.0, 9.0])
    assert list(one(ax, "phase_curves").levels) == [1.0, 4.0, 9.0]


def test_alpha_zero_lines_at_the_zeros(singular):
    zeros = singular.alpha_zeros(-np.pi, np.pi)
    assert zeros.size == 4
    with pytest.raises(SingularServoConstraintError):
        singular.phase_portrait(np.linspace(-np.pi, np.pi, 20), np.linspace(-1, 1, 3))
    ax = drawing.plot_phase_portrait(singular, n=80, ax=new_ax())
    lines = by_gid(ax, "alpha_zero")
    assert sorted(line.get_xdata()[0] for line in lines) == pytest.approx(list(zeros), abs=1e-12)
    # curves are drawn piecewise, one set per interval between zeros, none crossing a zero
    pieces = by_gid(ax, "phase_curves")
    assert len(pieces) == 5
    for piece in pieces:
        for path in piece.get_paths():
            if len(path.vertices):
                low, high = path.vertices[:, 0].min(), path.vertices[:, 0].max()
                assert not np.any((zeros > low) & (zeros < high))
    assert r"$\alpha = 0$" in legend_texts(ax)


def test_phase_portrait_survives_a_singular_piece(singular, monkeypatch):
    def refuse(phi, phi_d, phi0=0.0):
        raise SingularServoConstraintError("alpha vanishes", [0.0])

    monkeypatch.setattr(singular, "phase_portrait", refuse)
    with pytest.warns(RuntimeWarning, match="skipped"):
        ax = drawing.plot_phase_portrait(singular, n=40, ax=new_ax())
    assert by_gid(ax, "phase_curves") == []
    assert len(by_gid(ax, "alpha_zero")) == 4
    assert by_gid(ax, "slip") or by_gid(ax, "contact_lost")


def test_phase_portrait_orbit(regular):
    solution = regular.integrate(0.0, 1.0, 0.5, rtol=1e-8, atol=1e-10)
    ax = drawing.plot_phase_portrait(regular, n=40, ax=new_ax(), orbit=(solution.y[0], solution.y[1]))
    line = one(ax, "orbit")
    assert np.array_equal(line.get_xdata(), solution.y[0]) and np.array_equal(line.get_ydata(), solution.y[1])
    assert line.get_linewidth() >= 2
    assert "orbit" in legend_texts(ax)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"phi_range": (1.0, -1.0)}, "phi_range"),
        ({"phi_d_range": (0.0, np.inf)}, "phi_d_range"),
        ({"phi_range": 3.0}, "phi_range"),
        ({"n": 1}, "n must"),
        ({"n": 10.5}, "n must"),
        ({"levels": 0}, "levels"),
        ({"levels": []}, "levels"),
        ({"orbit": (np.zeros(3), np.zeros(4))}, "orbit"),
        ({"orbit": (np.zeros((2, 2)), np.zeros((2, 2)))}, "orbit"),
    ],
)
def test_phase_portrait_rejects_bad_input(regular, kw, message):
    with pytest.raises(ValueError, match=message):
        drawing.plot_phase_portrait(regular, ax=new_ax(), **kw)


# -- alpha, beta, gamma ---------------------------------------------------------
def test_alpha_beta_gamma_lines_are_the_coefficients(regular):
    ax = drawing.plot_alpha_beta_gamma(regular, n=50, ax=new_ax(), normalize=False)
    phi = np.linspace(0, 2 * np.pi, 50)
    for name, values in zip(("alpha", "beta", "gamma"), regular.coefficients(phi)):
        line = one(ax, name)
        assert np.allclose(line.get_xdata(), phi) and np.allclose(line.get_ydata(), values, rtol=1e-13, atol=0)
    assert by_gid(ax, "alpha_zeros") == []
    assert any(np.allclose(line.get_ydata(), 0.0) for line in ax.lines if line.get_gid() is None)  # zero line


def test_alpha_beta_gamma_normalised_and_zeros_marked(singular):
    ax = drawing.plot_alpha_beta_gamma(singular, n=300, ax=new_ax())
    for name in ("alpha", "beta", "gamma"):
        assert np.max(np.abs(one(ax, name).get_ydata())) == pytest.approx(1.0)
    markers = one(ax, "alpha_zeros")
    zeros = singular.alpha_zeros(0.0, 2 * np.pi)
    assert zeros.size == 4
    assert np.allclose(markers.get_xdata(), zeros) and np.allclose(markers.get_ydata(), 0.0)
    # alpha really changes sign at each marker
    alpha = singular.coefficients(np.concatenate([zeros - 1e-3, zeros + 1e-3]))[0]
    assert np.all(np.sign(alpha[:4]) != np.sign(alpha[4:]))


def test_alpha_beta_gamma_rejects_bad_input(regular):
    with pytest.raises(ValueError, match="phi_range"):
        drawing.plot_alpha_beta_gamma(regular, phi_range=(2.0, 2.0), ax=new_ax())
    with pytest.raises(ValueError, match="n must"):
        drawing.plot_alpha_beta_gamma(regular, n=0, ax=new_ax())


# -- curve geometry --------------------------------------------------------------
def test_curve_geometry_colours_by_signed_curvature(robot):
    ax = drawing.plot_curve_geometry(robot, ax=new_ax(), normals=12)
    edge = one(ax, "edge")
    assert isinstance(edge, LineCollection)
    segments = edge.get_segments()
    midpoints = np.array([0.5 * (s[0] + s[1]) for s in segments])
    kappa = np.asarray(edge.get_array())
    # the butterfly is concave (kappa < 0) at the waists on the y axis, convex at the wings
    near_waist = np.abs(midpoints[:, 0]) < 0.01
    near_wing = np.abs(midpoints[:, 1]) < 0.01
    assert np.all(kappa[near_waist] < 0) and np.all(kappa[near_wing] > 0)
    assert kappa.min() == pytest.approx(-1 / robot.curve.waist_radius_of_curvature(), rel=5e-3)
    assert edge.norm.vcenter == 0.0  # zero curvature is the neutral colour
    assert len(ax.figure.axes) == 2  # the colorbar


def test_curve_geometry_normals_are_outward_unit_normals(robot):
    ax = drawing.plot_curve_geometry(robot, ax=new_ax(), normals=16)
    quiver = one(ax, "normals")
    assert isinstance(quiver, Quiver)
    assert quiver.N == 16
    p = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    edge = robot.params.shape.edge_point(p)
    assert np.allclose(quiver.X, edge[0]) and np.allclose(quiver.Y, edge[1])
    directions = np.array([quiver.U, quiver.V])
    directions /= np.hypot(*directions)
    rho = robot.curve.rho_at_p(p)
    # rho = delta + R n: the arrows point from the edge towards the ball-centre curve
    assert np.allclose(directions, (rho - edge) / robot.params.rolling_radius, atol=1e-12)
    assert one(drawing.plot_curve_geometry(robot.curve, ax=new_ax(), normals=0), "edge") is not None
    assert by_gid(drawing.plot_curve_geometry(robot.curve, ax=new_ax(), normals=0), "normals") == []


def test_curve_geometry_annotates_waist(robot):
    ax = drawing.plot_curve_geometry(robot.curve, ax=new_ax(), normals=0)
    label = one(ax, "waist_label")
    radius = robot.curve.waist_radius_of_curvature()
    assert f"{radius * 1e3:.1f} mm" in label.get_text()
    circle = one(ax, "waist_circle")
    assert circle.radius == pytest.approx(radius)
    # the osculating circle touches the edge at the waist (top, p = 0)
    top = robot.params.shape.edge_point(0.0)
    assert np.hypot(*(np.asarray(circle.center) - top)) == pytest.approx(radius, rel=1e-3)
    ax.figure.canvas.draw()


def test_curve_geometry_of_convex_frame_has_no_waist():
    circle_robot = be.ButterflyRobot(be.preset("icra2015").replace(shape=be.CosineSeries([0.1])))
    ax = drawing.plot_curve_geometry(circle_robot, ax=new_ax(), normals=6)
    assert by_gid(ax, "waist_label") == [] and by_gid(ax, "waist_circle") == []
    assert np.allclose(one(ax, "edge").get_array(), 10.0)  # kappa = 1/r > 0 on a circle


def test_curve_geometry_rejects_bad_input(robot):
    with pytest.raises(TypeError, match="ButterflyRobot or a BallCurve"):
        drawing.plot_curve_geometry("butterfly", ax=new_ax())
    with pytest.raises(ValueError, match="normals"):
        drawing.plot_curve_geometry(robot, ax=new_ax(), normals=-1)


# -- the module ------------------------------------------------------------------
def test_public_names_and_docstrings():
    assert set(drawing.__all__) >= {"draw_robot", "animate", "animation_html", "plot_phase_portrait",
                                    "plot_alpha_beta_gamma", "plot_curve_geometry"}
    for name in drawing.__all__:
        doc = getattr(drawing, name).__doc__
        assert doc and "Examples" in doc, name
