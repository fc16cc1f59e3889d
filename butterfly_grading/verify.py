"""The trusted score: the course's checks run on the answer records, in a fresh interpreter.

    python -m butterfly_grading.verify COURSE RECORDS.json ASSIGNMENT NOTEBOOK [--module checks.items]
    python -m butterfly_grading.verify COURSE --batch MANIFEST.json [--graph-cache FOLDER]
        # MANIFEST: {"key": {"records": "records.json" or null, "assignment": ..., "notebook": ...}, ...}

prints ``{grade_id: {"item", "score", "message"[, "note"]}}`` (batch: ``{key: {...}}``) as JSON.
This interpreter never runs student code: a record is data, rebuilt by the strict parser of
:mod:`~butterfly_grading.records` (a file answer becomes a fresh file holding its
content; a function answer becomes :class:`Replay` of the outputs the kernel computed on the
spec's hidden inputs). The checks and the answer spec are read from the course folder given on
the command line (never from the submission). An item without a valid record scores 0 with the
note "no answer recorded"; the printed message of the check is kept for the feedback.

The anti-copy rule is judged here, before an item's check: ``checks.items.forbidden_of(item)``
(the library callables that compute the item's graded quantity, derived from the library's
source) against the calls into ``butterfly_edu`` that the record says student code made
(:func:`butterfly_grading.library_calls.judge`, test cells excluded). A hit scores 0 with a message
naming the call and its cell and line; a record without recorded calls is scored and noted.
With ``--graph-cache FOLDER`` the library's call graph is read from (or built once into) that
trusted folder (:func:`butterfly_grading.library_calls.use_graph_cache`), and so are the checks' values
computed from hidden inputs alone, when the course's ``checks.hidden_calls`` has ``use_cache(folder)``.

Examples
--------
>>> from butterfly_grading.verify import Replay
>>> replay = Replay([[{"int": "2"}]], [{"value": {"int": "4"}}])
>>> replay(2)
4
"""
from __future__ import annotations

import contextlib
import functools
import importlib
import io
import json
import os
import sys
import tempfile
import warnings

from .library_calls import judge, use_graph_cache
from .records import RecordError, decode, library_calls_of
from .protocol import CHECKS_MODULE, HIDDEN_CALLS_MODULE, hidden_item, master_folder, spec_path
from .recorder import MAX_FILE_BYTES, input_key

__all__ = ["verify_records", "expected_items", "score_record", "Replay", "NO_RECORD", "main"]

NO_RECORD = "no answer recorded"
#: Note of an item with an anti-copy rule whose record carries no library calls (the kernel did not record).
NOT_JUDGED = "the library calls were not recorded: the rule of the first cell was not judged"
MAX_MESSAGE = 2000
#: The trusted cache folder of ``--graph-cache`` (None: none), handed to the course's checks when they load.
_CACHE = {"folder": None}


class Replay:
    """A student's function as its recorded outputs on the spec's hidden inputs.

    Called with arguments that are not among the hidden inputs, it raises: the kernel never
    computed that output.
    """

    def __init__(self, calls, outputs, encode_call=None):
        if not isinstance(outputs, list) or len(outputs) > len(calls):
            raise RecordError("outputs: expected a list with at most one entry per hidden input")
        self.encode_call = encode_call
        self.outputs = {input_key(call): output for call, output in zip(calls, outputs)}

    def _encode(self, args):
        if self.encode_call is not None:
            return self.encode_call(args)
        from .records import encode

        return [encode(a) for a in args]

    def __call__(self, *args):
        output = self.outputs.get(input_key(self._encode(args)))
        if output is None:
            raise RuntimeError("your function was not called on this input while grading")
        if not isinstance(output, dict):
            raise RecordError("an output is not an object")
        if "error" in output and isinstance(output["error"], str):
            raise RuntimeError(output["error"][:300])
        if "unrecordable" in output:
            raise RecordError(f"your function returned a value that cannot be graded: {str(output['unrecordable'])[:200]}")
        if "value" not in output:
            raise RecordError("an output has no value")
        return decode(output["value"], path="output")


