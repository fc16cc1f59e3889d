"""The kernel's side of grading: record each graded answer as plain data, nothing else.

The student's kernel never runs the course's checks (they hold the references and the
mistake catalogue). At autograde, :class:`~butterfly_grading.preprocessors.RecordAnswers`
removes the hidden block of each test cell and adds after it a cell calling :func:`record`,
which emits one display output of MIME type :data:`MIME`:

* a value answer (sympy object, number, tuple, list, dict, array): its
  :mod:`~butterfly_grading.records` tree;
* a function answer: the student's function is called HERE on the item's hidden
  inputs, and only the outputs (record trees, or the error's one-line text) are kept;
* a file answer (e.g. a solution file's path): the file's content (bounded).

Every record also carries :func:`butterfly_grading.library_calls.snapshot`: the calls into
``butterfly_edu`` that student code made before it (and while the recorder called a function
answer), with the course's own cells named, from which the trusted side judges the anti-copy
rule; ``None`` when the kernel did not load the recording extension.

The hidden inputs come from the assignment's *answer spec* (:data:`SPEC_NAME`, next to
the notebook), plain data derived on the trusted side from the checks
(``grader/checks/hidden_calls.py``); inputs that are functions (a4's ``alpha(phi)``)
are descriptions that :func:`rebuild_input` turns into functions with the public
library. Scores are computed elsewhere (:mod:`butterfly_grading.verify`) from these
records; nothing in a record is executed there.

Examples
--------
>>> from butterfly_grading.recorder import make_record
>>> spec = {"items": {"x": {"answer": "x", "kind": "value"}}}
>>> make_record("x", {"x": (4, 2)}, spec)["value"]
{'tuple': [{'int': '4'}, {'int': '2'}]}
>>> make_record("x", {}, spec)["kind"]
'missing'
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
from pathlib import Path

from . import library_calls
from .protocol import HIDDEN_CALL, VISIBLE_CHECKS, master_folder, spec_path
from .records import RecordError, decode, encode

__all__ = ["MIME", "SPEC_NAME", "MAX_CALLS", "MAX_FILE_BYTES", "HIDDEN_CALL", "record", "make_record",
           "rebuild_input", "input_key", "public_files", "install_public_files", "spec_path"]

MIME = "application/vnd.butterfly-edu.answer+json"
#: The assignment's answer spec, next to the notebook in the kernel's folder.
SPEC_NAME = "answer_spec.json"
MAX_CALLS = 400
#: Largest file answer kept in a record (a solution file is about 100 kB).
MAX_FILE_BYTES = 5_000_000
#: Longest error text kept of a failing call.
MAX_ERROR = 300
# HIDDEN_CALL and spec_path: the course's side of the contract, in .protocol (re-exported here).


def public_files(course_root, assignment):
    """Files the grading kernel needs next to the notebook: ``{name: path on the host}``.

    Only these are shown to the sandbox (read-only): the released ``course_checks.py``
    (visible tests) and the answer spec (which answers to record, and the hidden inputs of
    function answers). No check, reference or mistake is among them.

    Examples
    --------
    >>> from pathlib import Path
    >>> sorted(public_files(Path("grader"), "a1_curve_geometry"))
    ['answer_spec.json', 'course_checks.py']
    """
    return {VISIBLE_CHECKS: master_folder(course_root, assignment) / VISIBLE_CHECKS,
            SPEC_NAME: spec_path(course_root, assignment)}


def install_public_files(course_root, assignment, folder):
    """Copy :func:`public_files` into a submission's folder (the unsandboxed path), replacing any student copy."""
    for name, source in public_files(course_root, assignment).items():
        target = Path(folder) / name
        if target.is_symlink() or target.is_file():
            target.unlink()
        elif target.is_dir():
            shutil.rmtree(target)
        if source.is_file():
            shutil.copyfile(source, target)


# -- inputs that are functions -----------------------------------------------------------
_BUILT = {}


def _reduced_coefficients(data):
    """alpha, beta, gamma of one robot and servo constraint as callables sharing one evaluation per phi (cached per case)."""
    key = json.dumps(data, sort_keys=True)
    if key not in _BUILT:
        from butterfly_edu.parameters import RobotParameters
        from butterfly_edu.planning import FAMILIES
        from butterfly_edu.robot import ButterflyRobot

        robot = ButterflyRobot(RobotParameters.from_dict(data["robot"], "answer spec robot"))
        vhc = FAMILIES[data["family"]](robot, tuple(data["parameters"]))
        _BUILT[key] = robot.reduced_dynamics(vhc).coefficient_functions()  # the same closures as the checks'
    return _BUILT[key]


