"""nbgrader preprocessors of the hardened grading pipeline (configured in the course's ``nbgrader_config.py``).

Autograde (``Autograde.autograde_preprocessors``):

* :class:`RecordAnswers` (before ``Execute``) adds after each hidden test cell a
  cell that records the answer the test saw (:mod:`butterfly_edu.grading.recorder`);
* :class:`HarvestAnswers` (after ``Execute``) removes those cells again and writes
  their records to ``<course>/grading/records/<assignment>/<student>/<notebook>.json``;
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
>>> from butterfly_edu.grading.preprocessors import is_test_cell
>>> cell = nbformat.v4.new_code_cell("check()")
>>> cell.metadata["nbgrader"] = {"grade": True, "solution": False}
>>> is_test_cell(cell)
True
"""
from __future__ import annotations

import json
import os
import re
import secrets
from pathlib import Path

from nbgrader.preprocessors import NbGraderPreprocessor as Preprocessor  # enabled by default, unlike nbconvert's
from nbformat.v4 import new_code_cell
from traitlets import Integer, Unicode

from .recorder import MIME

__all__ = ['is_test_cell', 'course_root', 'records_path', 'RecordAnswers', 'HarvestAnswers', 'TruncateOutputs', 'HarmlessStderr', 'ScrubTracebacks', 'GRADE_CALL', 'TRUNCATION_NOTE']

GRADE_CALL = re.compile(r"""\.grade\(\s*(['"])(?P<item>\w+)\1\s*,\s*globals\(\)\s*\)""")
TRUNCATION_NOTE = "\n... [output truncated by the grader: {dropped} characters dropped]\n"


def _meta(cell):
    return cell.get("metadata", {}).get("nbgrader", {})


def is_test_cell(cell):
    """True for an autograded test cell (nbgrader ``grade`` without ``solution``)."""
    meta = _meta(cell)
    return cell.get("cell_type") == "code" and bool(meta.get("grade")) and not meta.get("solution")


def course_root(start=None):
    """The folder above ``start`` (default: the working directory) holding ``nbgrader_config.py``."""
    here = Path(start or os.getcwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "nbgrader_config.py").is_file():
            return folder
    raise RuntimeError(f"no nbgrader_config.py above {here}")


def records_path(root, assignment, student, notebook):
    """Where the recorded answers of one student's notebook are kept in the course."""
    return Path(root) / "grading" / "records" / assignment / student / f"{notebook}.json"


class RecordAnswers(Preprocessor):
    """Insert, after every hidden test cell, a cell recording the answer it graded."""

    checks_module = Unicode("checks.items", help="module (under the course root) with grade(item, namespace)").tag(
        config=True)

    def preprocess(self, nb, resources):
        nonce = secrets.token_hex(8)
        resources.setdefault("butterfly_edu", {})["nonce"] = nonce
        cells = []
        for cell in nb.cells:
            cells.append(cell)
            match = GRADE_CALL.search(cell.source) if is_test_cell(cell) else None
            if match:
                # the module path is split so that the source does not name the library
                # (the course's checks treat a cell naming butterfly_edu as using the library)
                source = (f'__import__("importlib").import_module("butterfly" + "_edu.grading.recorder").record('
                          f'{match["item"]!r}, globals(), module={self.checks_module!r}, nonce={nonce!r})')
                recorder = new_code_cell(source)
                recorder.metadata["butterfly_edu"] = {"recorder": match["item"],
                                                      "grade_id": _meta(cell).get("grade_id")}
                cells.append(recorder)
        nb.cells = cells
        return nb, resources


class HarvestAnswers(Preprocessor):
    """Remove the recorder cells and write their records next to the course's grading state."""

    def preprocess(self, nb, resources):
        nonce = resources.get("butterfly_edu", {}).get("nonce")
        records, kept = {}, []
        for cell in nb.cells:
            info = cell.get("metadata", {}).get("butterfly_edu", {})
            if "recorder" not in info:
                kept.append(cell)
                continue
            record = {"item": info["recorder"], "kind": "not-run"}
            errors = []
            for output in cell.get("outputs", []):
                data = output.get("data", {})
                if MIME in data and isinstance(data[MIME], dict):
                    candidate = dict(data[MIME])
                    if candidate.get("nonce") == nonce and candidate.get("item") == info["recorder"]:
                        record = candidate
                    else:
                        errors.append("a record with a wrong nonce or item (forged?)")
                elif output.get("output_type") == "error":
                    errors.append(f"{output.get('ename')}: {output.get('evalue', '')[:200]}")
            if errors:
                record["recorder_errors"] = errors
            record["grade_id"] = info.get("grade_id")
            records[info.get("grade_id") or info["recorder"]] = record
        nb.cells = kept
        meta = resources.get("nbgrader", {})
        if {"assignment", "student", "notebook"} <= set(meta):
            path = records_path(course_root(), meta["assignment"], meta["student"], meta["notebook"])
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(records, indent=1))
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
