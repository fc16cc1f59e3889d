"""Cost of the bubblewrap sandbox per submission: ``grade autograde`` against ``--unsandboxed``, same run.

Run: ``.venv/bin/python benchmarks/bench_sandbox.py [--submissions 12] [--rounds 2] [--jobs N] [--quick]``.

Two identical copies of the course (assignment 1, the submissions of ``bench_grading.py``:
the master with a comment per student, every fourth with two wrong answers) are graded
by :func:`butterfly_grading.autograde.autograde`, one sandboxed and one ``sandboxed=False``,
alternating ``--rounds`` times (sandboxed first in odd rounds, second in even ones, so
that a drift in the machine's load falls on both). Each grading starts from a fresh copy.
Measured: wall time per submission, and CPU seconds per submission where a cgroup can
count them (:mod:`grading_measure`: bwrap's monitor exits as soon as its init reports the
kernel's exit status, before reaping it, so the kernel's CPU seconds never reach this
process's ``RUSAGE_CHILDREN``; without the cgroup the CPU line is left out). The CPU ratio
does not depend on what else the machine runs; the wall ratio does. The load average is
printed before and after. Both must give every student the same score. Second table: what the
sandbox adds to each kernel, start to ready and shutdown of one grading kernel, sandboxed
and not, alternating ``--kernels`` times. Target of the issue: the sandbox costs at most
10 % per submission. ``--quick``: 2 submissions, one round, 2 kernels (a smoke run, about 30 s).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_grading import make_course, scores, write_submissions  # noqa: E402
from grading_measure import CpuMeter, load_text  # noqa: E402

from butterfly_grading import sandbox  # noqa: E402
from butterfly_grading.autograde import autograde  # noqa: E402
from butterfly_grading.options import Options  # noqa: E402

#: At most this much slower per submission with the sandbox (the issue's target).
TARGET_OVERHEAD = 0.10


def build_parser():
    """The command line of the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--submissions", type=int, default=12, help="students per grading (default 12)")
    parser.add_argument("--rounds", type=int, default=2, help="gradings of each kind, alternating (default 2)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel jobs (default: cores)")
    parser.add_argument("--kernels", type=int, default=8, help="kernel starts of each kind (default 8)")
    parser.add_argument("--quick", action="store_true", help="2 submissions, one round, 2 kernels: a smoke run")
    parser.add_argument("--strict", action="store_true", help="exit with 1 if the target is missed")
    return parser


def grade(template, workdir, sandboxed, jobs, meter):
    """Grade a fresh copy of ``template``: (wall seconds, CPU seconds, scores, statuses)."""
    course = Path(tempfile.mkdtemp(prefix="sandboxed-" if sandboxed else "unsandboxed-", dir=workdir)) / "grader"
    shutil.copytree(template, course)
    wall, cpu = time.perf_counter(), meter.seconds()
    results = autograde(course, "a1_curve_geometry",
                        options=Options(jobs=jobs, progress=False, sandboxed=sandboxed))
    wall, cpu = time.perf_counter() - wall, meter.seconds() - cpu
    statuses = {r.student: (r.status, r.sandbox) for r in results}
    return wall, cpu, scores(course), statuses


