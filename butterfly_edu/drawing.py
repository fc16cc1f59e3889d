"""Pictures of the butterfly robot: the rig to scale, animations and phase portraits.

Everything uses matplotlib's object-oriented API and works headless (Agg).
A function given no ``ax`` makes a new figure with ``plt.subplots``; given an
``ax`` it draws there and touches no other global state. Every function
returns the Axes it drew on.

The artists that carry meaning get a ``gid`` so that code (and tests) can find
them again with ``ax.findobj(lambda a: a.get_gid() == name)``:

================  ==========================================================
gid               artist
================  ==========================================================
``frame``         :class:`~matplotlib.patches.Polygon` of the frame edge (world)
``motor_axis``    marker at the origin
``ball_curve``    dashed ball-centre curve rho (world)
``ball``          :class:`~matplotlib.patches.Circle` of the ball, true radius R_b
``ball_mark``     radial line showing the ball's spin angle
``time_label``    the clock of an animation
``phase_curves``  contour sets of the integral of motion
``contact_lost``  shading where ``F_n <= 0``
``slip``          shading where ``|F_t| >= mu_eff F_n``
``alpha_zero``    vertical lines where alpha = 0
``orbit``         a user-supplied orbit in the phase plane
================  ==========================================================

Examples
--------
>>> import matplotlib
>>> matplotlib.use("Agg")
>>> import butterfly_edu as be
>>> from butterfly_edu.drawing import draw_robot
>>> robot = be.ButterflyRobot()
>>> ax = draw_robot(robot, (0.3, 0.5))
>>> ball = [a for a in ax.patches if a.get_gid() == "ball"][0]
>>> bool(abs(ball.radius - robot.params.ball_radius) < 1e-15)
True
"""
from __future__ import annotations

import re
import warnings

import numpy as np
from matplotlib.animation import FuncAnimation
from matplotlib.collections import LineCollection
from matplotlib.colors import CenteredNorm
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from .geometry import BallCurve, edge_geometry
from .reduced import SingularServoConstraintError

__all__ = [
    "draw_robot",
    "RobotAnimation",
    "animate",
    "animation_html",
    "offline_jshtml",
    "plot_phase_portrait",
    "plot_alpha_beta_gamma",
    "plot_curve_geometry",
]

#: Samples of the frame edge and of rho per turn: smooth at notebook sizes,
#: cheap enough to recompute the rotated polygon every animation frame.
_EDGE_SAMPLES = 400

#: Colours and hatches of the two forbidden regions: hatches keep them apart
#: in greyscale print and for colour-blind readers.
_CONTACT_LOST_STYLE = {"color": "#D55E00", "hatch": "\\\\", "label": r"contact lost ($F_n \leq 0$)"}
_SLIP_STYLE = {"color": "#E69F00", "hatch": "//", "label": r"slip ($|F_t| \geq \mu_{\mathrm{eff}} F_n$)"}


# -- input checks -------------------------------------------------------------
def _new_axes(ax, figsize=(5.0, 5.0)):
    if ax is not None:
        return ax
    # pyplot only to create a figure; imported here so importing this module
    # never selects a backend.
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize)
    return ax


def _configuration(q):
    q = np.asarray(q, dtype=float)
    if q.shape != (2,):
        raise ValueError(f"q must be a (theta, phi) pair of shape (2,), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"q must be finite, got {q.tolist()}")
    return q


def _interval(value, name):
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high) of numbers, got {value!r}") from None
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        raise ValueError(f"{name} must be finite with low < high, got ({low}, {high})")
    return low, high


