"""The contract between the grading operations and a course: what a course must provide, and where.

Everything in :mod:`butterfly_grading` that depends on how a course is laid out asks this module;
the course's own build script (``grader/build_sources.py``) writes the masters with it too, so
the two sides cannot drift apart. It imports nothing but the standard library (the grading
kernel imports it, inside the sandbox).

What a course (a folder, ``grader/`` in this repository) must provide:

``nbgrader_config.py`` (:data:`COURSE_CONFIG`)
    nbgrader's settings, with this package's preprocessors (:mod:`.preprocessors`).
``checks/`` (:data:`CHECKS_PACKAGE`, importable with the course folder on ``sys.path``)
    the hidden checks, never shipped to students:

    * ``checks.items`` (:data:`CHECKS_MODULE`): ``grade(item, namespace) -> float``, the points
      earned by the answer ``namespace[<answer name>]``; it prints its message for the feedback
      and never raises for a wrong answer;
    * ``checks.hidden_calls`` (:data:`HIDDEN_CALLS_MODULE`, optional): ``prepare()`` (build
      the hidden inputs) and ``encode_call(args)`` (the record form of one call's arguments),
      for answers that are functions; optionally ``use_cache(folder)``, the trusted folder
      (the course's grading state) where the checks may keep what they compute from hidden inputs;
    * ``checks.items.forbidden_of(item)`` (optional): the anti-copy rule, the set of qualified
      names of ``butterfly_edu`` callables whose call by student code costs the item; the trusted
      re-check judges the calls each answer record carries against it (:mod:`.library_calls`).
``assignments/<assignment>/answer_spec.json`` (:func:`spec_path`, in the assignment's folder, :func:`assignment_folder`)
    which answers each item records: ``{"items": {item: {"answer": name, "kind": "value" |
    "function" | "file", "calls": [...]}}}``; the hidden inputs of function answers are in it
    (the kernel needs them), never a reference.
``source/<assignment>/*.ipynb`` and ``source/<assignment>/course_checks.py`` (:func:`master_folder`)
    the masters (solution and hidden-test cells, see below) and the visible-test helpers
    released next to them (:data:`VISIBLE_CHECKS`).

A hidden test is the end of an autograded test cell (nbgrader ``grade: true``, no
``solution``), written by :func:`hidden_test_block`::

    <visible tests, from course_checks>
    ### BEGIN HIDDEN TESTS
    from butterfly_grading.protocol import hidden_checks
    hidden_checks().grade('<item>', globals())
    ### END HIDDEN TESTS

:data:`HIDDEN_CALL` finds the item in it (:func:`hidden_item`). In the instructor's course
:func:`hidden_checks` imports ``checks.items`` from the course found by
:func:`find_course_root`; at ``grade autograde`` the block never runs in the student's kernel:
:class:`~butterfly_grading.preprocessors.RecordAnswers` replaces it by a recording of the
answer as plain data (format: :mod:`butterfly_grading.records`, kept at :func:`records_path`),
and the trusted score comes from ``checks.items`` in a fresh interpreter
(:mod:`butterfly_grading.verify`).

Examples
--------
>>> block = hidden_test_block("M")
>>> print(block)
### BEGIN HIDDEN TESTS
from butterfly_grading.protocol import hidden_checks
hidden_checks().grade('M', globals())
### END HIDDEN TESTS
>>> hidden_item("require('M')\\n" + block)
'M'
>>> without_hidden_tests("require('M')\\n" + block)
"require('M')"
>>> import tempfile
>>> course = Path(tempfile.mkdtemp()) / "grader"
>>> (course / "checks").mkdir(parents=True); (course / COURSE_CONFIG).touch()
>>> (course / "source" / "a1").mkdir(parents=True)
>>> find_course_root(course / "source" / "a1") == course.resolve() == find_course_root(course.parent)
True
"""
from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

__all__ = ["COURSE_CONFIG", "CHECKS_PACKAGE", "CHECKS_MODULE", "HIDDEN_CALLS_MODULE", "CORE_MODULE",
           "VISIBLE_CHECKS", "HIDDEN_BEGIN", "HIDDEN_END", "HIDDEN_CALL", "CourseNotFound", "is_course",
           "find_course_root", "hidden_test_block", "hidden_item", "without_hidden_tests", "hidden_checks",
           "masters_root", "master_folder", "assignments", "assignment_folder", "spec_path", "state_folder",
           "records_path", "ASSIGNMENTS_FOLDER", "SPEC_FILE"]

