"""The course: an nbgrader course folder, the runner of nbgrader in it, and ``grade release``.

A *course* is a folder holding ``nbgrader_config.py`` (``grader/`` in this repository); it is
passed as a path, nothing here imports it. The state the grading steps add to nbgrader's lives
in ``<course>/grading/``: ``status/<assignment>/<student>.json`` (what happened to each
submission, :class:`~butterfly_grading.results.SubmissionResult`) and ``records/...`` (the answers
the hidden tests saw). The steps, one module each: :mod:`.collect`, :mod:`.autograde`,
:mod:`.rescore` (``grade verify``), :mod:`.feedback`, :mod:`.report`.

Examples
--------
>>> from pathlib import Path
>>> course = Course(Path(__file__).resolve().parents[1] / "grader")
>>> "a1_curve_geometry" in course.assignments(), course.notebooks("a1_curve_geometry")
(True, ['curve_geometry'])
>>> Course.of(course) is course
True
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from . import protocol
from .kernel import grading_environment
from .protocol import is_course, master_folder, state_folder
from .results import ItemScore, ResultFormatError, SubmissionResult

__all__ = ["GradingError", "Course", "STATE_DIRS", "nbgrader_complaints", "require_success", "release",
           "submission_scores"]

#: The folders that hold student work and grading state (left out of a course copy, git-ignored).
STATE_DIRS = ("submitted", "autograded", "feedback", "downloaded", "release", "grading", "exchange")


class GradingError(RuntimeError):
    """A step that cannot run (bad course, unknown assignment, nbgrader failing for the whole course)."""


class Course:
    """An nbgrader course folder: its config, gradebook and the folders of each step.

    Raises :class:`GradingError` for a folder that is no course (no ``nbgrader_config.py`` and
    ``checks/``).
    """

    def __init__(self, root):
        self.root = Path(root).resolve()
        if not is_course(self.root):
            raise GradingError(f"{self.root} is no course folder (it needs nbgrader_config.py and checks/)")
        from traitlets.config.loader import PyFileConfigLoader

        config = PyFileConfigLoader("nbgrader_config.py", path=str(self.root)).load_config()
        self.course_id = config.CourseDirectory.get("course_id", "") or ""
        self.db_url = config.CourseDirectory.get("db_url", "") or f"sqlite:///{self.root / 'gradebook.db'}"

    @classmethod
    def of(cls, course):
        """``course`` itself if it is a :class:`Course`, else the course at that path (what every step takes)."""
        return course if isinstance(course, cls) else cls(course)

    def folder(self, name):
        """The course's folder ``name`` (e.g. ``submitted``)."""
        return self.root / name

    def assignments(self):
        """The assignments of ``source/``."""
        return protocol.assignments(self.root)

    def notebooks(self, assignment):
        """The notebook names (no ``.ipynb``) of an assignment's master; :class:`GradingError` if unknown."""
        folder = master_folder(self.root, assignment)
        if not folder.is_dir():
            raise GradingError(f"unknown assignment {assignment!r} (no source/{assignment}/)")
        return sorted(p.stem for p in folder.glob("*.ipynb"))

    def master_cells(self, assignment, notebook):
        """A master notebook and its nbgrader cells: ``(notebook, {grade_id: cell})``."""
        import nbformat

        master = nbformat.read(master_folder(self.root, assignment) / f"{notebook}.ipynb", as_version=4)
        return master, {c.metadata["nbgrader"]["grade_id"]: c for c in master.cells
                        if c.metadata.get("nbgrader", {}).get("grade_id")}

    def students(self, assignment):
        """The students with a folder of ``assignment`` in ``submitted/``, sorted."""
        folder = self.root / "submitted"
        return sorted(p.name for p in folder.iterdir() if (p / assignment).is_dir()) if folder.is_dir() else []

    def gradebook(self):
        """nbgrader's :class:`~nbgrader.api.Gradebook` of the course (a context manager)."""
        from nbgrader.api import Gradebook

        return Gradebook(self.db_url, course_id=self.course_id)

    def status_path(self, assignment, student):
        """The status file of a submission (the JSON form of its :class:`~.results.SubmissionResult`)."""
        return state_folder(self.root) / "status" / assignment / f"{student}.json"

    def read_status(self, assignment, student):
        """The submission's status file as a :class:`~.results.SubmissionResult`, or None if there is none.

        A file that is not exactly what :meth:`write_status` writes raises :class:`GradingError`
        naming the file and the field.
        """
        path = self.status_path(assignment, student)
        if not path.exists():
            return None
        try:
            return SubmissionResult.from_json(json.loads(path.read_text()))
        except (ValueError, ResultFormatError) as error:  # a JSONDecodeError is a ValueError
            raise GradingError(f"{path}: {str(error).splitlines()[0][:200]}") from None

    def write_status(self, result):
        """Write a :class:`~.results.SubmissionResult` to its status file (its JSON form)."""
        path = self.status_path(result.assignment, result.student)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result.to_json(), indent=1, default=str))

    def nbgrader(self, *args, env=None, timeout=None, cwd=None):
        """Run ``python -m nbgrader ARGS`` in the course folder; returns the completed process (output captured)."""
        return subprocess.run([sys.executable, "-m", "nbgrader", *args], cwd=cwd or self.root, capture_output=True,
                              text=True, env=env or grading_environment(), timeout=timeout)


def nbgrader_complaints(result):
    """The CRITICAL and ERROR lines of an nbgrader run (what nbgrader itself says went wrong).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> nbgrader_complaints(SimpleNamespace(stdout="", stderr="[x | CRITICAL] no such course\\n[x | INFO] ok"))
    ['[x | CRITICAL] no such course']
    """
    lines = (result.stdout + "\n" + result.stderr).splitlines()
    return [line.strip() for line in lines if "| CRITICAL]" in line or ("| ERROR]" in line and " failed" not in line)]


def require_success(result, what):
    """``result`` of an nbgrader run, or :class:`GradingError` saying that ``what`` failed and quoting nbgrader."""
    if result.returncode != 0:
        complaints = nbgrader_complaints(result)
        summary = ("\n".join(complaints[-5:]) + "\n") if complaints else ""
        raise GradingError(f"{what} failed (nbgrader exit code {result.returncode}):\n{summary}"
                           f"{result.stdout[-2000:]}\n{result.stderr[-4000:]}")
    return result


def release(course, assignments=None):
    """``nbgrader generate_assignment`` for each assignment (default: all of ``source/``); returns them."""
    course = Course.of(course)
    done = []
    for assignment in assignments or course.assignments():
        course.notebooks(assignment)
        require_success(course.nbgrader("generate_assignment", assignment, "--force"), f"release of {assignment}")
        done.append(assignment)
    return done


def submission_scores(db_url, course_id, assignment, student):
    """``({"<notebook>/<grade_id>": ItemScore}, timestamp)`` of one submission in a gradebook; ``({}, None)`` if none."""
    from nbgrader.api import Gradebook, MissingEntry

    with Gradebook(db_url, course_id=course_id) as gb:
        try:
            submission = gb.find_submission(assignment, student)
        except MissingEntry:
            return {}, None
        scores = {}
        for notebook in submission.notebooks:
            for grade in notebook.grades:
                scores[f"{notebook.name}/{grade.name}"] = ItemScore(
                    auto_score=grade.auto_score, manual_score=grade.manual_score, extra_credit=grade.extra_credit,
                    needs_manual_grade=bool(grade.needs_manual_grade), max_score=grade.max_score)
        return scores, submission.timestamp
