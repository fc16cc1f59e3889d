#!/usr/bin/env python3
"""Grading capacity: how long ``butterfly-edu grade autograde`` takes for a class, per assignment.

Run from the repository root with the course venv::

    .venv/bin/python deploy/jupyterhub/grading_capacity.py [--submissions 20] [--jobs 2] [--class-size 200]

For each assignment, a temporary copy of ``grader/`` gets ``--submissions`` submissions (the
master's own files, so each must score full marks), and the public command
``butterfly-edu grade --course COPY autograde A --jobs J`` grades them (an item that is graded by hand
in formgrader, as in a5, is reported for every student and accepted). Measured: its wall time and
the CPU time of it and all its descendants (nbgrader workers, sandboxed kernels, the re-check), from a
cgroup of its own. Projected to
``--class-size`` students:

- on this machine: wall time scaled by class-size / submissions (the per-student work dominates;
  the fixed start-up is included, so this slightly overstates), and, for a machine like this one
  but idle, CPU seconds per submission x class size / its cores;
- on a grading server with ``--target-cores`` cores: CPU seconds per submission x class size /
  cores, i.e. ideal scaling with one job per core (the serial merge into the gradebook, a few ms per
  student, is ignored). On a loaded machine the wall time is inflated but the CPU time is not, which
  is why the projection uses CPU time.

Prints a Markdown table (paste into deploy/jupyterhub/README.md). Exit code 1 when a submission is
not graded with full marks.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: What a course copy leaves out (student state of the repository's own grader/).
STATE = ("__pycache__", "gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "release")


CPUACCT = Path("/sys/fs/cgroup/cpuacct")


class CpuMeter:
    """CPU seconds of a command and everything it starts.

    A cgroup v1 ``cpuacct`` group of its own when one can be made (root): it counts every
    descendant, also those never waited for. Otherwise ``RUSAGE_CHILDREN``, which misses processes
    whose parent did not wait for them (it undercounts), and the table says so.
    """

    def __init__(self):
        self.group = None
        if CPUACCT.is_dir() and os.access(CPUACCT, os.W_OK):
            self.group = CPUACCT / f"grading-capacity-{os.getpid()}"
            self.group.mkdir(exist_ok=True)
        self.method = "cgroup cpuacct" if self.group else "RUSAGE_CHILDREN (undercounts)"

    def preexec(self):
        if self.group:
            (self.group / "cgroup.procs").write_text(str(os.getpid()))

    def seconds(self):
        if self.group:
            return int((self.group / "cpuacct.usage").read_text()) / 1e9
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    def close(self):
        if self.group:
            try:
                self.group.rmdir()
            except OSError:
                pass


METER = None


def children_cpu():
    return METER.seconds()


def grade_command(course, *args):
    return [str(Path(sys.executable).with_name("butterfly-edu")), "grade", "--course", str(course), *args]


def measure(assignment, submissions, jobs, workdir):
    """(wall s, CPU s, all full marks?) of autograding ``submissions`` copies of the master."""
    course = workdir / assignment / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(*STATE))
    shutil.copytree(ROOT / "exercises", course.parent / "exercises", ignore=shutil.ignore_patterns(*STATE))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ.get('PATH', '/usr/bin:/bin')}"}
    done = subprocess.run(grade_command(course, "release", assignment), capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"release {assignment} failed: {done.stderr.strip()[-500:]}")
    for index in range(submissions):
        target = course / "submitted" / f"student{index:03d}" / assignment
        shutil.copytree(course / "source" / assignment, target, ignore=shutil.ignore_patterns(*STATE))
    cpu, started = children_cpu(), time.perf_counter()
    done = subprocess.run(grade_command(course, "autograde", assignment, "--jobs", str(jobs), "--no-progress"),
                          capture_output=True, text=True, env=env, preexec_fn=METER.preexec)
    wall, cpu = time.perf_counter() - started, children_cpu() - cpu
    # an assignment with an item graded by hand (a5) exits with 3 and names it for every student
    attention = [line for line in done.stdout.splitlines() if line.startswith("  ") and ": " in line]
    by_hand = done.returncode == 3 and attention and all("to grade by hand" in line for line in attention)
    full = (done.returncode == 0 and _all_full_marks(course, assignment, submissions)) or bool(by_hand)
    if not full:
        print(f"{assignment}: not every submission got full marks (exit {done.returncode}):\n"
              f"{done.stdout[-1500:]}\n{done.stderr[-1500:]}", file=sys.stderr)
    return wall, cpu, full


def _all_full_marks(course, assignment, submissions):
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{course / 'gradebook.db'}", course_id="butterfly-edu") as gradebook:
        graded = [(s.score, s.max_score) for s in gradebook.assignment_submissions(assignment)]
    return len(graded) == submissions and all(abs(score - top) < 1e-9 for score, top in graded)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--submissions", type=int, default=20, help="submissions per assignment (default 20)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="autograde jobs (default: cores)")
    parser.add_argument("--class-size", type=int, default=200, help="students to project to (default 200)")
    parser.add_argument("--target-cores", type=int, default=16, help="cores of the grading server (default 16)")
    parser.add_argument("--assignments", nargs="*", help="default: every assignment in grader/source")
    args = parser.parse_args(argv)
    global METER
    METER = CpuMeter()
    assignments = args.assignments or sorted(p.name for p in (ROOT / "grader" / "source").iterdir() if p.is_dir())
    n, size, cores = args.submissions, args.class_size, args.target_cores
    print(f"{n} submissions per assignment, --jobs {args.jobs}, on {os.cpu_count()} cores "
          f"(load average {os.getloadavg()[0]:.1f} at the start); CPU time by {METER.method}\n")
    here_cores = os.cpu_count() or 1
    print(f"| assignment | wall, {n} subs | CPU s / sub | {size} subs here (wall x {size}/{n}) "
          f"| {size} subs on {here_cores} idle cores (CPU/sub x {size}/{here_cores}) "
          f"| {size} subs on {cores} cores (CPU/sub x {size}/{cores}) |")
    print("|---|---|---|---|---|---|")
    ok, totals = True, [0.0, 0.0, 0.0]
    with tempfile.TemporaryDirectory(prefix="grading-capacity-") as workdir:
        for assignment in assignments:
            wall, cpu, full = measure(assignment, n, args.jobs, Path(workdir))
            ok &= full
            here, idle, there = wall * size / n, cpu / n * size / here_cores, cpu / n * size / cores
            totals[0] += here
            totals[1] += idle
            totals[2] += there
            print(f"| {assignment}{'' if full else ' (NOT all full marks)'} | {wall:.0f} s | {cpu / n:.1f} "
                  f"| {here / 60:.0f} min | {idle / 60:.0f} min | {there / 60:.1f} min |", flush=True)
    print(f"| all {len(assignments)} | | | {totals[0] / 60:.0f} min | {totals[1] / 60:.0f} min "
          f"| {totals[2] / 60:.1f} min |")
    print(f"(load average {os.getloadavg()[0]:.1f} at the end)")
    METER.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
