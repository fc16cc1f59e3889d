"""Presentation helpers shared by the lecture notebooks (not physics: that is ``butterfly_edu``).

* :data:`OKABE_ITO` and :func:`use_style` - a colour-blind-safe palette for every figure;
* :func:`tex` - LaTeX of a sympy expression in the lecture's notation (dots for rates, ...);
* :func:`erratum` - the styled box that states a slide formula, its correction and live evidence;
* :class:`CurveExplorer` and :class:`ServoExplorer` - the two interactive figures. Each keeps one
  matplotlib figure, redraws only what a slider changes (blitting on the Agg canvas) and displays
  the result as a PNG through IPython, so a slider update takes tens of milliseconds instead of
  the hundreds a full re-creation of the figure costs (``benchmarks/bench_widgets.py``);
* :func:`draw_two_edge_contact` - the cross-section of the ball between the two plates.
"""
from __future__ import annotations

import html
import io
import os
import textwrap
from functools import lru_cache

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import CenteredNorm, to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch, Rectangle
from PIL import Image as PILImage

import butterfly_edu as be
from butterfly_edu.geometry import BallCurve, Butterfly, GeometryError, edge_geometry
from butterfly_edu.planning import FAMILIES, PlanRequirements, family_named

__all__ = [
    "start_lecture",
    "show_figure",
    "OKABE_ITO",
    "tex",
    "tex_entries",
    "tex_quadratic",
    "use_style",
    "erratum",
    "checks",
    "CurveExplorer",
    "ServoExplorer",
    "single_edge_robot",
    "draw_two_edge_contact",
]

#: The Okabe-Ito palette (Okabe & Ito 2008), safe for the common colour-vision deficiencies.
OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "purple": "#CC79A7",
}
_CYCLE = ["blue", "orange", "green", "vermillion", "purple", "sky_blue", "black", "yellow"]


def use_style():
    """Okabe-Ito colour cycle, light grids and readable sizes for every later figure."""
    import matplotlib as mpl
    from cycler import cycler

    mpl.rcParams.update({
        "axes.prop_cycle": cycler(color=[OKABE_ITO[name] for name in _CYCLE]),
        "axes.grid": True,
        "grid.alpha": 0.3,
        "legend.fontsize": "small",
        "legend.framealpha": 0.9,
        "figure.dpi": 100,
        "image.cmap": "cividis",
    })


def start_lecture(preset="icra2015"):
    """The shared start of every lecture: figure style, the robot and the fast-mode flag.

    Each lecture imports what it uses itself; this function only does what all of them need,
    so that no lecture carries imports it does not use.

    Parameters
    ----------
    preset : str
        The parameter preset of the robot (``butterfly_edu.preset`` names).

    Returns
    -------
    robot : butterfly_edu.ButterflyRobot
    fast : bool
        True when ``BUTTERFLY_EDU_FAST=1`` (the tests set it): smaller grids, fewer frames.

    Examples
    --------
    >>> robot, FAST = start_lecture()            # doctest: +ELLIPSIS
    butterfly_edu ..., preset 'icra2015', fast mode: ...
    >>> robot.params.name
    'icra2015'
    """
    use_style()
    robot = be.ButterflyRobot(be.preset(preset))
    fast = os.environ.get("BUTTERFLY_EDU_FAST", "0") == "1"
    print(f"butterfly_edu {be.__version__}, preset {robot.params.name!r}, fast mode: {fast}")
    return robot, fast


def show_figure(alt, figure=None):
    """Show a matplotlib figure with alt text, then close it (instead of ``plt.show()``).

    The output carries the PNG (``image/png``) and an ``<img>`` with the ``alt`` text
    (``text/html``): JupyterLab, the exported slides and the course site render the HTML, so a
    screen reader reads the description.

    Parameters
    ----------
    alt : str
        What the figure shows, in words.
    figure : matplotlib.figure.Figure, optional
        Default: pyplot's current figure.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> _ = plt.plot([0, 1], [0, 1])
    >>> show_figure("a rising line")        # doctest: +SKIP
    """
    import base64

    import matplotlib.pyplot as plt
    from IPython.display import display

    figure = figure if figure is not None else plt.gcf()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    plt.close(figure)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    display({"image/png": data,
             "text/html": f"<img src='data:image/png;base64,{data}' alt='{html.escape(alt, quote=True)}'>",
             "text/plain": f"<figure: {alt}>"}, raw=True)


# -- LaTeX in the lecture's notation ---------------------------------------------------------------
#: How the symbols of :mod:`butterfly_edu.symbolic` are written on the slides.
NOTATION = {
    "theta_d": r"\dot{\theta}", "s_d": r"\dot{s}", "w_d": r"\dot{w}", "psi_d": r"\dot{\psi}",
    "phi_d": r"\dot{\phi}", "theta_dd": r"\ddot{\theta}", "s_dd": r"\ddot{s}", "w_dd": r"\ddot{w}",
    "psi_dd": r"\ddot{\psi}", "phi_dd": r"\ddot{\phi}", "rho_t": r"\rho_t", "rho_n": r"\rho_n",
    "kappa_s": r"\kappa'", "kappa_ss": r"\kappa''", "s_phi": r"s_{\phi}", "s_phiphi": r"s_{\phi\phi}",
    "s_phiphiphi": r"s_{\phi\phi\phi}", "J_b": "J_b", "J_f": "J_f", "Theta_0": r"\Theta",
    "Theta_1": r"\Theta'", "Theta_2": r"\Theta''",
}


def tex(expr, **kw):
    """``sympy.latex`` with the lecture's notation (``theta_d`` is written with a dot, ...)."""
    import sympy as sp

    free = getattr(expr, "free_symbols", set())
    names = {symbol: NOTATION[symbol.name] for symbol in free if symbol.name in NOTATION}
    return sp.latex(expr, symbol_names=names, **kw)


