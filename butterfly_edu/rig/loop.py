"""The control loop: measure, estimate, supervise, control, command, log.

:func:`run_loop` runs a solution (or any controller) on a rig at a fixed
rate: in real time against a real-time rig (it sleeps to each tick and
measures its own wake-up jitter and overruns), or lock-step against a
lock-step :class:`~butterfly_edu.rig.sim.SimRig` (one ``advance`` per cycle,
as fast as possible). Each cycle:

1. ``rig.read()``, the raw measurement;
2. :class:`~butterfly_edu.rig.estimation.StateEstimator`, the state (on a
   real-time rig told the torque that really acted, and predicted ahead to
   when this cycle's command will act: :mod:`~butterfly_edu.rig.timing`);
3. :class:`~butterfly_edu.rig.safety.SafetySupervisor`, stop on a rig fault,
   a lost ball or overspeed;
4. the controller under :class:`~butterfly_edu.rig.safety.ControllerGuard`,
   stop on an exception, NaN/inf or a missed deadline;
5. ``rig.write()`` of the clamped torque (zero in the same cycle on any stop).

Ctrl-C and SIGTERM (when run in the main thread) end the run with zero
torque. The log (``.npz``, see :data:`LOG_FIELDS`) is written in a
``finally`` block, so it exists also when the run stops or fails.

Examples
--------
>>> from butterfly_edu.rig.sim import SimRig
>>> from butterfly_edu.rig.loop import run_loop
>>> rig = SimRig("icra2015", initial_state=(0.0, 0.0, 0.0, 0.0), seed=0)
>>> report = run_loop(rig, lambda theta, phi, theta_d, phi_d: 0.0, duration=0.2, deadline=0.05)
>>> report.status, report.cycles
('completed', 200)
>>> report = run_loop(SimRig("icra2015"), lambda *x: 1 / 0, duration=0.2, deadline=0.05)
>>> report.status, report.reason
('stopped', 'controller raised ZeroDivisionError: division by zero')
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .base import Fault
from .estimation import StateEstimator
from .safety import ControllerGuard, SafetyLimits, SafetySupervisor
from .timing import CommandTiming

#: Random-walk intensity of the default estimator's frame-acceleration bias (rad/s^2 per sqrt(s)):
#: a frame inertia 20 % off moves the bias by ~20 rad/s^2 within the orbit's 0.1 s fast phase.
#: 30, 300 and 3000 all kept the ntnu2021 twin rolling; 300 is in the middle (docs/robustness.md).
FRAME_BIAS_STD = 300.0
#: Standard deviation (rad/s) of the estimator's prior ball speed when it is the orbit's own speed.
ORBIT_PRIOR_STD = 0.2


__all__ = ["RunReport", "run_loop", "resolve_controller", "controller_model", "orbit_start_state", "LOG_FIELDS",
           "load_log", "orbit_speed_prior", "FRAME_BIAS_STD"]

#: Per-cycle arrays of a run log, with their meaning.
LOG_FIELDS = {
    "t": "rig time at the measurement (s)",
    "wall": "wall clock at the start of the cycle, relative to the first (s)",
    "lateness": "wake-up time minus the scheduled tick (s); 0 in lock-step",
    "compute_time": "wall time from the measurement to the command (s)",
    "controller_time": "wall time of the controller call (s)",
    "seq": "measurement sequence number",
    "encoder": "encoder counts",
    "camera_seq": "camera frame number",
    "camera_valid": "camera frame shows the ball",
    "camera_x": "ball x in the world (m)",
    "camera_y": "ball y in the world (m)",
    "camera_time": "arrival time of the camera frame (s)",
    "torque_measured": "torque reported by the drive (N m, NaN if none)",
    "rig_faults": "Fault bit mask reported by the rig",
    "theta_hat": "estimated theta (rad)",
    "phi_hat": "estimated phi, latency-compensated (rad)",
    "theta_d_hat": "estimated theta_d (rad/s)",
    "phi_d_hat": "estimated phi_d (rad/s)",
    "ball_age": "age of the ball information (s)",
    "horizon": "prediction of the controller's state: from the measurement to when the command acts (s)",
    "demand": "torque the controller asked for (N m)",
    "command": "torque sent to the rig after the supervisor (N m)",
    "true_state": "(N, 4) true (theta, phi, theta_d, phi_d) when the rig knows it (SimRig), else NaN",
    "transverse": "(N, 3) transverse coordinates (xi, y, y_d) of the estimate, when the controller defines them",
}


@dataclass
class RunReport:
    """What happened in a run.

    Attributes
    ----------
    status : str
        ``"completed"``, ``"stopped"`` (the supervisor stopped it),
        ``"interrupted"`` (Ctrl-C/SIGTERM) or ``"error"`` (the loop itself failed).
    reason : str
    faults : int
        :class:`~butterfly_edu.rig.base.Fault` mask at the stop.
    cycles : int
    duration : float
        Rig time covered (s).
    overruns : int
        Cycles whose work ended after the next tick (real time), or that took
        longer than a period of wall time (lock-step: would overrun in real time).
    lateness_p50, lateness_p99 : float
        Wake-up jitter (s).
    compute_p99 : float
        Measurement-to-command time, 99th percentile (s).
    saturation_share : float
        Share of controller cycles whose demand was clamped.
    log_path : str or None
    solution_sha256 : str
    """

    status: str
    reason: str
    faults: int
    cycles: int
    duration: float
    overruns: int
    lateness_p50: float
    lateness_p99: float
    compute_p99: float
    saturation_share: float
    log_path: str | None
    solution_sha256: str
    extra: dict = field(default_factory=dict)

    @property
    def ok(self):
        """True for a completed run."""
        return self.status == "completed"

    def summary(self):
        """A few lines for a terminal."""
        return (
            f"run {self.status}: {self.reason}\n"
            f"  {self.cycles} cycles, {self.duration:.3f} s, faults {Fault(self.faults).describe()}\n"
            f"  jitter p50 {self.lateness_p50 * 1e6:.0f} us, p99 {self.lateness_p99 * 1e6:.0f} us, "
            f"overruns {self.overruns}, measurement-to-command p99 {self.compute_p99 * 1e6:.0f} us\n"
            f"  torque saturated {self.saturation_share * 100:.1f} % of the time"
            + (f"\n  log: {self.log_path}" if self.log_path else "")
        )


def resolve_controller(solution_or_controller):
    """``(torque_function, controller_object, solution, sha256)`` from a path, Solution, controller or callable.

    The sha256 is the solution file's (for a path), of the Solution's
    canonical JSON (for a Solution object), or ``""``.
    """
    from ..solution import Solution, load_solution

    item = solution_or_controller
    if isinstance(item, (str, os.PathLike)):
        data = Path(item).read_bytes()
        solution = load_solution(item)
        return solution.controller.torque, solution.controller, solution, hashlib.sha256(data).hexdigest()
    if isinstance(item, Solution):
        text = json.dumps(item.to_dict(), sort_keys=True, allow_nan=False).encode()
        return item.controller.torque, item.controller, item, hashlib.sha256(text).hexdigest()
    if hasattr(item, "torque") and callable(item.torque):
        return item.torque, item, None, ""
    if callable(item):
        return item, None, None, ""
    raise TypeError(f"expected a solution file, Solution, an object with torque(theta, phi, theta_d, phi_d) or a "
                    f"callable, got {type(item).__name__}")


def controller_model(model=None, solution=None, controller=None, rig=None):
    """The model of the rig that the controller side (the loop's estimator) uses, or None.

    One rule for every run, on the twin as on the real rig: an explicit ``model``; else the
    solution's :meth:`~butterfly_edu.solution.Solution.lab_model` (its preset with the design
    ball); else a controller's ``robot`` with its ``design_ball_inertia_ratio``; else (a bare
    callable, no model of its own) ``rig.robot``. A twin's true parameters are never taken when
    the solution or controller has a model: a Monte Carlo twin is perturbed, the lab's model is not.

    Parameters
    ----------
    model : ButterflyRobot or RobotParameters, optional
    solution : Solution, optional
    controller : object, optional
    rig : Rig, optional

    Returns
    -------
    ButterflyRobot or None
    """
    from ..parameters import RobotParameters
    from ..robot import ButterflyRobot
    from ..stabilization import design_ball_robot

    if model is not None:
        return ButterflyRobot(model) if isinstance(model, RobotParameters) else model
    if solution is not None:
        return solution.lab_model()
    robot = getattr(controller, "robot", None)
    if isinstance(robot, ButterflyRobot):
        return design_ball_robot(robot, getattr(controller, "design_ball_inertia_ratio", None))
    return getattr(rig, "robot", None)


def orbit_start_state(solution, phi=0.0):
    """``(theta, phi, theta_d, phi_d)`` on the planned orbit at ``phi`` of a Solution or an OrbitalStabilizer.

    Read through the controller's public ``transverse_state``: its coordinates
    ``(phi_d^2 - Y(phi), theta - Theta(phi), theta_d - Theta'(phi) phi_d)``
    give ``Y`` and ``Theta`` at rest and ``Theta'`` at ``phi_d = 1``; the
    state's transverse coordinates are therefore zero.
    """
    controller = solution.controller if hasattr(solution, "controller") else solution
    phi = float(phi)
    minus_Y, minus_Theta, _ = controller.transverse_state(0.0, phi, 0.0, 0.0)
    Y, Theta = -minus_Y, -minus_Theta
    Theta_1 = -controller.transverse_state(0.0, phi, 0.0, 1.0)[2]
    phi_d = math.sqrt(max(Y, 0.0))
    return (Theta, phi, Theta_1 * phi_d, phi_d)


def orbit_speed_prior(controller, typical):
    """The estimator's prior ball speed: the orbit's at the first measured phi, ``sqrt(Y(phi))``.

    A run starts near the orbit; the mean speed is a poor prior where the
    orbit is fast or slow (ntnu2021 reference: 1.5-2.7 rad/s along it; from
    the mean speed the filter's first phi_d was 0.7 rad/s off, and the
    feedback acted on it). ``typical`` (e.g. the mean speed) is kept as the
    function's ``typical`` attribute and returned where ``Y(phi) <= 0``.

    Examples
    --------
    >>> class Orbit:
    ...     def transverse_state(self, theta, phi, theta_d, phi_d):
    ...         return phi_d**2 - (4.0 + phi), 0.0, 0.0
    >>> prior = orbit_speed_prior(Orbit(), 2.0)
    >>> prior(0.0), prior(-5.0), prior.typical
    (2.0, 2.0, 2.0)
    >>> round(prior(5.0), 3)
    3.0
    """
    def prior(phi):
        return math.sqrt(max(-controller.transverse_state(0.0, phi, 0.0, 0.0)[0], 0.0)) or typical

    prior.typical = typical
    return prior


def _percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else 0.0


class _Interrupts:
    """SIGINT/SIGTERM set a flag instead of raising (main thread only)."""

    def __init__(self, enabled):
        self.name = None
        self._previous = {}
        self.enabled = enabled and threading.current_thread() is threading.main_thread()

    def __enter__(self):
        if self.enabled:
            for number in (signal.SIGINT, signal.SIGTERM):
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def _handle(self, number, frame):
        self.name = signal.Signals(number).name

    def __exit__(self, *exc):
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        return False


def run_loop(rig, solution_or_controller, duration, rate=1000.0, log_path=None, deadline=None, limits=None,
             estimator=None, status_callback=None, status_interval=0.1, handle_signals=True, initial_phi_d=None,
             estimator_options=None, model=None):
    """Run a controller on a rig for ``duration`` seconds at ``rate`` Hz.

    Parameters
    ----------
    rig : Rig
        Opened here if it is not open yet (and then closed at the end). Its
        declared capabilities (:class:`~butterfly_edu.rig.base.Rig`) are used
        as they are: ``state`` logged when ``has_true_state``, ``fall_reason``
        kept in the report. A twin's ``robot`` (its true, perhaps perturbed,
        parameters) is not the estimator's model: see ``model``.
    solution_or_controller : path, Solution, controller or callable
        See :func:`resolve_controller`; called with the estimated
        ``(theta, phi, theta_d, phi_d)``. A controller with a ``reset()``
        method is reset first.
    duration : float
        Seconds of rig time.
    rate : float
        Loop rate (Hz).
    log_path : path, optional
        Where to write the ``.npz`` log.
    deadline : float, optional
        Longest controller call (s); default one loop period.
    limits : SafetyLimits, optional
        Default: the rig's torque limit and the default speed limits.
    estimator : StateEstimator, optional
    status_callback : callable(dict), optional
        Called every ``status_interval`` s of rig time with
        ``t, phi, transverse, torque, overruns``; the first call waits for
        the estimator's first phi (at most one interval), so ``phi`` is NaN
        and ``transverse`` None only while no camera frame has shown the ball.
    handle_signals : bool
        Turn SIGINT/SIGTERM into a safe stop (main thread only).
    initial_phi_d : float or callable(phi), optional
        Prior ball speed of the estimator; default the orbit's speed at the first
        measured phi (:func:`orbit_speed_prior`) for a controller with an orbit, else the
        solution's mean speed, else 0.
    estimator_options : dict, optional
        Keyword arguments of the default estimator's :class:`StateEstimator` to override,
        e.g. ``{"frame_bias_std": None}`` for the estimator before issue 14's frame-bias state.
    model : ButterflyRobot or RobotParameters, optional
        The controller side's model of the rig, which the default estimator uses
        (:func:`controller_model`): default the solution's lab model
        (:meth:`~butterfly_edu.solution.Solution.lab_model`: its preset with the design
        ball), else the controller's own robot with its design ball; only a bare
        callable, which declares no model, falls back to the rig's ``robot``.

    Returns
    -------
    RunReport
    """
    torque_fn, controller, solution, sha256 = resolve_controller(solution_or_controller)
    duration, rate = float(duration), float(rate)
    if not duration > 0 or not rate > 0:
        raise ValueError(f"duration and rate must be > 0, got duration = {duration}, rate = {rate}")
    if callable(getattr(controller, "reset", None)):
        # A controller with memory (the integral state) starts every run from zero, not from where
        # the previous run on the same object left it (a lab session runs one solution many times).
        controller.reset()
    spec = rig.spec
    period = 1.0 / rate
    cycles = int(round(duration * rate))
    realtime = spec.realtime
    if estimator is None:
        robot = controller_model(model, solution, controller, rig)
        prior = initial_phi_d if initial_phi_d is not None else (solution.mean_speed if solution is not None else 0.0)
        if initial_phi_d is None and hasattr(controller, "transverse_state"):
            prior = orbit_speed_prior(controller, prior)
        speed = prior.typical if callable(prior) else prior
        accuracy = 1e-4
        if robot is not None:
            sensors = robot.params.sensors
            # A latency that varies from frame to frame smears phi by phi_d * spread: count it as
            # camera noise (uniform spread, std = width / sqrt 12), or the filter trusts late frames.
            spread = (sensors.camera_latency[1] - sensors.camera_latency[0]) / math.sqrt(12.0)
            accuracy = math.hypot(sensors.camera_accuracy, 0.09 * abs(speed) * spread)
        options = dict(frame_inertia=robot.params.frame_inertia if robot is not None else None,
                       camera_accuracy=accuracy, theta_accel_std=5.0, phi_accel_std=5.0, initial_phi_d=prior,
                       robot=robot, frame_bias_std=FRAME_BIAS_STD,
                       # The orbit's own speed is a prior worth trusting (a start near the orbit).
                       initial_phi_d_std=ORBIT_PRIOR_STD if callable(prior) else 1.0)
        options.update(estimator_options or {})
        estimator = StateEstimator(spec, **options)
    limits = limits or SafetyLimits(torque_limit=spec.torque_limit)
    supervisor = SafetySupervisor(limits, 1.0 / spec.camera_rate)
    guard = ControllerGuard(period if deadline is None else deadline)
    truth = rig.has_true_state
    # A real-time rig applies a command after the measurement it answers: the controller gets the
    # state predicted to that moment (on a lock-step twin the command acts at the measurement, unless
    # the rig says it acts at its next cycle; its clock is then the rig's own).
    delayed = realtime or rig.applies_commands_at_next_cycle
    timing = CommandTiming(spec.control_period, rig.applies_commands_at_next_cycle) if delayed else None
    compute_guess = 0.0

    log = {name: np.full(cycles, np.nan) for name in LOG_FIELDS if name not in ("true_state", "transverse")}
    for name in ("seq", "encoder", "camera_seq", "rig_faults"):
        log[name] = np.zeros(cycles, dtype=np.int64)
    log["camera_valid"] = np.zeros(cycles, dtype=bool)
    log["true_state"] = np.full((cycles, 4), np.nan)
    status, reason, faults = "completed", f"ran {duration:g} s", 0
    count = 0
    overruns = 0
    controller_cycles = 0
    opened_here = not rig.is_open
    next_status = 0.0
    try:
        if opened_here:
            rig.open()
        with _Interrupts(handle_signals) as interrupts:
            wall_start = time.perf_counter()
            torque = 0.0
            for k in range(cycles):
                if realtime:
                    target = wall_start + k * period
                    wait = target - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                    cycle_start = time.perf_counter()
                    lateness = cycle_start - target
                else:
                    cycle_start = time.perf_counter()
                    lateness = 0.0
                m = rig.read()
                measured_at = time.perf_counter()
                if timing is not None:
                    timing.observe(m.time, measured_at if realtime else m.time)
                    # The torque that acted over the last interval, not the one just sent.
                    acted = timing.torque_at(m.time - 0.5 * spec.control_period)
                else:
                    acted = torque
                estimate = estimator.update(m, acted)
                i = count
                log["t"][i], log["wall"][i], log["lateness"][i] = m.time, cycle_start - wall_start, lateness
                log["seq"][i], log["encoder"][i], log["camera_seq"][i] = m.seq, m.encoder, m.camera_seq
                log["camera_valid"][i], log["camera_x"][i], log["camera_y"][i] = m.camera_valid, m.camera_x, m.camera_y
                log["camera_time"][i], log["torque_measured"][i], log["rig_faults"][i] = m.camera_time, m.torque, m.faults
                log["theta_hat"][i], log["phi_hat"][i] = estimate.theta, estimate.phi
                log["theta_d_hat"][i], log["phi_d_hat"][i], log["ball_age"][i] = estimate.theta_d, estimate.phi_d, estimate.ball_age
                if truth:
                    log["true_state"][i] = rig.state
                count += 1

                stop_fault, stop_reason = supervisor.check(m, estimate)
                if stop_fault == 0 and interrupts.name:
                    stop_fault, stop_reason = int(Fault.ESTOP), f"interrupted by {interrupts.name}"
                if stop_fault:
                    rig.write(0.0)  # zero torque in this very cycle
                    log["demand"][i] = log["command"][i] = 0.0
                    status = "interrupted" if interrupts.name and stop_fault == int(Fault.ESTOP) else "stopped"
                    reason, faults = stop_reason, stop_fault
                    break
                horizon = 0.0
                if math.isfinite(estimate.phi):
                    state = estimate
                    if timing is not None:
                        horizon = timing.horizon(m.time, measured_at + compute_guess if realtime else m.time)
                        state = estimator.predict(estimate, horizon, torque)  # the last command acts until then
                    demand, problem = guard.call(torque_fn, (state.theta, state.phi, state.theta_d, state.phi_d))
                    log["controller_time"][i] = guard.last_call_time
                    controller_cycles += 1
                    if problem is not None:
                        rig.write(0.0)
                        log["demand"][i], log["command"][i] = math.nan, 0.0
                        status, reason, faults = "stopped", problem, int(Fault.RIG_ERROR)
                        break
                else:
                    demand = 0.0  # no ball seen yet: hold still
                torque = rig.write(supervisor.clamp(demand))
                done = time.perf_counter()
                log["demand"][i], log["command"][i], log["compute_time"][i] = demand, torque, done - measured_at
                log["horizon"][i] = horizon
                if timing is not None:
                    sent = done if realtime else m.time
                    timing.record(m.time + (horizon if horizon > 0 else timing.horizon(m.time, sent)), torque)
                    compute_guess = min(done - measured_at, period)
                if realtime:
                    if done > wall_start + (k + 1) * period:
                        overruns += 1
                else:
                    if done - cycle_start > period:
                        overruns += 1
                    rig.advance(period)
                # The first status waits for the first ball position (at most one interval), so it shows a phi.
                if status_callback is not None and m.time >= next_status and (
                        math.isfinite(estimate.phi) or m.time >= status_interval):
                    next_status = m.time + status_interval
                    transverse = (controller.transverse_state(estimate.theta, estimate.phi, estimate.theta_d, estimate.phi_d)
                                  if hasattr(controller, "transverse_state") and math.isfinite(estimate.phi) else None)
                    status_callback({"t": m.time, "phi": estimate.phi, "transverse": transverse, "torque": torque,
                                     "overruns": overruns})
    except Exception as error:  # noqa: BLE001 - the loop must end safe and keep its log
        status, reason = "error", f"{type(error).__name__}: {error}"
        faults = int(Fault.RIG_ERROR)
        traceback_text = traceback.format_exc()
    else:
        traceback_text = ""
    finally:
        rig.stop()
        guard.close()
        if opened_here:
            try:
                rig.close()
            except Exception:  # noqa: BLE001
                pass
        used = {name: values[:count] for name, values in log.items()}
        if hasattr(controller, "transverse_state"):
            transverse = np.full((count, 3), np.nan)
            for i in range(count):
                if math.isfinite(used["phi_hat"][i]):
                    transverse[i] = controller.transverse_state(used["theta_hat"][i], used["phi_hat"][i],
                                                                used["theta_d_hat"][i], used["phi_d_hat"][i])
            used["transverse"] = transverse
        else:
            used["transverse"] = np.full((count, 3), np.nan)
        compute = used["compute_time"][np.isfinite(used["compute_time"])]
        lateness = np.abs(used["lateness"][np.isfinite(used["lateness"])])
        report = RunReport(
            status=status, reason=reason, faults=int(faults), cycles=count,
            duration=float(used["t"][-1] - used["t"][0] + period) if count else 0.0, overruns=overruns,
            lateness_p50=_percentile(lateness, 50), lateness_p99=_percentile(lateness, 99),
            compute_p99=_percentile(compute, 99),
            saturation_share=supervisor.saturated_cycles / controller_cycles if controller_cycles else 0.0,
            log_path=str(log_path) if log_path is not None else None, solution_sha256=sha256,
            extra={"traceback": traceback_text, "rig": spec.name, "rate": rate,
                   "fall_reason": rig.fall_reason, "lateness_max": float(lateness.max()) if lateness.size else 0.0},
        )
        if log_path is not None:
            _write_log(log_path, used, report, spec)
    return report


def _write_log(path, arrays, report, spec):
    path = Path(path)
    meta = {
        "status": report.status, "reason": report.reason, "faults": report.faults, "rig": spec.name,
        "rate": report.extra["rate"], "solution_sha256": report.solution_sha256, "overruns": report.overruns,
        "torque_limit": spec.torque_limit, "encoder_counts": spec.encoder_counts,
        "camera_latency": spec.camera_latency, "fall_reason": report.extra.get("fall_reason"),
        "format": "butterfly-edu/rig-log", "version": 1,
    }
    temporary = path.with_name(path.name + ".partial")
    with open(temporary, "wb") as handle:
        np.savez(handle, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(temporary, path)


def load_log(path):
    """A run log as ``(arrays, meta)``: a dict of arrays and the metadata dict.

    Logs are untrusted input: read and checked by :func:`~butterfly_edu.rig.replay.read_run_log`
    (RigError with the file and the column for a bad one).
    """
    from .replay import read_run_log

    return read_run_log(path)
