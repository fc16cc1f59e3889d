"""The grading steps as modules, and their typed results (``butterfly_grading.results``).

- one module per step (course, collect, autograde, rescore, feedback, report), each with its functions,
  and no ``api`` module left to import them from;
- every result type round-trips through its JSON form (every field set to a value other than its default);
- a malformed JSON form (a missing field, a wrong type, an extra field) is refused in one line naming
  the field; a worker reply and a trusted verdict that are malformed fail only their own job, by name;
- a status file that is not what grading wrote stops ``grade report`` and ``grade verify`` with one
  line naming the file and the field (exit 1, no traceback), and ``grade report --json`` keeps its keys;
- every public name of the step modules has a docstring, and every field of a result is documented.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from butterfly_grading import rescore
from butterfly_grading.results import (AutogradeResult, EarlierSubmission, FeedbackResult, ItemScore, ReportRow,
                                       ResultFormatError, ScoreChange, SubmissionResult, TrustedCheck, VerifyResult,
                                       WorkerReply)

ROOT = Path(__file__).resolve().parents[1]
COMMAND = str(Path(sys.executable).with_name("butterfly-edu"))
A1 = "a1_curve_geometry"

STEPS = {
    "course": ["Course", "GradingError", "release", "require_success", "submission_scores", "STATE_DIRS"],
    "collect": ["collect", "drop_extra_files", "prescan", "patches_library", "SUSPICIOUS"],
    "autograde": ["grade_student", "autograde", "merge", "submission_digest"],
    "rescore": ["verify", "verify_batch", "compare", "trusted_points", "write_trusted_messages"],
    "feedback": ["feedback", "hidden_lines", "notebook_lines", "html_text"],
    "report": ["rows", "export", "format_report"],
    "results": ["SubmissionResult", "AutogradeResult", "VerifyResult", "FeedbackResult", "ReportRow", "status_of"],
}

CHECK = TrustedCheck("unit_tangent", 1.0, "✓ unit_tangent", note="a note")
SUBMISSION = SubmissionResult(
    student="ada", assignment=A1, flags=("needs manual grading", "tampered"), notes=("first", "second"),
    sandbox="bwrap", digest="ab" * 32, timestamp="2026-01-05 10:00:00", seconds=12.5, returncode=0,
    log="nbgrader failed", scores={"nb/test_unit_tangent": ItemScore(1.0, 0.5, 0.25, True, 1.0)},
    trusted={"nb/test_unit_tangent": CHECK}, unscored=("other",), manual_kept=2,
    earlier=(EarlierSubmission("cd" * 32, "2026-01-04 09:00:00"),), score=1.5, max_score=10.0)
EXAMPLES = [
    ItemScore(1.0, 0.5, 0.25, True, 1.0),
    CHECK,
    EarlierSubmission("cd" * 32, "2026-01-04 09:00:00"),
    SUBMISSION,
    AutogradeResult(A1, (SUBMISSION, SubmissionResult("bo", A1))),
    ScoreChange(1.0, 0.0),
    VerifyResult(A1, {"ada": {"nb/test_M": ScoreChange(None, 1.0)}, "bo": {}}),
    FeedbackResult((Path("feedback/ada/a1/nb.html"),), {"bo": ("nb.html: a traceback or a hidden-test marker",)}),
    ReportRow("ada", A1, {"test_M": 1.0, "written": None}, 1.0, 2.0, needs_manual_grade=True,
              manual_items=("written",), status="needs manual grading", flags=("needs manual grading",),
              notes=("to grade by hand in formgrader: written",)),
    WorkerReply("0f" * 16, 3),
]


def test_each_step_has_its_module_and_the_old_api_module_is_gone():
    for step, names in STEPS.items():
        module = importlib.import_module(f"butterfly_grading.{step}")
        assert set(names) <= set(module.__all__), (step, set(names) - set(module.__all__))
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("butterfly_grading.api")


def test_no_step_returns_or_reads_a_dict_of_string_keys():
    """The steps use the results' attributes: no ``result["..."]`` / ``row["..."]`` subscript is left."""
    for step in STEPS:
        source = (ROOT / "butterfly_grading" / f"{step}.py").read_text()
        for name in ("result", "row", "status", "check", "source", "previous"):
            assert f'{name}["' not in source and f"{name}.get(\"" not in source, (step, name)


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda e: type(e).__name__)
def test_every_result_round_trips_through_its_json_form(example):
    cls = type(example)
    defaults = [f.name for f in dataclasses.fields(cls) if f.metadata["wire"]
                and f.default is not dataclasses.MISSING and getattr(example, f.name) == f.default]
    assert not defaults, f"the example leaves {defaults} at their defaults: the round trip would not test them"
    wire = json.loads(json.dumps(example.to_json()))  # what a file or a pipe carries
    assert cls.from_json(wire) == example
    assert cls.from_json(wire).to_json() == wire


