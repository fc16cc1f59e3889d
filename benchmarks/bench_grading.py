"""Speed of ``butterfly-edu grade autograde`` (parallel) against nbgrader's own serial ``nbgrader autograde``.

Run: ``.venv/bin/python benchmarks/bench_grading.py [--submissions 100] [--jobs N]``.

One temporary copy of the course (``grader/``, assignment 1) gets ``--submissions``
submissions: the master notebook with a harmless comment per student, and in every
fourth two answers replaced by wrong ones (so scores differ between students). A
second, identical copy is made. Then, in the same run:

(a) :func:`butterfly_grading.autograde.autograde` on the first copy: ``--jobs`` students
    at a time, each in its own course copy under the memory/CPU-limited grading kernel,
    in long-lived nbgrader workers (``--fresh-processes``: one process per student),
    followed by the fresh-interpreter re-check and the serial merge (everything
    ``butterfly-edu grade autograde`` does);
(b) ``nbgrader autograde`` on the second copy: one process, one student after the
    other, with the course's own configuration (the same preprocessors), then the
    trusted scoring of its answer records in one interpreter (``rescore.verify``: the
    kernel only records, so without it the serial scores would be previews).

The parallel run goes first, so the serial one profits from warm file caches; the
speed-up is, if anything, understated. Both gradebooks must give every student the
same score. Targets (for 100 submissions on 2 cores, scaled per submission for other
counts): parallel under 4 min, speed-up at least 1.7x, in every one of ``--runs`` runs.

Besides the wall times, each run prints where they went (our grading phase, then the
trusted re-check and the merge; nbgrader's serial run, then its re-check), the CPU
seconds of each (every process included where the machine allows it, see
:mod:`grading_measure`) and the load average before and after: on a shared machine
other jobs stretch the wall times, not the CPU seconds. The last line is the verdict.
"""
from __future__ import annotations

import argparse
import copy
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

import nbformat  # noqa: E402

from grading_measure import CpuMeter, load_text  # noqa: E402

from butterfly_grading import adversarial  # noqa: E402
from butterfly_grading import autograde as autograde_module  # noqa: E402
from butterfly_grading.autograde import autograde  # noqa: E402
from butterfly_grading.course import STATE_DIRS, Course, release  # noqa: E402
from butterfly_grading.options import Options  # noqa: E402
from butterfly_grading.rescore import verify  # noqa: E402
from butterfly_grading.kernel import grading_environment  # noqa: E402

A1, NAME = "a1_curve_geometry", "curve_geometry"
#: Targets of the issue, for 100 submissions on 2 cores.
TARGET_SECONDS, TARGET_SUBMISSIONS, TARGET_SPEEDUP = 240.0, 100, 1.7


def build_parser():
    """The command line of the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--submissions", type=int, default=TARGET_SUBMISSIONS, help="students to grade (default 100)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="parallel autograde jobs (default: the number of cores)")
    parser.add_argument("--fresh-processes", action="store_true",
                        help="the parallel run starts one nbgrader process per student (no long-lived workers)")
    parser.add_argument("--progress", action="store_true", help="progress bar of the parallel run on stderr")
    parser.add_argument("--keep", action="store_true", help="keep the temporary courses and print where they are")
    parser.add_argument("--runs", type=int, default=1, help="whole comparisons in a row; every one must meet "
                        "the targets (default 1)")
    parser.add_argument("--strict", action="store_true", help="exit with 1 if a target is missed")
    return parser


def make_course(folder):
    """A copy of ``grader/`` without student state, with assignment 1 generated (its gradebook entry)."""
    course = Path(folder) / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db",
                                                                          *STATE_DIRS))
    release(course, [A1])
    return course


def student_notebook(master, index):
    """Student ``index``'s submission: the master with a comment; every fourth has two wrong answers."""
    notebook = copy.deepcopy(master)
    adversarial.solution_cell(notebook, "unit_tangent").source += f"\n# student {index:03d} was here"
    if index % 4 == 3:
        adversarial.wrong(notebook, "degrees_of_freedom", "centre_curve_length")
    return notebook


def write_submissions(course, count):
    """``count`` submissions in ``submitted/`` (as ``nbgrader collect`` leaves them); returns the student ids."""
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    students = [f"student{index:03d}" for index in range(count)]
    for index, student in enumerate(students):
        folder = course / "submitted" / student / A1
        folder.mkdir(parents=True)
        shutil.copyfile(course / "source" / A1 / "course_checks.py", folder / "course_checks.py")
        nbformat.write(student_notebook(master, index), folder / f"{NAME}.ipynb")
    return students


