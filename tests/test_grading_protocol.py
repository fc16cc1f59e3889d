"""The contract between the grading operations and the course (butterfly_grading.protocol).

- every graded test cell of every master ends with exactly the hidden block the protocol writes,
  and the protocol's regular expression reads back the item the cell's grade id names;
- the items of the masters, of the answer specs and of the checks module agree;
- the one course finder: from the repository, from inside the course, never a folder without the
  checks package, a one-line error elsewhere (also through ``butterfly-edu grade``);
- the hidden checks of a master are reachable only where the course is; the visible tests of a
  student's copy (no grading package, no course) raise.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from butterfly_grading import protocol

ROOT = Path(__file__).resolve().parent.parent
GRADER = ROOT / "grader"
CLI = str(Path(sys.executable).parent / "butterfly-edu")


def _test_cells(assignment):
    for path in sorted(protocol.master_folder(GRADER, assignment).glob("*.ipynb")):
        for cell in nbformat.read(path, as_version=4).cells:
            meta = cell.metadata.get("nbgrader", {})
            if cell.cell_type == "code" and meta.get("grade") and not meta.get("solution"):
                yield meta["grade_id"], cell.source


def test_every_hidden_test_is_the_protocols_block_and_reads_back_its_item():
    assignments = protocol.assignments(GRADER)
    assert len(assignments) == 6
    for assignment in assignments:
        cells = list(_test_cells(assignment))
        assert cells, assignment
        for grade_id, source in cells:
            item = grade_id.removeprefix("test_")
            assert source.endswith("\n" + protocol.hidden_test_block(item)), f"{assignment}/{grade_id}"
            assert protocol.hidden_item(source) == item
            visible = protocol.without_hidden_tests(source)
            assert protocol.HIDDEN_BEGIN not in visible and "hidden_checks" not in visible
            assert protocol.hidden_item(visible) is None


def test_items_of_masters_specs_and_checks_agree():
    sys.path.insert(0, str(GRADER))
    try:
        checks = protocol.hidden_checks(GRADER)
    finally:
        sys.path.remove(str(GRADER))
    assert callable(checks.grade)
    for assignment in protocol.assignments(GRADER):
        items = {protocol.hidden_item(source) for _, source in _test_cells(assignment)}
        spec = json.loads(protocol.spec_path(GRADER, assignment).read_text())
        assert set(spec["items"]) == items, assignment
        short = assignment.split("_")[0]
        registered = {name for (owner, name) in checks.POINTS if owner == short}
        assert items <= registered | {"gamma_zero"}, (assignment, items - registered)


def test_hidden_test_block_refuses_a_name_that_is_not_an_identifier():
    with pytest.raises(ValueError, match="identifier"):
        protocol.hidden_test_block("M', globals()); import os; ('")


def test_the_course_finder(tmp_path):
    assert protocol.find_course_root(ROOT) == GRADER
    assert protocol.find_course_root(protocol.master_folder(GRADER, "a1_curve_geometry")) == GRADER
    # nbgrader_config.py alone is not a course (a student's folder may hold one)
    (tmp_path / "nbgrader_config.py").write_text("")
    with pytest.raises(protocol.CourseNotFound, match="no course folder"):
        protocol.find_course_root(tmp_path)
    (tmp_path / "checks").mkdir()
    assert protocol.find_course_root(tmp_path / "checks") == tmp_path.resolve()


def test_grade_finds_the_course_from_the_repository_and_names_the_folder_elsewhere(tmp_path):
    repository = tmp_path / "repository"  # a copy: the report writes a gradebook into the course it finds
    shutil.copytree(GRADER, repository / "grader", ignore=shutil.ignore_patterns("__pycache__", "gradebook.db"))
    env = {**os.environ, "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])}
    found = subprocess.run([CLI, "grade", "report", "--json"], cwd=repository, capture_output=True, text=True,
                           timeout=300, env=env)
    assert found.returncode == 0, found.stderr  # no submission yet: an empty report
    assert json.loads(found.stdout) == []
    assert (repository / "grader" / "gradebook.db").is_file()  # the course found is grader/
    lost = subprocess.run([CLI, "grade", "report"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=env)
    assert lost.returncode == 1
    assert lost.stderr.count("\n") == 1 and "no course folder" in lost.stderr and str(tmp_path) in lost.stderr
    assert "Traceback" not in lost.stderr


VISIBLE = """
import sys
sys.modules["butterfly_grading"] = None  # a student's install: no grading package
import course_checks
try:
    course_checks.require("M", {}, kind="matrix")
except course_checks.VisibleTestFailure as error:
    print("raised:", error)
