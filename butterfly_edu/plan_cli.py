"""``butterfly-edu plan`` and ``butterfly-edu simulate``: from a speed to a deployable file, and back.

Examples
--------
>>> from butterfly_edu.plan_cli import plan_main
>>> plan_main(["--help"])  # doctest: +ELLIPSIS
usage: butterfly-edu plan ...
0
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

__all__ = ["plan_main", "simulate_main", "margins_table"]


def margins_table(margins, requirements=None):
    """The margins as an aligned text table (name, value, where)."""
    rows = [
        ("min F_n / (m g)", margins["min_normal_force_ratio"], margins.get("min_normal_force_at")),
        ("max |F_t| / (mu_eff F_n)", margins["max_friction_usage"], margins.get("max_friction_usage_at")),
        ("max |u| [N m]", margins["max_torque"], margins.get("max_torque_at")),
        ("torque limit [N m]", margins["torque_limit"], None),
        ("min |alpha| / max |alpha|", margins["min_abs_alpha_ratio"], margins.get("min_abs_alpha_at")),
    ]
    if "min_speed_ratio" in margins:   # orbits carry it; a hand-made margins dict may not
        rows.append(("min phi_d / mean speed", margins["min_speed_ratio"], margins.get("min_speed_at")))
    lines = [f"{'margin':28s} {'value':>10s} {'at phi [rad]':>13s}", "-" * 53]
    for name, value, where in rows:
        at = "" if where is None else f"{where:13.3f}"
        lines.append(f"{name:28s} {value:10.4g} {at:>13s}")
    return "\n".join(lines)


class _ArgumentError(Exception):
    """A bad argument or path: one line on stderr, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """Raises :class:`_ArgumentError` instead of printing the usage and exiting."""

    def error(self, message):
        raise _ArgumentError(message)


def _parser(prog, description):
    return _Parser(prog=prog, description=description)


