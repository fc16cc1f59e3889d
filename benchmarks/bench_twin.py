"""CPU cost of the lock-step closed loop on the rig's twin (what the pre-flight and rehearsal pay).

Rows (CPU seconds, ``time.process_time``, best of ``--repeat``; every row has its baseline in the
same run, alternated with it, so the ratios do not depend on the machine or its load):

- the closed loop as ``preflight.run_seed`` runs it (ntnu2021 twin, the plan of
  ``butterfly-edu plan --preset ntnu2021 --speed 2.0``, case ``nominal``, seed 0): CPU seconds per
  simulated second, against the twin alone (the same ``SimRig`` replaying the loop's commands:
  the same trajectory): the ratio is what the estimator, the supervisor and the controller add;
- ``BallCurve.terms_at_phi_scalar`` (the controller's and the estimator's geometry, once per
  cycle each) from the phi tables, against the exact path it falls back to (Newton's inversion
  phi -> p and the edge's 16-term series);
- ``KalmanBias.predict`` written out, against the plain 3x3 matrix product it replaced.

Run: ``python benchmarks/bench_twin.py [--duration 20] [--repeat 3] [--solution plan.json]``
(``--quick``: the icra2015 twin and a quick plan, 1 s runs: a smoke run).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _solution(path, quick):
    """The solution file to rehearse: ``path``, else a fresh plan (ntnu2021, or icra2015 when quick)."""
    from butterfly_edu.solution import Solution, load_solution

    if path is not None:
        return load_solution(path), "ntnu2021"
    if quick:
        import butterfly_edu as be
        from butterfly_edu.planning import PlanRequirements, plan_orbit

        robot = be.ButterflyRobot()
        plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0), scan=15)
        return Solution.from_plan(robot, plan, samples=100), "icra2015"
    out = Path(tempfile.mkdtemp()) / "plan.json"
    subprocess.run([sys.executable, "-m", "butterfly_edu.cli", "plan", "--preset", "ntnu2021", "--speed", "2.0",
                    "--out", str(out)], check=True, capture_output=True)
    return load_solution(out), "ntnu2021"


def _cpu(function):
    start = time.process_time()
    function()
    return time.process_time() - start


def loop_rows(solution, preset_name, duration, repeat):
    """CPU s per simulated second of run_seed and of the twin alone, best of ``repeat`` each."""
    from butterfly_edu.parameters import preset
    from butterfly_edu.rig import SimRig
    from butterfly_edu.rig.preflight import CASES, run_seed
    from butterfly_edu.robot import ButterflyRobot

    params = preset(preset_name)
    outcome = {}
    recorded = {"start": None, "steps": []}  # the twin's start and (command, dt) of every advance

    def closed_loop():
        advance = SimRig.advance

        def recording_advance(rig, dt):
            if recorded["start"] is None:
                recorded["start"] = rig.state
            recorded["steps"].append((rig.commanded_torque, dt))
            advance(rig, dt)

        recorded.update(start=None, steps=[])
        SimRig.advance = recording_advance
        try:
            outcome.update(run_seed(solution, params, CASES["nominal"], 0, duration))
        finally:
            SimRig.advance = advance

    def twin_alone():
        # The same twin replaying the loop's commands: the same trajectory, sensors included.
        rig = SimRig(ButterflyRobot(params), recorded["start"], seed=0)
        with rig:
            for torque, dt in recorded["steps"]:
                rig.read()
                rig.write(torque)
                rig.advance(dt)

    loop, twin = [], []
    for _ in range(repeat):
        loop.append(_cpu(closed_loop))
        twin.append(_cpu(twin_alone))
    ours, base = min(loop) / duration, min(twin) / duration
    status = "held" if outcome.get("success") else f"FAILED ({outcome.get('kind')}: {outcome.get('detail')})"
    return (f"closed loop, {preset_name} nominal seed 0, {duration:g} s ({status}): CPU s per simulated s",
            f"{ours:.4f}", f"{base:.4f} (twin alone)", f"{ours / base:.2f}x")


def geometry_row(preset_name, calls=20000):
    """terms_at_phi_scalar from the tables against the exact inversion, per call."""
    import copy

    from butterfly_edu.parameters import preset
    from butterfly_edu.robot import ButterflyRobot

    curve = ButterflyRobot(preset(preset_name)).curve
    exact = copy.copy(curve)
    exact._edge_rows = None  # the fallback: Newton's inversion phi -> p and the edge's series
    phi = np.random.default_rng(0).uniform(-np.pi, np.pi, calls).tolist()

    def run(c):
        lookup = c.terms_at_phi_scalar
        return _cpu(lambda: [lookup(x) for x in phi])

    ours = min(run(curve) for _ in range(3)) / calls
    base = min(run(exact) for _ in range(3)) / calls
    if curve._edge_rows is None:
        return (f"terms_at_phi_scalar, {preset_name}: no phi tables (exact path)", f"{ours * 1e6:.2f} us", "-", "-")
    return (f"terms_at_phi_scalar, {preset_name}, one call", f"{ours * 1e6:.2f} us", f"{base * 1e6:.2f} us (exact)",
            f"{base / ours:.1f}x faster")


def kalman_row(calls=20000):
    """KalmanBias.predict against the plain matrix product of F P F^T."""
    from butterfly_edu.rig.estimation import KalmanBias

    def plain_predict(kf, dt):
        h = 0.5 * dt * dt
        F = ((1.0, dt, h), (0.0, 1.0, dt), (0.0, 0.0, 1.0))
        P = kf.P
        FP = [[sum(F[i][k] * P[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        new = [[sum(FP[i][k] * F[j][k] for k in range(3)) for j in range(3)] for i in range(3)]
        q, qb = kf.q, kf.q_bias
        new[0][0] += q * dt**4 / 4 + qb * dt**5 / 20
        new[0][1] += q * dt**3 / 2 + qb * dt**4 / 8
        new[1][1] += q * dt * dt + qb * dt**3 / 3
        new[0][2] += qb * dt**3 / 6
        new[1][2] += qb * dt * dt / 2
        new[2][2] += qb * dt
        new[1][0], new[2][0], new[2][1] = new[0][1], new[0][2], new[1][2]
        kf.P = new

    ours_filter = KalmanBias(0.0, 0.0, 1e-8, 1.0, 30.0, 100.0)
    base_filter = KalmanBias(0.0, 0.0, 1e-8, 1.0, 30.0, 100.0)

    def ours():
        for _ in range(calls):
            ours_filter.predict(1e-3)
            ours_filter.P = base_filter.P  # the same covariance for both (no drift to infinity)

    def base():
        for _ in range(calls):
            plain_predict(base_filter, 1e-3)
            base_filter.P = [[1e-8, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e4]]

    ours_time = min(_cpu(ours) for _ in range(3)) / calls
    base_time = min(_cpu(base) for _ in range(3)) / calls
    return ("KalmanBias.predict, one call", f"{ours_time * 1e6:.2f} us", f"{base_time * 1e6:.2f} us (matrix product)",
            f"{base_time / ours_time:.1f}x faster")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each variant; the best counts (default 3)")
    parser.add_argument("--solution", help="solution file to rehearse (default: plan the ntnu2021 orbit first)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: icra2015, a quick plan, 1 s, one run each")
    args = parser.parse_args(argv)
    duration, repeat = (1.0, 1) if args.quick else (args.duration, max(1, args.repeat))
    solution, preset_name = _solution(args.solution, args.quick)
    with open("/proc/loadavg") as f:
        load_before = " ".join(f.read().split()[:3])
    rows = [loop_rows(solution, preset_name, duration, repeat), geometry_row("ntnu2021", 2000 if args.quick else 20000),
            kalman_row(2000 if args.quick else 20000)]
    with open("/proc/loadavg") as f:
        load_after = " ".join(f.read().split()[:3])
    print("| benchmark | ours | baseline | ratio |\n|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"load average before: {load_before}; after: {load_after}")


if __name__ == "__main__":
    main()
