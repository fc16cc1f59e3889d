"""Recording graded answers inside the kernel, and loading them back safely elsewhere.

The autograde pipeline (:class:`~butterfly_edu.grading.preprocessors.RecordAnswers`)
adds, after every hidden test cell ``...grade("<item>", globals())``, a cell that
calls :func:`record`. It serializes the answer as the test saw it:

* a value (sympy object, number, tuple, list, array) as ``sympy.srepr``/``repr`` data;
* a file answer (an item listed in the checks' ``FILE_ANSWERS``, e.g. a solution
  file's path) by the file's content, re-created in a fresh folder for the re-check;
* a function by its calls: the course's check is run once more on a recording
  proxy (with a private copy of the checks package, so a patched
  ``sys.modules["checks..."]`` is not used), and every ``(arguments, result)``
  pair is stored.

The record is emitted as a display output of MIME type :data:`MIME` and
harvested, outside the kernel, by :class:`~butterfly_edu.grading.preprocessors.HarvestAnswers`.
``butterfly-edu grade verify`` re-runs the checks on the records in a fresh
interpreter (:mod:`butterfly_edu.grading.verify`). :func:`loads` rebuilds a
value without running code from the record: only literals and calls of sympy
class names are accepted (the record is written by student-controlled code).

Known limit: the record is made in the student's interpreter, so a student who
knows this module could forge it; forging it needs the right answer, which
defeats the purpose of forging.

Examples
--------
>>> import sympy as sp
>>> from butterfly_edu.grading.recorder import dump, load
>>> x = sp.Symbol("x")
>>> load(dump(sp.sin(x) + 1)) == sp.sin(x) + 1
True
"""
from __future__ import annotations

import ast
import contextlib
import functools
import importlib
import importlib.util
import io
import json
import math
import os
import sys

__all__ = ['dump', 'key', 'load', 'make_record', 'record', 'Replay', 'value_of', 'finite', 'MIME', 'MAX_CALLS', 'MAX_FILE_BYTES']

MIME = "application/vnd.butterfly-edu.answer+json"
_PRIVATE = "_butterfly_edu_private_checks"
MAX_CALLS = 200
#: Largest file answer kept in a record (a solution file is about 100 kB).
MAX_FILE_BYTES = 5_000_000


# -- serialization ---------------------------------------------------------------
def dump(value, depth=0):
    """JSON-able description of ``value`` (see :func:`load`)."""
    import numpy as np
    import sympy as sp

    if depth > 20:
        return {"unsupported": "nesting too deep"}
    if isinstance(value, (sp.Basic, sp.MatrixBase)):
        return {"sympy": sp.srepr(value)}
    if isinstance(value, np.ndarray):
        return {"ndarray": dump(value.tolist(), depth + 1), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, str)):
        return {"py": repr(value)}
    if isinstance(value, float):
        return {"float": repr(value)}
    if isinstance(value, complex):
        return {"complex": [repr(value.real), repr(value.imag)]}
    if isinstance(value, (tuple, list)):
        return {type(value).__name__: [dump(v, depth + 1) for v in value]}
    if isinstance(value, dict):
        return {"dict": [[dump(k, depth + 1), dump(v, depth + 1)] for k, v in value.items()]}
    return {"unsupported": type(value).__name__}


def key(args):
    """Lookup key of a call's arguments."""
    return json.dumps([dump(a) for a in args], sort_keys=True)


@functools.lru_cache(maxsize=None)
def _sympy_namespace():
    import sympy as sp

    names = {n: getattr(sp, n) for n in dir(sp) if not n.startswith("_")}
    from sympy.matrices import immutable

    names.update(ImmutableDenseMatrix=immutable.ImmutableDenseMatrix, ImmutableMatrix=immutable.ImmutableMatrix)
    return names


_ALLOWED_NODES = (ast.Expression, ast.Call, ast.Name, ast.Load, ast.Constant, ast.Tuple, ast.List, ast.keyword,
                  ast.UnaryOp, ast.USub, ast.UAdd)


def _safe_sympy(text):
    """Rebuild a ``srepr`` string: only constants, lists/tuples and calls of public sympy names."""
    tree = ast.parse(text, mode="eval")
    namespace = _sympy_namespace()
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ValueError(f"not a sympy srepr: {type(node).__name__} found")
        if isinstance(node, ast.Name) and node.id not in namespace:
            raise ValueError(f"not a sympy srepr: unknown name {node.id}")
    return eval(compile(tree, "<record>", "eval"), {"__builtins__": {}}, namespace)  # noqa: S307 - checked above


def load(data):
    """The value described by :func:`dump` data."""
    import numpy as np

    (kind, payload), *rest = data.items()
    if kind == "sympy":
        return _safe_sympy(payload)
    if kind == "py":
        return ast.literal_eval(payload)
    if kind == "float":
        return float(payload)
    if kind == "complex":
        return complex(float(payload[0]), float(payload[1]))
    if kind == "tuple":
        return tuple(load(v) for v in payload)
    if kind == "list":
        return [load(v) for v in payload]
    if kind == "ndarray":
        return np.array(load(payload), dtype=dict(rest).get("dtype"))
    if kind == "dict":
        return {load(k): load(v) for k, v in payload}
    raise ValueError(f"an answer of type {payload} cannot be recorded")


