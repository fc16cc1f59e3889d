"""The hidden checks of assignment 2 (energies): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

import sympy as sp

from checks import reference as ref
from checks.common import LECTURE_SYMBOLS, _allowed, _first_matching_mistake, _matrix, _scalar, item
from checks.core import AnswerError, as_expression, equivalent, relative_error, rename_to, sample_points

#: The library functions that compute the lecture model's energies and terms (the rule in the first cell).
ENERGIES = ("butterfly_edu.symbolic.inertia_matrix", "butterfly_edu.symbolic.gravity_vector")


#: K's points per body (the translation carries the ball's velocity by the Frenet rules, most of the work).
K_BODIES = (("m", "the ball's translation (the terms in m)", 5), ("J_b", "the ball's spin (the terms in J_b)", 1),
            ("J_f", "the frame's rotation (the terms in J_f)", 1))


@item("a2", "K", 7, computes=ENERGIES)
def check_K(K):
    """K by body: K is linear in m, J_b and J_f, so each body's energy (K's derivative by its mass or inertia)
    earns its share of :data:`K_BODIES` on its own; a K with a term free of all three earns nothing."""
    allowed = _allowed(*LECTURE_SYMBOLS)
    reference = ref.lecture_terms().K
    expression = rename_to(as_expression(K, "K"), allowed, "K")
    if not expression.free_symbols:
        raise AnswerError(f"K is the number {expression}; it must be an expression in the notebook's symbols")
    if equivalent(expression, reference, allowed):
        print("✓ K is correct")
        return 1.0
    S = ref.symbols()
    hint = _first_matching_mistake("a2", "K", lambda m: equivalent(expression, sp.sympify(m.produce(reference, S)),
                                                                   allowed))
    hint = f"; hint: {hint}" if hint else ""
    bodies = [(getattr(S, name), meaning, share) for name, meaning, share in K_BODIES]
    total = sum(share for _, _, share in bodies)
    points = sample_points(allowed)
    body_sum = sum((symbol * expression.diff(symbol) for symbol, _, _ in bodies), sp.Integer(0))
    if relative_error(body_sum, expression, allowed, points) > 1e-7:
        print("✗ K is not correct: it holds a term without m, J_b or J_f (or is not linear in them); every body's "
              f"kinetic energy is its mass or inertia times a square of velocities{hint}")
        return 0.0
    right = [equivalent(expression.diff(symbol), reference.diff(symbol), allowed, points) for symbol, _, _ in bodies]
    earned = sum(share for (_, _, share), ok in zip(bodies, right) if ok)
    wrong = ", ".join(meaning for (_, meaning, _), ok in zip(bodies, right) if not ok)
    if not earned:
        print(f"✗ K is not correct in any body: {wrong}{hint}")
    else:
        print(f"✗ K is not correct in {wrong}: {earned:g} of {total:g} points for the other bodies{hint}")
    return earned / total


@item("a2", "M", 2, computes=ENERGIES)
def check_M(M):
    return _matrix("a2", "M", M, ref.lecture_terms().M, _allowed(*LECTURE_SYMBOLS),
                   "q = (theta, s, w, psi) has four coordinates", symmetric=True)


@item("a2", "U", 1, computes=ENERGIES)
def check_U(U):
    return _scalar("a2", "U", U, ref.lecture_terms().U, _allowed(*LECTURE_SYMBOLS))


@item("a2", "G", 2, computes=ENERGIES)
def check_G(G):
    return _matrix("a2", "G", G, ref.lecture_terms().G, _allowed(*LECTURE_SYMBOLS),
                   "G has one entry per coordinate of q = (theta, s, w, psi) (a column)", symmetric=False)
