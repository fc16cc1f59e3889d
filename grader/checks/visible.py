"""Visible-test helpers, shipped with every assignment as ``course_checks.py``.

``build_sources.py`` copies this file into each ``source/<assignment>/``, so
nbgrader releases it next to the notebook. It holds no reference answer: it
says clearly when an answer is missing or has the wrong type or shape, and gives
the notebooks cheap structural tests that every correct answer passes (a symmetric
inertia matrix, ``K = 1/2 q_dot^T M q_dot``, ``M_dot - 2 C`` skew-symmetric), compared
by symbol name and to a relative tolerance, as the hidden tests compare.
The hidden checks are found by the hidden tests themselves
(``butterfly_grading.protocol.hidden_checks``, in the instructor's course only).
"""
import os


class VisibleTestFailure(AssertionError):
    """A failed visible test, shown as one line (IPython and ``nbgrader validate`` use ``_render_traceback_``)."""

    def _render_traceback_(self):
        return [f"✗ visible test: {self}"]


def _grading():
    """True while the grader runs the notebook: its kernel sees ``BUTTERFLY_EDU_GRADING=1``, or the course."""
    if os.environ.get("BUTTERFLY_EDU_GRADING") == "1":
        return True
    try:  # the instructor's course (students have neither the grading package nor the course)
        from butterfly_grading.protocol import find_course_root

        find_course_root()
    except (ImportError, RuntimeError):
        return False
    return True


def _fail(message):
    """Raise for the student (one line, no traceback into this file); while grading only print.

    A raise while grading would stop the cell before its hidden test runs, and a traceback there
    would print the hidden test lines next to the failing line.
    """
    if not _grading():
        raise VisibleTestFailure(message) from None
    print(f"✗ visible test: {message}")


def expect(condition, message):
    """A visible test: ``condition`` is a callable returning a bool."""
    try:
        ok = bool(condition())
    except Exception as error:  # noqa: BLE001 - a failing answer is reported, not raised
        ok, message = False, f"{message} ({type(error).__name__}: {error})"
    if not ok:
        _fail(message)


def vanishes(expression, tolerance=1e-9, scale=None):
    """True when a sympy expression (or every entry of a matrix) is ~0 at two fixed points.

    Cheaper than ``simplify`` for a visible test: each free symbol takes the values
    ``0.31 + 0.17 k`` and ``1.23 - 0.11 k`` (k its index by name). With ``scale`` (an
    expression or matrix) the test is relative, as the hidden tests' comparison is:
    every entry must be below ``tolerance * max(1, largest |scale| entry)`` at each point.

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> vanishes(sp.sin(x) ** 2 + sp.cos(x) ** 2 - 1), vanishes(x - y)
    (True, False)
    >>> vanishes(1e-5 * x, tolerance=1e-6, scale=1e3 * x)
    True
    """
    import sympy as sp

    entries = _entries(expression)
    scales = _entries(scale) if scale is not None else []
    symbols = sorted(set().union(*(e.free_symbols for e in entries + scales)), key=str)
    for point in ({x: 0.31 + 0.17 * k for k, x in enumerate(symbols)}, {x: 1.23 - 0.11 * k for k, x in enumerate(symbols)}):
        size = max([1.0] + [abs(complex(sp.N(e.xreplace(point)))) for e in scales])
        if any(not abs(complex(sp.N(e.xreplace(point)))) <= tolerance * size for e in entries):
            return False
    return True


def _entries(expression):
    import sympy as sp

    return [sp.sympify(e) for e in expression] if isinstance(expression, sp.MatrixBase) else [sp.sympify(expression)]


def by_name(expression, namespace):
    """``expression`` with each free symbol replaced by the namespace's symbol of the same name.

    The hidden tests match symbols by name, so an answer written with a student's own
    ``sp.Symbol("m")`` (other assumptions than the notebook's) is accepted there; the
    visible tests compare the same way. ``namespace`` is the notebook's ``globals()``.

    Examples
    --------
    >>> import sympy as sp
    >>> m = sp.Symbol("m", positive=True)
    >>> by_name(2 * sp.Symbol("m"), {"m": m}) == 2 * m
    True
    """
    import sympy as sp

    known = {v.name: v for v in namespace.values() if isinstance(v, sp.Symbol)}
    return expression.xreplace({s: known[s.name] for s in expression.free_symbols if s.name in known})


