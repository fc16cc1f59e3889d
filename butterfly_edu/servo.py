"""Servo constraints (virtual holonomic constraints) ``theta = Theta(phi)``.

A servo constraint ties the frame angle to the measurable ball angle. It is
given either as a sympy expression in a symbol for phi, differentiated
automatically, or as three callables ``Theta, Theta', Theta''``.

Examples
--------
>>> import sympy as sp
>>> phi = sp.Symbol("phi")
>>> vhc = ServoConstraint.from_expression(phi + sp.Rational(1, 10) * sp.sin(2 * phi), phi)
>>> [round(float(v), 6) for v in vhc.derivatives(np.pi / 4)]
[0.885398, 1.0, -0.4]
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import sympy as sp
from numpy.typing import ArrayLike

__all__ = ["ServoConstraint", "ServoConstraintError"]


class ServoConstraintError(ValueError):
    """A servo constraint that is malformed or unusable (says where)."""


class ServoConstraint:
    """``theta = Theta(phi)`` with its first two derivatives.

    Parameters
    ----------
    function, first_derivative, second_derivative : callable
        Vectorised callables of phi (arrays in, arrays out).
    name : str, optional
    expression : sympy.Expr, optional
        The expression it came from, for display.
    symbol : sympy.Symbol, optional
    """

    def __init__(self, function: Callable, first_derivative: Callable, second_derivative: Callable,
                 name: str | None = None, expression: sp.Expr | None = None,
                 symbol: sp.Symbol | None = None) -> None:
        for label, f in (("Theta", function), ("Theta'", first_derivative), ("Theta''", second_derivative)):
            if not callable(f):
                raise ServoConstraintError(f"{label} must be callable, got {type(f).__name__}")
        self._functions = (function, first_derivative, second_derivative)
        self.name = name or (str(expression) if expression is not None else "Theta")
        self.expression = expression
        self.symbol = symbol

    @classmethod
    def from_expression(cls, expression: sp.Expr, phi_symbol: sp.Symbol, name: str | None = None) -> ServoConstraint:
        """Build from a sympy expression in ``phi_symbol``; derivatives by sympy.

        Raises
        ------
        ServoConstraintError
            If the expression has free symbols other than ``phi_symbol``.
        """
        expression = sp.sympify(expression)
        if not isinstance(phi_symbol, sp.Symbol):
            raise ServoConstraintError(f"phi_symbol must be a sympy Symbol, got {phi_symbol!r}")
        extra = expression.free_symbols - {phi_symbol}
        if extra:
            names = ", ".join(sorted(str(s) for s in extra))
            raise ServoConstraintError(
                f"Theta({phi_symbol}) = {expression} has unassigned symbols: {names}; substitute numbers first"
            )
        derivatives = [expression, sp.diff(expression, phi_symbol), sp.diff(expression, phi_symbol, 2)]
        functions = [sp.lambdify(phi_symbol, d, modules="numpy") for d in derivatives]
        return cls(functions[0], functions[1], functions[2], name=name, expression=expression, symbol=phi_symbol)

    @classmethod
    def from_callables(cls, function: Callable, first_derivative: Callable, second_derivative: Callable,
                       name: str | None = None, check: bool = True) -> ServoConstraint:
        """Build from callables; ``check`` compares the derivatives with finite differences.

        Raises
        ------
        ServoConstraintError
            If a derivative disagrees with a central difference of the
            function below it; the message gives the phi where it fails.
        """
        vhc = cls(function, first_derivative, second_derivative, name=name)
        if check:
            vhc.check_derivatives()
        return vhc

    @property
    def functions(self) -> tuple[Callable, Callable, Callable]:
        """The three callables ``(Theta, Theta', Theta'')`` as given (or lambdified)."""
        return self._functions

    def derivatives_scalar(self, phi: float) -> tuple[float, float, float]:
        """``(Theta, Theta', Theta'')`` at one float phi, as floats (the reduced integrator's fast path,
        without :meth:`derivatives`' array checks).

        Examples
        --------
        >>> phi = sp.Symbol("phi")
        >>> ServoConstraint.from_expression(sp.sin(phi), phi).derivatives_scalar(0.0)
        (0.0, 1.0, -0.0)
        """
        function, first, second = self._functions
        return float(function(phi)), float(first(phi)), float(second(phi))

    def derivatives(self, phi: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Theta, Theta', Theta'')`` at phi, each with phi's shape."""
        phi = np.asarray(phi, dtype=float)
        values = []
        for label, f in zip(("Theta", "Theta'", "Theta''"), self._functions):
            value = np.broadcast_to(np.asarray(f(phi), dtype=float), phi.shape)
            if not np.all(np.isfinite(value)):
                where = phi[~np.isfinite(value)] if phi.ndim else phi
                raise ServoConstraintError(f"{label} is not finite at phi = {np.ravel(where)[:3]}")
            values.append(value)
        return values[0], values[1], values[2]

    def __call__(self, phi):
        return self.derivatives(phi)[0]

    def check_derivatives(self, samples: int = 64, tolerance: float = 1e-5) -> None:
        """Check Theta' and Theta'' against central differences on [0, 2 pi)."""
        phi = np.linspace(0, 2 * np.pi, samples, endpoint=False) + 0.1234
        step = 1e-5
        for order, label in ((1, "Theta'"), (2, "Theta''")):
            lower = self._functions[order - 1]
            numeric = (np.asarray(lower(phi + step)) - np.asarray(lower(phi - step))) / (2 * step)
            given = np.broadcast_to(np.asarray(self._functions[order](phi), dtype=float), phi.shape)
            error = np.abs(numeric - given)
            scale = 1 + np.abs(numeric)
            worst = int(np.argmax(error / scale))
            if error[worst] > tolerance * scale[worst]:
                raise ServoConstraintError(
                    f"{label} does not match the derivative of the function below it: at phi = {phi[worst]:.4f} "
                    f"it gives {given[worst]:.6g}, the finite difference gives {numeric[worst]:.6g}"
                )

    def check_symmetry(self, samples: int = 64, tolerance: float = 1e-9) -> None:
        """Check ``Theta(phi + pi) = Theta(phi) + pi``, the frame's pi-symmetry."""
        phi = np.linspace(0, np.pi, samples, endpoint=False)
        error = np.abs(self(phi + np.pi) - self(phi) - np.pi)
        worst = int(np.argmax(error))
        if error[worst] > tolerance:
            raise ServoConstraintError(
                f"Theta(phi + pi) - Theta(phi) - pi = {error[worst]:.3g} at phi = {phi[worst]:.4f}; "
                "the constraint does not respect the frame's pi-symmetry"
            )

    def __repr__(self):
        return f"ServoConstraint({self.name!r})"
