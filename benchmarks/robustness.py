"""Monte Carlo robustness of the orbital stabilizer on the ntnu2021 twin: old controller and new side by side.

Run: ``python benchmarks/robustness.py [--seeds 50] [--duration 60] [--processes 2]``.

It plans the lab's reference orbit (``butterfly-edu plan --preset ntnu2021 --speed 2.0``: the
nearly-level family, c = 0.0096; ``--robust-plan``: feasible also for a ball inertia ratio of 1.2
and 2.0, c = 0.094), designs

* the old controller: periodic LQR on ``(xi, y, y_d)``, no friction feedforward;
* the new one: periodic LQR on ``(xi, y, y_d, z)`` with ``z = int y dphi``, and the identified
  axle friction fed forward (:meth:`~butterfly_edu.stabilization.OrbitalStabilizer.design`'s default),

and runs :func:`~butterfly_edu.rig.preflight.preflight` on both: every case of
:data:`~butterfly_edu.rig.preflight.DEFAULT_CASES` (J_f +-20 %, R +-5 %, Coulomb 0-2x, ball inertia
ratio 1.2-2.0, and nominal), ``--seeds`` runs of ``--duration`` s each, lock-step on ``SimRig``
with the 2021 camera (165 Hz, 4-7 % dropped frames, 8.7-18 ms latency) and estimated velocities.
A run succeeds if the ball rolls one way for the whole run without slip or lift-off and the torque
is clamped in at most 5 % of the cycles. It prints one row per case (success rate, 95 % Wilson
interval, first failure) as a Markdown table, and PASS/FAIL against the goal (>= 95 % in every
case for the new controller).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import butterfly_edu as be  # noqa: E402
from butterfly_edu.planning import PlanRequirements, plan_orbit  # noqa: E402
from butterfly_edu.rig.preflight import BALL_INERTIA_RATIO_RANGE, preflight  # noqa: E402
from butterfly_edu.solution import Solution  # noqa: E402
from butterfly_edu.stabilization import OrbitalStabilizer  # noqa: E402


def reference_solutions(speed=2.0, samples=300, constraint=None, robust_plan=False):
    """``(plan, old, new)``: the ntnu2021 reference plan and its two controllers as Solutions.

    ``constraint`` (the nearly-level family's c) skips the planner, e.g. to repeat a run with the
    c it printed; ``robust_plan`` plans for the ball inertia ratios 1.2-2.0 as well (c = 0.094).
    """
    robot = be.ButterflyRobot.preset("ntnu2021")
    if constraint is None:
        ratios = BALL_INERTIA_RATIO_RANGE if robust_plan else ()
        plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=speed, ball_inertia_ratios=ratios))
    else:
        from types import SimpleNamespace

        from butterfly_edu.planning import nearly_level_constraint, periodic_orbit

        orbit = periodic_orbit(robot, nearly_level_constraint(robot, constraint), mean_speed=speed)
        plan = SimpleNamespace(family="nearly_level", parameters=(float(constraint),), orbit=orbit)
    old = OrbitalStabilizer.design(robot, plan.orbit, samples=samples, integral=False, friction_feedforward=False)
    new = OrbitalStabilizer.design(robot, plan.orbit, samples=samples)
    as_solution = lambda c: Solution.from_orbit(robot, plan.family, plan.parameters, plan.orbit, c)  # noqa: E731
    return plan, as_solution(old), as_solution(new)


def table(old, new):
    """Markdown rows: case, old rate [interval], new rate [interval], new first failure."""
    rows = ["| case | old controller: rate [95 % interval] | new controller: rate [95 % interval] | "
            "new: first failure |", "|---|---|---|---|"]
    for a, b in zip(old.cases, new.cases):
        rows.append(f"| {a.name} | {a.rate * 100:.0f} % [{a.low * 100:.0f}, {a.high * 100:.0f}] ({a.successes}/{a.runs}) "
                    f"| {b.rate * 100:.0f} % [{b.low * 100:.0f}, {b.high * 100:.0f}] ({b.successes}/{b.runs}) "
                    f"| {b.first_failure or '-'} |")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--speed", type=float, default=2.0)
    parser.add_argument("--only", choices=["old", "new"], default=None, help="run one controller only")
    parser.add_argument("--constraint", type=float, default=None,
                        help="nearly-level c of the plan (skips the planner, which takes 1-3 min)")
    parser.add_argument("--robust-plan", action="store_true", help="plan for ball inertia ratios 1.2-2.0 too")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 1 seed x 2 s per case")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.duration = 1, 2.0
    started = time.perf_counter()
    plan, old, new = reference_solutions(args.speed, constraint=args.constraint, robust_plan=args.robust_plan)
    print(f"reference plan: {plan.family} {plan.parameters}, mean speed {args.speed} rad/s "
          f"(planned and designed in {time.perf_counter() - started:.0f} s)", flush=True)
    results = {}
    for name, solution in (("old", old), ("new", new)):
        if args.only and name != args.only:
            continue
        result = preflight(solution, "ntnu2021", seeds=args.seeds, duration=args.duration, processes=args.processes)
        results[name] = result
        print(f"{name} controller: {args.seeds} seeds x {args.duration:g} s per case, {result.wall_time:.0f} s wall",
              flush=True)
        for line in result.lines():
            print("  " + line, flush=True)
    if len(results) == 2:
        print()
        print("\n".join(table(results["old"], results["new"])))
    if "new" in results:
        worst = results["new"].worst
        verdict = "PASS" if results["new"].ok(0.95) else "FAIL"
        print(f"\n{verdict}: goal >= 95 % in every case; the new controller's worst case is {worst.name} "
              f"at {worst.rate * 100:.0f} % [{worst.low * 100:.0f}, {worst.high * 100:.0f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
