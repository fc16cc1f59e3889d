"""nbgrader preprocessors of the hardened grading pipeline (configured in the course's ``nbgrader_config.py``).

Autograde (``Autograde.autograde_preprocessors``):

* :class:`RecordAnswers` (before ``Execute``) drops the hidden block of each test cell
  (the checks never run in the student's kernel) and adds after it a cell that records
  the answer as plain data (:mod:`butterfly_grading.recorder`);
* :class:`HarvestAnswers` (after ``Execute``) removes those cells again, restores the test
  cells' sources and writes the records to
  ``<course>/grading/records/<assignment>/<student>/<notebook>.json``; the trusted scores
  are computed from them outside the kernel (:mod:`butterfly_grading.verify`);
* :class:`TruncateOutputs` cuts every output to ``max_chars`` characters (nbgrader's
  ``LimitOutput`` counts lines only, so one 50 MB line passes it);
* :class:`HarmlessStderr` (before ``SaveAutoGrades``) turns stderr streams of cells
  without an error into stdout, since nbgrader scores a cell that wrote to stderr as 0.

Feedback (``GenerateFeedback.preprocessors``, after ``ClearHiddenTests``):

* :class:`ScrubTracebacks` reduces every traceback to ``ExceptionName: message``,
  so the feedback never shows the hidden line that failed.

Examples
--------
>>> import nbformat
>>> from butterfly_grading.preprocessors import is_test_cell
>>> cell = nbformat.v4.new_code_cell("check()")
>>> cell.metadata["nbgrader"] = {"grade": True, "solution": False}
>>> is_test_cell(cell)
True
"""
from __future__ import annotations

import json
import secrets
from pathlib import Path

from nbgrader.preprocessors import NbGraderPreprocessor as Preprocessor  # enabled by default, unlike nbconvert's
from nbformat.v4 import new_code_cell
from traitlets import Integer, Unicode

from .protocol import (CHECKS_MODULE, HIDDEN_BEGIN, HIDDEN_CALL, HIDDEN_END, find_course_root, records_path,
                       without_hidden_tests)
from .recorder import MIME

__all__ = ['is_test_cell', 'records_path', 'RecordAnswers', 'HarvestAnswers', 'TruncateOutputs', 'HarmlessStderr',
           'ScrubTracebacks', 'TRUNCATION_NOTE', 'HIDDEN_BEGIN', 'HIDDEN_END', 'without_hidden_tests']

#: First line of each test cell at autograde (:func:`butterfly_grading.library_calls.mark_test_cell`).
MARK_TEST_CELL = '__import__("butterfly_grading.library_calls", fromlist=["mark_test_cell"]).mark_test_cell()\n'
#: Largest answer record kept (a file answer is at most 5 MB; a record is data, never more than this).
MAX_RECORD_CHARS = 12_000_000
TRUNCATION_NOTE = "\n... [output truncated by the grader: {dropped} characters dropped]\n"


def _meta(cell):
    return cell.get("metadata", {}).get("nbgrader", {})


def is_test_cell(cell):
    """True for an autograded test cell (nbgrader ``grade`` without ``solution``)."""
    meta = _meta(cell)
    return cell.get("cell_type") == "code" and bool(meta.get("grade")) and not meta.get("solution")


class RecordAnswers(Preprocessor):
    """Make each hidden test a recording of the answer: the checks themselves never run in the kernel.

    Each test cell naming an item (:data:`~butterfly_grading.recorder.HIDDEN_CALL`) keeps
    only its visible tests for the run, and a cell calling
    :func:`~butterfly_grading.recorder.record` follows it. The scores come from the trusted
    re-check of the records (:mod:`butterfly_grading.verify`); nbgrader's own result of the
    cell is a preview.
    """

    checks_module = Unicode(CHECKS_MODULE, help="module (under the course root) with grade(item, namespace)").tag(
        config=True)

    def preprocess(self, nb, resources):
        self._install_spec(resources)
        nonce = secrets.token_hex(8)
        originals = {}
        resources.setdefault("butterfly_edu", {}).update(nonce=nonce, hidden_sources=originals)
        cells = []
        for cell in nb.cells:
            cells.append(cell)
            match = HIDDEN_CALL.search(cell.source) if is_test_cell(cell) else None
            if match:
                grade_id = _meta(cell).get("grade_id")
                originals[grade_id] = cell.source
                # the test cell's own library calls (its visible tests) are the course's, not the student's
                cell.source = MARK_TEST_CELL + without_hidden_tests(cell.source)
                recorder = new_code_cell(f'__import__("butterfly_grading.recorder", fromlist=["record"]).record('
                                         f'{match["item"]!r}, globals(), nonce={nonce!r})')
                recorder.metadata["butterfly_edu"] = {"recorder": match["item"], "grade_id": grade_id}
                cells.append(recorder)
        nb.cells = cells
        return nb, resources


    @staticmethod
    def _install_spec(resources):
        """Put the course's answer spec next to the notebook (plain ``nbgrader autograde`` does not copy it)."""
        from .recorder import SPEC_NAME, spec_path

        assignment = resources.get("nbgrader", {}).get("assignment")
        folder = resources.get("metadata", {}).get("path")
        if not assignment or not folder:
            return
        try:
            source = spec_path(find_course_root(), assignment)
        except RuntimeError:
            return
        target = Path(folder) / SPEC_NAME
        if source.is_file():
            if target.is_symlink() or target.exists():
                target.unlink()
            target.write_bytes(source.read_bytes())


