"""Answers as plain data: a strict JSON format for sympy, numbers, arrays and containers.

What crosses from a student's kernel to the trusted grader is data in this format,
never code. :func:`encode` (run in the kernel) turns a value into a JSON tree of
nodes, each a one-key object naming its type, with literal arguments::

    {"Add": [{"Symbol": "x", "assumptions": {"real": true}}, {"Integer": "3"}]}
    {"Rational": ["1", "2"]}   {"Float": "0.1", "prec": 53}   {"Constant": "pi"}
    {"sin": [...]}   {"Matrix": [[...], [...]]}   {"ndarray": {"dtype": "float64", "shape": [2], "data": [...]}}
    {"int": "7"}   {"float": "nan"}   {"str": "text"}   {"tuple": [...]}   {"dict": [[key, value], ...]}

:func:`decode` (run on the trusted side) rebuilds the value with a whitelist: every
node type maps to one sympy class or Python type constructed directly from checked
literals. It never calls ``sympify``, ``S``, ``parse_expr``, ``eval`` or any
function named by the data, and it bounds depth, node count, string length, integer
size and array size. Anything else raises :class:`RecordError` with a one-line
message naming the node's path, e.g. ``value.Add[1].Pow[0]: unknown node type 'Lambda'``.

Symbol and undefined-function names must be plain identifiers (not Python keywords
or builtins, no leading underscore): ``lambdify`` writes them into Python source.

Examples
--------
>>> import sympy as sp
>>> from butterfly_grading.records import decode, encode
>>> x = sp.Symbol("x", positive=True)
>>> decode(encode(sp.sin(x) / 3 + sp.pi)) == sp.sin(x) / 3 + sp.pi
True
>>> decode({"sympify": "1"})
Traceback (most recent call last):
...
butterfly_grading.records.RecordError: value: unknown node type 'sympify'
"""
from __future__ import annotations

import builtins
import keyword
import math
import re
from collections import namedtuple

__all__ = ["RecordError", "encode", "decode", "Limits", "LIMITS", "LibraryCalls", "library_calls_of"]


class RecordError(ValueError):
    """A value that is not in the record format (the message names the node's path)."""


class Limits:
    """Bounds of one decoded value (a record item).

    Parameters
    ----------
    depth : int
        Deepest nesting of nodes.
    nodes : int
        Nodes in total (array elements count one each).
    string : int
        Longest string (names, digits, text).
    array : int
        Most elements of one numpy array or matrix.
    power_digits : int
        Largest ``|exponent| * log10|base|`` of an integer power that sympy would evaluate.
    """

    def __init__(self, depth=120, nodes=300_000, string=20_000, array=200_000, power_digits=10_000):
        self.depth, self.nodes, self.string, self.array, self.power_digits = depth, nodes, string, array, power_digits


LIMITS = Limits()

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,99}\Z")
_INTEGER = re.compile(r"[-+]?[0-9]{1,4000}\Z")
_DECIMAL = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]{1,9})?\Z")  # sympy: huge exponents
#: Largest |binary exponent| of a recorded sympy Float: its decimal exponent then has at most 9 digits (_DECIMAL).
_MAX_BINARY_EXPONENT = int(999_999_999 / 0.30103)
_FLOAT_TEXT = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]{1,6})?\Z|[-+]?(?:nan|inf)\Z")
_RESERVED = frozenset(keyword.kwlist) | frozenset(dir(builtins))
_DTYPES = ("bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64", "float16", "float32",
           "float64", "complex64", "complex128")


