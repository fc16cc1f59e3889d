"""Benchmarks of the library's hot paths, each against an obvious baseline in the same run.

Run: ``python benchmarks/run.py`` (or ``--quick``). It prints one table row per
benchmark: our time, the baseline's (a per-point loop over sympy
``lambdify`` of the symbolic model, timed on a subset and scaled per point),
their ratio, the target and whether it is met. Machines here are noisy, so
the ratio is the number to compare between runs; each time is the best of a
few repeats.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import butterfly_edu as be  # noqa: E402
from butterfly_edu import symbolic  # noqa: E402
from butterfly_edu.simulation import rolling_right_hand_side, simulate  # noqa: E402

PHI = sp.Symbol("phi")


def best_time(function, repeats=3):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


class LambdifyBaseline:
    """The obvious implementation: lambdify the symbolic model, call it point by point."""

    def __init__(self, robot, vhc_expression):
        self.robot = robot
        model = symbolic.rolling_model(coordinate="phi")
        c = model.symbols
        p = robot.params
        numbers = {c.m: p.mass, c.J_b: p.ball_inertia, c.J_f: p.frame_inertia, c.R: p.rolling_radius,
                   c.g: p.gravity}
        frenet = (c.rho_t, c.rho_n, c.zeta, c.kappa, c.s_phi, c.s_phiphi)
        state = (c.theta, c.theta_d, c.phi_d)
        self.M = sp.lambdify(state + frenet, model.M.subs(numbers), "numpy")
        self.Cqd = sp.lambdify(state + frenet, (model.C * sp.Matrix(model.velocities)).subs(numbers), "numpy")
        self.G = sp.lambdify(state + frenet, model.G.subs(numbers), "numpy")
        Theta = vhc_expression
        dTheta, ddTheta = sp.diff(Theta, PHI), sp.diff(Theta, PHI, 2)
        self.Theta = sp.lambdify(PHI, (Theta, dTheta, ddTheta), "numpy")
        # alpha, beta, gamma from the second row of the symbolic model along theta = Theta(phi)
        M, Cqd, G = model.M.subs(numbers), (model.C * sp.Matrix(model.velocities)).subs(numbers), model.G.subs(numbers)
        T0, T1, T2 = sp.symbols("Theta0 Theta1 Theta2")
        along = {c.theta: T0, c.theta_d: T1 * c.phi_d}
        alpha = (M[1, 0] * T1 + M[1, 1]).subs(along)
        rest = (M[1, 0] * T2 * c.phi_d**2 + Cqd[1] + G[1]).subs(along)
        beta = sp.expand(rest).coeff(c.phi_d, 2)
        gamma = sp.expand(rest).coeff(c.phi_d, 0)
        self.abg = sp.lambdify((T0, T1, T2) + frenet, (alpha, beta, gamma), "numpy")

    def frenet(self, phi):
        point = self.robot.curve.at_phi(float(phi))
        zeta = float(np.arctan2(point.tangent[1], point.tangent[0]))
        return (float(point.rho_dot_tangent), float(point.rho_dot_normal), zeta, float(point.curvature),
                float(point.s_phi), float(point.s_phiphi))

    def alpha_beta_gamma(self, phi):
        return self.abg(*self.Theta(phi), *self.frenet(phi))

    def forward_dynamics(self, theta, phi, theta_d, phi_d, u):
        frenet = self.frenet(phi)
        M = np.array(self.M(theta, theta_d, phi_d, *frenet), dtype=float)
        rhs = np.array([u, 0.0]) - np.ravel(self.Cqd(theta, theta_d, phi_d, *frenet)) - np.ravel(
            self.G(theta, theta_d, phi_d, *frenet))
        return np.linalg.solve(M, rhs)

    def forces_by_newton(self, theta, phi, theta_d, phi_d, theta_dd, phi_dd):
        """``(F_n, F_t) = m a - m g_vec`` along the ball centre's normal and tangent, from both
        accelerations (the library uses theta_dd and the ball's spin balance instead)."""
        p = self.robot.params
        point = self.robot.curve.at_phi(float(phi))  # scalar Newton inversion phi -> p: no phi tables
        rho, tau, normal = point.rho, point.tangent, point.normal
        s_d = point.s_phi * phi_d
        s_dd = point.s_phi * phi_dd + point.s_phiphi * phi_d**2
        # a = T(theta) (theta_dd J rho - theta_d^2 rho + (2 theta_d s_d - kappa s_d^2) n + s_dd tau)
        a = (theta_dd * np.array([-rho[1], rho[0]]) - theta_d**2 * rho
             + (2 * theta_d * s_d - point.curvature * s_d**2) * normal + s_dd * tau)
        up = np.array([np.sin(theta), np.cos(theta)])  # world y in frame coordinates
        return (float(p.mass * (a @ normal + p.gravity * up @ normal)),
                float(p.mass * (a @ tau + p.gravity * up @ tau)))

    def contact_forces_at_state(self, theta, phi, theta_d, phi_d, u):
        """Forces at one arbitrary state: lambdified dynamics, then Newton's law for the ball."""
        theta_dd, phi_dd = self.forward_dynamics(theta, phi, theta_d, phi_d, u)
        return self.forces_by_newton(theta, phi, theta_d, phi_d, theta_dd, phi_dd)

    def contact_forces(self, phi, phi_d):
        Theta, Theta_1, Theta_2 = self.Theta(phi)
        alpha, beta, gamma = self.alpha_beta_gamma(phi)
        phi_dd = -(beta * phi_d**2 + gamma) / alpha
        theta_dd = Theta_1 * phi_dd + Theta_2 * phi_d**2
        return self.forces_by_newton(Theta, phi, Theta_1 * phi_d, phi_d, theta_dd, phi_dd)


def check_forces(case, ours, baseline):
    """Our forces against the baseline's at the same points: 1e-10 of their size, or the script fails."""
    ours, baseline = np.asarray(ours, dtype=float), np.asarray(baseline, dtype=float)
    for column, label in enumerate(("F_n", "F_t")):
        error = np.max(np.abs(ours[:, column] - baseline[:, column])) / np.max(np.abs(baseline[:, column]))
        assert error < 1e-10, f"{case} {label}: {error:.2e} of its size away from the lambdify baseline"


def run(quick=False):
    robot = be.ButterflyRobot()
    expression = PHI + sp.Rational(1, 10) * sp.sin(2 * PHI)
    vhc = be.ServoConstraint.from_expression(expression, PHI)
    reduced = robot.reduced_dynamics(vhc)
    baseline = LambdifyBaseline(robot, expression)
    subset = 200 if quick else 1000
    rows = []

    # 1. alpha, beta, gamma on 1e5 phi values
    phi = np.linspace(0, 2 * np.pi, 100_000)
    ours = best_time(lambda: robot.alpha_beta_gamma(vhc, phi))
    base = best_time(lambda: [baseline.alpha_beta_gamma(x) for x in phi[:subset]], 1) * phi.size / subset
    check = np.array(baseline.alpha_beta_gamma(phi[1234])) - np.array([a[1234] for a in robot.alpha_beta_gamma(vhc, phi)])
    assert np.allclose(check, 0, atol=1e-12), check
    rows.append(("alpha_beta_gamma, 1e5 phi", ours, base, None))

    # 2. contact forces on a 500 x 500 (phi, phi_d) grid under the servo constraint
    grid_phi = np.linspace(-np.pi, np.pi, 500)
    grid_phi_d = np.linspace(-4, 4, 500)
    ours = best_time(lambda: reduced.contact_forces(grid_phi[:, None], grid_phi_d[None, :]))
    points = [(i % 500, (7 * i) % 500) for i in range(subset)]
    expected = []
    base = best_time(lambda: expected.extend(baseline.contact_forces(grid_phi[i], grid_phi_d[j]) for i, j in points),
                     1) * 250_000 / subset
    F_n, F_t = reduced.contact_forces(grid_phi[:, None], grid_phi_d[None, :])
    check_forces("servo constraint", [(F_n[i, j], F_t[i, j]) for i, j in points], expected)
    rows.append(("contact_forces, 500x500 grid", ours, base, 50e-3))

    # 2b. contact forces on a 500 x 500 grid of arbitrary states (250,000 distinct phi, no constraint), both
    # presets (ntnu2021's edge is a 16-term series). The baseline's points double as the accuracy check:
    # its geometry comes from the scalar Newton inversion, not from the phi tables the fast path uses.
    rng = np.random.default_rng(7)
    states = (rng.uniform(-1, 1, (500, 500)), rng.uniform(-np.pi, np.pi, (500, 500)),
              rng.uniform(-2, 2, (500, 500)), rng.uniform(-4, 4, (500, 500)))
    flat = [s.ravel() for s in states]
    torque = 0.01
    checked = np.linspace(0, 249_999, subset).astype(int)
    for name in ("icra2015", "ntnu2021"):
        preset_robot = be.ButterflyRobot.preset(name)
        preset_baseline = baseline if name == "icra2015" else LambdifyBaseline(preset_robot, expression)
        ours = best_time(lambda: preset_robot.contact_forces(states[:2], states[2:], torque), 5)
        expected = []
        base = best_time(lambda: expected.extend(
            preset_baseline.contact_forces_at_state(*(f[i] for f in flat), torque) for i in checked), 1) * 250_000 / subset
        F_n, F_t = preset_robot.contact_forces(states[:2], states[2:], torque)
        check_forces(name, list(zip(F_n.ravel()[checked], F_t.ravel()[checked])), expected)
        rows.append((f"contact_forces, 500x500 arbitrary states, {name}", ours, base, 50e-3))

    # 3. one right-hand side of the rolling model
    system = rolling_right_hand_side(robot)
    y = [0.1, 0.4, 0.3, 1.2]
    calls = 2000 if quick else 20000
    ours = best_time(lambda: [system(0.0, y) for _ in range(calls)]) / calls
    base_calls = 200 if quick else 1000
    base = best_time(lambda: [baseline.forward_dynamics(0.1, 0.4, 0.3, 1.2, 0.0) for _ in range(base_calls)], 1) / base_calls
    rows.append(("rolling right-hand side, one call", ours, base, 20e-6))

    # 4. 10 s of simulated rolling (free frame, events off so the run is always 10 s)
    horizon = 10.0
    state = (0.0, 0.3, 0.0, 0.0)
    ours = best_time(lambda: simulate(robot, None, state, horizon, stop_on_contact_loss=False, stop_on_slip=False))

    def baseline_simulation():
        def rhs(t, x):
            theta_dd, phi_dd = baseline.forward_dynamics(x[0], x[1], x[2], x[3], 0.0)
            return [x[2], x[3], theta_dd, phi_dd]

        solve_ivp(rhs, (0, horizon / (10 if quick else 2)), state, method="DOP853", rtol=1e-9, atol=1e-11)

    base = best_time(baseline_simulation, 1) * (10 if quick else 2)
    rows.append(("10 s of rolling (simulate)", ours, base, horizon / 50))
    return rows


def run_control(quick=False):
    """Planning and orbital stabilization: plan, periodic Riccati, one controller step."""
    from butterfly_edu.planning import PlanRequirements, periodic_orbit, plan_orbit
    from butterfly_edu.stabilization import OrbitalStabilizer, periodic_riccati, transverse_linearization

    robot = be.ButterflyRobot()
    rows = []
    requirements = PlanRequirements(mean_speed=2.0)
    start = time.perf_counter()
    plan = plan_orbit(robot, "nearly_level", requirements)
    planning = time.perf_counter() - start
    vhc = plan.orbit.vhc
    # Per orbit evaluation: closed form in Y = phi_d^2 against shooting the reduced ODE over a period.
    ours = best_time(lambda: periodic_orbit(robot, vhc, mean_speed=2.0))
    reduced = robot.reduced_dynamics(vhc)
    base = best_time(lambda: reduced.integrate(0.0, plan.orbit.phi_d[0], plan.orbit.period, rtol=1e-10), 1)
    rows.append(("one orbit (closed form vs shooting)", ours, base, None))
    rows.append(("plan one feasible orbit (planner)", planning, planning, 10.0))

    linearization = transverse_linearization(robot, plan.orbit)
    ours = best_time(lambda: periodic_riccati(linearization), 1)
    # Baseline: the same sweeps from a cold start P = Q instead of the frozen-time LQR.
    # stabilization imports python-control where it is used, so the patch goes on the module itself.
    import control

    def cold():
        original = control.lqr
        control.lqr = lambda *a: (_ for _ in ()).throw(RuntimeError("cold start"))
        try:
            periodic_riccati(linearization)
        finally:
            control.lqr = original

    base = best_time(cold, 1)
    rows.append(("periodic Riccati (warm vs cold start)", ours, base, 5.0))

    controller = OrbitalStabilizer.design(robot, plan.orbit)
    rng = np.random.default_rng(1)
    states = rng.uniform([-3, -3, -3, 1], [3, 3, 3, 3], (2000 if quick else 20000, 4))
    samples = []
    for x in states:
        start = time.perf_counter()
        controller.torque(*x)
        samples.append(time.perf_counter() - start)
    samples = np.array(samples)

    def numpy_step(x):  # the obvious implementation: array calls into the robot model
        theta, phi, theta_d, phi_d = x
        Theta, Theta_1, Theta_2 = vhc.derivatives(phi)
        xi = phi_d**2 - plan.orbit.phi_d_at(phi) ** 2
        v = -np.interp(np.mod(phi, np.pi), controller.phi, controller.gains[:, 0]) * xi
        a0 = robot.forward_dynamics((theta, phi), (theta_d, phi_d), 0.0)
        a1 = robot.forward_dynamics((theta, phi), (theta_d, phi_d), 1.0) - a0
        return (v + Theta_2 * phi_d**2 - (a0[0] - Theta_1 * a0[1])) / (a1[0] - Theta_1 * a1[1])

    base = best_time(lambda: [numpy_step(x) for x in states[:200]], 1) / 200
    rows.append(("controller step p50", float(np.percentile(samples, 50)), base, None))
    rows.append(("controller step p99", float(np.percentile(samples, 99)), base, 50e-6))
    return rows


def print_table(title, rows):
    width = max(len(title), *(len(row[0]) for row in rows))
    header = f"{title:{width}s} {'ours':>11s} {'baseline':>11s} {'speed-up':>9s} {'target':>11s}  met"
    print(header)
    print("-" * len(header))
    for name, ours, base, target in rows:
        met = "-" if target is None else ("yes" if ours <= target else "NO")
        target_text = "-" if target is None else format_time(target)
        print(f"{name:{width}s} {format_time(ours):>11s} {format_time(base):>11s} {base / ours:8.1f}x {target_text:>11s}  {met}")


def format_time(seconds):
    if seconds < 1e-3:
        return f"{seconds * 1e6:8.1f} us"
    if seconds < 1:
        return f"{seconds * 1e3:8.1f} ms"
    return f"{seconds:8.2f} s "


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller baseline subsets")
    args = parser.parse_args(argv)
    rows = run(args.quick)
    print_table("physics (issue 2)", rows)
    realtime = [r for r in rows if r[0].startswith("10 s")][0]
    print(f"\nsimulation runs {10.0 / realtime[1]:.0f}x faster than real time (target 50x)\n")
    print_table("planning and control (issue 3)", run_control(args.quick))


if __name__ == "__main__":
    main()