class Phases:
    """Wall and CPU seconds of named phases, read from one :class:`CpuMeter`."""

    def __init__(self, meter):
        self.meter, self.wall, self.cpu = meter, {}, {}

    def mark(self):
        return time.perf_counter(), self.meter.seconds()

    def add(self, name, since):
        wall, cpu = self.mark()
        self.wall[name] = self.wall.get(name, 0.0) + wall - since[0]
        self.cpu[name] = self.cpu.get(name, 0.0) + cpu - since[1]


class _Observed:
    """Time the calls of ``autograde``'s step functions (the re-check and the merge) as a phase of their own.

    Observation only: the functions are wrapped, called unchanged and restored afterwards. A name that
    the module no longer has is left out (the tail is then counted in the grading phase).
    """

    def __init__(self, phases, name, functions=("verify_batch", "merge")):
        self.phases, self.name = phases, name
        self.saved = {f: getattr(autograde_module, f) for f in functions if hasattr(autograde_module, f)}

    def __enter__(self):
        for attribute, function in self.saved.items():
            def timed(*args, _function=function, **kwargs):
                since = self.phases.mark()
                try:
                    return _function(*args, **kwargs)
                finally:
                    self.phases.add(self.name, since)
            setattr(autograde_module, attribute, timed)
        return self

    def __exit__(self, *exc):
        for attribute, function in self.saved.items():
            setattr(autograde_module, attribute, function)


def grade_parallel(course, jobs, progress, reuse_processes=True, phases=None):
    """Wall time of :func:`autograde` with ``jobs`` jobs and its results.

    With ``phases``: ``ours: grading`` and ``ours: re-check + merge`` (wall and CPU) are added to it.
    """
    phases = phases or Phases(CpuMeter())
    for kind in (phases.wall, phases.cpu):  # in this order in the table
        kind.setdefault("ours: grading", 0.0)
        kind.setdefault("ours: re-check + merge", 0.0)
    start = time.perf_counter()
    since = phases.mark()
    with _Observed(phases, "ours: re-check + merge"):
        results = autograde(course, A1, options=Options(jobs=jobs, progress=progress,
                                                        reuse_processes=reuse_processes))
    tail = phases.wall["ours: re-check + merge"], phases.cpu["ours: re-check + merge"]
    phases.add("ours: grading", since)
    # the grading phase is the whole run less the re-check and merge (timed inside it)
    phases.wall["ours: grading"] -= tail[0]
    phases.cpu["ours: grading"] -= tail[1]
    return time.perf_counter() - start, results


def grade_serial(course, phases=None):
    """Wall time of one plain ``nbgrader autograde`` of every submission, then the re-check of its records.

    With ``phases``: ``serial: nbgrader autograde`` and ``serial: re-check`` are added to it.
    """
    phases = phases or Phases(CpuMeter())
    start = time.perf_counter()
    since = phases.mark()
    done = subprocess.run([sys.executable, "-m", "nbgrader", "autograde", A1, "--force"], cwd=course,
                          env=grading_environment(), capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"serial nbgrader autograde in {course} failed:\n{done.stderr[-3000:]}")
    phases.add("serial: nbgrader autograde", since)
    # nbgrader's in-kernel result is a preview: the scores are the trusted scoring of the records,
    # here in one interpreter after the serial run (what `grade verify` does)
    since = phases.mark()
    verify(course, A1)
    phases.add("serial: re-check", since)
    return time.perf_counter() - start


def scores(course):
    """``{student: total score}`` of assignment 1 in a course's gradebook."""
    with Course(course).gradebook() as gb:
        return {s.student.id: s.score for s in gb.assignment_submissions(A1)}