# -- the sympy whitelist ---------------------------------------------------------------
def _sympy_tables():
    import sympy as sp

    functions = {cls.__name__: cls for cls in (
        sp.Add, sp.Mul, sp.Pow, sp.exp, sp.log, sp.sin, sp.cos, sp.tan, sp.cot, sp.sec, sp.csc, sp.asin, sp.acos,
        sp.atan, sp.acot, sp.atan2, sp.sinh, sp.cosh, sp.tanh, sp.asinh, sp.acosh, sp.atanh, sp.Abs, sp.sign,
        sp.re, sp.im, sp.conjugate, sp.arg, sp.Max, sp.Min, sp.floor, sp.ceiling, sp.Heaviside, sp.Mod,
        sp.Lt, sp.Le, sp.Gt, sp.Ge, sp.Eq, sp.Ne, sp.And, sp.Or, sp.Not)}
    constants = {"pi": sp.pi, "E": sp.E, "I": sp.I, "oo": sp.oo, "-oo": -sp.oo, "zoo": sp.zoo, "nan": sp.nan,
                 "true": sp.true, "false": sp.false, "EulerGamma": sp.EulerGamma}
    return sp, functions, constants


_TABLES = None


def _tables():
    global _TABLES
    if _TABLES is None:
        _TABLES = _sympy_tables()
    return _TABLES


def _assumption_names():
    from sympy.core.assumptions import _assume_defined

    return frozenset(_assume_defined)


# -- encoding (in the kernel) ------------------------------------------------------------
class _Encoder:
    def __init__(self, limits):
        self.limits, self.nodes = limits, 0

    def __call__(self, value, depth=0):
        import numpy as np

        self.nodes += 1
        if depth > self.limits.depth or self.nodes > self.limits.nodes:
            raise RecordError("the answer is too large or too deeply nested to record")
        sp, functions, constants = _tables()
        if isinstance(value, sp.MatrixBase):
            rows, cols = value.shape
            if rows * cols > self.limits.array:
                raise RecordError(f"a {rows}x{cols} matrix is too large to record")
            node = {"Matrix": [[self(value[i, j], depth + 1) for j in range(cols)] for i in range(rows)],
                    "shape": [rows, cols]}
            if isinstance(value, sp.ImmutableMatrix):
                node["immutable"] = True
            return node
        if isinstance(value, sp.Basic):
            return self.sympy(value, depth)
        if isinstance(value, np.ndarray):
            dtype = str(value.dtype)
            if dtype not in _DTYPES:
                raise RecordError(f"a numpy array of dtype {dtype} cannot be recorded (numbers only)")
            if value.size > self.limits.array:
                raise RecordError(f"a numpy array of {value.size} elements is too large to record")
            self.nodes += value.size
            flat = value.ravel().tolist()
            if dtype.startswith("complex"):
                data = [[repr(float(v.real)), repr(float(v.imag))] for v in flat]
            elif dtype.startswith("float"):
                data = [repr(float(v)) for v in flat]
            else:
                data = [bool(v) if dtype == "bool" else str(int(v)) for v in flat]
            return {"ndarray": {"dtype": dtype, "shape": list(value.shape), "data": data}}
        if isinstance(value, np.generic):
            dtype = str(value.dtype)
            if dtype not in _DTYPES:
                raise RecordError(f"a numpy scalar of dtype {dtype} cannot be recorded")
            return {"npscalar": dtype, "value": self(value.item(), depth + 1)}
        if value is None:
            return {"None": None}
        if type(value) is bool:
            return {"bool": value}
        if type(value) is int:
            return {"int": str(value)}
        if type(value) is float:
            return {"float": repr(value)}
        if type(value) is complex:
            return {"complex": [repr(value.real), repr(value.imag)]}
        if type(value) is str:
            if len(value) > self.limits.string:
                raise RecordError(f"a string of {len(value)} characters is too long to record")
            return {"str": value}
        if type(value) in (list, tuple):
            return {type(value).__name__: [self(v, depth + 1) for v in value]}
        if type(value) is dict:
            return {"dict": [[self(k, depth + 1), self(v, depth + 1)] for k, v in value.items()]}
        raise RecordError(f"a value of type {type(value).__name__} cannot be recorded")

    def sympy(self, value, depth):
        sp, functions, constants = _tables()
        kind = type(value)
        if kind is sp.Symbol:
            return {"Symbol": value.name, "assumptions": {k: bool(v) for k, v in value._assumptions_orig.items()
                                                          if v is not None}}
        if isinstance(value, sp.Integer):  # Zero, One, NegativeOne are Integer subclasses
            return {"Integer": str(int(value))}
        if isinstance(value, sp.Rational):
            return {"Rational": [str(value.p), str(value.q)]}
        if kind is sp.Float:
            if not value.is_finite:
                raise RecordError("a non-finite sympy Float cannot be recorded")
            from mpmath.libmp import repr_dps, to_str

            _, mantissa, exponent, bits = value._mpf_
            if mantissa and abs(exponent + bits) > _MAX_BINARY_EXPONENT:
                # the decimal form would need a 10-digit exponent (and mpmath takes minutes to print it)
                raise RecordError("a sympy Float whose decimal exponent needs more than 9 digits cannot be recorded")
            # enough digits that the same precision reads back the same binary number
            return {"Float": to_str(value._mpf_, repr_dps(value._prec)), "prec": int(value._prec)}
        for name, constant in constants.items():
            if value is constant:
                return {"Constant": name}
        if kind is sp.Tuple:
            return {"Tuple": [self(a, depth + 1) for a in value.args]}
        if kind is sp.Derivative:
            variables = [[self(v, depth + 1), {"Integer": str(int(n))}] for v, n in value.variable_count]
            return {"Derivative": [self(value.expr, depth + 1), *variables]}
        if kind is sp.Piecewise:
            return {"Piecewise": [[self(e, depth + 1), self(c, depth + 1)] for e, c in value.args]}
        if isinstance(value, sp.core.function.AppliedUndef):
            return {"Function": kind.__name__, "args": [self(a, depth + 1) for a in value.args]}
        name = kind.__name__
        if functions.get(name) is kind:
            return {name: [self(a, depth + 1) for a in value.args]}
        raise RecordError(f"a sympy object of type {name} cannot be recorded")


