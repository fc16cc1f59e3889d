"""Slider updates of the lectures' interactive figures, against re-creating the figure each time.

Run: ``python benchmarks/bench_widgets.py`` (``--quick`` for fewer updates, ``--strict`` to exit
with 1 when the target is missed). For each interactive figure it times the update function that
the sliders call (``CurveExplorer.update`` of ``02_kinematics``, ``ServoExplorer.update`` of
``05_motion_planning``: the physics for the new slider values, the redraw and the PNG the browser
receives) over a sweep of slider values never seen before (no cache hits), and, in the same run,
the obvious implementation: a new figure from the library's plotting functions for every update,
rendered to PNG the way the inline backend does (``bbox_inches="tight"``).

The target is 100 ms per update at the notebooks' default resolution. Machines here are noisy
(other jobs share the cores), so the median is the number to compare; the first update (which
warms caches of fonts and text layout) is reported apart.
"""
from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "lectures"))

import butterfly_edu as be  # noqa: E402
from butterfly_edu import drawing  # noqa: E402
from butterfly_edu.geometry import BallCurve, Butterfly  # noqa: E402
from butterfly_edu.planning import family_named, periodic_orbit  # noqa: E402
from lecture_tools import CurveExplorer, ServoExplorer  # noqa: E402

TARGET = 0.100  # s per slider update


def inline_png(figure):
    """What the inline backend sends for a figure: a tight PNG."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    return buffer.getvalue()


def timed(function, arguments):
    times = []
    for args in arguments:
        start = time.perf_counter()
        function(*args)
        times.append(time.perf_counter() - start)
    return np.array(times)


# -- the baselines: a new figure per update ----------------------------------------------------
def curve_baseline(a_mm, b_mm, R_mm):
    figure, ax = plt.subplots(figsize=(6.4, 5.2), dpi=96)
    try:
        drawing.plot_curve_geometry(BallCurve(Butterfly(a_mm / 1e3, b_mm / 1e3), R_mm / 1e3), ax=ax)
    except be.GeometryError as error:
        ax.text(0.5, 0.5, str(error), transform=ax.transAxes, color="red", wrap=True)
    png = inline_png(figure)
    plt.close(figure)
    return png


def servo_baseline(robot, family, c, speed):
    figure, axes = plt.subplots(1, 3, figsize=(14, 4.5), dpi=96)
    vhc = family_named(family)(robot, (c,))
    reduced = robot.reduced_dynamics(vhc)
    drawing.plot_alpha_beta_gamma(reduced, phi_range=(0.0, np.pi), ax=axes[0], n=181)
    try:
        orbit = periodic_orbit(robot, vhc, mean_speed=speed)
        drawing.plot_phase_portrait(reduced, phi_range=(0.0, np.pi), phi_d_range=(0.0, ServoExplorer.PHI_D_MAX),
                                    n=100, ax=axes[1], levels=14, orbit=(orbit.phi, orbit.phi_d))
        margins = orbit.margins
        values = [margins["min_normal_force_ratio"], margins["max_friction_usage"],
                  margins["max_torque"] / margins["torque_limit"], margins["min_abs_alpha_ratio"]]
        axes[2].barh(range(4), np.clip(values, -0.55, 1.55))
    except ValueError as error:
        drawing.plot_phase_portrait(reduced, phi_range=(0.0, np.pi), phi_d_range=(0.0, ServoExplorer.PHI_D_MAX),
                                    n=100, ax=axes[1], levels=14)
        axes[1].set_title(str(error)[:60])
    png = inline_png(figure)
    plt.close(figure)
    return png


def run(quick=False):
    rows = []
    count = 8 if quick else 30

    # 02_kinematics: sweep each slider in turn through values not seen before
    explorer = CurveExplorer()
    start = time.perf_counter()
    explorer.update(109.5, 40.5, 10.85)
    first = time.perf_counter() - start
    sweeps = ([(a, 40.5, 10.85) for a in np.linspace(100.0, 120.0, count)]
              + [(109.5, b, 10.85) for b in np.linspace(30.0, 48.0, count)]
              + [(109.5, 40.5, R) for R in np.linspace(5.0, 39.0, count)])       # the last ones fail: R too large
    ours = timed(explorer.update, sweeps)
    base = timed(curve_baseline, sweeps[:: 3 if quick else 2])
    rows.append(("02 curve geometry (a, b, R)", first, ours, base))

    # 05_motion_planning: the parameter c (new constraint each time), then the speed
    robot = be.ButterflyRobot()
    explorer = ServoExplorer(robot)
    start = time.perf_counter()
    explorer.update("nearly level", 0.03, 2.0)
    first = time.perf_counter() - start
    sweeps = ([("nearly level", c, 2.0) for c in np.linspace(-0.1, 0.1, count) + 1e-4]
              + [("nearly level", 0.03, v) for v in np.linspace(0.6, 3.9, count)]
              + [("sinusoidal", c, 2.0) for c in np.linspace(-0.35, 0.35, count)])
    ours = timed(explorer.update, sweeps)
    base = timed(lambda *args: servo_baseline(robot, *args), sweeps[:: 3 if quick else 2])
    rows.append(("05 servo constraint (family, c, speed)", first, ours, base))
    return rows


def report(rows):
    header = (f"{'interactive figure':<40} {'first':>8} {'median':>8} {'p90':>8} {'max':>8} "
              f"{'baseline':>9} {'speed-up':>9} {'target':>8}  met")
    print(header)
    print("-" * len(header))
    met_all = True
    for name, first, ours, base in rows:
        median, p90, worst = np.median(ours), np.percentile(ours, 90), ours.max()
        met = median < TARGET and p90 < TARGET
        met_all &= met
        print(f"{name:<40} {first * 1e3:7.1f}m {median * 1e3:7.1f}m {p90 * 1e3:7.1f}m {worst * 1e3:7.1f}m "
              f"{np.median(base) * 1e3:8.1f}m {np.median(base) / median:8.1f}x {TARGET * 1e3:7.0f}m  "
              f"{'yes' if met else 'NO'}")
    print(f"\ntimes in ms per slider update ({len(rows[0][2])} and {len(rows[1][2])} updates); baseline: the median of "
          "re-creating the figure with the library's plotting functions and a tight PNG, as plt.show() would")
    return met_all


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer updates")
    parser.add_argument("--strict", action="store_true", help="exit with 1 if the target is missed")
    options = parser.parse_args(argv)
    met = report(run(options.quick))
    return 0 if met or not options.strict else 1


if __name__ == "__main__":
    sys.exit(main())
