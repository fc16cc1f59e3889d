"""Robustness of the orbital stabilizer on the digital twin, with each preset's own sensors.

Run: ``python benchmarks/robustness.py [--duration 20]``. For each preset it
plans the reference orbit (2 rad/s), designs the controller on the nominal
model, and runs it lock-step on :class:`~butterfly_edu.rig.SimRig` through the
rig loop (encoder quantization, the preset's camera with its rate, noise,
latency and dropped frames, velocities from the estimator, torque saturation,
the motor's current loop and, for ``ntnu2021``, axle friction), with the
twin's frame inertia or rolling radius perturbed. It prints one row per
scenario: whether the ball kept rolling, why it stopped, the transverse
error's RMS over the second half, the slowest phi_d (negative: the ball rolled
back for a while), and the share of saturated commands.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import butterfly_edu as be  # noqa: E402
from butterfly_edu.parameters import SensorSpec  # noqa: E402
from butterfly_edu.planning import PlanRequirements, plan_orbit  # noqa: E402
from butterfly_edu.rig import SimRig, load_log, orbit_start_state, run_loop  # noqa: E402
from butterfly_edu.solution import Solution  # noqa: E402


def twin(params, frame_inertia=1.0, rolling_radius=1.0, sensors=None):
    """The twin's parameters with the frame inertia and the rolling radius scaled."""
    radius = params.rolling_radius * rolling_radius
    changes = dict(frame_inertia=params.frame_inertia * frame_inertia,
                   rail_half_gap=math.sqrt(params.ball_radius**2 - radius**2))
    if sensors is not None:
        changes["sensors"] = sensors
    return params.replace(**changes)


SCENARIOS = [
    ("nominal twin", {}),
    ("J_f +20 %", {"frame_inertia": 1.2}),
    ("J_f -20 %", {"frame_inertia": 0.8}),
    ("R +5 %", {"rolling_radius": 1.05}),
    ("R -5 %", {"rolling_radius": 0.95}),
    ("lecture camera instead", {"sensors": SensorSpec()}),
]


def run(duration=20.0, seed=3, speed=2.0, presets=("icra2015", "ntnu2021"), max_friction_usage=0.7):
    rows = []
    folder = Path(tempfile.mkdtemp())
    for preset in presets:
        robot = be.ButterflyRobot.preset(preset)
        plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=speed,
                                                                  max_friction_usage=max_friction_usage))
        solution = Solution.from_plan(robot, plan, samples=300)
        start = np.array(orbit_start_state(solution)) + np.array([0.02, 0.0, 0.0, 0.1])
        for label, change in SCENARIOS:
            if preset == "icra2015" and "sensors" in change:
                continue  # icra2015 has the lecture camera already
            rig = SimRig(be.ButterflyRobot(twin(robot.params, **change)), start, seed=seed)
            log_path = folder / f"{preset}-{len(rows)}.npz"
            # lock-step: a generous wall-clock deadline, so a busy machine cannot stop the run
            report = run_loop(rig, solution, duration, log_path=log_path, deadline=1.0, handle_signals=False)
            arrays, _ = load_log(log_path)
            truth = arrays["true_state"]
            half = truth[len(truth) // 2:]
            half = half[np.all(np.isfinite(half), axis=1)]
            transverse = np.array([solution.controller.transverse_state(*x) for x in half]) if len(half) else None
            rms = np.sqrt(np.mean(transverse**2, axis=0)) if transverse is not None else [np.nan] * 3
            finite = truth[np.all(np.isfinite(truth), axis=1)]
            rows.append((preset, label, report.status == "completed", report.reason, float(arrays["t"][-1]),
                         rms, report.saturation_share, float(finite[:, 3].min()) if len(finite) else np.nan))
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--speed", type=float, default=2.0, help="mean phi_d of the planned orbit (rad/s)")
    parser.add_argument("--preset", action="append", help="icra2015 and/or ntnu2021 (default both)")
    parser.add_argument("--max-friction", type=float, default=0.7, help="planner's friction-use bound")
    args = parser.parse_args(argv)
    print(f"{'preset':9s} {'scenario':24s} {'survives':8s} {'ran [s]':>7s} {'min phi_d':>9s} {'rms xi':>8s} "
          f"{'rms y':>8s} {'rms y_d':>8s} {'sat':>5s}  stop reason")
    presets = tuple(args.preset or ("icra2015", "ntnu2021"))
    for preset, label, survived, reason, ran, rms, saturation, slowest in run(args.duration, speed=args.speed,
                                                                     presets=presets,
                                                                     max_friction_usage=args.max_friction):
        print(f"{preset:9s} {label:24s} {'yes' if survived else 'NO':8s} {ran:7.2f} {slowest:9.2f} {rms[0]:8.3f} "
              f"{rms[1]:8.4f} {rms[2]:8.3f} {saturation:5.3f}  {reason}")


if __name__ == "__main__":
    main()
