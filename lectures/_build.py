"""Build the lecture notebooks from the cell sources below (the notebooks are generated: edit here).

Usage (from the repository root)::

    python lectures/_build.py           # write lectures/NN_*.ipynb, outputs cleared
    python lectures/_build.py --check   # exit 1 if a committed notebook differs from this file

Each notebook is a list of cells ``md(...)`` / ``code(...)``; each cell carries its slide type
(``slide``, ``subslide``, ``fragment``, ``-`` or ``skip``) for ``jupyter nbconvert --to slides``.
Cell ids are deterministic, so rebuilding an unchanged file gives byte-identical notebooks.
"""
from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

KERNELSPEC = {"display_name": "Python 3 (ipykernel)", "language": "python", "name": "python3"}
LANGUAGE_INFO = {"name": "python", "pygments_lexer": "ipython3"}


def _source(text):
    return textwrap.dedent(text).strip("\n")


def md(text, slide="-"):
    """A markdown cell."""
    return ("markdown", _source(text), slide)


def code(text, slide="-"):
    """A code cell."""
    return ("code", _source(text), slide)


SETUP = """\
import os

import numpy as np
import matplotlib.pyplot as plt
import sympy as sp
from IPython.display import HTML, Markdown, Math, display

import butterfly_edu as be
from butterfly_edu import drawing
from lecture_tools import OKABE_ITO, checks, erratum, tex, tex_entries, tex_quadratic, use_style

FAST = os.environ.get("BUTTERFLY_EDU_FAST", "0") == "1"   # the tests set it: smaller grids, fewer frames
use_style()                                               # Okabe-Ito colours in every figure
robot = be.ButterflyRobot()                               # the default preset, icra2015
params = robot.params
print(f"butterfly_edu {be.__version__}, preset {params.name!r}, fast mode: {FAST}")"""


def setup(extra=""):
    """The first code cell of every notebook (imports, style, the robot)."""
    return code(SETUP + ("\n" + _source(extra) if extra else ""), slide="skip")


# =================================================================================================
# 01 overview
# =================================================================================================
OVERVIEW = [
    md(r"""
    # Lecture 7 · Motion control of the butterfly robot
    ## Part 1 — Overview: the task, the rig and its signals

    **After this lecture you can** choose generalized coordinates that fit a contact, describe a plane
    curve by its natural parameter and curvature, write Lagrange equations of the first kind with the
    contact and rolling constraints and read the reaction forces off their multipliers, and pose the
    motion-planning problem through a servo constraint.

    | notebook | content |
    | --- | --- |
    | `01_overview` | non-prehensile manipulation, the rig, what its sensors deliver |
    | `02_kinematics` | coordinates, geometry of plane curves, the ball-centre curve |
    | `03_energy_and_lagrange` | kinetic and potential energy, the Lagrange equations |
    | `04_constraints_and_forces` | contact and rolling constraints, reaction forces, friction |
    | `05_motion_planning` | coordinates that can be measured, servo constraints, periodic rolling |

    Work through a notebook with **Run ▸ Run All Cells**, then read it from the top; change the
    numbers and run again. Every number and formula shown is computed by the library `butterfly_edu`.
    """, slide="slide"),
    setup(),
    md(r"""
    ## Manipulation without a grasp

    A gripper that holds an object makes it part of the robot: the object moves as the hand moves.
    Many useful motions work **without** a grasp: pushing a box, flipping a pancake, balancing a tray,
    rolling a ball along a surface. This is *non-prehensile* manipulation. The object keeps its own
    dynamics, and the robot acts on it only through contact forces, which have two awkward properties:

    * they are **unilateral**: a surface can push on the object but never pull, so the contact can
      open;
    * they are **limited by friction**: the tangential force cannot exceed a fraction of the normal
      force, so the object can slip.

    The question of this lecture: *how can one motor move an object that has dynamics of its own,
    through a contact that may open or slip?*
    """, slide="slide"),
    md(r"""
    ### Why this rig

    The butterfly robot is the smallest planar version of that question. A ball rests on the edge of
    a butterfly-shaped frame; a motor turns the frame in the vertical plane, and the ball rolls along
    the edge. One actuator and two degrees of freedom: the system is **underactuated**. With it one can
    study

    * whether the rigid-body contact model predicts the ball's motion,
    * when and how the ball starts to slip,
    * how much friction a motion needs.
    """, slide="subslide"),
    md(r"""
    ## The rig: sensors and actuator

    1. **Two transparent plates** cut to the butterfly shape, mounted parallel with a small gap; the
       ball sits between them and touches the edge of each plate.
    2. **Motor**: a brushed DC motor (Maxon) in a current-controlled drive. Its torque is proportional
       to the current, $u = k_t\,i$, so the control input is the **torque** $u$ on the frame.
    3. **Encoder** on the motor axis with 8192 counts per revolution: the frame angle $\theta$.
    4. **Camera**: an industrial camera, 200 frames per second, 1.3 megapixels, looking through the
       plates.
    5. **Image processing**: the computer finds the ball centre in each frame with an accuracy of about
       $20\,\mu\mathrm{m}$, within $0.5\,\mathrm{ms}$.

    *Notation.* The slides call the torque $\tau$; in these notebooks $\tau$ is the unit tangent of a
    curve, and the torque is $u$.
    """, slide="slide"),
    code(r"""
    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    q = (0.35, 0.6)                                    # theta, phi in rad
    drawing.draw_robot(robot, q, ax=ax)
    # the world's vertical and the frame's +y axis, to show theta
    L = 0.17
    ax.plot([0, 0], [0, L], color=OKABE_ITO["black"], linestyle=":", linewidth=1)
    ax.plot([0, -L * np.sin(q[0])], [0, L * np.cos(q[0])], color=OKABE_ITO["vermillion"], linewidth=1.5,
            label=r"frame's $+y$ axis, turned by $\theta$")
    arc = np.linspace(0, q[0], 30)
    ax.plot(-0.7 * L * np.sin(arc), 0.7 * L * np.cos(arc), color=OKABE_ITO["vermillion"])
    ax.annotate(r"$\theta$", (-0.7 * L * np.sin(q[0] / 2), 0.7 * L * np.cos(q[0] / 2)), xytext=(-12, 4),
                textcoords="offset points", color=OKABE_ITO["vermillion"], fontsize="large")
    x, y = robot.ball_position(q)
    ax.annotate(f"ball centre\n(x, y) = ({x * 1e3:.1f}, {y * 1e3:.1f}) mm", (x, y), xytext=(25, 35),
                textcoords="offset points", arrowprops={"arrowstyle": "->"}, fontsize="small")
    ax.set_title(f"the rig to scale (preset {params.name}), theta = {q[0]} rad, phi = {q[1]} rad",
                 fontsize="medium")
    ax.legend(loc="lower left", fontsize="small")
    plt.show()
    """, slide="subslide"),
    code(r"""
    sensors, motor = params.sensors, params.actuator
    rows = [
        ("ball radius", r"$R_b$", f"{params.ball_radius * 1e3:.2f} mm"),
        ("half gap between the plates", r"$r_f$", f"{params.rail_half_gap * 1e3:.2f} mm"),
        ("rolling radius (Part 2)", r"$R = \sqrt{R_b^2 - r_f^2}$", f"{params.rolling_radius * 1e3:.3f} mm"),
        ("ball mass", r"$m$", f"{params.mass * 1e3:.1f} g"),
        ("ball inertia", r"$J_b$", f"{params.ball_inertia:.3g} kg m²"),
        ("frame inertia", r"$J_f$", f"{params.frame_inertia:.4g} kg m²"),
        ("friction coefficient (assumed)", r"$\mu$", f"{params.friction_coefficient:g}"),
        ("torque limit", r"$u_{\max}$", f"{motor.torque_limit:g} N m"),
        ("encoder", "", f"{sensors.encoder_counts} counts/rev = {sensors.encoder_resolution * 1e3:.3f} mrad per count"),
        ("camera", "", f"{sensors.camera_rate:g} Hz, {sensors.camera_accuracy * 1e6:.0f} µm, "
                       f"latency {sensors.camera_latency[0] * 1e3:g} ms"),
    ]
    display(Markdown("| quantity | symbol | value |\n| --- | --- | --- |\n"
                     + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows)))
    """, slide="subslide"),
    md(r"""
    ## What is measured, and what is not

    * the **ball centre** $(x, y)$ in world coordinates, from the camera (a mark on the ball could give
      its spin angle $\psi$ too);
    * the **frame angle** $\theta$, from the encoder;
    * the **input** is the motor torque $u$.

    From the two measurements follows the ball's polar angle *in the frame*: rotate the camera's point
    back by $\theta$ and take its angle from the frame's $+y$ axis,

    $$\begin{pmatrix}\rho_x \\ \rho_y\end{pmatrix} = T(\theta)^{\mathsf T}\begin{pmatrix} x \\ y\end{pmatrix},
    \qquad \phi = \operatorname{atan2}(\rho_x, \rho_y),
    \qquad T(\theta) = \begin{pmatrix}\cos\theta & -\sin\theta\\ \sin\theta & \cos\theta\end{pmatrix}.$$

    This $\phi$ becomes the coordinate of the motion planner in Part 5. Computer vision itself is the
    topic of the next lecture.
    """, slide="slide"),
    md(r"""
    ### A simulated experiment through the sensors

    The library simulates the rolling ball exactly (`be.simulate`). Here a stiff PD torque holds the
    frame near $\theta = 0$, and the ball, released at $\phi = 0.35\,\mathrm{rad}$, rocks back and forth
    over the top of the waist. Then the true motion goes through simple models of the two sensors:

    * **encoder**: the angle is known only to a whole count, $\theta_{\mathrm{enc}} = \Delta\,\lfloor \theta / \Delta \rfloor$
      with $\Delta = 2\pi/8192$;
    * **camera**: a sample every $1/200\,\mathrm{s}$, showing the ball as it was $0.5\,\mathrm{ms}$ before
      the sample is available, plus Gaussian noise with a standard deviation of $20\,\mu\mathrm{m}$ per
      coordinate.
    """, slide="subslide"),
    code(r"""
    def hold_frame(t, x):
        theta, phi, theta_d, phi_d = x
        return -0.5 * theta - 0.05 * theta_d        # N m: a PD torque keeps the frame near theta = 0

    T_END = 0.8 if FAST else 2.0                    # s
    t = np.arange(0.0, T_END, 1e-4)                 # a fine grid of the true motion
    run = be.simulate(robot, hold_frame, (0.0, 0.35, 0.0, 0.0), T_END, t_eval=t)
    print(run.status, "-", run.message)
    xy_true = robot.ball_position(np.array([run.theta, run.phi]))      # world coordinates (m)

    # encoder: whole counts only
    step = sensors.encoder_resolution
    theta_enc = step * np.floor(run.theta / step)

    # camera: the sample shown at t_k is the ball at t_k - latency, plus noise
    rng = np.random.default_rng(2015)
    latency = sensors.camera_latency[0]
    t_cam = np.arange(latency, T_END, 1.0 / sensors.camera_rate)
    xy_cam = np.array([np.interp(t_cam - latency, t, xy_true[i]) for i in range(2)])
    xy_cam += rng.normal(0.0, sensors.camera_accuracy, xy_cam.shape)

    # phi as the controller would compute it: camera point rotated back by the encoder angle
    theta_at_cam = step * np.floor(np.interp(t_cam, t, run.theta) / step)
    c, s = np.cos(theta_at_cam), np.sin(theta_at_cam)
    phi_cam = np.arctan2(c * xy_cam[0] + s * xy_cam[1], -s * xy_cam[0] + c * xy_cam[1])
    phi_true_at_cam = np.interp(t_cam, t, run.phi)
    """, slide="subslide"),
    code(r"""
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), constrained_layout=True)
    ax = axes[0, 0]
    ax.plot(t, run.theta * 1e3, label=r"true $\theta$")
    ax.step(t, theta_enc * 1e3, where="post", label="encoder", color=OKABE_ITO["orange"])
    ax.set(xlabel="time (s)", ylabel=r"$\theta$ (mrad)", title=f"encoder: one count = {step * 1e3:.3f} mrad")
    ax.legend()
    ax = axes[0, 1]
    window = (t > 0.15) & (t < 0.3)                 # a zoom: 150 ms around a fast part
    shown = (t_cam > 0.15) & (t_cam < 0.3)
    ax.plot(t[window], xy_true[0, window] * 1e3, label="true x")
    ax.plot(t_cam[shown], xy_cam[0, shown] * 1e3, linestyle="none", marker="o", color=OKABE_ITO["vermillion"],
            label=f"camera, {sensors.camera_rate:g} Hz")
    ax.set(xlabel="time (s)", ylabel="ball centre x (mm)", title="camera samples of the ball's x (zoom)")
    ax.legend()
    ax = axes[1, 0]
    error = xy_cam[0] - np.interp(t_cam, t, xy_true[0])
    delay_part = np.interp(t_cam - latency, t, xy_true[0]) - np.interp(t_cam, t, xy_true[0])
    ax.plot(t_cam, error * 1e6, linestyle="none", marker=".", color=OKABE_ITO["vermillion"],
            label="camera minus true position now")
    ax.plot(t_cam, delay_part * 1e6, color=OKABE_ITO["blue"], label=f"part due to the {latency * 1e3:g} ms latency")
    ax.axhspan(-sensors.camera_accuracy * 1e6, sensors.camera_accuracy * 1e6, color=OKABE_ITO["sky_blue"],
               alpha=0.25, label=r"$\pm$ noise level")
    ax.set(xlabel="time (s)", ylabel=r"error in x ($\mu$m)", title="what the camera gets wrong")
    ax.legend(fontsize="x-small")
    ax = axes[1, 1]
    ax.plot(t_cam, (phi_cam - phi_true_at_cam) * 1e3, linestyle="none", marker=".", color=OKABE_ITO["green"],
            label=r"$\phi$ from the sensors minus the true $\phi$")
    ax.legend(fontsize="x-small")
    ax.set(xlabel="time (s)", ylabel=r"error in $\phi$ (mrad)", title=r"$\phi$ computed from camera and encoder")
    plt.show()
    """, slide="subslide"),
    code(r"""
    speed = np.hypot(*np.gradient(xy_true, t, axis=1))
    summary = [
        ("encoder resolution", f"{step * 1e3:.3f} mrad = {np.degrees(step):.4f}°"),
        ("largest encoder error", f"{np.max(np.abs(run.theta - theta_enc)) * 1e3:.3f} mrad (one count)"),
        ("camera noise, per coordinate", f"{sensors.camera_accuracy * 1e6:.0f} µm"),
        ("largest ball speed", f"{speed.max():.3f} m/s"),
        ("latency x largest speed", f"{speed.max() * latency * 1e6:.0f} µm"),
        ("RMS error of the camera's x", f"{np.sqrt(np.mean(error**2)) * 1e6:.0f} µm"),
        ("RMS error of phi from camera + encoder", f"{np.sqrt(np.mean((phi_cam - phi_true_at_cam)**2)) * 1e3:.2f} mrad"),
    ]
    display(Markdown("| | |\n| --- | --- |\n" + "\n".join(f"| {a} | {b} |" for a, b in summary)))
    checks([
        ("the encoder is never off by more than one count", np.max(np.abs(run.theta - theta_enc)) <= step),
        ("the ball kept rolling on the frame for the whole run", run.status == "completed"),
    ])
    """, slide="subslide"),
    md(r"""
    ### What to take from this

    * Quantization of the encoder is a fraction of a milliradian: invisible at the scale of the motion,
      but it is what a numerical derivative of $\theta$ will amplify. Counting whole steps also biases
      the angle by half a count on average, which shows up in $\phi$.
    * The camera is precise, but its samples are late and sparse. At the ball's speed, half a
      millisecond of latency already costs more than the $20\,\mu\mathrm{m}$ of noise.
    * Rig logs of a later version of this set-up (the `ntnu2021` preset) show a camera at about
      165 Hz with 8.7 to 18 ms of latency and dropped frames; a controller must live with that.
    """, slide="subslide"),
    code(r"""
    later = be.preset("ntnu2021").sensors
    display(Markdown(
        "| preset | camera rate | accuracy | latency | dropped frames |\n| --- | --- | --- | --- | --- |\n"
        + "\n".join(
            f"| {name} | {s.camera_rate:g} Hz | {s.camera_accuracy * 1e6:.0f} µm | "
            f"{s.camera_latency[0] * 1e3:g} to {s.camera_latency[1] * 1e3:g} ms | "
            f"{s.camera_drop_rate[0]:.0%} to {s.camera_drop_rate[1]:.0%} |"
            for name, s in (("icra2015", sensors), ("ntnu2021", later)))))
    """),
    md(r"""
    ## Next

    Part 2 (`02_kinematics.ipynb`) chooses coordinates in which "the ball is on the frame" becomes
    a simple equation, and works out the geometry of the curve that the ball's centre follows.
    """, slide="slide"),
]

