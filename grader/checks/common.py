"""What the checks of several assignments share: the item decorator (points and the anti-copy rule), and the
scoring of symbolic answers (scalars and matrices, with the catalogue's messages).

Examples
--------
>>> @item("a0", "x", 2, computes=["butterfly_edu.reduced.alpha_beta_gamma"])
... def check_x(x):
...     return 1.0
>>> check_x.points, check_x.item, "butterfly_edu.reduced.ReducedDynamics.coefficients" in check_x.forbidden()
(2, 'x', True)
"""
from __future__ import annotations

import numpy as np
import sympy as sp

from . import mistakes as catalogue
from . import reference as ref
from .core import AnswerError, as_expression, as_matrix, equivalent, graded, rename_to, report_entries, sample_points


def item(assignment, name, points, computes=(), allowed=()):
    """A check of item ``name`` worth ``points`` (``checks.items`` registers it from its assignment's folder).

    ``computes``: the library function(s) computing the graded quantity; calling anything that
    reaches them (derived from the library's source, less ``allowed``) costs the item
    (:func:`checks.core.graded`).
    """

    def decorate(check):
        wrapped = graded(points, computes, allowed)(check)
        wrapped.assignment, wrapped.item = assignment, name
        return wrapped

    return decorate


def _first_matching_mistake(assignment, name, matches):
    for mistake in catalogue.for_item(assignment, name):
        try:
            if matches(mistake):
                return mistake.message
        except Exception:  # noqa: BLE001 - a mistake that cannot be built here is simply not it
            continue
    return None


# -- symbolic items ------------------------------------------------------------------
def _allowed(*names):
    S = ref.symbols()
    return [getattr(S, n) for n in names]


LECTURE_SYMBOLS = ("theta", "s", "w", "psi", "theta_d", "s_d", "w_d", "psi_d", "m", "J_b", "J_f", "g",
                   "rho_t", "rho_n", "zeta", "kappa")


def _scalar(assignment, name, answer, reference, allowed):
    expression = rename_to(as_expression(answer, name), allowed, name)
    if not expression.free_symbols and reference.free_symbols:
        raise AnswerError(f"{name} is the number {expression}; it must be an expression in the notebook's symbols")
    if equivalent(expression, reference, allowed):
        print(f"✓ {name} is correct")
        return 1.0
    S = ref.symbols()
    message = _first_matching_mistake(
        assignment, name, lambda m: equivalent(expression, sp.sympify(m.produce(reference, S)), allowed))
    print(f"✗ {name} is not correct" + (f": {message}" if message else ""))
    return 0.0


def _matrix(assignment, name, answer, reference, allowed, meaning, symmetric):
    matrix = as_matrix(answer, name, reference.shape, meaning).applyfunc(lambda e: rename_to(sp.sympify(e), allowed, name))
    points = sample_points(allowed)
    correct = np.array([[equivalent(matrix[i, j], reference[i, j], allowed, points) for j in range(reference.shape[1])]
                        for i in range(reference.shape[0])])
    message = None
    if not correct.all():
        S = ref.symbols()

        def matches(mistake):
            wrong = mistake.produce(reference, S)
            return all(equivalent(matrix[k], wrong[k], allowed, points) for k in range(len(wrong)))

        message = _first_matching_mistake(assignment, name, matches)
    return report_entries(name, correct, symmetric, message)


