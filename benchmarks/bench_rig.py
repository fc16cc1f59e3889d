"""Benchmarks of the rig adapter (prints a table).

- SimRig lock-step speed as a multiple of real time (sensors included), per preset;
- the full loop lock-step (estimator, supervisor, controller) on SimRig;
- against the UDP emulator (a separate process) at 1 kHz: wake-up jitter p50/p99, overruns,
  and measurement-to-command latency p99 (PC side: read to write).

Run: python benchmarks/bench_rig.py (``--quick``: 1 s runs and a 1 s UDP session, a smoke run)
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.rig import SimRig, UdpRig, orbit_start_state, run_loop
from butterfly_edu.solution import Solution


def simrig_speed(preset, seconds=3.0):
    rig = SimRig(preset)
    period = rig.spec.control_period
    steps = int(seconds / period)
    with rig:
        start = time.perf_counter()
        for _ in range(steps):
            rig.read()
            rig.write(0.0)
            rig.advance(period)
        elapsed = time.perf_counter() - start
    return steps * period / elapsed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 s runs instead of 3-5 s")
    quick = parser.parse_args(argv).quick
    seconds = 1.0 if quick else 5.0
    rows = [(f"SimRig lock-step {p} (x real time)", f"{simrig_speed(p, 1.0 if quick else 3.0):.1f}")
            for p in ("icra2015", "ntnu2021")]
    robot = be.ButterflyRobot()
    solution = Solution.from_plan(robot, plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0),
                                                       scan=15 if quick else 61), samples=200)
    path = Path(tempfile.mkdtemp()) / "plan.json"
    solution.save(path)
    start = time.perf_counter()
    report = run_loop(SimRig(robot, orbit_start_state(solution)), solution, seconds, deadline=0.05)
    rows.append(("full loop lock-step icra2015 (x real time)", f"{seconds / (time.perf_counter() - start):.1f}"))
    emulator = subprocess.Popen([sys.executable, "-m", "butterfly_edu.rig.cli", "emulate", "--port", "0"],
                                stdout=subprocess.PIPE, text=True)
    try:
        port = int(emulator.stdout.readline().strip().rsplit(":", 1)[1])
        report = run_loop(UdpRig("127.0.0.1", port, initial_state=orbit_start_state(solution)), solution, seconds,
                          deadline=0.05)
    finally:
        emulator.terminate()
        emulator.wait(timeout=5)
    rows += [
        (f"UDP loop 1 kHz, {seconds:g} s: status", report.status),
        ("  wake-up jitter p50 / p99 (us)", f"{report.lateness_p50 * 1e6:.0f} / {report.lateness_p99 * 1e6:.0f}"),
        (f"  overruns (of {seconds * 1000:.0f} cycles)", str(report.overruns)),
        ("  measurement-to-command p99 (us)", f"{report.compute_p99 * 1e6:.0f}"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"{'benchmark'.ljust(width)}  value\n{'-' * width}  -----")
    for name, value in rows:
        print(f"{name.ljust(width)}  {value}")


if __name__ == "__main__":
    main()
