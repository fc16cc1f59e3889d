"""Servo constraints from sympy expressions and from callables."""
import numpy as np
import pytest
import sympy as sp

import butterfly_edu as be
from butterfly_edu.servo import ServoConstraintError

PHI = sp.Symbol("phi")


def test_expression_derivatives_match_hand_derivatives():
    """theta = phi + 0.2 sin 2phi: Theta' = 1 + 0.4 cos 2phi, Theta'' = -0.8 sin 2phi."""
    vhc = be.ServoConstraint.from_expression(PHI + 0.2 * sp.sin(2 * PHI), PHI)
    phi = np.linspace(-3, 3, 11)
    Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
    assert np.allclose(Theta, phi + 0.2 * np.sin(2 * phi))
    assert np.allclose(Theta_1, 1 + 0.4 * np.cos(2 * phi))
    assert np.allclose(Theta_2, -0.8 * np.sin(2 * phi))


def test_constant_expression_broadcasts():
    """theta = 0 (frame held): derivatives are zero arrays of phi's shape."""
    vhc = be.ServoConstraint.from_expression(sp.Integer(0), PHI)
    values = vhc.derivatives(np.zeros((3, 2)))
    assert all(v.shape == (3, 2) and np.all(v == 0) for v in values)


def test_unassigned_symbols_are_named():
    c = sp.Symbol("c")
    with pytest.raises(ServoConstraintError, match="unassigned symbols: c"):
        be.ServoConstraint.from_expression(PHI + c * sp.sin(2 * PHI), PHI)


def test_callables_with_a_wrong_derivative_are_rejected():
    """A student passes Theta' with the wrong sign: the error says where it disagrees."""
    with pytest.raises(ServoConstraintError, match="Theta' does not match"):
        be.ServoConstraint.from_callables(
            lambda x: x + 0.1 * np.sin(2 * x), lambda x: 1 - 0.2 * np.cos(2 * x), lambda x: -0.4 * np.sin(2 * x)
        )
    good = be.ServoConstraint.from_callables(
        lambda x: x + 0.1 * np.sin(2 * x), lambda x: 1 + 0.2 * np.cos(2 * x), lambda x: -0.4 * np.sin(2 * x)
    )
    assert good(0.5) == pytest.approx(0.5 + 0.1 * np.sin(1.0))


def test_pi_symmetry_check():
    """Theta(phi + pi) = Theta(phi) + pi holds for phi + c sin 2phi, fails for phi + c sin phi."""
    be.ServoConstraint.from_expression(PHI + 0.1 * sp.sin(2 * PHI), PHI).check_symmetry()
    with pytest.raises(ServoConstraintError, match="pi-symmetry"):
        be.ServoConstraint.from_expression(PHI + 0.1 * sp.sin(PHI), PHI).check_symmetry()


def test_non_finite_values_are_reported():
    vhc = be.ServoConstraint.from_callables(lambda x: 1 / x, lambda x: -1 / x**2, lambda x: 2 / x**3, check=False)
    with np.errstate(divide="ignore"):
        with pytest.raises(ServoConstraintError, match="not finite"):
            vhc.derivatives(np.array([0.0, 1.0]))


def test_scalar_derivatives_and_functions_are_the_public_view_of_the_callables():
    """derivatives_scalar (the reduced integrator's path) gives floats equal to the hand
    derivatives of phi + sin(2 phi)/10; functions hands back the three callables in order."""
    vhc = be.ServoConstraint.from_expression(PHI + sp.sin(2 * PHI) / 10, PHI)
    values = vhc.derivatives_scalar(0.7)
    assert all(isinstance(v, float) for v in values)
    assert values == pytest.approx((0.7 + np.sin(1.4) / 10, 1 + np.cos(1.4) / 5, -0.4 * np.sin(1.4)), rel=1e-15)
    by_hand = (np.sin, np.cos, lambda x: -np.sin(x))
    held = be.ServoConstraint.from_callables(*by_hand)
    assert held.functions == by_hand