"""


def test_visible_tests_raise_for_a_student_and_print_in_the_course(tmp_path):
    student = tmp_path / "student"
    student.mkdir()
    (student / "course_checks.py").write_bytes((GRADER / "checks" / "visible.py").read_bytes())
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", VISIBLE], cwd=student, capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("raised:"), done.stdout
    # in the instructor's course the same failure prints, so the hidden test of the cell still runs
    inside = protocol.master_folder(GRADER, "a2_energies")
    code = VISIBLE.replace('sys.modules["butterfly_grading"] = None', 'sys.path.insert(0, ".")')
    done = subprocess.run([sys.executable, "-c", code], cwd=inside, capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("✗ visible test:"), done.stdout


DEMO = '''---
jupytext:
  text_representation:
    extension: .md
    format_name: myst
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---

# A new assignment

```{code-cell}
---
nbgrader:
  grade: false
  solution: true
  locked: false
  grade_id: answer
---
### BEGIN SOLUTION
x = 2
### END SOLUTION
```

```{code-cell}
---
nbgrader:
  grade: true
  solution: false
  locked: true
  grade_id: test_x
  points: 1
---
require("x", globals(), kind="number")
```
'''


def _build_sources():
    if str(GRADER) not in sys.path:
        sys.path.insert(0, str(GRADER))
    import build_sources

    return build_sources


def test_the_registry_is_the_assignment_folders_and_one_more_folder_is_one_more_assignment(tmp_path):
    build_sources = _build_sources()
    assert list(build_sources.ASSIGNMENTS) == protocol.assignments(GRADER)  # the built masters are the registry's
    for assignment, (name, _) in build_sources.ASSIGNMENTS.items():
        assert (protocol.assignment_folder(GRADER, assignment) / f"{name}.md").is_file()
    course = tmp_path / "grader"
    shutil.copytree(GRADER / protocol.ASSIGNMENTS_FOLDER, course / protocol.ASSIGNMENTS_FOLDER)
    (course / protocol.ASSIGNMENTS_FOLDER / "a7_demo").mkdir()
    (course / protocol.ASSIGNMENTS_FOLDER / "a7_demo" / "demo.md").write_text(DEMO)
    found = build_sources.discover(course)
    assert list(found) == [*build_sources.ASSIGNMENTS, "a7_demo"]
    notebook = build_sources.build_notebook(found["a7_demo"][1])
    test_cell = notebook.cells[-1]
    assert test_cell.source == 'require("x", globals(), kind="number")\n' + protocol.hidden_test_block("x")
    assert test_cell.metadata["nbgrader"] == {"grade": True, "solution": False, "locked": True, "grade_id": "test_x",
                                              "schema_version": 3, "task": False, "points": 1}


def test_a_folder_without_one_master_or_with_a_bad_test_cell_is_named(tmp_path):
    build_sources = _build_sources()
    folder = tmp_path / protocol.ASSIGNMENTS_FOLDER / "a9_empty"
    folder.mkdir(parents=True)
    (folder / "README.md").write_text("notes")
    with pytest.raises(ValueError, match="a9_empty: expected one text master"):
        build_sources.discover(tmp_path)
    (folder / "demo.md").write_text(DEMO.replace("grade_id: test_x", "grade_id: x"))
    with pytest.raises(ValueError, match="must be test_<item>"):
        build_sources.discover(tmp_path)


DEMO_CHECKS = '''from checks.core import graded


@graded(1)
def check_x(x):
    print("✓ x is right" if x == 2 else "✗ x is not right")
    return 1.0 if x == 2 else 0.0
'''

DEMO_MISTAKES = '''from checks.mistakes import Mistake

CATALOGUE = (Mistake("a7.off_by_one", "x", lambda right, S: right + 1, "one too many"),)
'''

REGISTERED = """
import json, sys
sys.path.insert(0, sys.argv[1])
from checks import items, mistakes
print(json.dumps({"points": items.POINTS.get(("a7", "x")), "score": items.grade("x", {"x": 2}),
                  "wrong": items.grade("x", {"x": 3}), "mistakes": [m.id for m in mistakes.for_item("a7", "x")],
                  "a1": len(items.checks_of("a1"))}))
"""


def test_one_more_folder_registers_its_checks_and_mistakes(tmp_path):
    course = tmp_path / "grader"
    shutil.copytree(GRADER, course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db", "source"))
    demo = protocol.assignment_folder(course, "a7_demo")
    demo.mkdir()
    (demo / "demo.md").write_text(DEMO)
    (demo / "checks.py").write_text(DEMO_CHECKS)
    (demo / "mistakes.py").write_text(DEMO_MISTAKES)
    done = subprocess.run([sys.executable, "-c", REGISTERED, str(course)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result == {"points": 1, "score": 1.0, "wrong": 0.0, "mistakes": ["a7.off_by_one"], "a1": 8}
