"""Monte Carlo pre-flight: how often a solution keeps the ball rolling on an uncertain twin.

:func:`preflight` rehearses a solution's controller on lock-step
:class:`~butterfly_edu.rig.sim.SimRig` twins of the *lab rig's* preset (never
the parameters written in the solution file), through the same
:func:`~butterfly_edu.rig.loop.run_loop` as ``rig run``: encoder
quantization, the preset's camera (rate, noise, latency range, dropped
frames), estimated velocities, torque saturation, the current loop and the
axle friction. Each *case* perturbs the twin; each *seed* draws the sensor
noise, the start on the orbit and, for a range, the perturbed parameter.
Seeds run in parallel worker processes.

A run succeeds when the ball rolls one way for the whole run: no slip, no
lift-off, no stop by the supervisor, ``phi_d > 0`` throughout (true state) and
the torque clamped in at most ``max_saturation`` of the cycles. Each case
reports its success rate with a 95 % Wilson interval and its first failure.

The cases follow the 2021 rig's documented uncertainty (issue 14 and
``shared/design/conventions.md``): frame inertia +-20 %, rolling radius +-5 %,
Coulomb axle friction 0 to 2x the preset, ball inertia ratio
``J_b / (m R^2)`` 1.2 to 2.0 (the logs put it at about 1.24, the preset has 1.97).

Examples
--------
>>> tuple(round(bound, 4) for bound in wilson_interval(19, 20))
(0.7639, 0.9911)
>>> [case.name for case in DEFAULT_CASES][:3]
['nominal', 'J_f +20 %', 'J_f -20 %']
"""
from __future__ import annotations

import math
import multiprocessing
import os
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Case", "CaseResult", "PreflightResult", "DEFAULT_CASES", "CASES", "preflight", "summarize_runs", "wilson_interval",
           "perturbed_parameters", "run_seed", "BALL_INERTIA_RATIO_RANGE"]

#: ``J_b / (m R^2)`` of the 2021 rig's ball: its logs put it at about 1.24, the preset has 1.97.
BALL_INERTIA_RATIO_RANGE = (1.2, 2.0)


def wilson_interval(successes, runs, z=1.959963984540054):
    """Wilson score interval of a binomial proportion (95 % by default).

    Parameters
    ----------
    successes, runs : int
    z : float
        Standard normal quantile of the two-sided level.

    Returns
    -------
    (float, float)
        ``(low, high)``; ``(0, 1)`` for no runs.

    Examples
    --------
    >>> low, high = wilson_interval(50, 50)
    >>> round(low, 4), high
    (0.9287, 1.0)
    """
    if runs <= 0:
        return 0.0, 1.0
    p = successes / runs
    denominator = 1 + z * z / runs
    centre = (p + z * z / (2 * runs)) / denominator
    half = z * math.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs)) / denominator
    # The bounds are exactly 0 and 1 at the ends (the formula leaves rounding there).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == runs else min(1.0, centre + half)
    return low, high


@dataclass(frozen=True)
class Case:
    """One perturbation of the twin.

    Attributes
    ----------
    name : str
    frame_inertia : (float, float)
        Range of the factor on ``J_f``; a seed draws uniformly in it.
    rolling_radius : (float, float)
        Range of the factor on ``R`` (``r_f`` changes, ``R_b`` stays).
    coulomb : (float, float)
        Range of the factor on the Coulomb axle friction.
    ball_inertia_ratio : (float, float) or None
        Range of ``J_b / (m R^2)``; None keeps the preset's ``J_b``.
    """

    name: str
    frame_inertia: tuple = (1.0, 1.0)
    rolling_radius: tuple = (1.0, 1.0)
    coulomb: tuple = (1.0, 1.0)
    ball_inertia_ratio: tuple | None = None


DEFAULT_CASES = (
    Case("nominal"),
    Case("J_f +20 %", frame_inertia=(1.2, 1.2)),
    Case("J_f -20 %", frame_inertia=(0.8, 0.8)),
    Case("R +5 %", rolling_radius=(1.05, 1.05)),
    Case("R -5 %", rolling_radius=(0.95, 0.95)),
    Case("Coulomb 0-2x", coulomb=(0.0, 2.0)),
    Case("ball inertia 1.2-2.0", ball_inertia_ratio=BALL_INERTIA_RATIO_RANGE),
)
#: The cases by name.
CASES = {case.name: case for case in DEFAULT_CASES}


