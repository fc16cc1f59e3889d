"""The benchmark scripts run: their options, and a two-submission run of the grading benchmark.

No time is asserted (the machines are shared and loaded); the numbers are in docs/benchmarks.md
(among them ``benchmarks/bench_grading.py`` run in full).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH_GRADING = ROOT / "benchmarks" / "bench_grading.py"


def run_script(*args, timeout=600):
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])  # nbgrader runs alembic
    return subprocess.run([sys.executable, str(BENCH_GRADING), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_bench_grading_help_names_its_options():
    done = run_script("--help")
    assert done.returncode == 0, done.stderr
    for option in ("--submissions", "--jobs", "--fresh-processes", "--strict"):
        assert option in done.stdout


@pytest.mark.nbgrader
@pytest.mark.slow
def test_bench_grading_grades_two_submissions_both_ways():
    done = run_script("--submissions", "2", "--jobs", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    assert "| 2 | " in out and "speed-up" in out, out
    assert "graded by it: 2/2; same score in both gradebooks: 2/2" in out, out
    assert "PASS: every score equal to serial nbgrader's" in out, out


def run_benchmark(script, *args, timeout=600):
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_physics_benchmarks_run_in_quick_mode_and_print_both_tables():
    """benchmarks/run.py once crashed in its control table for months: nothing ran it. No number
    is asserted (shared machines); the script must run and print every row."""
    done = run_benchmark("run.py", "--quick")
    assert done.returncode == 0, done.stderr[-3000:]
    for row in ("alpha_beta_gamma, 1e5 phi", "contact_forces, 500x500 grid", "contact_forces, 500x500 arbitrary states",
                "rolling right-hand side", "10 s of rolling", "periodic Riccati", "controller step p99"):
        assert row in done.stdout, (row, done.stdout)


def test_cli_help_benchmark_runs_in_quick_mode_and_every_help_answers():
    """benchmarks/bench_cli.py runs (its numbers are in docs, not asserted) and lists every command."""
    done = run_benchmark("bench_cli.py", "--quick")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "python -c pass" in done.stdout and "butterfly-edu grade autograde --help" in done.stdout
    assert "commands answer --help within" in done.stdout