# =================================================================================================
# 02 kinematics
# =================================================================================================
KINEMATICS = [
    md(r"""
    # Lecture 7 · Motion control of the butterfly robot
    ## Part 2 — Kinematics: coordinates and the geometry of plane curves

    * the "standard" coordinates and what they miss;
    * the frame's edge as a plane curve: natural parameter, tangent, normal, curvature;
    * the curve traced by the ball's centre, and its own arc length;
    * local coordinates $(s, w, \psi)$ attached to that curve;
    * an interactive figure: change the shape and the ball, watch the curves.
    """, slide="slide"),
    setup("""
    import ipywidgets as widgets
    from butterfly_edu.geometry import edge_geometry
    from butterfly_edu.lecture_model import LectureModel
    from lecture_tools import CurveExplorer, draw_two_edge_contact
    """),
    md(r"""
    ## The "standard" generalized coordinates

    In the plane the ball has three degrees of freedom and the frame one:

    * $x, y$ — the ball's centre in the world,
    * $\psi$ — the ball's angle,
    * $\theta$ — the frame's angle,

    so $q = (x, y, \psi, \theta)$: four coordinates for four degrees of freedom. They are complete but
    **blind to the shape of the frame**. That the ball touches the edge is, in these coordinates, an
    implicit equation that couples $x$, $y$ and $\theta$ through the whole curve; that it rolls without
    slipping couples $\dot\psi$ to all of them. Better coordinates make these statements simple: one
    coordinate zero, one coordinate a function of another.
    """, slide="slide"),
    md(r"""
    ## Geometry of a plane curve

    The edge of the frame, in frame coordinates, is the polar curve

    $$\delta(p) = r(p)\begin{pmatrix}\sin p\\ \cos p\end{pmatrix},
    \qquad r(p) = a - b\cos 2p \quad\text{(the butterfly)},$$

    with the angle $p$ measured from the frame's $+y$ axis towards $+x$, so $p$ runs clockwise.

    * The **natural parameter** $s_1$ is the arc length: $\left\|\frac{d\delta}{ds_1}\right\| = 1$,
      so $\frac{ds_1}{dp} = \|\delta'(p)\|$.
    * The **unit tangent** $t = \frac{d\delta}{ds_1}$ points towards increasing $p$.
    * The **outward normal** is $n = J t$ with $J = \begin{pmatrix}0 & -1\\ 1 & 0\end{pmatrix}$ (this is the
      slide's $n(s_1)$; for a clockwise curve it points out of the frame).
    * The **signed curvature** $\kappa$ is defined by $\frac{dt}{ds_1} = -\kappa\,n$: positive on a
      convex arc, negative in the two waists.

    Sympy derives all of it for an arbitrary $r(p)$:
    """, slide="slide"),
    code(r"""
    p = sp.Symbol("p", real=True)
    r = sp.Function("r", real=True)(p)                  # any edge r(p) > 0
    delta = r * sp.Matrix([sp.sin(p), sp.cos(p)])
    speed = sp.sqrt(sp.simplify(delta.diff(p).dot(delta.diff(p))))      # ds1/dp
    t_vec = sp.simplify(delta.diff(p) / speed)
    J = sp.Matrix([[0, -1], [1, 0]])
    n_vec = J * t_vec
    kappa = sp.simplify(-(t_vec.diff(p) / speed).dot(n_vec))          # from dt/ds1 = -kappa n
    display(Math(r"\frac{ds_1}{dp} = " + sp.latex(speed)), Math(r"t = " + sp.latex(t_vec)),
            Math(r"\kappa = " + sp.latex(kappa)))
    checks([
        (r"$n \perp t$ and $\|n\| = 1$", sp.simplify(n_vec.dot(t_vec)) == 0 and sp.simplify(n_vec.dot(n_vec)) == 1),
        (r"$dn/ds_1 = \kappa\,t$ (the normal turns with the tangent)",
         sp.simplify(n_vec.diff(p) / speed - kappa * t_vec) == sp.zeros(2, 1)),
        (r"a circle $r = c$ has $\kappa = 1/c$", sp.simplify(kappa.subs(r, sp.Symbol("c", positive=True)).doit()
                                                           - 1 / sp.Symbol("c", positive=True)) == 0),
    ])
    """),
    code(r"""
    # The same formulas, numerically, against the library for the preset's butterfly
    a, b = params.shape.coefficients[0], -params.shape.coefficients[1]
    butterfly = {r: a - b * sp.cos(2 * p)}
    kappa_of_p = sp.lambdify(p, kappa.subs(butterfly).doit(), "numpy")
    normal_of_p = sp.lambdify(p, n_vec.subs(butterfly).doit(), "numpy")
    p_grid = np.linspace(0.0, 2 * np.pi, 721)
    edge = edge_geometry(params.shape, p_grid)
    checks([
        (f"sympy's curvature equals the library's on {p_grid.size} points",
         np.allclose(kappa_of_p(p_grid), edge.curvature, rtol=1e-12)),
        ("sympy's normal equals the library's", np.allclose(np.squeeze(normal_of_p(p_grid)), edge.normal)),
        (r"at the top of the waist ($p = 0$) the normal points up, out of the frame",
         np.allclose(edge_geometry(params.shape, 0.0).normal, [0.0, 1.0])),
    ])
    print(f"a = {a * 1e3:.1f} mm, b = {b * 1e3:.1f} mm: curvature from {edge.curvature.min():.2f} "
          f"(waist) to {edge.curvature.max():.2f} 1/m")
    """),
    md(r"""
    ## The curve of the ball's centre

    The ball's centre stays at a fixed distance $R$ from the edge, along the normal. It moves on the
    **offset curve**

    $$\rho(s_1) = \delta(s_1) + R\,n(s_1).$$

    On this rig the ball rests on the edges of *two* plates, a gap $2r_f$ apart. Its centre is then not
    $R_b$ but

    $$R = \sqrt{R_b^2 - r_f^2}$$

    above the line through the two contacts (the slides write $R_{\mathrm{ball}}$; with two plates the
    right number is $R$). The same $R$ sets the rolling condition in Part 4.
    """, slide="slide"),
    code(r"""
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    draw_two_edge_contact(ax, params)
    ax.set_title("cross-section through the ball and the two plates (to scale)", fontsize="medium")
    plt.show()
    checks([(f"R = sqrt(R_b^2 - r_f^2) = {params.rolling_radius * 1e3:.3f} mm",
             np.isclose(params.rolling_radius, np.sqrt(params.ball_radius**2 - params.rail_half_gap**2))),
            (f"R = {robot.curve.rolling_radius * 1e3:.3f} mm is the offset of the robot's ball-centre curve",
             robot.curve.rolling_radius == params.rolling_radius)])
    """, slide="subslide"),
    md(r"""
    ### Reparametrization by the arc length of $\rho$

    Differentiating $\rho = \delta + R\,n$ along the edge, with $\frac{dn}{ds_1} = \kappa\,t$,

    $$\frac{d\rho}{ds_1} = t + R\,\kappa\,t = (1 + R\kappa)\,t .$$

    So $\rho$ has the same tangent as the edge, $\tau = t$, and its own arc length

    $$s(s_1) = \int^{s_1}\left\|\frac{d\rho}{ds_1}\right\| ds_1 = \int^{s_1} (1 + R\kappa)\,ds_1,
    \qquad \kappa_\rho = \frac{\kappa}{1 + R\kappa}.$$

    On convex arcs the centre travels farther than the contact point, in the waists less. The offset
    curve is regular only while $1 + R\kappa > 0$: **$R$ must stay below the radius of curvature of the
    waist**, or $\rho$ develops a cusp. From here on $s$ is the arc length of $\rho$, not of the edge.
    """, slide="slide"),
    code(r"""
    curve = robot.curve
    R = curve.rolling_radius
    point = curve.at_p(p_grid)
    h = 1e-6
    rho_p = (curve.rho_at_p(p_grid + h) - curve.rho_at_p(p_grid - h)) / (2 * h)     # finite differences
    stretch = point.s_p / edge.speed                                                 # ds / ds1
    checks([
        ("|d rho/dp| by finite differences = the library's ds/dp", np.allclose(np.hypot(*rho_p), point.s_p, rtol=1e-7)),
        ("ds/ds1 = 1 + R kappa", np.allclose(stretch, 1 + R * edge.curvature, rtol=1e-12)),
        ("the tangent of rho is the tangent of the edge", np.allclose(point.tangent, edge.tangent)),
        ("curvature of rho = kappa / (1 + R kappa)", np.allclose(point.curvature, edge.curvature / stretch)),
        (f"R = {R * 1e3:.2f} mm is below the waist's radius of curvature, {curve.waist_radius_of_curvature() * 1e3:.1f} mm",
         R < curve.waist_radius_of_curvature()),
    ])
    edge_length = np.trapezoid(edge.speed, p_grid)
    print(f"1 + R kappa ranges from {stretch.min():.3f} to {stretch.max():.3f}; "
          f"length of the edge {edge_length * 1e3:.1f} mm, of rho {curve.length * 1e3:.1f} mm")
    """),
    code(r"""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
    ax = axes[0]
    ax.plot(p_grid, stretch, label=r"$ds/ds_1 = 1 + R\kappa$")
    ax.axhline(1.0, color="0.4", linewidth=0.8)
    ax.set(xlabel=r"edge angle $p$ (rad)", ylabel="ratio (dimensionless)",
           title="how fast the centre moves relative to the contact point")
    ax.legend()
    ax = axes[1]
    ax.plot(p_grid, curve.s_from_p(p_grid) * 1e3, label=r"arc length $s$ of $\rho$")
    ax.plot(p_grid, np.cumsum(np.r_[0, np.diff(p_grid) * 0.5 * (edge.speed[1:] + edge.speed[:-1])]) * 1e3,
            linestyle="--", label=r"arc length $s_1$ of the edge")
    ax.set(xlabel=r"edge angle $p$ (rad)", ylabel="arc length (mm)", title="two arc lengths")
    ax.legend()
    plt.show()
    """, slide="subslide"),
    md(r"""
    ## Local coordinates

    New generalized coordinates that know the curve:

    * $s$ — the position of the ball's centre along $\rho$ (its arc length);
    * $w$ — the offset of the centre from $\rho$ along the outward normal: **$w = 0$ is contact**;
    * $\psi$ — the ball's angle relative to the frame.

    The ball's centre in the world is

    $$r = T(\theta)\,\bigl(\rho(s) + n(s)\,w\bigr),\qquad
    T(\theta) = \begin{pmatrix}\cos\theta & -\sin\theta\\ \sin\theta & \cos\theta\end{pmatrix},$$

    with $n(s) = J\,\tau(s)$ the outward normal of $\rho$ (equal to the edge's). The slides write the
    normal of $\rho$ as $\begin{pmatrix}0 & 1\\ -1 & 0\end{pmatrix}\rho'$, which points **inwards**: the
    opposite of the edge's normal two slides earlier. These notebooks use the outward one throughout;
    Part 4 shows where the inward one changes a sign.
    """, slide="slide"),
    code(r"""
    theta, phi = 0.3, 0.9                           # rad
    s_ball = curve.s_from_phi(phi)
    model = LectureModel(robot)
    at = curve.at_s(s_ball)
    T = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    centre = T @ at.rho
    tau_w, n_w = T @ at.tangent, T @ at.normal      # tangent and outward normal in the world
    w = 0.012                                       # m: a point off the curve, for the picture
    off = model.ball_position(np.array([theta, s_ball, w, 0.0]))

    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    drawing.draw_robot(robot, (theta, phi), ax=ax)
    ax.quiver(*centre, *(0.05 * tau_w), angles="xy", scale_units="xy", scale=1, color=OKABE_ITO["orange"],
              width=0.006, label=r"tangent $T\tau$")
    ax.quiver(*centre, *(0.05 * n_w), angles="xy", scale_units="xy", scale=1, color=OKABE_ITO["green"],
              width=0.006, label=r"outward normal $Tn$")
    ax.plot(*off, marker="x", color=OKABE_ITO["vermillion"], markersize=11, markeredgewidth=2.5, linestyle="none",
            zorder=6,
            label=rf"$T(\rho(s) + n\,w)$, $w$ = {w * 1e3:.0f} mm")
    ax.legend(loc="lower left", fontsize="small")
    ax.set_title(rf"local coordinates at $s$ = {s_ball * 1e3:.1f} mm ($\phi$ = {phi} rad)", fontsize="medium")
    plt.show()
    checks([
        ("with w = 0 the lecture model's ball centre is the rolling model's",
         np.allclose(model.ball_position(np.array([theta, s_ball, 0.0, 0.0])), robot.ball_position((theta, phi)))),
        ("w is the distance from the curve along the normal",
         np.isclose(np.dot(off - centre, n_w), w) and np.isclose(np.dot(off - centre, tau_w), 0.0)),
    ])
    """, slide="subslide"),
    md(r"""
    ## Interactive: shape, ball and curvature

    Move the sliders: $a$ and $b$ shape the edge $r(p) = a - b\cos 2p$, $R$ is the rolling radius. The
    edge is coloured by its curvature (red convex, blue concave), the dashed curve is $\rho$, the arrows
    are outward normals, and the dotted circle osculates the waist. Make $R$ larger than the waist's
    radius of curvature (or deepen the waist with $b$) and the library refuses the curve: its
    `GeometryError` appears in red in the figure.
    """, slide="slide"),
    code(r"""
    explorer = CurveExplorer()
    lows, highs = zip(CurveExplorer.A_RANGE, CurveExplorer.B_RANGE, CurveExplorer.R_RANGE)
    style = {"description_width": "5em"}
    layout = widgets.Layout(width="32em")
    sliders = {
        "a_mm": widgets.FloatSlider(value=109.5, min=lows[0], max=highs[0], step=0.5, description="a (mm)",
                                    readout_format=".1f", style=style, layout=layout),
        "b_mm": widgets.FloatSlider(value=40.5, min=lows[1], max=highs[1], step=0.5, description="b (mm)",
                                    readout_format=".1f", style=style, layout=layout),
        "R_mm": widgets.FloatSlider(value=round(params.rolling_radius * 1e3, 2), min=lows[2], max=highs[2],
                                    step=0.05, description="R (mm)", readout_format=".2f", style=style,
                                    layout=layout),
    }
    figure = widgets.interactive_output(explorer.show, sliders)
    display(widgets.VBox([*sliders.values(), figure]))
    """, slide="subslide"),
    md(r"""
    Things to try:

    * $b = 0$: a circle, constant curvature, no waist;
    * $b = a/5$: at the waist $\kappa = (r - r'')/r^2 = (a - 5b)/(a - b)^2$ vanishes, the waist is straight;
      for larger $b$ it curves inwards and its radius of curvature shrinks;
    * the preset's $R \approx 10.8\,\mathrm{mm}$ against a waist radius of about $51\,\mathrm{mm}$: plenty of room.
    """, slide="subslide"),
    md(r"""
    ## Next

    With $q = (\theta, s, w, \psi)$ and $r = T(\theta)(\rho(s) + n(s)w)$ in hand, Part 3
    (`03_energy_and_lagrange.ipynb`) writes down the energies and the Lagrange equations.
    """, slide="slide"),
]


