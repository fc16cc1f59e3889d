"""``grade feedback``: nbgrader's HTML feedback, checked line by line so that no student sees a secret.

A secret is a line of a hidden test or of a reference solution in the masters (:func:`hidden_lines`);
each feedback file's visible text (:func:`html_text`) is searched for them, and a leak blocks
only that student's feedback (:class:`~butterfly_grading.results.FeedbackResult` names it).

Examples
--------
>>> html_text("<p>x = &quot;a&quot;</p>")
'x = "a"'
"""
from __future__ import annotations

import html as html_module
import re
import shutil

import nbformat

from .course import Course, require_success
from .protocol import HIDDEN_BEGIN, HIDDEN_END
from .results import FeedbackResult

__all__ = ["SECRET_MARKERS", "hidden_lines", "notebook_lines", "feedback", "html_text"]

SECRET_MARKERS = ((HIDDEN_BEGIN, HIDDEN_END), ("### BEGIN SOLUTION", "### END SOLUTION"))


def hidden_lines(course, assignment):
    """The lines of hidden tests and reference solutions of an assignment's masters (what feedback must not show).

    Lines are the decoded cell sources, stripped; short lines (under 12 characters) and lines that
    also stand outside the secret parts of a master (the released notebook shows those) are left out.
    """
    course = Course.of(course)
    secrets, public = set(), set()
    for notebook in course.notebooks(assignment):
        master, _ = course.master_cells(assignment, notebook)
        for cell in master.cells:
            inside = None
            for line in cell.source.splitlines():
                stripped = line.strip()
                begins = [end for begin, end in SECRET_MARKERS if stripped == begin]
                if begins:
                    inside = begins[0]
                elif inside and stripped == inside:
                    inside = None
                elif inside and len(stripped) >= 12:
                    secrets.add(stripped)
                elif not inside and stripped:
                    public.add(stripped)
    return secrets - public


def notebook_lines(path):
    """The stripped lines of every cell of a notebook, decoded by nbformat (not the raw JSON, where ``"``
    is stored as ``\\"``); empty if the file is missing or unreadable."""
    try:
        notebook = nbformat.read(path, as_version=4)
    except Exception:  # noqa: BLE001 - an unreadable submission owns no line
        return set()
    return {line.strip() for cell in notebook.cells for line in str(cell.get("source", "")).splitlines()
            if line.strip()}




def feedback(course, assignment, students=None):
    """``nbgrader generate_feedback``, then check every HTML file for hidden test lines, reference solution
    lines and tracebacks.

    A line counts as leaked when the feedback shows it and the student's own submitted notebook (its
    decoded cell sources) does not hold it: a student who wrote a reference line sees their own line.
    A leak blocks only that student's feedback: their HTML files are moved to
    ``grading/blocked_feedback/<assignment>/<student>/`` (so ``nbgrader release_feedback`` cannot send
    them) and the result names each leaked line; every other student keeps theirs.

    Returns
    -------
    FeedbackResult
        ``files`` the checked, kept HTML files; ``blocked`` ``{student: [leak, ...]}``.
    """
    course = Course.of(course)
    args = ["generate_feedback", assignment, "--force"]
    if students:
        for student in students:
            require_success(course.nbgrader(*args, "--student", student), f"feedback of {assignment} for {student}")
    else:
        require_success(course.nbgrader(*args), f"feedback of {assignment}")
    secrets = hidden_lines(course, assignment)
    files, blocked = [], {}
    for path in sorted((course.root / "feedback").glob(f"*/{assignment}/*.html")):
        student = path.parent.parent.name
        text = html_text(path.read_text(errors="replace"))
        own = notebook_lines(course.root / "submitted" / student / assignment / (path.stem + ".ipynb"))
        leaks = [f"{path.name}: {secret[:120]}" for secret in sorted(secrets) if secret in text and secret not in own]
        if "most recent call last" in text or "HIDDEN TESTS" in text:
            leaks.append(f"{path.name}: a traceback or a hidden-test marker")
        if leaks:
            blocked.setdefault(student, []).extend(leaks)
        else:
            files.append(path)
    for student in {path.parent.parent.name for path in files} - set(blocked):  # an earlier block is lifted
        shutil.rmtree(course.root / "grading" / "blocked_feedback" / assignment / student, ignore_errors=True)
    for student in blocked:
        source = course.root / "feedback" / student / assignment
        target = course.root / "grading" / "blocked_feedback" / assignment / student
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(source), str(target))
    return FeedbackResult(files=tuple(files), blocked={student: tuple(leaks) for student, leaks in blocked.items()})


def html_text(html):
    """The text of a feedback HTML file: tags removed, entities decoded (what a leak search must read)."""
    return html_module.unescape(re.sub(r"<[^>]+>", "", html))