def _parse(parser, argv):
    """Parsed arguments, or the exit code (0 after --help; 2 after a usage error, printed in one line)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as stop:  # --help
        return int(stop.code or 0)
    except _ArgumentError as error:
        print(f"{parser.prog}: {error}", file=sys.stderr)
        return 2


def check_output_path(path, option="--out"):
    """Refuse, before any long work, an output path that cannot be written.

    Raises
    ------
    _ArgumentError
        Naming the option and the path: a missing or read-only folder, or a folder in the way.
    """
    import os

    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise _ArgumentError(f"{option} {path}: is a folder, not a file")
    if not os.path.isdir(folder):
        raise _ArgumentError(f"{option} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise _ArgumentError(f"{option} {path}: the folder {folder} is not writable")


def _positive(option, value):
    if not (value > 0 and np.isfinite(value)):
        raise _ArgumentError(f"{option} must be a positive number, got {value:g}")


def _fraction(option, value, low_open=False):
    if not (np.isfinite(value) and (0 < value if low_open else 0 <= value) and value <= 1):
        raise _ArgumentError(f"{option} must be in {'(0' if low_open else '[0'}, 1], got {value:g}")


class _Progress:
    """One line on stderr, rewritten in place, for steps that take more than a second."""

    def __init__(self, what, enabled=True):
        import time

        self.what, self.enabled, self.shown = what, enabled, False
        self.terminal = sys.stderr.isatty()
        self._clock = time.monotonic
        self._start = self._last = self._clock()

    def __call__(self, done, total):
        now = self._clock()
        if not self.enabled or now - self._start < 1.0:
            return
        if self.terminal:
            print(f"\r{self.what}: {done}/{total}", end="", file=sys.stderr, flush=True)
            self.shown = True
        elif now - self._last >= 2.0 or done == total:  # a log file gets a line every 2 s
            print(f"{self.what}: {done}/{total}", file=sys.stderr, flush=True)
            self._last = now

    def close(self):
        if self.shown:
            print(file=sys.stderr, flush=True)


def _speed_ranges(speeds):
    """``0.25-2.52 rad/s`` (or several ranges, when the feasible speeds are not contiguous)."""
    return ", ".join(f"{low:.3g}-{high:.3g} rad/s" if high > low else f"{low:.3g} rad/s" for low, high in speeds)


def plan_main(argv=None):
    """``butterfly-edu plan --preset icra2015 --speed 2.0 --out plan.json``."""
    parser = _parser("butterfly-edu plan", "Plan a feasible one-directional rolling, design its orbital "
                                           "stabilizer and write the solution file.")
    # The names of the presets and families are plain data: no physics is imported for --help.
    parser.add_argument("--preset", default="icra2015", choices=["icra2015", "ntnu2021"])
    parser.add_argument("--family", default="nearly_level",
                        help="servo-constraint family, a key of butterfly_edu.planning.FAMILIES "
                             "(nearly_level, sinusoidal, fourier, ...); checked once the physics is loaded")
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument("--speed", type=float, default=2.0, help="target mean phi_d (rad/s), > 0")
    speed.add_argument("--period", type=float, help="target time per half turn (s), > 0")
    parser.add_argument("--min-normal-force", type=float, default=0.2, help="F_n >= this * m g, in [0, 1]")
    parser.add_argument("--max-friction", type=float, default=0.7, help="|F_t| <= this * mu_eff F_n, in (0, 1]")
    parser.add_argument("--nominal-ball", action="store_true",
                        help="plan for the preset's own ball only; by default a preset whose ball inertia is "
                             "uncertain (ntnu2021: J_b/(m R^2) 1.2-2.0 by its logs, 1.97 in the preset) is planned "
                             "for the whole documented range, with the least friction use over it, and its controller "
                             "is designed for the middle of the range (1.6)")
    parser.add_argument("--out", default="plan.json", help="the solution file to write (default plan.json)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = _parse(parser, argv)
    if isinstance(args, int):
        return args
    try:
        if args.period is not None:
            _positive("--period", args.period)
        else:
            _positive("--speed", args.speed)
        _fraction("--min-normal-force", args.min_normal_force)
        _fraction("--max-friction", args.max_friction, low_open=True)
        check_output_path(args.out)
    except _ArgumentError as error:
        print(f"butterfly-edu plan: {error}", file=sys.stderr)
        return 2

    from .planning import (FAMILIES, PlanningError, PlanRequirements, documented_ball_inertia_range, feasible_speeds,
                           plan_orbit, robust_requirements)
    from .robot import ButterflyRobot
    from .solution import Solution

    if args.family not in FAMILIES:
        print(f"butterfly-edu plan: --family {args.family!r} is not a family; choose one of "
              f"{', '.join(sorted(FAMILIES))}", file=sys.stderr)
        return 2

    robot = ButterflyRobot.preset(args.preset)
    requirements = PlanRequirements(mean_speed=None if args.period else args.speed, period=args.period,
                                    min_normal_force_ratio=args.min_normal_force,
                                    max_friction_usage=args.max_friction)
    ratio_range = None if args.nominal_ball else documented_ball_inertia_range(args.preset)
    if ratio_range is not None:
        requirements = robust_requirements(requirements, ratio_range)
    progress = _Progress(f"planning: {FAMILIES[args.family].display_name} constraints tried", not args.quiet)
    try:
        plan = plan_orbit(robot, args.family, requirements, progress=progress)
    except PlanningError as error:
        progress.close()
        print(f"butterfly-edu plan: {error}", file=sys.stderr)
        search = _Progress("looking for speeds that work: speeds tried", not args.quiet)
        speeds = feasible_speeds(robot, args.family, requirements, progress=search)
        search.close()
        print(f"butterfly-edu plan: {_advice(speeds, args.family, args.preset)}", file=sys.stderr)
        return 1
    progress.close()
    # A ball of uncertain inertia: the controller is designed for the middle of its documented range
    # (docs/robustness.md, sessions 6-7), and the file records that ball.
    design_ratio = None if ratio_range is None else round(0.5 * (ratio_range[0] + ratio_range[1]), 12)
    solution = Solution.from_plan(robot, plan, ball_inertia_ratio=design_ratio)
    solution.save(args.out)
    orbit = plan.orbit
    print(f"{args.family} constraint, parameters {np.round(plan.parameters, 5).tolist()} on {args.preset}")
    print(f"mean speed {orbit.mean_speed:.3f} rad/s, {orbit.period:.3f} s per half turn")
    if ratio_range is not None:
        print(_robust_choice(plan, ratio_range, args.preset, robot))
        print(f"controller designed for a ball of inertia ratio {_ratio_text(design_ratio)}, the middle of the "
              "documented range (recorded in the file)")
    print()
    print(margins_table(orbit.margins))
    print(f"\nwrote {args.out}")
    return 0


def _robust_choice(plan, ratio_range, preset, robot):
    """Why the planner chose these parameters: the worst friction use over the ball inertia range."""
    params = robot.params
    own = params.ball_inertia / (params.mass * params.rolling_radius**2)
    worst_ratio, worst_use = max(plan.friction_use.items(), key=lambda item: item[1])
    by_ratio = ", ".join(f"{_ratio_text(ratio)}: {use:.3f}" for ratio, use in plan.friction_use.items())
    return "\n".join([
        f"planned for ball inertia ratios {_ratio_text(ratio_range[0])}-{_ratio_text(ratio_range[1])}: "
        f"{_parameter_text(plan)}, worst friction use {worst_use:.3f} (at ratio {_ratio_text(worst_ratio)}; "
        f"at most {plan.requirements.max_friction_usage:g} allowed)",
        f"  why: J_b/(m R^2) of {preset}'s ball is uncertain (documented range {_ratio_text(ratio_range[0])}-"
        f"{_ratio_text(ratio_range[1])}, the preset's {own:.3g}); of the constraints that meet every requirement "
        "at every ratio the planner took the one with the least worst friction use, since a light ball slips first",
        f"  friction use by ratio: {by_ratio}",
        "  (--nominal-ball plans for the preset's ball only)",
    ])


def _ratio_text(ratio):
    """``2.0``, ``1.4``, ``1.97``: one decimal at least, as the range is documented."""
    return f"{ratio:.1f}" if round(ratio, 1) == round(ratio, 6) else f"{ratio:.3g}"


def _parameter_text(plan):
    """``c = 0.0578`` for a one-parameter family, ``c = [0.1, 0.02]`` otherwise."""
    values = np.round(plan.parameters, 5).tolist()
    return f"c = {values[0]:g}" if len(values) == 1 else f"c = {values}"


def _advice(speeds, family, preset):
    """Which ``--speed`` values would work, from :func:`~butterfly_edu.planning.feasible_speeds`'s scan."""
    from .planning import SPEED_SCAN

    if not speeds:
        return (f"no mean speed between {SPEED_SCAN[0]:g} and {SPEED_SCAN[-1]:g} rad/s works with the {family} "
                f"family on {preset} (try another --family, or looser --min-normal-force / --max-friction)")
    # contiguous runs of feasible speeds on the scan
    index = np.searchsorted(SPEED_SCAN, speeds)
    breaks = np.flatnonzero(np.diff(index) != 1)
    starts, ends = np.r_[0, breaks + 1], np.r_[breaks, len(index) - 1]
    ranges = [(speeds[a], speeds[b]) for a, b in zip(starts, ends)]
    return f"feasible mean speeds found for {family} on {preset}: {_speed_ranges(ranges)} (try --speed in that range)"