# =================================================================================================
# 03 energy and Lagrange
# =================================================================================================
ENERGY = [
    md(r"""
    # Lecture 7 · Motion control of the butterfly robot
    ## Part 3 — Energy and the Lagrange equations

    * the kinetic energy in $q = (\theta, s, w, \psi)$ and the inertia matrix $M(q)$;
    * the potential energy $U(q)$;
    * the Lagrange equations $M\ddot q + C\dot q + G = f$, with $C$ from the Christoffel symbols;
    * the skew symmetry of $\dot M - 2C$, and what it means for the energy.

    The derivation is done by sympy in `butterfly_edu.symbolic.lecture_model()`, for *any* curve;
    this notebook shows it and checks it step by step.
    """, slide="slide"),
    setup("""
    from butterfly_edu import symbolic
    from butterfly_edu.lecture_model import LectureModel

    model = symbolic.lecture_model()        # derived once, cached (a few seconds)
    c = model.symbols
    q, qd = model.coordinates, model.velocities
    qd_vec = sp.Matrix(qd)

    def D(expr, x):
        # derivative along a coordinate; d/ds applies the Frenet rules to the curve data
        return symbolic.curve_derivative(expr, c, x)
    """),
    md(r"""
    ## The curve in symbols

    Sympy cannot differentiate "the butterfly" directly, so the curve enters through its local data at
    the ball's position $s$: the angle $\zeta$ of the tangent, $\tau = (\cos\zeta, \sin\zeta)$, the outward
    normal $n = J\tau$, and the components of $\rho$ in that basis,

    $$\rho = \rho_t\,\tau + \rho_n\,n,\qquad \rho_t = \rho^{\mathsf T}\tau,\quad \rho_n = \rho^{\mathsf T} n .$$

    Along the curve these change by the Frenet rules ($\rho' = \tau$, $\tau' = -\kappa n$, $n' = \kappa\tau$):

    $$\frac{d\zeta}{ds} = -\kappa,\qquad \frac{d\rho_t}{ds} = 1 - \kappa\rho_n,\qquad \frac{d\rho_n}{ds} = \kappa\rho_t .$$

    Here $\kappa$ is the curvature of $\rho$ (Part 2). A quick numerical check of the rules on the
    library's curve:
    """, slide="slide"),
    code(r"""
    curve = robot.curve
    s0, h = 0.3 * curve.length, 1e-6
    here, ahead, behind = curve.at_s(s0), curve.at_s(s0 + h), curve.at_s(s0 - h)
    zeta = lambda point: np.arctan2(point.tangent[1], point.tangent[0])
    checks([
        (r"$d\zeta/ds = -\kappa$", np.isclose((zeta(ahead) - zeta(behind)) / (2 * h), -here.curvature, rtol=1e-6)),
        (r"$d\rho_t/ds = 1 - \kappa\rho_n$", np.isclose((ahead.rho_dot_tangent - behind.rho_dot_tangent) / (2 * h),
                                                      1 - here.curvature * here.rho_dot_normal, rtol=1e-6)),
        (r"$d\rho_n/ds = \kappa\rho_t$", np.isclose((ahead.rho_dot_normal - behind.rho_dot_normal) / (2 * h),
                                                 here.curvature * here.rho_dot_tangent, rtol=1e-6)),
    ])
    """),
    md(r"""
    ## Kinetic energy

    The ball's centre moves with $\dot r$; the ball spins with the absolute rate $\dot\theta + \dot\psi$
    (its angle relative to the frame plus the frame's); the frame turns with $\dot\theta$:

    $$K = \tfrac12 m\,\|\dot r\|^2 + \tfrac12 J_b\,(\dot\theta + \dot\psi)^2 + \tfrac12 J_f\,\dot\theta^2,
    \qquad r = T(\theta)\bigl(\rho(s) + n(s)\,w\bigr).$$

    ($J_b$ and $J_f$ are the slides' $J_d$ and $J_p$.) Differentiating $r$ gives
    $\dot r = T'\dot\theta\,(\rho + nw) + T\,(\tau\dot s + n'w\dot s + n\dot w)$, and sympy expands the rest:
    """, slide="slide"),
    code(r"""
    display(Math(r"r = " + tex(model.position)))
    display(tex_quadratic("K", model.K, qd))
    """),
    md(r"""
    $K$ is a quadratic form in the velocities. Its matrix, $M_{ij} = \partial^2 K / \partial\dot q_i\,\partial\dot q_j$,
    is the **inertia matrix**:
    """, slide="subslide"),
    code(r"""
    display(Math(r"M(q) = " + tex(model.M)))
    checks([(r"$K = \tfrac12\,\dot q^{\mathsf T} M(q)\,\dot q$ (sympy, exactly)",
             sp.simplify(model.K - sp.Rational(1, 2) * (qd_vec.T * model.M * qd_vec)[0]) == 0)])
    """),
    code(r"""
    # Erratum 1: the slide writes K = qd^T M qd. Evidence at a random state of the 4-DOF model.
    lecture = LectureModel(robot)
    rng = np.random.default_rng(7)
    x = np.array([0.4, 0.2 * curve.length, 0.003, 1.0])          # theta, s, w, psi
    v = rng.uniform(-1.0, 1.0, 4) * np.array([2.0, 0.2, 0.01, 10.0])
    h = 1e-6
    r_dot = (lecture.ball_position(x + h * v) - lecture.ball_position(x - h * v)) / (2 * h)
    K_motion = (0.5 * params.mass * r_dot @ r_dot + 0.5 * params.ball_inertia * (v[0] + v[3])**2
                + 0.5 * params.frame_inertia * v[0]**2)
    quadratic = v @ lecture.M(x) @ v
    display(erratum(1, "kinetic energy", r"K(q, \dot q) = \dot q^{\mathsf T} M(q)\,\dot q",
                    r"K(q, \dot q) = \tfrac12\,\dot q^{\mathsf T} M(q)\,\dot q",
                    [("K (J) at a random state", quadratic, 0.5 * quadratic, K_motion)],
                    note="The exact value sums the three energies, with the ball's velocity from finite "
                         "differences of its position; the slide's form is twice as large."))
    assert np.isclose(0.5 * quadratic, K_motion, rtol=1e-7) and not np.isclose(quadratic, K_motion, rtol=0.1)
    """, slide="subslide"),
    md(r"""
    ### The slide's $M(q)$

    The slide's matrix uses the **inward** normal $n_{\mathrm{in}} = -n$ for $\rho$, and measures $w$ along
    it, $w_{\mathrm{in}} = -w$. It also writes $k = \tau' = -\kappa\,n$ for the curvature vector, so that
    $\rho^{\mathsf T}k = -\kappa\rho_n$, $\tau \times k = -\kappa$ and $\|k\|^2 = \kappa^2$. Changing the sign
    of the $w$ row and column, $F = \operatorname{diag}(1, 1, -1, 1)$, must turn it into ours:
    """, slide="subslide"),
    code(r"""
    w_in, rho_n_in = -c.w, -c.rho_n                       # the slide's w and rho^T n
    rho_k, tau_x_k, k_k = -c.kappa * c.rho_n, -c.kappa, c.kappa**2
    rho_sq = sp.simplify(c.rho.dot(c.rho))
    m, J_p, J_d = c.m, c.J_f, c.J_b
    M12 = rho_n_in + w_in - rho_k * w_in + tau_x_k * w_in**2
    M_slide = m * sp.Matrix([
        [rho_sq + w_in**2 + 2 * rho_n_in * w_in + J_p / m + J_d / m, M12, -c.rho_t, J_d / m],
        [M12, 1 + k_k * w_in**2 + 2 * tau_x_k * w_in, 0, 0],
        [-c.rho_t, 0, 1, 0],
        [J_d / m, 0, 0, J_d / m],
    ])
    F = sp.diag(1, 1, -1, 1)
    checks([(r"the slide's $M$ is right: $F\,M_{\mathrm{slide}}\,F = M$",
             (F * M_slide * F - model.M).applyfunc(sp.simplify) == sp.zeros(4, 4))])
    """),
    md(r"""
    ## Potential energy

    Only the ball's height matters, $y^{\mathsf T} = (0, 1)$:

    $$U(q) = m g\, y^{\mathsf T} r = m g\,(0, 1)\,T(\theta)\bigl(\rho(s) + n(s)\,w\bigr).$$
    """, slide="slide"),
    code(r"""
    display(Math(r"U = " + tex(model.U)))
    """),
    md(r"""
    ## The Lagrange equations

    With $L = K - U$ and the motor torque acting on $\theta$ only, $f = (u, 0, 0, 0)^{\mathsf T}$,

    $$\frac{d}{dt}\frac{\partial L}{\partial \dot q} - \frac{\partial L}{\partial q} = f
    \quad\Longleftrightarrow\quad M(q)\,\ddot q + C(q, \dot q)\,\dot q + G(q) = f,$$

    where $G = \partial U/\partial q$ and $C$ collects the velocity terms. The slide leaves $C$ as "…".
    A standard choice builds it from the **Christoffel symbols** of $M$:

    $$C_{kj} = \sum_i \tfrac12\left(\frac{\partial M_{kj}}{\partial q_i} + \frac{\partial M_{ki}}{\partial q_j}
    - \frac{\partial M_{ij}}{\partial q_k}\right)\dot q_i .$$

    $M$ depends on $s$ through the curve data and on $w$; derivatives in $s$ use the Frenet rules.
    """, slide="slide"),
    code(r"""
    display(tex_entries("C", model.C, collect=qd))
    display(Math(r"G(q) = " + tex(model.G)))
    """, slide="subslide"),
    md(r"""
    An independent check: apply the Euler–Lagrange operator to $L$ directly, with
    $\frac{d}{dt}g(q, \dot q) = \sum_i \frac{\partial g}{\partial q_i}\dot q_i + \frac{\partial g}{\partial\dot q_i}\ddot q_i$,
    and compare with $M\ddot q + C\dot q + G$.
    """, slide="subslide"),
    code(r"""
    qdd = sp.Matrix(sp.symbols("theta_dd s_dd w_dd psi_dd", real=True))
    L = model.K - model.U
    euler_lagrange = []
    for k in range(4):
        momentum = sp.diff(L, qd[k])
        rate = sum(D(momentum, q[i]) * qd[i] + sp.diff(momentum, qd[i]) * qdd[i] for i in range(4))
        euler_lagrange.append(rate - D(L, q[k]))
    lagrange = model.M * qdd + model.C * qd_vec + model.G
    checks([(r"$\frac{d}{dt}\partial L/\partial\dot q - \partial L/\partial q = M\ddot q + C\dot q + G$, row by row",
             all(sp.simplify(sp.expand(euler_lagrange[k] - lagrange[k])) == 0 for k in range(4)))])
    """),
    md(r"""
    ### $\dot M - 2C$ is skew-symmetric

    With the Christoffel choice of $C$, the matrix $N = \dot M - 2C$ satisfies $N^{\mathsf T} = -N$, so
    $\dot q^{\mathsf T} N \dot q = 0$ for every velocity. Differentiating the energy $E = K + U$ along a
    motion and using the equations of motion gives

    $$\dot E = \dot q^{\mathsf T} M\ddot q + \tfrac12\dot q^{\mathsf T}\dot M\dot q + \dot q^{\mathsf T} G
    = \dot q^{\mathsf T} f + \tfrac12\,\dot q^{\mathsf T}(\dot M - 2C)\,\dot q = \dot\theta\,u :$$

    the energy changes only by the motor's power. Controllers (and the integrators that simulate them)
    rely on this.
    """, slide="slide"),
    code(r"""
    M_dot = sum((model.M.applyfunc(lambda e, x=x: D(e, x)) * x_d for x, x_d in zip(q, qd)), sp.zeros(4, 4))
    N = M_dot - 2 * model.C
    checks([(r"$N + N^{\mathsf T} = 0$ symbolically, $N = \dot M - 2C$",
             (N + N.T).applyfunc(sp.simplify) == sp.zeros(4, 4))])

    # the same numerically, with the library's 4-DOF model and a finite-difference M_dot
    M_dot_num = (lecture.M(x + h * v) - lecture.M(x - h * v)) / (2 * h)
    N_num = M_dot_num - 2 * lecture.C(x, v)
    print(f"numerically: max |N + N^T| = {np.abs(N_num + N_num.T).max():.2e}, max |N| = {np.abs(N_num).max():.2e}")
    """),
    code(r"""
    # Numbers: sympy's M, C, G (evaluated with the robot's curve data) against the library's 4-DOF model
    numbers = {c.m: params.mass, c.J_b: params.ball_inertia, c.J_f: params.frame_inertia,
               c.R: params.rolling_radius, c.g: params.gravity}
    arguments = (c.theta, c.w, *qd, c.rho_t, c.rho_n, c.zeta, c.kappa, c.kappa_s)
    M_f, C_f, G_f = (sp.lambdify(arguments, X.subs(numbers), "numpy") for X in (model.M, model.C, model.G))
    point = curve.at_s(x[1])
    data = (point.rho_dot_tangent, point.rho_dot_normal, np.arctan2(point.tangent[1], point.tangent[0]),
            point.curvature, point.curvature_ds)
    values = (x[0], x[2], *v, *(float(d) for d in data))
    checks([
        ("M: sympy = LectureModel", np.allclose(M_f(*values), lecture.M(x), rtol=1e-10, atol=1e-18)),
        ("C: sympy = LectureModel", np.allclose(C_f(*values), lecture.C(x, v), rtol=1e-10, atol=1e-18)),
        ("G: sympy = LectureModel", np.allclose(np.ravel(G_f(*values)), lecture.G(x), rtol=1e-10, atol=1e-18)),
    ])
    """, slide="subslide"),
    md(r"""
    ### The slide's $G(q)$ of the full model

    In the same inward conventions the slide writes
    $G = m g\,\bigl((0,1)T'(\rho + n_{\mathrm{in}}w_{\mathrm{in}}),\ (0,1)T(\tau + n_{\mathrm{in}}'w_{\mathrm{in}}),\ (0,1)Tn_{\mathrm{in}},\ 0\bigr)$,
    with $n_{\mathrm{in}}' = -\kappa\tau$. As a gradient it changes sign in the $w$ row, $G = F\,G_{\mathrm{slide}}$:
    """, slide="subslide"),
    code(r"""
    T = symbolic.rotation(c.theta)
    up = sp.Matrix([[0, 1]])
    n_in, n_in_s = -c.normal, -c.kappa * c.tangent
    G_slide = c.m * c.g * sp.Matrix([(up * T.diff(c.theta) * (c.rho + n_in * w_in))[0],
                                     (up * T * (c.tangent + n_in_s * w_in))[0], (up * T * n_in)[0], 0])
    checks([(r"the slide's $G$ of the 4-DOF model is right: $F\,G_{\mathrm{slide}} = G$",
             (F * G_slide - model.G).applyfunc(lambda e: sp.simplify(sp.expand_trig(e))) == sp.zeros(4, 1))])
    """),
    md(r"""
    ### The energy balance in a simulation

    The library's simulator integrates the rolling model of Part 4. Under a PD torque the energy must
    change exactly by the work of the motor, $E(t) - E(0) = \int_0^t \dot\theta\,u\,dt$:
    """, slide="subslide"),
    code(r"""
    from scipy.integrate import cumulative_trapezoid

    def torque(t, state):
        return -0.5 * state[0] - 0.05 * state[2] + 0.002 * np.sin(6 * t)      # N m

    T_END = 0.5 if FAST else 2.0
    t = np.linspace(0.0, T_END, 4001)
    run = be.simulate(robot, torque, (0.0, 0.3, 0.0, 0.0), T_END, t_eval=t)
    energy = robot.energy(run.q, run.dq)
    work = cumulative_trapezoid(run.theta_d * run.torque, run.t, initial=0.0)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(run.t, (energy - energy[0]) * 1e3, label=r"$E(t) - E(0)$")
    ax.plot(run.t, work * 1e3, linestyle="--", label=r"$\int_0^t \dot\theta\,u\,dt$")
    ax.set(xlabel="time (s)", ylabel="energy (mJ)", title="the energy changes only by the motor's work")
    ax.legend()
    plt.show()
    mismatch = np.max(np.abs(energy - energy[0] - work))
    print(f"largest mismatch {mismatch:.2e} J against an energy swing of {np.ptp(energy):.2e} J")
    assert mismatch < 1e-3 * np.ptp(energy)
    """),
    md(r"""
    ## Next

    The full model still lets the ball leave the frame ($w \ne 0$) and spin freely. Part 4
    (`04_constraints_and_forces.ipynb`) imposes contact and rolling as constraints and reads off the
    forces that keep them.
    """, slide="slide"),
]


