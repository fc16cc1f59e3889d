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

import ast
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


def numeric_values(expression, symbols, points):
    """``expression`` at each point (complex allowed, so sqrt of a negative shows up)."""
    function = sp.lambdify(list(symbols), expression, modules=["numpy"])
    with np.errstate(all="ignore"):
        return np.array([complex(function(*[point[s] for s in symbols])) for point in points])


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


# -- guarding against copying the library ----------------------------------------
_SOURCES = []


def use_sources(sources):
    """Judge the anti-copy rule on these code cells (the trusted re-check passes the submitted notebook's)."""
    _SOURCES[:] = list(sources)


def executed_sources():
    """The code cells set by :func:`use_sources`, else those run so far in this kernel (IPython's ``In``)."""
    if _SOURCES:
        return list(_SOURCES)
    try:
        shell = get_ipython()  # noqa: F821 - defined inside IPython only
    except NameError:
        return []
    return [source for source in shell.user_ns.get("In", []) if isinstance(source, str)]


LIBRARY = "butterfly_edu"


MAGIC_CALLS = ("run_line_magic", "run_cell_magic")


def _parse(source):
    """The ``ast`` of a cell, or None. Raw IPython lines are read as their code: ``%time x = f()`` as
    ``x = f()``; shell lines (``!ls``) and cell-magic lines are dropped."""
    lines = []
    for line in source.splitlines():
        stripped = line.lstrip()
        if stripped.startswith("%") and not stripped.startswith("%%"):
            parts = stripped.split(None, 1)
            line = parts[1] if len(parts) > 1 else ""
        elif stripped.startswith(("!", "%%")):
            line = ""
        lines.append(line)
    for text in (source, "\n".join(lines)):
        try:
            return ast.parse(text)
        except (SyntaxError, ValueError):
            continue
    return None


def _magic_payloads(tree):
    """Code that IPython's transformed input runs through a magic (``get_ipython().run_line_magic('time', code)``)."""
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in MAGIC_CALLS
                and node.args and isinstance(node.args[-1], ast.Constant) and isinstance(node.args[-1].value, str)):
            yield node.args[-1].value


def code_identifiers(source):
    """What a cell's *code* names: ``(names, attributes, library_aliases, imports_library)``.

    Comments and strings are not code, so they never count: ``# not using butterfly_edu.geometry``
    and ``"BallCurve"`` name nothing. ``names`` holds variables, imported names and module path parts;
    ``attributes`` the ``x.attr`` names; ``library_aliases`` the names an import of ``butterfly_edu``
    binds (``be`` in ``import butterfly_edu as be``). A cell that does not parse is read by
    :mod:`tokenize`, which still skips comments and strings.

    Examples
    --------
    >>> names, attributes, aliases, imports = code_identifiers(
    ...     "import butterfly_edu as be; c = be.geometry.CurvePoint  # BallCurve would be cheating")
    >>> sorted(attributes), sorted(aliases), imports, "BallCurve" in names
    (['CurvePoint', 'geometry'], ['be'], True, False)
    """
    names, attributes, aliases, imports = set(), set(), set(), False
    tree = _parse(source)
    if tree is None:
        return _token_names(source), set(), set(), LIBRARY in _token_names(source)
    for payload in _magic_payloads(tree):  # e.g. %time import butterfly_edu.geometry, as IPython stores it
        more = code_identifiers(payload)
        names |= more[0]
        attributes |= more[1]
        aliases |= more[2]
        imports = imports or more[3]
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.Attribute):
            attributes.add(node.attr)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                names.update(parts)
                if parts[0] == LIBRARY:
                    imports = True
                    aliases.add(alias.asname or parts[0])
        elif isinstance(node, ast.ImportFrom):
            parts = (node.module or "").split(".")
            names.update(part for part in parts if part)
            for alias in node.names:
                names.add(alias.name)
            if node.level == 0 and parts[0] == LIBRARY:
                imports = True
                aliases.update(alias.asname or alias.name for alias in node.names)
    return names, attributes, aliases, imports


def _token_names(source):
    """NAME tokens of a source that ``ast`` cannot parse (comments and strings are other tokens)."""
    import io
    import tokenize

    found = set()
    try:
        for token in tokenize.generate_tokens(io.StringIO(source).readline):
            if token.type == tokenize.NAME:
                found.add(token.string)
    except (tokenize.TokenError, IndentationError, SyntaxError):
        pass
    return found


def library_names_used(sources, forbidden, anywhere=False):
    """The first ``forbidden`` name that the code of ``sources`` uses, or None (pure; see below).

    A token is an identifier (``"BallCurve"``: any use as a name, an imported name, a module part or an
    attribute) or ``".name("`` / ``".name"`` (only as an attribute, e.g. ``controller.design(...)``).
    With ``anywhere=False`` only cells that reach ``butterfly_edu`` count: a cell that imports it, or
    that uses a name which an import of it bound in any cell. Only code counts, never comments or strings.

    Examples
    --------
    >>> library_names_used(["# BallCurve is in butterfly_edu, I wrote my own", "x = 'BallCurve'"], ["BallCurve"])
    >>> library_names_used(["from butterfly_edu.geometry import BallCurve"], ["BallCurve"])
    'BallCurve'
    >>> library_names_used(["import butterfly_edu as be", "c = be.geometry"], ["geometry"])
    'geometry'
    >>> library_names_used(["gains = lqr.design(Q)"], [".design("], anywhere=True)
    '.design('
    """
    parsed = [code_identifiers(source) for source in sources]
    aliases = set().union(*(entry[2] for entry in parsed)) if parsed else set()
    for names, attributes, _, imports in parsed:
        if not anywhere and not imports and not (names & aliases):
            continue
        for token in forbidden:
            bare = token.strip(".(")
            if token.startswith("."):
                if bare in attributes:
                    return token
            elif bare in names or bare in attributes:
                return token
    return None


def uses_library_implementation(forbidden, anywhere=False):
    """The first forbidden name that executed student code uses (:func:`library_names_used` of the cells run).

    The notebooks of assignments 1-4 never import ``butterfly_edu``; so a cell
    that does, and whose code names the library's implementation of the graded
    quantity, is taken as calling it instead of deriving it. Assignments 5-6
    import the library in their setup cell, so there (``anywhere=True``) any
    executed cell whose code names a forbidden function counts, e.g. ``be.plan_orbit``.
    """
    return library_names_used(executed_sources(), forbidden, anywhere)


# -- scoring -----------------------------------------------------------------------
def graded(points, forbidden=(), anywhere=False):
    """Decorator: run a check quietly and return the points it awards.

    The wrapped function returns the fraction earned (0..1) and prints its own
    messages. Warnings are silenced: nbgrader gives 0 points to a cell that
    writes to stderr.
    """

    def decorate(check):
        @functools.wraps(check)
        def run(*args, **kwargs):
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                token = uses_library_implementation(forbidden, anywhere) if forbidden else None
                if token is not None:
                    print(f"✗ this answer uses butterfly_edu's implementation ({token}); "
                          "the item asks for your own derivation, so it earns no points")
                    fraction = 0.0
                else:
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