def tex_entries(name, matrix, collect=()):
    """The nonzero entries of a sympy matrix, one per line (``aligned``), as an ``IPython.display.Math``.

    ``collect`` lists symbols (usually the velocities) to collect each entry in, which keeps long
    entries such as those of a Coriolis matrix readable.
    """
    import sympy as sp
    from IPython.display import Math

    rows, cols = matrix.shape
    lines = []
    for i in range(rows):
        for j in range(cols):
            entry = matrix[i, j]
            if entry == 0:
                continue
            if collect:
                entry = sp.collect(sp.expand(entry), list(collect), func=sp.factor)
            index = f"{i + 1}" if cols == 1 else f"{i + 1}{j + 1}"
            lines.append(f"{name}_{{{index}}} &= {tex(entry)}")
    others = "" if len(lines) == rows * cols else r"\\ &\text{(all other entries are zero)}"
    return Math(r"\begin{aligned}" + r"\\ ".join(lines) + others + r"\end{aligned}")


def tex_quadratic(name, form, velocities):
    """A quadratic form in the velocities, one product of velocities per line."""
    import sympy as sp
    from IPython.display import Math

    poly = sp.Poly(sp.expand(form), *velocities)
    body = ""
    for index, (powers, coefficient) in enumerate(poly.terms()):
        product = sp.Mul(*[v**k for v, k in zip(velocities, powers)])
        coefficient = sp.factor(coefficient)
        sign = "+"
        if coefficient.could_extract_minus_sign():
            sign, coefficient = "-", -coefficient
        text = tex(coefficient)
        if isinstance(coefficient, sp.Add):
            text = rf"\left({text}\right)"
        lead = ("" if sign == "+" else "-") if index == 0 else rf"\\ &{sign} "
        body += f"{lead}{text}\\,{tex(product)}"
    return Math(rf"\begin{{aligned}} {name} = &\ {body} \end{{aligned}}")


# -- erratum boxes -----------------------------------------------------------------------------
def _cell(value):
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    return f"{float(value):.6g}"


def erratum(number, title, slide, corrected, rows, columns=("quantity", "slide's formula", "corrected formula", "exact"),
            note=""):
    """A styled box: what the slide prints, what is right, and numbers that show the difference.

    Parameters
    ----------
    number : int or str
        The erratum's number (as in the README and ``tests/test_errata.py``).
    title : str
    slide, corrected : str
        LaTeX (without dollars) of the slide's formula and of the corrected one.
    rows : list of tuples
        The evidence table, one tuple per row, matching ``columns``; numbers are formatted with
        six significant digits.
    note : str, optional
        A closing sentence (HTML allowed).

    Returns
    -------
    IPython.display.HTML
    """
    from IPython.display import HTML

    head = "".join(f"<th style='text-align:left;padding:2px 10px'>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td style='padding:2px 10px;text-align:left'>{html.escape(_cell(v))}</td>" for v in row) + "</tr>"
        for row in rows
    )
    text = f"""
<div class="erratum" style="border:2px solid {OKABE_ITO['vermillion']};border-left:10px solid {OKABE_ITO['vermillion']};
     background:#fdf1e8;color:#222;padding:8px 14px;margin:6px 0;border-radius:4px">
<p style="margin:2px 0 6px 0"><b style="color:{OKABE_ITO['vermillion']}">ERRATUM {html.escape(str(number))}</b>
&nbsp;<b>{html.escape(title)}</b></p>
<p style="margin:2px 0">The slide prints &nbsp; $\\displaystyle {slide}$</p>
<p style="margin:2px 0">Correct: &nbsp; $\\displaystyle {corrected}$</p>
<p style="margin:8px 0 2px 0"><i>Evidence, computed in this notebook:</i></p>
<table style="border-collapse:collapse;margin:2px 0">{'<tr>' + head + '</tr>'}{body}</table>
{f'<p style="margin:6px 0 2px 0">{note}</p>' if note else ''}
</div>"""
    return HTML(text)


def checks(results):
    """Show a list of ``(statement, passed)`` as a small table, then assert that all passed."""
    from IPython.display import HTML, display

    rows = "".join(
        f"<tr><td style='padding:1px 8px;color:{OKABE_ITO['green'] if ok else OKABE_ITO['vermillion']}'>"
        f"<b>{'&#10003;' if ok else '&#10007;'}</b></td><td style='padding:1px 8px;text-align:left'>{statement}</td></tr>"
        for statement, ok in results
    )
    # Marked as an optional check, so that the text, not the evidence, carries the lesson.
    display(HTML(f"<div class='checks' style='border-left:3px solid {OKABE_ITO['sky_blue']};padding-left:6px'>"
                 f"<small><i>optional check</i></small><table class='checks'>{rows}</table></div>"))
    failed = [statement for statement, ok in results if not ok]
    assert not failed, f"checks failed: {failed}"