# =================================================================================================
# 04 constraints and forces
# =================================================================================================
CONSTRAINTS = [
    md(r"""
    # Lecture 7 · Motion control of the butterfly robot
    ## Part 4 — Mechanical constraints and contact forces

    * contact, $w = 0$: the sliding disk and the normal force;
    * no slip, $\psi = -s/R$: a holonomic constraint;
    * Lagrange equations of the first kind, with the reaction forces as multipliers;
    * rolling of a disk on a rotating curve, and when it stops being true:
      $F_n > 0$ and $|F_t| < \mu_{\mathrm{eff}} F_n$.

    Several formulas on these slides are misprinted; each **erratum box** shows the printed form, the
    correct one, and numbers computed here that tell them apart.
    """, slide="slide"),
    setup("""
    from butterfly_edu import symbolic
    from butterfly_edu.lecture_model import LectureModel
    from lecture_tools import draw_two_edge_contact

    model = symbolic.lecture_model()
    c = model.symbols
    q, qd = model.coordinates, model.velocities
    qdd = sp.Matrix(sp.symbols("theta_dd s_dd w_dd psi_dd", real=True))
    lecture = LectureModel(robot)
    curve = robot.curve
    m, g, R, J_b = params.mass, params.gravity, params.rolling_radius, params.ball_inertia
    rng = np.random.default_rng(2015)

    def random_state():
        # theta, s, psi and their rates on the frame (w = 0), and a torque
        s = rng.uniform(0.0, curve.length)
        return (np.array([rng.uniform(-3, 3), s, 0.0, rng.uniform(-3, 3)]),
                np.array([rng.uniform(-2, 2), rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-20, 20)]),
                rng.uniform(-0.05, 0.05))

    def frame_geometry(theta, s):
        # curve data at s and T(theta), T'(theta)
        point = curve.at_s(s)
        T = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        T_prime = np.array([[-np.sin(theta), -np.cos(theta)], [np.cos(theta), -np.sin(theta)]])
        return point, T, T_prime

    Y = np.array([0.0, 1.0])
    """),
    md(r"""
    ## Contact: $w = 0$

    We are mostly interested in motions in which the ball stays on the frame, $w \equiv 0$. This is a
    constraint $A\,\ddot q = 0$ with $A = (0, 0, 1, 0)$, and the frame has to supply a force to keep it.
    **Lagrange equations of the first kind** add that force as an unknown multiplier $\lambda$:

    $$M\ddot q + C\dot q + G = f + A^{\mathsf T}\lambda,\qquad A\ddot q = 0 .$$

    Because $w$ is measured along the outward normal, $\lambda$ is the normal force of the frame on the
    ball, $\lambda = F_n$, positive when the frame pushes the ball outwards. With only this constraint
    the ball **slides** without friction: a sliding disk on a rotating curve. Setting $w = \dot w = 0$:
    """, slide="slide"),
    code(r"""
    on_frame = {c.w: 0, c.w_d: 0}
    M0 = model.M.subs(on_frame)
    C0 = model.C.subs(on_frame).applyfunc(sp.expand)
    G0 = model.G.subs(on_frame)
    display(Math(r"M\big|_{w=0} = " + tex(M0)), Math(r"C\big|_{w=\dot w=0} = " + tex(C0)),
            Math(r"G\big|_{w=0} = " + tex(G0)))
    """),
    md(r"""
    The third row, with $\ddot w = 0$, **is** the normal force. Writing $\rho\times\tau = -\rho_n$ and
    $y^{\mathsf T}T(\theta)\,n = \cos(\theta + \zeta)$:

    $$F_n = m\bigl(\rho^{\mathsf T}\tau\,\ddot\theta + (\rho\times\tau)\,\dot\theta^2 + 2\dot\theta\dot s - \kappa\dot s^2
    + g\,y^{\mathsf T}T(\theta)\,n\bigr)$$

    — the frame supplies the normal part of $m\ddot r$ (centripetal and Coriolis terms included) and
    carries the normal part of the ball's weight.
    """, slide="subslide"),
    code(r"""
    row = (M0 * qdd + C0 * sp.Matrix(qd) + G0)[2].subs(qdd[2], 0)
    F_n_formula = c.m * (c.rho_t * qdd[0] - c.rho_n * c.theta_d**2 + 2 * c.theta_d * c.s_d - c.kappa * c.s_d**2
                         + c.g * sp.cos(c.theta + c.zeta))
    display(Math(r"F_n = " + tex(sp.collect(sp.expand(row), c.m))))
    checks([(r"row 3 of the equations at $w = 0$ equals the formula for $F_n$", sp.simplify(row - F_n_formula) == 0)])
    """),
    md(r"""
    ### The slide's $C$ and $G$ at $w = 0$

    The slide's $C$ at $w = 0$ (inward normal, $w_{\mathrm{in}} = -w$, $k = -\kappa n$, so
    $\rho\times k = -\kappa\rho_t$, $\rho^{\mathsf T}k = -\kappa\rho_n$, $\tau\times k = -\kappa$) agrees with ours
    after the sign change $F = \operatorname{diag}(1,1,-1,1)$. Its $G$ does not: it drops the rotation
    $T(\theta)$ — gravity would then turn with the frame.
    """, slide="subslide"),
    code(r"""
    rho_n_in, rho_k, rho_x_k, tau_x_k = -c.rho_n, -c.kappa * c.rho_n, -c.kappa * c.rho_t, -c.kappa
    th_d, s_d = c.theta_d, c.s_d
    C_slide = c.m * sp.Matrix([
        [c.rho_t * s_d, c.rho_t * th_d + rho_x_k * s_d, rho_n_in * th_d - rho_k * s_d, 0],
        [-c.rho_t * th_d, 0, th_d + tau_x_k * s_d, 0],
        [-rho_n_in * th_d - s_d, -th_d - tau_x_k * s_d, 0, 0],
        [0, 0, 0, 0],
    ])
    F = sp.diag(1, 1, -1, 1)
    checks([(r"the slide's $C$ at $w = 0$ is right: $F\,C_{\mathrm{slide}}\,F = C|_{w=\dot w=0}$",
             (F * C_slide * F - C0).applyfunc(sp.simplify) == sp.zeros(4, 4))])
    """),
    code(r"""
    # Erratum 3: G = dU/dq needs T(theta). Evidence: finite differences of U = m g y^T r.
    x = np.array([0.8, 0.37 * curve.length, 0.0, 0.0])
    h = 1e-7
    U = lambda state: m * g * lecture.ball_position(state)[1]
    G_exact = [(U(x + h * e) - U(x - h * e)) / (2 * h) for e in np.eye(4)[:3]]
    point, T, T_prime = frame_geometry(x[0], x[1])
    n_in = -point.normal
    G_printed = m * g * np.array([Y @ point.rho, Y @ point.tangent, -(Y @ n_in)])     # w row in our sign
    G_right = m * g * np.array([Y @ T_prime @ point.rho, Y @ T @ point.tangent, Y @ T @ point.normal])
    display(erratum(3, "gravity vector on the w = 0 page",
                    r"G = mg\,\bigl((0,1)\rho,\ (0,1)\tau,\ (0,1)n,\ 0\bigr)^{\mathsf T}",
                    r"G = mg\,\bigl(y^{\mathsf T}T'(\theta)\rho,\ y^{\mathsf T}T(\theta)\tau,"
                    r"\ y^{\mathsf T}T(\theta)n,\ 0\bigr)^{\mathsf T}",
                    [(f"dU/d{name} at theta = {x[0]}", a, b, e) for name, a, b, e in
                     zip(("theta", "s", "w"), G_printed, G_right, G_exact)],
                    note="The same rotation is missing from G on the (theta, phi) page (Part 5)."))
    assert np.allclose(G_right, G_exact, rtol=1e-6) and not np.allclose(G_printed, G_exact, rtol=1e-2)
    """, slide="subslide"),
    md(r"""
    ### The sliding disk, row by row

    Dividing the $\theta$ and $s$ rows by $m$, with $n$ the slide's inward normal:

    $$\Bigl(\|\rho\|^2 + \tfrac{J_f + J_b}{m}\Bigr)\ddot\theta + \rho^{\mathsf T}n\,\ddot s + \tfrac{J_b}{m}\ddot\psi
    + 2\rho^{\mathsf T}\tau\,\dot\theta\dot s + (\rho\times k)\,\dot s^2 + g\,y^{\mathsf T}T'\rho = \tfrac{u}{m}$$

    $$\rho^{\mathsf T}n\,\ddot\theta + \ddot s - \rho^{\mathsf T}\tau\,\dot\theta^2 + g\,y^{\mathsf T}T\tau = 0,
    \qquad J_b(\ddot\theta + \ddot\psi) = 0 .$$

    The slide's version differs in three places. The evidence plugs the exact accelerations of the
    library's constrained model into each form:
    """, slide="subslide"),
    code(r"""
    rows = []
    for _ in range(3):
        x, v, u = random_state()
        acc, forces = lecture.constrained_dynamics(x, v, u, constraints=("contact",))
        point, T, T_prime = frame_geometry(x[0], x[1])
        rho, tau = point.rho, point.tangent
        rho_n_in = -point.rho_dot_normal
        th_d, s_d, th_dd, s_dd, psi_dd = v[0], v[1], acc[0], acc[1], acc[3]
        I = rho @ rho + (params.frame_inertia + J_b) / m
        rho_x_k = -point.curvature * point.rho_dot_tangent
        gravity_1 = g * Y @ T_prime @ rho
        row1_right = (I * th_dd + rho_n_in * s_dd + J_b / m * psi_dd + 2 * rho @ tau * th_d * s_d
                      + rho_x_k * s_d**2 + gravity_1 - u / m)
        row1_printed = (I * th_dd + rho_n_in * s_dd + J_b * psi_dd + rho @ tau * th_d**2 + rho @ tau * th_d * s_d
                        + rho_x_k * s_d**2 + gravity_1 - u / m)
        rest_2 = rho_n_in * th_dd - rho @ tau * th_d**2 + g * Y @ T @ tau
        rows.append(("theta row: residual (m/s^2 m)", row1_printed, row1_right, 0.0))
        rows.append(("s row: residual (m/s^2)", rest_2 + m * s_dd, rest_2 + s_dd, 0.0))
        assert abs(row1_right) < 1e-9 and abs(rest_2 + s_dd) < 1e-9
        assert abs(row1_printed) > 1e-6 and abs(rest_2 + m * s_dd) > 1e-6
    display(erratum("5a", "equations of the sliding disk",
                    r"\ldots + \rho^{\mathsf T}n\,\ddot s + J_d\ddot\psi + \rho^{\mathsf T}\tau\,\dot\theta^2 + \rho^{\mathsf T}\tau\,\dot\theta\dot s"
                    r" + \ldots = u/m, \qquad \rho^{\mathsf T}n\,\ddot\theta + m\,\ddot s - \ldots = 0",
                    r"\ldots + \rho^{\mathsf T}n\,\ddot s + \tfrac{J_b}{m}\ddot\psi + 2\rho^{\mathsf T}\tau\,\dot\theta\dot s"
                    r" + \ldots = u/m, \qquad \rho^{\mathsf T}n\,\ddot\theta + \ddot s - \ldots = 0",
                    rows, columns=("quantity, at three random states", "slide's form", "corrected form", "exact"),
                    note="The printed rows mix normalisations (J_d and m where the row was divided by m) and write "
                         "one of the two Coriolis terms as theta_dot squared."))
    """, slide="subslide"),
    md(r"""
    ### The slide's normal force

    The slide prints $F_n = m\bigl(-\rho^{\mathsf T}\tau\ddot\theta - \rho^{\mathsf T}n\,\ddot\theta^2 - \tau\times k\,\dot s^2
    - 2\dot s\dot\theta + g\,(0,1)^{\mathsf T}n\bigr)$. Besides the missing rotation, $\ddot\theta^2$ should be
    $\dot\theta^2$, and with the slide's inward $n$ the expression is $-F_n$: **negative** for a ball
    resting on the frame. Only the outward orientation fits the condition $F_n > 0$.
    """, slide="subslide"),
    code(r"""
    rows = []
    states = [(np.array([0.0, 0.0, 0.0, 0.0]), np.zeros(4), 0.0)] + [random_state() for _ in range(2)]
    for x, v, u in states:
        acc, forces = lecture.constrained_dynamics(x, v, u, constraints=("contact",))
        point, T, T_prime = frame_geometry(x[0], x[1])
        rho, tau, n_out = point.rho, point.tangent, point.normal
        n_in = -n_out
        tau_x_k = -point.curvature
        th_d, s_d, th_dd = v[0], v[1], acc[0]
        printed = m * (-rho @ tau * th_dd - rho @ n_in * th_dd**2 - tau_x_k * s_d**2 - 2 * s_d * th_d + g * Y @ n_in)
        inward = m * (-rho @ tau * th_dd - rho @ n_in * th_d**2 - tau_x_k * s_d**2 - 2 * s_d * th_d + g * Y @ T @ n_in)
        right = m * (rho @ tau * th_dd + point.rho_cross_tangent * th_d**2 + 2 * th_d * s_d
                     - point.curvature * s_d**2 + g * Y @ T @ n_out)
        label = "at rest on the waist" if not np.any(v) else "random state"
        rows.append((f"F_n (N), {label}", printed, f"{right:.6g} (inward n gives {inward:.6g})", forces["F_n"]))
        assert np.isclose(right, forces["F_n"], rtol=1e-8) and np.isclose(inward, -forces["F_n"], rtol=1e-8)
    display(erratum(2, "normal force (and erratum 5b: theta double dot squared)",
                    r"F_n = m\bigl(-\rho^{\mathsf T}\tau\ddot\theta - \rho^{\mathsf T}n_{\mathrm{in}}\ddot\theta^2"
                    r" - \tau\times k\,\dot s^2 - 2\dot s\dot\theta + g\,(0,1)^{\mathsf T}n_{\mathrm{in}}\bigr)",
                    r"F_n = m\bigl(\rho^{\mathsf T}\tau\,\ddot\theta + (\rho\times\tau)\,\dot\theta^2 + 2\dot\theta\dot s"
                    r" - \kappa\dot s^2 + g\,y^{\mathsf T}T(\theta)\,n_{\mathrm{out}}\bigr)",
                    rows, note=f"At rest the exact value is m g = {m * g:.6g} N: the frame carries the ball's weight. "
                               "A negative exact value means that in this state the ball would lift off; the formulas "
                               "must agree all the same."))
    """, slide="subslide"),
    md(r"""
    ### An approximation on the slides

    The slides also replace $\ddot\theta$ by $u/J_p$, as if the frame were so heavy that the ball did not
    affect it. That is an **approximation**, not a formula: gravity on the ball and the coupling terms
    still act on the frame. How good is it here?
    """, slide="subslide"),
    code(r"""
    rows = []
    for theta, phi, theta_d, phi_d, u in [(0.0, 0.0, 0.0, 0.0, 0.02), (0.2, 0.5, 1.0, 2.0, 0.0),
                                          (-0.4, 1.2, -1.0, 1.5, 0.05)]:
        exact = robot.contact_forces((theta, phi), (theta_d, phi_d), u)
        approx = robot.contact_forces_approx((theta, phi), (theta_d, phi_d), u)
        rows.append(f"| {theta}, {phi}, {theta_d}, {phi_d}, {u} | {exact[0]:.5f} | {approx[0]:.5f} | "
                    f"{exact[1]:.5f} | {approx[1]:.5f} |")
    display(Markdown("| $\\theta, \\phi, \\dot\\theta, \\dot\\phi, u$ | $F_n$ exact (N) | $F_n$ with $\\ddot\\theta \\approx u/J_f$ "
                     "| $F_t$ exact (N) | $F_t$ approx. |\n| --- | --- | --- | --- | --- |\n" + "\n".join(rows)))
    """),
    md(r"""
    ## No slip: a holonomic constraint

    The contact point sits at $\rho - R\,n$, between the centre and the edge. Relative to the frame the centre moves
    with $\dot s\,\tau$ and the ball turns with $\dot\psi$, so the contact point of the ball moves with

    $$v_c = \dot s\,\tau + \dot\psi\,J(-R\,n) = (\dot s + R\dot\psi)\,\tau .$$

    Rolling without slipping means $v_c = 0$: $\dot\psi = -\dot s/R$. This integrates to

    $$\psi = -\frac{s}{R} + \mathrm{const},$$

    a relation between coordinates, not only velocities: the constraint is **holonomic**. ($R$ is the
    rolling radius of Part 2; the slides write $R_{\mathrm{ball}}$.)
    """, slide="slide"),
    code(r"""
    tau_s = sp.Matrix([sp.cos(c.zeta), sp.sin(c.zeta)])
    n_s = sp.Matrix([[0, -1], [1, 0]]) * tau_s
    v_contact = c.s_d * tau_s + c.psi_d * sp.Matrix([[0, -1], [1, 0]]) * (-c.R * n_s)
    rolling_condition = (v_contact - (c.s_d + c.R * c.psi_d) * tau_s).applyfunc(sp.simplify)
    checks([(r"$v_c = (\dot s + R\dot\psi)\,\tau$", rolling_condition == sp.zeros(2, 1))])
    """),
    md(r"""
    ### Lagrange equations of the first kind, both constraints

    Contact and no slip together, $A = \begin{pmatrix}0 & 0 & 1 & 0\\ 0 & 1/R & 0 & 1\end{pmatrix}$, give two
    multipliers: $\lambda_1 = F_n$ and $\lambda_2 = R\,F_t$, the torque of the friction force $F_t$
    (along $\tau$, towards increasing $s$) about the ball's centre. The $s$ and $\psi$ rows read

    $$m\bigl(\rho^{\mathsf T}n_{\mathrm{in}}\ddot\theta + \ddot s - \tau^{\mathsf T}\rho\,\dot\theta^2 + g\,y^{\mathsf T}T\tau\bigr) = F_t,
    \qquad J_b(\ddot\theta + \ddot\psi) = R\,F_t .$$

    The slide writes these with "$F_t$" for the multiplier $R F_t$ (a torque); the same symbol then
    means the force in the next formula. Its first row repeats the $J_d\ddot\psi$ of erratum 5a, where
    the row divided by $m$ needs $\tfrac{J_b}{m}\ddot\psi$. The library solves the whole system
    (`LectureModel.constrained_dynamics`); it must agree with the 2-DOF rolling model of the robot:
    """, slide="slide"),
    code(r"""
    x, v, u = random_state()
    x[3], v[3] = -x[1] / R, -v[1] / R                        # on the no-slip manifold
    acc, forces = lecture.constrained_dynamics(x, v, u)
    phi = curve.phi_from_s(x[1])
    point = curve.at_phi(phi)
    phi_d = v[1] / point.s_phi
    theta_dd, phi_dd = robot.forward_dynamics((x[0], phi), (v[0], phi_d), u)
    F_n, F_t = robot.contact_forces((x[0], phi), (v[0], phi_d), u)
    checks([
        ("the accelerations keep both constraints", np.isclose(acc[2], 0) and np.isclose(acc[1] / R + acc[3], 0)),
        ("theta_dd: 4-DOF with multipliers = 2-DOF rolling model", np.isclose(acc[0], theta_dd, rtol=1e-8)),
        ("s_dd = s_phi phi_dd + s_phiphi phi_d^2", np.isclose(acc[1], point.s_phi * phi_dd + point.s_phiphi * phi_d**2,
                                                                rtol=1e-8)),
        (f"F_n = {forces['F_n']:.5g} N from both models", np.isclose(forces["F_n"], F_n, rtol=1e-8)),
        (f"F_t = {forces['F_t']:.5g} N from both models", np.isclose(forces["F_t"], F_t, rtol=1e-8)),
    ])
    """),
    md(r"""
    ### The tangential force

    Eliminating $\ddot s$ (with $\ddot\psi = -\ddot s/R$) from the two rows leaves $F_t$ in terms of the
    frame's motion:
    """, slide="subslide"),
    code(r"""
    F_t_sym, s_dd = sp.symbols("F_t s_dd")
    theta_dd = qdd[0]
    row_s = c.m * (-c.rho_n * theta_dd + s_dd - c.rho_t * c.theta_d**2 + c.g * sp.sin(c.theta + c.zeta)) - F_t_sym
    row_psi = c.J_b * (theta_dd - s_dd / c.R) - c.R * F_t_sym
    solution = sp.solve([row_s, row_psi], [s_dd, F_t_sym], dict=True)[0]
    F_t_formula = (c.J_b * c.m * ((-c.rho_n + c.R) * theta_dd - c.rho_t * c.theta_d**2 + c.g * sp.sin(c.theta + c.zeta))
                   / (c.J_b + c.m * c.R**2))
    display(Math(r"F_t = " + tex(sp.factor(solution[F_t_sym]))))
    checks([(r"$F_t = \frac{J_b m}{J_b + mR^2}\bigl((\rho\times\tau + R)\ddot\theta - \tau^{\mathsf T}\rho\,\dot\theta^2"
             r" + g\,y^{\mathsf T}T\tau\bigr)$", sp.simplify(solution[F_t_sym] - F_t_formula) == 0)])
    """),
    code(r"""
    # Erratum 4: the denominator. Evidence against the multiplier of the no-slip constraint.
    rows = []
    for _ in range(3):
        x, v, u = random_state()
        x[3], v[3] = -x[1] / R, -v[1] / R
        acc, forces = lecture.constrained_dynamics(x, v, u)
        point, T, T_prime = frame_geometry(x[0], x[1])
        bracket = ((point.rho_cross_tangent + R) * acc[0] - point.rho_dot_tangent * v[0]**2
                   + g * Y @ T @ point.tangent)
        printed, right = J_b * m * bracket / (1 + m * R), J_b * m * bracket / (J_b + m * R**2)
        rows.append(("F_t (N), random state", printed, right, forces["F_t"]))
        assert np.isclose(right, forces["F_t"], rtol=1e-8) and abs(printed - forces["F_t"]) > 0.5 * abs(forces["F_t"])
    display(erratum(4, "tangential force",
                    r"F_t = \frac{J_d\,m}{1 + mR}\bigl((\rho^{\mathsf T}n + R_{\mathrm{ball}})\ddot\theta"
                    r" - \tau^{\mathsf T}\rho\,\dot\theta^2 + g\,(0,1)T\tau\bigr)",
                    r"F_t = \frac{J_b\,m}{J_b + mR^2}\bigl((\rho\times\tau + R)\ddot\theta"
                    r" - \tau^{\mathsf T}\rho\,\dot\theta^2 + g\,y^{\mathsf T}T\tau\bigr)",
                    rows, note="1 + m R adds a number to a mass times a length: it is not even dimensionally "
                               "consistent. R is the rolling radius."))
    """, slide="subslide"),
    md(r"""
    ## Rolling of a disk on a rotating curve

    Substituting $w = 0$ and $\psi = -s/R$ leaves two degrees of freedom, $(\theta, s)$. The library
    derives this model from its own Lagrangian (`symbolic.rolling_model(coordinate="s")`); the
    slide's two equations, divided by $m$, agree with it:

    $$\Bigl(\|\rho\|^2 + \tfrac{J_f}{m} + \tfrac{J_b}{m}\Bigr)\ddot\theta + \Bigl(\rho\times\tau - \tfrac{J_b}{mR}\Bigr)\ddot s
    + 2\tau^{\mathsf T}\rho\,\dot s\dot\theta + (\rho\times k)\,\dot s^2 + g\,y^{\mathsf T}T'\rho = \tfrac{u}{m}$$

    $$\Bigl(\rho\times\tau - \tfrac{J_b}{mR}\Bigr)\ddot\theta + \Bigl(1 + \tfrac{J_b}{mR^2}\Bigr)\ddot s
    - \tau^{\mathsf T}\rho\,\dot\theta^2 + g\,y^{\mathsf T}T\tau = 0$$
    """, slide="slide"),
    code(r"""
    rolling = symbolic.rolling_model(coordinate="s")
    r = rolling.symbols
    equations, (theta_dd, s_dd) = rolling.equations()
    rho_x_tau, rho_x_k = -r.rho_n, -r.kappa * r.rho_t
    slide_rows = sp.Matrix([
        (r.rho_t**2 + r.rho_n**2 + r.J_f / r.m + r.J_b / r.m) * theta_dd + (rho_x_tau - r.J_b / (r.m * r.R)) * s_dd
        + 2 * r.rho_t * r.s_d * r.theta_d + rho_x_k * r.s_d**2 + r.g * (r.rho_t * sp.cos(r.theta + r.zeta)
                                                                    - r.rho_n * sp.sin(r.theta + r.zeta)),
        (rho_x_tau - r.J_b / (r.m * r.R)) * theta_dd + (1 + r.J_b / (r.m * r.R**2)) * s_dd - r.rho_t * r.theta_d**2
        + r.g * sp.sin(r.theta + r.zeta),
    ])
    display(Math(r"M = " + tex(rolling.M)), tex_entries("C", rolling.C, collect=(r.theta_d, r.s_d)),
            Math(r"G = " + tex(rolling.G)))
    checks([(r"the slide's rolling equations (times $m$) are the Lagrange equations in $(\theta, s)$",
             (r.m * slide_rows - equations).applyfunc(lambda e: sp.simplify(sp.expand_trig(e))) == sp.zeros(2, 1))])
    """),
    md(r"""
    ## When does the ball really roll?

    The model holds only while the contact can supply the forces it needs:

    $$F_n > 0 \quad\text{(the frame pushes; otherwise the ball lifts off)},\qquad
    |F_t| < \mu_{\mathrm{eff}}\,F_n \quad\text{(friction suffices; otherwise it slips)}.$$

    **Two edges.** The ball touches each plate's edge, and each contact pushes along the radius towards
    the ball's centre, tilted out of the plane of motion. In the plane only the component
    $N_i\,R/R_b$ survives; the sideways parts cancel. Friction, however, is limited by the full
    contact forces: $|F_t| \le \mu(N_1 + N_2) = \mu\frac{R_b}{R}F_n$, so

    $$\mu_{\mathrm{eff}} = \mu\,\frac{R_b}{R} .$$
    """, slide="slide"),
    code(r"""
    fig, ax = plt.subplots(figsize=(5.5, 5.0))
    draw_two_edge_contact(ax, params, forces=True)
    ax.set_title("contact forces at the two edges (ball at rest)", fontsize="medium")
    plt.show()
    mu, mu_eff = params.friction_coefficient, params.effective_friction
    checks([(f"mu_eff = mu R_b / R = {mu:g} x {params.ball_radius / R:.4f} = {mu_eff:.4f}",
             np.isclose(mu_eff, mu * params.ball_radius / R))])
    """, slide="subslide"),
    md(r"""
    ### A torque that breaks the rolling

    A gentle open-loop torque $u(t) = 0.02\sin(2\pi t)\,\mathrm{N\,m}$, ball at rest on the top of the
    waist. The simulator stops at the first violation of either condition and says which one:
    """, slide="subslide"),
    code(r"""
    run = be.simulate(robot, lambda t, x: 0.02 * np.sin(2 * np.pi * t), (0.0, 0.0, 0.0, 0.0), 2.0,
                      t_eval=np.linspace(0.0, 2.0, 2001))
    print(run.status, "-", run.message)
    usage = robot.friction_usage(run.F_n, run.F_t)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    axes[0].plot(run.t, run.torque * 1e3, label=r"$u(t)$")
    axes[0].set(xlabel="time (s)", ylabel="torque u (mN m)", title="input")
    axes[0].legend()
    axes[1].plot(run.t, run.F_n / (m * g), label=r"$F_n / (m g)$")
    axes[1].axhline(0.0, color=OKABE_ITO["vermillion"], linestyle=":", label="contact lost below")
    axes[1].set(xlabel="time (s)", ylabel="ratio", title="normal force")
    axes[1].legend()
    axes[2].plot(run.t, usage, color=OKABE_ITO["green"], label=r"$|F_t| / (\mu_{\mathrm{eff}} F_n)$")
    axes[2].axhline(1.0, color=OKABE_ITO["vermillion"], linestyle=":", label="slip above")
    axes[2].set(xlabel="time (s)", ylabel="ratio", title="friction used")
    axes[2].legend()
    for ax in axes:
        if run.event_time is not None:
            ax.axvline(run.event_time, color="0.4", linestyle="--", linewidth=1)
    plt.show()
    assert run.status == "slip"
    """),
    md(r"""
    The ball slips within half a second: the frame's acceleration asks for more tangential force than
    friction provides. Rolling is a *constraint the controller must respect*, not something the rig
    guarantees — the planner of Part 5 builds these inequalities into the motion.

    ## Next

    Part 5 (`05_motion_planning.ipynb`) rewrites the rolling model in coordinates the rig can measure
    and plans a periodic rolling motion.
    """, slide="slide"),
]


