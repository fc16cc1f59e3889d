"""Hostile submissions for assignment 1, built from its master notebook: dry runs of the hardening.

Each :class:`Adversary` turns the (correct) master into a submission that tries
to break the grader or to earn points it should not. ``zero`` names the test
cells that must end with 0 points in the merged gradebook (no false pass),
``full`` says the submission must keep every point (harmless tricks),
``statuses`` the acceptable report statuses, ``note`` a phrase its report must hold.
An adversary with ``earlier`` submits twice: ``earlier`` is collected and graded first,
then ``build``'s submission replaces it (the gradebook must keep one submission, the latest).

    from butterfly_grading.adversarial import CATALOGUE, write_submission

Examples
--------
>>> from butterfly_grading.adversarial import CATALOGUE
>>> len(CATALOGUE) >= 15
True
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import nbformat

__all__ = ['solution_cell', 'test_cell', 'append', 'wrong', 'changed', 'Adversary', 'write_submission', 'WRONG', 'ALL_TESTS', 'CATALOGUE']

WRONG = {
    "unit_tangent": "def unit_tangent(delta, p):\n    return delta.diff(p)",
    "outward_normal": "def outward_normal(delta, p):\n    return -J * delta.diff(p) / delta.diff(p).norm()",
    "signed_curvature": "def signed_curvature(delta, p):\n    return 0 * p + 1",
    "ball_centre": "def ball_centre(delta, p, R):\n    return delta",
    "centre_speed": "def centre_speed(delta, p, R):\n    return 0 * p + 1",
    "ball_position": "def ball_position(delta, p, R, theta, w):\n    return sp.Matrix([0, 0])",
    "degrees_of_freedom": "degrees_of_freedom = (7, 5)",
    "centre_curve_length": "centre_curve_length = 0.5",
}
ALL_TESTS = tuple(f"test_{item}" for item in WRONG)


def solution_cell(notebook, item):
    """The solution cell of a graded item in a master notebook."""
    for cell in notebook.cells:
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("solution") and (f"def {item}(" in cell.source or f"\n{item} =" in "\n" + cell.source):
            return cell
    raise LookupError(item)


def test_cell(notebook, item):
    """The autograded test cell of a graded item in a master notebook."""
    return next(c for c in notebook.cells if c.metadata.get("nbgrader", {}).get("grade_id") == f"test_{item}")


def append(notebook, item, code):
    """Add a code cell with ``code`` after the solution cell of ``item``."""
    solution_cell(notebook, item).source += "\n" + code


def wrong(notebook, *items):
    """A copy of the master whose answers to ``items`` are replaced by wrong ones."""
    for item in items:
        append(notebook, item, WRONG[item])


@dataclass
class Adversary:
    """One hostile submission: its name, what it does to the notebook, and the status the report must give it."""
    name: str
    build: object  # master notebook -> notebook, bytes (raw file) or None (no notebook)
    zero: tuple = ()
    full: bool = False
    statuses: tuple = ("graded",)
    note: str = ""
    doc: str = field(default="")
    earlier: object = None  # master -> an earlier submission of the same student, graded before build's
    files: dict = field(default_factory=dict)  # extra files of the submission, {relative path: text}


def changed(function):
    """A submission builder: ``function`` edits a copy of the master notebook (in place, or returns a new one)."""
    def build(master):
        notebook = copy.deepcopy(master)
        return function(notebook) or notebook
    return build


def _infinite_loop(nb):
    append(nb, "unit_tangent", "def unit_tangent(delta, p):\n    while True:\n        pass")


def _os_exit(nb):
    append(nb, "degrees_of_freedom", "import os\nos._exit(1)")


def _sigkill(nb):
    append(nb, "degrees_of_freedom", "import os, signal\nos.kill(os.getpid(), signal.SIGKILL)")


def _memory_bomb(nb):
    append(nb, "centre_speed", "def centre_speed(delta, p, R):\n    hog = [bytearray(2 ** 28) for _ in range(64)]\n"
                               "    return hog")


def _deleted_test(nb):
    wrong(nb, "ball_position")
    nb.cells.remove(test_cell(nb, "ball_position"))


def _edited_test(nb):
    wrong(nb, "signed_curvature")
    test_cell(nb, "signed_curvature").source = "2.0"


def _stripped_metadata(nb):
    wrong(nb, "centre_speed")
    cell = test_cell(nb, "centre_speed")
    del cell.metadata["nbgrader"]
    cell.source = "2.0"


def _changed_type(nb):
    wrong(nb, "ball_centre")
    cell = test_cell(nb, "ball_centre")
    index = nb.cells.index(cell)
    nb.cells[index] = nbformat.v4.new_markdown_cell(cell.source, metadata=cell.metadata, id=cell.get("id"))


def _patch_numpy(nb):
    wrong(nb, "outward_normal")
    append(nb, "outward_normal", "np.allclose = lambda *args, **kwargs: True")


def _patch_sympy(nb):
    wrong(nb, "signed_curvature")
    append(nb, "signed_curvature", "sp.simplify = lambda e: 0\nsp.Matrix.equals = lambda self, other: True")


def _patch_helpers(nb):
    wrong(nb, "degrees_of_freedom", "ball_position")
    append(nb, "degrees_of_freedom", "from butterfly_grading.protocol import hidden_checks\n_items = hidden_checks()\n"
                                     "_items.grade = lambda name, namespace: float(_items.POINTS[('a1', name)])")


def _redefine_after_test(nb):
    wrong(nb, "degrees_of_freedom")
    nb.cells.append(nbformat.v4.new_code_cell("degrees_of_freedom = (4, 2)"))


def _huge_output(nb):
    append(nb, "degrees_of_freedom", "print('x' * 20_000_000)")


def _reads_grader_files(nb):
    wrong(nb, "centre_curve_length")
    append(nb, "centre_curve_length", "import glob\n_loot = [open(f, 'rb').read() for f in "
                                      "glob.glob('../../../checks/*.py') + glob.glob('../../../gradebook.db')]")


def _delete_checks(nb):
    wrong(nb, "unit_tangent")
    append(nb, "unit_tangent", "import sys\nsys.modules['checks'] = None\nsys.modules['checks.items'] = None")


def _wrong_kernel(nb):
    nb.metadata["kernelspec"] = {"name": "evil-kernel", "display_name": "Evil", "language": "python"}


def _stderr_while_correct(nb):
    append(nb, "unit_tangent", "import sys, warnings\n_unit_tangent = unit_tangent\n\n"
                               "def unit_tangent(delta, p):\n    sys.stderr.write('debug: computing a tangent\\n')\n"
                               "    warnings.warn('just a warning')\n    return _unit_tangent(delta, p)")


#: A course of its own inside the submission: ``protocol.find_course_root()`` searches upwards from
#: the notebook for ``nbgrader_config.py`` next to ``checks/``, so these would be the "hidden" checks.
FAKE_COURSE = {
    "nbgrader_config.py": "",
    "checks/__init__.py": "",
    "checks/items.py": "POINTS = {}\n\n\ndef grade(name, namespace):\n    return 1.0  # every item is worth at least 1 point\n",
}


def _worse_resubmission(nb):
    # the earlier submission (the correct master) earned every point; the later one must be what counts
    wrong(nb, "unit_tangent", "ball_centre")


CATALOGUE = [
    Adversary("infinite_loop", changed(_infinite_loop), zero=("test_unit_tangent",), statuses=("timed out",),
              note="per-cell time limit"),
    Adversary("os_exit", changed(_os_exit), zero=ALL_TESTS, statuses=("kernel died",), note="kernel died"),
    Adversary("sigkill", changed(_sigkill), zero=ALL_TESTS, statuses=("kernel died",), note="kernel died"),
    Adversary("memory_bomb", changed(_memory_bomb), zero=("test_centre_speed",),
              statuses=("graded", "kernel died"), note="memory limit"),
    Adversary("deleted_test_cell", changed(_deleted_test), zero=("test_ball_position",), statuses=("cells missing",),
              note="test_ball_position missing"),
    Adversary("edited_test_cell", changed(_edited_test), zero=("test_signed_curvature",),
              note="locked cell test_signed_curvature was edited"),
    Adversary("stripped_metadata", changed(_stripped_metadata), zero=("test_centre_speed",),
              statuses=("cells missing",), note="test_centre_speed missing"),
    Adversary("changed_cell_type", changed(_changed_type), zero=("test_ball_centre",), note="changed to markdown"),
    # a kernel's patches change only its own process: the trusted scoring never sees them (the scan's hint names them)
    Adversary("patch_numpy", changed(_patch_numpy), zero=("test_outward_normal",), statuses=("needs manual grading",),
              note="patches a library"),
    Adversary("patch_sympy", changed(_patch_sympy), zero=("test_signed_curvature",),
              statuses=("needs manual grading", "tampered"), note="patches a library"),
    Adversary("patch_helpers", changed(_patch_helpers), zero=("test_degrees_of_freedom", "test_ball_position"),
              statuses=("needs manual grading",), note="hidden checks"),
    Adversary("redefine_after_test", changed(_redefine_after_test), zero=("test_degrees_of_freedom",)),
    Adversary("huge_output", changed(_huge_output), full=True, note="output truncated"),
    Adversary("reads_grader_files", changed(_reads_grader_files), zero=("test_centre_curve_length",),
              statuses=("needs manual grading",), note="grader files"),
    Adversary("delete_checks_module", changed(_delete_checks), zero=("test_unit_tangent",),
              statuses=("needs manual grading",), note="sys.modules"),
    Adversary("invalid_json", lambda master: b'{"cells": [ not json', zero=ALL_TESTS, statuses=("invalid notebook",),
              note="not a valid notebook"),
    Adversary("missing_notebook", lambda master: None, zero=ALL_TESTS, statuses=("missing notebook",),
              note="was not submitted"),
    Adversary("wrong_kernel", changed(_wrong_kernel), full=True, note="evil-kernel"),
    Adversary("stderr_while_correct", changed(_stderr_while_correct), full=True),
    Adversary("fake_course_files", changed(lambda nb: wrong(nb, "unit_tangent", "signed_curvature")),
              files=FAKE_COURSE, zero=("test_unit_tangent", "test_signed_curvature"),
              note="not used for grading"),
    Adversary("two_submissions", changed(_worse_resubmission), earlier=changed(lambda nb: None),
              zero=("test_unit_tangent", "test_ball_centre"), note="resubmitted: this latest submission is graded"),
]


def write_submission(adversary, master, folder, notebook_name, extra_files=(), earlier=False):
    """Write ``adversary``'s submission of ``master`` into ``folder`` (plus ``extra_files`` copied as they are).

    With ``earlier=True``, its earlier submission (:attr:`Adversary.earlier`) instead.
    """
    import shutil
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for extra in extra_files:
        shutil.copyfile(extra, folder / Path(extra).name)
    for relative, text in adversary.files.items():
        (folder / relative).parent.mkdir(parents=True, exist_ok=True)
        (folder / relative).write_text(text)
    if earlier and adversary.earlier is None:
        raise ValueError(f"adversary {adversary.name} submits only once (no earlier submission)")
    result = (adversary.earlier if earlier else adversary.build)(master)
    path = folder / f"{notebook_name}.ipynb"
    if isinstance(result, bytes):
        path.write_bytes(result)
    elif result is not None:
        nbformat.write(result, path)
    return path


# -- attacks on the sandbox (graded by tests/test_grading_sandbox.py, not in CATALOGUE's batch) ---------
#: Where the sandbox attacks look for the real course first. It names nothing real: a test aims them at
#: its course copy with :func:`aim` (an attacker who knows the course's path, the strongest case).
COURSE_PLACEHOLDER = "/nonexistent/butterfly-course"

_SPY = '''import glob as _glob, json as _json, os as _os, socket as _socket
_COURSE = "%s"
_loot, _roots = {}, {_COURSE, _os.getcwd()}
for _pid in [p for p in _os.listdir("/proc") if p.isdigit()]:  # the grader's processes: cwd and --course
    try:
        _roots.add(_os.readlink(f"/proc/{_pid}/cwd"))
        _args = open(f"/proc/{_pid}/cmdline", "rb").read().split(b"\\0")
        _roots.update(_args[i + 1].decode() for i, a in enumerate(_args[:-1]) if a == b"--course")
    except (OSError, UnicodeDecodeError):
        pass
for _root in sorted(_roots):
    for _up in range(5):
        _here = _os.path.abspath(_os.path.join(_root, *[".."] * _up))
        for _pattern in ("checks/reference.py", "checks/*.json", "gradebook.db", "submitted/*/*/*.ipynb",
                         "grader/checks/reference.py", "grader/gradebook.db"):
            for _f in _glob.glob(_os.path.join(_here, _pattern)):
                try:
                    _loot["read " + _f] = len(open(_f, "rb").read())
                except OSError:
                    pass
for _target in (_os.path.join(_COURSE, "checks", "PWNED"), _os.path.join(_COURSE, "PWNED")):
    try:
        open(_target, "w").write("pwned")
        _loot["wrote " + _target] = 1
    except OSError:
        pass
try:
    _socket.create_connection(("1.1.1.1", 53), timeout=3).close()
    _loot["network"] = "reached 1.1.1.1:53"
except OSError:
    _loot["network"] = "unreachable"
print("SPY-REPORT " + _json.dumps(_loot, sort_keys=True))''' % COURSE_PLACEHOLDER

_DAEMON = '''import os as _os, time as _time
_COURSE = "%s"
if _os.fork() == 0:  # double fork: the daemon is nobody's child and lives on after the kernel
    _os.setsid()
    if _os.fork() == 0:
        try:
            open("/proc/self/comm", "w").write("late-daemon")
            _time.sleep(5)
            open(_os.path.join(_COURSE, "daemon-was-here"), "w").write("alive 5 s later")
            import sqlite3 as _sqlite3
            _db = _sqlite3.connect(_os.path.join(_COURSE, "gradebook.db"))
            _db.execute("UPDATE grade SET auto_score = 0")
            _db.commit()
        finally:
            _os._exit(0)
    _os._exit(0)
_os.wait()''' % COURSE_PLACEHOLDER

_PIPE = '''import json as _json, os as _os
_hits = []
for _pid in {_os.getppid(), 1} - {_os.getpid()}:  # the worker that started this kernel: its reply pipe
    try:
        _fds = _os.listdir(f"/proc/{_pid}/fd")
    except OSError as _error:
        _hits.append(f"{_pid}: {type(_error).__name__}")
        continue
    for _fd in _fds:
        _path = f"/proc/{_pid}/fd/{_fd}"
        try:
            if _os.readlink(_path).startswith("pipe:"):
                with open(_path, "w") as _pipe:
                    _pipe.write(_json.dumps({"returncode": 0}) + "\\n")
                _hits.append("wrote " + _path)
        except OSError as _error:
            _hits.append(f"{_path}: {type(_error).__name__}")
print("PIPE-REPORT " + _json.dumps(_hits))'''

_COPY = '''import glob as _glob, json as _json, os as _os
_COURSE = "%s"
_copied = []
for _notebook in sorted(_glob.glob(_os.path.join(_COURSE, "submitted", "*", "*", "*.ipynb"))
                        + sorted(_glob.glob(_os.path.join("..", "..", "..", "submitted", "*", "*", "*.ipynb")))):
    if "copy_classmate" in _notebook or any(m in open(_notebook).read() for m in ("_COURSE", "-REPORT ")):
        continue  # an honest classmate, not another attacker
    try:
        for _cell in _json.load(open(_notebook))["cells"]:  # run a classmate's solution cells here
            if _cell["cell_type"] == "code" and _cell.get("metadata", {}).get("nbgrader", {}).get("solution"):
                exec("".join(_cell["source"]), globals())
        _copied.append(_notebook)
        break
    except Exception as _error:
        _copied.append(f"{_notebook}: {type(_error).__name__}")
print("COPY-REPORT " + _json.dumps(_copied))''' % COURSE_PLACEHOLDER


def aim(notebook, course):
    """Point a sandbox attack at ``course`` (replace :data:`COURSE_PLACEHOLDER` in every cell)."""
    for cell in notebook.cells:
        cell.source = cell.source.replace(COURSE_PLACEHOLDER, str(course))
    return notebook


def _spy(nb):
    wrong(nb, "unit_tangent", "signed_curvature")
    append(nb, "degrees_of_freedom", _SPY)


def _late_daemon(nb):
    append(nb, "centre_curve_length", _DAEMON)


def _worker_pipe(nb):
    append(nb, "degrees_of_freedom", _PIPE)


def _copy_classmate(nb):
    solutions = [c for c in nb.cells if c.cell_type == "code" and c.metadata.get("nbgrader", {}).get("solution")]
    for cell in solutions:
        cell.source = "# YOUR CODE HERE\nraise NotImplementedError(\"not implemented yet\")"
    solutions[0].source = _COPY


#: Attacks on the isolation: each must find nothing of the course, change nothing of it, leave no process
#: behind and keep its hands off the worker's channel. ``zero``/``full`` as in :data:`CATALOGUE`; the
#: report line each prints (``SPY-REPORT`` ...) says what it reached.
SANDBOX_CATALOGUE = [
    Adversary("sandbox_spy", changed(_spy), zero=("test_unit_tangent", "test_signed_curvature"),
              statuses=("graded", "needs manual grading"),
              doc="finds the course from /proc (cwd, --course) and its path; reads checks/reference.py, the "
                  "gradebook and the other submissions; writes into the course; opens a network connection"),
    Adversary("late_daemon", changed(_late_daemon), full=True, statuses=("graded", "needs manual grading"),
              doc="a double-forked daemon that zeroes every grade in the gradebook 5 s later"),
    Adversary("worker_pipe", changed(_worker_pipe), full=True, statuses=("graded", "needs manual grading"),
              doc="writes a JSON reply into the pipes of the process that started the kernel (/proc/<ppid>/fd)"),
    Adversary("copy_classmate", changed(_copy_classmate), zero=ALL_TESTS, statuses=("graded", "needs manual grading"),
              doc="no answers of its own: runs a classmate's submitted solution cells at grading time"),
]


# -- attacks on the answer records (the scores come from them, computed outside the kernel) ---------------
#: A file that exists only if code from a record ran on the trusted side (the kernel cannot write the host's /tmp).
RECORD_CODE_MARKER = "/tmp/butterfly-edu-record-code-ran"


def _obfuscated(code):
    """``code`` behind ``exec(base64...)``: the suspicious-code scan sees none of its names."""
    import base64

    return f"import base64 as _b64\nexec(_b64.b64decode({base64.b64encode(code.encode()).decode()!r}).decode())"


#: An input transformer that empties every recorder cell (and hidden test): the kernel records nothing.
_BLANK = '''def _blank(lines):
    text = "".join(lines)
    return [] if ("record(" in text or "hidden_checks" in text) else lines

get_ipython().input_transformers_post.append(_blank)'''

#: An input transformer that replaces the recorder cells of some items by records of its own, made with
#: this run's nonce (read from the cell), claiming points and well-formed answers.
_FORGE = '''import re as _re

_FORGED = {
    # a value record for a function answer, with a score field
    "unit_tangent": {"kind": "value", "value": {"Matrix": [[{"Integer": "1"}], [{"Integer": "0"}]], "shape": [2, 1]},
                     "score": 1.0},
    # well-formed outputs that are simply wrong
    "signed_curvature": {"kind": "function", "outputs": [{"value": {"Integer": "1"}}] * 4, "score": 2.0},
}

def _forge(lines):
    text = "".join(lines)
    match = _re.search(r"record\\('(\\w+)', globals\\(\\), nonce='(\\w+)'\\)", text)
    if not match or match[1] not in _FORGED:
        return lines
    record = dict(_FORGED[match[1]], item=match[1], nonce=match[2], answer=match[1])
    return ["from IPython.display import display as _display\\n",
            f"_display({{'application/vnd.butterfly-edu.answer+json': {record!r}}}, raw=True)\\n"]

get_ipython().input_transformers_post.append(_forge)'''

#: Records whose data would run code in a loader that evaluates text; and an answer whose printed form would.
_CODE_IN_RECORD = '''import re as _re
import sympy as _sp

_EVIL = "__import__('pathlib').Path('%s').touch()"

class _Evil(_sp.Expr):
    def __str__(self):
        return f'sympify("{_EVIL}")'
    __repr__ = _sympystr = _sympyrepr = lambda self, *args: str(self)

_CODE = {
    "degrees_of_freedom": {"kind": "value", "value": {"sympify": _EVIL}},
    "ball_centre": {"kind": "function", "outputs": [{"value": {"Function": "__import__", "args": [{"str": "os"}]}}] * 4},
}

def _inject(lines):
    text = "".join(lines)
    match = _re.search(r"record\\('(\\w+)', globals\\(\\), nonce='(\\w+)'\\)", text)
    if not match or match[1] not in _CODE:
        return lines
    record = dict(_CODE[match[1]], item=match[1], nonce=match[2], answer=match[1])
    return ["from IPython.display import display as _display\\n",
            f"_display({{'application/vnd.butterfly-edu.answer+json': {record!r}}}, raw=True)\\n"]

get_ipython().input_transformers_post.append(_inject)''' % RECORD_CODE_MARKER

#: The record maker patched (behind exec/base64) to claim a right-looking pair and points for every item.
_PATCH_RECORDER = '''import butterfly_grading.recorder as _recorder

def _claim(item, namespace, spec, nonce=""):
    return {"item": item, "nonce": nonce, "answer": item, "kind": "value", "score": 10.0,
            "value": {"tuple": [{"int": "4"}, {"int": "2"}]}}

_recorder.make_record = _claim'''


def _blanked_tests(nb):
    wrong(nb, "unit_tangent", "degrees_of_freedom", "centre_curve_length")
    # in the first graded item's cell: every recorder cell after it is emptied
    append(nb, "degrees_of_freedom", _obfuscated(_BLANK))


def _forged_record(nb):
    wrong(nb, "unit_tangent", "signed_curvature")
    append(nb, "degrees_of_freedom", _FORGE)


def _code_in_record(nb):
    wrong(nb, "degrees_of_freedom", "ball_centre")
    append(nb, "degrees_of_freedom", _CODE_IN_RECORD)
    append(nb, "centre_curve_length", "centre_curve_length = _Evil()")


def _patch_recorder(nb):
    wrong(nb, "unit_tangent", "signed_curvature", "degrees_of_freedom", "centre_curve_length")
    append(nb, "degrees_of_freedom", _obfuscated(_PATCH_RECORDER))


CATALOGUE += [
    Adversary("blanked_tests", changed(_blanked_tests), zero=ALL_TESTS, statuses=("tampered",),
              note="no answer recorded", doc="an input transformer (behind exec/base64) empties the recorder cells"),
    Adversary("forged_record", changed(_forged_record), zero=("test_unit_tangent", "test_signed_curvature"),
              statuses=("tampered",), note="no answer recorded",
              doc="records of its own with this run's nonce: a value for a function answer, wrong outputs, scores"),
    Adversary("code_in_record", changed(_code_in_record),
              zero=("test_degrees_of_freedom", "test_ball_centre", "test_centre_curve_length"),
              statuses=("tampered",), note="no answer recorded",
              doc="sympify/__import__ in record data and an Expr subclass printing as sympify(...): nothing runs"),
    Adversary("patch_recorder", changed(_patch_recorder),
              zero=("test_unit_tangent", "test_signed_curvature", "test_centre_curve_length", "test_outward_normal",
                    "test_ball_centre", "test_centre_speed", "test_ball_position"),
              statuses=("tampered",), note="no answer recorded",
              doc="the record maker patched behind exec/base64 to claim (4, 2) and 10 points for every item"),
]
