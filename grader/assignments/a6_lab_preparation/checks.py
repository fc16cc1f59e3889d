"""Hidden checks of assignment 6 (lab preparation), judged by closed-loop runs.

The student writes the transverse coordinates of the lab orbit, designs the
gains ``K(tau)`` of ``v = -K (xi, y, y_d)`` on the samples of the given
linearization, and saves the solution file that the rig adapter deploys.
The gains are graded by what they do, never by comparison with a reference:

* convergence: the nominal model (exact state, torque limit) from three hidden
  perturbed starts; the transverse error must shrink at least
  :data:`REQUIRED_REDUCTION` times in :data:`PERIODS` periods without slip or
  loss of contact;
* robustness: the digital twin through the rig loop (encoder quantization,
  camera noise, latency, estimator velocities), once with the preset's camera
  and once with a noisier, slower one; the ball must roll for
  :data:`RIG_DURATION` s and the transverse error stay below :data:`ERROR_BOUND`
  over the second half;
* the solution file must load with ``load_solution`` and carry the lab orbit
  with a controller that gives a finite torque (its gains are judged above, so
  a weak controller does not cost this item too).
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from checks import mistakes as catalogue
from checks import reference as ref
from checks.core import AnswerError, graded

__all__ = ["check_transverse_coordinates", "check_convergence", "check_robustness", "check_solution_file",
           "FILE_ANSWERS", "ANSWER_OF"]

#: The anti-copy rules (stated in the notebook's first cell): the library functions that compute the graded
#: quantity; calling anything that reaches them (derived from the library's source) costs the item.
#: The gains: the periodic Riccati sweep (periodic_lqr_gains, OrbitalStabilizer.design, Solution.from_plan reach it).
DESIGN = ("butterfly_edu.stabilization.periodic_riccati",)
#: The transverse coordinates: the controller's own (orbit_start_state and the law reach them).
TRANSVERSE = ("butterfly_edu.stabilization.OrbitalStabilizer.transverse_state",
              "butterfly_edu.stabilization.OrbitalStabilizer._lookup")
#: ... but running a controller is allowed: simulate and the rig loop call its torque, which computes the
#: coordinates inside (the call graph puts them in); they return runs, not coordinates.
RUNS_A_CONTROLLER = ("butterfly_edu.simulation.simulate", "butterfly_edu.simulation.simulate_sampled",
                     "butterfly_edu.stabilization.OrbitalStabilizer.__call__",
                     "butterfly_edu.stabilization.OrbitalStabilizer.torque", "butterfly_edu.rig.loop.run_loop",
                     "butterfly_edu.rig.rehearsal.rehearse", "butterfly_edu.solution.load_solution")
#: Answers that are file paths: the tamper record keeps the file's content (see the recorder).
FILE_ANSWERS = ("solution_file",)
ANSWER_OF = {"convergence": "gains", "robustness": "gains"}

PERIODS = 4
REQUIRED_REDUCTION = 10.0
#: Offsets (theta, phi, theta_d, phi_d) from the orbit at phi = 0 (hidden from the notebook).
START_OFFSETS = ((0.05, 0.0, 0.0, 0.2), (-0.05, 0.0, 0.1, -0.2), (0.0, 0.0, -0.2, 0.25))
RIG_DURATION = 6.0
ERROR_BOUND = 1.0
RIG_START_OFFSET = (0.02, 0.0, 0.0, 0.1)
RIG_SEED = 7
CAMERAS = (
    ("the preset's camera", {}),
    ("a noisier, slower camera (1e-4 rad noise, 3.5-6.5 ms latency)",
     {"camera_accuracy": 1e-4, "camera_latency": (0.0035, 0.0065)}),
)
COMPONENTS = ("xi", "y", "y_d")


def _states(count=8, seed=20260612):
    """Seeded test states around the orbit, with phi over more than one period and negative."""
    rng = np.random.default_rng(seed)
    orbit = ref.lab_orbit()
    states = []
    for _ in range(count):
        phi = float(rng.uniform(-1.0, 3 * orbit.phi_period))
        Theta = float(orbit.vhc.derivatives(phi)[0])
        states.append((Theta + float(rng.uniform(-0.3, 0.3)), phi, float(rng.uniform(-2.0, 2.0)),
                       float(rng.uniform(0.2, 3.0))))
    return states


def _triple(value, name):
    try:
        triple = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise AnswerError(f"{name} must return three numbers (xi, y, y_d), got a {type(value).__name__}") from None
    if triple.size != 3:
        raise AnswerError(f"{name} must return three numbers (xi, y, y_d), got {triple.size}")
    if not np.all(np.isfinite(triple)):
        raise AnswerError(f"{name} returned NaN or infinity at one of the test states")
    return triple


def _values(function, name):
    return np.array([_triple(function(*state), name) for state in _states()])


def _close(a, b):
    return np.abs(a - b) <= 1e-4 * (1.0 + np.abs(b))


@graded(3, computes=TRANSVERSE, allowed=RUNS_A_CONTROLLER)
def check_transverse_coordinates(transverse_coordinates):
    if not callable(transverse_coordinates):
        raise AnswerError(f"transverse_coordinates must be a function, got a {type(transverse_coordinates).__name__}")
    answer = _values(transverse_coordinates, "transverse_coordinates")
    states = _states()
    right = np.array([ref.lab_transverse(*state) for state in states])
    correct = np.all(_close(answer, right), axis=0)
    if correct.all():
        print("✓ xi, y and y_d are correct")
        return 1.0
    for k in np.flatnonzero(~correct):
        where = int(np.flatnonzero(~_close(answer[:, k], right[:, k]))[0])
        print(f"✗ {COMPONENTS[k]} is wrong, e.g. at phi = {states[where][1]:.3f} rad")
    for mistake in catalogue.for_item("a6", "transverse_coordinates"):
        try:
            wrong = _values(mistake.produce(ref.lab_transverse, None), "mistake")
        except Exception:  # noqa: BLE001 - a mistake that cannot be built here is simply not it
            continue
        if np.all(_close(answer, wrong)):
            print(f"  hint: {mistake.message}")
            break
    return float(correct.sum()) / 3.0


# -- the gains ---------------------------------------------------------------------------
_CONTROLLERS = {}


def _controller(gains):
    """The feedback law of the student's gains on the lab orbit (cached by value)."""
    from butterfly_edu.stabilization import OrbitalStabilizer

    if isinstance(gains, (list, tuple)):
        gains = np.asarray(gains, dtype=float)
    if not isinstance(gains, np.ndarray):
        raise AnswerError(f"gains must be a numpy array of shape ({ref.LAB_SAMPLES}, 3), got a {type(gains).__name__}")
    if gains.shape != (ref.LAB_SAMPLES, 3):
        raise AnswerError(f"gains has shape {gains.shape}; it must be ({ref.LAB_SAMPLES}, 3): one row "
                          "(k_xi, k_y, k_yd) per sample of lin.tau")
    if not np.all(np.isfinite(gains.astype(float))):
        raise AnswerError("gains contains NaN or infinity")
    key = gains.astype(float).tobytes()
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = OrbitalStabilizer.from_gains(ref.planning_robot(), ref.lab_orbit(), ref.lab_linearization(),
                                                         gains.astype(float))
    return _CONTROLLERS[key]


