"""Trusted scores through `butterfly-edu grade autograde`: every assignment's master earns 100 %.

The kernel only records answers (values, and a function's outputs on the hidden inputs of the
answer spec); the scores are computed from those records by the course's checks in a fresh
interpreter and written into the gradebook. So a wrong key, a lost output or a check that behaves
differently on rebuilt values shows here as a master losing points (the a4 ``alpha_zeros`` keys did).
Each assignment is one `grade autograde` command (a subprocess, as an instructor runs it), in the
bubblewrap sandbox when this machine has one. The attacks on the records (blanked tests, forged
records, code in records, a patched record maker) are in the adversarial catalogue, graded in
tests/test_grading_operations.py's batch.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from butterfly_grading import sandbox
from butterfly_grading.course import STATE_DIRS, Course

pytestmark = [pytest.mark.nbgrader, pytest.mark.notebook, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
ASSIGNMENTS = ("a1_curve_geometry", "a2_energies", "a3_lagrange_constraints", "a4_reduced_dynamics",
               "a5_motion_planning", "a6_lab_preparation")


def grade(course, *args):
    return subprocess.run([str(Path(sys.executable).parent / "butterfly-edu"), "grade", "--course", str(course), *args],
                          capture_output=True, text=True, timeout=1800)


@pytest.fixture(scope="module")
def course(tmp_path_factory):
    course = tmp_path_factory.mktemp("trusted") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db",
                                                                           *STATE_DIRS))
    done = grade(course, "release", *ASSIGNMENTS)
    assert done.returncode == 0, done.stderr[-2000:]
    for assignment in ASSIGNMENTS:
        for master in (course / "source" / assignment).glob("*.ipynb"):
            folder = course / "submitted" / "master" / assignment
            folder.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(master, folder / master.name)
    return course


@pytest.fixture(scope="module")
def sandbox_flag():
    return [] if sandbox.probe() is None else ["--unsandboxed"]


@pytest.mark.parametrize("assignment", ASSIGNMENTS)
def test_the_master_earns_every_point_from_its_records(course, sandbox_flag, assignment):
    done = grade(course, "autograde", assignment, "--jobs", "1", "--no-progress", *sandbox_flag)
    status = json.loads(Course(course).status_path(assignment, "master").read_text())
    trusted = status.get("trusted", {})
    lost = {key: check for key, check in trusted.items() if check.get("note") or "✗" in check.get("message", "")}
    assert trusted and not lost, (lost, status["notes"], done.stdout[-2000:])
    with Course(course).gradebook() as gb:
        submission = gb.find_submission(assignment, "master")
        grades = {g.name: (g.auto_score, g.max_score) for nb in submission.notebooks for g in nb.grades}
    hidden = {key.split("/", 1)[1] for key in trusted}
    assert hidden == {name for name, (score, _) in grades.items() if score is not None and name.startswith("test_")}
    assert all(grades[name][0] == grades[name][1] for name in hidden), {name: grades[name] for name in hidden}
    # the feedback shows the trusted message under each test cell
    notebook = next((course / "autograded" / "master" / assignment).glob("*.ipynb"))
    text = json.dumps(nbformat.read(notebook, as_version=4).cells, ensure_ascii=False)
    assert all(check["message"].splitlines()[0] in text for check in trusted.values() if check["message"])
    assert "[hidden test:" in text