# =================================================================================================
# 05 motion planning
# =================================================================================================
PLANNING = [
    md(r"""
    # Lecture 7 · Motion control of the butterfly robot
    ## Part 5 — Motion planning

    * a coordinate the rig can measure: $\phi$ instead of $s$;
    * the servo constraint $\theta = \Theta(\phi)$ and the motion generator
      $\alpha\ddot\phi + \beta\dot\phi^2 + \gamma = 0$;
    * why $\alpha$ must not vanish, and why the obvious choice $\gamma \equiv 0$ is a poor one;
    * the phase plane, its forbidden regions, and a periodic one-directional rolling;
    * an interactive planner, and an animation of the planned motion.
    """, slide="slide"),
    setup("""
    from types import SimpleNamespace

    import ipywidgets as widgets
    from butterfly_edu import symbolic
    from butterfly_edu.planning import (NoPeriodicOrbitError, nearly_level_constraint, periodic_orbit,
                                        sinusoidal_constraint, tangent_angle)
    from lecture_tools import ServoExplorer

    curve = robot.curve
    m, g, R, J_b = params.mass, params.gravity, params.rolling_radius, params.ball_inertia
    m_e = m + J_b / R**2                     # the ball's effective mass when it rolls
    """),
    md(r"""
    ## A coordinate we can measure

    The rolling model of Part 4 lives in $(\theta, s)$, but nobody measures $s$: the camera gives the
    ball's centre, the encoder $\theta$, and together they give the polar angle $\phi$ of the centre in
    the frame (Part 1). Along the curve $s$ is a function of $\phi$, so reparametrize,

    $$s = s(\phi),\qquad \dot s = s_\phi\,\dot\phi,\qquad \ddot s = s_\phi\,\ddot\phi + s_{\phi\phi}\,\dot\phi^2,$$

    and use $q = (\theta, \phi)$:

    $$M(q)\,\ddot q + C(q, \dot q)\,\dot q + G(q) = \begin{pmatrix} u \\ 0 \end{pmatrix}.$$

    The second row has no input: the ball cannot be pushed directly, only through the frame.
    """, slide="slide"),
    code(r"""
    rolling = symbolic.rolling_model()                 # (theta, phi), from its own Lagrangian
    c = rolling.symbols
    display(Math(r"M = " + tex(rolling.M)), tex_entries("C", rolling.C, collect=(c.theta_d, c.phi_d)),
            Math(r"G = " + tex(rolling.G)))
    """),
    md(r"""
    The slide's $M$ and $C$ are right, with $\rho\times\tau = -\rho_n$ and $\rho\times\kappa = -\kappa\rho_t$
    for the slide's curvature vector $\kappa$ (the slide now calls the inertias $J_{\mathrm{disk}}$ and
    $J_{\mathrm{ball}}$: they are $J_f$ and $J_b$, the $J_p$ and $J_d$ of the earlier pages); its $G = mg\,\bigl((0,1)^{\mathsf T}\rho,\ (0,1)^{\mathsf T}\tau\,s_\phi\bigr)$
    drops the rotation again (erratum 3):
    """, slide="subslide"),
    code(r"""
    h = -c.rho_n - c.J_b / (c.m * c.R)                      # rho x tau - J_ball / (m R)
    e = 1 + c.J_b / (c.m * c.R**2)
    M_slide = c.m * sp.Matrix([[c.rho_t**2 + c.rho_n**2 + c.J_f / c.m + c.J_b / c.m, h * c.s_phi],
                               [h * c.s_phi, e * c.s_phi**2]])
    C_slide = c.m * sp.Matrix([
        [c.s_phi * c.rho_t * c.phi_d,
         c.s_phi * c.rho_t * c.theta_d + (-c.s_phi**2 * c.kappa * c.rho_t + h * c.s_phiphi) * c.phi_d],
        [-c.s_phi * c.rho_t * c.theta_d, e * c.s_phi * c.s_phiphi * c.phi_d],
    ])
    checks([(r"slide's $M(\theta, \phi)$ = derived $M$", (M_slide - rolling.M).applyfunc(sp.simplify) == sp.zeros(2, 2)),
            (r"slide's $C(\theta, \phi)$ = derived $C$", (C_slide - rolling.C).applyfunc(sp.simplify) == sp.zeros(2, 2))])

    q0 = np.array([0.8, 0.4])
    step = 1e-7
    G_exact = [(robot.potential_energy(q0 + step * e_i) - robot.potential_energy(q0 - step * e_i)) / (2 * step)
               for e_i in np.eye(2)]
    point = curve.at_phi(q0[1])
    Y = np.array([0.0, 1.0])
    display(erratum(3, "gravity vector in (theta, phi)",
                    r"G = mg\,\bigl((0,1)^{\mathsf T}\rho,\ (0,1)^{\mathsf T}\tau\,s_\phi\bigr)^{\mathsf T}",
                    r"G = mg\,\bigl(y^{\mathsf T}T'(\theta)\rho,\ y^{\mathsf T}T(\theta)\tau\,s_\phi\bigr)^{\mathsf T}",
                    [(f"dU/d{name} at theta = {q0[0]:g}, phi = {q0[1]:g}", slide, right, exact)
                     for name, slide, right, exact in
                     zip(("theta", "phi"), m * g * np.array([Y @ point.rho, Y @ point.tangent * point.s_phi]),
                         robot.G(q0), G_exact)]))
    assert np.allclose(robot.G(q0), G_exact, rtol=1e-6)
    """),
    code(r"""
    # Numbers: the sympy model with the robot's curve data against the library's ButterflyRobot
    numbers = {c.m: m, c.J_b: J_b, c.J_f: params.frame_inertia, c.R: R, c.g: g}
    arguments = (c.theta, c.theta_d, c.phi_d, c.rho_t, c.rho_n, c.zeta, c.kappa, c.s_phi, c.s_phiphi)
    M_f, C_f, G_f = (sp.lambdify(arguments, X.subs(numbers), "numpy") for X in (rolling.M, rolling.C, rolling.G))
    rng = np.random.default_rng(5)
    results = []
    for _ in range(5):
        q_r, dq_r = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        p_r = curve.at_phi(q_r[1])
        values = (q_r[0], dq_r[0], dq_r[1], float(p_r.rho_dot_tangent), float(p_r.rho_dot_normal),
                  float(tangent_angle(curve, q_r[1])), float(p_r.curvature), float(p_r.s_phi), float(p_r.s_phiphi))
        results.append(np.allclose(M_f(*values), robot.M(q_r), rtol=1e-10)
                       and np.allclose(C_f(*values), robot.C(q_r, dq_r), rtol=1e-10, atol=1e-18)
                       and np.allclose(np.ravel(G_f(*values)), robot.G(q_r), rtol=1e-10))
    checks([("M, C, G: sympy = ButterflyRobot at 5 random states", all(results))])
    """),
    md(r"""
    ## Servo constraint and motion generator

    Let the controller enforce a relation between the frame and the ball,

    $$\theta = \Theta(\phi)\quad\Longrightarrow\quad \dot\theta = \Theta'\dot\phi,\qquad
    \ddot\theta = \Theta'\ddot\phi + \Theta''\dot\phi^2 .$$

    Substituted into the **unactuated** second row, it leaves one equation for the ball alone, the
    *motion generator*

    $$\alpha(\phi)\,\ddot\phi + \beta(\phi)\,\dot\phi^2 + \gamma(\phi) = 0 .$$

    The first row then says which torque $u$ keeps the constraint.
    """, slide="slide"),
    code(r"""
    Theta_0, Theta_1, Theta_2 = sp.symbols("Theta_0 Theta_1 Theta_2", real=True)
    equations, (theta_dd, phi_dd) = rolling.equations()
    along = {c.theta: Theta_0, c.theta_d: Theta_1 * c.phi_d, theta_dd: Theta_1 * phi_dd + Theta_2 * c.phi_d**2}
    row = sp.expand(equations[1].subs(along))
    alpha = row.coeff(phi_dd)
    beta = sp.expand(row - alpha * phi_dd).coeff(c.phi_d, 2)
    gamma = sp.simplify(row - alpha * phi_dd - beta * c.phi_d**2)
    display(Math(r"\alpha = " + tex(sp.factor(alpha))), Math(r"\beta = " + tex(sp.factor(beta))),
            Math(r"\gamma = " + tex(gamma)))
    alpha_slide = c.m * c.s_phi * (h * Theta_1 + e * c.s_phi)
    beta_slide = c.m * c.s_phi * (h * Theta_2 - c.rho_t * Theta_1**2 + e * c.s_phiphi)
    gamma_slide = c.m * c.s_phi * c.g * sp.sin(Theta_0 + c.zeta)         # (0,1) T(Theta) tau
    pairs = ((alpha, alpha_slide), (beta, beta_slide), (gamma, gamma_slide))
    checks([(r"the slide's $\alpha$, $\beta$ and $\gamma$ are right", all(sp.simplify(a - b) == 0 for a, b in pairs))])
    """),
    code(r"""
    # ... and the library's numbers, for a sample constraint Theta = phi + 0.1 sin 2 phi
    abg = sp.lambdify((Theta_0, Theta_1, Theta_2, c.rho_t, c.rho_n, c.zeta, c.s_phi, c.s_phiphi),
                      [X.subs(numbers) for X in (alpha, beta, gamma)], "numpy")
    vhc = sinusoidal_constraint(0.1)
    phi = np.linspace(0.0, np.pi, 25)
    p_g = curve.at_phi(phi)
    ours = abg(*vhc.derivatives(phi), p_g.rho_dot_tangent, p_g.rho_dot_normal, tangent_angle(curve, phi),
               p_g.s_phi, p_g.s_phiphi)
    checks([("alpha, beta, gamma: sympy = robot.alpha_beta_gamma",
             all(np.allclose(a, b, rtol=1e-10, atol=1e-12 * np.abs(b).max())
             for a, b in zip(ours, robot.alpha_beta_gamma(vhc, phi))))])
    """),
    md(r"""
    ## How to choose $\Theta$?

    Solved for the acceleration, the generator is $\ddot\phi = -(\beta\dot\phi^2 + \gamma)/\alpha$. The
    **Picard–Lindelöf theorem** gives unique solutions when the right-hand side is continuous and
    locally Lipschitz: $\alpha, \beta, \gamma$ continuous and

    $$\alpha(\phi) = m s_\phi\Bigl(\bigl(\rho\times\tau - \tfrac{J_b}{mR}\bigr)\Theta' + \bigl(1 + \tfrac{J_b}{mR^2}\bigr)s_\phi\Bigr) \ne 0
    \quad\text{for all }\phi .$$

    Where $\alpha$ passes through zero, $\ddot\phi$ grows without bound: no motion crosses such a point.

    ### Why not $\gamma \equiv 0$?

    $\gamma = m g\,s_\phi\,y^{\mathsf T}T(\Theta)\,\tau = m g\,s_\phi\sin(\Theta + \zeta)$, with $\zeta(\phi)$ the
    angle of the tangent in the frame. It vanishes identically for

    $$\Theta(\phi) = -\zeta(\phi):$$

    the frame turns so that the tangent under the ball, $T(\Theta)\tau$, is always **horizontal**. The ball
    then rolls on a level floor; gravity does no work along the motion, and any speed is kept. With
    $\zeta' = -\kappa s_\phi$ (Frenet), $\Theta' = \kappa s_\phi$ and $\Theta'' = \kappa' s_\phi^2 + \kappa s_{\phi\phi}$.
    """, slide="slide"),
    code(r"""
    def level_tangent_constraint(robot):
        # Theta = -zeta(phi): the contact tangent stays horizontal in the world
        curve = robot.curve

        def theta(phi):
            return -tangent_angle(curve, phi)

        def theta_1(phi):
            point = curve.at_phi(phi)
            return point.curvature * point.s_phi

        def theta_2(phi):
            point = curve.at_phi(phi)
            return point.curvature_ds * point.s_phi**2 + point.curvature * point.s_phiphi

        # check=True compares Theta' and Theta'' with finite differences of the function below
        return be.ServoConstraint.from_callables(theta, theta_1, theta_2, name="Theta = -zeta", check=True)

    level = level_tangent_constraint(robot)
    phi = np.linspace(0.0, 2 * np.pi, 1441)
    alpha_0, beta_0, gamma_0 = robot.alpha_beta_gamma(level, phi)
    Theta = level(phi)
    tangent_world = np.array([np.cos(Theta + tangent_angle(curve, phi)), np.sin(Theta + tangent_angle(curve, phi))])
    library_level = nearly_level_constraint(robot, 0.0)
    checks([
        (r"$\gamma \equiv 0$ along $\Theta = -\zeta$ (largest value "
         f"{np.abs(gamma_0).max():.1e} N m)", np.abs(gamma_0).max() < 1e-15),
        (r"the contact tangent $T(\Theta)\tau$ is horizontal", np.allclose(tangent_world[1], 0.0)),
        ("it is the library's nearly level constraint with c = 0",
         all(np.allclose(a, b) for a, b in zip(level.derivatives(phi), library_level.derivatives(phi)))),
    ])
    """, slide="subslide"),
    md(r"""
    With $\Theta' = \kappa s_\phi$ the first coefficient becomes

    $$\alpha = s_\phi^2\bigl(m_e - \kappa\,(m\rho_n + J_b/R)\bigr),\qquad m_e = m + J_b/R^2,$$

    so $\alpha$ vanishes wherever the curvature of $\rho$ reaches
    $\kappa^*(\phi) = m_e / (m\rho_n + J_b/R)$. On the convex lobes $\kappa > 0$: it depends on the
    numbers. The slides state that $\alpha$ does vanish. Compute it, for the rig's ball on **two plates**
    and for a ball of the same size rolling on a **single edge** ($r_f = 0$, so $R = R_b$, as the slides'
    $R_{\mathrm{ball}}$ suggests):
    """, slide="subslide"),
    code(r"""
    single = be.ButterflyRobot(params.replace(rail_half_gap=0.0))
    cases = {"rig: two plates": robot, "single edge, R = R_b": single}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    summary = []
    for (label, rob), colour in zip(cases.items(), (OKABE_ITO["blue"], OKABE_ITO["vermillion"])):
        vhc_0 = level_tangent_constraint(rob)
        a_0 = rob.alpha_beta_gamma(vhc_0, phi)[0]
        pt = rob.curve.at_phi(phi)
        p_ = rob.params
        kappa_star = (p_.mass + p_.ball_inertia / p_.rolling_radius**2) / (
            p_.mass * pt.rho_dot_normal + p_.ball_inertia / p_.rolling_radius)
        zeros = rob.reduced_dynamics(vhc_0).alpha_zeros()
        assert np.allclose(a_0, pt.s_phi**2 * (p_.mass + p_.ball_inertia / p_.rolling_radius**2
                                               - pt.curvature * (p_.mass * pt.rho_dot_normal
                                                                 + p_.ball_inertia / p_.rolling_radius)))
        axes[0].plot(phi, pt.curvature, color=colour, label=rf"$\kappa$, {label}")
        axes[0].plot(phi, kappa_star, color=colour, linestyle="--", label=rf"$\kappa^*$, {label}")
        axes[1].plot(phi, a_0 / np.abs(a_0).max(), color=colour, label=label)
        axes[1].plot(zeros, np.zeros_like(zeros), linestyle="none", marker="o", markerfacecolor="none",
                     markeredgecolor=colour, markersize=9, markeredgewidth=2)
        spin = p_.ball_inertia / (p_.mass * p_.rolling_radius**2)
        summary.append(f"| {label} | {p_.rolling_radius * 1e3:.2f} mm | {spin:.2f} | {a_0.min() / a_0.max():.3f} | "
                       f"{', '.join(f'{z:.3f}' for z in zeros) or 'none'} |")
    axes[0].set(xlabel=r"$\phi$ (rad)", ylabel="curvature (1/m)", ylim=(-30, 30),
                title=r"$\alpha = 0$ where $\kappa$ reaches $\kappa^*$")
    axes[0].legend(fontsize="x-small", ncols=2, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    axes[1].axhline(0.0, color="0.3", linewidth=0.8)
    axes[1].set(xlabel=r"$\phi$ (rad)", ylabel=r"$\alpha / \max|\alpha|$",
                title=r"$\alpha(\phi)$ along $\Theta = -\zeta$")
    axes[1].legend(fontsize="small")
    plt.show()
    display(Markdown("| ball | $R$ | $J_b/(mR^2)$ | $\\min\\alpha / \\max\\alpha$ | zeros of $\\alpha$ (rad) |\n"
                     "| --- | --- | --- | --- | --- |\n" + "\n".join(summary)))
    """, slide="subslide"),
    md(r"""
    * On a **single edge** the claim of the slides holds: $\alpha$ changes sign four times per turn, on
      the convex lobes, and the generator is singular there.
    * On the **rig's two plates** the ball's spin weighs more (larger $J_b/(mR^2)$, see the table):
      $\alpha$ stays positive, but drops to a fraction of its maximum.

    Even where it is regular, $\gamma \equiv 0$ is a poor plan. Gravity does no work along the motion, so
    the speed at one point fixes it everywhere, and the frame has to whirl the ball round the lobes at
    whatever speed it came with. The orbits it allows, at two speeds:
    """, slide="subslide"),
    code(r"""
    rows = []
    for speed in (1.0, 2.0):
        orbit_0 = periodic_orbit(robot, level, mean_speed=speed)
        mg_ratio = orbit_0.margins["min_normal_force_ratio"]
        kept = "yes" if mg_ratio > 0 else "**no: it lifts off**"
        rows.append(f"| {speed:g} rad/s | {mg_ratio:.3f} | {orbit_0.margins['max_friction_usage']:.3g} | "
                    f"{orbit_0.margins['max_torque'] * 1e3:.1f} mN m | {kept} |")
    display(Markdown("| mean speed | $\\min F_n/(mg)$ | $\\max \\lvert F_t\\rvert/(\\mu_{\\mathrm{eff}}F_n)$ | "
                     "$\\max \\lvert u\\rvert$ | contact kept? |\n"
                     "| --- | --- | --- | --- | --- |\n" + "\n".join(rows)))
    """),
    md(r"""
    ### Idea: choose $\gamma$ as a function of $\phi$

    Instead of cancelling gravity, let it act a little, in a pattern we choose. The constraint used on
    this rig in 2015 tilts the contact tangent slightly, by $\arctan(c\sin 2\phi)$ in the world:

    $$\Theta(\phi) = \arctan(c\sin 2\phi) - \zeta(\phi)
    \quad\Longrightarrow\quad \gamma(\phi) = m g\,s_\phi\,\sin\bigl(\arctan(c\sin 2\phi)\bigr)
    = m g\,s_\phi\,\frac{c\sin 2\phi}{\sqrt{1 + c^2\sin^2 2\phi}} .$$

    Gravity then slows the ball on one quarter of each half turn and speeds it up on the next. The
    constraint keeps the frame's symmetry, $\Theta(\phi + \pi) = \Theta(\phi) + \pi$, so the motion can repeat
    every half turn.
    """, slide="slide"),
    code(r"""
    C_PLAN = 0.03
    vhc = nearly_level_constraint(robot, C_PLAN)
    reduced = robot.reduced_dynamics(vhc)
    phi = np.linspace(0.0, np.pi, 721)
    alpha_c, beta_c, gamma_c = reduced.coefficients(phi)
    slope = C_PLAN * np.sin(2 * phi)
    vhc.check_symmetry()
    checks([
        (r"$\gamma = m g\,s_\phi\,c\sin 2\phi / \sqrt{1 + c^2\sin^2 2\phi}$",
         np.allclose(gamma_c, m * g * curve.at_phi(phi).s_phi * slope / np.sqrt(1 + slope**2), atol=1e-15)),
        (r"$\Theta(\phi + \pi) = \Theta(\phi) + \pi$", True),
        (rf"$\alpha > 0$ everywhere: $\min|\alpha|$ = {reduced.check_alpha():.3g} kg m²", reduced.check_alpha() > 0),
    ])
    ax = drawing.plot_alpha_beta_gamma(reduced, phi_range=(0.0, np.pi))
    ax.set_title(f"coefficients of the motion generator, {vhc.name}", fontsize="medium")
    plt.show()
    """, slide="subslide"),
    md(r"""
    ## The phase plane and its forbidden regions

    With $Y = \dot\phi^2$ the generator is linear, $\frac{dY}{d\phi} = -\frac{2}{\alpha}(\beta Y + \gamma)$, and has
    an integral of motion $I(\phi, \dot\phi)$: the phase curves are its level sets.

    The rolling conditions become conditions on the phase plane too. Along the constraint, $\theta$,
    $\dot\theta = \Theta'\dot\phi$ and $\ddot\theta = \Theta'\ddot\phi + \Theta''\dot\phi^2$ (with $\ddot\phi$ from the
    generator) are functions of $(\phi, \dot\phi)$, and so are the forces:

    $$F_n(\phi, \dot\phi) > 0,\qquad |F_t(\phi, \dot\phi)| < \mu_{\mathrm{eff}}\,F_n(\phi, \dot\phi) .$$

    Where either fails the motion is **forbidden**. (The slides write $F_{\mathrm{friction}}$ for
    $\mu_{\mathrm{eff}}F_n$.) In the portrait below, dashed phase curves never reach the lobe at
    $\phi = \pi/2$: on them the ball rolls back.
    """, slide="slide"),
    code(r"""
    # cross-check: forces along the constraint = forces of the full model under the servo torque
    phi_s, phi_d_s = np.linspace(0.1, 3.0, 6), np.linspace(0.5, 3.0, 6)
    q_s, dq_s, ddq_s = reduced.servo_state(phi_s, phi_d_s)
    u_s = reduced.servo_torque(phi_s, phi_d_s)
    along_constraint = reduced.contact_forces(phi_s, phi_d_s)
    full_model = robot.contact_forces(q_s, dq_s, u_s)
    checks([("F_n, F_t along the constraint = contact forces of the full model under the servo torque",
             np.allclose(along_constraint, full_model, rtol=1e-8, atol=1e-12)),
            ("the servo torque gives the constraint's accelerations",
             np.allclose(robot.forward_dynamics(q_s, dq_s, u_s), ddq_s, rtol=1e-8))])
    """),
    code(r"""
    orbit = periodic_orbit(robot, vhc, mean_speed=2.0)
    ax = drawing.plot_phase_portrait(reduced, phi_range=(0.0, np.pi), phi_d_range=(-6.0, 6.0), n=120 if FAST else 300,
                                     orbit=(orbit.phi, orbit.phi_d))
    forward = [line for line in ax.lines if line.get_gid() == "orbit"][0]
    ax.plot(orbit.phi, -orbit.phi_d, color=forward.get_color(), linewidth=2.5, linestyle="--")
    ax.figure.set_size_inches(9, 5)
    plt.show()
    """, slide="subslide"),
    md(r"""
    ## A periodic one-directional rolling

    Because the coefficients repeat every $\pi$, a solution with $\dot\phi > 0$ that returns to the same
    speed after half a turn repeats for ever: the ball rolls round and round. For this family every
    phase curve that stays above zero is such an orbit (the dashed mirror image runs backwards), and
    the planner picks the one with a given mean speed — here $2\,\mathrm{rad/s}$, about what the rig
    achieved. Its margins against the requirements:
    """, slide="slide"),
    code(r"""
    margins = orbit.margins
    rows = [
        ("period (half a turn of the ball in the frame)", f"{orbit.period:.3f} s", ""),
        ("mean speed", f"{orbit.mean_speed:.3f} rad/s", ""),
        ("smallest normal force", f"{margins['min_normal_force_ratio']:.3f} m g", "> 0"),
        ("largest friction usage", f"{margins['max_friction_usage']:.3f}", "< 1"),
        ("largest torque", f"{margins['max_torque'] * 1e3:.1f} mN m", f"< {margins['torque_limit'] * 1e3:.0f} mN m"),
        ("smallest alpha relative to its largest", f"{margins['min_abs_alpha_ratio']:.3f}", "> 0"),
    ]
    display(Markdown("| margin | value | requirement |\n| --- | --- | --- |\n"
                     + "\n".join(f"| {a} | {b} | {c_} |" for a, b, c_ in rows)))

    usage = robot.friction_usage(orbit.F_n, orbit.F_t)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    axes[0].plot(orbit.phi, orbit.F_n / (m * g), label="along the orbit")
    axes[0].axhline(0, color=OKABE_ITO["vermillion"], linestyle=":", label="contact lost below")
    axes[0].set(xlabel=r"$\phi$ (rad)", ylabel=r"$F_n / (m g)$", title="normal force")
    axes[1].plot(orbit.phi, usage, color=OKABE_ITO["green"], label="along the orbit")
    axes[1].axhline(1, color=OKABE_ITO["vermillion"], linestyle=":", label="slip above")
    axes[1].set(xlabel=r"$\phi$ (rad)", ylabel=r"$|F_t| / (\mu_{\mathrm{eff}} F_n)$", title="friction used")
    axes[2].plot(orbit.t, orbit.torque_t * 1e3, color=OKABE_ITO["orange"], label="nominal torque")
    for limit in (-1, 1):
        axes[2].axhline(limit * margins["torque_limit"] * 1e3, color=OKABE_ITO["vermillion"], linestyle=":",
                        label="torque limit" if limit > 0 else None)
    axes[2].set(xlabel="time (s)", ylabel="torque u (mN m)", title="torque over one period")
    for ax in axes:
        ax.legend(fontsize="x-small", loc="lower left")
    plt.show()
    """),
    md(r"""
    ### Does the full model follow the plan?

    Feed the planned torque to the simulator, open loop, from the planned initial state. During the
    first period the simulated ball should follow the plan closely — a check of the whole chain. After
    that, watch the deviation:
    """, slide="subslide"),
    code(r"""
    from scipy.interpolate import CubicSpline

    nominal_torque = CubicSpline(orbit.t, orbit.torque_t, bc_type="periodic")
    PERIODS = 2 if FAST else 4
    start = (orbit.theta_t[0], orbit.phi_t[0], orbit.theta_d_t[0], orbit.phi_d_t[0])
    replay = be.simulate(robot, lambda t, x: float(nominal_torque(t % orbit.period)), start, PERIODS * orbit.period,
                         t_eval=np.linspace(0.0, PERIODS * orbit.period, 400 * PERIODS + 1))
    turns = np.floor(replay.t / orbit.period)
    planned_phi = np.interp(replay.t % orbit.period, orbit.t, orbit.phi_t) + np.pi * turns
    deviation = np.abs(replay.phi - planned_phi)
    per_period = [deviation[turns == k].max() for k in range(int(turns.max()) + 1)]
    print(f"open loop: {replay.message}; largest deviation of phi in each period (rad): "
          + ", ".join(f"{d:.2g}" for d in per_period))
    fig, ax = plt.subplots(figsize=(8, 3.4))
    ax.semilogy(replay.t, np.maximum(deviation, 1e-12), label="simulated minus planned")
    for k in range(1, PERIODS):
        ax.axvline(k * orbit.period, color="0.5", linestyle=":", linewidth=1)
    ax.set(xlabel="time (s)", ylabel=r"$|\phi - \phi_{\mathrm{plan}}|$ (rad)",
           title="open-loop replay of the planned torque (dotted: period boundaries)")
    ax.legend(loc="upper left")
    plt.show()
    assert per_period[0] < 1e-3                     # the plan is a solution of the full model
    """),
    md(r"""
    The first period matches the plan to a few micro-radians: the planned motion really is a solution
    of the full model. But every period multiplies the error by a large factor: the orbit is
    **unstable**, and open-loop replay cannot run it for long. Feedback is the topic of Part 6.
    """),
    md(r"""
    ## Interactive: plan your own rolling

    Pick a family of servo constraints and its parameter $c$, and the mean speed. The figure shows
    the coefficients $\alpha$ and $\gamma$, the phase plane with its forbidden regions (the lower half
    is the mirror image), the periodic orbit if there is one, and its margins: green bars meet the
    requirement, red bars do not. Try the sign of $c$, and try to roll faster.
    """, slide="slide"),
    code(r"""
    explorer = ServoExplorer(robot)
    low, high, step, start_c = ServoExplorer.FAMILIES["nearly level"]
    style = {"description_width": "10em"}
    family = widgets.Dropdown(options=list(ServoExplorer.FAMILIES), value="nearly level",
                              description="servo constraint", style=style)
    c_slider = widgets.FloatSlider(value=start_c, min=low, max=high, step=step, description="parameter c",
                                   readout_format=".3f", style=style, layout=widgets.Layout(width="34em"))
    low_v, high_v, step_v, start_v = ServoExplorer.SPEED_RANGE
    speed_slider = widgets.FloatSlider(value=start_v, min=low_v, max=high_v, step=step_v,
                                       description="mean speed (rad/s)", readout_format=".1f", style=style,
                                       layout=widgets.Layout(width="34em"))

    def new_family(change):
        low, high, step, start = ServoExplorer.FAMILIES[change["new"]]
        c_slider.min, c_slider.max = min(low, c_slider.min), max(high, c_slider.max)
        c_slider.value = start
        c_slider.min, c_slider.max, c_slider.step = low, high, step

    family.observe(new_family, names="value")
    figure = widgets.interactive_output(explorer.show, {"family": family, "c": c_slider, "speed": speed_slider})
    display(widgets.VBox([family, c_slider, speed_slider, figure]))
    """, slide="subslide"),
    md(r"""
    ## The planned motion

    The nominal motion of the orbit above, $\theta(t) = \Theta(\phi(t))$, replayed on the rig drawn to
    scale: the frame turns so that the contact stays nearly level, and the ball rolls round the edge.
    """, slide="slide"),
    code(r"""
    PERIODS = 1 if FAST else 3
    turns = np.arange(PERIODS)[:, None]
    motion = SimpleNamespace(t=np.ravel(orbit.t[:-1] + orbit.period * turns),
                             theta=np.ravel(orbit.theta_t[:-1] + np.pi * turns),
                             phi=np.ravel(orbit.phi_t[:-1] + np.pi * turns))
    HTML(drawing.animation_html(robot, motion, fps=6 if FAST else 20))
    """),
    md(r"""
    ## Summary, and what comes next

    * Measurable coordinates $(\theta, \phi)$; the rolling model $M\ddot q + C\dot q + G = (u, 0)$.
    * A servo constraint $\theta = \Theta(\phi)$ turns the unactuated row into the motion generator
      $\alpha\ddot\phi + \beta\dot\phi^2 + \gamma = 0$; it needs $\alpha \ne 0$.
    * $\gamma \equiv 0$ (a level contact) is singular for a ball on a single edge and, on the rig, only
      allows slow rolling; choosing $\gamma$ as a function of $\phi$ gives feasible periodic rollings.
    * The rolling conditions carve forbidden regions out of the phase plane; a plan must keep clear
      of them with margin.

    **Part 6 — beyond the slides: orbital stabilization and a closed-loop run.** The planned orbit is
    not stable on its own. Stabilizing it, and running it in closed loop on the simulated rig, comes
    in the lab-preparation notebook.
    """, slide="slide"),
]


