"""Build the master notebooks of the graded assignments from the cell sources below.

    python grader/build_sources.py            # write grader/source/*/ (masters + course_checks.py)
    python grader/build_sources.py --release  # also regenerate ../exercises with nbgrader, in a temp copy

The cell sources live here so that a change to an assignment is a readable
diff; the generated notebooks are committed next to this script, and
``tests/test_grader_pipeline.py`` fails when either output drifts.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

SETUP_SYMBOLS = '''import sympy as sp
from course_checks import expect, require

# the lecture's coordinates q = (theta, s, w, psi), their rates, and the parameters
theta, s, w, psi = sp.symbols("theta s w psi", real=True)
theta_d, s_d, w_d, psi_d = sp.symbols("theta_d s_d w_d psi_d", real=True)
m, J_b, J_f, R, g = sp.symbols("m J_b J_f R g", positive=True)
# Frenet data of the ball-centre curve at s: rho = rho_t tau + rho_n n, tau = (cos zeta, sin zeta)
rho_t, rho_n, zeta, kappa, kappa_s = sp.symbols("rho_t rho_n zeta kappa kappa_s", real=True)
tau = sp.Matrix([sp.cos(zeta), sp.sin(zeta)])
n = sp.Matrix([-sp.sin(zeta), sp.cos(zeta)])      # outward normal, n = J tau
rho = rho_t * tau + rho_n * n
T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])


def d_ds(expr):
    """Derivative along the curve by the Frenet rules: zeta' = -kappa, rho_t' = 1 - kappa rho_n, rho_n' = kappa rho_t."""
    rules = {zeta: -kappa, rho_t: 1 - kappa * rho_n, rho_n: kappa * rho_t, kappa: kappa_s}
    return sp.diff(expr, s) + sum(sp.diff(expr, k) * v for k, v in rules.items())
