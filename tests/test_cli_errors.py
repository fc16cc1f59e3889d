"""Bad input to every command, as a user types it: one line that names the culprit, never a traceback.

Each row runs the installed ``butterfly-edu`` console script as a subprocess and checks the exit
code (2 for a bad argument, 1 for a bad file or an infeasible request), that the culprit (the
option or the file) is named in the message, and that no output carries a Python traceback.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

COMMAND = str(Path(sys.executable).with_name("butterfly-edu"))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad-input")
    np.savez(folder / "run.npz", t=np.arange(3.0))  # a log, not a solution file
    data = (folder / "run.npz").read_bytes()
    (folder / "trunc.npz").write_bytes(data[: len(data) // 2])  # a download cut short
    (folder / "plan.json").write_text(json.dumps({"format": "butterfly-edu-solution"}))
    (folder / "not-json.json").write_text("{ this is not json")
    (folder / "read-only").mkdir()
    os.chmod(folder / "read-only", 0o555)
    return folder


def run(argv, cwd):
    return subprocess.run([COMMAND, *argv], cwd=cwd, capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)


#: (arguments, exit code, text the message must contain). ``{d}`` is the folder of bad files.
CASES = [
    (["plan", "--speed", "-1"], 2, "--speed"),
    (["plan", "--speed", "nan"], 2, "--speed"),
    (["plan", "--period", "0"], 2, "--period"),
    (["plan", "--max-friction", "0"], 2, "--max-friction"),
    (["plan", "--min-normal-force", "1.5"], 2, "--min-normal-force"),
    (["plan", "--preset", "nosuch"], 2, "--preset"),
    (["plan", "--family", "spline"], 2, "--family"),
    (["plan", "--out", "/nonexistent/p.json"], 2, "/nonexistent"),
    (["plan", "--out", "{d}"], 2, "is a folder"),
    (["simulate", "{d}/plan.json", "--duration", "-1"], 2, "--duration"),
    (["simulate", "{d}/plan.json", "--out", "/nonexistent/x.png"], 2, "/nonexistent"),
    (["simulate", "{d}/run.npz"], 1, "run.npz"),
    (["simulate", "{d}/not-json.json"], 1, "not-json.json"),
    (["simulate", "{d}/missing.json"], 1, "missing.json"),
    (["simulate", "{d}"], 1, "bad-input"),
    (["rig", "plot", "{d}/trunc.npz", "--out", "{d}/x.png"], 1, "trunc.npz"),
    (["rig", "plot", "{d}/plan.json", "--out", "{d}/x.png"], 1, "plan.json"),
    (["rig", "check", "{d}/not-json.json"], 1, "not-json.json"),
    (["lab", "--port", "x"], 2, "--port"),
    (["frobnicate"], 2, "frobnicate"),
]


@pytest.mark.parametrize("argv, code, culprit", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_input_gives_one_line_naming_the_culprit(files, argv, code, culprit):
    done = run([a.format(d=files) for a in argv], cwd=files)
    output = done.stdout + done.stderr
    assert "Traceback" not in output, output[-2000:]
    assert done.returncode == code, (done.returncode, output[-1000:])
    culprit = culprit.format(d=files)
    assert culprit in done.stderr, done.stderr[-1000:]
    assert "allow_pickle" not in output  # never suggest unpickling a file from someone else


@pytest.mark.slow
def test_infeasible_plan_suggests_the_speeds_that_work(files):
    """50 rad/s would lift the ball off: the answer says what fails in words and which speeds work."""
    done = run(["plan", "--speed", "50", "--out", str(files / "fast.json")], cwd=files)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "loses contact" in done.stderr and "normalised slack" not in done.stderr
    advice = [line for line in done.stderr.splitlines() if "feasible mean speeds found" in line]
    assert advice, done.stderr
    low, high = (float(v) for v in advice[0].split(": ")[-1].split(" rad/s")[0].split("-"))
    assert 0 < low < 2.0 < high < 50  # the default 2 rad/s plan is feasible (the README's quick start)
    assert not (files / "fast.json").exists()