def encode(value, limits=LIMITS):
    """The record-format JSON tree of ``value`` (raises :class:`RecordError` for anything else).

    Types are kept exactly (a ``list`` stays a list, a ``numpy.int64`` stays one), so a
    check's message about the type is the same on the trusted side. Subclasses of the
    supported types are refused: only the exact sympy classes of the whitelist are recorded.

    Examples
    --------
    >>> encode((1, 2.5))
    {'tuple': [{'int': '1'}, {'float': '2.5'}]}
    """
    return _Encoder(limits)(value)


# -- decoding (on the trusted side) -------------------------------------------------------
class _Decoder:
    def __init__(self, limits):
        self.limits, self.nodes = limits, 0
        self.assumptions = _assumption_names()

    def fail(self, path, message):
        raise RecordError(f"{path}: {message}")

    def text(self, value, path, pattern=None, what="a string"):
        if not isinstance(value, str):
            self.fail(path, f"expected {what}, got {type(value).__name__}")
        if len(value) > self.limits.string:
            self.fail(path, f"string of {len(value)} characters (limit {self.limits.string})")
        if pattern is not None and not pattern.match(value):
            self.fail(path, f"{what} expected, got {value[:40]!r}")
        return value

    def name(self, value, path):
        self.text(value, path, _IDENTIFIER, "a plain identifier")
        if value in _RESERVED:
            self.fail(path, f"the name {value!r} is reserved (a Python keyword or builtin)")
        return value

    def items(self, payload, path, count=None):
        if not isinstance(payload, list):
            self.fail(path, f"expected a list of arguments, got {type(payload).__name__}")
        if count is not None and len(payload) not in ((count,) if isinstance(count, int) else count):
            self.fail(path, f"expected {count} arguments, got {len(payload)}")
        return payload

    def node(self, data, path, depth):
        self.nodes += 1
        if depth > self.limits.depth:
            self.fail(path, f"nested deeper than {self.limits.depth}")
        if self.nodes > self.limits.nodes:
            self.fail(path, f"more than {self.limits.nodes} nodes")
        if not isinstance(data, dict) or not data:
            self.fail(path, f"expected a node (a JSON object), got {type(data).__name__}")
        kind = next(iter(data))
        allowed = _EXTRA_FIELDS.get(kind, ())
        extra = [k for k in data if k != kind and k not in allowed]
        if kind not in _NODE_TYPES and kind not in _tables()[1]:
            self.fail(path, f"unknown node type {str(kind)[:40]!r}")
        if extra:
            self.fail(path, f"unexpected field {str(extra[0])[:40]!r} in a {kind} node")
        here = f"{path}.{kind}"
        method = _NODE_TYPES.get(kind)
        if method is None:
            return self.function(kind, data[kind], here, depth)
        return getattr(self, method)(data, here, depth)

    def children(self, payload, path, depth, count=None):
        return [self.node(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(self.items(payload, path, count))]

    # python values
    def py_none(self, data, path, depth):
        if data["None"] is not None:
            self.fail(path, "must be null")
        return None

    def py_bool(self, data, path, depth):
        if not isinstance(data["bool"], bool):
            self.fail(path, "must be true or false")
        return data["bool"]

    def py_int(self, data, path, depth):
        return int(self.text(data["int"], path, _INTEGER, "decimal digits"))

    def py_float(self, data, path, depth):
        return float(self.text(data["float"], path, _FLOAT_TEXT, "a decimal number"))

    def py_complex(self, data, path, depth):
        real, imag = self.items(data["complex"], path, 2)
        return complex(float(self.text(real, path + "[0]", _FLOAT_TEXT, "a decimal number")),
                       float(self.text(imag, path + "[1]", _FLOAT_TEXT, "a decimal number")))

    def py_str(self, data, path, depth):
        return self.text(data["str"], path)

    def py_list(self, data, path, depth):
        return self.children(data["list"], path, depth)

    def py_tuple(self, data, path, depth):
        return tuple(self.children(data["tuple"], path, depth))

    def py_dict(self, data, path, depth):
        out = {}
        for i, pair in enumerate(self.items(data["dict"], path)):
            key, value = self.children(pair, f"{path}[{i}]", depth, 2)
            try:
                out[key] = value
            except TypeError:
                self.fail(f"{path}[{i}]", f"a key of type {type(key).__name__} cannot be a dict key")
        return out

    def ndarray(self, data, path, depth):
        import numpy as np

        spec = data["ndarray"]
        if not isinstance(spec, dict) or set(spec) != {"dtype", "shape", "data"}:
            self.fail(path, "expected {dtype, shape, data}")
        dtype = spec["dtype"]
        if dtype not in _DTYPES:
            self.fail(path, f"dtype {str(dtype)[:20]!r} is not a number type")
        shape = spec["shape"]
        if (not isinstance(shape, list) or len(shape) > 8
                or not all(type(n) is int and 0 <= n <= self.limits.array for n in shape)):
            self.fail(path, "shape must be a list of at most 8 non-negative integers")
        size = math.prod(shape)
        flat = spec["data"]
        if size > self.limits.array:
            self.fail(path, f"{size} elements (limit {self.limits.array})")
        if not isinstance(flat, list) or len(flat) != size:
            self.fail(path, f"data must be a list of {size} elements")
        self.nodes += size
        if self.nodes > self.limits.nodes:
            self.fail(path, f"more than {self.limits.nodes} nodes")
        if dtype == "bool":
            if not all(isinstance(v, bool) for v in flat):
                self.fail(path, "a bool array holds true/false only")
            values = flat
        elif dtype.startswith("complex"):
            values = []
            for i, v in enumerate(flat):
                if not (isinstance(v, list) and len(v) == 2 and all(isinstance(t, str) and _FLOAT_TEXT.match(t)
                                                                    for t in v)):
                    self.fail(f"{path}.data[{i}]", "a complex element is a pair of decimal strings")
                values.append(complex(float(v[0]), float(v[1])))
        elif dtype.startswith("float"):
            values = []
            for i, v in enumerate(flat):
                if not (isinstance(v, str) and len(v) < 40 and _FLOAT_TEXT.match(v)):
                    self.fail(f"{path}.data[{i}]", "a float element is a decimal string")
                values.append(float(v))
        else:
            values = []
            for i, v in enumerate(flat):
                if not (isinstance(v, str) and len(v) < 24 and _INTEGER.match(v)):
                    self.fail(f"{path}.data[{i}]", "an integer element is a string of digits")
                values.append(int(v))
        try:
            return np.array(values, dtype=dtype).reshape(shape)
        except (OverflowError, ValueError) as error:
            self.fail(path, f"elements do not fit {dtype} ({error})")

    def npscalar(self, data, path, depth):
        import numpy as np

        dtype = data["npscalar"]
        if dtype not in _DTYPES:
            self.fail(path, f"dtype {str(dtype)[:20]!r} is not a number type")
        if "value" not in data:
            self.fail(path, "missing value")
        value = self.node(data["value"], path + ".value", depth + 1)
        if type(value) not in (bool, int, float, complex):
            self.fail(path, "the value of a numpy scalar is a number")
        try:
            return np.dtype(dtype).type(value)
        except (OverflowError, ValueError, TypeError) as error:
            self.fail(path, f"the value does not fit {dtype} ({error})")

    # sympy
    def s_symbol(self, data, path, depth):
        sp = _tables()[0]
        name = self.name(data["Symbol"], path)
        assumptions = data.get("assumptions", {})
        if not isinstance(assumptions, dict):
            self.fail(path, "assumptions must be an object")
        for key, value in assumptions.items():
            if key not in self.assumptions or not isinstance(value, bool):
                self.fail(path, f"unknown assumption {str(key)[:30]!r}={value!r}")
        try:
            return sp.Symbol(name, **assumptions)
        except Exception as error:  # noqa: BLE001 - inconsistent assumptions
            self.fail(path, f"inconsistent assumptions ({type(error).__name__})")

    def s_integer(self, data, path, depth):
        return _tables()[0].Integer(int(self.text(data["Integer"], path, _INTEGER, "decimal digits")))

    def s_rational(self, data, path, depth):
        p, q = self.items(data["Rational"], path, 2)
        p = int(self.text(p, path + "[0]", _INTEGER, "decimal digits"))
        q = int(self.text(q, path + "[1]", _INTEGER, "decimal digits"))
        if q == 0:
            self.fail(path, "a zero denominator")
        return _tables()[0].Rational(p, q)

    def s_float(self, data, path, depth):
        sp = _tables()[0]
        digits = self.text(data["Float"], path, _DECIMAL, "a finite decimal number")
        prec = data.get("prec", 53)
        if type(prec) is not int or not 1 <= prec <= 4000:
            self.fail(path, "prec must be an integer in 1..4000 (bits)")
        return sp.Float(digits, precision=prec)

    def s_constant(self, data, path, depth):
        constants = _tables()[2]
        name = data["Constant"]
        if not isinstance(name, str) or name not in constants:
            self.fail(path, f"unknown constant {str(name)[:40]!r}")
        return constants[name]

    def s_tuple(self, data, path, depth):
        return _tables()[0].Tuple(*self.children(data["Tuple"], path, depth))

    def s_matrix(self, data, path, depth):
        sp = _tables()[0]
        rows = self.items(data["Matrix"], path)
        shape = data.get("shape")
        if (not isinstance(shape, list) or len(shape) != 2
                or not all(type(n) is int and 0 <= n <= self.limits.array for n in shape)):
            self.fail(path, "shape must be [rows, columns]")
        if shape[0] * shape[1] > self.limits.array:
            self.fail(path, f"{shape[0]}x{shape[1]} entries (limit {self.limits.array})")
        if len(rows) != shape[0] or any(not isinstance(r, list) or len(r) != shape[1] for r in rows):
            self.fail(path, f"entries do not form a {shape[0]}x{shape[1]} matrix")
        entries = [[self.node(e, f"{path}[{i}][{j}]", depth + 1) for j, e in enumerate(r)] for i, r in enumerate(rows)]
        for i, row in enumerate(entries):
            for j, e in enumerate(row):
                if not isinstance(e, sp.Expr):
                    self.fail(f"{path}[{i}][{j}]", "a matrix entry must be a sympy expression")
        if data.get("immutable") not in (None, True):
            self.fail(path, "immutable must be true when given")
        cls = sp.ImmutableMatrix if data.get("immutable") else sp.Matrix
        return cls(shape[0], shape[1], [e for row in entries for e in row])

    def s_derivative(self, data, path, depth):
        sp = _tables()[0]
        payload = self.items(data["Derivative"], path)
        if len(payload) < 2:
            self.fail(path, "a derivative needs an expression and at least one variable")
        expr = self.node(payload[0], path + "[0]", depth + 1)
        variables = []
        for i, pair in enumerate(payload[1:], start=1):
            variable, count = self.children(pair, f"{path}[{i}]", depth, 2)
            if not isinstance(variable, sp.Symbol) or not isinstance(count, sp.Integer) or not 0 < count <= 10:
                self.fail(f"{path}[{i}]", "a derivative variable is [Symbol, Integer 1..10]")
            variables.append((variable, int(count)))
        self.expression(expr, path + "[0]")
        return sp.Derivative(expr, *variables)

    def s_piecewise(self, data, path, depth):
        sp = _tables()[0]
        pairs = []
        for i, pair in enumerate(self.items(data["Piecewise"], path)):
            expr, condition = self.children(pair, f"{path}[{i}]", depth, 2)
            self.expression(expr, f"{path}[{i}][0]")
            if not isinstance(condition, sp.logic.boolalg.Boolean):
                self.fail(f"{path}[{i}][1]", "a Piecewise condition must be a relation or a boolean")
            pairs.append((expr, condition))
        if not pairs:
            self.fail(path, "an empty Piecewise")
        return sp.Piecewise(*pairs)

    def s_function(self, data, path, depth):
        sp = _tables()[0]
        name = self.name(data["Function"], path)
        if name in _tables()[1] or name in _tables()[2] or hasattr(sp, name):
            self.fail(path, f"an undefined function may not be called {name!r} (a sympy name)")
        args = self.children(data.get("args", []), path + ".args", depth)
        for i, a in enumerate(args):
            self.expression(a, f"{path}.args[{i}]")
        if not args:
            self.fail(path, "an undefined function needs arguments")
        return sp.Function(name)(*args)

    def expression(self, value, path):
        sp = _tables()[0]
        if not isinstance(value, sp.Basic):
            self.fail(path, f"expected a sympy object, got {type(value).__name__}")

    def function(self, name, payload, path, depth):
        sp, functions, _ = _tables()
        args = self.children(payload, path, depth)
        for i, a in enumerate(args):
            self.expression(a, f"{path}[{i}]")
        if name == "Pow":
            if len(args) != 2:
                self.fail(path, "Pow takes two arguments")
            base, exponent = args
            if isinstance(base, sp.Rational) and isinstance(exponent, sp.Integer) and base not in (0, 1, -1):
                digits = abs(int(exponent)) * max(math.log10(max(abs(base.p), abs(base.q), 2)), 1e-3)
                if digits > self.limits.power_digits:
                    self.fail(path, f"a power with about {digits:.0f} digits (limit {self.limits.power_digits})")
        try:
            return functions[name](*args)
        except RecordError:
            raise
        except Exception as error:  # noqa: BLE001 - e.g. a wrong argument count
            self.fail(path, f"{name} of these arguments fails ({type(error).__name__}: {str(error)[:80]})")


_NODE_TYPES = {
    "None": "py_none", "bool": "py_bool", "int": "py_int", "float": "py_float", "complex": "py_complex",
    "str": "py_str", "list": "py_list", "tuple": "py_tuple", "dict": "py_dict", "ndarray": "ndarray",
    "npscalar": "npscalar", "Symbol": "s_symbol", "Integer": "s_integer", "Rational": "s_rational",
    "Float": "s_float", "Constant": "s_constant", "Tuple": "s_tuple", "Matrix": "s_matrix",
    "Derivative": "s_derivative", "Piecewise": "s_piecewise", "Function": "s_function",
}
_EXTRA_FIELDS = {"Symbol": ("assumptions",), "Float": ("prec",), "Matrix": ("shape", "immutable"),
                 "npscalar": ("value",), "Function": ("args",)}


def decode(data, limits=LIMITS, path="value"):
    """The value of a record-format tree, rebuilt by the whitelist (see the module's docstring).

    Raises
    ------
    RecordError
        For anything outside the format or its limits; the message names the node's path.
    """
    decoder = _Decoder(limits)
    try:
        return decoder.node(data, path, 0)
    except RecursionError:
        raise RecordError(f"{path}: nested too deeply") from None


# -- the library calls an answer record carries (the anti-copy rule) -----------------------
#: Most course cells (test and recorder cells) a record may name.
MAX_COURSE_CELLS = 1000
_ANSWER_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,99}\Z")