class HarvestAnswers(Preprocessor):
    """Remove the recorder cells, restore the hidden tests' sources, and write the records and code cells.

    The records file (:func:`records_path`) holds ``{"assignment", "notebook", "items": {grade_id:
    record}, "sources": [code cells]}``; a recorder cell with no record, a record of another item
    or several records gives ``{"kind": "not-run"}`` (no answer).
    """

    def preprocess(self, nb, resources):
        state = resources.get("butterfly_edu", {})
        nonce, originals = state.get("nonce"), state.get("hidden_sources", {})
        records, kept = {}, []
        for cell in nb.cells:
            info = cell.get("metadata", {}).get("butterfly_edu", {})
            if "recorder" not in info:
                grade_id = _meta(cell).get("grade_id")
                if is_test_cell(cell) and grade_id in originals:
                    cell.source = originals[grade_id]
                kept.append(cell)
                continue
            record = {"item": info["recorder"], "kind": "not-run"}
            candidates, errors = [], []
            for output in cell.get("outputs", []):
                data = output.get("data", {})
                if MIME in data:
                    candidates.append(data[MIME])
                elif output.get("output_type") == "error":
                    errors.append(f"{output.get('ename')}: {str(output.get('evalue', ''))[:200]}")
            valid = [c for c in candidates if isinstance(c, dict) and c.get("nonce") == nonce
                     and c.get("item") == info["recorder"] and len(json.dumps(c)) <= MAX_RECORD_CHARS]
            if len(candidates) == 1 and len(valid) == 1:
                record = dict(valid[0])
            elif candidates:
                errors.append(f"{len(candidates)} answer records, {len(valid)} with this run's nonce and item "
                              "(forged?): none is used")
            if errors:
                record["recorder_errors"] = errors
            # a recorder cell that failed (a function answer that hangs or exhausts memory) is reported on
            # its test cell, where the report and the feedback look for it
            failures = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
            if failures and kept and is_test_cell(kept[-1]):
                kept[-1].setdefault("outputs", []).extend(failures)
            record["item"] = info["recorder"]
            records[info.get("grade_id") or info["recorder"]] = record
        nb.cells = kept
        meta = resources.get("nbgrader", {})
        if {"assignment", "student", "notebook"} <= set(meta):
            sources = [c.source for c in kept if c.get("cell_type") == "code"]
            path = records_path(find_course_root(), meta["assignment"], meta["student"], meta["notebook"])
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"assignment": meta["assignment"], "notebook": meta["notebook"],
                                        "items": records, "sources": sources}))
        return nb, resources


class TruncateOutputs(Preprocessor):
    """Cut each cell's outputs to ``max_chars`` characters in total (text, html, json, images)."""

    max_chars = Integer(20000, help="characters of output kept per cell").tag(config=True)

    def preprocess_cell(self, cell, resources, index):
        if cell.get("cell_type") != "code":
            return cell, resources
        budget, dropped_total = self.max_chars, 0
        for output in cell.get("outputs", []):
            fields = []
            if "text" in output:
                fields.append((output, "text"))
            for mime in list(output.get("data", {})):
                fields.append((output["data"], mime))
            if "traceback" in output:
                text = "\n".join(output["traceback"])
                if len(text) > budget:
                    output["traceback"] = [text[:max(budget, 0)]]
                    dropped_total += len(text) - max(budget, 0)
                budget -= min(len(text), max(budget, 0))
            for holder, name in fields:
                value = holder[name]
                text = value if isinstance(value, str) else json.dumps(value) if not isinstance(value, list) else "".join(value)
                if len(text) <= budget:
                    budget -= len(text)
                    continue
                dropped = len(text) - max(budget, 0)
                dropped_total += dropped
                if isinstance(value, str) or isinstance(value, list):
                    holder[name] = text[:max(budget, 0)] + (TRUNCATION_NOTE.format(dropped=dropped)
                                                            if name in ("text", "text/plain") else "")
                else:
                    holder[name] = {"truncated": True}
                budget = 0
        if dropped_total:
            cell.metadata.setdefault("butterfly_edu", {})["truncated"] = dropped_total
            resources.setdefault("butterfly_edu", {}).setdefault("truncated", []).append(index)
        return cell, resources


class HarmlessStderr(Preprocessor):
    """Make stderr of cells that raised no error into stdout (nbgrader zeroes any cell with stderr)."""

    def preprocess_cell(self, cell, resources, index):
        if cell.get("cell_type") != "code":
            return cell, resources
        outputs = cell.get("outputs", [])
        if any(o.get("output_type") == "error" for o in outputs):
            return cell, resources
        for output in outputs:
            if output.get("output_type") == "stream" and output.get("name") == "stderr":
                output["name"] = "stdout"
                output["text"] = "".join("[stderr] " + line for line in output["text"].splitlines(True))
                cell.metadata.setdefault("butterfly_edu", {})["stderr"] = True
        return cell, resources


class ScrubTracebacks(Preprocessor):
    """Reduce every traceback to one line ``Name: message`` (feedback only).

    All code cells, not only the test cells: a student's function failing inside a
    hidden check raises in the test cell, but a cell the student added could print
    a frame of the checks too; the message itself is kept.
    """

    max_message = Integer(300).tag(config=True)

    def preprocess_cell(self, cell, resources, index):
        if cell.get("cell_type") != "code":
            return cell, resources
        for output in cell.get("outputs", []):
            if output.get("output_type") == "error":
                message = str(output.get("evalue", ""))[: self.max_message]
                output["evalue"] = message
                output["traceback"] = [f"{output.get('ename', 'Error')}: {message}"]
        return cell, resources