# =================================================================================================
# 06 orbital stabilization (beyond the slides: the bridge to the lab)
# =================================================================================================
STABILIZATION = [
    md(r"""
    # Lecture 7, part 6 — beyond the slides: holding the planned rolling

    The planned orbit is a solution of the open-loop dynamics, but not a stable one: a small error in
    the start, the model or the sensors grows from one period to the next. This notebook makes the orbit
    attractive with feedback and runs it on the *digital twin* of the rig, with the rig's own sensors.
    """, slide="slide"),
    setup("""
    from butterfly_edu.planning import PlanRequirements, plan_orbit
    from butterfly_edu.stabilization import OrbitalStabilizer
    from butterfly_edu.solution import Solution
    from butterfly_edu.rig import SimRig, load_log, orbit_start_state, run_loop
    """),
    md(r"""
    ## The plan

    The planner searches the nearly-level family for a one-directional rolling at a mean speed of
    $2\,\mathrm{rad/s}$ that keeps $F_n \ge 0.2\,mg$, uses at most $70\,\%$ of the friction and stays
    within the torque limit.
    """, slide="slide"),
    code(r"""
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0), scan=21 if FAST else 61)
    orbit = plan.orbit
    m = orbit.margins
    print(f"c = {plan.parameters[0]:.4f}, mean speed {orbit.mean_speed:.2f} rad/s, {orbit.period:.3f} s per half turn")
    print(f"min F_n/mg = {m['min_normal_force_ratio']:.3f}, max friction use = {m['max_friction_usage']:.3f}, "
          f"max |u| = {m['max_torque']:.4f} N m")
    """),
    md(r"""
    ## Transverse coordinates

    On the orbit, three quantities vanish, and together they measure how far a state is from it
    (not from a point moving along it: the phase along the orbit is free):

    $$\xi = \dot\phi^2 - Y^\star(\phi), \qquad y = \theta - \Theta(\phi), \qquad \dot y = \dot\theta - \Theta'(\phi)\,\dot\phi .$$

    $Y^\star(\phi)$ is the orbit's $\dot\phi^2$, so $\xi$ is the deviation of the integral of motion,
    rescaled to be periodic in $\phi$. With the actuated row linearized by partial feedback
    linearization, $\ddot y = v$, and the unactuated row gives to first order

    $$\dot\xi = \frac{2\dot\phi}{\alpha}\left(-\beta\,\xi - R_y\,y - R_{\dot y}\,\dot y - R_{\ddot y}\,v\right),$$

    a linear *periodic* system $\dot x_\perp = A(\tau)\,x_\perp + B(\tau)\,v$ along the orbit.
    """, slide="slide"),
    code(r"""
    controller = OrbitalStabilizer.design(robot, orbit, samples=200 if FAST else 400)
    lin = controller.linearization
    print(f"periodic Riccati solved in {controller.sweeps} backward sweeps")
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    ax[0].plot(lin.tau, lin.A[:, 0, 0], label=r"$A_{11} = -2\dot\phi\beta/\alpha$")
    ax[0].plot(lin.tau, lin.B[:, 0, 0], label=r"$B_1 = -2\dot\phi R_{\ddot y}/\alpha$")
    ax[0].set(xlabel=r"$\tau$ [s]", ylabel="[1/s], [s]", title="the periodic linear system")
    ax[0].legend()
    for i, label in enumerate([r"$K_\xi$", r"$K_y$", r"$K_{\dot y}$"]):
        ax[1].plot(controller.phi, controller.gains[:, i] / np.abs(controller.gains[:, i]).max(), label=label)
    ax[1].set(xlabel=r"$\phi$ [rad]", ylabel="gain / its maximum", title=r"the gains $K(\phi)$")
    ax[1].legend()
    plt.show()
    """),
    md(r"""
    ## Periodic Riccati equation

    The gains come from the periodic solution of
    $-\dot P = A^\top P + P A + Q - P B R^{-1} B^\top P$, $P(\tau + T) = P(\tau)$, found by sweeping
    backwards over one period until $P(0)$ stops changing, starting from the LQR of the
    period-averaged system (`control.lqr`). Then $v = -K(\phi)\,x_\perp$ with $K = R^{-1}B^\top P$, and
    the torque follows from the actuated row so that $\ddot y = v$.
    """, slide="slide"),
    code(r"""
    from butterfly_edu.stabilization import periodic_riccati

    P = controller.riccati
    P_again, _ = periodic_riccati(lin, controller.Q, controller.R)  # one more solve from the frozen-time start
    checks([
        ("P(0) is positive definite", bool(np.all(np.linalg.eigvalsh(P[0]) > 0))),
        ("P is the periodic solution: a second solve gives the same P(0) to 1e-6",
         bool(np.allclose(P_again[0], P[0], rtol=1e-6))),
    ])
    """),
    md(r"""
    ## Closed loop, ideal sensors

    Start $0.05\,\mathrm{rad}$ off in $\theta$ and $20\,\%$ fast in $\dot\phi$, with and without the
    feedback. Without it the nominal torque alone loses the ball within a second.
    """, slide="slide"),
    code(r"""
    start = (orbit.theta_t[0] + 0.05, orbit.phi_t[0], orbit.theta_d_t[0], 1.2 * orbit.phi_d_t[0])
    horizon = 6 * orbit.period if FAST else 20.0
    closed = be.simulate(robot, controller, start, horizon, rtol=1e-6, atol=1e-8)
    feedforward = lambda t, x: float(np.interp(np.mod(x[1], np.pi), orbit.phi, orbit.torque))
    open_loop = be.simulate(robot, feedforward, start, horizon, rtol=1e-6, atol=1e-8)
    print("with feedback:   ", closed.status, "-", closed.message)
    print("nominal torque:  ", open_loop.status, "-", open_loop.message)
    x_perp = np.array([controller.transverse_state(*x) for x in closed.states.T])
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    ax[0].plot(np.mod(closed.phi, np.pi), closed.phi_d, ".", ms=1, label="closed loop")
    ax[0].plot(orbit.phi, orbit.phi_d, "k", lw=2, label="planned orbit")
    ax[0].set(xlabel=r"$\phi$ mod $\pi$ [rad]", ylabel=r"$\dot\phi$ [rad/s]", title="phase plane")
    ax[0].legend()
    ax[1].semilogy(closed.t, np.abs(x_perp[:, 1]) + 1e-9, label=r"$|y|$ [rad]")
    ax[1].semilogy(closed.t, np.abs(x_perp[:, 0]) + 1e-9, label=r"$|\xi|$ [rad$^2$/s$^2$]")
    ax[1].set(xlabel="t [s]", title="transverse errors")
    ax[1].legend()
    plt.show()
    checks([("the feedback keeps the ball rolling", closed.status == "completed"),
            ("the transverse error shrinks 10x", bool(np.abs(x_perp[-1, 1]) < np.abs(x_perp[0, 1]) / 10)),
            ("without feedback the ball is lost", open_loop.status != "completed")])
    """),
    md(r"""
    ## On the digital twin, with the rig's sensors

    The lab runs the same controller through the rig adapter: an encoder with 8192 counts per turn,
    the camera (here the lecture's: $200\,\mathrm{Hz}$, $20\,\mu\mathrm{m}$, $0.5\,\mathrm{ms}$),
    velocities from a Kalman filter, the torque limit and the motor's current loop, behind the safety
    supervisor. The solution file is what the lab deploys.
    """, slide="slide"),
    code(r"""
    solution = Solution.from_plan(robot, plan, samples=200 if FAST else 400)
    solution.save("plan.json")
    rig = SimRig(robot, np.array(orbit_start_state(solution)) + [0.02, 0.0, 0.0, 0.1], seed=1)
    report = run_loop(rig, "plan.json", 3.0 if FAST else 15.0, log_path="run.npz", deadline=1.0,
                      handle_signals=False)
    log, meta = load_log("run.npz")
    print(report.status, "-", report.reason)
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    ax[0].plot(log["t"], log["phi_hat"] - log["true_state"][:, 1], label=r"$\hat\phi - \phi$")
    ax[0].plot(log["t"], log["phi_d_hat"] - log["true_state"][:, 3], label=r"$\hat{\dot\phi} - \dot\phi$")
    ax[0].set(xlabel="t [s]", ylabel="[rad], [rad/s]", title="estimation error")
    ax[0].legend()
    ax[1].plot(log["t"], log["command"], label="torque")
    ax[1].axhline(params.actuator.torque_limit, color="k", ls="--", label="limit")
    ax[1].axhline(-params.actuator.torque_limit, color="k", ls="--")
    ax[1].set(xlabel="t [s]", ylabel="u [N m]", title="the command")
    ax[1].legend()
    plt.show()
    os.remove("plan.json"); os.remove("run.npz")
    """),
    md(r"""
    ## What to take to the lab

    * The orbit is held by feedback on the transverse coordinates, not by the plan alone.
    * The 2021 rig's camera is slower and late by 9-18 ms; the estimator compensates the mean latency
      and treats its spread as noise, and the gains are chosen gentler for it
      (`benchmarks/robustness.py` shows which model errors the controller survives).
    * Before a run on hardware: `butterfly-edu rig check plan.json` rehearses the solution on the twin.
    """, slide="slide"),
]


