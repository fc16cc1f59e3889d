"""Hidden checks of assignment 6 (lab preparation), judged by closed-loop runs on the lab rig's preset.

The lab rig is the course setting ``$BUTTERFLY_EDU_RIG_PRESET`` (ntnu2021 by default,
:func:`checks.reference.lab_preset`), the one ``butterfly-edu rig check`` and ``rig run`` use. The
student writes the transverse coordinates of the lab orbit, designs the gains ``K(tau)`` of
``v = -K (xi, y, y_d, z)`` (``z = int y dphi``, integral action) on the samples of the given
linearization, and saves the solution file that the rig adapter deploys. The gains are graded by
what they do, never by comparison with a reference, and each run is judged by the first
requirement it breaks (the message names it; the notebook's cell 5 states every one, with its
number):

* convergence: the nominal model (exact state, torque limit, no axle friction: no feedforward)
  from three hidden perturbed starts (:data:`START_OFFSETS`, one slowed by 0.2 rad/s): no slip or
  loss of contact, ``phi_d > 0`` throughout, and the transverse error shrinks at least
  :data:`REQUIRED_REDUCTION` times in :data:`PERIODS` periods;
* robustness: :func:`butterfly_edu.rig.rehearsal.rehearse` on the lab rig's twin through the rig
  loop, with the rig's camera and a degraded one (:func:`~butterfly_edu.rig.rehearsal.cameras`),
  with the identified friction fed forward: the run lasts :data:`RIG_DURATION` s (no slip,
  lift-off or stop), ``phi_d > 0`` throughout, and the transverse error stays at most
  :data:`ERROR_BOUND` over the second half. The notebook rehearses with the same function;
* the solution file must load with ``load_solution``, be for the lab rig and the lab orbit, and
  carry the deployed controller (integral action, the rig's friction fed forward, a finite torque);
  its gains' quality is graded above, so a weak controller does not cost this item too.
"""
from __future__ import annotations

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
                     "butterfly_edu.rig.rehearsal.rehearse", "butterfly_edu.solution.load_solution",
                     # the lab rig's parameters: its preset file's read looks like a rig's read() to the graph
                     "butterfly_edu.rig.cli.rig_parameters")
#: Answers that are file paths: the tamper record keeps the file's content (see the recorder).
FILE_ANSWERS = ("solution_file",)
ANSWER_OF = {"convergence": "gains", "robustness": "gains"}

PERIODS = 6
REQUIRED_REDUCTION = 10.0
#: Offsets (theta, phi, theta_d, phi_d) from the orbit at phi = 0 (the statement gives their size, not them).
START_OFFSETS = ((0.05, 0.0, 0.0, 0.2), (-0.05, 0.0, 0.1, -0.2), (0.03, 0.0, -0.1, 0.2))
#: The model runs: RK45 at these tolerances (0.8 s of CPU for 6 periods; DOP853 at 1e-6 took 3.4 s and gave
#: the same verdicts: on the c = 0.0096 orbit the library design's reductions were 40/12 (RK45) against 44/12,
#: the differences within the integrator's floor of about 0.015 in xi).
MODEL_TOLERANCES = {"method": "RK45", "rtol": 1e-6, "atol": 1e-8}
RIG_DURATION = 6.0
#: Largest transverse error |(xi, y, y_d)| over the second half of a twin run; the master's is 0.43-1.90 on
#: ntnu2021 (seeds 7-11, both cameras), gains x0.2 reach 6-7 (tests/test_grader_checks.py).
ERROR_BOUND = 4.0
RIG_START_OFFSET = (0.02, 0.0, 0.0, 0.1)
RIG_SEED = 7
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


