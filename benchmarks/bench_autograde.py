"""Autograde time of one full submission per assignment against the same notebook with trivial tests.

Run: ``python benchmarks/bench_autograde.py [--repeat 2] [--assignments a1_curve_geometry ...]``.

For every assignment a temporary copy of the course gets a twin assignment
``<assignment>_trivial``: the same cells and the same solution code, but every
test cell is ``assert True`` with the same points. The master notebook is
submitted to both and graded by nbgrader's own ``nbgrader autograde`` (one
process per call, the course's configuration) followed by the trusted scoring of
its answer records (``butterfly_grading.rescore.verify``: a fresh interpreter runs the
checks; the kernel only records), alternating the two so that machine noise hits both
alike; the best of ``--repeat`` runs counts. The ratio full/trivial is the cost of
the hidden tests (target: at most 1.3). ``--students K`` grades K copies of the master per
variant in each run instead of one: the start-up of nbgrader and of the re-check is then shared, as
in a class, and the ratio shows the steady cost per submission (the target is stated for one).

Each row also gives the two parts of the time (nbgrader's run, whose kernel records the
answers, and the re-check that scores them) and the CPU seconds of both variants (best of
the runs, every process counted where :mod:`grading_measure` can): their ratio does not
depend on what else the machine runs. The course copy's caches of the re-check (the library's call
graph, and the references the checks compute from hidden inputs alone) are built before the timed
runs (:func:`warm_caches`: one untimed grading of the master), as any grading after the first one
since the library changed finds them. The load average is printed before and after; the
last line is the verdict (every assignment within the target by wall time).
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "grader"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import build_sources  # noqa: E402
from grading_measure import CpuMeter, load_text  # noqa: E402

TARGET = 1.3


def _trivial_copy(notebook):
    """The notebook with every test cell replaced by ``assert True`` (same grade ids and points)."""
    trivial = nbformat.from_dict(notebook)
    for cell in trivial.cells:
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("grade") and cell.cell_type == "code":
            cell.source = "assert True"
    return trivial


def prepare(workdir, assignment, students=1):
    """A course copy with the assignment, its trivial twin, and the master submitted to both by ``students``."""
    course = workdir / assignment / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db"))
    name = build_sources.ASSIGNMENTS[assignment][0]
    master = nbformat.read(course / "source" / assignment / f"{name}.ipynb", as_version=4)
    trivial = f"{assignment}_trivial"
    trivial_notebook = _trivial_copy(master)
    shutil.copytree(course / "source" / assignment, course / "source" / trivial)
    nbformat.write(trivial_notebook, course / "source" / trivial / f"{name}.ipynb")
    for variant, notebook in ((assignment, master), (trivial, trivial_notebook)):
        _nbgrader(course, "generate_assignment", variant, "--force")
        for index in range(students):
            folder = course / "submitted" / ("student" if index == 0 else f"student{index}") / variant
            folder.mkdir(parents=True)
            nbformat.write(notebook, folder / f"{name}.ipynb")
            shutil.copyfile(course / "source" / assignment / "course_checks.py", folder / "course_checks.py")
    warm_caches(course, assignment)
    return course, trivial


def warm_graph_cache(course):
    """Build the course's call-graph cache, as the first grading after a library change leaves it.

    Every later re-check reads it; without this the first timed run would pay the build (about 0.5 s
    of CPU) and the second not, so best-of-runs would hide that difference instead of stating it.
    """
    from butterfly_grading.library_calls import call_graph, use_graph_cache
    from butterfly_grading.rescore import graph_cache_folder

    use_graph_cache(graph_cache_folder(course))
    try:
        call_graph()
    finally:
        use_graph_cache(None)


def warm_caches(course, assignment):
    """Build the course's re-check caches, as the first grading after a library change leaves them.

    The call graph (:func:`warm_graph_cache`), then one untimed grading of the master and its
    re-check: it writes the values the checks compute from hidden inputs alone
    (``checks/hidden_values.py``, about 2 s of CPU for a4 when they are missing).
    """
    from butterfly_grading.rescore import verify

    warm_graph_cache(course)
    _nbgrader(course, "autograde", assignment, "--force")
    verify(course, assignment)


def _nbgrader(course, *args):
    done = subprocess.run([sys.executable, "-m", "nbgrader", *args], cwd=course, capture_output=True, text=True,
                          env=build_sources.nbgrader_env(), timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"nbgrader {' '.join(args)} failed in {course}:\n{done.stderr[-3000:]}")


def timed_autograde(course, assignment, meter):
    """``(wall, nbgrader's part of it, CPU seconds)`` of one autograde and re-check of ``assignment``."""
    from butterfly_grading.rescore import verify

    start, cpu = time.perf_counter(), meter.seconds()
    _nbgrader(course, "autograde", assignment, "--force")
    nbgrader = time.perf_counter() - start
    verify(course, assignment)  # the scores: the checks run here, on the records (none for the trivial twin)
    return time.perf_counter() - start, nbgrader, meter.seconds() - cpu


def run(assignments, repeat, meter=None, students=1):
    """One row per assignment: (assignment, best full, best trivial, wall ratio, details)."""
    rows = []
    meter = meter or CpuMeter()
    with tempfile.TemporaryDirectory() as tmp:
        for assignment in assignments:
            course, trivial = prepare(Path(tmp), assignment, students)
            full, baseline = [], []
            for _ in range(repeat):  # alternate, so that load changes hit both
                full.append(timed_autograde(course, assignment, meter))
                baseline.append(timed_autograde(course, trivial, meter))
            best_full, best_trivial = min(full), min(baseline)
            details = dict(full_nbgrader=best_full[1], trivial_nbgrader=best_trivial[1],
                           full_cpu=min(c for _, _, c in full), trivial_cpu=min(c for _, _, c in baseline))
            rows.append((assignment, best_full[0], best_trivial[0], best_full[0] / best_trivial[0], details))
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="runs of each variant; the best counts (default 2)")
    parser.add_argument("--assignments", nargs="+", default=list(build_sources.ASSIGNMENTS),
                        choices=list(build_sources.ASSIGNMENTS), metavar="ASSIGNMENT")
    parser.add_argument("--students", type=int, default=1,
                        help="submissions of the master per variant, graded in one run (default 1: the issue's measure; "
                             "more share nbgrader's and the re-check's start-up between them, as a class does)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: one run of assignment a2 only")
    parser.add_argument("--strict", action="store_true", help="exit with 1 if an assignment misses the target")
    arguments = parser.parse_args(argv)
    if arguments.quick:
        arguments.repeat, arguments.assignments = 1, [a for a in build_sources.ASSIGNMENTS if a.startswith("a2")]
    meter = CpuMeter()
    before = load_text()
    try:
        rows = run(arguments.assignments, arguments.repeat, meter, max(1, arguments.students))
    finally:
        meter.close()
    print(f"| assignment | full autograde (s) | of it nbgrader / re-check | trivial tests (s) | of it nbgrader / "
          f"re-check | ratio | target <= {TARGET} | CPU s full / trivial | CPU ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    for assignment, full, baseline, ratio, d in rows:
        print(f"| {assignment} | {full:.1f} | {d['full_nbgrader']:.1f} / {full - d['full_nbgrader']:.1f} | {baseline:.1f} "
              f"| {d['trivial_nbgrader']:.1f} / {baseline - d['trivial_nbgrader']:.1f} | {ratio:.2f} "
              f"| {'PASS' if ratio <= TARGET else 'FAIL'} | {d['full_cpu']:.1f} / {d['trivial_cpu']:.1f} "
              f"| {d['full_cpu'] / max(d['trivial_cpu'], 1e-9):.2f} |")
    print(f"CPU: {meter.source}; before: {before}; after: {load_text()}")
    failed = [assignment for assignment, _, _, ratio, _ in rows if ratio > TARGET]
    print(f"VERDICT: {'PASS' if not failed else 'FAIL'} ({len(rows) - len(failed)} of {len(rows)} assignments within "
          f"{TARGET}x of their trivial twin{'; over: ' + ', '.join(failed) if failed else ''})")
    return 1 if arguments.strict and failed else 0


if __name__ == "__main__":
    sys.exit(main())
