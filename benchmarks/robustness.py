"""Monte Carlo robustness of the orbital stabilizer on the ntnu2021 twin: old controller and new side by side.

Run: ``python benchmarks/robustness.py [--seeds 50] [--duration 60] [--processes 2] [--only new|old] [--cases ...]``.

Two lab set-ups, each a plan, a controller and the loop's estimator:

* **old** (before issue 14): the reference plan ``butterfly-edu plan --preset ntnu2021 --speed 2.0``
  (nearly level, c = 0.0096), periodic LQR on ``(xi, y, y_d)`` with ``Q = diag(1, 10, 1)``, no friction
  feedforward, and the estimator without the frame-bias state (``frame_bias_std=None``);
* **new**: the robust plan, nearly level with c = 0.06 at 2.0 rad/s (friction use at most 0.26 for
  every ball inertia ratio 1.2-2.0; the reference c = 0.0096 needs 2.58 of the friction at 1.2), the
  periodic LQR on ``(xi, y, y_d, z)``, ``z = int y dphi``, with the default weights
  ``diag(30, 100, 10, 1e4)`` and the identified axle friction fed forward
  (:meth:`~butterfly_edu.stabilization.OrbitalStabilizer.design`'s defaults), its tables and gains
  designed for a ball of inertia ratio 1.6 (``ball_inertia_ratio``, the middle of the rig's
  1.2-2.0; session 6), and the loop's default estimator (frame-acceleration bias, phi propagated by
  the ball's own row).

Both run :func:`~butterfly_edu.rig.preflight.preflight`: every case of
:data:`~butterfly_edu.rig.preflight.DEFAULT_CASES` (nominal, J_f +-20 %, R +-5 %, Coulomb 0-2x, ball
inertia ratio 1.2-2.0), lock-step on ``SimRig`` with the 2021 camera (165 Hz, 4-7 % dropped frames,
8.7-18 ms latency) and estimated velocities. A run succeeds if the ball rolls one way for the whole
run without slip or lift-off and the torque is clamped in at most 5 % of the cycles. Seed ``k`` draws
the same start, noise and parameters for both set-ups (paired).

``--cases`` runs some cases only, ``--base-seed`` starts at another seed, ``--design-ratio`` changes
the new controller's design ball (``preset``: the preset's, as before session 6), and
``--estimator-model preset`` gives the loop's estimator the lab preset's own ball instead of the lab
model that :func:`~butterfly_edu.rig.preflight.preflight` (and so ``rig check``) gives it by default:
the preset with the controller's design ball (``Solution.lab_model``). Since session 7 no run gives the
estimator the twin's own (perturbed) parameters; every table before session 7 did (docs/robustness.md).

The seeds run in chunks of ``--chunk``; after each chunk the cumulative table (rate, 95 % Wilson
interval, first failure) is printed as Markdown, and ``--out`` (JSON) gets every run so far, so an
interrupted run still reports the seeds it completed. PASS/FAIL is against the goal (>= 95 % in
every case for the new set-up).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import butterfly_edu as be  # noqa: E402
from butterfly_edu.planning import nearly_level_constraint, periodic_orbit  # noqa: E402
from butterfly_edu.rig.preflight import CASES, DEFAULT_CASES, preflight, summarize_runs  # noqa: E402
from butterfly_edu.solution import Solution  # noqa: E402
from butterfly_edu.stabilization import OrbitalStabilizer  # noqa: E402

#: The reference plan's c (``butterfly-edu plan --preset ntnu2021 --speed 2.0``).
REFERENCE_C = 0.009628190949541548
#: The robust plan's c (docs/robustness.md, "Session 5").
ROBUST_C = 0.06
#: The new controller's design ball inertia ratio: the middle of the rig's 1.2-2.0 (docs/robustness.md, "Session 6").
DESIGN_RATIO = 1.6
#: What the old set-up's estimator lacked.
OLD_ESTIMATOR = {"frame_bias_std": None}


def preset_robot():
    """The lab rig's preset robot (ntnu2021)."""
    return be.ButterflyRobot.preset("ntnu2021")


def solutions(speed=2.0, samples=300, old_c=REFERENCE_C, new_c=ROBUST_C, design_ratio=DESIGN_RATIO):
    """``{"old": Solution, "new": Solution}`` on the ntnu2021 preset (see the module docstring).

    ``design_ratio`` is the new controller's design ball inertia ratio
    (:meth:`OrbitalStabilizer.design`'s ``ball_inertia_ratio``; None: the preset's ball).
    """
    robot = preset_robot()
    out = {}
    for name, c in (("old", old_c), ("new", new_c)):
        orbit = periodic_orbit(robot, nearly_level_constraint(robot, c), mean_speed=speed)
        if name == "old":
            controller = OrbitalStabilizer.design(robot, orbit, samples=samples, integral=False,
                                                  friction_feedforward=False)
        else:
            controller = OrbitalStabilizer.design(robot, orbit, samples=samples, ball_inertia_ratio=design_ratio)
        out[name] = Solution.from_orbit(robot, "nearly_level", (float(c),), orbit, controller)
    return out


def summarize(runs, cases=DEFAULT_CASES):
    """Per-case :class:`CaseResult` of a list of run outcomes (as in ``PreflightResult.runs``)."""
    return summarize_runs(runs, cases)