def _value_of(record, entry, encode_call):
    """The answer of a valid record, as the check sees it."""
    kind = record.get("kind")
    if kind != entry["kind"]:
        raise RecordError(f"a {kind!r} record for a {entry['kind']} answer")
    if kind == "value":
        return decode(record.get("value"))
    if kind == "function":
        return Replay(entry.get("calls", []), record.get("outputs"), encode_call)
    if kind == "file":
        name = os.path.basename(str(record.get("name") or "answer"))[:100] or "answer"
        path = os.path.join(tempfile.mkdtemp(prefix="butterfly-edu-verify-"), name)
        content = record.get("content")
        if content is not None:  # a file the notebook could not read stays missing here too
            if not isinstance(content, str) or len(content) > MAX_FILE_BYTES:
                raise RecordError("the file's content is not text within the size limit")
            with open(path, "w") as handle:
                handle.write(content)
        return path
    raise RecordError(f"unknown record kind {str(kind)[:30]!r}")


def score_record(checks, item, record, entry, encode_call=None):
    """``{"item", "score", "message"[, "note"]}`` of one item from its record (or None)."""
    if entry is None:
        return {"item": item, "score": 0.0, "message": "", "note": f"{item} is not in the answer spec"}
    answer = entry["answer"]
    if not isinstance(record, dict) or record.get("kind") in (None, "not-run", "test-failed"):
        return {"item": item, "score": 0.0, "message": f"✗ {NO_RECORD}", "note": NO_RECORD}
    namespace = {}
    note = None
    if record.get("kind") == "unrecordable":
        return {"item": item, "score": 0.0, "note": "the answer could not be recorded",
                "message": f"✗ {answer} cannot be graded: {str(record.get('error', ''))[:300]}"}
    try:
        if record.get("kind") != "missing":
            namespace[answer] = _value_of(record, entry, encode_call)
        calls = library_calls_of(record)
    except RecordError as error:
        return {"item": item, "score": 0.0, "message": f"✗ {NO_RECORD}: the answer record is invalid",
                "note": f"{NO_RECORD} (invalid record: {str(error)[:200]})"}
    forbidden = checks.forbidden_of(item) if hasattr(checks, "forbidden_of") else frozenset()
    if forbidden and calls is None:
        note = NOT_JUDGED
    elif forbidden:
        finding = judge(calls.calls, forbidden, calls.test_cells)
        if finding is not None:  # the rule of the first cell: the check does not run
            return {"item": item, "score": 0.0, "message": f"✗ {finding.message(calls.answer_cells)}"[:MAX_MESSAGE]}
        if calls.truncated:
            note = "the kernel recorded only the first library calls (too many): the rule of the first cell " \
                   "was judged on those"
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            score = float(checks.grade(item, namespace))
    except BaseException as error:  # noqa: BLE001 - even SystemExit: one record never ends the batch
        if isinstance(error, KeyboardInterrupt):
            raise
        score, note = 0.0, f"the check failed on this record ({type(error).__name__}: {str(error)[:200]})"
    result = {"item": item, "score": score, "message": out.getvalue().strip()[:MAX_MESSAGE]}
    if note:
        result["note"] = note
    return result


def _course_checks(course, module):
    if str(course) not in sys.path:
        sys.path.insert(0, str(course))
    checks = importlib.import_module(module)
    package = module.split(".")[0]
    try:
        calls = importlib.import_module(f"{package}.{HIDDEN_CALLS_MODULE.partition('.')[2]}")
    except ImportError:
        return checks, None, None
    calls.prepare()
    if _CACHE["folder"] is not None and hasattr(calls, "use_cache"):
        calls.use_cache(_CACHE["folder"])
    return checks, calls, calls.encode_call