def _gain_table(gains):
    """The student's gains as a float array of shape (LAB_SAMPLES, 4), or a one-line AnswerError."""
    if isinstance(gains, (list, tuple)):
        try:
            gains = np.asarray(gains, dtype=float)
        except (TypeError, ValueError):
            raise AnswerError("gains must be a numpy array of numbers") from None
    if not isinstance(gains, np.ndarray):
        raise AnswerError(f"gains must be a numpy array of shape ({ref.LAB_SAMPLES}, 4), got a {type(gains).__name__}")
    if gains.shape == (ref.LAB_SAMPLES, 3):
        raise AnswerError(f"gains has 3 columns; it must be ({ref.LAB_SAMPLES}, 4): (k_xi, k_y, k_yd, k_z) with "
                          "k_z the gain of the integral state z (lin has four states)")
    if gains.shape != (ref.LAB_SAMPLES, 4):
        raise AnswerError(f"gains has shape {gains.shape}; it must be ({ref.LAB_SAMPLES}, 4): one row "
                          "(k_xi, k_y, k_yd, k_z) per sample of lin.tau")
    try:
        gains = gains.astype(float)
    except (TypeError, ValueError):
        raise AnswerError("gains must hold numbers") from None
    if not np.all(np.isfinite(gains)):
        raise AnswerError("gains contains NaN or infinity")
    return gains


def _controller(gains, friction):
    """The feedback law of the student's gains on the lab orbit, as ``controller_of`` deploys it (cached by value)."""
    from butterfly_edu.stabilization import DEFAULT_INTEGRAL_LIMIT, OrbitalStabilizer

    gains = _gain_table(gains)
    key = (ref.lab_preset(), bool(friction), gains.tobytes())
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = OrbitalStabilizer.from_gains(
            ref.lab_robot(), ref.lab_orbit(), ref.lab_linearization(), gains, integral_limit=DEFAULT_INTEGRAL_LIMIT,
            friction_feedforward=ref.lab_friction() if friction else (0.0, 0.0))
    controller = _CONTROLLERS[key]
    controller.reset()
    return controller


def _orbit_state(controller, offset):
    from butterfly_edu.rig import orbit_start_state

    return np.array(orbit_start_state(controller)) + np.asarray(offset, dtype=float)


def _transverse_norm(controller, x):
    return math.sqrt(sum(v * v for v in controller.transverse_state(*x)))


def model_verdict(controller, offset):
    """``(passed, message)`` of one start on the nominal model, by the first requirement it breaks."""
    from butterfly_edu.simulation import simulate

    orbit, robot = ref.lab_orbit(), ref.lab_robot()
    controller.reset()
    start = _orbit_state(controller, offset)
    run = simulate(robot, controller, start, PERIODS * orbit.period, **MODEL_TOLERANCES)
    stopped = ""
    if run.status != "completed":
        stopped = f"the ball {'slipped' if run.status == 'slip' else 'lost contact'} ({run.message})"
    slowest = float(np.min(run.phi_d))
    if not slowest > 0:  # first in time: a ball that rolls back and then slips, rolled back
        when = float(run.t[int(np.flatnonzero(run.phi_d <= 0)[0])])
        return False, (f"the ball rolled back at t = {when:.2f} s (slowest phi_d {slowest:.2f} rad/s; phi_d > 0 is "
                       f"required throughout{'; then: ' + stopped if stopped else ''})")
    if stopped:
        return False, f"{stopped}: no slip or loss of contact is required"
    last = run.t >= (PERIODS - 1) * orbit.period
    final = max(_transverse_norm(controller, x) for x in zip(run.theta[last], run.phi[last], run.theta_d[last],
                                                              run.phi_d[last]))
    reduction = _transverse_norm(controller, start) / max(final, 1e-300)
    if reduction < REQUIRED_REDUCTION:
        return False, (f"the transverse error shrinks only {reduction:.1f} times in {PERIODS} periods (at least "
                       f"{REQUIRED_REDUCTION:.0f} required)")
    return True, f"the transverse error is {reduction:.0f} times smaller after {PERIODS} periods"


@graded(6, computes=DESIGN)
def check_convergence(gains):
    controller = _controller(gains, friction=False)
    passed = 0
    for number, offset in enumerate(START_OFFSETS, start=1):
        ok, message = model_verdict(controller, offset)
        print(f"{'✓' if ok else '✗'} start {number} on the model: {message}")
        passed += ok
    return passed / len(START_OFFSETS)