def perturbed_parameters(params, case, rng):
    """The twin's parameters for one seed of ``case`` (draws from ``rng`` for ranges).

    Returns
    -------
    (RobotParameters, dict)
        The parameters and the factors drawn, for the report.
    """
    from dataclasses import replace

    draw = {name: float(rng.uniform(*getattr(case, name))) for name in ("frame_inertia", "rolling_radius", "coulomb")}
    radius = params.rolling_radius * draw["rolling_radius"]
    if radius >= params.ball_radius:
        raise ValueError(f"case {case.name!r}: a rolling radius of {radius:.4g} m leaves no rail gap")
    changes = {
        "frame_inertia": params.frame_inertia * draw["frame_inertia"],
        "rail_half_gap": math.sqrt(params.ball_radius**2 - radius**2),
        "actuator": replace(params.actuator, coulomb_friction=params.actuator.coulomb_friction * draw["coulomb"]),
    }
    if case.ball_inertia_ratio is not None:
        draw["ball_inertia_ratio"] = float(rng.uniform(*case.ball_inertia_ratio))
        changes["ball_inertia"] = draw["ball_inertia_ratio"] * params.mass * radius**2
    else:
        # J_b is the ball's own: it stays when the rolling radius changes.
        changes["ball_inertia"] = params.ball_inertia
    return params.replace(**changes), draw


@dataclass
class CaseResult:
    """Outcome of one case over its seeds.

    Attributes
    ----------
    name : str
    runs, successes : int
    rate, low, high : float
        Success rate and its 95 % Wilson interval.
    first_failure : str or None
        The failure of the lowest failing seed, e.g. ``"seed 3: slip at t = 12.3 s, ..."``.
    failures : dict
        Failure kind (``slip``, ``lift-off``, ``rolled back``, ``saturation``, ``stopped``) -> count.
    """

    name: str
    runs: int
    successes: int
    rate: float
    low: float
    high: float
    first_failure: str | None
    failures: dict = field(default_factory=dict)

    def line(self):
        """One line: ``name  rate [low, high]  (successes/runs)  first failure``."""
        text = (f"{self.name:22s} {self.rate * 100:5.1f} % [{self.low * 100:5.1f}, {self.high * 100:5.1f}] "
                f"({self.successes}/{self.runs})")
        return text + (f"  first failure: {self.first_failure}" if self.first_failure else "")


@dataclass
class PreflightResult:
    """Per-case results of :func:`preflight`.

    Attributes
    ----------
    cases : list of CaseResult
    duration : float
        Simulated seconds per run.
    seeds : int
    wall_time : float
        Wall-clock seconds of the whole Monte Carlo.
    processes : int
    runs : list of dict
        Every run's outcome (case, seed, success, kind, detail, draw, saturation, min_phi_d).
    """

    cases: list
    duration: float
    seeds: int
    wall_time: float
    processes: int
    runs: list

    def ok(self, min_rate=0.95):
        """True if every case's success rate is at least ``min_rate``."""
        return all(case.rate >= min_rate for case in self.cases)

    @property
    def worst(self):
        """The case with the lowest success rate (the first of equals)."""
        return min(self.cases, key=lambda case: case.rate)

    def lines(self):
        """One line per case, ready to print."""
        return [case.line() for case in self.cases]


# -- one run ----------------------------------------------------------------------------------
def _failure_kind(report, rig, min_phi_d, saturation, max_saturation):
    from .base import Fault

    if rig.fall_reason is not None:
        kind = "slip" if rig.fall_reason.startswith("slip") else "lift-off"
        return kind, rig.fall_reason
    if not report.ok:
        if report.faults & int(Fault.SLIP):
            return "slip", report.reason
        if report.faults & int(Fault.CONTACT_LOST):
            return "lift-off", report.reason
        return "stopped", report.reason
    if min_phi_d <= 0:
        return "rolled back", f"phi_d fell to {min_phi_d:.3f} rad/s"
    if saturation > max_saturation:
        return "saturation", f"torque clamped in {saturation * 100:.1f} % of the cycles (allowed {max_saturation * 100:g} %)"
    return None, ""