def _orbit_state(controller, offset):
    from butterfly_edu.rig import orbit_start_state

    return np.array(orbit_start_state(controller)) + np.asarray(offset, dtype=float)


def _transverse_norm(controller, x):
    return math.sqrt(sum(v * v for v in controller.transverse_state(*x)))


@graded(2, computes=DESIGN)
def check_convergence(gains):
    from butterfly_edu.simulation import simulate

    controller = _controller(gains)
    orbit, robot = ref.lab_orbit(), ref.planning_robot()
    passed = 0
    for number, offset in enumerate(START_OFFSETS, start=1):
        start = _orbit_state(controller, offset)
        run = simulate(robot, controller, start, PERIODS * orbit.period, rtol=1e-6, atol=1e-8)
        if run.status != "completed":
            print(f"✗ start {number}: the ball stopped rolling ({run.status} at t = {run.event_time:.2f} s)")
            continue
        last = run.t >= (PERIODS - 1) * orbit.period
        final = max(_transverse_norm(controller, x) for x in zip(run.theta[last], run.phi[last], run.theta_d[last],
                                                                  run.phi_d[last]))
        reduction = _transverse_norm(controller, start) / max(final, 1e-300)
        if reduction >= REQUIRED_REDUCTION and float(np.min(run.phi_d)) > 0:
            print(f"✓ start {number}: transverse error {reduction:.0f} times smaller after {PERIODS} periods")
            passed += 1
        else:
            print(f"✗ start {number}: the transverse error shrinks only {reduction:.1f} times in {PERIODS} periods "
                  f"(at least {REQUIRED_REDUCTION:.0f} required)")
    return passed / len(START_OFFSETS)