# -- fast interactive figures ------------------------------------------------------------------
class _BlitFigure:
    """A figure whose static part is rendered once; :meth:`png` redraws only the animated artists."""

    def __init__(self, figsize, dpi=96):
        self.figure = Figure(figsize=figsize, dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self._dynamic = []
        self._background = None

    def dynamic(self, artist):
        """Mark an artist as changing with the sliders (drawn on every update only)."""
        artist.set_animated(True)
        self._dynamic.append(artist)
        return artist

    def forget(self, artist):
        """Remove a dynamic artist from the figure (e.g. last update's contour set)."""
        if artist in self._dynamic:
            self._dynamic.remove(artist)
        artist.remove()

    def freeze(self):
        """Render the static part once and keep it as the background of every update."""
        self.canvas.draw()
        self._background = self.canvas.copy_from_bbox(self.figure.bbox)

    def png(self):
        """The current picture as PNG bytes: the background plus the dynamic artists."""
        if self._background is None:
            self.freeze()
        self.canvas.restore_region(self._background)
        for artist in sorted(self._dynamic, key=lambda a: a.get_zorder()):
            if artist.get_visible():
                self.figure.draw_artist(artist)
        width, height = self.canvas.get_width_height()
        image = PILImage.frombuffer("RGBA", (width, height), self.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        buffer = io.BytesIO()
        image.save(buffer, format="PNG", compress_level=1)
        return buffer.getvalue()

    status = ""

    def show(self, **values):
        """Update and display (the function to hand to ``ipywidgets.interactive_output``)."""
        from IPython.display import HTML, Image, display

        display(Image(data=self.update(**values), format="png"))
        if self.status:
            display(HTML(f"<p class='explorer-status'>{self.status}</p>"))

    def update(self, **values):  # pragma: no cover - interface
        raise NotImplementedError


def _warning_text(ax, x=0.5, y=0.5):
    return ax.text(x, y, "", transform=ax.transAxes, ha="center", va="center", color=OKABE_ITO["vermillion"],
                   fontsize="medium", fontweight="bold", zorder=10, visible=False,
                   bbox={"boxstyle": "round,pad=0.5", "facecolor": "white", "edgecolor": OKABE_ITO["vermillion"],
                         "linewidth": 2})


class CurveExplorer(_BlitFigure):
    """Frame edge, ball-centre curve, normals and curvature for ``r(p) = a - b cos 2p`` and R.

    The figure is made once by :func:`butterfly_edu.drawing.plot_curve_geometry`; an update
    moves its artists (found by their gids) to the new shape, with fixed axes and colour scale so
    that shapes can be compared while sliding. A :class:`~butterfly_edu.GeometryError` (R too
    large for the waist, or a curve that is not star-shaped) is shown in red inside the figure.

    Sliders: ``a_mm``, ``b_mm``, ``R_mm`` in millimetres.
    """

    #: Slider ranges (mm) and the fixed view that contains every shape in them.
    A_RANGE = (90.0, 130.0)
    B_RANGE = (0.0, 50.0)
    R_RANGE = (0.0, 60.0)   # past the default waist's radius of curvature (about 51 mm): the cusp is reachable
    REACH = 0.205
    KAPPA_HALFRANGE = 25.0

    def __init__(self, a_mm=109.5, b_mm=40.5, R_mm=10.85, normals=24, samples=400, dpi=96):
        from butterfly_edu.drawing import plot_curve_geometry

        super().__init__((6.4, 5.2), dpi)
        self.samples = samples
        self.n_normals = normals
        ax = self.ax = self.figure.add_subplot()
        plot_curve_geometry(BallCurve(Butterfly(a_mm / 1e3, b_mm / 1e3), R_mm / 1e3), ax=ax, normals=normals)
        find = {artist.get_gid(): artist for artist in ax.get_children() if artist.get_gid()}
        self.edge = self.dynamic(find["edge"])
        self.edge.set_norm(CenteredNorm(0.0, halfrange=self.KAPPA_HALFRANGE))
        self.rho_line = self.dynamic(find["ball_curve"])
        self.rho_line.set_label(r"ball-centre curve $\rho$")
        self.rho_line.set_color(OKABE_ITO["blue"])
        self.normals = self.dynamic(find["normals"])
        self.normals.set_color(OKABE_ITO["green"])
        self.waist_circle = self.dynamic(find["waist_circle"])
        self.waist_circle.set_edgecolor(OKABE_ITO["purple"])
        self.waist_label = self.dynamic(find["waist_label"])
        self.waist_label.set_position((0.5, 0.42))
        ax.set_xlim(-self.REACH, self.REACH)
        ax.set_ylim(-self.REACH, self.REACH)
        ax.set_title(r"edge $\delta(p)$, ball-centre curve $\rho = \delta + R\,n$ and outward normals $n$",
                     fontsize="medium")
        ax.legend(loc="lower right", fontsize="small")
        self.info = self.dynamic(ax.text(0.02, 0.98, "", transform=ax.transAxes, ha="left", va="top",
                                         family="monospace", fontsize="small", zorder=9,
                                         bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"}))
        self.warning = self.dynamic(_warning_text(ax, 0.5, 0.86))
        self._p = np.linspace(0.0, 2 * np.pi, samples + 1)
        self._p_mid = 0.5 * (self._p[:-1] + self._p[1:])
        self._p_normals = np.linspace(0.0, 2 * np.pi, normals, endpoint=False)
        self.freeze()
        self.last_error = None

    def update(self, a_mm, b_mm, R_mm):
        """Move the artists to the shape ``(a, b)`` and rolling radius R (all in mm); PNG bytes."""
        a, b, R = a_mm / 1e3, b_mm / 1e3, R_mm / 1e3
        self.last_error = None
        try:
            profile = Butterfly(a, b)
        except GeometryError as error:
            return self._failed(error, edge_valid=False)
        edge = edge_geometry(profile, self._p)
        self.edge.set_visible(True)
        self.normals.set_visible(True)
        points = edge.delta.T
        self.edge.set_segments(np.stack([points[:-1], points[1:]], axis=1))
        self.edge.set_array(edge_geometry(profile, self._p_mid).curvature)
        at = edge_geometry(profile, self._p_normals)
        length = 0.15 * float(np.max(np.hypot(*edge.delta)))
        self.normals.set_offsets(at.delta.T)
        self.normals.set_UVC(length * at.normal[0], length * at.normal[1])
        i = int(np.argmin(edge.curvature))
        concave = edge.curvature[i] < 0
        for artist in (self.waist_circle, self.waist_label):
            artist.set_visible(bool(concave))
        waist = 1.0 / -edge.curvature[i] if concave else np.inf
        if concave:
            self.waist_circle.set_center(edge.delta[:, i] - edge.normal[:, i] / edge.curvature[i])
            self.waist_circle.set_radius(waist)
            self.waist_label.xy = tuple(edge.delta[:, i])
            self.waist_label.set_text(f"waist: radius of curvature {waist * 1e3:.1f} mm\n"
                                      f"(R = {R * 1e3:.2f} mm must stay below)")
        try:
            curve = BallCurve(profile, R)
        except GeometryError as error:
            return self._failed(error, edge_valid=True)
        rho = curve.rho_at_p(self._p)
        self.rho_line.set_data(rho[0], rho[1])
        self.rho_line.set_visible(True)
        stretch = 1 + R * edge.curvature
        edge_length = float(np.trapezoid(edge.speed, self._p))
        self.info.set_text(
            f"a = {a_mm:.1f} mm, b = {b_mm:.1f} mm, R = {R_mm:.2f} mm\n"
            f"waist radius of curvature: {waist * 1e3:.1f} mm\n"
            f"ds/ds1 = 1 + R kappa in [{stretch.min():.3f}, {stretch.max():.3f}]\n"
            f"length: edge {edge_length * 1e3:.1f} mm, rho {curve.length * 1e3:.1f} mm"
        )
        self.info.set_visible(True)
        self.warning.set_visible(False)
        return self.png()

    def _failed(self, error, edge_valid):
        self.last_error = error
        self.rho_line.set_visible(False)
        self.info.set_visible(False)
        if not edge_valid:
            for artist in (self.edge, self.normals, self.waist_circle, self.waist_label):
                artist.set_visible(False)
        self.warning.set_text("GeometryError:\n" + "\n".join(textwrap.wrap(str(error), 52)))
        self.warning.set_visible(True)
        return self.png()


def _family(robot, family, c):
    """The servo constraint of ``family`` (a key or display name of ``planning.FAMILIES``) at c."""
    return family_named(family)(robot, (c,))


def single_edge_robot(robot):
    """The same ball on a single edge: ``r_f = 0``, so ``R = R_b``, with the hollow ball's ``J_b`` kept.

    Examples
    --------
    >>> import butterfly_edu as be
    >>> rig = be.ButterflyRobot()
    >>> edge = single_edge_robot(rig)
    >>> edge.params.rolling_radius == rig.params.ball_radius, edge.params.ball_inertia == rig.params.ball_inertia
    (True, True)
    """
    return be.ButterflyRobot(robot.params.replace(rail_half_gap=0.0))


class ServoExplorer(_BlitFigure):
    """Servo constraint explorer: coefficients, phase plane, margins, Theta(phi) and the frame's motion.

    For a family of :data:`butterfly_edu.planning.FAMILIES` (the registry: ``"nearly_level"``, the
    2015 constraint whose contact tangent is inclined ``atan(c sin 2 phi)`` in the world;
    ``"sinusoidal"``: ``Theta = phi + c sin 2 phi``; ...) with parameter c and a target mean speed,
    the figure shows

    * the phase plane ``(phi, phi_d)``: level sets of the integral of motion, the regions where
      the contact is lost (``F_n <= 0``) or the ball slips (``|F_t| >= mu_eff F_n``), and the
      periodic one-directional orbit of :func:`butterfly_edu.planning.periodic_orbit`,
    * ``alpha(phi)`` and ``gamma(phi)`` (normalised; the zeros of alpha are marked),
    * the orbit's margins against assignment a5's requirements,
    * the servo constraint ``Theta(phi)`` and the frame drawn at four instants of the orbit.

    ``single_edge=True`` puts the same ball on a single edge (``R = R_b``, the hollow ball's
    ``J_b``; :func:`single_edge_robot`): there the ``gamma = 0`` design (nearly level, ``c = 0``)
    has zeros of alpha, which the rig's two plates do not.

    Everything is computed by the library (``ReducedDynamics`` and ``planning``); this class only
    draws. The phase plane shows ``phi_d >= 0``: the reduced dynamics are time-reversible, so the
    lower half is the mirror image.

    Examples
    --------
    >>> explorer = ServoExplorer()
    >>> png = explorer.update("nearly_level", 0.0, 2.0, single_edge=True)   # the gamma = 0 design
    >>> explorer.last_alpha_zeros.round(3)              # alpha = 0 on a single edge, in [0, pi]
    array([1.184, 1.957])
    >>> png = explorer.update("nearly_level", 0.0, 2.0)        # on the rig's two plates: none
    >>> explorer.last_alpha_zeros.size, explorer.last_orbit is not None
    (0, True)
    """

    #: The graded requirements of assignment a5 (the planner's defaults), shown and judged here.
    REQUIREMENTS = PlanRequirements()
    SPEED_RANGE = (0.5, 4.0, 0.1, 2.0)
    PHI_D_MAX = 8.0
    #: Instants of the frame drawing, as fractions of the orbit's period (a half turn of the ball).
    INSTANTS = (0.0, 0.25, 0.5, 0.75)
    INSTANT_COLOURS = ("black", "orange", "green", "purple")
    DEFAULT_FAMILY = "nearly_level"

    def __init__(self, robot=None, n=100, levels=14, dpi=96):
        super().__init__((14.0, 5.6), dpi)
        self.robot = robot or be.ButterflyRobot()
        self._robots = {False: self.robot}
        self.n = n
        self.levels = levels
        self.phi = np.linspace(0.0, np.pi, n)
        self.phi_d = np.linspace(0.0, self.PHI_D_MAX, n)
        self.phi_fine = np.linspace(0.0, np.pi, 181)
        grid = self.figure.add_gridspec(2, 3, width_ratios=(1.25, 1.0, 0.8), hspace=0.62, wspace=0.46,
                                        left=0.05, right=0.99, top=0.82, bottom=0.1)
        self.ax_phase = self.figure.add_subplot(grid[:, 0])
        self.ax_coef = self.figure.add_subplot(grid[0, 1])
        self.ax_margin = self.figure.add_subplot(grid[1, 1])
        self.ax_theta = self.figure.add_subplot(grid[0, 2])
        self.ax_frame = self.figure.add_subplot(grid[1, 2])
        self._setup_phase()
        self._setup_coefficients()
        self._setup_margins()
        self._setup_constraint()
        self._setup_frame()
        self.freeze()
        self.last_orbit = None
        self.last_error = None
        self.last_alpha_zeros = np.array([])

    @staticmethod
    def family_options():
        """``(display name, key)`` of every family of :data:`butterfly_edu.planning.FAMILIES`, for a dropdown."""
        return [(family.display_name, family.name) for family in FAMILIES.values()]

    def robot_for(self, single_edge=False):
        """The rig's robot, or the same ball on a single edge (made once)."""
        single_edge = bool(single_edge)
        if single_edge not in self._robots:
            self._robots[single_edge] = single_edge_robot(self.robot)
        return self._robots[single_edge]

    # -- static parts --------------------------------------------------------------------------
    def _setup_phase(self):
        ax = self.ax_phase
        ax.set_xlim(0.0, np.pi)
        ax.set_ylim(0.0, self.PHI_D_MAX)
        ax.set_xticks(np.linspace(0, np.pi, 5), ["0", r"$\pi/4$", r"$\pi/2$", r"$3\pi/4$", r"$\pi$"])
        ax.set_xlabel(r"ball angle $\phi$ [rad]")
        ax.set_ylabel(r"ball speed $\dot\phi$ [rad/s]")
        ax.grid(False)
        self.regions = self.dynamic(ax.imshow(np.zeros((self.n, self.n, 4)), origin="lower", aspect="auto",
                                              extent=(0.0, np.pi, 0.0, self.PHI_D_MAX), interpolation="bilinear",
                                              interpolation_stage="rgba",  # smooth edges, not blocks
                                              zorder=1))
        self.zero_lines = self.dynamic(LineCollection([], colors=OKABE_ITO["purple"], linestyles="--", linewidths=1.5,
                                                      zorder=3))
        ax.add_collection(self.zero_lines)
        (self.orbit_line,) = ax.plot([], [], color=OKABE_ITO["blue"], linewidth=3, zorder=4)
        self.dynamic(self.orbit_line)
        self.contours = None
        handles = [
            Patch(facecolor=to_rgba(OKABE_ITO["vermillion"], 0.6), label=r"contact lost ($F_n \leq 0$)"),
            Patch(facecolor=to_rgba(OKABE_ITO["sky_blue"], 0.55), label=r"slip ($|F_t| \geq \mu_{\mathrm{eff}} F_n$)"),
            ax.plot([], [], color="0.3", linewidth=0.8, label="phase curves ($I$ = const)")[0],
            ax.plot([], [], color=OKABE_ITO["blue"], linewidth=3, label="periodic orbit")[0],
            ax.plot([], [], color=OKABE_ITO["purple"], linestyle="--", label=r"$\alpha = 0$")[0],
        ]
        ax.set_title("phase plane of the motion generator", fontsize="medium", pad=40)
        # Above the axes, so that it is static and never hides the regions.
        ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.01), fontsize="small", ncols=3,
                  borderaxespad=0.0)
        self.phase_warning = self.dynamic(_warning_text(ax, 0.5, 0.45))

    def _setup_coefficients(self):
        ax = self.ax_coef
        ax.set_xlim(0.0, np.pi)
        ax.set_ylim(-1.15, 1.15)
        ax.set_xticks(np.linspace(0, np.pi, 5), ["0", r"$\pi/4$", r"$\pi/2$", r"$3\pi/4$", r"$\pi$"])
        ax.set_xlabel(r"$\phi$ [rad]")
        ax.set_ylabel("coefficient / max |coefficient|")
        ax.axhline(0.0, color="0.3", linewidth=0.8)
        (self.alpha_line,) = ax.plot(self.phi_fine, np.zeros_like(self.phi_fine), color=OKABE_ITO["blue"],
                                     label=r"$\alpha$")
        (self.gamma_line,) = ax.plot(self.phi_fine, np.zeros_like(self.phi_fine), color=OKABE_ITO["orange"],
                                     linestyle="--", label=r"$\gamma$")
        (self.alpha_zero_marks,) = ax.plot([], [], linestyle="none", marker="o", markerfacecolor="none",
                                           markeredgecolor=OKABE_ITO["vermillion"], markersize=8, markeredgewidth=2,
                                           label=r"$\alpha = 0$")
        for artist in (self.alpha_line, self.gamma_line, self.alpha_zero_marks):
            self.dynamic(artist)
        # {}^2: mathtext sets a superscript on an accented letter (\dot\phi^2) above the dot, oddly
        ax.set_title(r"coefficients of $\alpha\,\ddot{\phi} + \beta\,\dot{\phi}{}^2 + \gamma = 0$",
                     fontsize="medium", pad=26)
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), fontsize="small", ncols=3, borderaxespad=0.0)
        self.coef_info = self.dynamic(ax.text(0.99, 0.04, "", transform=ax.transAxes, ha="right", va="bottom",
                                              fontsize="small", color=OKABE_ITO["vermillion"], zorder=9,
                                              bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"}))

    MARGINS = (
        (r"min $F_n/(m g)$", "min_normal_force_ratio", ">="),
        (r"max $|F_t|/(\mu_{\mathrm{eff}} F_n)$", "max_friction_usage", "<="),
        (r"max $|u|/u_{\max}$", None, "<="),
        (r"min $|\alpha|\,/\max|\alpha|$", "min_abs_alpha_ratio", ">="),
        (r"min $\dot\phi\,/$ mean speed", "min_speed_ratio", ">="),
    )

    def limits(self):
        """The requirement of each margin, in :data:`MARGINS` order (assignment a5's numbers).

        All of them are :data:`REQUIREMENTS`' (``planning.PlanRequirements()``, which a5's checks read
        too); the torque's is its ratio to the preset's limit.
        """
        req = self.REQUIREMENTS
        return (req.min_normal_force_ratio, req.max_friction_usage, 1.0, req.min_alpha_ratio, req.min_speed_ratio)

    def _setup_margins(self):
        ax = self.ax_margin
        labels = [f"{label} {'≥' if sense == '>=' else '≤'} {limit:g}"
                  for (label, _, sense), limit in zip(self.MARGINS, self.limits())]
        y = np.arange(len(labels))[::-1]
        self.bars = ax.barh(y, np.zeros(len(labels)), height=0.6, color=OKABE_ITO["green"])
        for bar in self.bars:
            self.dynamic(bar)
        ax.set_yticks(y, labels)
        ax.set_xlim(-0.6, 1.6)
        ax.set_ylim(-0.6, len(labels) - 0.4)
        ax.axvline(0.0, color="0.3", linewidth=0.8)
        for yi, limit in zip(y, self.limits()):   # each bar's own requirement
            ax.plot([limit, limit], [yi - 0.42, yi + 0.42], color=OKABE_ITO["vermillion"], linewidth=2)
        ax.set_xlabel("ratio [-]; red mark: a5's requirement")
        ax.set_title("margins of the orbit (assignment a5)", fontsize="medium")
        ax.grid(False)
        self.bar_texts = [self.dynamic(ax.text(0.0, yi, "", va="center", ha="left", fontsize="small",
                                               family="monospace")) for yi in y]
        self.margin_warning = self.dynamic(ax.text(0.5, 0.5, "", transform=ax.transAxes, ha="center", va="center",
                                                   color=OKABE_ITO["vermillion"], fontweight="bold", visible=False))

    def _setup_constraint(self):
        ax = self.ax_theta
        ax.set_xlim(0.0, np.pi)
        ax.set_ylim(-0.7, np.pi + 0.7)
        ticks = np.linspace(0, np.pi, 5)
        names = ["0", r"$\pi/4$", r"$\pi/2$", r"$3\pi/4$", r"$\pi$"]
        ax.set_xticks(ticks, names)
        ax.set_yticks(ticks, names)
        ax.set_xlabel(r"ball angle $\phi$ [rad]")
        ax.set_ylabel(r"frame angle $\theta$ [rad]")
        ax.plot([0.0, np.pi], [0.0, np.pi], color="0.5", linestyle=":", linewidth=1, label=r"$\theta = \phi$")
        (self.theta_line,) = ax.plot(self.phi_fine, np.zeros_like(self.phi_fine), color=OKABE_ITO["blue"],
                                     linewidth=2, label=r"$\Theta(\phi)$; dots: instants below")
        self.dynamic(self.theta_line)
        self.theta_marks = [self.dynamic(ax.plot([], [], linestyle="none", marker="o", markersize=7,
                                                 color=OKABE_ITO[colour], zorder=5)[0])
                            for colour in self.INSTANT_COLOURS]
        ax.set_title(r"servo constraint $\theta = \Theta(\phi)$", fontsize="medium")
        ax.legend(loc="upper left", fontsize="small")

    def _setup_frame(self):
        ax = self.ax_frame
        # the frame's edge in mm (the single-edge robot has the same frame)
        self._edge_mm = np.asarray(self.robot.params.shape.edge_point(np.linspace(0.0, 2 * np.pi, 241))) * 1e3
        reach = 1.12 * (float(np.max(np.hypot(*self._edge_mm))) + self.robot.params.ball_radius * 1e3)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.plot([0.0], [0.0], marker="o", markersize=4, color="k", zorder=6)
        self.frame_lines, self.ball_patches = [], []
        for colour in self.INSTANT_COLOURS:
            (line,) = ax.plot([], [], color=OKABE_ITO[colour], linewidth=1.4, zorder=2)
            self.frame_lines.append(self.dynamic(line))
            ball = Circle((0.0, 0.0), self.robot.params.ball_radius * 1e3, facecolor=to_rgba(OKABE_ITO[colour], 0.55),
                          edgecolor=OKABE_ITO[colour], zorder=3)
            ax.add_patch(ball)
            self.ball_patches.append(self.dynamic(ball))
        ax.set_title("frame and ball at t = 0, T/4, T/2, 3T/4\n(T: the orbit's half-turn time)", fontsize="medium")
        self.frame_info = self.dynamic(ax.text(0.5, 0.5, "", transform=ax.transAxes, ha="center", va="center",
                                               fontsize="small", color=OKABE_ITO["vermillion"], visible=False))

    # -- computations (library), cached by parameters ------------------------------------------
    @lru_cache(maxsize=64)
    def _plane(self, family, c, single_edge=False):
        robot = self.robot_for(single_edge)
        vhc = _family(robot, family, c)
        reduced = robot.reduced_dynamics(vhc)
        alpha, beta, gamma = reduced.coefficients(self.phi_fine)
        with np.errstate(all="ignore"):
            regions = reduced.forbidden_regions(self.phi[:, None], self.phi_d[None, :])
        zeros = reduced.alpha_zeros(0.0, np.pi, samples=1024)
        portrait = None
        if zeros.size == 0:
            with np.errstate(all="ignore"):
                portrait = reduced.phase_portrait(self.phi, self.phi_d, phi0=np.pi / 2)
        return vhc, alpha, gamma, regions["contact_lost"], regions["slip"], zeros, portrait

    @lru_cache(maxsize=256)
    def _orbit(self, family, c, speed, single_edge=False):
        from butterfly_edu.planning import periodic_orbit

        vhc = self._plane(family, c, single_edge)[0]
        try:
            return periodic_orbit(self.robot_for(single_edge), vhc, mean_speed=speed, samples=801,
                                  time_samples=201), None
        except ValueError as error:  # NoPeriodicOrbitError is a ValueError
            return None, error

    # -- update --------------------------------------------------------------------------------
    def update(self, family=DEFAULT_FAMILY, c=None, speed=2.0, single_edge=False):
        """Redraw for a family (key or display name), its parameter c, a mean speed (rad/s) and the
        ball on the rig's two plates or on a single edge; PNG bytes."""
        family = family_named(family).name
        c = FAMILIES[family].slider[3] if c is None else c
        c, speed, single_edge = round(float(c), 6), round(float(speed), 6), bool(single_edge)
        vhc, alpha, gamma, lost, slip, zeros, portrait = self._plane(family, c, single_edge)
        orbit, error = self._orbit(family, c, speed, single_edge)
        robot = self.robot_for(single_edge)
        self.last_orbit, self.last_error, self.last_alpha_zeros = orbit, error, zeros
        where = ("single edge, R = R_b = {:.2f} mm".format(robot.params.rolling_radius * 1e3) if single_edge
                 else "rig: two plates, R = {:.2f} mm".format(robot.params.rolling_radius * 1e3))
        name = f"{html.escape(vhc.name)} ({where})"
        self.status = (f"{name}: <b style='color:{OKABE_ITO['vermillion']}'>no periodic orbit</b> "
                       f"({html.escape(str(error))})")
        # coefficients
        alpha_scale = float(np.max(np.abs(alpha)))
        gamma_scale = float(np.max(np.abs(gamma)))
        self.alpha_line.set_ydata(alpha / alpha_scale)
        self.gamma_line.set_ydata(gamma / gamma_scale if gamma_scale > 1e-12 else np.zeros_like(gamma))
        self.alpha_zero_marks.set_data(zeros, np.zeros_like(zeros))
        self.coef_info.set_text(f"{zeros.size} zeros of $\\alpha$: singular" if zeros.size else "")
        self.coef_info.set_visible(bool(zeros.size))
        # forbidden regions as one RGBA image (phi along x, phi_d along y)
        image = np.zeros((self.n, self.n, 4))
        image[lost.T] = to_rgba(OKABE_ITO["vermillion"], 0.6)
        image[slip.T] = to_rgba(OKABE_ITO["sky_blue"], 0.55)
        self.regions.set_data(image)
        self.zero_lines.set_segments([[(z, 0.0), (z, self.PHI_D_MAX)] for z in zeros])
        if self.contours is not None:
            self.forget(self.contours)
            self.contours = None
        if portrait is not None:
            field = np.sign(portrait) * np.sqrt(np.abs(portrait))
            finite = field[np.isfinite(field)]
            low, high = np.percentile(finite, [1, 99])
            if high > low:
                self.contours = self.dynamic(self.ax_phase.contour(self.phi, self.phi_d, field.T,
                                                                   levels=np.linspace(low, high, self.levels),
                                                                   colors="0.3", linewidths=0.8, zorder=2,
                                                                   negative_linestyles="solid"))
        self.theta_line.set_ydata(vhc(self.phi_fine))
        self._draw_instants(robot, orbit)
        # orbit and margins
        if orbit is None:
            self.orbit_line.set_visible(False)
            self.phase_warning.set_text("no periodic orbit:\n" + "\n".join(textwrap.wrap(str(error), 48)))
            self.phase_warning.set_visible(True)
            for bar, text in zip(self.bars, self.bar_texts):
                bar.set_visible(False)
                text.set_visible(False)
            self.margin_warning.set_text("no orbit, no margins")
            self.margin_warning.set_visible(True)
            return self.png()
        self.orbit_line.set_data(orbit.phi, orbit.phi_d)
        self.orbit_line.set_visible(True)
        self.phase_warning.set_visible(False)
        self.margin_warning.set_visible(False)
        m = orbit.margins
        values = (m["min_normal_force_ratio"], m["max_friction_usage"], m["max_torque"] / m["torque_limit"],
                  m["min_abs_alpha_ratio"], m["min_speed_ratio"])
        good = tuple(bool(value >= limit) if sense == ">=" else bool(value <= limit)
                     for value, limit, (_, _, sense) in zip(values, self.limits(), self.MARGINS))
        for bar, text, value, ok in zip(self.bars, self.bar_texts, values, good):
            shown = float(np.clip(value, -0.55, 1.55)) if np.isfinite(value) else 1.55
            bar.set_width(shown)
            bar.set_color(OKABE_ITO["green"] if ok else OKABE_ITO["vermillion"])
            bar.set_visible(True)
            text.set_text(f" {value:.3g}" if np.isfinite(value) else " inf")
            inside = shown >= 1.2
            text.set_x(0.02 if inside else max(shown, 0.0) + 0.02)
            text.set_color("white" if inside else "black")
            text.set_visible(True)
        feasible = all(good)
        verdict = ("<b style='color:{}'>feasible</b>: it meets the graded requirements of a5".format(OKABE_ITO["green"])
                   if feasible else
                   "<b style='color:{}'>not feasible</b>: a requirement of a5 is violated (red bar)"
                   .format(OKABE_ITO["vermillion"]))
        self.status = (f"{name}: max|&alpha;| = {alpha_scale:.3g} kg m&sup2;, "
                       f"max|&gamma;| = {gamma_scale:.3g} N m; periodic orbit: {orbit.period:.3f} s per half turn, "
                       f"mean speed {orbit.mean_speed:.2f} rad/s; {verdict}")
        return self.png()

    def _draw_instants(self, robot, orbit):
        """The frame and the ball at the :data:`INSTANTS` of the orbit, and their dots on Theta(phi)."""
        artists = (*self.frame_lines, *self.ball_patches, *self.theta_marks)
        if orbit is None:
            for artist in artists:
                artist.set_visible(False)
            self.frame_info.set_text("no orbit to draw")
            self.frame_info.set_visible(True)
            return
        self.frame_info.set_visible(False)
        edge = self._edge_mm
        for fraction, line, ball, mark in zip(self.INSTANTS, self.frame_lines, self.ball_patches, self.theta_marks):
            t = fraction * orbit.period
            theta = float(np.interp(t, orbit.t, orbit.theta_t))
            phi = float(np.interp(t, orbit.t, orbit.phi_t))
            c, s = np.cos(theta), np.sin(theta)
            line.set_data(c * edge[0] - s * edge[1], s * edge[0] + c * edge[1])
            ball.set_center(tuple(robot.ball_position((theta, phi)) * 1e3))
            mark.set_data([phi], [theta])
            for artist in (line, ball, mark):
                artist.set_visible(True)

    def interactive(self):
        """The explorer's controls and live figure, as one ipywidgets box (for a lecture cell).

        The family dropdown lists :data:`butterfly_edu.planning.FAMILIES` by display name; choosing a
        family sets the c slider to that family's ``slider = (min, max, step, default)``.
        """
        import ipywidgets as widgets

        style, wide = {"description_width": "10em"}, widgets.Layout(width="34em")
        low, high, step, start = FAMILIES[self.DEFAULT_FAMILY].slider
        family = widgets.Dropdown(options=self.family_options(), value=self.DEFAULT_FAMILY,
                                  description="servo constraint", style=style)
        c_slider = widgets.FloatSlider(value=start, min=low, max=high, step=step, description="parameter c",
                                       readout_format=".3f", style=style, layout=wide)
        low_v, high_v, step_v, start_v = self.SPEED_RANGE
        speed = widgets.FloatSlider(value=start_v, min=low_v, max=high_v, step=step_v,
                                    description="mean speed [rad/s]", readout_format=".1f", style=style, layout=wide)
        single_edge = widgets.Checkbox(value=False, description="single edge (R = R_b): the same ball on one edge",
                                       style=style, layout=wide)

        def new_family(change):
            low, high, step, start = FAMILIES[change["new"]].slider
            c_slider.min, c_slider.max = min(low, c_slider.min), max(high, c_slider.max)
            c_slider.value = start
            c_slider.min, c_slider.max, c_slider.step = low, high, step

        family.observe(new_family, names="value")
        self.controls = {"family": family, "c": c_slider, "speed": speed, "single_edge": single_edge}
        figure = widgets.interactive_output(self.show, self.controls)
        return widgets.VBox([family, c_slider, speed, single_edge, figure])


# -- the ball between the two plates -----------------------------------------------------------
def draw_two_edge_contact(ax, params, forces=False):
    """Cross-section of the ball resting on the edges of the two plates (to scale, mm).

    The section is perpendicular to the edge: the plates are the two grey bars with half-gap
    ``r_f``; the ball of radius ``R_b`` touches both inner corners, so its centre lies
    ``R = sqrt(R_b^2 - r_f^2)`` above the line through the contacts. With ``forces=True`` the two
    contact forces (along the radii, equal by symmetry) and their in-plane resultant ``F_n`` are
    drawn for the ball at rest: ``F_n = (N_1 + N_2) R / R_b``.
    """
    R_b, r_f, R = params.ball_radius * 1e3, params.rail_half_gap * 1e3, params.rolling_radius * 1e3
    thickness = 6.0
    for side in (-1, 1):
        x0 = r_f if side > 0 else -r_f - thickness
        ax.add_patch(Rectangle((x0, -14.0), thickness, 14.0, facecolor="0.8", edgecolor="0.3", zorder=1))
    ax.add_patch(Circle((0.0, R), R_b, facecolor=to_rgba(OKABE_ITO["sky_blue"], 0.35), edgecolor=OKABE_ITO["blue"],
                        linewidth=1.5, zorder=2))
    ax.plot([0.0], [R], marker="o", color="k", zorder=4)
    ax.plot([-r_f, r_f], [0.0, 0.0], linestyle=":", color="0.3", zorder=3)
    ax.annotate("", xy=(0.0, 0.0), xytext=(0.0, R), arrowprops={"arrowstyle": "<->", "color": OKABE_ITO["vermillion"]})
    # labels above the ball, with leader lines, so that the force arrows and labels never cover them
    ax.annotate(f"$R$ = {R:.2f} mm", xy=(0.0, R / 2), xytext=(-R_b - 4.0, R + R_b + 9.0), color=OKABE_ITO["vermillion"],
                ha="left", va="center", arrowprops={"arrowstyle": "-", "color": OKABE_ITO["vermillion"], "lw": 0.8})
    ax.plot([0.0, r_f], [R, 0.0], color=OKABE_ITO["green"], linewidth=1.5, zorder=3)
    ax.annotate(f"$R_b$ = {R_b:.2f} mm", xy=(r_f / 2, R / 2), xytext=(4.0, R + R_b + 9.0), color=OKABE_ITO["green"],
                ha="left", va="center", arrowprops={"arrowstyle": "-", "color": OKABE_ITO["green"], "lw": 0.8})
    ax.annotate("", xy=(-r_f, -3.0), xytext=(0.0, -3.0), arrowprops={"arrowstyle": "<->", "color": "0.2"})
    ax.text(-r_f / 2, -3.6, f"$r_f$ = {r_f:.1f} mm", ha="center", va="top", fontsize="small")
    if forces:
        scale = 12.0
        for side in (-1, 1):
            corner = np.array([side * r_f, 0.0])
            direction = (np.array([0.0, R]) - corner) / R_b
            ax.annotate("", xy=corner + scale * direction, xytext=corner,
                        arrowprops={"arrowstyle": "-|>", "color": OKABE_ITO["orange"], "linewidth": 2})
            ax.text(*(corner + scale * direction * 0.55 + np.array([side * 2.5, 0.0])),
                    "$N_1$" if side < 0 else "$N_2$", color=OKABE_ITO["orange"], ha="center")
        ax.annotate("", xy=(0.0, R + 2 * scale * R / R_b), xytext=(0.0, R),
                    arrowprops={"arrowstyle": "-|>", "color": OKABE_ITO["purple"], "linewidth": 2.5})
        ax.text(0.0, R + 2 * scale * R / R_b + 0.8, r"$F_n = (N_1 + N_2)\,R/R_b$", color=OKABE_ITO["purple"],
                ha="center", va="bottom", zorder=5, bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0})
    ax.set_aspect("equal")
    ax.set_xlim(-r_f - thickness - 4, r_f + thickness + 4)
    ax.set_ylim(-15.0, R + R_b + (18.0 if forces else 12.0))
    ax.set_xlabel("across the plates [mm]")
    ax.set_ylabel("along the outward normal [mm]")
    ax.grid(False)
    return ax