def uses_only(expression, names):
    """True when every free symbol of ``expression`` has one of ``names`` (a space-separated string)."""
    return {str(s) for s in expression.free_symbols} <= set(names.split())


def symmetric(matrix, tolerance=1e-6):
    """True when ``matrix`` equals its transpose, relative to its size (see :func:`vanishes`)."""
    return vanishes(matrix - matrix.T, tolerance, scale=matrix)


def skew_symmetric(matrix, scale, tolerance=1e-6):
    """True when ``matrix + matrix.T`` vanishes relative to the size of ``scale``."""
    return vanishes(matrix + matrix.T, tolerance, scale=scale)


def time_derivative(expression, coordinates, rates, d_dq):
    """``sum_i d_dq(expression, q_i) q_dot_i`` for a matrix or an expression; ``d_dq(e, q)`` differentiates."""
    import sympy as sp

    if isinstance(expression, sp.MatrixBase):
        return sum((expression.applyfunc(lambda e, q=q: d_dq(e, q)) * rate for q, rate in zip(coordinates, rates)),
                   sp.zeros(*expression.shape))
    return sum(d_dq(expression, q) * rate for q, rate in zip(coordinates, rates))


def christoffel_skew(M, C, coordinates, rates, d_dq):
    """True when ``M_dot - 2 C`` is skew-symmetric, as it is for the Christoffel matrix ``C`` of ``M``.

    ``M_dot = sum_i d_dq(M, q_i) q_dot_i``; relative to the size of ``M_dot`` (see :func:`vanishes`).

    Examples
    --------
    >>> import sympy as sp
    >>> x, v = sp.symbols("x v")
    >>> M = sp.Matrix([[1 + x**2]])
    >>> christoffel_skew(M, sp.Matrix([[x * v]]), [x], [v], sp.diff), christoffel_skew(M, 2 * sp.Matrix([[x * v]]), [x], [v], sp.diff)
    (True, False)
    """
    M_dot = time_derivative(M, coordinates, rates, d_dq)
    return skew_symmetric(M_dot - 2 * C, scale=M_dot)


def quadratic_form(matrix, rates):
    """``r^T M r`` for the rates ``r`` (a sequence of symbols)."""
    import sympy as sp

    column = sp.Matrix(list(rates))
    return (column.T * matrix * column)[0]


def require(name, namespace, kind=None, shape=None):
    """Fail with a clear message unless ``name`` is defined with the right kind and shape.

    Parameters
    ----------
    name : str
    namespace : dict
        The notebook's ``globals()``.
    kind : {"matrix", "expression", "function", "number", "pair", "dict", "array", "path"}, optional
    shape : tuple of int, optional
        For matrices.
    """
    if name not in namespace:
        return _fail(f"not implemented yet: define {name} in the solution cell above")
    try:
        _check_kind(name, namespace[name], kind, shape)
    except AssertionError as error:
        _fail(str(error))


def _check_kind(name, value, kind, shape):
    import sympy as sp

    if kind == "matrix":
        assert isinstance(value, sp.MatrixBase), f"{name} must be a sympy Matrix, got a {type(value).__name__}"
        assert tuple(value.shape) == tuple(shape), f"{name} has shape {tuple(value.shape)}; expected {tuple(shape)}"
    elif kind == "expression":
        assert isinstance(value, sp.Expr), f"{name} must be a sympy expression, got a {type(value).__name__}"
    elif kind == "function":
        assert callable(value), f"{name} must be a function, got a {type(value).__name__}"
    elif kind == "number":
        # what the hidden tests take as a number: int, float, numpy floats and sympy numbers (sp.Float, pi)
        import numbers

        number = isinstance(value, numbers.Real) and not isinstance(value, bool)
        number = number or (isinstance(value, sp.Expr) and not value.free_symbols and value.is_real is not False)
        assert number, f"{name} must be a number, got a {type(value).__name__}"
    elif kind == "dict":
        assert isinstance(value, dict), f"{name} must be a dict, got a {type(value).__name__}"
    elif kind == "array":
        import numpy as np

        assert isinstance(value, (np.ndarray, list, tuple)), f"{name} must be a numpy array, got a {type(value).__name__}"
    elif kind == "path":
        assert isinstance(value, (str, os.PathLike)), f"{name} must be a file path, got a {type(value).__name__}"
        assert os.path.isfile(value), f"{name} = {value!r} does not exist: save the file first"
    elif kind == "pair":
        assert isinstance(value, (tuple, list)) and len(value) == 2, f"{name} must be a pair (a, b)"