def test_what_stays_in_this_process_never_goes_on_the_wire():
    local = dataclasses.replace(SUBMISSION, records={"nb": "/tmp/copy/records.json"}, work="/tmp/copy")
    assert local.to_json() == SUBMISSION.to_json()
    assert "records" not in local.to_json() and "work" not in local.to_json()
    assert local.to_json()["status"] == "tampered"  # derived from the flags, for readers of the status file


def _malformed(example):
    """(form, field named in the message) of each way to break a JSON form: missing, wrong type, extra field."""
    wire = json.loads(json.dumps(example.to_json()))
    required = [f.name for f in dataclasses.fields(type(example)) if f.metadata["wire"]
                and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    out = []
    if required:
        out.append(({k: v for k, v in wire.items() if k != required[-1]}, f"{required[-1]}: missing"))
    for name, value in wire.items():
        if name == "status":
            continue
        wrong = {str: 3, float: "1", int: 1.5, bool: 1, list: "x", dict: ["x"], type(None): "x"}[type(value)]
        out.append(({**wire, name: wrong}, f"{name}: expected"))
    out.append(({**wire, "scores_hacked": 10}, "scores_hacked: unknown field"))
    return out


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda e: type(e).__name__)
def test_a_malformed_json_form_is_refused_in_one_line_naming_the_field(example):
    cls = type(example)
    cases = _malformed(example)
    assert len(cases) >= 3
    for form, named in cases:
        with pytest.raises(ResultFormatError) as caught:
            cls.from_json(form)
        message = str(caught.value)
        assert "\n" not in message and named in message, (form, message)
        assert message.startswith(cls.__name__), message


def test_nested_and_derived_fields_are_named_by_their_path():
    wire = SUBMISSION.to_json()
    wire["trusted"]["nb/test_unit_tangent"]["score"] = None
    with pytest.raises(ResultFormatError, match=r"^SubmissionResult\.trusted\['nb/test_unit_tangent'\]\.score: "
                                                r"expected a number, got null$"):
        SubmissionResult.from_json(wire)
    with pytest.raises(ResultFormatError, match=r"^SubmissionResult\.status: 'graded' is not the status"):
        SubmissionResult.from_json({**SUBMISSION.to_json(), "status": "graded"})
    for number in (float("nan"), float("inf"), True):
        with pytest.raises(ResultFormatError, match="expected a number"):
            TrustedCheck.from_json({"item": "M", "score": number, "message": ""})
    # a status file of the earlier format (with its always-empty "tampered") is still read
    assert SubmissionResult.from_json({**SUBMISSION.to_json(), "tampered": {}}) == SUBMISSION


def test_a_malformed_worker_reply_fails_its_job_naming_the_field():
    from butterfly_grading.worker import ChannelError, parse_reply

    assert parse_reply(json.dumps(WorkerReply("j1", 3).to_json()), "j1") == 3
    for reply, named in (('{"job": "j1"}', "returncode: missing"), ('{"job": "j1", "returncode": "0"}', "returncode: "
                         "expected an integer"), ('{"job": "j1", "returncode": 0, "score": 10}', "score: unknown field")):
        with pytest.raises(ChannelError, match=f"wrong form .*WorkerReply.{named}"):
            parse_reply(reply, "j1")