#: nbgrader's settings file: with :data:`CHECKS_PACKAGE` beside it, it marks a course folder.
COURSE_CONFIG = "nbgrader_config.py"
#: The package of hidden checks in the course folder, and its modules (see the module docstring).
CHECKS_PACKAGE = "checks"
CHECKS_MODULE = f"{CHECKS_PACKAGE}.items"
HIDDEN_CALLS_MODULE = f"{CHECKS_PACKAGE}.hidden_calls"
CORE_MODULE = f"{CHECKS_PACKAGE}.core"
#: The visible-test helpers released next to each notebook.
VISIBLE_CHECKS = "course_checks.py"
#: The markers of the hidden part of a test cell (nbgrader's own, stripped at release).
HIDDEN_BEGIN, HIDDEN_END = "### BEGIN HIDDEN TESTS", "### END HIDDEN TESTS"
#: The hidden-test call in a master's test cell, naming the item (what :func:`hidden_test_block` writes).
HIDDEN_CALL = re.compile(r"""\.grade\(\s*(['"])(?P<item>\w+)\1\s*,\s*globals\(\)\s*\)""")
#: The course's own folder per assignment (its master's text source, its answer spec), and the spec's name.
ASSIGNMENTS_FOLDER, SPEC_FILE = "assignments", "answer_spec.json"
#: Where the grading state of a course lives, inside the course folder.
STATE_FOLDER = "grading"


class CourseNotFound(RuntimeError):
    """No course folder where one was looked for (the message names where)."""


def is_course(folder):
    """True when ``folder`` holds :data:`COURSE_CONFIG` and the :data:`CHECKS_PACKAGE` folder."""
    folder = Path(folder)
    return (folder / COURSE_CONFIG).is_file() and (folder / CHECKS_PACKAGE).is_dir()


def find_course_root(start=None):
    """The course folder for ``start`` (default: the working directory): the one course finder.

    From ``start`` upwards, the first folder that :func:`is_course`, or that holds one named
    ``grader`` (so the repository's root finds ``grader/``). ``butterfly-edu grade`` (without
    ``--course``), the nbgrader preprocessors and :func:`hidden_checks` all use it.

    Raises
    ------
    CourseNotFound
        If there is none up to the file system's root.
    """
    here = Path(start or os.getcwd()).resolve()
    for folder in (here, *here.parents):
        for candidate in (folder, folder / "grader"):
            if is_course(candidate):
                return candidate
    raise CourseNotFound(f"no course folder ({COURSE_CONFIG} with {CHECKS_PACKAGE}/) at or above {here}")


def hidden_test_block(item):
    """The hidden part of the test cell of ``item`` (markers included), as :data:`HIDDEN_CALL` reads it."""
    if not re.fullmatch(r"\w+", item):
        raise ValueError(f"an item name is a Python identifier, got {item!r}")
    return (f"{HIDDEN_BEGIN}\nfrom butterfly_grading.protocol import hidden_checks\n"
            f"hidden_checks().grade({item!r}, globals())\n{HIDDEN_END}")


def hidden_item(source):
    """The item that a test cell's hidden part grades, or None."""
    match = HIDDEN_CALL.search(source)
    return match["item"] if match else None


def without_hidden_tests(source):
    """A test cell's source without its hidden block (the kernel runs only the visible tests)."""
    kept, inside = [], False
    for line in source.splitlines():
        if line.strip() == HIDDEN_BEGIN:
            inside = True
        elif line.strip() == HIDDEN_END:
            inside = False
        elif not inside:
            kept.append(line)
    return "\n".join(kept)


def hidden_checks(start=None):
    """The course's :data:`CHECKS_MODULE`, for a master run in the instructor's course (never a student's).

    Raises
    ------
    CourseNotFound
        Outside a course (a student's copy, the grading sandbox): there are no hidden checks there.
    """
    root = str(find_course_root(start))
    if root not in sys.path:
        sys.path.insert(0, root)
    return importlib.import_module(CHECKS_MODULE)


def masters_root(root):
    """nbgrader's source folder of the course: one folder of masters per assignment."""
    return Path(root) / "source"


def master_folder(root, assignment):
    """The folder of an assignment's masters and their :data:`VISIBLE_CHECKS`."""
    return masters_root(root) / assignment


def assignments(root):
    """The course's assignments: the folders of :func:`masters_root`, sorted."""
    return sorted(p.name for p in masters_root(root).iterdir() if p.is_dir())


def assignment_folder(root, assignment):
    """The course's own folder of an assignment (``assignments/<assignment>/``): its master's source, its answer spec."""
    return Path(root) / ASSIGNMENTS_FOLDER / assignment


def spec_path(root, assignment):
    """The answer spec of an assignment (written by the course's build step; read by the grading kernel and verify)."""
    return assignment_folder(root, assignment) / SPEC_FILE


def state_folder(root):
    """The folder of this package's grading state in a course (statuses, records, blocked feedback)."""
    return Path(root) / STATE_FOLDER


def records_path(root, assignment, student, notebook):
    """Where the answer records of one student's notebook are kept (format: :mod:`butterfly_grading.records`)."""
    return state_folder(root) / "records" / assignment / student / f"{notebook}.json"