def run_seed(solution, rig_params, case, seed, duration, max_saturation=0.05, estimator_options=None):
    """One rehearsal: ``case`` drawn with ``seed``, ``duration`` s lock-step on the twin.

    The start is on the planned orbit at a random phi, 0-0.01 rad off in theta
    and up to 3 % off in phi_d. The controller's integral state is reset first.
    The twin has the drawn parameters; the loop's estimator has the lab's model,
    ``solution.lab_model(rig_params)`` (the unperturbed preset with the design
    ball), as on the real rig, which does not tell the controller its true ball.

    Returns
    -------
    dict
        ``success``, ``kind`` (None or the failure), ``detail``, ``draw``,
        ``saturation``, ``min_phi_d``, ``ran`` (s), ``seed``, ``case``.
    """
    from ..robot import ButterflyRobot
    from .loop import orbit_speed_prior, orbit_start_state, run_loop
    from .sim import SimRig

    rng = np.random.default_rng([int(seed), 0xB077E])
    params, draw = perturbed_parameters(rig_params, case, rng)
    controller = solution.controller
    if hasattr(controller, "reset"):
        controller.reset()
    theta, phi, theta_d, phi_d = orbit_start_state(solution, float(rng.uniform(0.0, solution.phi_period)))
    start = (theta + float(rng.uniform(-0.01, 0.01)), phi, theta_d, phi_d * float(rng.uniform(0.97, 1.03)))
    rig = SimRig(ButterflyRobot(params), start, seed=int(rng.integers(2**31)))
    lowest = [math.inf]
    torque_of = controller.torque
    transverse = getattr(controller, "transverse_state", None)

    class Watched:
        """The controller, with the true phi_d watched at every call (the twin knows it)."""

        def torque(self, *x):
            true_phi_d = rig.state[3] if rig.ball_on else lowest[0]
            if true_phi_d < lowest[0]:
                lowest[0] = true_phi_d
            return torque_of(*x)

        if transverse is not None:
            def transverse_state(self, *x):
                return transverse(*x)

    # Lock-step: a generous wall-clock deadline, so a busy machine cannot change the outcome.
    report = run_loop(rig, Watched(), duration, deadline=1.0, handle_signals=False,
                      initial_phi_d=orbit_speed_prior(controller, solution.mean_speed),
                      estimator_options=estimator_options, model=solution.lab_model(rig_params))
    kind, detail = _failure_kind(report, rig, lowest[0], report.saturation_share, max_saturation)
    return {"case": case.name, "seed": int(seed), "success": kind is None, "kind": kind, "detail": detail,
            "draw": draw, "saturation": float(report.saturation_share), "min_phi_d": float(lowest[0]),
            "ran": float(report.duration)}


# -- the Monte Carlo --------------------------------------------------------------------------
_WORK = {}


def _work(task):
    index, seed = task
    work = _WORK
    return run_seed(work["solution"], work["params"], work["cases"][index], seed, work["duration"],
                    work["max_saturation"], work.get("estimator_options"))


def _rig_parameters(rig_preset):
    from ..parameters import RobotParameters, preset

    if isinstance(rig_preset, RobotParameters):
        return rig_preset
    if hasattr(rig_preset, "params") and isinstance(rig_preset.params, RobotParameters):
        return rig_preset.params
    return preset(str(rig_preset))