def test_a_malformed_trusted_verdict_fails_only_its_notebook_by_name(monkeypatch, tmp_path):
    """What the scoring interpreter prints is read strictly: a bad check leaves that student unscored, not the batch."""
    verdicts = {"0/nb": {"test_M": {"item": "M", "score": "10", "message": ""}},  # a string score
                "1/nb": {"test_M": {"item": "M", "score": 1.0, "message": "✓ M"}}}
    monkeypatch.setattr(rescore, "_run_verifier", lambda *args: verdicts)
    first, second = rescore.verify_batch(tmp_path, [SubmissionResult("ada", A1), SubmissionResult("bo", A1)], 60, 0,
                                         jobs=1, notebooks={A1: ["nb"]})
    assert first.trusted == {} and first.unscored == ("nb",) and "needs manual grading" in first.flags
    assert any("TrustedCheck of test_M.score: expected a number, got str" in note for note in first.notes), first.notes
    assert second.trusted == {"nb/test_M": TrustedCheck("M", 1.0, "✓ M")} and second.status == "graded"


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    """A course copy with assignment 1 released (in the gradebook), no submission graded."""
    from butterfly_grading.course import STATE_DIRS

    course = tmp_path_factory.mktemp("results") / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db", *STATE_DIRS))
    done = subprocess.run([COMMAND, "grade", "--course", str(course), "release", A1], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    return course


def _grade(course, *args):
    return subprocess.run([COMMAND, "grade", "--course", str(course), *args], capture_output=True, text=True,
                          timeout=600)


def test_report_json_keeps_its_keys_and_reads_back_as_rows(released):
    status = released / "grading" / "status" / A1 / "ada.json"
    status.parent.mkdir(parents=True, exist_ok=True)
    status.write_text(json.dumps(SubmissionResult("ada", A1, flags=("error",), notes=("nbgrader failed",)).to_json()))
    (released / "submitted" / "ada" / A1).mkdir(parents=True)
    done = _grade(released, "report", A1, "--json")
    assert done.returncode == 3, done.stdout + done.stderr  # an error row needs attention
    (row,) = json.loads(done.stdout)
    # the keys (and their order) that `grade report --json` printed before the rows were typed
    assert list(row) == ["student", "assignment", "items", "score", "max_score", "status", "flags", "notes"]
    assert ReportRow.from_json(row) == ReportRow("ada", A1, {}, 0.0, 0.0, status="error", flags=("error",),
                                                 notes=("nbgrader failed",))
    status.unlink()


def test_a_bad_status_file_stops_report_and_verify_in_one_line(released):
    status = released / "grading" / "status" / A1 / "eve.json"
    status.parent.mkdir(parents=True, exist_ok=True)
    (released / "submitted" / "eve" / A1).mkdir(parents=True)
    for text, named in ((json.dumps({"student": "eve", "assignment": A1, "flags": "graded"}),
                         "SubmissionResult.flags: expected a list of strings, got str"),
                        ("{ not json", "Expecting property name")):
        status.write_text(text)
        for args in (["report", A1], ["verify", A1, "--student", "eve"]):
            done = _grade(released, *args)
            assert done.returncode == 1, (args, done.stdout, done.stderr)
            assert done.stderr.startswith(f"butterfly-edu grade {args[0]}: {status}: {named}"), done.stderr
            assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr, done.stderr
    assert status.read_text() == "{ not json"  # verify refused before writing anything
    shutil.rmtree(released / "submitted" / "eve")
    status.unlink()


def test_merge_writes_the_gradebook_total_and_remembers_a_replaced_submission(released):
    """merge (in process, no nbgrader run): a result with no scores gets 0 of the assignment's points; an unreadable
    earlier status file is named and replaced; a second submission with other files replaces the first by name."""
    from butterfly_grading.autograde import merge

    status = released / "grading" / "status" / A1 / "fay.json"
    status.parent.mkdir(parents=True, exist_ok=True)
    status.write_text('{"student": "fay"')  # cut short
    (first,) = merge(released, A1, [SubmissionResult("fay", A1, digest="1" * 64, timestamp="2026-01-05 10:00:00")])
    assert (first.score, first.max_score) == (0.0, 10.0)  # a1 has 10 points (grader/README.md)
    assert any(n.startswith(f"the earlier status file was unreadable, its history is lost: {status}") for n in first.notes)
    assert SubmissionResult.from_json(json.loads(status.read_text())) == first
    (second,) = merge(released, A1, [SubmissionResult("fay", A1, digest="2" * 64)])
    assert second.earlier == (EarlierSubmission("1" * 64, "2026-01-05 10:00:00"),)
    assert second.notes == ("resubmitted: this latest submission is graded; it replaces 1 earlier graded submission "
                            "(2026-01-05 10:00:00)",)
    done = _grade(released, "report", A1, "--json")
    rows = {row["student"]: ReportRow.from_json(row) for row in json.loads(done.stdout)}
    assert (rows["fay"].score, rows["fay"].max_score, rows["fay"].notes) == (0.0, 10.0, second.notes)


@pytest.mark.parametrize("step", sorted(STEPS))
def test_every_public_name_of_the_step_modules_has_a_docstring(step):
    module = importlib.import_module(f"butterfly_grading.{step}")
    assert module.__doc__ and "Examples\n--------" in module.__doc__, step
    for name in module.__all__:
        obj = getattr(module, name)
        if not (inspect.isclass(obj) or inspect.isroutine(obj)):
            continue  # data (dicts, tuples) cannot carry a docstring
        doc = obj.__doc__ if inspect.isclass(obj) and "__doc__" in vars(obj) else inspect.getdoc(obj)
        assert doc and doc.strip() and not doc.startswith(f"{name}("), f"{step}.{name} has no docstring"
        if inspect.isclass(obj):
            for member_name, member in vars(obj).items():
                if not member_name.startswith("_") and (inspect.isfunction(member) or isinstance(member, property)):
                    assert inspect.getdoc(member), f"{step}.{name}.{member_name} has no docstring"
        if dataclasses.is_dataclass(obj):
            assert "Examples\n    --------" in doc, f"{step}.{name}: no example"
            for f in dataclasses.fields(obj):
                assert f"\n    {f.name}\n        " in doc, f"{step}.{name}.{f.name} is not documented"
