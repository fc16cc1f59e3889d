"""How fast every ``butterfly-edu ... --help`` answers, against ``python -c pass`` in the same run.

Run: ``python benchmarks/bench_cli.py`` (``--quick`` for fewer repeats, ``--strict`` to exit 1
when a target is missed). Each command is a fresh process, as a user types it; the time is the
child's CPU time (user + system, from ``os.wait4``), which load on a shared machine inflates far
less than wall time. The target is 0.5 s per ``--help``.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

COMMAND = str(Path(sys.executable).with_name("butterfly-edu"))
HELPS = [
    [], ["info"], ["plan"], ["simulate"], ["rig"], ["rig", "run"], ["rig", "check"], ["rig", "emulate"],
    ["rig", "identify"], ["grade"], ["grade", "autograde"], ["grade", "feedback"], ["lab"],
]
TARGET = 0.5


def cpu_seconds(argv):
    """CPU time (user + system) of one run of ``argv`` and its children that it waited for."""
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited with {process.returncode}")
    return usage.ru_utime + usage.ru_stime


def best(argv, repeats):
    return min(cpu_seconds(argv) for _ in range(repeats))


def run(quick=False):
    repeats = 2 if quick else 5
    baseline = best([sys.executable, "-c", "pass"], repeats)
    rows = []
    for words in HELPS:
        ours = best([COMMAND, *words, "--help"], repeats)
        rows.append((" ".join(["butterfly-edu", *words, "--help"]), ours, ours / max(baseline, 1e-3)))
    return baseline, rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 repeats instead of 5")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a command misses the 0.5 s target")
    args = parser.parse_args(argv)
    baseline, rows = run(args.quick)
    print(f"{'command':40s} {'CPU':>8s} {'x python -c pass':>17s}  met (< {TARGET} s)")
    print(f"{'python -c pass':40s} {baseline:7.3f}s {1.0:16.1f}x")
    missed = 0
    for name, seconds, ratio in rows:
        met = seconds < TARGET
        missed += not met
        print(f"{name:40s} {seconds:7.3f}s {ratio:16.1f}x  {'yes' if met else 'NO'}")
    print(f"\n{len(rows) - missed}/{len(rows)} commands answer --help within {TARGET} s of CPU")
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