def _quantized(controller, resolution):
    """The controller behind an encoder: theta reaches it in steps of ``resolution``."""
    def law(t, x):
        quantized = np.array(x, dtype=float)
        quantized[0] = np.round(quantized[0] / resolution) * resolution
        return controller(t, quantized)

    return law


def simulate_main(argv=None):
    """``butterfly-edu simulate plan.json --duration 30 --noise --out run.png``."""
    parser = _parser("butterfly-edu simulate", "Run a solution file's closed loop in simulation and plot it.")
    parser.add_argument("solution", help="a solution file written by 'butterfly-edu plan' (JSON)")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time (s), > 0")
    parser.add_argument("--noise", action="store_true",
                        help="start off the orbit (0.05 rad, +20 %% speed) and quantize theta like the encoder "
                             "(for the full sensor models use 'butterfly-edu rig run --rig sim')")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="run.png", help="the figure to write (PNG)")
    args = _parse(parser, argv)
    if isinstance(args, int):
        return args
    try:
        _positive("--duration", args.duration)
        if args.duration > 3600:
            raise _ArgumentError(f"--duration must be at most 3600 s, got {args.duration:g}")
        check_output_path(args.out)
    except _ArgumentError as error:
        print(f"butterfly-edu simulate: {error}", file=sys.stderr)
        return 2

    from .solution import SolutionFileError, load_solution

    try:
        solution = load_solution(args.solution)
    except SolutionFileError as error:
        print(f"butterfly-edu simulate: {error}", file=sys.stderr)
        return 1
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .simulation import simulate_sampled

    robot, controller = solution.robot, solution.controller
    phi0 = 0.0
    Theta, Theta_1 = float(controller.Theta[0]), float(controller.Theta_1[0])
    phi_d0 = float(np.sqrt(controller.Y[0]))
    x0 = np.array([Theta, phi0, Theta_1 * phi_d0, phi_d0])
    law = controller
    if args.noise:
        x0 = x0 + np.array([0.05, 0.0, 0.0, 0.2 * phi_d0])
        law = _quantized(controller, robot.params.sensors.encoder_resolution)

    # Sampled at the rig's control period with a zero-order hold, as a digital controller runs.
    result = simulate_sampled(robot, law, x0, args.duration, record_every=5)
    transverse = np.array([controller.transverse_state(*x) for x in result.states.T])
    figure, axes = plt.subplots(2, 2, figsize=(11, 7))
    axes[0, 0].plot(np.mod(result.phi, solution.phi_period), result.phi_d, ".", ms=1, label="closed loop")
    axes[0, 0].plot(solution.orbit_phi, np.sqrt(solution.orbit_Y), "k-", lw=2, label="planned orbit")
    axes[0, 0].set(xlabel=r"$\phi$ mod $\pi$ [rad]", ylabel=r"$\dot\phi$ [rad/s]", title="phase plane")
    axes[0, 0].legend()
    for i, label in enumerate([r"$\xi$ [rad$^2$/s$^2$]", r"$y$ [rad]", r"$\dot y$ [rad/s]"]):
        axes[0, 1].plot(result.t, transverse[:, i], label=label)
    axes[0, 1].set(xlabel="t [s]", title="transverse errors")
    axes[0, 1].legend()
    axes[1, 0].plot(result.t, result.torque, label="u")
    limit = robot.params.actuator.torque_limit
    axes[1, 0].axhline(limit, color="k", ls="--", label="limit")
    axes[1, 0].axhline(-limit, color="k", ls="--")
    axes[1, 0].set(xlabel="t [s]", ylabel="u [N m]", title="torque")
    axes[1, 0].legend()
    usage = robot.friction_usage(result.F_n, result.F_t)
    axes[1, 1].plot(result.t, result.F_n / (robot.params.mass * robot.params.gravity), label=r"$F_n / mg$")
    axes[1, 1].plot(result.t, usage, label=r"$|F_t| / \mu_{eff} F_n$")
    axes[1, 1].set(xlabel="t [s]", title="contact margins")
    axes[1, 1].legend()
    figure.tight_layout()
    figure.savefig(args.out, dpi=110)
    plt.close(figure)
    print(f"{result.status}: {result.message}; transverse error {np.abs(transverse[0]).round(4).tolist()} -> "
          f"{np.abs(transverse[-1]).round(6).tolist()}; wrote {args.out}")
    return 0 if result.status == "completed" else 1