def summarize_runs(outcomes, cases):
    """Per-case :class:`CaseResult` of run outcomes (the dicts of ``PreflightResult.runs``), in the order of ``cases``.

    Examples
    --------
    >>> runs = [{"case": "nominal", "seed": s, "success": s != 1, "kind": "slip", "detail": "at 1.0 s"} for s in range(3)]
    >>> (result,) = summarize_runs(runs, [DEFAULT_CASES[0]])
    >>> result.successes, result.runs, result.first_failure
    (2, 3, 'seed 1: slip: at 1.0 s')
    """
    results = []
    for case in cases:
        runs = sorted((o for o in outcomes if o["case"] == case.name), key=lambda o: o["seed"])
        successes = sum(o["success"] for o in runs)
        low, high = wilson_interval(successes, len(runs))
        failures: dict = {}
        for o in runs:
            if not o["success"]:
                failures[o["kind"]] = failures.get(o["kind"], 0) + 1
        first = next((f"seed {o['seed']}: {o['kind']}: {o['detail']}" for o in runs if not o["success"]), None)
        results.append(CaseResult(case.name, len(runs), successes, successes / len(runs) if runs else 0.0, low, high,
                                  first, failures))
    return results


def preflight(solution, rig_preset="ntnu2021", seeds=4, duration=20.0, processes=2, cases=None, base_seed=0,
              max_saturation=0.05, estimator_options=None):
    """Monte Carlo rehearsal of a solution over the rig's parameter uncertainty.

    Parameters
    ----------
    solution : Solution or path
        Its controller is used as it is; its own physical parameters are not:
        the twin is built from ``rig_preset``.
    rig_preset : str, RobotParameters or ButterflyRobot
        The lab rig (a course setting): ``"ntnu2021"`` by default.
    seeds : int
        Runs per case.
    duration : float
        Simulated seconds per run.
    processes : int
        Worker processes (``fork``); 1 runs in this process.
    cases : sequence of Case or str, optional
        Default :data:`DEFAULT_CASES`; names pick from :data:`CASES`.
    base_seed : int
        Seed ``k`` of a case is ``base_seed + k``.
    max_saturation : float
        Largest share of clamped torque commands a successful run may have.
    estimator_options : dict, optional
        Overrides of the loop's default estimator (:func:`~butterfly_edu.rig.loop.run_loop`).

    Returns
    -------
    PreflightResult

    Examples
    --------
    >>> import butterfly_edu as be
    >>> from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
    >>> from butterfly_edu.solution import Solution
    >>> from butterfly_edu.stabilization import OrbitalStabilizer
    >>> robot = be.ButterflyRobot.preset("icra2015")
    >>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.08), mean_speed=2.0)
    >>> solution = Solution.from_orbit(robot, "nearly_level", (0.08,), orbit,
    ...                                OrbitalStabilizer.design(robot, orbit, samples=100))
    >>> result = preflight(solution, "icra2015", seeds=1, duration=1.0, processes=1, cases=["nominal"])
    >>> result.cases[0].runs, result.cases[0].successes
    (1, 1)
    """
    from ..solution import Solution, load_solution

    if not isinstance(solution, Solution):
        solution = load_solution(solution)
    params = _rig_parameters(rig_preset)
    chosen = list(DEFAULT_CASES if cases is None else cases)
    for i, case in enumerate(chosen):
        if isinstance(case, str):
            if case not in CASES:
                raise ValueError(f"unknown pre-flight case {case!r}; known cases are {list(CASES)}")
            chosen[i] = CASES[case]
    seeds, duration, processes = int(seeds), float(duration), max(1, int(processes))
    if seeds < 1 or not duration > 0:
        raise ValueError(f"seeds must be >= 1 and duration > 0, got seeds = {seeds}, duration = {duration}")
    tasks = [(index, base_seed + k) for k in range(seeds) for index in range(len(chosen))]
    started = time.perf_counter()
    _WORK.update(solution=solution, params=params, cases=chosen, duration=duration, max_saturation=max_saturation,
                 estimator_options=estimator_options)
    try:
        if processes == 1 or len(tasks) == 1:
            outcomes = [_work(task) for task in tasks]
        else:
            # fork: the workers inherit the solution (no pickling of the model), one task at a time
            context = multiprocessing.get_context("fork")
            with context.Pool(min(processes, len(tasks), os.cpu_count() or 1)) as pool:
                outcomes = pool.map(_work, tasks, chunksize=1)
    finally:
        _WORK.clear()
    wall = time.perf_counter() - started
    return PreflightResult(summarize_runs(outcomes, chosen), duration, seeds, wall, processes, outcomes)