'''


def md(text):
    return ("markdown", text, None)


def setup(code):
    return ("code", code, {"grade": False, "solution": False, "locked": True, "kind": "setup"})


def solution(grade_id, code):
    return ("code", code, {"grade": False, "solution": True, "locked": False, "grade_id": grade_id})


def written(grade_id, points, text):
    return ("markdown", text, {"grade": True, "solution": True, "locked": False, "grade_id": grade_id,
                               "points": points})


def test(item, points, visible):
    """A graded test cell: a visible shape check, then the hidden check whose value is the score."""
    source = f"{visible}\n### BEGIN HIDDEN TESTS\nfrom course_checks import hidden_checks\nhidden_checks().grade({item!r}, globals())\n### END HIDDEN TESTS"
    return ("code", source, {"grade": True, "solution": False, "locked": True, "grade_id": f"test_{item}",
                             "points": points})


def code_solution(body):
    return f"### BEGIN SOLUTION\n{body}\n### END SOLUTION"


A1 = [
    md("# Assignment 1: generalised coordinates and curve geometry\n\n"
       "Conventions (see the course notes): the edge is `delta(p) = r(p) (sin p, cos p)` in frame coordinates, "
       "p runs clockwise; `t = delta'/|delta'|`; the outward normal is `n = J t` with `J = [[0, -1], [1, 0]]`; "
       "the signed curvature satisfies `dt/ds = -kappa n`, so a convex arc has `kappa > 0`; the ball centre is "
       "`rho = delta + R n` and s is the arc length of rho. Work with sympy only: the library's geometry "
       "module must not be used for the graded answers. The hidden tests call your functions on curves you "
       "have not seen."),
    setup("import math\n\nimport numpy as np\nimport sympy as sp\nfrom course_checks import expect, require\n\n"
          "p = sp.Symbol(\"p\", real=True)\ntheta, w = sp.symbols(\"theta w\", real=True)\n"
          "R = sp.Symbol(\"R\", positive=True)\nJ = sp.Matrix([[0, -1], [1, 0]])\n\n"
          "def polar_curve(radius):\n    \"\"\"delta(p) = r(p) (sin p, cos p) for an expression r(p).\"\"\"\n"
          "    return sp.Matrix([radius * sp.sin(p), radius * sp.cos(p)])\n\n"
          "circle = polar_curve(sp.Rational(1, 10))"),
    md("**1.1 (1 point)** How many degrees of freedom has the free system (frame and ball in the plane), and how "
       "many remain for the rolling model? Give the pair `degrees_of_freedom = (free, rolling)`."),
    solution("degrees_of_freedom", code_solution("degrees_of_freedom = (4, 2)")),
    test("degrees_of_freedom", 1, 'require("degrees_of_freedom", globals(), kind="pair")'),
    md("**1.2 (1 + 1 + 2 points)** Write `unit_tangent(delta, p)`, `outward_normal(delta, p)` (2×1 sympy "
       "matrices) and `signed_curvature(delta, p)` (an expression) for any parametrised curve `delta(p)`."),
    solution("curve_frame", code_solution(
        "# each answer is self-contained, so that one item's mistake cannot cost another item's points\n"
        "def unit_tangent(delta, p):\n    velocity = delta.diff(p)\n    return velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def outward_normal(delta, p):\n    velocity = delta.diff(p)\n    return J * velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def signed_curvature(delta, p):\n    velocity, acceleration = delta.diff(p), delta.diff(p, 2)\n"
        "    cross = velocity[0] * acceleration[1] - velocity[1] * acceleration[0]\n"
        "    # p runs clockwise, so a convex arc has a negative cross product\n"
        "    return -cross / sp.sqrt(velocity.dot(velocity)) ** 3")),
    test("unit_tangent", 1, 'require("unit_tangent", globals(), kind="function")\n'
         'expect(lambda: sp.simplify(unit_tangent(circle, p).dot(unit_tangent(circle, p)) - 1) == 0, "the tangent must have unit length")'),
    test("outward_normal", 1, 'require("outward_normal", globals(), kind="function")\n'
         'expect(lambda: sp.simplify(outward_normal(circle, p).dot(circle) - sp.Rational(1, 10)) == 0, "on a circle the outward normal is the outward radial direction")'),
    test("signed_curvature", 2, 'require("signed_curvature", globals(), kind="function")\n'
         'expect(lambda: sp.simplify(signed_curvature(circle, p) - 10) == 0, "a circle of radius 1/10, run clockwise, must have kappa = +10")'),
    md("**1.3 (1 + 2 points)** Write `ball_centre(delta, p, R)`, the offset curve rho, and `centre_speed(delta, p, R)`, "
       "its arc-length element `ds/dp`."),
    solution("offset_curve", code_solution(
        "def _offset(delta, p, distance):\n    velocity = delta.diff(p)\n"
        "    return delta + distance * J * velocity / sp.sqrt(velocity.dot(velocity))\n\n\n"
        "def ball_centre(delta, p, R):\n    return _offset(delta, p, R)\n\n\n"
        "def centre_speed(delta, p, R):\n    velocity = _offset(delta, p, R).diff(p)\n"
        "    return sp.sqrt(velocity.dot(velocity))")),
    test("ball_centre", 1, 'require("ball_centre", globals(), kind="function")'),
    test("centre_speed", 2, 'require("centre_speed", globals(), kind="function")\n'
         'expect(lambda: abs(float(centre_speed(circle, p, sp.Rational(1, 100)).subs(p, 0.3)) - 0.11) < 1e-12, '
         '"on a circle of radius 0.1 the centre runs on a circle of radius 0.1 + R")'),
    md("**1.4 (1 point)** Write `ball_position(delta, p, R, theta, w)`: the ball centre in world coordinates, "
       "`r = T(theta)(rho + n w)`."),
    solution("ball_position", code_solution(
        "def ball_position(delta, p, R, theta, w):\n"
        "    T = sp.Matrix([[sp.cos(theta), -sp.sin(theta)], [sp.sin(theta), sp.cos(theta)]])\n"
        "    return T * _offset(delta, p, R + w)")),
    test("ball_position", 1, 'require("ball_position", globals(), kind="function")'),
    md("**1.5 (1 point)** The butterfly `r(p) = a - b cos 2p` with `a = 0.1095 m`, `b = 0.0405 m` carries a ball of "
       "radius `R_b = 16.55 mm` on two plates with half-gap `r_f = 12.5 mm`. Compute, numerically, the length "
       "(metres) of one turn of the ball-centre curve, `centre_curve_length`, to at least 7 digits."),
    solution("centre_curve_length", code_solution(
        "from scipy.integrate import quad\n\n"
        "rolling_radius = math.sqrt(16.55e-3**2 - 12.5e-3**2)\n"
        "rho_p = _offset(polar_curve(0.1095 - 0.0405 * sp.cos(2 * p)), p, rolling_radius).diff(p)\n"
        "speed = sp.lambdify(p, sp.sqrt(rho_p.dot(rho_p)))\n"
        "centre_curve_length = quad(speed, 0, 2 * math.pi, limit=200, epsabs=1e-13, epsrel=1e-13)[0]")),
    test("centre_curve_length", 1, 'require("centre_curve_length", globals(), kind="number")\n'
         'expect(lambda: 0.3 < centre_curve_length < 1.0, "one turn of a frame ~0.2 m across is a few tenths of a metre")'),
]

A2 = [
    md("# Assignment 2: energies\n\nCoordinates `q = (theta, s, w, psi)`; the ball centre is "
       "`r = T(theta)(rho(s) + n(s) w)`; the ball's spin angle relative to the frame is psi; the ball has mass m "
       "and inertia `J_b`, the frame `J_f`; gravity is `(0, -g)`. The curve enters through its Frenet data at s "
       "(below); use `d_ds` to differentiate along the curve. Derive the answers yourself; the library's "
       "symbolic module must not be used."),
    setup(SETUP_SYMBOLS),
    md("**2.1 (2 points)** The kinetic energy `K` of ball and frame."),
    solution("K", code_solution(
        "q, q_d = (theta, s, w, psi), (theta_d, s_d, w_d, psi_d)\n"
        "position = T * (rho + n * w)\n"
        "def time_derivative(expr):\n"
        "    return expr.diff(theta) * theta_d + d_ds(expr) * s_d + expr.diff(w) * w_d + expr.diff(psi) * psi_d\n"
        "velocity = position.applyfunc(time_derivative)\n"
        "_kinetic = sp.expand(m / 2 * velocity.dot(velocity) + J_b / 2 * (theta_d + psi_d) ** 2 + J_f / 2 * theta_d**2)\n"
        "K = _kinetic  # later items use _kinetic, so each item is graded on its own")),
    test("K", 2, 'require("K", globals(), kind="expression")'),
    md("**2.2 (5 points, 0.5 per distinct entry)** The inertia matrix `M` (4×4), with `K = 1/2 q_dot^T M q_dot`."),
    solution("M", code_solution("M = sp.Matrix(4, 4, lambda i, j: sp.diff(_kinetic, q_d[i], q_d[j]))")),
    test("M", 5, 'require("M", globals(), kind="matrix", shape=(4, 4))'),
    md("**2.3 (1 point)** The potential energy `U`, zero at the motor axis."),
    solution("U", code_solution("_potential = m * g * position[1]\nU = _potential")),
    test("U", 1, 'require("U", globals(), kind="expression")'),
    md("**2.4 (2 points, 0.5 per entry)** The gravity vector `G = dU/dq` as a 4×1 column."),
    solution("G", code_solution("G = sp.Matrix([_potential.diff(theta), d_ds(_potential), _potential.diff(w), _potential.diff(psi)])")),
    test("G", 2, 'require("G", globals(), kind="matrix", shape=(4, 1))'),
]

A3 = [
    md("# Assignment 3: Lagrange equations, constraints and forces\n\nSame symbols as assignment 2 (the "
       "curvature's derivative `kappa_s` may appear). Derive everything yourself; the library's symbolic and "
       "robot modules must not be used for the graded answers."),
    setup(SETUP_SYMBOLS + '''