def _cell(result):
    if result is None or result.runs == 0:
        return "-"
    return (f"{result.rate * 100:.0f} % [{result.low * 100:.0f}, {result.high * 100:.0f}] "
            f"({result.successes}/{result.runs})")


def table(old, new, cases=DEFAULT_CASES):
    """Markdown rows: case, old rate [interval], new rate [interval], new first failure."""
    rows = ["| case | old: rate [95 % interval] (runs) | new: rate [95 % interval] (runs) | new: first failure |",
            "|---|---|---|---|"]
    for i, case in enumerate(cases):
        a = old[i] if old else None
        b = new[i] if new else None
        failure = (b.first_failure or "-") if b else "-"
        rows.append(f"| {case.name} | {_cell(a)} | {_cell(b)} | {failure} |")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=5, help="seeds per chunk (a table after each)")
    parser.add_argument("--speed", type=float, default=2.0)
    parser.add_argument("--only", choices=["old", "new"], default=None, help="run one set-up only")
    parser.add_argument("--old-c", type=float, default=REFERENCE_C, help="the old set-up's nearly-level c")
    parser.add_argument("--new-c", type=float, default=ROBUST_C, help="the new set-up's nearly-level c")
    parser.add_argument("--out", default=None, help="JSON file of every run so far (rewritten after each chunk)")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run: coarse tables (60 samples), 1 seed x 1 s, nominal and light-ball cases only")
    parser.add_argument("--cases", default=None,
                        help="comma-separated case names to run (default every case), e.g. 'J_f -20 %%,ball inertia 1.2-2.0'")
    parser.add_argument("--base-seed", type=int, default=0, help="the first seed")
    parser.add_argument("--design-ratio", default=str(DESIGN_RATIO),
                        help="the new controller's design ball inertia ratio J_b/(m R^2), or 'preset' for the "
                             f"preset's ball (1.97); default {DESIGN_RATIO}")
    parser.add_argument("--estimator-model", choices=["lab", "preset"], default="lab",
                        help="the model the loop's estimator uses: the lab's (the preset with the controller's "
                             "design ball), as rig check and rig run do, or the preset's own ball")
    args = parser.parse_args(argv)
    try:
        design_ratio = None if args.design_ratio == "preset" else float(args.design_ratio)
    except ValueError:
        parser.error(f"--design-ratio: {args.design_ratio!r} is neither a number nor 'preset'")
    cases = list(DEFAULT_CASES)
    if args.cases:
        names = [name.strip() for name in args.cases.split(",") if name.strip()]
        unknown = [name for name in names if name not in CASES]
        if unknown:
            parser.error(f"--cases: unknown case(s) {unknown}; known cases are {list(CASES)}")
        cases = [CASES[name] for name in names]
    samples = 300
    if args.quick:  # the suite's smoke run: the script's every path, not its numbers
        args.seeds, args.duration, args.chunk, samples = 1, 1.0, 1, 60
        if not args.cases:
            cases = [CASES["nominal"], CASES["ball inertia 1.2-2.0"]]
    started = time.perf_counter()
    setups = solutions(args.speed, samples=samples, old_c=args.old_c, new_c=args.new_c, design_ratio=design_ratio)
    preset_model = {}
    if args.estimator_model == "preset":
        robot = preset_robot()
        preset_model = {"robot": robot, "frame_inertia": robot.params.frame_inertia}
    print(f"plans: old nearly_level c = {args.old_c:.6g}, new c = {args.new_c:.6g} (designed for a ball of ratio "
          f"{design_ratio or 'of the preset'}), {args.speed} rad/s, estimator on the {args.estimator_model} model "
          f"(designed in {time.perf_counter() - started:.0f} s); {args.seeds} seeds x {args.duration:g} s per case",
          flush=True)
    runs = {"old": [], "new": []}
    wall = {"old": 0.0, "new": 0.0}
    order = ["new", "old"] if args.only is None else [args.only]
    for name in order:  # the new set-up first: the goal is about it
        for base in range(args.base_seed, args.base_seed + args.seeds, args.chunk):
            count = min(args.chunk, args.base_seed + args.seeds - base)
            options = dict(preset_model, **(OLD_ESTIMATOR if name == "old" else {}))
            result = preflight(setups[name], "ntnu2021", seeds=count, duration=args.duration,
                               processes=args.processes, base_seed=base, cases=cases,
                               estimator_options=options or None)
            runs[name].extend(result.runs)
            wall[name] += result.wall_time
            print(f"{name}: seeds {base}-{base + count - 1} done, {wall[name]:.0f} s wall so far", flush=True)
            summary = {key: summarize(value, cases) if value else None for key, value in runs.items()}
            print("\n".join(table(summary["old"], summary["new"], cases)), flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps({"duration": args.duration, "wall": wall, "runs": runs},
                                                     default=float))
    if runs["new"]:
        new = summarize(runs["new"], cases)
        worst = min(new, key=lambda case: case.rate)
        verdict = "PASS" if all(case.rate >= 0.95 for case in new) else "FAIL"
        print(f"\n{verdict}: goal >= 95 % in every case; the new set-up's worst case is {worst.name} "
              f"at {worst.rate * 100:.0f} % [{worst.low * 100:.0f}, {worst.high * 100:.0f}] "
              f"({len(runs['new']) // len(cases)} seeds x {args.duration:g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