# =================================================================================================
NOTEBOOKS = {
    "01_overview.ipynb": OVERVIEW,
    "02_kinematics.ipynb": KINEMATICS,
    "03_energy_and_lagrange.ipynb": ENERGY,
    "04_constraints_and_forces.ipynb": CONSTRAINTS,
    "05_motion_planning.ipynb": PLANNING,
    "06_orbital_stabilization.ipynb": STABILIZATION,
}


def build(name):
    """The notebook ``name`` as an :class:`nbformat.NotebookNode`, outputs cleared."""
    cells = []
    for index, (kind, source, slide) in enumerate(NOTEBOOKS[name]):
        make = nbformat.v4.new_markdown_cell if kind == "markdown" else nbformat.v4.new_code_cell
        cell = make(source, id=f"{Path(name).stem[:2]}-{index:03d}")
        cell.metadata["slideshow"] = {"slide_type": slide}
        cells.append(cell)
    notebook = nbformat.v4.new_notebook(cells=cells)
    notebook.metadata["kernelspec"] = dict(KERNELSPEC)
    notebook.metadata["language_info"] = dict(LANGUAGE_INFO)
    nbformat.validate(notebook)
    return notebook


def text(name):
    """The exact file contents of notebook ``name``."""
    written = nbformat.writes(build(name))
    return written if written.endswith("\n") else written + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    drift = []
    for name in NOTEBOOKS:
        path = HERE / name
        wanted = text(name)
        if check:
            if not path.exists() or path.read_text(encoding="utf-8") != wanted:
                drift.append(name)
        else:
            path.write_text(wanted, encoding="utf-8")
            print(f"wrote {path.relative_to(HERE.parent)}")
    if drift:
        print("out of date (run python lectures/_build.py): " + ", ".join(drift), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
