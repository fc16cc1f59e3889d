"""``grade report`` and ``grade export``: one row per (student, assignment), from the gradebook and the status files.

The gradebook holds the scores (the trusted ones, :mod:`.rescore`); the status file of each
submission holds its flags and notes (:class:`~butterfly_grading.results.SubmissionResult`).
:func:`rows` joins them into :class:`~butterfly_grading.results.ReportRow`; :func:`format_report`
prints them, :func:`export` writes them as CSV.

Examples
--------
>>> from butterfly_grading.results import ReportRow
>>> row = ReportRow("ada", "a1", {"test_M": 1.0}, 1.0, 2.0, status="tampered", notes=("M: no answer recorded",))
>>> print(format_report([row]))  # doctest: +NORMALIZE_WHITESPACE
student                  assignment                       score  status
--------------------------------------------------------------------------------
ada                      a1                             1/2      tampered
        - M: no answer recorded
--------------------------------------------------------------------------------
1 tampered
"""
from __future__ import annotations

import csv

from .course import Course
from .results import ReportRow, status_of

__all__ = ["rows", "export", "format_report"]


def rows(course, assignments=None):
    """One :class:`~.results.ReportRow` per (student, assignment) with status, notes, total and per-item scores.

    A status file that is not what grading wrote raises :class:`~.course.GradingError` naming the
    file and the field.
    """
    course = Course.of(course)
    from nbgrader.api import MissingEntry

    out = []
    with course.gradebook() as gb:
        for assignment in assignments or course.assignments():
            try:
                gb.find_assignment(assignment)
            except MissingEntry:
                continue
            students = sorted({s.id for s in gb.students} | set(course.students(assignment)))
            for student in students:
                status = course.read_status(assignment, student)
                try:
                    submission = gb.find_submission(assignment, student)
                except MissingEntry:
                    if status is None:
                        continue
                    items, score, max_score, needs_manual_grade, manual = {}, 0.0, 0.0, None, None
                else:
                    items, manual = {}, []
                    score, max_score, needs_manual_grade = submission.score, submission.max_score, \
                        submission.needs_manual_grade
                    for notebook in submission.notebooks:
                        for grade in notebook.grades:
                            items[grade.name] = grade.score
                            if grade.needs_manual_grade:
                                manual.append(grade.name)
                flags = set(status.flags) if status is not None else set()
                if needs_manual_grade:
                    flags.add("needs manual grading")
                notes = list(status.notes) if status is not None else []
                if manual:  # say what the person has to do (formgrader lists the same cells)
                    notes.append(f"to grade by hand in formgrader: {', '.join(manual)}")
                out.append(ReportRow(
                    student=student, assignment=assignment, items=items, score=score, max_score=max_score,
                    needs_manual_grade=needs_manual_grade, manual_items=None if manual is None else tuple(manual),
                    status=status_of(flags) if status is not None else ("needs manual grading" if flags else "graded"),
                    flags=tuple(sorted(flags)), notes=tuple(notes)))
    return out


def export(course, path, assignments=None):
    """CSV: student, assignment, status, score, max_score, then one column per graded item; returns the rows."""
    table = rows(course, assignments)
    items = []
    for row in table:
        for name in row.items:
            column = f"{row.assignment}:{name}"
            if column not in items:
                items.append(column)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["student", "assignment", "status", "score", "max_score", *items])
        for row in table:
            writer.writerow([row.student, row.assignment, row.status, f"{row.score:g}", f"{row.max_score:g}",
                             *[("" if (v := row.items.get(c.split(":", 1)[1])) is None or not c.startswith(row.assignment + ":")
                                else f"{v:g}") for c in items]])
    return table


def format_report(table):
    """The report rows as an aligned text table (student, assignment, status, score, notes)."""
    lines = [f"{'student':<24} {'assignment':<26} {'score':>11}  status", "-" * 80]
    for row in table:
        lines.append(f"{row.student:<24} {row.assignment:<26} {row.score:>5g}/{row.max_score:<5g}  {row.status}")
        for note in row.notes:
            lines.append(f"{'':<8}- {note}")
    counts = {}
    for row in table:
        counts[row.status] = counts.get(row.status, 0) + 1
    lines.append("-" * 80)
    lines.append(", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return "\n".join(lines)
