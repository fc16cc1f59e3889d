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
    lines = [f"{'margin':28s} {'value':>10s} {'at phi [rad]':>13s}", "-" * 53]
    for name, value, where in rows:
        at = "" if where is None else f"{where:13.3f}"
        lines.append(f"{name:28s} {value:10.4g} {at:>13s}")
    return "\n".join(lines)


def plan_main(argv=None):
    """``butterfly-edu plan --preset icra2015 --speed 2.0 --out plan.json``."""
    from .planning import PlanningError, PlanRequirements, plan_orbit
    from .robot import ButterflyRobot
    from .solution import Solution

    parser = argparse.ArgumentParser(prog="butterfly-edu plan",
                                     description="Plan a feasible one-directional rolling, design its "
                                                 "orbital stabilizer and write the solution file.")
    parser.add_argument("--preset", default="icra2015", choices=["icra2015", "ntnu2021"])
    parser.add_argument("--family", default="nearly_level", choices=["nearly_level", "sinusoidal", "fourier"])
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument("--speed", type=float, default=2.0, help="target mean phi_d (rad/s)")
    speed.add_argument("--period", type=float, help="target time per half turn (s)")
    parser.add_argument("--min-normal-force", type=float, default=0.2, help="F_n >= this * m g")
    parser.add_argument("--max-friction", type=float, default=0.7, help="|F_t| <= this * mu_eff F_n")
    parser.add_argument("--out", required=False, default="plan.json")
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:
        return int(stop.code or 0)
    robot = ButterflyRobot.preset(args.preset)
    requirements = PlanRequirements(mean_speed=None if args.period else args.speed, period=args.period,
                                    min_normal_force_ratio=args.min_normal_force,
                                    max_friction_usage=args.max_friction)
    try:
        plan = plan_orbit(robot, args.family, requirements)
    except PlanningError as error:
        print(f"butterfly-edu plan: {error}", file=sys.stderr)
        return 1
    solution = Solution.from_plan(robot, plan)
    solution.save(args.out)
    orbit = plan.orbit
    print(f"{args.family} constraint, parameters {np.round(plan.parameters, 5).tolist()} on {args.preset}")
    print(f"mean speed {orbit.mean_speed:.3f} rad/s, {orbit.period:.3f} s per half turn\n")
    print(margins_table(orbit.margins))
    print(f"\nwrote {args.out}")
    return 0


def _quantized(controller, resolution):
    """The controller behind an encoder: theta reaches it in steps of ``resolution``."""
    def law(t, x):
        quantized = np.array(x, dtype=float)
        quantized[0] = np.round(quantized[0] / resolution) * resolution
        return controller(t, quantized)

    return law


def simulate_main(argv=None):
    """``butterfly-edu simulate plan.json --duration 30 --noise --out run.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .simulation import simulate_sampled
    from .solution import SolutionFileError, load_solution

    parser = argparse.ArgumentParser(prog="butterfly-edu simulate",
                                     description="Run a solution file's closed loop in simulation and plot it.")
    parser.add_argument("solution")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--noise", action="store_true",
                        help="start off the orbit (0.05 rad, +20 %% speed) and quantize theta like the encoder "
                             "(for the full sensor models use 'butterfly-edu rig run --rig sim')")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="run.png")
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:
        return int(stop.code or 0)
    try:
        solution = load_solution(args.solution)
    except SolutionFileError as error:
        print(f"butterfly-edu simulate: {error}", file=sys.stderr)
        return 1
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
