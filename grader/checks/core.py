"""Equivalence checks and scoring shared by every assignment's hidden tests.

Two layers decide whether an answer equals the reference:

* numeric: both are evaluated at seeded random points (positive symbols in
  ``[0.5, 2]``, real symbols in ``[-2, 2]``) and compared with a relative
  tolerance; this catches every wrong answer quickly;
* symbolic: when the numbers agree, ``expand`` (then ``trigsimp`` under a time
  limit) must reduce the difference to zero; when that times out, the numeric
  verdict stands, so an equivalent form that sympy cannot simplify still passes
  and nothing hangs.

A check never raises into the notebook: a traceback in the feedback would show
the grader's source. It prints its message and returns the points earned, which
nbgrader reads as the cell's partial credit (the cell's last expression).
"""
from __future__ import annotations

import contextlib
import functools
import signal
import threading
import warnings

import numpy as np
import sympy as sp

#: Random points per numeric comparison; fixed seed, so a grade is reproducible.
SAMPLES = 6
SEED = 20150526
RELATIVE_TOLERANCE = 1e-7
#: Seconds that the symbolic layer may spend on one difference.
SYMBOLIC_TIME_LIMIT = 1.0


class AnswerError(Exception):
    """A malformed answer; the message is shown to the student as it is."""


