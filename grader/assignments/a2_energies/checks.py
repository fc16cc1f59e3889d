"""The hidden checks of assignment 2 (energies): ``check_<item>(answer)`` returns the points earned.

Registered by ``checks.items`` (the registry of the assignment folders).
"""
from __future__ import annotations

from checks import reference as ref
from checks.common import LECTURE_SYMBOLS, _allowed, _matrix, _scalar, item

#: The library functions that compute the lecture model's energies and terms (the rule in the first cell).
ENERGIES = ("butterfly_edu.symbolic.inertia_matrix", "butterfly_edu.symbolic.gravity_vector")


@item("a2", "K", 7, computes=ENERGIES)
def check_K(K):
    return _scalar("a2", "K", K, ref.lecture_terms().K, _allowed(*LECTURE_SYMBOLS))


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
