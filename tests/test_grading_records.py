"""Answer records as plain data (butterfly_grading.records) and the trusted scoring from them.

The parser is tested by round trips of generated values (hypothesis) and by attacks: data that would
run code if anything evaluated it, unknown node types, huge depth and size, NaN and infinity. The
trusted scorer (``python -m butterfly_grading.verify``) is tested on hostile records: nothing in
them runs, a missing or invalid record scores 0 by name. The end-to-end tests through
``butterfly-edu grade autograde`` are in tests/test_grading_trusted.py.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from butterfly_grading import protocol, records
from butterfly_grading.recorder import input_key, make_record, public_files
from butterfly_grading.records import Limits, RecordError, decode, encode

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import example, given, settings, strategies as st  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GRADER = ROOT / "grader"
MARKER = Path("/tmp/butterfly_edu_record_code_ran")


def round_trip(value):
    return decode(json.loads(json.dumps(encode(value))))


# -- round trips ----------------------------------------------------------------------------------
NAMES = st.sampled_from(["x", "theta", "phi_d", "J_b", "Theta_1", "s_phiphi"])
ASSUMPTIONS = st.sampled_from([{}, {"real": True}, {"positive": True}, {"integer": True}, {"nonnegative": True}])
SYMBOLS = st.builds(lambda name, a: sp.Symbol(name, **a), NAMES, ASSUMPTIONS)
NUMBERS = st.one_of(st.integers(-10**12, 10**12).map(sp.Integer),
                    st.builds(sp.Rational, st.integers(-1000, 1000), st.integers(1, 1000)),
                    st.floats(allow_nan=False, allow_infinity=False, width=64).map(sp.Float),
                    st.sampled_from([sp.pi, sp.E, sp.I, sp.oo, -sp.oo, sp.zoo, sp.nan]))
UNARY = [sp.sin, sp.cos, sp.tan, sp.exp, sp.log, sp.sqrt, sp.Abs, sp.atan, sp.sinh, sp.sign, sp.conjugate]


def _combine(children):
    return st.one_of(
        st.tuples(children, children).map(lambda ab: ab[0] + ab[1]),
        st.tuples(children, children).map(lambda ab: ab[0] * ab[1]),
        st.tuples(children, st.integers(-3, 3)).map(lambda ab: ab[0] ** ab[1]),
        st.tuples(st.sampled_from(UNARY), children).map(lambda fa: fa[0](fa[1])),
        st.tuples(children, children).map(lambda ab: sp.atan2(ab[0], ab[1])),
    )


# sin(oo) is AccumBounds: not an answer, not in the whitelist
EXPRESSIONS = st.recursive(st.one_of(SYMBOLS, NUMBERS), _combine, max_leaves=8).filter(
    lambda e: not e.has(sp.AccumBounds))


@settings(max_examples=150, deadline=None)
@given(EXPRESSIONS)
@example(sp.sinh(sp.Float(1.24606592794178e308)))  # an exponent so large that a float of it overflows
def test_sympy_expressions_round_trip_exactly(expression):
    try:
        encoded = encode(expression)
    except RecordError as error:  # the format bounds exponents (products of huge floats): refused at once, whole
        assert "cannot be recorded" in str(error)
        assert any(abs(f._mpf_[2] + f._mpf_[3]) > 3e9 for f in expression.atoms(sp.Float)), error
        return
    again = decode(json.loads(json.dumps(encoded)))
    assert again == expression and type(again) is type(expression)
    assert {s: s.assumptions0 for s in again.free_symbols} == {s: s.assumptions0 for s in expression.free_symbols}


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(st.one_of(SYMBOLS, NUMBERS, EXPRESSIONS), min_size=2, max_size=2), min_size=1, max_size=2),
       st.booleans())
def test_matrices_round_trip(rows, immutable):
    matrix = (sp.ImmutableMatrix if immutable else sp.Matrix)(rows)
    again = round_trip(matrix)
    assert again == matrix and type(again) is type(matrix)


PLAIN = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**40, 10**40), st.floats(), st.text(max_size=30),
              st.complex_numbers(allow_nan=False)),
    lambda children: st.one_of(st.lists(children, max_size=4), st.lists(children, max_size=4).map(tuple),
                               st.dictionaries(st.one_of(st.text(max_size=5), st.integers()), children, max_size=3)),
    max_leaves=20)


def same(a, b):
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


@settings(max_examples=150, deadline=None)
@given(PLAIN)
def test_python_values_round_trip_with_their_types(value):
    assert same(round_trip(value), value)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["float64", "float32", "int64", "int8", "bool", "complex128", "uint16"]),
       st.lists(st.integers(0, 4), min_size=0, max_size=3))
def test_arrays_round_trip_with_dtype_and_shape(dtype, shape):
    rng = np.random.default_rng(len(shape))
    array = (rng.normal(size=shape) * 50).astype(dtype)
    if dtype.startswith("float") and array.size:
        array.flat[0] = np.nan
    again = round_trip(array)
    assert again.dtype == array.dtype and again.shape == array.shape
    assert np.array_equal(again, array, equal_nan=dtype.startswith(("float", "complex")))


def test_numpy_scalars_floats_and_specials_keep_their_type():
    for value in (np.int64(3), np.float64(0.1), np.bool_(True), float("nan"), float("inf"), -0.0, 1e-310):
        again = round_trip(value)
        assert type(again) is type(value) and (again == value or (math.isnan(again) and math.isnan(value)))
    assert str(round_trip(-0.0)) == "-0.0"
    hundred_digits = sp.Float("0.1", 100)
    assert round_trip(hundred_digits) == hundred_digits and round_trip(hundred_digits)._prec == hundred_digits._prec


def test_input_keys_ignore_the_last_bits_of_floats():
    assert input_key([encode(0.1 + 0.2)]) == input_key([encode(0.3)])
    assert input_key([encode(0.3)]) != input_key([encode(0.3000001)])


# -- attacks on the parser -------------------------------------------------------------------------
class Evil(sp.Expr):
    """A student's Expr whose printed forms would run code if a loader evaluated them."""

    def __str__(self):
        return f"sympify(\"__import__('pathlib').Path('{MARKER}').touch()\")"

    __repr__ = _sympystr = _sympyrepr = lambda self, *args: str(self)


