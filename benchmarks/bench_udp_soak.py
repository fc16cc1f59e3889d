"""Soak of the UDP link: back-to-back sessions on one ``butterfly-edu rig emulate``, with deadline figures.

A lab session must run, stop and run again for minutes. This runs ``--sessions``
sessions of ``--seconds`` each (default 20 x 60 s) of the icra2015 reference
solution through :class:`~butterfly_edu.rig.udp.UdpRig` at 1 kHz against one
emulator process, and prints per session: status, cycles, missed deadlines
(cycles whose work ended after the next tick), wake-up lateness p99 and worst,
measurement-to-command p99 and worst, and the worst cycle latency (lateness +
compute). The baseline in the same run: ``--baseline-sessions`` sessions with
the client at normal scheduling priority (no ``SCHED_FIFO``), against the same
emulator.

Run: ``python benchmarks/bench_udp_soak.py`` (20 x 60 s, about 21 min), or
``--quick`` (3 x 3 s and one baseline session, about 20 s).
"""
from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import butterfly_edu as be  # noqa: E402
from butterfly_edu.planning import PlanRequirements, plan_orbit  # noqa: E402
from butterfly_edu.rig import UdpRig, load_log, orbit_start_state, run_loop  # noqa: E402
from butterfly_edu.solution import Solution  # noqa: E402

#: Controller deadline of the soak: only a hung controller stops a session; lateness is measured, not fatal.
DEADLINE = 0.05


def session(port, solution, seconds, log_path, realtime_priority=True):
    """One session: ``(report, row dict)``."""
    rig = UdpRig("127.0.0.1", port, initial_state=orbit_start_state(solution), connect_timeout=10.0,
                 realtime_priority=realtime_priority)
    report = run_loop(rig, solution, seconds, deadline=DEADLINE, log_path=log_path)
    if report.cycles == 0:  # it never connected: nothing to measure
        return report, {"status": f"{report.status}: {report.reason}", "scheduling": rig.scheduling, "cycles": 0,
                        "missed": 0, "late_p99": 0.0, "late_max": 0.0, "m2c_p99": 0.0, "m2c_max": 0.0,
                        "worst_cycle": 0.0, "own_stalls": 0}
    arrays, _ = load_log(log_path)
    lateness = np.abs(arrays["lateness"][np.isfinite(arrays["lateness"])])
    compute = arrays["compute_time"][np.isfinite(arrays["compute_time"])]
    # The last cycle of a stopped run has no compute time: its lateness still counts.
    cycle = np.fmax(arrays["lateness"], arrays["lateness"] + arrays["compute_time"])
    cycle = cycle[np.isfinite(cycle)]
    return report, {
        "status": report.status if report.ok else f"{report.status}: {report.reason}",
        "scheduling": rig.scheduling.split(" (")[0],
        "cycles": report.cycles,
        "missed": report.overruns,
        "late_p99": np.percentile(lateness, 99) * 1e3 if lateness.size else 0.0,
        "late_max": lateness.max() * 1e3 if lateness.size else 0.0,
        "m2c_p99": np.percentile(compute, 99) * 1e3 if compute.size else 0.0,
        "m2c_max": compute.max() * 1e3 if compute.size else 0.0,
        "worst_cycle": cycle.max() * 1e3 if cycle.size else 0.0,
        "own_stalls": rig.stats["own stalls"],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--baseline-sessions", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="3 sessions of 3 s, one baseline session")
    args = parser.parse_args(argv)
    # SIGTERM ends the benchmark through its finally blocks, so the emulator process goes with it.
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))
    if args.quick:
        args.sessions, args.seconds, args.baseline_sessions = 3, 3.0, 1
    robot = be.ButterflyRobot()
    solution = Solution.from_plan(robot, plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0)),
                                  samples=200)
    folder = Path(tempfile.mkdtemp(prefix="udp-soak-"))
    script = Path(sys.executable).with_name("butterfly-edu")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "butterfly_edu.cli"]
    emulator = subprocess.Popen([*command, "rig", "emulate", "--port", "0"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    rows = []
    started = time.perf_counter()
    try:
        port = int(emulator.stdout.readline().strip().rsplit(":", 1)[1])
        plan = [("soak", True)] * args.sessions + [("baseline", False)] * args.baseline_sessions
        for i, (kind, priority) in enumerate(plan):
            report, row = session(port, solution, args.seconds, folder / f"s{i}.npz", realtime_priority=priority)
            rows.append((kind, i, row))
            print(f"{kind} session {i}: {row['status']}, {row['missed']} missed deadlines, worst cycle "
                  f"{row['worst_cycle']:.2f} ms", file=sys.stderr, flush=True)
            if report.status == "interrupted":  # Ctrl-C or SIGTERM ends the session and the benchmark
                break
    finally:
        emulator.terminate()
        try:
            _, err = emulator.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            emulator.kill()
            _, err = emulator.communicate()
    print(f"UDP soak: {args.sessions} sessions x {args.seconds:g} s on one rig emulate, 1 kHz, "
          f"controller deadline {DEADLINE * 1e3:g} ms; {time.perf_counter() - started:.0f} s wall")
    print()
    print("| run | session | client scheduling | status | cycles | missed deadlines | lateness p99 / max (ms) | "
          "measurement-to-command p99 / max (ms) | worst cycle (ms) | own stalls |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kind, i, r in rows:
        print(f"| {kind} | {i} | {r['scheduling']} | {r['status']} | {r['cycles']} | {r['missed']} | "
              f"{r['late_p99']:.2f} / {r['late_max']:.2f} | {r['m2c_p99']:.2f} / {r['m2c_max']:.2f} | "
              f"{r['worst_cycle']:.2f} | {r['own_stalls']} |")
    print()
    for kind in ("soak", "baseline"):
        chosen = [r for k, _, r in rows if k == kind]
        if not chosen:
            continue
        completed = sum(r["status"] == "completed" for r in chosen)
        cycles = sum(r["cycles"] for r in chosen)
        missed = sum(r["missed"] for r in chosen)
        print(f"{kind}: {completed}/{len(chosen)} sessions completed; missed deadlines {missed} of {cycles} cycles "
              f"({missed / max(cycles, 1) * 100:.3f} %); worst cycle {max(r['worst_cycle'] for r in chosen):.2f} ms; "
              f"worst lateness p99 {max(r['late_p99'] for r in chosen):.2f} ms")
    summary = [line for line in err.splitlines() if line.startswith("rig emulate: ") and "sessions (" in line]
    print(f"emulator: {summary[-1][len('rig emulate: '):] if summary else 'no summary (it did not exit cleanly)'}")
    frozen = [line for line in err.splitlines() if "frozen for" in line]
    if frozen:
        print(f"emulator loop frozen {len(frozen)} times for > 20 ms, e.g. {frozen[0][len('rig emulate: '):]}")
    soak = [r for k, _, r in rows if k == "soak"]
    ok = all(r["status"] == "completed" for r in soak)
    print("PASS: every soak session completed" if ok else "FAIL: a soak session did not complete")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