LibraryCalls = namedtuple("LibraryCalls", "calls truncated test_cells answer_cells")
LibraryCalls.__doc__ = """The calls a record carries: ``[(name, cell, line)]``, whether the kernel stopped
recording (too many), the test cells (the course's own calls) and ``{cell: answer}`` of the recorder cells."""


def _cell(value, path):
    if type(value) is not int or not 0 <= value < 2**31:
        raise RecordError(f"{path}: expected a cell number (an integer >= 0)")
    return value


def library_calls_of(record):
    """The library calls of an answer record (hostile data), strictly parsed; None if the kernel recorded none.

    ``library_calls`` is ``[[qualified name, cell, line], ...]`` (bounded, names dotted identifiers
    under ``butterfly_edu``, cell and line integers >= 0); ``None`` or absent means the kernel did not
    record (the extension was not loaded), which is not "called nothing".

    Examples
    --------
    >>> library_calls_of({"library_calls": [["butterfly_edu.planning.plan_orbit", 4, 2]],
    ...                   "library_calls_truncated": False, "test_cells": [5], "answer_cells": [[6, "gains"]]})
    LibraryCalls(calls=[('butterfly_edu.planning.plan_orbit', 4, 2)], truncated=False, test_cells={5}, answer_cells={6: 'gains'})
    >>> library_calls_of({"library_calls": [["os.system", 4, 2]]})
    Traceback (most recent call last):
    ...
    butterfly_grading.records.RecordError: library_calls[0]: expected [name, cell, line]
    >>> library_calls_of({"kind": "value"}) is None
    True
    """
    from .library_calls import CallRecordError, calls_from_record

    data = record.get("library_calls")
    if data is None:
        return None
    try:
        calls = calls_from_record(data)
    except CallRecordError as error:
        raise RecordError(str(error)) from None
    truncated = record.get("library_calls_truncated", False)
    if type(truncated) is not bool:
        raise RecordError("library_calls_truncated: expected true or false")
    tests, answers = record.get("test_cells", []), record.get("answer_cells", [])
    if not isinstance(tests, list) or len(tests) > MAX_COURSE_CELLS:
        raise RecordError(f"test_cells: expected a list of at most {MAX_COURSE_CELLS} cell numbers")
    if not isinstance(answers, list) or len(answers) > MAX_COURSE_CELLS:
        raise RecordError(f"answer_cells: expected a list of at most {MAX_COURSE_CELLS} [cell, answer]")
    test_cells = {_cell(v, f"test_cells[{i}]") for i, v in enumerate(tests)}
    answer_cells = {}
    for i, entry in enumerate(answers):
        if not (isinstance(entry, list) and len(entry) == 2 and isinstance(entry[1], str)
                and _ANSWER_NAME.match(entry[1])):
            raise RecordError(f"answer_cells[{i}]: expected [cell, answer name]")
        answer_cells[_cell(entry[0], f"answer_cells[{i}][0]")] = entry[1]
    return LibraryCalls(calls, truncated, test_cells, answer_cells)