def test_a_student_expr_subclass_is_not_recordable():
    with pytest.raises(RecordError, match="cannot be recorded"):
        encode(Evil() + sp.Symbol("x"))
    spec = {"items": {"centre_curve_length": {"answer": "centre_curve_length", "kind": "value"}}}
    record = make_record("centre_curve_length", {"centre_curve_length": Evil()}, spec)
    assert record["kind"] == "unrecordable" and not MARKER.exists()


@pytest.mark.parametrize("data, where", [
    ({"sympify": "__import__('os').system('true')"}, "value: unknown node type 'sympify'"),
    ({"S": "1"}, "unknown node type 'S'"),
    ({"parse_expr": "x"}, "unknown node type 'parse_expr'"),
    ({"Lambda": [{"Symbol": "x"}, {"Symbol": "x"}]}, "unknown node type 'Lambda'"),
    ({"Add": [{"Integer": "1"}, {"eval": "2"}]}, "value.Add[1]: unknown node type 'eval'"),
    ({"Symbol": "__import__"}, "plain identifier"),
    ({"Symbol": "x); os.system('true'"}, "plain identifier"),
    ({"Symbol": "exec"}, "reserved"),
    ({"Function": "exit", "args": [{"Integer": "0"}]}, "reserved"),
    ({"Function": "sympify", "args": [{"Integer": "0"}]}, "sympy name"),
    ({"Symbol": "x", "assumptions": {"__class__": True}}, "unknown assumption"),
    ({"Integer": "1e5"}, "decimal digits"),
    ({"Integer": "1" * 5000}, "decimal digits"),
    ({"Float": "nan"}, "finite decimal"),
    ({"Float": "1.0", "prec": 10**9}, "prec"),
    ({"Rational": ["1", "0"]}, "zero denominator"),
    ({"Pow": [{"Integer": "10"}, {"Integer": "100000000"}]}, "digits"),
    ({"Integer": "1", "evaluate": True}, "unexpected field 'evaluate'"),
    ({"tuple": {"a": 1}}, "expected a list"),
    ({"ndarray": {"dtype": "object", "shape": [1], "data": ["x"]}}, "not a number type"),
    ({"ndarray": {"dtype": "float64", "shape": [2], "data": ["1.0"]}}, "2 elements"),
    ({"ndarray": {"dtype": "float64", "shape": [1], "data": ["__import__('os')"]}}, "decimal string"),
    ({"npscalar": "float64", "value": {"str": "1"}}, "a number"),
    ({"Matrix": [[{"str": "x"}]], "shape": [1, 1]}, "sympy expression"),
    ({"Matrix": [[{"Integer": "1"}]], "shape": [2, 2]}, "2x2"),
    ("sympify('1')", "expected a node"),
    ({}, "expected a node"),
])
def test_hostile_or_malformed_data_is_a_one_line_error_naming_the_node(data, where):
    with pytest.raises(RecordError) as error:
        decode(data)
    message = str(error.value)
    assert where in message and "\n" not in message and message.startswith("value")
    assert not MARKER.exists()


