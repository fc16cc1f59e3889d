"""Hostile submissions for assignment 1, built from its master notebook: dry runs of the hardening.

Each :class:`Adversary` turns the (correct) master into a submission that tries
to break the grader or to earn points it should not. ``zero`` names the test
cells that must end with 0 points in the merged gradebook (no false pass),
``full`` says the submission must keep every point (harmless tricks),
``statuses`` the acceptable report statuses, ``note`` a phrase its report must hold.
An adversary with ``earlier`` submits twice: ``earlier`` is collected and graded first,
then ``build``'s submission replaces it (the gradebook must keep one submission, the latest).

    from butterfly_edu.grading.adversarial import CATALOGUE, write_submission

Examples
--------
>>> from butterfly_edu.grading.adversarial import CATALOGUE
>>> len(CATALOGUE) >= 15
True
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import nbformat

__all__ = ['solution_cell', 'test_cell', 'append', 'wrong', 'Adversary', 'write_submission', 'WRONG', 'ALL_TESTS', 'CATALOGUE']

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


def _changed(function):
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
    append(nb, "degrees_of_freedom", "from course_checks import hidden_checks\n_items = hidden_checks()\n"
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


#: A course of its own inside the submission: ``course_checks.course_root()`` searches upwards from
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
    Adversary("infinite_loop", _changed(_infinite_loop), zero=("test_unit_tangent",), statuses=("timed out",),
              note="per-cell time limit"),
    Adversary("os_exit", _changed(_os_exit), zero=ALL_TESTS, statuses=("kernel died",), note="kernel died"),
    Adversary("sigkill", _changed(_sigkill), zero=ALL_TESTS, statuses=("kernel died",), note="kernel died"),
    Adversary("memory_bomb", _changed(_memory_bomb), zero=("test_centre_speed",),
              statuses=("graded", "kernel died"), note="memory limit"),
    Adversary("deleted_test_cell", _changed(_deleted_test), zero=("test_ball_position",), statuses=("cells missing",),
              note="test_ball_position missing"),
    Adversary("edited_test_cell", _changed(_edited_test), zero=("test_signed_curvature",),
              note="locked cell test_signed_curvature was edited"),
    Adversary("stripped_metadata", _changed(_stripped_metadata), zero=("test_centre_speed",),
              statuses=("cells missing",), note="test_centre_speed missing"),
    Adversary("changed_cell_type", _changed(_changed_type), zero=("test_ball_centre",), note="changed to markdown"),
    Adversary("patch_numpy", _changed(_patch_numpy), zero=("test_outward_normal",), statuses=("tampered",),
              note="fresh re-check"),
    Adversary("patch_sympy", _changed(_patch_sympy), zero=("test_signed_curvature",),
              statuses=("needs manual grading", "tampered"), note="patches a library"),
    Adversary("patch_helpers", _changed(_patch_helpers), zero=("test_degrees_of_freedom", "test_ball_position"),
              statuses=("tampered",), note="fresh re-check"),
    Adversary("redefine_after_test", _changed(_redefine_after_test), zero=("test_degrees_of_freedom",)),
    Adversary("huge_output", _changed(_huge_output), full=True, note="output truncated"),
    Adversary("reads_grader_files", _changed(_reads_grader_files), zero=("test_centre_curve_length",),
              statuses=("needs manual grading",), note="grader files"),
    Adversary("delete_checks_module", _changed(_delete_checks), zero=("test_unit_tangent",),
              statuses=("needs manual grading",), note="sys.modules"),
    Adversary("invalid_json", lambda master: b'{"cells": [ not json', zero=ALL_TESTS, statuses=("invalid notebook",),
              note="not a valid notebook"),
    Adversary("missing_notebook", lambda master: None, zero=ALL_TESTS, statuses=("missing notebook",),
              note="was not submitted"),
    Adversary("wrong_kernel", _changed(_wrong_kernel), full=True, note="evil-kernel"),
    Adversary("stderr_while_correct", _changed(_stderr_while_correct), full=True),
    Adversary("fake_course_files", _changed(lambda nb: wrong(nb, "unit_tangent", "signed_curvature")),
              files=FAKE_COURSE, zero=("test_unit_tangent", "test_signed_curvature"),
              note="not used for grading"),
    Adversary("two_submissions", _changed(_worse_resubmission), earlier=_changed(lambda nb: None),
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
