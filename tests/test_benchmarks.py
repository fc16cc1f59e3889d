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
    for row in ("alpha_beta_gamma, 1e5 phi", "contact_forces, 500x500 grid", "contact_forces, 500x500 arbitrary states, icra2015",
                "contact_forces, 500x500 arbitrary states, ntnu2021",
                "rolling right-hand side", "10 s of rolling", "periodic Riccati", "controller step p99"):
        assert row in done.stdout, (row, done.stdout)


def test_cli_help_benchmark_runs_in_quick_mode_and_every_help_answers():
    """benchmarks/bench_cli.py runs (its numbers are in docs, not asserted) and lists every command."""
    done = run_benchmark("bench_cli.py", "--quick")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "python -c pass" in done.stdout and "butterfly-edu grade autograde --help" in done.stdout
    assert "commands answer --help within" in done.stdout


@pytest.mark.slow
@pytest.mark.parametrize("script, expected", [
    ("bench_widgets.py", "median"),
    ("bench_rig.py", "UDP loop 1 kHz"),
    ("robustness.py", "goal >= 95 % in every case"),
    ("bench_twin.py", "closed loop, icra2015 nominal seed 0"),
])
def test_benchmark_scripts_run_in_quick_mode(script, expected):
    """Each benchmark script has a --quick smoke mode: it runs and prints its table (numbers not asserted)."""
    done = run_benchmark(script, "--quick", timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert expected in done.stdout, done.stdout[-2000:]


@pytest.mark.slow
@pytest.mark.nbgrader
@pytest.mark.parametrize("script, expected", [
    ("bench_autograde.py", "| a2"),
    ("bench_sandbox.py", "sandbox"),
])
def test_grading_benchmark_scripts_run_in_quick_mode(script, expected):
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])  # nbgrader runs alembic
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert expected in done.stdout, done.stdout[-2000:]


@pytest.mark.realtime
def test_udp_soak_benchmark_runs_in_quick_mode():
    done = run_benchmark("bench_udp_soak.py", "--quick", timeout=300)
    assert done.returncode in (0, 1), done.stderr[-3000:]  # 1: a target missed, which a smoke run may
    assert "session" in done.stdout.lower(), done.stdout[-2000:]


def test_bench_grading_reports_phases_cpu_load_and_a_verdict():
    """The report of a measured run (numbers made up here): the phase table, the CPU ratio, the load, PASS/FAIL."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_grading

    phases = bench_grading.Phases(meter=None)
    phases.wall.update({"ours: grading": 200.0, "ours: re-check + merge": 10.0, "serial: nbgrader autograde": 350.0,
                        "serial: re-check": 20.0})
    phases.cpu.update({"ours: grading": 300.0, "ours: re-check + merge": 15.0, "serial: nbgrader autograde": 280.0,
                       "serial: re-check": 18.0})
    measured = dict(submissions=100, jobs=2, parallel=210.0, serial=370.0, workers="long-lived workers", graded=100,
                    equal=100, phases=phases, loads=["load average 1.00, 1.00, 1.00 (2 cores)"] * 3,
                    cpu_source="test")
    text, met = bench_grading.report(measured)
    assert met and "PASS: speed-up at least 1.7x" in text and "| ours: re-check + merge | 10.0 | 15.0 | 0.15 |" in text
    assert "CPU seconds, ours / serial: 315.0 / 298.0 = 1.06" in text and "load average 1.00" in text
    text, met = bench_grading.report(dict(measured, parallel=250.0))
    assert not met and "FAIL: parallel under 240 s" in text and "FAIL: speed-up at least 1.7x" in text


def test_cpu_meter_counts_the_cpu_of_a_child_process():
    """CPU seconds, not wall time: a child that computes for a while is counted (cgroup or RUSAGE_CHILDREN)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from grading_measure import CpuMeter

    meter = CpuMeter()
    try:
        start = meter.seconds()
        burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass"
        subprocess.run([sys.executable, "-c", burn], check=True)
        assert meter.seconds() - start >= 0.25
    finally:
        meter.close()