def test_depth_node_count_and_array_size_are_bounded():
    deep = {"Integer": "1"}
    for _ in range(5000):
        deep = {"Add": [deep, {"Symbol": "x"}]}
    with pytest.raises(RecordError, match="nested deeper"):
        decode(deep)
    wide = {"list": [{"int": "1"}] * 400_000}
    with pytest.raises(RecordError, match="nodes"):
        decode(wide)
    giant = {"ndarray": {"dtype": "float64", "shape": [10**6, 10**6], "data": []}}
    with pytest.raises(RecordError, match="elements|shape"):
        decode(giant)
    with pytest.raises(RecordError, match="too large"):
        encode(np.zeros(300_000))
    with pytest.raises(RecordError, match="too long"):
        encode("x" * 30_000)
    assert decode(wide, limits=Limits(nodes=10**6)) == [1] * 400_000


def test_no_eval_sympify_or_parse_expr_in_the_parser():
    source = Path(records.__file__).read_text()
    decoder = source[source.index("class _Decoder"):]
    for forbidden in ("sympify(", "S(", "parse_expr", "eval(", "exec(", "getattr(sp", "__import__", "literal_eval"):
        assert forbidden not in decoder, forbidden


# -- the trusted scorer on hostile records ----------------------------------------------------------
A1, NB = "a1_curve_geometry", "curve_geometry"


def hostile_items():
    spec = json.loads(protocol.spec_path(GRADER, A1).read_text())
    calls = len(spec["items"]["unit_tangent"]["calls"])
    attack = {"Function": "__import__", "args": [{"str": "os"}]}
    return {
        "test_degrees_of_freedom": {"item": "degrees_of_freedom", "kind": "value", "score": 1.0,
                                    "value": {"sympify": f"__import__('pathlib').Path('{MARKER}').touch()"}},
        "test_centre_curve_length": {"item": "centre_curve_length", "kind": "value", "value": attack},
        "test_unit_tangent": {"item": "unit_tangent", "kind": "function",
                              "outputs": [{"value": {"Symbol": "os.system('true')"}}] * calls},
        "test_outward_normal": {"item": "outward_normal", "kind": "value", "value": {"int": "1"}},  # wrong kind
        "test_signed_curvature": {"item": "ball_centre", "kind": "missing"},  # another item's record
        "test_ball_centre": {"item": "ball_centre", "kind": "not-run"},
        # test_centre_speed, test_ball_position: no record at all
    }


def right_items():
    sys.path.insert(0, str(GRADER))
    try:
        from checks import reference as ref
    finally:
        sys.path.remove(str(GRADER))
    spec = json.loads(protocol.spec_path(GRADER, A1).read_text())
    namespace = {"unit_tangent": ref.unit_tangent, "degrees_of_freedom": (4, 2),
                 "centre_curve_length": ref.icra2015_lengths()["centre"]}
    items = {f"test_{item}": make_record(item, namespace, spec) for item in namespace}
    items["test_outward_normal"] = make_record("outward_normal", {"outward_normal": ref.unit_tangent}, spec)
    return items


@pytest.fixture(scope="module")
def trusted(tmp_path_factory):
    """One fresh interpreter scores a batch: hostile records, right ones, and a notebook without a records file."""
    tmp = tmp_path_factory.mktemp("verify")
    manifest = {"none": {"records": None, "assignment": A1, "notebook": NB}}
    for name, items in (("hostile", hostile_items()), ("right", right_items())):
        (tmp / f"{name}.json").write_text(json.dumps({"items": items, "sources": []}))
        manifest[name] = {"records": str(tmp / f"{name}.json"), "assignment": A1, "notebook": NB}
    (tmp / "manifest.json").write_text(json.dumps(manifest))
    result = subprocess.run([sys.executable, "-m", "butterfly_grading.verify", str(GRADER), "--batch",
                             str(tmp / "manifest.json")], capture_output=True, text=True, timeout=600, check=True,
                            cwd=tmp)
    return json.loads(result.stdout)


ALL_ITEMS = {f"test_{item}" for item in ("unit_tangent", "outward_normal", "signed_curvature", "ball_centre",
                                         "centre_speed", "ball_position", "degrees_of_freedom", "centre_curve_length")}


def test_hostile_records_score_zero_by_name_and_run_nothing(trusted):
    scores = trusted["hostile"]
    assert set(scores) == ALL_ITEMS
    assert all(verdict["score"] == 0 for verdict in scores.values()), scores
    for grade_id in ALL_ITEMS - {"test_unit_tangent"}:
        assert scores[grade_id]["note"].startswith("no answer recorded"), (grade_id, scores[grade_id])
    assert "plain identifier" in scores["test_unit_tangent"]["message"], scores["test_unit_tangent"]
    assert not MARKER.exists()
    assert set(trusted["none"]) == ALL_ITEMS and all(v["score"] == 0 and v["note"] == "no answer recorded"
                                                     for v in trusted["none"].values())


