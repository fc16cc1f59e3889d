"""The catalogue of common mistakes, as data.

Each :class:`Mistake` names the item it affects, a function that turns the
correct answer into the wrong one, and the message the student sees when the
answer matches it. The checks recognise a mistake by comparing the answer with
``produce(reference)``; the mutation tests submit ``produce(master answer)``
and expect exactly that item to lose its points and show the message.
Messages say what is wrong and where to look, never the correct expression.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import sympy as sp

from . import reference as ref


@dataclass(frozen=True)
class Mistake:
    """One recognised mistake.

    Attributes
    ----------
    id : str
        ``<assignment>.<short name>``.
    item : str
        Name of the graded answer (the notebook variable) it affects.
    produce : callable
        ``produce(right, S)``: the wrong answer from the right one; ``S`` holds
        the reference symbols by name (unused for functions and numbers).
    message : str
    """

    id: str
    item: str
    produce: Callable
    message: str

    @property
    def assignment(self):
        return self.id.split(".")[0]


def _negate_entries(matrix, entries):
    wrong = sp.Matrix(matrix)
    for i, j in entries:
        wrong[i, j] = -wrong[i, j]
    return wrong


def _set_entries(matrix, entries, value):
    wrong = sp.Matrix(matrix)
    for i, j in entries:
        wrong[i, j] = value(wrong[i, j])
    return wrong


def _with_component(right, index, wrong):
    """A transverse-coordinates function whose component ``index`` is ``wrong(x, xi, y, y_d)``."""

    def transverse_coordinates(*x):
        values = [float(v) for v in right(*x)]
        values[index] = wrong(x, *values)
        return tuple(values)

    return transverse_coordinates


def _other_orbit_file(path):
    """A copy of a solution file whose orbit is another one (the same constraint, at 1.2 rad/s)."""
    import json
    from pathlib import Path

    data = json.loads(Path(path).read_text())
    data["orbit"]["period"] *= 1.25
    data["orbit"]["mean_speed"] /= 1.25
    wrong = path + ".other-orbit.json"
    with open(wrong, "w") as handle:
        handle.write(json.dumps(data))
    return wrong


def _grid_sign_changes(alpha, phi_min, phi_max, samples=400):
    """Wrong on purpose: the grid points where alpha changes sign, not refined."""
    import numpy as np

    grid = np.linspace(phi_min, phi_max, samples)
    values = np.asarray(alpha(grid))
    return grid[np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)]


def _integrate_wrong(alpha, beta, gamma, phi0, phi_d0, t_final):
    """Wrong on purpose: phi_dd = -(beta phi_d + gamma)/alpha."""
    from scipy.integrate import solve_ivp

    solution = solve_ivp(lambda t, x: [x[1], -(beta(x[0]) * x[1] + gamma(x[0])) / alpha(x[0])], (0.0, t_final),
                         [phi0, phi_d0], method="DOP853", rtol=1e-10, atol=1e-12)
    return float(solution.y[0, -1]), float(solution.y[1, -1])


def _integral_wrong(alpha, beta, gamma, phi0, phi, phi_d, sign=1.0, source=True):
    """Wrong on purpose: the integral of motion with a flipped exponent or without the gamma term."""
    import numpy as np
    from scipy.interpolate import CubicSpline

    grid = np.linspace(min(phi0, phi), max(phi0, phi) + 1e-9, 2001)
    growth = CubicSpline(grid, sign * 2 * beta(grid) / alpha(grid)).antiderivative()
    total = phi_d**2 * np.exp(growth(phi) - growth(phi0))
    if source:
        gravity = CubicSpline(grid, 2 * gamma(grid) / alpha(grid) * np.exp(growth(grid) - growth(phi0))).antiderivative()
        total += gravity(phi) - gravity(phi0)
    return float(total)


def _function(transform):
    """Wrap a transformation of a correct function's output as a mistake producer."""
    return lambda right, S: (lambda *args: transform(right, *args))


# The entries live in each assignment's folder (assignments/<assignment>/mistakes.py); loaded after
# the definitions above, which those modules import.
from . import registry  # noqa: E402


CATALOGUE = tuple(mistake for module in registry.modules("mistakes").values() for mistake in module.CATALOGUE)

BY_ID = {mistake.id: mistake for mistake in CATALOGUE}


def for_item(assignment, item):
    """The catalogued mistakes of one item."""
    return [m for m in CATALOGUE if m.assignment == assignment and m.item == item]


def mutate(mistake_id, right):
    """The wrong answer of a catalogued mistake (used by the mutation submissions)."""
    return BY_ID[mistake_id].produce(right, ref.symbols())