class _TimeLimit(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds):
    """Raise :class:`_TimeLimit` after ``seconds`` (main thread only; elsewhere no limit is possible)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        raise _TimeLimit  # sympy cannot be interrupted from another thread: skip the symbolic layer

    def handler(signum, frame):
        raise _TimeLimit

    previous = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def symbolically_zero(difference):
    """True if sympy shows ``difference == 0``; None if it could not decide in time."""
    try:
        with time_limit(SYMBOLIC_TIME_LIMIT):
            return sp.simplify(sp.trigsimp(sp.expand(difference))) == 0 or None
    except _TimeLimit:
        return None


# -- converting answers --------------------------------------------------------
def as_expression(answer, name):
    """A sympy expression from the answer, or :class:`AnswerError` saying what it is instead."""
    if isinstance(answer, (list, tuple, sp.MatrixBase, np.ndarray)):
        raise AnswerError(f"{name} must be a single sympy expression, but it is a {type(answer).__name__}")
    if answer is None:
        raise AnswerError(f"{name} is None: the cell that defines it does not return an expression")
    if isinstance(answer, bool):
        raise AnswerError(f"{name} must be a sympy expression, but it is the boolean {answer}")
    if isinstance(answer, str):  # sympify would evaluate the text: never on the grader's side
        raise AnswerError(f"{name} must be a sympy expression, but it is the text {answer[:40]!r}")
    try:
        expression = sp.sympify(answer)
    except (sp.SympifyError, TypeError):
        raise AnswerError(f"{name} must be a sympy expression, but it is a {type(answer).__name__}") from None
    if not isinstance(expression, sp.Expr):
        raise AnswerError(f"{name} must be a sympy expression, but it is a {type(expression).__name__}")
    if expression.has(sp.nan, sp.zoo, sp.oo, -sp.oo):
        raise AnswerError(f"{name} contains NaN or infinity ({expression}); check for a division by zero")
    return expression


def as_matrix(answer, name, shape, meaning):
    """A sympy Matrix of the given shape, or :class:`AnswerError` with a hint."""
    if isinstance(answer, (list, tuple)):
        raise AnswerError(
            f"{name} is a Python {type(answer).__name__}; wrap it as a sympy Matrix, e.g. sp.Matrix(...), "
            f"so that {name} * vector and {name}.T work"
        )
    if isinstance(answer, np.ndarray):
        raise AnswerError(f"{name} is a numpy array; it must be a symbolic sympy Matrix")
    if not isinstance(answer, sp.MatrixBase):
        raise AnswerError(f"{name} must be a sympy Matrix of shape {shape}, but it is a {type(answer).__name__}")
    if tuple(answer.shape) != tuple(shape):
        raise AnswerError(f"{name} has shape {tuple(answer.shape)}, but {meaning}, so it must be {shape[0]}x{shape[1]}")
    for entry in answer:
        if sp.sympify(entry).has(sp.nan, sp.zoo, sp.oo, -sp.oo):
            raise AnswerError(f"{name} contains NaN or infinity; check for a division by zero")
    return sp.Matrix(answer)


def rename_to(expression, allowed, name):
    """Replace the answer's symbols by the reference symbols of the same name.

    The student defines the symbols in the notebook; their assumptions may
    differ from the grader's, so symbols are matched by name. A symbol that is
    not in ``allowed`` is reported rather than silently sampled.
    """
    by_name = {str(s): s for s in allowed}
    unknown = sorted(str(s) for s in expression.free_symbols if str(s) not in by_name)
    if unknown:
        raise AnswerError(
            f"{name} contains symbol(s) {', '.join(unknown)}, which this item does not use; "
            f"write it in terms of {', '.join(sorted(by_name))}"
        )
    if any(isinstance(f, sp.core.function.AppliedUndef) for f in expression.atoms(sp.Function)):
        raise AnswerError(f"{name} contains an undefined function; express it in the notebook's symbols")
    return expression.xreplace({s: by_name[str(s)] for s in expression.free_symbols})


def sample_points(symbols, samples=SAMPLES, seed=SEED):
    """Seeded values for ``symbols``: positive ones in [0.5, 2], the others in [-2, 2]."""
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(samples):
        points.append({s: (rng.uniform(0.5, 2.0) if s.is_positive else rng.uniform(-2.0, 2.0)) for s in symbols})
    return points


#: The sympy functions that :func:`evaluate` computes with numpy, as ``lambdify(..., "numpy")`` prints them.
_NUMPY_FUNCTIONS = {sp.sin: np.sin, sp.cos: np.cos, sp.tan: np.tan, sp.exp: np.exp, sp.log: np.log,
                    sp.asin: np.arcsin, sp.acos: np.arccos, sp.atan: np.arctan, sp.sinh: np.sinh,
                    sp.cosh: np.cosh, sp.tanh: np.tanh, sp.Abs: np.abs}


class _Unsupported(Exception):
    pass


def _walk(expression, values):
    if expression in values:
        return values[expression]
    if not expression.free_symbols:
        if expression.is_Integer:
            return int(expression)
        value = complex(expression)
        return value.real if value.imag == 0 else value
    if expression.is_Add or expression.is_Mul:
        terms = [_walk(a, values) for a in expression.args]
        out = terms[0]
        for term in terms[1:]:
            out = out + term if expression.is_Add else out * term
        return out
    if expression.is_Pow:
        base, exponent = (_walk(a, values) for a in expression.args)
        if isinstance(exponent, float) and exponent == 0.5:
            return np.sqrt(base)  # as lambdify prints it (numpy's sqrt, not a float power)
        if isinstance(exponent, float) and exponent == -0.5:
            return 1 / np.sqrt(base)
        if not isinstance(exponent, int) and np.isrealobj(base) and np.any(np.asarray(base) < 0):
            # lambdify's code raises Python floats to the power: a negative base gives a complex number, not nan
            return np.asarray(base, dtype=complex) ** exponent
        return base**exponent
    function = _NUMPY_FUNCTIONS.get(expression.func)
    if function is not None and len(expression.args) == 1:
        return function(_walk(expression.args[0], values))
    raise _Unsupported(type(expression).__name__)


def evaluate(expression, values):
    """``expression`` with ``values`` (``{symbol: float array}``, all of one shape), computed by numpy.

    The same arithmetic as ``sp.lambdify(symbols, expression, "numpy")`` called on each point's
    floats (a non-integer power of a negative number is complex, as Python makes it), without
    printing and compiling code (lambdify's printing cost most of a re-check's scoring:
    0.87 s against 0.06 s for a1's 24 recorded expressions); a node outside the common functions
    falls back on lambdify. The result has the arrays' shape (a constant is broadcast).

    Examples
    --------
    >>> x = sp.Symbol("x")
    >>> evaluate(sp.sqrt(x) + sp.sin(x)**2 / 3, {x: np.array([0.5, 2.0])}).round(6).tolist()
    [0.783723, 1.689821]
    >>> evaluate(sp.Integer(2), {x: np.zeros(3)}).tolist()
    [2, 2, 2]
    """
    shape = np.shape(next(iter(values.values()))) if values else ()
    try:
        result = _walk(expression, values)
    except _Unsupported:
        symbols = list(values)
        function = sp.lambdify(symbols, expression, modules=["numpy"], docstring_limit=0)
        result = function(*[values[s] for s in symbols])
    return np.broadcast_to(np.asarray(result), shape) if np.ndim(result) == 0 else np.asarray(result)


def numeric_values(expression, symbols, points):
    """``expression`` at each point (complex allowed, so sqrt of a negative shows up)."""
    with np.errstate(all="ignore"):
        values = {s: np.array([float(point[s]) for point in points]) for s in symbols}
        return np.asarray(evaluate(expression, values), dtype=complex).reshape(len(points))


def relative_error(a, b, symbols, points):
    """Largest relative difference of a and b over the points (inf if a is not finite)."""
    values_a = numeric_values(a, symbols, points)
    values_b = numeric_values(b, symbols, points)
    if not np.all(np.isfinite(values_a)):
        return np.inf
    scale = max(float(np.max(np.abs(values_b))), 1e-12)
    return float(np.max(np.abs(values_a - values_b)) / scale)


def equivalent(a, b, symbols, points=None):
    """True if a and b are the same expression, by the two layers.

    1. ``expand(a - b) == 0``: exact and cheap, settles most polynomial forms;
    2. the numeric comparison at seeded points;
    3. only when the numbers nearly agree (rounding in a large cancellation),
       ``simplify(trigsimp(...))`` under :data:`SYMBOLIC_TIME_LIMIT`.
    """
    if sp.expand(a - b) == 0:
        return True
    points = points or sample_points(symbols)
    error = relative_error(a, b, symbols, points)
    if error <= RELATIVE_TOLERANCE:
        return True
    if error < 1e-3:
        return bool(symbolically_zero(a - b))
    return False


def entries_equal(answer, reference, symbols):
    """Boolean matrix of entry-wise equivalence."""
    points = sample_points(symbols)
    return np.array(
        [[equivalent(answer[i, j], reference[i, j], symbols, points) for j in range(reference.shape[1])]
         for i in range(reference.shape[0])]
    )


# -- the anti-copy rule: which library callables compute an item's graded quantity ----------
def forbidden_calls(computes, allowed=()):
    """The library callables an answer may not call: everything that reaches ``computes`` (derived), less ``allowed``.

    Derived from ``butterfly_edu``'s source by :func:`butterfly_grading.library_calls.forbidden_set`
    (nobody keeps a list of names); the trusted re-check judges the calls the kernel recorded
    against it. Code, comments, strings and the student's own names are never read.

    Examples
    --------
    >>> forbidden = forbidden_calls(["butterfly_edu.stabilization.periodic_riccati"])
    >>> "butterfly_edu.stabilization.periodic_lqr_gains" in forbidden
    True
    >>> forbidden_calls([])
    frozenset()
    """
    if not computes:
        return frozenset()
    from butterfly_grading.library_calls import derived_forbidden_set

    return derived_forbidden_set(tuple(computes), tuple(allowed))


# -- scoring -----------------------------------------------------------------------
def graded(points, computes=(), allowed=()):
    """Decorator: run a check quietly and return the points it awards.

    The wrapped function returns the fraction earned (0..1) and prints its own
    messages. Warnings are silenced: nbgrader gives 0 points to a cell that
    writes to stderr.

    ``computes`` names the library function(s) that compute the graded quantity
    (``"butterfly_edu.reduced.alpha_beta_gamma"``) and ``allowed`` the entry points that reach
    them but that the notebook may call (a planning helper it provides): the item's anti-copy
    rule is :func:`forbidden_calls` of them (``run.forbidden()``), judged by the trusted re-check
    on the calls the kernel recorded, before the check runs.
    """

    def decorate(check):
        @functools.wraps(check)
        def run(*args, **kwargs):
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                try:
                    fraction = float(check(*args, **kwargs))
                except AnswerError as error:
                    print(f"✗ {error}")
                    fraction = 0.0
                except Exception as error:  # noqa: BLE001 - any failure of student code is feedback
                    print(f"✗ evaluating your answer failed with {type(error).__name__}: {error}")
                    fraction = 0.0
            return round(points * min(max(fraction, 0.0), 1.0), 6)

        run.points = points
        run.computes, run.allowed = tuple(computes), tuple(allowed)
        run.forbidden = lambda: forbidden_calls(run.computes, run.allowed)
        return run

    return decorate


def report_entries(name, correct, symmetric, mistakes_message):
    """Print which entries are wrong; return the fraction of (distinct) entries right."""
    rows, cols = correct.shape
    if symmetric:
        pairs = [(i, j) for i in range(rows) for j in range(i, cols)]
        right = [correct[i, j] and correct[j, i] for i, j in pairs]
    else:
        pairs = [(i, j) for i in range(rows) for j in range(cols)]
        right = [correct[i, j] for i, j in pairs]
    wrong = [f"{name}[{i},{j}]" for (i, j), ok in zip(pairs, right) if not ok]
    if not wrong:
        print(f"✓ {name} is correct")
        return 1.0
    print(f"✗ wrong entries: {', '.join(wrong)} ({len(wrong)} of {len(pairs)}"
          f"{' distinct entries; M is symmetric' if symmetric else ''})")
    if mistakes_message:
        print(f"  hint: {mistakes_message}")
    return sum(right) / len(pairs)
