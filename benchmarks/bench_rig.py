"""Benchmarks of the rig adapter (prints a table).

- SimRig lock-step speed as a multiple of real time (sensors included), per preset;
- the full loop lock-step (estimator, supervisor, controller) on SimRig;
- against the UDP emulator (a separate process) at 1 kHz: wake-up jitter p50/p99, overruns,
  and measurement-to-command latency p99 (PC side: read to write).

Run: python benchmarks/bench_rig.py
"""
from __future__ import annotations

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


def main():
    rows = [(f"SimRig lock-step {p} (x real time)", f"{simrig_speed(p):.1f}") for p in ("icra2015", "ntnu2021")]
    robot = be.ButterflyRobot()
    solution = Solution.from_plan(robot, plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0)), samples=200)
    path = Path(tempfile.mkdtemp()) / "plan.json"
    solution.save(path)
    start = time.perf_counter()
    report = run_loop(SimRig(robot, orbit_start_state(solution)), solution, 5.0, deadline=0.05)
    rows.append(("full loop lock-step icra2015 (x real time)", f"{5.0 / (time.perf_counter() - start):.1f}"))
    emulator = subprocess.Popen([sys.executable, "-m", "butterfly_edu.rig.cli", "emulate", "--port", "0"],
                                stdout=subprocess.PIPE, text=True)
    try:
        port = int(emulator.stdout.readline().strip().rsplit(":", 1)[1])
        report = run_loop(UdpRig("127.0.0.1", port, initial_state=orbit_start_state(solution)), solution, 5.0,
                          deadline=0.05)
    finally:
        emulator.terminate()
        emulator.wait(timeout=5)
    rows += [
        ("UDP loop 1 kHz, 5 s: status", report.status),
        ("  wake-up jitter p50 / p99 (us)", f"{report.lateness_p50 * 1e6:.0f} / {report.lateness_p99 * 1e6:.0f}"),
        ("  overruns (of 5000 cycles)", str(report.overruns)),
        ("  measurement-to-command p99 (us)", f"{report.compute_p99 * 1e6:.0f}"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"{'benchmark'.ljust(width)}  value\n{'-' * width}  -----")
    for name, value in rows:
        print(f"{name.ljust(width)}  {value}")


if __name__ == "__main__":
    main()