def twin_verdict(controller, params):
    """``(passed, message)`` of one rehearsal on the twin of ``params``, by the first requirement it breaks."""
    from butterfly_edu.rig.rehearsal import rehearse

    rehearsal = rehearse(controller, params, offset=RIG_START_OFFSET, duration=RIG_DURATION, seed=RIG_SEED)
    broken = rehearsal.first_violation(ERROR_BOUND)
    if broken is None:
        return True, (f"the ball rolls {RIG_DURATION:.0f} s, slowest phi_d {rehearsal.min_phi_d:.2f} rad/s, "
                      f"transverse error <= {rehearsal.error:.2f} over the second half")
    if not rehearsal.completed:
        broken += ". If the model converges, the gains may be too high: high gains amplify the camera's noise and delay"
    return False, broken


@graded(8, computes=DESIGN)
def check_robustness(gains):
    from butterfly_edu.rig.rehearsal import cameras

    controller = _controller(gains, friction=True)
    runs = cameras(ref.lab_robot().params)
    passed = 0
    for label, params in runs:
        ok, message = twin_verdict(controller, params)
        print(f"{'✓' if ok else '✗'} with {label}: {message}")
        passed += ok
    return passed / len(runs)


# -- the deliverable -------------------------------------------------------------------
@graded(3)
def check_solution_file(solution_file):
    """1 point each: the file loads and is for the lab rig; it holds the lab orbit; it deploys the controller."""
    from butterfly_edu.solution import SolutionFileError, load_solution

    if not isinstance(solution_file, (str, os.PathLike)):
        raise AnswerError(f"solution_file must be the file's path (a string), got a {type(solution_file).__name__}")
    try:
        solution = load_solution(solution_file)
    except SolutionFileError as error:
        raise AnswerError(f"the rig adapter cannot load it: {error}") from None
    lab, rig = ref.lab_choice(), ref.lab_preset()
    if solution.robot.params.name != rig:
        raise AnswerError(f"the file is for preset {solution.robot.params.name!r}; the lab rig is {rig!r} "
                          "(rig run refuses a file planned for another rig)")
    name = os.path.basename(os.fspath(solution_file))
    print(f"✓ {name} loads and is for the lab rig ({rig})")
    score = 1.0
    controller, orbit = solution.controller, ref.lab_orbit()
    same_orbit = (solution.family == lab["family"]
                  and np.allclose(solution.constraint_parameters, lab["parameters"], rtol=0, atol=1e-9)
                  and abs(solution.mean_speed - lab["mean_speed"]) <= 1e-6 * lab["mean_speed"])
    if not same_orbit:
        print(f"✗ the file is for another orbit ({solution.family} {tuple(solution.constraint_parameters)} "
              f"at {solution.mean_speed:.3f} rad/s): save the solution of the lab orbit")
    else:
        Theta = orbit.vhc.derivatives(controller.phi)[0]
        Y = orbit.Y_spline()(np.mod(controller.phi, orbit.phi_period))
        if not (np.allclose(controller.Theta, Theta, atol=1e-6) and np.allclose(controller.Y, Y, rtol=1e-4, atol=1e-6)):
            print("✗ the controller's tables of Theta(phi) and Y(phi) in the file are not the lab orbit's")
        else:
            print("✓ it holds the lab orbit")
            score += 1.0
    # the gains' quality is graded above; here: the file deploys them as controller_of does
    feedforward = tuple(getattr(controller, "friction_feedforward", (0.0, 0.0)))
    if controller.gains.shape[1] != 4 or getattr(controller, "integral_limit", None) is None:
        print("✗ the controller in the file has no integral action: save controller_of(gains) with your 4-column gains")
    elif not np.allclose(feedforward, ref.lab_friction(), rtol=1e-9, atol=0.0):
        print(f"✗ the controller in the file feeds forward the friction {feedforward}, not the lab rig's "
              f"{ref.lab_friction()}: save controller_of(gains)")
    elif not math.isfinite(controller(0.0, _orbit_state(controller, RIG_START_OFFSET))):
        print("✗ the controller in the file gives no finite torque near the orbit")
    else:
        print("✓ it deploys your controller with integral action and the rig's friction fed forward")
        score += 1.0
    return score / 3.0
