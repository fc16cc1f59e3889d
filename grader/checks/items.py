"""The hidden checks of every graded item (``checks.items`` of the protocol): the registry of the assignments.

Each assignment's checks live in its folder, ``assignments/<assignment>/checks.py`` (the shared code in
:mod:`checks.common`, :mod:`checks.core` and :mod:`checks.reference`); this module finds the folders
(:mod:`checks.registry`), registers every ``check_<item>`` function of them under the assignment's
short name (``a1`` for ``a1_curve_geometry``), and grades an item by name (:func:`grade`). Adding an
assignment adds no line here.
"""
from __future__ import annotations

from . import registry

#: ``{(assignment, item): points}``, ``{item: notebook variable}`` where an item judges another answer, and
#: the items whose answer is a file.
POINTS, ANSWER_OF, FILE_ANSWERS = {}, {}, ()
#: ``{short name: the checks module of its folder}``.
ASSIGNMENT_CHECKS = {}

for _short, _module in registry.modules("checks").items():
    ASSIGNMENT_CHECKS[_short] = _module
    for _attribute, _check in vars(_module).items():
        if _attribute.startswith("check_") and callable(_check) and hasattr(_check, "points"):
            _check.assignment, _check.item = _short, _attribute[len("check_"):]
            POINTS[(_short, _check.item)] = _check.points
            globals()[_attribute] = _check
    ANSWER_OF.update(getattr(_module, "ANSWER_OF", {}))
    FILE_ANSWERS += tuple(getattr(_module, "FILE_ANSWERS", ()))


def grade(name, namespace):
    """The hidden test of item ``name``: look it up in the notebook's globals and check it.

    Looking the answer up here (not ``check_x(x)`` in the cell) turns a missing
    answer into a message instead of a NameError whose traceback would print
    the hidden test's source in the feedback.
    """
    check = globals()[f"check_{name}"]
    answer = ANSWER_OF.get(name, name)
    if answer not in namespace:
        print(f"✗ not implemented yet: {answer} is not defined")
        return 0.0
    return check(namespace[answer])


def checks_of(assignment):
    """``{item: check}`` of one assignment."""
    return {c.item: c for c in globals().values() if callable(c) and getattr(c, "assignment", None) == assignment}


def forbidden_of(name):
    """The anti-copy rule of item ``name``: the library callables whose call costs it (empty: no rule).

    The trusted re-check (:mod:`butterfly_grading.verify`) judges the calls recorded in the
    student's kernel against this set; see :func:`checks.core.forbidden_calls`.
    """
    check = globals().get(f"check_{name}")
    return check.forbidden() if check is not None and hasattr(check, "forbidden") else frozenset()