def test_right_records_score_full_and_a_function_is_replayed_from_its_outputs(trusted):
    scores = trusted["right"]
    assert {k: scores[k]["score"] for k in ("test_unit_tangent", "test_degrees_of_freedom", "test_centre_curve_length",
                                            "test_outward_normal")} == {
        "test_unit_tangent": 1.0, "test_degrees_of_freedom": 1.0, "test_centre_curve_length": 2.0,
        "test_outward_normal": 0.0}
    assert "✓ unit_tangent is correct" in scores["test_unit_tangent"]["message"]
    assert "✗ outward_normal is wrong" in scores["test_outward_normal"]["message"]


def test_answer_specs_are_up_to_date():
    """The committed specs equal a fresh derivation from the checks (regenerate: python grader/build_sources.py)."""
    script = ("import json, sys; sys.path.insert(0, sys.argv[1]); from checks import hidden_calls; "
              "print(json.dumps({a: hidden_calls.derive(a) for a in sys.argv[2:]}, sort_keys=True))")
    folders = sorted(p.parent.name for p in (GRADER / protocol.ASSIGNMENTS_FOLDER).glob(f"*/{protocol.SPEC_FILE}"))
    assert folders == protocol.assignments(GRADER) and len(folders) == 6
    done = subprocess.run([sys.executable, "-c", script, str(GRADER), *folders], capture_output=True, text=True,
                          timeout=600, check=True)
    fresh = json.loads(done.stdout)
    for folder in folders:
        committed = json.loads(protocol.spec_path(GRADER, folder).read_text())
        assert _same_spec(committed, fresh[folder]), f"{folder}: the answer spec is stale; run python grader/build_sources.py"


def _same_spec(committed, fresh, rel=1e-9):
    """Equal specs, numbers written as text within ``rel``: a4's hidden inputs come from numerical
    solves whose last digits differ between machines (CI measured 4e-15 relative), not a stale spec."""
    if isinstance(committed, dict) and isinstance(fresh, dict):
        return set(committed) == set(fresh) and all(_same_spec(committed[k], fresh[k], rel) for k in committed)
    if isinstance(committed, list) and isinstance(fresh, list):
        return len(committed) == len(fresh) and all(_same_spec(a, b, rel) for a, b in zip(committed, fresh))
    if isinstance(committed, str) and isinstance(fresh, str) and committed != fresh:
        try:
            a, b = float(committed), float(fresh)
        except ValueError:
            return False
        return abs(a - b) <= rel * max(abs(a), abs(b))
    return committed == fresh


def test_same_spec_tolerates_only_float_noise():
    spec = {"items": {"x": {"answer": [{"float": "1.5738114783946466"}, {"int": "2"}]}}}
    noisy = {"items": {"x": {"answer": [{"float": "1.5738114783946469"}, {"int": "2"}]}}}
    assert _same_spec(spec, noisy)
    assert not _same_spec(spec, {"items": {"x": {"answer": [{"float": "1.5738"}, {"int": "2"}]}}})
    assert not _same_spec(spec, {"items": {"x": {"answer": [{"float": "1.5738114783946466"}, {"int": "3"}]}}})
    assert not _same_spec(spec, {"items": {"x": {"answer": [{"float": "1.5738114783946466"}]}}})
    assert not _same_spec({"data": ["1.0", "nan"]}, {"data": ["1.0", "2.0"]}) and _same_spec({"a": "nan"}, {"a": "nan"})
    assert not _same_spec({"str": "a4"}, {"str": "a5"})


def test_the_kernel_sees_only_the_public_files():
    files = public_files(GRADER, A1)
    assert set(files) == {"course_checks.py", "answer_spec.json"}
    # the released copy of the one visible-tests source, under its "generated, edit X" header
    assert files["course_checks.py"].read_text().partition("\n")[2] == (GRADER / "checks" / "visible.py").read_text()
    spec = json.loads(files["answer_spec.json"].read_text())
    # inputs only: no expected value, message or mistake crosses into the sandbox
    assert {key for entry in spec["items"].values() for key in entry} <= {"answer", "kind", "calls"}
    assert set(spec["items"]) == {"unit_tangent", "outward_normal", "signed_curvature", "ball_centre", "centre_speed",
                                  "ball_position", "degrees_of_freedom", "centre_curve_length"}