def run(submissions, jobs, progress=False, keep=False, reuse_processes=True, meter=None):
    """Grade ``submissions`` both ways; returns a dict of the measurements and checks."""
    workdir = Path(tempfile.mkdtemp(prefix="bench-grading-"))
    own_meter = meter is None
    meter = meter or CpuMeter()
    phases = Phases(meter)
    try:
        parallel_course = make_course(workdir / "parallel")
        students = write_submissions(parallel_course, submissions)
        serial_course = workdir / "serial" / "grader"
        shutil.copytree(parallel_course, serial_course)  # identical: same gradebook, same submissions
        loads = [load_text()]
        parallel_seconds, results = grade_parallel(parallel_course, jobs, progress, reuse_processes, phases)
        loads.append(load_text())
        serial_seconds = grade_serial(serial_course, phases)
        loads.append(load_text())
        ours, theirs = scores(parallel_course), scores(serial_course)
        return dict(submissions=submissions, jobs=jobs, parallel=parallel_seconds, serial=serial_seconds,
                    workers="one process per student" if not reuse_processes else "long-lived workers",
                    graded=sum(r.status == "graded" for r in results),
                    equal=sum(s in ours and s in theirs and ours[s] == theirs[s] for s in students),
                    phases=phases, loads=loads, cpu_source=meter.source,
                    workdir=str(workdir) if keep else None)
    finally:
        if own_meter:
            meter.close()
        if not keep:
            shutil.rmtree(workdir, ignore_errors=True)


def report(measured):
    """The table and the PASS/FAIL lines of a :func:`run`; returns (text, all targets met)."""
    n, parallel, serial = measured["submissions"], measured["parallel"], measured["serial"]
    speedup = serial / parallel
    limit = TARGET_SECONDS * n / TARGET_SUBMISSIONS
    lines = [
        f"| submissions | wall time parallel (jobs={measured['jobs']}) | wall time serial nbgrader | speed-up "
        "| s/submission parallel | s/submission serial |",
        "|---|---|---|---|---|---|",
        f"| {n} | {parallel:.1f} s | {serial:.1f} s | {speedup:.2f}x | {parallel / n:.2f} | {serial / n:.2f} |",
        "",
        f"parallel run: {measured['workers']}; graded by it: {measured['graded']}/{n}; "
        f"same score in both gradebooks: {measured['equal']}/{n}",
    ]
    phases = measured.get("phases")
    if phases is not None:
        lines += ["", "| phase | wall s | CPU s | CPU s/submission |", "|---|---|---|---|"]
        lines += [f"| {name} | {phases.wall[name]:.1f} | {phases.cpu[name]:.1f} | {phases.cpu[name] / n:.2f} |"
                  for name in phases.wall]
        ours = sum(v for k, v in phases.cpu.items() if k.startswith("ours"))
        theirs = sum(v for k, v in phases.cpu.items() if k.startswith("serial"))
        lines.append(f"CPU seconds, ours / serial: {ours:.1f} / {theirs:.1f} = {ours / max(theirs, 1e-9):.2f} "
                     f"({measured['cpu_source']})")
    if measured.get("loads"):
        lines.append("before the parallel run, after it, after the serial run: " + "; ".join(measured["loads"]))
    checks = [(f"parallel under {limit:.0f} s ({TARGET_SECONDS:.0f} s per {TARGET_SUBMISSIONS} submissions)",
               parallel < limit),
              (f"speed-up at least {TARGET_SPEEDUP}x", speedup >= TARGET_SPEEDUP),
              ("every score equal to serial nbgrader's", measured["equal"] == n)]
    lines += [f"{'PASS' if ok else 'FAIL'}: {text}" for text, ok in checks]
    if measured.get("workdir"):
        lines.append(f"courses kept in {measured['workdir']}")
    return "\n".join(lines), all(ok for _, ok in checks)


def main(argv=None):
    """Run the benchmark from the command line; returns the exit code."""
    options = build_parser().parse_args(argv)
    if options.submissions < 1 or options.jobs < 1 or options.runs < 1:
        raise SystemExit("bench_grading: --submissions, --jobs and --runs must be at least 1")
    print(f"grading {options.submissions} submissions of {A1}: parallel ({options.jobs} jobs), then serial nbgrader; "
          f"{os.cpu_count()} cores; {options.runs} run(s)", flush=True)
    meter = CpuMeter()
    verdicts = []
    try:
        for number in range(options.runs):
            text, met = report(run(options.submissions, options.jobs, options.progress, options.keep,
                                   reuse_processes=not options.fresh_processes, meter=meter))
            print(f"\n## run {number + 1} of {options.runs}\n{text}", flush=True)
            verdicts.append(met)
    finally:
        meter.close()
    met = all(verdicts)
    print(f"\nVERDICT: {'PASS' if met else 'FAIL'} ({sum(verdicts)} of {len(verdicts)} runs met every target)")
    return 1 if options.strict and not met else 0


if __name__ == "__main__":
    sys.exit(main())