def _coefficient_function(data):
    return _reduced_coefficients(data["case"])[int(data["index"])]


#: Builders of function-valued hidden inputs: ``{"callable": name, "data": ...}`` -> a function.
BUILDERS = {"reduced_coefficient": _coefficient_function}


def rebuild_input(node):
    """A hidden input from its spec node: a record tree, or a ``callable`` description."""
    if isinstance(node, dict) and set(node) == {"callable", "data"}:
        return BUILDERS[node["callable"]](node["data"])
    return decode(node, path="input")


def input_key(nodes):
    """The lookup key of one call's encoded arguments (floats to 12 significant digits).

    Rounding makes the key the same on machines whose last bits of a computed input differ.
    """
    def normal(node):
        if isinstance(node, dict):
            out = {}
            for k, v in node.items():
                if k in ("float", "Float") and isinstance(v, str):
                    try:
                        v = format(float(v), ".12g")
                    except ValueError:
                        pass
                out[k] = normal(v)
            return out
        if isinstance(node, list):
            return [normal(v) for v in node]
        return node

    return json.dumps(normal(nodes), sort_keys=True)


# -- in the kernel -------------------------------------------------------------------------
def _text(error):
    return f"{type(error).__name__}: {error}"[:MAX_ERROR]


def _encoded(value):
    try:
        return {"value": encode(value)}
    except RecordError as error:
        return {"unrecordable": str(error)[:MAX_ERROR]}
    except Exception as error:  # noqa: BLE001 - a hostile object's method raising
        return {"unrecordable": _text(error)}


def make_record(item, namespace, spec, nonce=""):
    """The record of ``item``: the answer as data (see the module docstring)."""
    entry = spec.get("items", {}).get(item)
    record = {"item": item, "nonce": nonce}
    if entry is None:
        record.update(kind="unrecordable", error=f"the answer spec has no item {item!r}")
        return record
    answer = record["answer"] = entry["answer"]
    if answer not in namespace:
        record["kind"] = "missing"
        record.update(library_calls.snapshot())
        return record
    value = namespace[answer]
    if entry["kind"] == "function" and callable(value) and not isinstance(value, type):
        outputs = []
        for call in entry.get("calls", [])[:MAX_CALLS]:
            try:
                args = [rebuild_input(node) for node in call]
            except Exception as error:  # noqa: BLE001 - a broken spec: recorded, graded 0 there
                outputs.append({"error": f"the hidden input could not be rebuilt ({_text(error)})"})
                continue
            try:
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    result = library_calls.call_answer(value, args, namespace, answer)
            except Exception as error:  # noqa: BLE001 - the student's function failing is its output
                outputs.append({"error": _text(error)})
                continue
            outputs.append(_encoded(result))
        record.update(kind="function", outputs=outputs)
    elif entry["kind"] == "file" and isinstance(value, (str, os.PathLike)):
        record.update(kind="file", name=os.path.basename(os.fspath(value))[:200])
        try:
            with open(value, "rb") as handle:
                content = handle.read(MAX_FILE_BYTES + 1)
            if len(content) > MAX_FILE_BYTES:
                record["file_error"] = f"larger than {MAX_FILE_BYTES} bytes"
            else:
                record["content"] = content.decode("utf-8", errors="replace")
        except OSError as error:
            record["file_error"] = f"{type(error).__name__}: {error.strerror}"
    else:
        encoded = _encoded(value)
        if "value" in encoded:
            record.update(kind="value", value=encoded["value"])
        else:
            record.update(kind="unrecordable", error=encoded["unrecordable"])
    record.update(library_calls.snapshot())  # after the function answer ran: its calls count too
    return record


def _load_spec():
    with open(SPEC_NAME) as handle:
        return json.load(handle)


def record(item, namespace, nonce=""):
    """Emit the record of ``item`` as a display output (called by the inserted recorder cell)."""
    from IPython.display import display

    try:
        spec = _load_spec()
    except (OSError, ValueError) as error:
        data = {"item": item, "nonce": nonce, "kind": "unrecordable", "error": f"no answer spec ({_text(error)})"}
    else:
        data = make_record(item, namespace, spec, nonce)
    display({MIME: data}, raw=True)