def _twin(changes):
    from butterfly_edu.robot import ButterflyRobot

    params = ref.planning_robot().params
    if changes:
        params = params.replace(sensors=dataclasses.replace(params.sensors, **changes))
    return ButterflyRobot(params)


def _twin_run(controller, changes):
    """Run on the twin through the rig loop; ``(completed, reason, largest error over the second half)``."""
    from butterfly_edu.rig import SimRig, run_loop

    rig = SimRig(_twin(changes), _orbit_state(controller, RIG_START_OFFSET), seed=RIG_SEED)
    errors = []

    def watch(status):
        if status["t"] >= RIG_DURATION / 2 and rig.ball_on:
            errors.append(_transverse_norm(controller, rig.state))

    # lock-step: a generous wall-clock deadline, so a busy grading machine cannot stop the run
    report = run_loop(rig, controller, RIG_DURATION, deadline=1.0, handle_signals=False,
                      status_callback=watch, initial_phi_d=ref.lab_orbit().mean_speed)
    return report.ok, report.reason, max(errors, default=math.inf)


@graded(2, computes=DESIGN)
def check_robustness(gains):
    controller = _controller(gains)
    passed = 0
    for label, changes in CAMERAS:
        ok, reason, error = _twin_run(controller, changes)
        if not ok:
            print(f"✗ with {label} the run stopped: {reason}. If the model converges, the gains are too high: "
                  "high gains amplify the camera's noise and delay")
        elif error > ERROR_BOUND:
            print(f"✗ with {label} the transverse error stays large ({error:.2f} > {ERROR_BOUND})")
        else:
            print(f"✓ with {label} the ball rolls {RIG_DURATION:.0f} s, transverse error <= {error:.2f}")
            passed += 1
    return passed / len(CAMERAS)


# -- the deliverable -------------------------------------------------------------------
@graded(1)
def check_solution_file(solution_file):
    from butterfly_edu.solution import SolutionFileError, load_solution

    if not isinstance(solution_file, (str, os.PathLike)):
        raise AnswerError(f"solution_file must be the file's path (a string), got a {type(solution_file).__name__}")
    try:
        solution = load_solution(solution_file)
    except SolutionFileError as error:
        raise AnswerError(f"the rig adapter cannot load it: {error}") from None
    lab = ref.LAB_CHOICE
    if solution.robot.params.name != ref.planning_robot().params.name:
        raise AnswerError(f"the file is for preset {solution.robot.params.name!r}; the lab rig is "
                          f"{ref.planning_robot().params.name!r}")
    same_orbit = (solution.family == lab["family"]
                  and np.allclose(solution.constraint_parameters, lab["parameters"], rtol=0, atol=1e-9)
                  and abs(solution.mean_speed - lab["mean_speed"]) <= 1e-6 * lab["mean_speed"])
    if not same_orbit:
        raise AnswerError(f"the file is for another orbit ({solution.family} {tuple(solution.constraint_parameters)} "
                          f"at {solution.mean_speed:.3f} rad/s): save the solution of the lab orbit")
    # the gains' quality is graded above; here: the file deploys the lab orbit's tables as they are
    controller, orbit = solution.controller, ref.lab_orbit()
    Theta = orbit.vhc.derivatives(controller.phi)[0]
    Y = orbit.Y_spline()(np.mod(controller.phi, orbit.phi_period))
    if not (np.allclose(controller.Theta, Theta, atol=1e-6) and np.allclose(controller.Y, Y, rtol=1e-4, atol=1e-6)):
        raise AnswerError("the controller's tables of Theta(phi) and Y(phi) in the file are not the lab orbit's")
    if not math.isfinite(controller(0.0, _orbit_state(controller, RIG_START_OFFSET))):
        raise AnswerError("the controller in the file gives no finite torque near the orbit")
    print(f"✓ {os.path.basename(os.fspath(solution_file))} loads and holds the lab orbit with your controller")
    return 1.0
