"""The student workspace: a student's edits survive a course update (``git pull``), nbgitpuller's rules.

Driven through the command students run, ``butterfly-edu lab --sync-only`` (what ``./course lab``
does before it starts JupyterLab), on a real git course repository and a student's clone of it.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from butterfly_edu import workspace

ROOT = Path(__file__).resolve().parent.parent
CLI = Path(sys.executable).parent / "butterfly-edu"
LECTURE = "lectures/01_overview.md"
EXERCISE = "exercises/a1/curve.ipynb"


def _git(cwd, *args):
    result = subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=cwd,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def _sync(clone, work):
    result = subprocess.run([str(CLI), "lab", "--sync-only", "--course", str(clone), "--workspace", str(work)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    return result.stderr


def _notebook(source):
    return json.dumps({"cells": [{"cell_type": "code", "execution_count": None, "id": "c1", "metadata": {},
                                  "outputs": [], "source": source}],
                       "metadata": {}, "nbformat": 4, "nbformat_minor": 5}, indent=1) + "\n"


@pytest.fixture
def course(tmp_path):
    """An upstream course repository, a student's clone and the student's workspace."""
    upstream = tmp_path / "upstream"
    (upstream / "lectures").mkdir(parents=True)
    (upstream / "exercises" / "a1").mkdir(parents=True)
    shutil.copy(ROOT / LECTURE, upstream / LECTURE)
    shutil.copy(ROOT / "lectures" / "lecture_tools.py", upstream / "lectures" / "lecture_tools.py")
    (upstream / EXERCISE).write_text(_notebook("x = 1  # your answer"), encoding="utf-8")
    (upstream / "exercises" / "a1" / "old.md").write_text("to be removed\n", encoding="utf-8")
    _git(upstream, "init", "-q", "-b", "main")
    _git(upstream, "add", ".")
    _git(upstream, "commit", "-q", "-m", "course v1")
    clone = tmp_path / "clone"
    _git(tmp_path, "clone", "-q", str(upstream), str(clone))
    return upstream, clone, tmp_path / "work"


def test_a_students_edits_survive_a_course_update(course):
    upstream, clone, work = course
    out = _sync(clone, work)
    assert (work / LECTURE).read_text() == (clone / LECTURE).read_text() and "added" in out

    # the student works: a note at the end of the lecture, an answer and outputs in the exercise,
    # deletes lecture_tools.py by mistake, and makes a file of their own
    lecture = work / LECTURE
    lecture.write_text(lecture.read_text() + "\n+++\n\nMy note: the ball rolls on two edges.\n")
    answer = _notebook("x = 42  # my answer").replace('"outputs": []', '"outputs": [{"output_type": "stream", '
                                                                        '"name": "stdout", "text": "42"}]')
    (work / EXERCISE).write_text(answer)
    (work / "lectures" / "lecture_tools.py").unlink()
    (work / "exercises" / "a1" / "notes.md").write_text("mine\n")

    # the course changes: the lecture's title (far from the note), the exercise, a new file that the
    # student already has a file of that name for, and a removed file
    text = (upstream / LECTURE).read_text()
    assert "# Lecture 7 · Motion control of the butterfly robot" in text
    (upstream / LECTURE).write_text(text.replace("# Lecture 7 · Motion control", "# Lecture 7 (v2) · Motion control"))
    (upstream / EXERCISE).write_text(_notebook("x = 1  # your answer (hint: an integer)"))
    (upstream / "exercises" / "a1" / "notes.md").write_text("course notes\n")
    (upstream / "exercises" / "a1" / "old.md").unlink()
    _git(upstream, "add", "-A")
    _git(upstream, "commit", "-q", "-m", "course v2")

    # the student's checkout pulls cleanly: nothing the student did touched a tracked file
    assert _git(clone, "status", "--porcelain") == ""
    _git(clone, "pull", "-q", "--ff-only")
    out = _sync(clone, work)

    merged = lecture.read_text()
    assert "My note: the ball rolls on two edges." in merged            # the student's edit is kept
    assert "# Lecture 7 (v2) · Motion control" in merged                 # and the course's change is in
    assert json.loads((work / EXERCISE).read_text())["cells"][0]["source"] == "x = 42  # my answer"
    beside = list((work / "exercises" / "a1").glob("curve.course-*.ipynb"))
    assert len(beside) == 1 and "hint" in beside[0].read_text()          # the new version, next to it
    assert (work / "lectures" / "lecture_tools.py").read_text() == (clone / "lectures" / "lecture_tools.py").read_text()
    mine = list((work / "exercises" / "a1").glob("notes_*.md"))
    assert len(mine) == 1 and mine[0].read_text() == "mine\n"             # renamed, not lost
    assert (work / "exercises" / "a1" / "notes.md").read_text() == "course notes\n"
    assert not (work / "exercises" / "a1" / "old.md").exists()           # unchanged, deleted upstream
    for kind in ("merged", "kept-conflict", "restored", "renamed", "removed"):
        assert kind in out, out
    assert _git(clone, "status", "--porcelain") == ""

    # a third sync with nothing new changes nothing and loses nothing
    report = workspace.sync(clone, work)
    assert "My note" in lecture.read_text()
    assert {a.kind for a in report.actions} == {"kept"}, report.summary()


def test_overlapping_edits_keep_the_students_side(tmp_path):
    course, work = tmp_path / "course", tmp_path / "work"
    (course / "lectures").mkdir(parents=True)
    source = course / "lectures" / "01_a.md"
    source.write_text("a\nb\nc\n")
    workspace.sync(course, work)
    (work / "lectures" / "01_a.md").write_text("a\nB (mine)\nc\n")
    source.write_text("a\nB (course)\nc\n")
    report = workspace.sync(course, work)
    assert [a.kind for a in report.actions] == ["merged"]
    assert (work / "lectures" / "01_a.md").read_text() == "a\nB (mine)\nc\n"     # git merge -Xours


def test_modified_file_deleted_upstream_is_kept(tmp_path):
    course, work = tmp_path / "course", tmp_path / "work"
    (course / "lectures").mkdir(parents=True)
    (course / "lectures" / "02_b.md").write_text("b\n")
    workspace.sync(course, work)
    (work / "lectures" / "02_b.md").write_text("b, mine\n")
    (course / "lectures" / "02_b.md").unlink()
    report = workspace.sync(course, work)
    assert [a.kind for a in report.actions] == ["kept-deleted-upstream"]
    assert (work / "lectures" / "02_b.md").read_text() == "b, mine\n"


def test_generated_notebooks_and_links_are_not_course_files(tmp_path):
    (tmp_path / "lectures").mkdir()
    (tmp_path / "lectures" / "01_a.md").write_text("a\n")
    (tmp_path / "lectures" / "01_a.ipynb").write_text("{}")          # generated from the .md
    (tmp_path / "lectures" / "link.md").symlink_to("/etc/passwd")
    (tmp_path / "lectures" / "build_site.py").write_text("")         # an instructor's tool
    (tmp_path / "lectures" / "lecture_tools.py").write_text("")      # the lectures import it
    assert workspace.course_files(tmp_path) == ["lectures/01_a.md", "lectures/lecture_tools.py"]


def test_the_real_course_gives_students_lectures_their_tools_and_exercises():
    files = workspace.course_files(Path(__file__).resolve().parents[1])
    lectures = [f for f in files if f.startswith("lectures/")]
    assert lectures and all(f.endswith(".md") for f in lectures if f != "lectures/lecture_tools.py"), lectures
    assert not workspace.INSTRUCTOR_FILES & set(files)
    assert any(f.startswith("exercises/") and f.endswith(".ipynb") for f in files)


@pytest.mark.parametrize("where", ["lectures", "lectures/sub", "."])
def test_workspace_inside_the_course_is_refused(tmp_path, where):
    (tmp_path / "lectures").mkdir()
    result = subprocess.run([str(CLI), "lab", "--sync-only", "--course", str(tmp_path), "--workspace",
                             str(tmp_path / where)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "workspace" in lines[0] and "Traceback" not in result.stderr


def test_student_lab_config_hides_the_instructor_tools(tmp_path):
    paths = workspace.lab_config(tmp_path)
    page = json.loads((paths["config_dir"] / "labconfig" / "page_config.json").read_text())
    assert set(page["disabledExtensions"]) == set(workspace.STUDENT_DISABLED_EXTENSIONS)
    assert "@jupyter/nbgrader:validate-assignment" not in page["disabledExtensions"]
    viewers = paths["settings_dir"] / "@jupyterlab" / "docmanager-extension" / "plugin.jupyterlab-settings"
    assert json.loads(viewers.read_text())["defaultViewers"]["markdown"] == "Jupytext Notebook"