theta_dd = sp.Symbol("theta_dd", real=True)
mu, R_b, r_f = sp.symbols("mu R_b r_f", positive=True)
q, q_d = (theta, s, w, psi), (theta_d, s_d, w_d, psi_d)
# the free model's inertia matrix (the answer of assignment 2)
M = sp.Matrix([
    [J_b + J_f + m * (rho_t**2 + (rho_n + w) ** 2), -m * (rho_n + w) * (1 + kappa * w), m * rho_t, J_b],
    [-m * (rho_n + w) * (1 + kappa * w), m * (1 + kappa * w) ** 2, 0, 0],
    [m * rho_t, 0, m, 0],
    [J_b, 0, 0, J_b],
])

def d_dq(expr, coordinate):
    return d_ds(expr) if coordinate == s else sp.diff(expr, coordinate)'''),
    md("**3.1 (4 points, 0.25 per entry)** The matrix `C(q, q_dot)` from the Christoffel symbols, so that the "
       "Lagrange equations read `M q_dd + C q_dot + G = f`."),
    solution("C", code_solution(
        "dM = [M.applyfunc(lambda e, x=x: d_dq(e, x)) for x in q]\n"
        "C = sp.Matrix(4, 4, lambda k, j: sum(sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * q_d[i]\n"
        "                                      for i in range(4)))")),
    test("C", 4, 'require("C", globals(), kind="matrix", shape=(4, 4))'),
    md("**3.2 (2 points)** With the contact `w = 0` held by the multiplier `F_n` (positive when the frame pushes the "
       "ball outwards), write `F_n` in terms of `theta, theta_d, theta_dd, s_d` and the curve data (exact, "
       "no approximation of `theta_dd`)."),
    solution("F_n", code_solution(
        "# normal component of m r_dd + m g y, with w = 0\n"
        "F_n = m * (rho_t * theta_dd - rho_n * theta_d**2 + 2 * theta_d * s_d - kappa * s_d**2 + g * sp.cos(theta + zeta))")),
    test("F_n", 2, 'require("F_n", globals(), kind="expression")'),
    md("**3.3 (2 points)** No slip is the holonomic constraint `psi = -s/R`; its multiplier gives the tangential force "
       "`F_t` (along increasing s). Write `F_t` in the same variables."),
    solution("F_t", code_solution(
        "F_t = J_b * m * ((R - rho_n) * theta_dd - rho_t * theta_d**2 + g * sp.sin(theta + zeta)) / (J_b + m * R**2)")),
    test("F_t", 2, 'require("F_t", globals(), kind="expression")'),
    md("**3.4 (3 + 2 points)** The 2-DOF rolling model in `(theta, s)`: its inertia matrix `M_rolling` (2×2) and "
       "gravity vector `G_rolling` (2×1)."),
    solution("rolling_model", code_solution(
        "# substitute w = 0, psi = -s/R into the free model: q = Q (theta, s), Q the Jacobian\n"
        "Q = sp.Matrix([[1, 0], [0, 1], [0, 0], [0, -1 / R]])\n"
        "M_rolling = (Q.T * M * Q).subs(w, 0)\n"
        "U_rolling = m * g * (T * rho)[1]\n"
        "G_rolling = sp.Matrix([U_rolling.diff(theta), d_ds(U_rolling)])")),
    test("M_rolling", 3, 'require("M_rolling", globals(), kind="matrix", shape=(2, 2))'),
    test("G_rolling", 2, 'require("G_rolling", globals(), kind="matrix", shape=(2, 1))'),
    md("**3.5 (1 + 1 points)** The ball of radius `R_b` rests on two plates with half-gap `r_f`. Give the planar model's "
       "effective friction coefficient `mu_eff` in `mu, R_b, r_f`, and write `rolling_is_feasible(F_n, F_t, mu_eff)` "
       "(numbers in, `True`/`False` out)."),
    solution("feasibility", code_solution(
        "mu_eff = mu * R_b / sp.sqrt(R_b**2 - r_f**2)\n\n\n"
        "def rolling_is_feasible(F_n, F_t, mu_eff):\n    return bool(F_n > 0 and abs(F_t) < mu_eff * F_n)")),
    test("mu_eff", 1, 'require("mu_eff", globals(), kind="expression")'),
    test("rolling_is_feasible", 1, 'require("rolling_is_feasible", globals(), kind="function")\n'
         'expect(lambda: rolling_is_feasible(0.03, 0.0, 0.5) and not rolling_is_feasible(-0.03, 0.0, 0.5), "a resting ball on a pushing frame rolls; a pulling frame cannot hold it")'),
]

#: assignment id -> (notebook name, cells)
ASSIGNMENTS = {
    "a1_curve_geometry": ("curve_geometry", A1),
    "a2_energies": ("energies", A2),
    "a3_lagrange_constraints": ("lagrange_constraints", A3),
}


def build_notebook(cells):
    notebook = nbformat.v4.new_notebook()
    notebook.metadata = {
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python"},
    }
    for index, (cell_type, source, meta) in enumerate(cells):
        cell = nbformat.v4.new_markdown_cell(source) if cell_type == "markdown" else nbformat.v4.new_code_cell(source)
        cell.id = f"cell-{index:02d}"
        if meta is not None:
            grade_id = meta.get("grade_id", f"setup-{index:02d}")
            cell.metadata["nbgrader"] = {
                "grade": meta["grade"], "solution": meta["solution"], "locked": meta["locked"],
                "grade_id": grade_id, "schema_version": 3, "task": False,
                **({"points": meta["points"]} if meta["grade"] else {}),
            }
        notebook.cells.append(cell)
    return notebook


def write_sources(target=HERE / "source"):
    """Write every master notebook and its ``course_checks.py``; return the written paths."""
    written = []
    for assignment, (name, cells) in ASSIGNMENTS.items():
        folder = target / assignment
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.ipynb"
        nbformat.write(build_notebook(cells), path)
        shutil.copyfile(HERE / "checks" / "visible.py", folder / "course_checks.py")
        written += [path, folder / "course_checks.py"]
    return written


def nbgrader_env():
    """Environment for nbgrader subprocesses: it runs ``alembic`` from PATH, so put this venv's bin first."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def release(exercises=HERE.parent / "exercises"):
    """Regenerate the student versions with ``nbgrader generate_assignment`` in a temporary course copy."""
    with tempfile.TemporaryDirectory() as tmp:
        course = Path(tmp) / "grader"
        shutil.copytree(HERE, course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db", "*.pyc"))
        for assignment in ASSIGNMENTS:
            subprocess.run([sys.executable, "-m", "nbgrader", "generate_assignment", assignment, "--force"],
                           cwd=course, check=True, capture_output=True, text=True, env=nbgrader_env())
        if exercises.exists():
            shutil.rmtree(exercises)
        shutil.copytree(Path(tmp) / "exercises", exercises)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--release", action="store_true", help="also regenerate ../exercises with nbgrader")
    arguments = parser.parse_args()
    for path in write_sources():
        print(path.relative_to(HERE.parent))
    if arguments.release:
        release()
        print("exercises/ regenerated")
