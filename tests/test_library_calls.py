"""The anti-copy rule judged on calls (``butterfly_grading/library_calls.py``), with a real kernel.

Two notebooks run through nbclient in an ipykernel that loads the recorder as an IPython
extension, as the grading kernel will (``--IPKernelApp.extensions=butterfly_grading.library_calls``):

* an *honest* notebook whose comments, strings and own names mention the library (a sweep named
  ``periodic_riccati``, a ``Y_lookup``, "not with plan_orbit", lecture 06's import lines, a function
  of its own called ``alpha_beta_gamma``) and that calls nothing that computes a graded quantity;
* a *copy* notebook with each way of calling the library's ``alpha_beta_gamma``: an alias import,
  ``be.X``, a method of an instance, ``getattr``, a helper defined in an earlier cell,
  ``map``/``functools.partial``, a method handed to scipy's ``quad``, plus a planning call whose thousands of library-internal calls
  must not be recorded.

The expected records (name, cell, line) are written here by hand from the cells' text. The
derived forbidden sets are checked against a set read off the library's source by hand, and the
static call graph against what really runs (``sys.setprofile`` over library entry points).
Run: ``.venv/bin/pytest -q -s tests/test_library_calls.py`` (``-s`` prints the derived sets).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from butterfly_grading.library_calls import (CallRecordError, Finding, call_graph, calls_from_record, forbidden_set,
                                             judge, public_names, reaching_path)

pytestmark = pytest.mark.notebook

ROOT = Path(__file__).resolve().parents[1]
ALPHA = "butterfly_edu.reduced.alpha_beta_gamma"
RICCATI = "butterfly_edu.stabilization.periodic_riccati"
MARGINS = "butterfly_edu.planning.orbit_margins"
DUMP = ("import json\nfrom butterfly_grading import library_calls\n"
        "print(json.dumps({'active': library_calls.active_recorder() is not None, "
        "'calls': library_calls.recorded_calls(), 'snapshot': library_calls.snapshot()}))")

HONEST = [
    # lecture 06's two import lines, nothing called
    "import butterfly_edu as be\nfrom butterfly_edu.stabilization import periodic_riccati, OrbitalStabilizer",
    "# not with plan_orbit: alpha is derived by hand, unlike butterfly_edu.reduced.alpha_beta_gamma\n"
    "import numpy as np\n"
    "def periodic_riccati(P, gain):\n"
    "    '''My own sweep of the periodic Riccati equation (not be.stabilization.periodic_riccati).'''\n"
    "    return P * (1.0 - gain)",
    "Y_lookup = {'plan_orbit': 1, 'alpha_beta_gamma': 2, 'OrbitalStabilizer.design': 3}\n"
    "text = 'gains = periodic_lqr_gains(lin)[0]'\n"
    "result = periodic_riccati(3.0, 0.5)",
    "def alpha_beta_gamma(phi):  # the same name as the library's function, my own formula\n"
    "    return np.sin(phi), 0.0, 1.0\n"
    "alpha = alpha_beta_gamma(0.3)[0]",
    # library calls that compute no graded quantity of these targets
    "robot = be.ButterflyRobot()\npoint = robot.curve.at_phi(0.3)",
    # a4's way: the recorder hands the student's function an alpha(phi) that the library computes
    "from butterfly_grading.recorder import rebuild_input\n"
    "alpha_of = rebuild_input(json.loads(HIDDEN_INPUT))\n"
    "def my_alpha_zeros(alpha):\n"
    "    return [p for p in np.linspace(0.0, 3.0, 7) if alpha(p) == 0.0]\n"
    "zeros = my_alpha_zeros(alpha_of)",
    DUMP,
]
#: A hidden input as a4's answer spec describes one (the recorder builds the function with the library).
HIDDEN_INPUT = {"callable": "reduced_coefficient", "data": {"index": 0, "case": {
    "family": "nearly_level", "parameters": [0.03], "robot": None}}}
#: cell 1 holds the hidden input's description, so HONEST[i] runs as cell i + 2
HONEST_CALLS = {("butterfly_edu.robot.ButterflyRobot", 6, 1), ("butterfly_edu.geometry.BallCurve.at_phi", 6, 2)}

COPY = [
    "import functools\nimport butterfly_edu as be\nfrom butterfly_edu.reduced import alpha_beta_gamma as coefficients_of\n"
    "from butterfly_edu.planning import sinusoidal_constraint",
    "robot = be.ButterflyRobot()\nvhc = sinusoidal_constraint(0.1)",
    "values = coefficients_of(robot, vhc, 0.3)  # an alias import",
    "# the package's lazy export\nvalues = be.alpha_beta_gamma(robot, vhc, 0.4)",
    "values = robot.alpha_beta_gamma(vhc, 0.5)\nalpha = robot.reduced_dynamics(vhc).coefficients(0.5)[0]",
    "values = getattr(be, 'alpha_beta_gamma')(robot, vhc, 0.6)",
    "def my_alpha(phi):\n    '''Only a helper.'''\n    return be.reduced.alpha_beta_gamma(robot, vhc, phi)[0]",
    DUMP,  # cell 8: the helper is defined, nothing called yet
    "alpha = my_alpha(0.7)",
    "values = list(map(functools.partial(be.alpha_beta_gamma, robot, vhc), [0.1, 0.2]))",
    "diagonal = [robot.M((0.0, p))[0, 0] for p in (0.1, 0.2)]\nlater = lambda: robot.G((0.0, 0.3))\nlater()",
    "from butterfly_edu.planning import nearly_level_constraint, periodic_orbit\n"
    "orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.03), mean_speed=1.5)",
    # scipy's Python frames between the cell and the library
    "from scipy.integrate import quad\nmotion = be.ReducedDynamics(robot, vhc)\n"
    "area = quad(motion.phi_dd, 0.0, 1.0, args=(0.5,))[0]",
    # a reloaded module has new functions: they are wrapped again
    "import importlib\nimportlib.reload(be.reduced)\nvalues = be.reduced.alpha_beta_gamma(robot, vhc, 0.2)",
    DUMP,
]
#: (name, cell, line), read off the cells above: cell = execution count (code cells run in order from 1)
COPY_CALLS = {
    ("butterfly_edu.robot.ButterflyRobot", 2, 1),
    ("butterfly_edu.planning.sinusoidal_constraint", 2, 2),
    (ALPHA, 3, 1),
    (ALPHA, 4, 2),
    ("butterfly_edu.robot.ButterflyRobot.alpha_beta_gamma", 5, 1),
    ("butterfly_edu.robot.ButterflyRobot.reduced_dynamics", 5, 2),
    ("butterfly_edu.reduced.ReducedDynamics.coefficients", 5, 2),
    (ALPHA, 6, 1),
    (ALPHA, 7, 3),  # made by the helper's line when cell 9 called it
    (ALPHA, 10, 1),
    ("butterfly_edu.robot.ButterflyRobot.M", 11, 1),
    ("butterfly_edu.robot.ButterflyRobot.G", 11, 2),
    ("butterfly_edu.planning.nearly_level_constraint", 12, 2),
    ("butterfly_edu.planning.periodic_orbit", 12, 2),
    ("butterfly_edu.reduced.ReducedDynamics", 13, 2),
    ("butterfly_edu.reduced.ReducedDynamics.phi_dd", 13, 3),
    (ALPHA, 14, 3),
}


def run_notebook(cells, folder):
    """Execute ``cells`` in a recording kernel; return the JSON printed by each :data:`DUMP` cell."""
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager
    from nbclient import NotebookClient

    spec = folder / "kernels" / "recording"
    spec.mkdir(parents=True)
    spec.joinpath("kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}",
                 "--IPKernelApp.extensions=butterfly_grading.library_calls"],
        "display_name": "recording", "language": "python",
        "env": {"PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg", "OPENBLAS_NUM_THREADS": "1",
                "OMP_NUM_THREADS": "1"}}))
    notebook = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells])
    manager = KernelManager(kernel_name="recording", kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(spec.parent)]))
    NotebookClient(notebook, km=manager, timeout=180, resources={"metadata": {"path": str(folder)}}).execute()
    counts = [cell.execution_count for cell in notebook.cells]
    assert counts == list(range(1, len(cells) + 1)), counts
    dumps = []
    for cell in notebook.cells:
        if cell.source == DUMP:
            text = "".join(o.get("text", "") for o in cell.outputs if o.get("name") == "stdout")
            dumps.append(json.loads(text))
    return dumps


@pytest.fixture(scope="module")
def honest(tmp_path_factory):
    from butterfly_edu.parameters import preset

    node = json.loads(json.dumps(HIDDEN_INPUT))
    node["data"]["case"]["robot"] = preset("icra2015").to_dict()
    cells = [f"import json\nHIDDEN_INPUT = {json.dumps(json.dumps(node))}", *HONEST]
    return run_notebook(cells, tmp_path_factory.mktemp("honest"))


@pytest.fixture(scope="module")
def copy(tmp_path_factory):
    return run_notebook(COPY, tmp_path_factory.mktemp("copy"))


#: The course's cells at autograde: a test cell (marked by its first line, as RecordAnswers writes it) and a
#: recorder cell calling an answer that IS a library callable (a bound method) on a hidden input.
COURSE_CELLS = [
    "import butterfly_edu as be\nrobot = be.ButterflyRobot()",
    "__import__('butterfly_grading.library_calls', fromlist=['mark_test_cell']).mark_test_cell()\n"
    "point = robot.curve.at_phi(0.1)",
    "answer = robot.curve.at_phi  # no call yet",
    "from butterfly_grading import library_calls\nvalue = library_calls.call_answer(answer, (0.2,), globals(), 'answer')",
    DUMP,
]


@pytest.fixture(scope="module")
def course_cells(tmp_path_factory):
    return run_notebook(COURSE_CELLS, tmp_path_factory.mktemp("course_cells"))


def test_test_cells_and_answer_cells_are_named_by_their_execution_counts(course_cells):
    snapshot = course_cells[-1]["snapshot"]
    assert {tuple(e) for e in snapshot["library_calls"]} == {
        ("butterfly_edu.robot.ButterflyRobot", 1, 2), ("butterfly_edu.geometry.BallCurve.at_phi", 2, 2),
        ("butterfly_edu.geometry.BallCurve.at_phi", 4, 2)}
    assert snapshot["test_cells"] == [2] and snapshot["answer_cells"] == [[4, "answer"]]
    calls = [tuple(e) for e in snapshot["library_calls"]]
    finding = judge(calls, {"butterfly_edu.geometry.BallCurve.at_phi"}, set(snapshot["test_cells"]))
    assert finding == Finding("butterfly_edu.geometry.BallCurve.at_phi", 4, 2)
    assert "made by your answer answer when the grader called it" in finding.message({4: "answer"})


@pytest.fixture(scope="module")
def graph():
    return call_graph()


# -- the record ---------------------------------------------------------------------------
def test_the_record_is_plain_data_of_name_cell_line(copy):
    final = copy[-1]
    assert final["active"] is True
    calls = final["calls"]
    assert isinstance(calls, list) and calls
    for entry in calls:
        assert isinstance(entry, list) and len(entry) == 3
        assert type(entry[0]) is str and type(entry[1]) is int and type(entry[2]) is int
    assert json.loads(json.dumps(calls)) == calls
    assert calls_from_record(calls) == [tuple(entry) for entry in calls]
    assert final["snapshot"] == {"library_calls": calls, "library_calls_truncated": False, "test_cells": [],
                                 "answer_cells": []}


def test_a_kernel_that_does_not_record_is_not_a_kernel_whose_student_called_nothing():
    from butterfly_grading.library_calls import snapshot

    assert snapshot() == {"library_calls": None}  # this test process records nothing
    with pytest.raises(CallRecordError, match="did not record"):
        calls_from_record(snapshot()["library_calls"])


def test_every_copy_form_is_recorded_at_its_cell_and_line_and_nothing_else(copy):
    """Exactly the calls written in cells: none of the library's internal calls (periodic_orbit makes
    thousands: coefficients, BallCurve, the servo constraint), none of numpy's or sympy's."""
    recorded = {tuple(entry) for entry in copy[-1]["calls"]}
    assert recorded == COPY_CALLS


def test_a_helper_is_recorded_when_it_runs_not_when_it_is_defined(copy):
    before, after = ({tuple(e) for e in dump["calls"]} for dump in copy)
    assert (ALPHA, 7, 3) not in before
    assert (ALPHA, 7, 3) in after


def test_honest_code_is_recorded_only_where_it_calls_the_library(honest):
    assert honest[-1]["active"] is True
    assert {tuple(entry) for entry in honest[-1]["calls"]} == HONEST_CALLS


# -- the judgement --------------------------------------------------------------------------
def test_honest_code_has_no_finding_for_any_target(honest, graph):
    calls = calls_from_record(honest[-1]["calls"])
    for target in (ALPHA, RICCATI, MARGINS):
        assert judge(calls, forbidden_set([target], graph)) is None, target


@pytest.mark.parametrize("cell, name, line", [
    (3, ALPHA, 1),  # alias import
    (4, ALPHA, 2),  # be.X
    (5, "butterfly_edu.robot.ButterflyRobot.alpha_beta_gamma", 1),  # a method of an instance
    (6, ALPHA, 1),  # getattr
    (7, ALPHA, 3),  # through a helper of another cell
    (10, ALPHA, 1),  # map / functools.partial
    (12, "butterfly_edu.planning.periodic_orbit", 2),  # a planning call that computes alpha inside
    (13, "butterfly_edu.reduced.ReducedDynamics.phi_dd", 3),  # handed to scipy, which calls it
])
def test_each_copy_form_is_a_finding_naming_the_call_and_its_place(copy, graph, cell, name, line):
    calls = [entry for entry in calls_from_record(copy[-1]["calls"]) if entry[1] == cell]
    finding = judge(calls, forbidden_set([ALPHA], graph))
    assert finding == Finding(name, cell, line)
    message = finding.message()
    assert f"calls {name} (In [{cell}], line {line})" in message
    assert not any(word in message.lower() for word in ("copy", "cheat", "plagiar"))


def test_calls_that_compute_other_quantities_are_no_finding(copy, graph):
    """robot.M and robot.G (cell 11) do not compute alpha; the setup (cell 2) neither."""
    forbidden = forbidden_set([ALPHA], graph)
    calls = [e for e in calls_from_record(copy[-1]["calls"]) if e[1] in (2, 11)]
    assert calls and judge(calls, forbidden) is None


def test_the_course_cells_are_ignored(graph):
    calls = [(ALPHA, 4, 1)]
    assert judge(calls, forbidden_set([ALPHA], graph), ignore_cells={4}) is None
    assert judge(calls, forbidden_set([ALPHA], graph), ignore_cells={5}) == Finding(ALPHA, 4, 1)


@pytest.mark.parametrize("data", [
    "x", {"a": 1}, [["n", 1]], [["n", 1, 2, 3]], [["n", True, 1]], [["n", 1, 1.0]], [["n", "1", 1]],
    [[1, 1, 1]], [["", 1, 1]], [["n" * 201, 1, 1]], [["n", -1, 1]], [["n", 1, 2**31]], [("n", 1, 1)],
])
def test_recorded_calls_from_a_record_are_parsed_strictly(data):
    with pytest.raises(CallRecordError):
        calls_from_record(data)


def test_a_record_with_too_many_calls_is_refused():
    with pytest.raises(CallRecordError):
        calls_from_record([["n", 1, i] for i in range(11)], limit=10)


# -- the forbidden set, derived ---------------------------------------------------------------
def test_the_forbidden_set_of_the_riccati_sweep_is_what_the_source_shows(graph):
    """Read off the source by hand (grep): periodic_lqr_gains calls periodic_riccati
    (stabilization.py), OrbitalStabilizer.design calls periodic_lqr_gains, Solution.from_plan calls
    OrbitalStabilizer.design (solution.py), plan_cli.plan_main calls Solution.from_plan."""
    found = forbidden_set([RICCATI], graph)
    print(f"\nforbidden for {RICCATI}:\n  " + "\n  ".join(sorted(found)))
    assert found == {RICCATI, "butterfly_edu.stabilization.periodic_lqr_gains",
                     "butterfly_edu.stabilization.OrbitalStabilizer.design",
                     "butterfly_edu.solution.Solution.from_plan", "butterfly_edu.plan_cli.plan_main"}


def test_the_path_that_makes_a_name_forbidden(graph):
    """Solution.from_plan -> OrbitalStabilizer.design (solution.py) -> periodic_lqr_gains -> periodic_riccati."""
    assert reaching_path("butterfly_edu.solution.Solution.from_plan", [RICCATI], graph) == [
        "butterfly_edu.solution.Solution.from_plan", "butterfly_edu.stabilization.OrbitalStabilizer.design",
        "butterfly_edu.stabilization.periodic_lqr_gains", RICCATI]
    assert reaching_path("butterfly_edu.geometry.BallCurve.at_phi", [ALPHA], graph) is None


def test_the_forbidden_set_of_alpha_holds_its_entry_points_and_not_the_geometry(graph):
    found = forbidden_set([ALPHA], graph)
    print(f"\nforbidden for {ALPHA} (public):\n  " + "\n  ".join(public_names(found)))
    for name in ("butterfly_edu.reduced.ReducedDynamics.coefficients", "butterfly_edu.reduced.ReducedDynamics.phi_dd",
                 "butterfly_edu.reduced.ReducedDynamics.alpha_zeros", "butterfly_edu.reduced.ReducedDynamics.integrate",
                 "butterfly_edu.reduced.ReducedDynamics.integral_of_motion",
                 "butterfly_edu.robot.ButterflyRobot.alpha_beta_gamma", "butterfly_edu.planning.periodic_orbit",
                 "butterfly_edu.planning.plan_orbit", "butterfly_edu.stabilization.transverse_linearization",
                 "butterfly_edu.stabilization.OrbitalStabilizer.design"):
        assert name in found, name
    # the curve's geometry and the energies of a2 do not compute alpha; nor does building a robot
    for name in ("butterfly_edu.geometry.BallCurve", "butterfly_edu.geometry.BallCurve.at_phi",
                 "butterfly_edu.geometry.edge_geometry", "butterfly_edu.geometry.CosineSeries.radius",
                 "butterfly_edu.symbolic.lecture_model", "butterfly_edu.symbolic.rolling_model",
                 "butterfly_edu.robot.ButterflyRobot", "butterfly_edu.robot.ButterflyRobot.M",
                 "butterfly_edu.robot.ButterflyRobot.kinetic_energy", "butterfly_edu.robot.ButterflyRobot.reduced_dynamics",
                 "butterfly_edu.parameters.preset", "butterfly_edu.simulation.simulate"):
        assert name not in found, name


def test_the_forbidden_set_of_the_margins_and_of_the_transverse_state(graph):
    margins = forbidden_set([MARGINS], graph)
    transverse = forbidden_set(["butterfly_edu.stabilization.OrbitalStabilizer.transverse_state"], graph)
    print(f"\nforbidden for {MARGINS} (public):\n  " + "\n  ".join(public_names(margins)))
    print("forbidden for OrbitalStabilizer.transverse_state (public):\n  " + "\n  ".join(public_names(transverse)))
    assert {"butterfly_edu.planning.periodic_orbit", "butterfly_edu.planning.plan_orbit",
            "butterfly_edu.planning.feasible_speeds"} <= margins
    assert "butterfly_edu.reduced.ReducedDynamics.coefficients" not in margins
    assert "butterfly_edu.rig.loop.orbit_start_state" in transverse
    # a notebook's allowed helper is taken out
    assert "butterfly_edu.planning.periodic_orbit" not in forbidden_set([MARGINS], graph,
                                                                        allowed=["butterfly_edu.planning.periodic_orbit"])


def test_a_target_that_is_not_a_library_callable_is_refused(graph):
    with pytest.raises(ValueError, match="not a butterfly_edu callable: butterfly_edu.reduced.alpha$"):
        forbidden_set(["butterfly_edu.reduced.alpha"], graph)


def _node(frame):
    """``(graph node of the frame's code, its qualname)`` or None for code outside the library."""
    module, code = frame.f_globals.get("__name__", ""), frame.f_code
    if not module.startswith("butterfly_edu") or code.co_name == "<module>":
        return None
    definer = code.co_qualname.split(".<locals>")[0]
    if definer.startswith("<") or definer.startswith("__create_fn__"):  # module-level lambdas, dataclass-made code
        return None
    name = f"{module}.{definer}"
    return (name[: -len(".__init__")] if definer.endswith(".__init__") else name), code.co_qualname


def _observed(function):
    """The library functions and methods that run in ``function()``, as graph nodes.

    A closure or lambda belongs to the function that defines it (the graph reads its body there).
    What a closure runs counts only while its definer is on the stack: a closure handed out as data
    (a servo constraint's ``Theta(phi)``, made by ``nearly_level_constraint`` and called later by
    ``alpha_beta_gamma``) is a callback, which the graph does not follow (see the module docstring).
    """
    seen = set()

    def profile(frame, event, argument):
        if event != "call":
            return
        this = _node(frame)
        if this is None or "<locals>" in this[1]:
            return
        chain, current = [], frame.f_back
        while current is not None and current.f_globals.get("__name__") != __name__:
            node = _node(current)
            if node is not None:
                chain.append(node)
            current = current.f_back
        definers = {name for name, qualname in chain if "<locals>" not in qualname}
        if all("<locals>" not in qualname or name in definers for name, qualname in chain):
            seen.add(this[0])

    sys.setprofile(profile)
    try:
        function()
    finally:
        sys.setprofile(None)
    return seen


def test_the_static_call_graph_reaches_everything_that_really_runs(graph):
    """What runs inside a library entry point (sys.setprofile) is reachable from it in the graph,
    so a copy through any of them reaches the graded quantity's forbidden set."""
    import butterfly_edu as be
    from butterfly_edu import stabilization
    from butterfly_edu.planning import FAMILIES, nearly_level_constraint, periodic_orbit

    robot = be.ButterflyRobot()
    vhc = nearly_level_constraint(robot, 0.03)
    reduced = robot.reduced_dynamics(vhc)
    orbit = periodic_orbit(robot, vhc, mean_speed=1.5)
    entries = {
        "butterfly_edu.robot.ButterflyRobot": lambda: be.ButterflyRobot(),
        "butterfly_edu.robot.ButterflyRobot.M": lambda: robot.M((0.1, 0.2)),
        "butterfly_edu.planning.ConstraintFamily.__call__": lambda: FAMILIES["nearly_level"](robot, (0.03,)),
        "butterfly_edu.reduced.ReducedDynamics.alpha_zeros": lambda: reduced.alpha_zeros(samples=256),
        "butterfly_edu.planning.periodic_orbit": lambda: periodic_orbit(robot, vhc, mean_speed=1.5, samples=401),
        "butterfly_edu.stabilization.transverse_linearization":
            lambda: stabilization.transverse_linearization(robot, orbit, samples=40),
    }
    for entry, function in entries.items():
        ran = _observed(function)
        reachable, stack = {entry}, [entry]
        while stack:
            for callee in graph.get(stack.pop(), ()):
                if callee not in reachable:
                    reachable.add(callee)
                    stack.append(callee)
        assert len(ran) > 1, entry
        unreached = sorted(name for name in ran if name not in reachable)
        assert not unreached, (entry, unreached)


# -- the benchmark's smoke run --------------------------------------------------------------------
def test_benchmark_runs_in_quick_mode():
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_library_calls.py"), "--quick"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    for method in ("none", "wrap", "profile"):
        assert f"\n{method} " in done.stdout
    assert "student calls recorded (both ways)" in done.stdout


def test_the_unsandboxed_grading_kernel_loads_the_recorder_too(tmp_path):
    """The sandboxed kernel's launch adds the same option (its copies are caught in tests/test_grading_fairness.py)."""
    from butterfly_grading.kernel import RECORD_CALLS, install_grading_kernel

    spec = json.loads((install_grading_kernel(tmp_path) / "kernel.json").read_text())
    assert RECORD_CALLS == "--IPKernelApp.extensions=butterfly_grading.library_calls"
    assert spec["argv"][spec["argv"].index("ipykernel_launcher"):][-1] == RECORD_CALLS