def kernel_round_trip(workdir, sandboxed):
    """Seconds from starting one grading kernel to its first reply, and for its shutdown."""
    from jupyter_client.manager import KernelManager

    from butterfly_grading.kernel import KERNEL_NAME, install_grading_kernel

    folder = Path(tempfile.mkdtemp(prefix="kernel-", dir=workdir))
    (folder / "nb").mkdir()
    (folder / "s" / "rt").mkdir(parents=True)
    install_grading_kernel(folder / "jupyter", sandbox={"root": folder, "public": {}} if sandboxed else None)
    os.environ["JUPYTER_PATH"] = str(folder / "jupyter")
    settings = dict(transport="ipc", connection_file=str(folder / "s" / "rt" / "kernel.json"),
                    ip=str(folder / "s" / "rt" / "kernel-ipc"))
    manager = KernelManager(kernel_name=KERNEL_NAME, **settings)
    start = time.perf_counter()
    manager.start_kernel(cwd=str(folder / "nb"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = manager.client()
    client.start_channels()
    client.wait_for_ready(timeout=120)
    client.execute_interactive("import sympy, numpy", timeout=120)
    ready = time.perf_counter()
    client.stop_channels()
    manager.shutdown_kernel(now=True)  # as autograde ends its kernels (--Execute.shutdown_kernel=immediate)
    return ready - start, time.perf_counter() - ready


def kernels(count):
    """``{sandboxed: [(ready, shutdown), ...]}`` of ``count`` alternating kernel starts of each kind."""
    workdir = Path(tempfile.mkdtemp(prefix="bench-kernels-"))
    lease = sandbox.UidLease(1)
    os.environ[sandbox.UID_VARIABLE] = str(lease.uids[0])
    try:
        measured = {True: [], False: []}
        for index in range(count):
            for sandboxed in ((True, False) if index % 2 == 0 else (False, True)):
                measured[sandboxed].append(kernel_round_trip(workdir, sandboxed))
        return measured
    finally:
        lease.release()
        shutil.rmtree(workdir, ignore_errors=True)


def run(submissions, rounds, jobs):
    """Grade both ways; returns the per-kind lists of wall seconds and the kinds seen."""
    reason = sandbox.probe()
    if reason:
        raise SystemExit(f"bench_sandbox: no usable sandbox ({reason})")
    workdir = Path(tempfile.mkdtemp(prefix="bench-sandbox-"))
    meter = CpuMeter()
    loads = [load_text()]
    try:
        template = make_course(workdir / "template")
        write_submissions(template, submissions)
        measured, cpu = {True: [], False: []}, {True: [], False: []}
        reference, kinds = None, set()
        for index in range(rounds):
            for sandboxed in ((True, False) if index % 2 == 0 else (False, True)):
                wall, seconds, points, statuses = grade(template, workdir, sandboxed, jobs, meter)
                measured[sandboxed].append(wall)
                cpu[sandboxed].append(seconds)
                reference = reference or points
                if points != reference:
                    raise SystemExit(f"bench_sandbox: scores differ between runs: {points} != {reference}")
                kinds |= {kind for _, kind in statuses.values()}
                bad = {s: st for s, (st, _) in statuses.items() if st != "graded"}
                if bad:
                    raise SystemExit(f"bench_sandbox: not all graded ({'sandboxed' if sandboxed else 'unsandboxed'}): {bad}")
        loads.append(load_text())
        return dict(submissions=submissions, rounds=rounds, jobs=jobs, measured=measured, kinds=sorted(kinds),
                    cpu=cpu if meter.complete else None, loads=loads)
    finally:
        meter.close()
        shutil.rmtree(workdir, ignore_errors=True)


def report(result, kernel_times):
    """The two tables and the verdict; returns True if the target holds (median ratio of the rounds)."""
    n = result["submissions"]
    lines = [f"{n} submissions of a1, {result['jobs']} jobs, {result['rounds']} round(s) each, alternating; "
             f"sandbox kinds seen: {', '.join(result['kinds'])}",
             f"{'':<12} {'wall s/submission: best':>24} {'mean':>8}"]
    best = {}
    for sandboxed, label in ((True, "bwrap"), (False, "unsandboxed")):
        walls = [w / n for w in result["measured"][sandboxed]]
        best[sandboxed] = min(walls)
        lines.append(f"{label:<12} {min(walls):>24.2f} {sum(walls) / len(walls):>8.2f}   rounds: "
                     + " ".join(f"{w:.2f}" for w in walls))
    # each round grades both kinds back to back: its ratio sees the same machine load on both sides
    paired = sorted(a / b for a, b in zip(result["measured"][True], result["measured"][False]))
    ratio = paired[len(paired) // 2] if len(paired) % 2 else (paired[len(paired) // 2 - 1] + paired[len(paired) // 2]) / 2
    ok = ratio <= 1 + TARGET_OVERHEAD
    lines.append(f"sandbox / unsandboxed wall per submission, median of the rounds' ratios "
                 f"({', '.join(f'{p:.3f}' for p in paired)}): {ratio:.3f}; target <= {1 + TARGET_OVERHEAD:.2f}: "
                 f"{'PASS' if ok else 'FAIL'}")
    cpu_ratio = None
    if result.get("cpu"):
        for sandboxed, label in ((True, "bwrap"), (False, "unsandboxed")):
            seconds = [c / n for c in result["cpu"][sandboxed]]
            lines.append(f"{label:<12} CPU s/submission: " + " ".join(f"{c:.2f}" for c in seconds))
        cpu_paired = sorted(a / b for a, b in zip(result["cpu"][True], result["cpu"][False]))
        cpu_ratio = _median(cpu_paired)
        lines.append(f"sandbox / unsandboxed CPU per submission (every process counted), median of the rounds' "
                     f"ratios ({', '.join(f'{p:.3f}' for p in cpu_paired)}): {cpu_ratio:.3f}; target <= "
                     f"{1 + TARGET_OVERHEAD:.2f}: {'PASS' if cpu_ratio <= 1 + TARGET_OVERHEAD else 'FAIL'}")
    lines.append("before the first grading and after the last: " + "; ".join(result.get("loads", [])))
    lines.append("")
    lines.append(f"one grading kernel, {len(kernel_times[True])} starts of each kind: median seconds")
    lines.append(f"{'':<12} {'start to ready':>16} {'shutdown':>10}")
    median = {}
    for sandboxed, label in ((True, "bwrap"), (False, "unsandboxed")):
        ready = sorted(r for r, _ in kernel_times[sandboxed])
        down = sorted(d for _, d in kernel_times[sandboxed])
        median[sandboxed] = (ready[len(ready) // 2], down[len(down) // 2])
        lines.append(f"{label:<12} {median[sandboxed][0]:>16.3f} {median[sandboxed][1]:>10.3f}")
    added = sum(median[True]) - sum(median[False])
    lines.append(f"the sandbox adds {added:+.3f} s per kernel = {added / best[False]:+.1%} of an unsandboxed "
                 "submission's wall time")
    lines.append("")
    lines.append(f"VERDICT: {'PASS' if ok else 'FAIL'} (the sandbox costs {ratio - 1:+.1%} wall per submission"
                 + (f", {cpu_ratio - 1:+.1%} CPU" if cpu_ratio is not None else "") + f"; target <= +{TARGET_OVERHEAD:.0%})")
    print("\n".join(lines))
    return ok


def _median(values):
    values = sorted(values)
    middle = len(values) // 2
    return values[middle] if len(values) % 2 else (values[middle - 1] + values[middle]) / 2


def main(argv=None):
    args = build_parser().parse_args(argv)
    submissions, rounds, count = (2, 1, 2) if args.quick else (args.submissions, args.rounds, args.kernels)
    kernel_times = kernels(count)
    ok = report(run(submissions, rounds, args.jobs), kernel_times)
    return 1 if args.strict and not ok else 0


if __name__ == "__main__":
    sys.exit(main())