# -- in the kernel -----------------------------------------------------------------
def _private_checks(course_root, module):
    """A private import of the course's checks package (not the one in ``sys.modules``)."""
    package, _, submodule = module.partition(".")
    name = f"{_PRIVATE}_{package}"
    if name not in sys.modules:
        folder = os.path.join(course_root, package)
        spec = importlib.util.spec_from_file_location(name, os.path.join(folder, "__init__.py"),
                                                      submodule_search_locations=[folder])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return importlib.import_module(f"{name}.{submodule}") if submodule else sys.modules[name]


class _Recording:
    def __init__(self, function, calls):
        self.function, self.calls = function, calls

    def __call__(self, *args):
        entry = {"key": key(args)}
        try:
            result = self.function(*args)
        except Exception as error:  # noqa: BLE001 - recorded, re-raised for the check
            entry["error"] = f"{type(error).__name__}: {error}"[:500]
            if len(self.calls) < MAX_CALLS:
                self.calls.append(entry)
            raise
        entry["result"] = dump(result)
        if len(self.calls) < MAX_CALLS:
            self.calls.append(entry)
        return result


def make_record(item, namespace, course_root=None, module="checks.items", nonce=""):
    """The record of ``item`` as the hidden test saw it."""
    record = {"item": item, "nonce": nonce}
    try:
        shell = get_ipython()  # noqa: F821 - inside IPython only
        last = shell.last_execution_result
        if last is not None and not last.success:
            record["kind"] = "test-failed"  # the test cell raised or was interrupted: it earned 0 anyway
            return record
    except NameError:
        pass
    # several items can grade one answer (the checks' ANSWER_OF, e.g. five margins of one servo choice)
    answer = record["answer"] = _checks_attribute(course_root, module, "ANSWER_OF", {}).get(item, item)
    if answer not in namespace:
        record["kind"] = "missing"
        return record
    value = namespace[answer]
    if callable(value) and not isinstance(value, type):
        calls = []
        proxy_namespace = dict(namespace)
        proxy_namespace[answer] = _Recording(value, calls)
        try:
            checks = _private_checks(course_root or _find_course_root(), module)
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                checks.grade(item, proxy_namespace)
        except Exception as error:  # noqa: BLE001 - recording must never break grading
            record["record_error"] = f"{type(error).__name__}: {error}"[:500]
        record.update(kind="function", calls=calls)
    elif isinstance(value, (str, os.PathLike)) and answer in _checks_attribute(course_root, module, "FILE_ANSWERS", ()):
        record.update(kind="file", name=os.path.basename(os.fspath(value)))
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
        try:
            record.update(kind="value", value=dump(value))
        except Exception as error:  # noqa: BLE001
            record.update(kind="value", value={"unsupported": f"{type(error).__name__}"})
    return record


def _checks_attribute(course_root, module, name, default):
    """An attribute of the course's checks module (private copy), or ``default`` outside a course."""
    try:
        return getattr(_private_checks(course_root or _find_course_root(), module), name, default)
    except Exception:  # noqa: BLE001 - no course here: plain items
        return default


def _find_course_root():
    here = os.path.abspath(os.getcwd())
    while not os.path.isfile(os.path.join(here, "nbgrader_config.py")):
        parent = os.path.dirname(here)
        if parent == here:
            raise RuntimeError("no course directory above the notebook")
        here = parent
    return here


def record(item, namespace, module="checks.items", nonce="", course_root=None):
    """Emit the record of ``item`` as a display output (called by the inserted recorder cell)."""
    from IPython.display import display

    display({MIME: make_record(item, namespace, course_root, module, nonce)}, raw=True)


# -- in the fresh interpreter --------------------------------------------------------
class Replay:
    """A stand-in for a recorded function: returns the recorded results, raises for unseen arguments."""

    def __init__(self, calls):
        self.calls = {c["key"]: c for c in calls}

    def __call__(self, *args):
        entry = self.calls.get(key(args))
        if entry is None:
            raise RuntimeError("this call was not recorded during grading")
        if "error" in entry:
            raise RuntimeError(entry["error"])
        return load(entry["result"])


def value_of(record):
    """The answer of a record, for a fresh re-check (a file answer comes back as a fresh copy's path)."""
    if record["kind"] == "function":
        return Replay(record.get("calls", []))
    if record["kind"] == "file":
        import tempfile

        name = os.path.basename(record.get("name") or "answer") or "answer"
        path = os.path.join(tempfile.mkdtemp(prefix="butterfly-edu-verify-"), name)
        if "content" in record:  # a file the notebook could not read stays missing here too
            with open(path, "w") as handle:
                handle.write(record["content"])
        return path
    return load(record["value"])


def finite(x):
    """True when a recorded number (or every number in a recorded container) is finite."""
    return isinstance(x, (int, float)) and math.isfinite(x)