def _count(value, name, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _curve_of(robot_or_curve):
    if isinstance(robot_or_curve, BallCurve):
        return robot_or_curve
    curve = getattr(robot_or_curve, "curve", None)
    if isinstance(curve, BallCurve):
        return curve
    raise TypeError(f"expected a ButterflyRobot or a BallCurve, got {type(robot_or_curve).__name__}")


def _rotation(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


# -- the rig ------------------------------------------------------------------
class _RobotArtists:
    """The artists of one picture of the rig, and how to move them to a new q.

    Shared by :func:`draw_robot` and :func:`animate`, so a still and an
    animation frame of the same state are the same picture.
    """

    def __init__(self, robot, ax, show_axis=True, show_curve=True):
        self.robot = robot
        self.ax = ax
        p = np.linspace(0.0, 2 * np.pi, _EDGE_SAMPLES, endpoint=False)
        # Frame coordinates, computed once; each state only rotates them.
        self.edge = np.asarray(robot.params.shape.edge_point(p))
        self.rho = np.asarray(robot.curve.rho_at_p(p))
        R_b = robot.params.ball_radius
        self.frame = Polygon(self.edge.T, closed=True, facecolor="0.88", edgecolor="0.2", linewidth=1.2,
                             zorder=1, gid="frame", label="frame")
        ax.add_patch(self.frame)
        self.curve = None
        if show_curve:
            (self.curve,) = ax.plot(*np.column_stack([self.rho, self.rho[:, :1]]), linestyle="--", color="0.45",
                                    linewidth=0.8, zorder=2, gid="ball_curve", label=r"ball-centre curve $\rho$")
        if show_axis:
            ax.plot([0.0], [0.0], marker="o", markersize=5, color="k", linestyle="none", zorder=4,
                    gid="motor_axis", label="motor axis")
        self.ball = Circle((0.0, 0.0), R_b, facecolor="#0072B2", edgecolor="navy", alpha=0.85, zorder=3,
                           gid="ball", label="ball")
        ax.add_patch(self.ball)
        (self.mark,) = ax.plot([0.0, 0.0], [0.0, R_b], color="white", linewidth=2.0, solid_capstyle="butt",
                               zorder=5, gid="ball_mark")
        # Fixed square limits that contain the rig at any theta, so an
        # animation does not jump and a still is to scale in metres.
        reach = max(np.max(np.hypot(*self.edge)), np.max(np.hypot(*self.rho)) + R_b) * 1.08
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")

    def update(self, theta, centre, spin):
        """Move the artists to frame angle ``theta``, ball centre and spin angle."""
        T = _rotation(theta)
        self.frame.set_xy((T @ self.edge).T)
        if self.curve is not None:
            rho = T @ self.rho
            self.curve.set_data(np.append(rho[0], rho[0, 0]), np.append(rho[1], rho[1, 0]))
        self.ball.set_center((float(centre[0]), float(centre[1])))
        # The mark is a body-fixed radius of the ball: it points straight up
        # (+y) when the spin angle is 0 and turns counter-clockwise with it.
        R_b = self.robot.params.ball_radius
        tip = (centre[0] - R_b * np.sin(spin), centre[1] + R_b * np.cos(spin))
        self.mark.set_data([centre[0], tip[0]], [centre[1], tip[1]])
        return [a for a in (self.frame, self.curve, self.ball, self.mark) if a is not None]


def draw_robot(robot, q, ax=None, show_axis=True, show_curve=True):
    """Draw the rig to scale (metres) in the configuration ``q = (theta, phi)``.

    The frame edge is rotated by theta; the ball is a circle of its true
    radius ``R_b`` (not the rolling radius R) centred at
    ``robot.ball_position(q)``, with a radial mark at the ball's absolute
    spin angle ``robot.ball_angle(q)`` (the mark points up, +y, at spin 0 and
    turns counter-clockwise with the spin).

    Parameters
    ----------
    robot : ButterflyRobot
    q : sequence of 2 floats
        ``(theta, phi)`` in rad: frame angle (CCW) and ball-centre polar angle
        in frame coordinates.
    ax : matplotlib.axes.Axes, optional
        Where to draw; a new figure if omitted.
    show_axis : bool, optional
        Mark the motor axis at the origin.
    show_curve : bool, optional
        Draw the dashed ball-centre curve rho.

    Returns
    -------
    matplotlib.axes.Axes
        With equal aspect; the artists carry the gids listed in the module
        docstring (``frame``, ``ball``, ``ball_mark``, ...).

    Raises
    ------
    ValueError
        If q is not a finite pair of shape ``(2,)``.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import butterfly_edu as be
    >>> ax = draw_robot(be.ButterflyRobot(), (0.0, 0.0))
    >>> ax.get_aspect()
    1.0
    """
    q = _configuration(q)
    ax = _new_axes(ax)
    artists = _RobotArtists(robot, ax, show_axis=show_axis, show_curve=show_curve)
    artists.update(q[0], robot.ball_position(q), float(robot.ball_angle(q)))
    return ax


# -- animation ----------------------------------------------------------------
class RobotAnimation(FuncAnimation):
    """A :class:`~matplotlib.animation.FuncAnimation` of a simulated run.

    Made by :func:`animate`. Besides the usual animation API it exposes the
    frame schedule, for inspection and tests.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
    frame_times : numpy.ndarray
        Simulation time (s) of each frame.
    theta, phi : numpy.ndarray
        The state interpolated at ``frame_times``.
    artists : dict
        ``frame``, ``ball_curve`` (or None), ``ball``, ``ball_mark``,
        ``time_label``.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import numpy as np, butterfly_edu as be
    >>> from butterfly_edu.simulation import simulate
    >>> robot = be.ButterflyRobot()
    >>> anim = animate(robot, simulate(robot, None, (0.0, 0.2, 0.0, 0.0), 0.5), fps=10)
    >>> ball = anim.show_frame(3)[2]         # frame, rho, ball, mark, label
    >>> bool(np.allclose(ball.center, robot.ball_position((anim.theta[3], anim.phi[3]))))
    True
    >>> anim.figure.canvas.draw()            # a first render starts the animation
    """

    def __init__(self, fig, update, frame_times, theta, phi, artists, interval):
        self.figure = fig
        self.frame_times = frame_times
        self.theta = theta
        self.phi = phi
        self.artists = artists
        self._update = update
        # blit=False: to_jshtml redraws every frame anyway, and blitting the
        # rotating frame polygon would need a static background it lacks.
        super().__init__(fig, update, frames=len(frame_times), interval=interval, blit=False, repeat=True,
                         cache_frame_data=False)

    def show_frame(self, index):
        """Move the artists to frame ``index`` (without rendering) and return them."""
        return self._update(index)


def _check_result(result):
    try:
        t, theta, phi = (np.asarray(getattr(result, name), dtype=float) for name in ("t", "theta", "phi"))
    except AttributeError:
        raise TypeError(f"result must be a SimulationResult (with t, theta, phi), got {type(result).__name__}") from None
    if t.ndim != 1 or t.size == 0 or theta.shape != t.shape or phi.shape != t.shape:
        raise ValueError(
            f"result.t, result.theta and result.phi must be 1-D of one length >= 1, "
            f"got shapes {t.shape}, {theta.shape}, {phi.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(theta)) and np.all(np.isfinite(phi))):
        raise ValueError("result contains non-finite times or states")
    if np.any(np.diff(t) < 0):
        raise ValueError("result.t must be non-decreasing")
    return t, theta, phi


def animate(robot, result, fps=25, duration=None, ax=None, max_frames=250):
    """Replay a simulated run as an animation of the rig.

    The state is interpolated linearly (``numpy.interp``) at evenly spaced
    frame times from ``result.t[0]`` to ``result.t[0] + duration``, both
    ends included, so there are ``min(max_frames, round(fps * duration) + 1)``
    frames. If the cap applies the frames are spread further apart in
    simulation time, and the playback interval grows so that the replay
    still runs in real time. Past the end of the run the last state is held.

    Parameters
    ----------
    robot : ButterflyRobot
    result : SimulationResult
        Uses ``t``, ``theta`` and ``phi`` (phi unwrapped, as the simulator
        reports it, so interpolation does not jump at +-pi).
    fps : float, optional
        Frames per second of simulation time.
    duration : float, optional
        Simulation time to show (s); the whole run by default.
    ax : matplotlib.axes.Axes, optional
        A new figure if omitted; that one has no axis ticks (they dominate
        the rendering time) but a 5 cm scale bar instead.
    max_frames : int, optional
        Cap on the number of frames, so that rendering takes seconds.

    Returns
    -------
    RobotAnimation
        A :class:`~matplotlib.animation.FuncAnimation` that moves the frame
        polygon, rho, the ball, its mark and a time label (no redrawing).

    Raises
    ------
    ValueError
        On a non-positive fps or max_frames, a negative duration, or a
        malformed result.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import butterfly_edu as be
    >>> from butterfly_edu.simulation import simulate
    >>> robot = be.ButterflyRobot()
    >>> run = simulate(robot, None, (0.0, 0.2, 0.0, 0.0), 1.0)
    >>> anim = animate(robot, run, fps=20)
    >>> len(anim.frame_times)
    21
    >>> anim.figure.canvas.draw()            # a first render starts the animation
    """
    t, theta, phi = _check_result(result)
    fps = float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    max_frames = _count(max_frames, "max_frames", 1)
    span = float(t[-1] - t[0])
    duration = span if duration is None else float(duration)
    if not (np.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be a finite number >= 0 (s), got {duration}")
    frames = min(max_frames, int(round(fps * duration)) + 1)
    frame_times = t[0] + np.linspace(0.0, duration, frames)
    # np.interp holds the end values outside the run: a shorter run simply
    # stops moving instead of extrapolating.
    theta_f = np.interp(frame_times, t, theta)
    phi_f = np.interp(frame_times, t, phi)
    q = np.array([theta_f, phi_f])
    centres = np.asarray(robot.ball_position(q)).reshape(2, frames)
    spins = np.asarray(robot.ball_angle(q)).reshape(frames)

    own_axes = ax is None
    ax = _new_axes(ax, figsize=(4.5, 4.5))
    rig = _RobotArtists(robot, ax)
    if own_axes:
        # Tick labels are ~90 % of the drawing time of a frame; a scale bar
        # keeps the picture readable in metres at a fraction of the cost.
        ax.set_axis_off()
        reach = ax.get_xlim()[1]
        corner = -0.92 * reach
        ax.plot([corner, corner + 0.05], [corner, corner], color="k", linewidth=2.5, solid_capstyle="butt",
                gid="scale_bar")
        ax.text(corner + 0.025, corner + 0.01, "5 cm", ha="center", va="bottom", fontsize="small")
    label = ax.text(0.03, 0.96, "", transform=ax.transAxes, va="top", ha="left", family="monospace",
                    gid="time_label")

    def update(index):
        moved = rig.update(theta_f[index], centres[:, index], spins[index])
        label.set_text(f"t = {frame_times[index]:6.2f} s")
        return moved + [label]

    update(0)
    artists = {"frame": rig.frame, "ball_curve": rig.curve, "ball": rig.ball, "ball_mark": rig.mark,
               "time_label": label}
    # Real-time playback even when max_frames thinned the frames out.
    interval = 1000.0 * duration / (frames - 1) if frames > 1 else 1000.0 / fps
    return RobotAnimation(ax.figure, update, frame_times, theta_f, phi_f, artists, interval)


#: matplotlib's player buttons use Font Awesome icons from a CDN; these Unicode symbols replace them.
_PLAYER_ICONS = {
    "fa-minus": "&#8722;", "fa-plus": "+", "fa-fast-backward": "&#9198;", "fa-step-backward": "&#9664;&#10073;",
    "fa-play fa-flip-horizontal": "&#9664;", "fa-pause": "&#10073;&#10073;", "fa-play": "&#9654;",
    "fa-step-forward": "&#10073;&#9654;", "fa-fast-forward": "&#9197;",
}


def offline_jshtml(html):
    """matplotlib's ``to_jshtml`` player without its Font Awesome stylesheet (loaded from a CDN).

    The ``<link>`` to the CDN is removed and each icon is replaced by a Unicode symbol, so the
    player works offline (exported slides, the course site, a lab without internet).

    Parameters
    ----------
    html : str
        The output of :meth:`matplotlib.animation.Animation.to_jshtml`.

    Returns
    -------
    str

    Examples
    --------
    >>> page = '<link rel="stylesheet" href="https://cdn.example/font-awesome.min.css">'
    >>> page += '<button><i class="fa fa-play"></i></button>'
    >>> offline_jshtml(page)
    '<button>&#9654;</button>'
    """
    html = re.sub(r"<link[^>]*font-awesome[^>]*>", "", html, flags=re.IGNORECASE)
    for icon, symbol in _PLAYER_ICONS.items():
        html = html.replace(f'<i class="fa {icon}"></i>', symbol)
    return html


def animation_html(robot, result, **kw):
    """The animation of a run as self-contained HTML/JavaScript.

    Shows in a notebook with ``IPython.display.HTML(animation_html(...))``.
    The animation's figure is closed afterwards so that the notebook does not
    also show a stray static copy of it.

    Parameters
    ----------
    robot : ButterflyRobot
    result : SimulationResult
    **kw
        Passed to :func:`animate` (``fps``, ``duration``, ``ax``, ``max_frames``).

    Returns
    -------
    str
        The output of :meth:`~matplotlib.animation.Animation.to_jshtml`.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import butterfly_edu as be
    >>> from butterfly_edu.simulation import simulate
    >>> robot = be.ButterflyRobot()
    >>> run = simulate(robot, None, (0.0, 0.2, 0.0, 0.0), 0.2)
    >>> html = animation_html(robot, run, fps=10)
    >>> "<script" in html, "https://" in html        # works offline: no stylesheet from a CDN
    (True, False)
    """
    anim = animate(robot, result, **kw)
    figure = anim.figure
    try:
        return offline_jshtml(anim.to_jshtml())
    finally:
        import matplotlib.pyplot as plt

        # Deregister from pyplot (a no-op for figures pyplot does not manage).
        plt.close(figure)


# -- phase plane --------------------------------------------------------------
def _signed_sqrt(values):
    # I ~ phi_d^2 near phi0, so contours equally spaced in sign(I) sqrt|I| are
    # roughly equally spaced in speed, instead of crowding at high speeds.
    return np.sign(values) * np.sqrt(np.abs(values))


def _sub_intervals(low, high, zeros):
    """Pieces of ``[low, high]`` between zeros of alpha, kept clear of them."""
    zeros = np.asarray(zeros, dtype=float)
    edges = np.concatenate([[low], zeros, [high]])
    singular = np.concatenate([[np.any(zeros == low)], np.ones(zeros.size, bool), [np.any(zeros == high)]])
    pieces = []
    for a, b, at_zero_a, at_zero_b in zip(edges[:-1], edges[1:], singular[:-1], singular[1:]):
        # ReducedDynamics tabulates 1e-3 rad beyond the requested phi, so stay
        # more than that away from each zero.
        margin = max(2e-3, 0.01 * (b - a))
        a, b = a + margin * at_zero_a, b - margin * at_zero_b
        if b > a:
            pieces.append((a, b))
    return pieces


def plot_phase_portrait(reduced, phi_range=(-np.pi, np.pi), phi_d_range=(-4.0, 4.0), n=300, ax=None, levels=30,
                        shade_forbidden=True, orbit=None):
    """Phase portrait of the reduced dynamics ``alpha phi_dd + beta phi_d^2 + gamma = 0``.

    The phase curves are level sets of the integral of motion
    (``reduced.phase_portrait``). The integral is not defined across a zero
    of alpha, so if alpha vanishes in ``phi_range`` the curves are drawn
    separately on each piece between zeros (each piece with its own
    reference ``phi0`` at its middle), and the zeros are drawn as vertical
    dashed lines. The regions where rolling under the servo constraint fails
    are shaded: contact lost (red, ``\\\\`` hatch) and slip (orange, ``//``).

    Parameters
    ----------
    reduced : ReducedDynamics
    phi_range : (float, float), optional
        ``phi`` interval (rad).
    phi_d_range : (float, float), optional
        ``phi_d`` interval (rad/s).
    n : int, optional
        Grid points along each axis.
    ax : matplotlib.axes.Axes, optional
    levels : int or array_like, optional
        An int asks for that many curves per piece, equally spaced in
        ``sign(I) sqrt(|I|)`` between its 1st and 99th percentiles (roughly
        equally spaced in speed). An array gives the values of I directly
        (only meaningful when alpha has no zero in the range, since each
        piece has its own reference).
    shade_forbidden : bool, optional
        Shade the forbidden regions and add a legend for them.
    orbit : (array_like, array_like), optional
        ``(phi, phi_d)`` of an orbit to draw as a thick line.

    Returns
    -------
    matplotlib.axes.Axes

    Raises
    ------
    ValueError
        On a bad range, grid size, levels or orbit.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import sympy as sp, butterfly_edu as be
    >>> x = sp.Symbol("phi")
    >>> vhc = be.ServoConstraint.from_expression(x + 0.1 * sp.sin(2 * x), x)
    >>> ax = plot_phase_portrait(be.ButterflyRobot().reduced_dynamics(vhc), n=60)
    >>> ax.get_xlabel()
    '$\\\\phi$ [rad]'
    """
    phi_low, phi_high = _interval(phi_range, "phi_range")
    phi_d_low, phi_d_high = _interval(phi_d_range, "phi_d_range")
    n = _count(n, "n", 2)
    if isinstance(levels, (int, np.integer)) and not isinstance(levels, bool):
        levels = _count(levels, "levels", 1)
        level_values = None
    else:
        level_values = np.sort(np.asarray(levels, dtype=float).ravel())
        if level_values.size == 0 or not np.all(np.isfinite(level_values)):
            raise ValueError(f"levels must be a positive int or a non-empty array of finite values, got {levels!r}")
    if orbit is not None:
        try:
            orbit_phi, orbit_phi_d = (np.asarray(v, dtype=float) for v in orbit)
        except (TypeError, ValueError):
            raise ValueError("orbit must be a pair (phi_array, phi_d_array)") from None
        if orbit_phi.ndim != 1 or orbit_phi.shape != orbit_phi_d.shape:
            raise ValueError(
                f"orbit arrays must be 1-D of equal length, got shapes {orbit_phi.shape} and {orbit_phi_d.shape}"
            )

    ax = _new_axes(ax, figsize=(7.0, 4.5))
    phi = np.linspace(phi_low, phi_high, n)
    phi_d = np.linspace(phi_d_low, phi_d_high, n)
    zeros = np.asarray(reduced.alpha_zeros(phi_low, phi_high), dtype=float)
    handles = []

    if shade_forbidden:
        # alpha = 0 on the grid makes phi_dd (hence the forces) inf or nan;
        # those cells are then neither lost nor slipping, which is harmless.
        with np.errstate(all="ignore"):
            regions = reduced.forbidden_regions(phi[:, None], phi_d[None, :])
        for key, style in (("contact_lost", _CONTACT_LOST_STYLE), ("slip", _SLIP_STYLE)):
            mask = np.asarray(regions[key], dtype=float)
            if mask.any():
                shading = ax.contourf(phi, phi_d, mask.T, levels=[0.5, 1.5], colors=[style["color"]], alpha=0.3,
                                      hatches=[style["hatch"]], zorder=1)
                shading.set_gid(key)
            # Proxy patches: a ContourSet has no legend entry of its own, and
            # the key should name both regions even if one is absent here.
            handles.append(Patch(facecolor=style["color"], alpha=0.3, hatch=style["hatch"], edgecolor=style["color"],
                                 label=style["label"]))

    for low, high in _sub_intervals(phi_low, phi_high, zeros):
        inside = phi[(phi >= low) & (phi <= high)]
        piece = inside if inside.size >= 2 else np.linspace(low, high, 2)
        try:
            with np.errstate(all="ignore"):
                values = reduced.phase_portrait(piece, phi_d, phi0=0.5 * (low + high))
        except SingularServoConstraintError as error:
            # A zero the sampling in alpha_zeros missed: skip this piece
            # rather than fail the whole picture.
            warnings.warn(f"phase curves skipped on [{low:.3f}, {high:.3f}]: {error}", RuntimeWarning, stacklevel=2)
            continue
        if level_values is None:
            field = _signed_sqrt(values)
            finite = field[np.isfinite(field)]
            if finite.size == 0:
                continue
            bottom, top = np.percentile(finite, [1, 99])
            if not top > bottom:
                continue
            curves = ax.contour(piece, phi_d, field.T, levels=np.linspace(bottom, top, levels), colors="0.25",
                                linewidths=0.8, zorder=2)
        else:
            curves = ax.contour(piece, phi_d, values.T, levels=level_values, colors="0.25", linewidths=0.8, zorder=2)
        curves.set_gid("phase_curves")

    for zero in zeros:
        ax.axvline(zero, color="#CC79A7", linestyle="--", linewidth=1.2, zorder=3, gid="alpha_zero")
    if zeros.size:
        handles.append(Line2D([], [], color="#CC79A7", linestyle="--", label=r"$\alpha = 0$"))

    if orbit is not None:
        (line,) = ax.plot(orbit_phi, orbit_phi_d, color="#0072B2", linewidth=2.5, zorder=4, gid="orbit",
                          label="orbit")
        handles.append(line)

    ax.set_xlim(phi_low, phi_high)
    ax.set_ylim(phi_d_low, phi_d_high)
    ax.set_xlabel(r"$\phi$ [rad]")
    ax.set_ylabel(r"$\dot\phi$ [rad/s]")
    ax.set_title(f"phase portrait of {getattr(reduced.vhc, 'name', 'the servo constraint')}", fontsize="medium")
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.9)
    return ax


def plot_alpha_beta_gamma(reduced, phi_range=(0.0, 2 * np.pi), n=600, ax=None, normalize=True):
    """The coefficients ``alpha, beta, gamma`` of the reduced dynamics against phi.

    The zeros of alpha (where the reduced dynamics are singular) are marked
    on the zero line; the zeros of gamma are the equilibria of the motion
    along the constraint.

    Parameters
    ----------
    reduced : ReducedDynamics
    phi_range : (float, float), optional
    n : int, optional
        Number of samples.
    ax : matplotlib.axes.Axes, optional
    normalize : bool, optional
        Divide each coefficient by its largest magnitude on the range (given
        in the legend). alpha and beta (kg m^2) are much smaller than gamma
        (N m) on the rig, so on one raw scale alpha would look flat; the
        signs and zeros, which are what matter, stay as they are.

    Returns
    -------
    matplotlib.axes.Axes
        Lines with gids ``alpha``, ``beta``, ``gamma``; zero markers ``alpha_zeros``.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import sympy as sp, butterfly_edu as be
    >>> x = sp.Symbol("phi")
    >>> vhc = be.ServoConstraint.from_expression(x + 0.1 * sp.sin(2 * x), x)
    >>> ax = plot_alpha_beta_gamma(be.ButterflyRobot().reduced_dynamics(vhc), n=100)
    >>> [line.get_gid() for line in ax.lines[:3]]
    ['alpha', 'beta', 'gamma']
    """
    phi_low, phi_high = _interval(phi_range, "phi_range")
    n = _count(n, "n", 2)
    ax = _new_axes(ax, figsize=(7.0, 3.5))
    phi = np.linspace(phi_low, phi_high, n)
    coefficients = reduced.coefficients(phi)
    units = (r"kg m$^2$", r"kg m$^2$", "N m")
    for name, values, unit, colour in zip(("alpha", "beta", "gamma"), coefficients, units,
                                          ("#0072B2", "#E69F00", "#009E73")):
        values = np.asarray(values, dtype=float)
        if normalize:
            scale = float(np.max(np.abs(values)))
            scale = scale if scale > 0 else 1.0
            label = rf"$\{name}$ / {scale:.3g} {unit}"
        else:
            scale, label = 1.0, rf"$\{name}$ ({unit})"
        ax.plot(phi, values / scale, color=colour, label=label, gid=name)
    ax.axhline(0.0, color="0.3", linewidth=0.8, zorder=0)
    zeros = np.asarray(reduced.alpha_zeros(phi_low, phi_high), dtype=float)
    if zeros.size:
        ax.plot(zeros, np.zeros_like(zeros), linestyle="none", marker="o", markersize=7, markerfacecolor="none",
                markeredgecolor="#D55E00", markeredgewidth=1.5, gid="alpha_zeros", label=r"$\alpha = 0$ (singular)")
    ax.set_xlim(phi_low, phi_high)
    ax.set_xlabel(r"$\phi$ [rad]")
    ax.set_ylabel("normalised coefficient" if normalize else "coefficient")
    # outside the axes: inside, "best" can hide the extremes of beta (the minimum the text talks about)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    return ax


# -- geometry -----------------------------------------------------------------
def plot_curve_geometry(robot_or_curve, ax=None, normals=24):
    """The frame edge coloured by signed curvature, the ball-centre curve and normals.

    Convex parts of the edge have ``kappa > 0`` and concave ones (the waists)
    ``kappa < 0``. If there is a waist, its osculating circle is drawn and its
    radius of curvature annotated: the rolling radius R must stay below it,
    or the ball-centre curve cusps.

    Parameters
    ----------
    robot_or_curve : ButterflyRobot or BallCurve
    ax : matplotlib.axes.Axes, optional
    normals : int, optional
        Number of outward unit normals drawn (as quiver arrows), equally
        spaced in the edge angle p; 0 for none.

    Returns
    -------
    matplotlib.axes.Axes
        Artists with gids ``edge`` (LineCollection), ``ball_curve``,
        ``normals`` (Quiver), ``waist_circle`` and ``waist_label`` (if any).

    Raises
    ------
    TypeError
        If given neither a robot nor a BallCurve.
    ValueError
        If normals is not an integer >= 0.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import butterfly_edu as be
    >>> ax = plot_curve_geometry(be.ButterflyRobot(), normals=8)
    >>> [t.get_gid() for t in ax.texts]
    ['waist_label']
    """
    curve = _curve_of(robot_or_curve)
    normals = _count(normals, "normals", 0)
    ax = _new_axes(ax, figsize=(6.0, 5.0))
    p = np.linspace(0.0, 2 * np.pi, _EDGE_SAMPLES + 1)
    edge = edge_geometry(curve.profile, p)
    points = edge.delta.T
    segments = np.stack([points[:-1], points[1:]], axis=1)
    # Each segment gets the curvature at its midpoint parameter.
    kappa = edge_geometry(curve.profile, 0.5 * (p[:-1] + p[1:])).curvature
    coloured = LineCollection(segments, cmap="coolwarm", norm=CenteredNorm(0.0), linewidths=3.0, zorder=2,
                              gid="edge")
    coloured.set_array(kappa)
    ax.add_collection(coloured)
    ax.figure.colorbar(coloured, ax=ax, label=r"edge curvature $\kappa$ [1/m], $>0$ convex")
    rho = curve.rho_at_p(p)
    ax.plot(rho[0], rho[1], linestyle="--", color="0.35", linewidth=1.0, zorder=3, gid="ball_curve",
            label=rf"ball-centre curve $\rho$ (R = {curve.rolling_radius * 1e3:.2f} mm)")
    ax.plot([0.0], [0.0], marker="+", markersize=8, color="k", linestyle="none", gid="motor_axis")
    scale = float(np.max(np.hypot(*edge.delta)))
    if normals:
        p_n = np.linspace(0.0, 2 * np.pi, normals, endpoint=False)
        at = edge_geometry(curve.profile, p_n)
        length = 0.15 * scale
        ax.quiver(at.delta[0], at.delta[1], length * at.normal[0], length * at.normal[1], angles="xy",
                  scale_units="xy", scale=1.0, width=0.004, color="#009E73", zorder=4, gid="normals",
                  label="outward normal $n$")
    waist = curve.waist_radius_of_curvature()
    # Limits fit the frame; a large osculating circle is simply clipped.
    reach = max(scale, float(np.max(np.hypot(*rho))))
    if np.isfinite(waist):
        i = int(np.argmin(edge.curvature))
        # Centre of curvature delta - n / kappa: outside the frame for a waist.
        centre = edge.delta[:, i] - edge.normal[:, i] / edge.curvature[i]
        ax.add_patch(Circle(centre, waist, fill=False, linestyle=":", edgecolor="#0072B2", linewidth=1.0,
                            zorder=1, gid="waist_circle"))
        ax.annotate(
            f"waist: radius of curvature {waist * 1e3:.1f} mm\n(R = {curve.rolling_radius * 1e3:.2f} mm must stay below)",
            xy=edge.delta[:, i], xytext=(0.5, 0.4), textcoords="axes fraction", ha="center", va="center",
            fontsize="small", arrowprops={"arrowstyle": "->", "color": "0.3"}, gid="waist_label",
        )
    reach *= 1.08
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m], frame coordinates")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower right", fontsize="small")
    return ax