def expected_items(course, assignment, notebook):
    """``{grade_id: item}`` of the master's hidden tests (the trusted list of what must be scored).

    The master (a file of the course, never of a student) is read as plain notebook JSON, once per
    version of the file: importing nbformat (its schema validator) and nbgrader cost this
    interpreter about 1.5 s of CPU, more than scoring a class's records of one item.
    """
    path = master_folder(course, assignment) / f"{notebook}.ipynb"
    info = os.stat(path)
    return dict(_expected_items(str(path), info.st_mtime_ns, info.st_size))


@functools.lru_cache(maxsize=64)
def _expected_items(path, _mtime_ns, _size):
    with open(path, encoding="utf-8") as handle:
        master = json.load(handle)
    if not isinstance(master, dict) or master.get("nbformat") != 4 or not isinstance(master.get("cells"), list):
        raise ValueError(f"{path}: not a version 4 notebook")
    found = {}
    for cell in master["cells"]:
        meta = cell.get("metadata", {}).get("nbgrader", {})
        # a test cell as nbgrader sees it (preprocessors.is_test_cell): graded code, not a solution
        if cell.get("cell_type") != "code" or not meta.get("grade") or meta.get("solution"):
            continue
        source = cell.get("source", "")
        item = hidden_item(source if isinstance(source, str) else "".join(source))
        if item:
            found[meta["grade_id"]] = item
    return tuple(found.items())


def verify_records(course, records, assignment, notebook, module=CHECKS_MODULE):
    """Trusted scores of one notebook: ``{grade_id: {"item", "score", "message"[, "note"]}}``.

    ``records`` is the harvested file's content (``{"items": {grade_id: record}, "sources": [...]}``),
    or None when there is none; the items to score come from the master, so a record that is
    missing (blanked cells, a dead kernel) scores 0 by name.
    """
    expected = expected_items(course, assignment, notebook)
    if not expected:
        return {}
    checks, _calls, encode_call = _course_checks(course, module)
    with open(spec_path(course, assignment)) as handle:
        spec = json.load(handle)
    records = records if isinstance(records, dict) else {}
    items = records.get("items") if isinstance(records.get("items"), dict) else {}
    results = {}
    for grade_id, item in expected.items():
        record = items.get(grade_id)
        if isinstance(record, dict) and record.get("item") != item:
            record = None  # a record of another item under this id is no record of this one
        results[grade_id] = score_record(checks, item, record, spec["items"].get(item), encode_call)
    return results


def main(argv=None):
    """Entry point of the fresh interpreter: read records, score them, write the verdicts."""
    argv = list(sys.argv[1:] if argv is None else argv)
    module = CHECKS_MODULE
    if "--module" in argv:
        i = argv.index("--module")
        module = argv[i + 1]
        del argv[i:i + 2]
    if "--graph-cache" in argv:  # a trusted folder of the instructor's (rescore passes the course's grading state)
        i = argv.index("--graph-cache")
        use_graph_cache(argv[i + 1])
        _CACHE["folder"] = argv[i + 1]
        del argv[i:i + 2]
    batch = "--batch" in argv
    if batch:
        argv.remove("--batch")
        course, manifest = argv
        with open(manifest) as handle:
            files = json.load(handle)
    else:
        course, path, assignment, notebook = argv
        files = {"": {"records": path, "assignment": assignment, "notebook": notebook}}
    out = {}
    for key, job in files.items():
        try:
            records = None
            try:  # an unreadable records file is no record: every item scores 0 by name
                if job.get("records") and os.path.getsize(job["records"]) <= 20 * MAX_FILE_BYTES:
                    with open(job["records"]) as handle:
                        records = json.load(handle)
            except (OSError, ValueError):
                records = None
            out[key] = verify_records(course, records, job["assignment"], job["notebook"], module)
        except Exception as error:  # noqa: BLE001 - one unreadable file is reported, the batch goes on
            out[key] = {"error": f"{type(error).__name__}: {error}"[:300]}
    print(json.dumps(out if batch else out[""]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
