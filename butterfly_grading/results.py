"""What the grading steps return: frozen dataclasses, and their strict plain-JSON form.

Each step of :mod:`butterfly_grading` returns one of these instead of a dict of string keys:
:func:`~butterfly_grading.autograde.autograde` an :class:`AutogradeResult` of
:class:`SubmissionResult` (one per student), :func:`~butterfly_grading.rescore.verify` a
:class:`VerifyResult`, :func:`~butterfly_grading.feedback.feedback` a :class:`FeedbackResult`,
:func:`~butterfly_grading.report.rows` a list of :class:`ReportRow`.

Where a result leaves the process it travels as plain JSON (numbers, strings, lists, objects):
the status file of a submission (``grading/status/<assignment>/<student>.json``), the verdicts
that the trusted scoring interpreter prints (:class:`TrustedCheck`), a worker's reply
(:class:`WorkerReply`) and ``grade report --json``. ``to_json`` writes that form; ``from_json``
reads it strictly: a missing field, a field of the wrong type and a field it does not know are
each refused with :class:`ResultFormatError`, in one line naming the field.

Examples
--------
>>> check = TrustedCheck.from_json({"item": "M", "score": 1, "message": "✓ M"})
>>> check.score, check.note
(1.0, None)
>>> check.to_json()
{'item': 'M', 'score': 1.0, 'message': '✓ M'}
>>> TrustedCheck.from_json({"item": "M", "score": "1", "message": ""})
Traceback (most recent call last):
...
butterfly_grading.results.ResultFormatError: TrustedCheck.score: expected a number, got str
>>> status_of({"timed out", "tampered"}), status_of(set())
('timed out', 'graded')
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["STATUSES", "status_of", "ResultFormatError", "ItemScore", "TrustedCheck", "EarlierSubmission",
           "SubmissionResult", "AutogradeResult", "ScoreChange", "VerifyResult", "FeedbackResult", "ReportRow",
           "WorkerReply"]

#: Statuses, most serious first; a submission's status is the first that applies.
STATUSES = ("missing notebook", "invalid notebook", "kernel died", "timed out", "tampered", "cells missing",
            "needs manual grading", "error", "graded")


def status_of(flags):
    """The report status of a submission from its flags, most serious first; ``graded`` if none.

    Examples
    --------
    >>> status_of(["needs manual grading", "cells missing"])
    'cells missing'
    """
    for status in STATUSES:
        if status in flags:
            return status
    return "graded"


class ResultFormatError(ValueError):
    """A result's JSON form that is not exactly what its type writes (the message names the field).

    Examples
    --------
    >>> WorkerReply.from_json({"job": "a1"})
    Traceback (most recent call last):
    ...
    butterfly_grading.results.ResultFormatError: WorkerReply.returncode: missing
    """


# -- the JSON form: one converter per kind of field, named in the field's metadata ------------------
def _kind_of(value):
    return "null" if value is None else type(value).__name__


def _text(value, where):
    if not isinstance(value, str):
        raise ResultFormatError(f"{where}: expected a string, got {_kind_of(value)}")
    return value


def _number(value, where):
    # bool is an int to Python, not a number to JSON; NaN and infinities are not JSON
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ResultFormatError(f"{where}: expected a number, got {_kind_of(value)}")
    return float(value)


def _integer(value, where):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ResultFormatError(f"{where}: expected an integer, got {_kind_of(value)}")
    return value


def _boolean(value, where):
    if not isinstance(value, bool):
        raise ResultFormatError(f"{where}: expected true or false, got {_kind_of(value)}")
    return value


def _optional(convert):
    def converted(value, where):
        return None if value is None else convert(value, where)
    return converted


def _texts(value, where):
    if not isinstance(value, list):
        raise ResultFormatError(f"{where}: expected a list of strings, got {_kind_of(value)}")
    return tuple(_text(entry, f"{where}[{index}]") for index, entry in enumerate(value))


def _mapping(convert):
    def converted(value, where):
        if not isinstance(value, dict):
            raise ResultFormatError(f"{where}: expected an object, got {_kind_of(value)}")
        return {_text(key, f"{where} key"): convert(entry, f"{where}[{key!r}]") for key, entry in value.items()}
    return converted


def _of(cls):
    def converted(value, where):
        return cls._from_json(value, where)
    return converted


def _many(cls):
    def converted(value, where):
        if not isinstance(value, list):
            raise ResultFormatError(f"{where}: expected a list, got {_kind_of(value)}")
        return tuple(cls._from_json(entry, f"{where}[{index}]") for index, entry in enumerate(value))
    return converted


def _path(value, where):
    return Path(_text(value, where))


def _json(convert, doc, default=dataclasses.MISSING, wire=True):
    """A dataclass field read by ``convert`` from JSON (``wire=False``: in this process only, never written)."""
    metadata = {"convert": convert, "doc": doc, "wire": wire}
    if isinstance(default, (dict, list)):
        return field(default_factory=type(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def _plain(value):
    """The JSON form of a field's value (tuples become lists, paths strings, results objects)."""
    if isinstance(value, _Result):
        return value.to_json()
    if isinstance(value, (tuple, list)):
        return [_plain(entry) for entry in value]
    if isinstance(value, dict):
        return {key: _plain(entry) for key, entry in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


class _Result:
    """The JSON form shared by every result type (each field's converter is in its metadata)."""

    #: Fields that older versions wrote and that are read and dropped (never written).
    LEGACY: tuple = ()

    def to_json(self):
        """The plain-JSON form: every field that goes on the wire; an optional field at ``None`` is left out."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.metadata.get("wire", True) and not (getattr(self, f.name) is None and f.default is None)}

    @classmethod
    def from_json(cls, data):
        """The result of a JSON form that :meth:`to_json` wrote; :class:`ResultFormatError` for anything else."""
        return cls._from_json(data, cls.__name__)

    @classmethod
    def _from_json(cls, data, where):
        if not isinstance(data, dict):
            raise ResultFormatError(f"{where}: expected an object, got {_kind_of(data)}")
        fields = {f.name: f for f in dataclasses.fields(cls) if f.metadata.get("wire", True)}
        derived = {"status"} if cls._derives_status() else set()
        extra = sorted(set(data) - set(fields) - set(cls.LEGACY) - derived)
        if extra:
            raise ResultFormatError(f"{where}.{str(extra[0])[:40]}: unknown field")
        values = {}
        for name, spec in fields.items():
            if name in data:
                values[name] = spec.metadata["convert"](data[name], f"{where}.{name}")
            elif spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
                raise ResultFormatError(f"{where}.{name}: missing")
        result = cls(**values)
        if cls._derives_status() and "status" in data and data["status"] != result.status:
            raise ResultFormatError(f"{where}.status: {str(data['status'])[:40]!r} is not the status of its flags "
                                    f"({result.status!r})")
        return result

    @classmethod
    def _derives_status(cls):
        return False


def _document(cls):
    """Append the documented fields to the class docstring (numpydoc ``Attributes``) from their metadata."""
    lines = ["", "    Attributes", "    ----------"]
    for f in dataclasses.fields(cls):
        lines += [f"    {f.name}", f"        {f.metadata['doc']}"]
    doc = (cls.__doc__ or "").rstrip("\n")
    head, separator, tail = doc.partition("\n    Examples\n")
    cls.__doc__ = head.rstrip("\n") + "\n" + "\n".join(lines) + ("\n\n    Examples\n" + tail if separator else "") + "\n"
    return cls


# -- the results -------------------------------------------------------------------------------------
@_document
@dataclass(frozen=True)
class ItemScore(_Result):
    """One graded cell in a gradebook, as nbgrader scored it (for a hidden test: only a preview).

    Examples
    --------
    >>> ItemScore(auto_score=1.0, max_score=1.0).to_json()
    {'auto_score': 1.0, 'needs_manual_grade': False, 'max_score': 1.0}
    """

    auto_score: float | None = _json(_optional(_number), "nbgrader's automatic score (None: not scored)", None)
    manual_score: float | None = _json(_optional(_number), "the score given by hand in formgrader", None)
    extra_credit: float | None = _json(_optional(_number), "extra credit given in formgrader", None)
    needs_manual_grade: bool = _json(_boolean, "whether a person still has to grade the cell", False)
    max_score: float | None = _json(_optional(_number), "the cell's points", None)


@_document
@dataclass(frozen=True)
class TrustedCheck(_Result):
    """The trusted score of one hidden test: the course's check run on the answer record, out of the sandbox.

    Examples
    --------
    >>> TrustedCheck.from_json({"item": "M", "score": 0, "message": "", "note": "no answer recorded"}).note
    'no answer recorded'
    """

    item: str = _json(_text, "the checked item (the hidden test's name in the checks module)")
    score: float = _json(_number, "the points the check gives (clamped to the cell's points when written)")
    message: str = _json(_text, "what the check printed (shown under the test cell in the feedback)")
    note: str | None = _json(_optional(_text), "why the score is 0 without a check's verdict, e.g. "
                             "'no answer recorded' (None: the check judged)", None)


@_document
@dataclass(frozen=True)
class EarlierSubmission(_Result):
    """A graded submission that a later one of the same student replaced.

    Examples
    --------
    >>> EarlierSubmission("ab12", "2026-01-05 10:00:00").to_json()
    {'digest': 'ab12', 'timestamp': '2026-01-05 10:00:00'}
    """

    digest: str = _json(_text, "SHA-256 of its files (:func:`~butterfly_grading.autograde.submission_digest`)")
    timestamp: str | None = _json(_optional(_text), "when it was submitted (None: not known)", None)


@_document
@dataclass(frozen=True)
class SubmissionResult(_Result):
    """What grading did to one student's submission of one assignment (its status file holds the JSON form).

    ``autograde`` fills it in three steps: :func:`~butterfly_grading.autograde.grade_student` (flags,
    notes, nbgrader's preview scores, records), :func:`~butterfly_grading.rescore.verify_batch` (the
    trusted scores) and :func:`~butterfly_grading.autograde.merge` (the gradebook's total). Each step
    returns a new result (``dataclasses.replace``): a result never changes once made.

    Examples
    --------
    >>> result = SubmissionResult("ada", "a1", flags=("tampered",), notes=("no answer recorded (0 points): M",))
    >>> result.status
    'tampered'
    >>> SubmissionResult.from_json(result.to_json()) == result
    True
    >>> SubmissionResult.from_json({"student": "ada", "assignment": "a1", "flags": "tampered"})
    Traceback (most recent call last):
    ...
    butterfly_grading.results.ResultFormatError: SubmissionResult.flags: expected a list of strings, got str
    """

    LEGACY = ("tampered",)  # an always-empty dict that earlier versions wrote

    student: str = _json(_text, "the student id")
    assignment: str = _json(_text, "the assignment")
    flags: tuple[str, ...] = _json(_texts, "what needs attention, sorted (the words of :data:`STATUSES`)", ())
    notes: tuple[str, ...] = _json(_texts, "what the report says about the submission, in order", ())
    sandbox: str | None = _json(_optional(_text), "'bwrap' or 'unsandboxed' (None: only `grade verify` ran)", None)
    digest: str | None = _json(_optional(_text), "SHA-256 of the submitted files (tells a resubmission from a "
                               "re-grade)", None)
    timestamp: str | None = _json(_optional(_text), "when it was submitted, as nbgrader recorded it", None)
    seconds: float | None = _json(_optional(_number), "wall time of grading it", None)
    returncode: int | None = _json(_optional(_integer), "nbgrader's exit code (-9: killed at the time limit)",
                                   None)
    log: str = _json(_text, "the end of nbgrader's log when something went wrong ('' otherwise)", "")
    scores: dict[str, ItemScore] = _json(_mapping(_of(ItemScore)), "``{'<notebook>/<grade_id>': ItemScore}`` "
                                         "of the private copy's gradebook (nbgrader's preview)", {})
    trusted: dict[str, TrustedCheck] = _json(_mapping(_of(TrustedCheck)), "``{'<notebook>/<grade_id>': "
                                             "TrustedCheck}`` of every hidden test", {})
    unscored: tuple[str, ...] = _json(_texts, "notebooks the trusted scoring could not score (graded by hand)", ())
    manual_kept: int = _json(_integer, "manual grades and comments from formgrader carried over by the merge", 0)
    earlier: tuple[EarlierSubmission, ...] = _json(_many(EarlierSubmission), "the graded submissions this one "
                                                   "replaced, oldest first", ())
    score: float | None = _json(_optional(_number), "the total in the course's gradebook (None: not merged)", None)
    max_score: float | None = _json(_optional(_number), "the assignment's points in the gradebook", None)
    records: dict[str, str] = _json(_mapping(_text), "``{notebook: path}`` of the answer records in the private "
                                    "copy (this process only)", {}, wire=False)
    work: str | None = _json(_optional(_text), "the private course copy it was graded in (this process only)",
                             None, wire=False)

    @property
    def status(self):
        """The report status: the most serious of the flags (:func:`status_of`)."""
        return status_of(self.flags)

    def to_json(self):
        """The status file's form: the fields, and the derived ``status`` for readers of the file."""
        return {**super().to_json(), "status": self.status}

    @classmethod
    def _derives_status(cls):
        return True


@_document
@dataclass(frozen=True)
class AutogradeResult(_Result):
    """The submissions one ``grade autograde`` graded, by student (iterating gives them).

    Examples
    --------
    >>> done = AutogradeResult("a1", (SubmissionResult("ada", "a1", manual_kept=2), SubmissionResult("bo", "a1")))
    >>> [r.student for r in done], done.manual_kept, done.of("bo").status
    (['ada', 'bo'], 2, 'graded')
    """

    assignment: str = _json(_text, "the assignment")
    submissions: tuple[SubmissionResult, ...] = _json(_many(SubmissionResult), "one result per student, by "
                                                      "student id")

    def __iter__(self):
        return iter(self.submissions)

    def __len__(self):
        return len(self.submissions)

    @property
    def manual_kept(self):
        """Manual grades and comments from formgrader kept over all submissions."""
        return sum(result.manual_kept for result in self.submissions)

    def of(self, student):
        """The result of ``student`` (:class:`KeyError` if they were not graded)."""
        for result in self.submissions:
            if result.student == student:
                return result
        raise KeyError(student)


@_document
@dataclass(frozen=True)
class ScoreChange(_Result):
    """A hidden test whose gradebook score was not the trusted one (``grade verify`` wrote the trusted one).

    Examples
    --------
    >>> ScoreChange(None, 0.0).to_json()
    {'before': None, 'trusted': 0.0}
    """

    before: float | None = _json(_optional(_number), "the gradebook's score before (None: none)")
    trusted: float = _json(_number, "the trusted score, now in the gradebook")


@_document
@dataclass(frozen=True)
class VerifyResult(_Result):
    """What ``grade verify`` found: for every re-scored student the items whose gradebook score changed.

    Examples
    --------
    >>> found = VerifyResult("a1", {"ada": {}, "bo": {"nb/test_M": ScoreChange(1.0, 0.0)}})
    >>> found.students, list(found.flagged)
    (('ada', 'bo'), ['bo'])
    >>> VerifyResult.from_json(found.to_json()) == found
    True
    """

    assignment: str = _json(_text, "the assignment")
    changes: dict[str, dict[str, ScoreChange]] = _json(_mapping(_mapping(_of(ScoreChange))), "``{student: "
                                                       "{'<notebook>/<grade_id>': ScoreChange}}``, ``{}`` for a "
                                                       "student whose gradebook already held the trusted scores")

    @property
    def students(self):
        """Every student re-scored, in order."""
        return tuple(self.changes)

    @property
    def flagged(self):
        """``{student: changes}`` of the students with at least one changed item."""
        return {student: items for student, items in self.changes.items() if items}


@_document
@dataclass(frozen=True)
class FeedbackResult(_Result):
    """What ``grade feedback`` produced: the checked files it kept, and per blocked student the leaks found.

    Iterating gives the kept files (so ``for path in feedback(...)`` reads as before).

    Examples
    --------
    >>> result = FeedbackResult((Path("feedback/ada/a1/nb.html"),), {"bo": ("nb.html: a traceback",)})
    >>> len(result), [p.name for p in result], result.to_json()["files"]
    (1, ['nb.html'], ['feedback/ada/a1/nb.html'])
    """

    files: tuple[Path, ...] = _json(lambda value, where: tuple(_path(v, f"{where}[{i}]") for i, v in
                                                               enumerate(_texts(value, where))),
                                    "the checked HTML files that students may receive")
    blocked: dict[str, tuple[str, ...]] = _json(_mapping(_texts), "``{student: ('<file>: <leaked line>', ...)}``"
                                                " of the students whose feedback was held back")

    def __iter__(self):
        return iter(self.files)

    def __len__(self):
        return len(self.files)


@_document
@dataclass(frozen=True)
class ReportRow(_Result):
    """One (student, assignment) row of ``grade report`` (its ``--json`` prints :meth:`to_json`).

    Examples
    --------
    >>> row = ReportRow("ada", "a1", {"test_M": 1.0}, 1.0, 2.0, status="graded", needs_manual_grade=False,
    ...                 manual_items=())
    >>> row.to_json()["items"], ReportRow.from_json(row.to_json()) == row
    ({'test_M': 1.0}, True)
    """

    student: str = _json(_text, "the student id")
    assignment: str = _json(_text, "the assignment")
    items: dict[str, float | None] = _json(_mapping(_optional(_number)), "``{grade cell: score}`` in the gradebook")
    score: float = _json(_number, "the total in the gradebook (0 without a submission)")
    max_score: float = _json(_number, "the assignment's points (0 without a submission)")
    needs_manual_grade: bool | None = _json(_optional(_boolean), "nbgrader's flag of the submission (None: no "
                                            "submission in the gradebook)", None)
    manual_items: tuple[str, ...] | None = _json(_optional(_texts), "cells to grade by hand in formgrader "
                                                 "(None: no submission in the gradebook)", None)
    status: str = _json(_text, "the status (:data:`STATUSES`), the gradebook's manual grading included", "graded")
    flags: tuple[str, ...] = _json(_texts, "the status file's flags, with 'needs manual grading' if the "
                                   "gradebook says so", ())
    notes: tuple[str, ...] = _json(_texts, "the status file's notes, and what to grade by hand", ())


@_document
@dataclass(frozen=True)
class WorkerReply(_Result):
    """A grading worker's answer to one job (:mod:`~butterfly_grading.worker`: one JSON line on its stdout).

    Examples
    --------
    >>> WorkerReply.from_json({"job": "a1", "returncode": 0}).returncode
    0
    >>> WorkerReply.from_json({"job": "a1", "returncode": 0, "score": 10})
    Traceback (most recent call last):
    ...
    butterfly_grading.results.ResultFormatError: WorkerReply.score: unknown field
    """

    job: str = _json(_text, "the job's id (random, new for every student)")
    returncode: int = _json(_integer, "nbgrader's exit code in the worker")
