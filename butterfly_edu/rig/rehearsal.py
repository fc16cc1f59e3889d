"""Rehearse an orbital controller on the lab rig's twin, with the rig's camera and a degraded one.

A rehearsal is one lock-step run of a controller on a
:class:`~butterfly_edu.rig.sim.SimRig` twin through the same
:func:`~butterfly_edu.rig.loop.run_loop` as ``rig run`` (encoder
quantization, camera noise, latency and dropped frames, estimated
velocities, torque limit, current loop, axle friction), from a start
``offset`` off the planned orbit at ``phi = 0``. It records, from the twin's
*true* state at every control cycle, the slowest ``phi_d`` and the largest
transverse error ``|(xi, y, y_d)|`` over the second half of the run, and
:meth:`Rehearsal.first_violation` names the first requirement a run breaks:
the ball rolled back (``phi_d <= 0``, also when a slip followed), the run
stopped (slip, loss of contact, a supervisor stop), the error bound.

:func:`cameras` gives the two cameras a rehearsal is judged with: the rig's
own (its preset's :class:`~butterfly_edu.parameters.SensorSpec`) and
:func:`degraded_camera`, twice as noisy and 3.5-4 ms later. Assignment 6
grades its gains with exactly these runs, and its notebook rehearses with the
same function (``butterfly-edu rig check`` rehearses a Monte Carlo over the
rig's parameters instead: :mod:`butterfly_edu.rig.preflight`).

Examples
--------
>>> import butterfly_edu as be
>>> from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
>>> from butterfly_edu.stabilization import OrbitalStabilizer
>>> robot = be.ButterflyRobot.preset("icra2015")
>>> orbit = periodic_orbit(robot, nearly_level_constraint(robot, 0.03), mean_speed=1.5)
>>> controller = OrbitalStabilizer.design(robot, orbit, samples=100)
>>> [label for label, _ in cameras(robot.params)]
["the rig's camera", 'a degraded camera (2x noise, 3.5-4 ms later)']
>>> run = rehearse(controller, robot.params, duration=1.0)
>>> run.completed, run.first_violation(error_bound=1.0) is None
(True, True)
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Rehearsal", "rehearse", "cameras", "degraded_camera", "DEGRADED_NOISE_FACTOR", "DEGRADED_EXTRA_LATENCY"]

#: The degraded camera's noise, as a multiple of the rig's ``camera_accuracy`` (m).
DEGRADED_NOISE_FACTOR = 2.0
#: The degraded camera's extra latency (s) at the low and the high end of the rig's range.
DEGRADED_EXTRA_LATENCY = (3.5e-3, 4.0e-3)


def degraded_camera(sensors, noise_factor=DEGRADED_NOISE_FACTOR, extra_latency=DEGRADED_EXTRA_LATENCY):
    """The rig's camera made noisier and later: a margin for a camera worse than its preset.

    Parameters
    ----------
    sensors : SensorSpec
    noise_factor : float
        Multiplies ``camera_accuracy`` (a standard deviation in metres).
    extra_latency : (float, float)
        Added to the low and the high end of ``camera_latency`` (s).

    Returns
    -------
    SensorSpec

    Examples
    --------
    >>> from butterfly_edu.parameters import preset
    >>> camera = degraded_camera(preset("ntnu2021").sensors)
    >>> round(camera.camera_accuracy * 1e3, 4), tuple(round(t * 1e3, 1) for t in camera.camera_latency)
    (0.2, (12.2, 22.0))
    """
    low, high = sensors.camera_latency
    return dataclasses.replace(sensors, camera_accuracy=sensors.camera_accuracy * float(noise_factor),
                               camera_latency=(low + float(extra_latency[0]), high + float(extra_latency[1])))


def cameras(params):
    """``((label, RobotParameters), ...)``: the rig with its own camera, and with :func:`degraded_camera`.

    Examples
    --------
    >>> from butterfly_edu.parameters import preset
    >>> [(label, p.sensors.camera_rate) for label, p in cameras(preset("ntnu2021"))][1]
    ('a degraded camera (2x noise, 3.5-4 ms later)', 165.0)
    """
    low, high = DEGRADED_EXTRA_LATENCY
    label = f"a degraded camera ({DEGRADED_NOISE_FACTOR:g}x noise, {low * 1e3:g}-{high * 1e3:g} ms later)"
    return (("the rig's camera", params), (label, params.replace(sensors=degraded_camera(params.sensors))))


@dataclass
class Rehearsal:
    """What one rehearsal did, measured on the twin's true state.

    Attributes
    ----------
    completed : bool
        The run lasted its whole duration (no slip, no loss of contact, no stop).
    reason : str
        The loop's reason for ending (``"ran 6 s"``, or the slip or stop).
    min_phi_d : float
        Slowest true ball speed (rad/s) while the ball was on.
    error : float
        Largest transverse error ``sqrt(xi^2 + y^2 + y_d^2)`` over the second half
        (``inf`` if the run ended before it).
    duration : float
        Seconds the run lasted.
    rms_error : float
        Root mean square of the transverse error over the second half (``inf`` if none).
    rolled_back_at : float or None
        When the true ``phi_d`` first fell to 0 or below (s), None if it never did.
    """

    completed: bool
    reason: str
    min_phi_d: float
    error: float
    duration: float
    rms_error: float = math.inf
    rolled_back_at: float | None = None

    def first_violation(self, error_bound):
        """The first requirement this run breaks, as a short phrase, or None.

        The requirements: the run lasts (no slip, lift-off or supervisor stop),
        the ball never rolls back (``phi_d > 0`` throughout), and the transverse
        error over the second half stays at most ``error_bound``. The first
        broken in time is named: a ball that rolled back and then slipped is
        reported as rolling back (the slip follows from it).

        Examples
        --------
        >>> Rehearsal(True, "ran 6 s", -1.54, 0.2, 6.0, rolled_back_at=2.5).first_violation(1.0)
        'the ball rolled back at t = 2.50 s (slowest phi_d -1.54 rad/s; phi_d > 0 is required throughout)'
        >>> Rehearsal(False, "slip at t = 3.7 s", -0.3, math.inf, 3.7, rolled_back_at=3.1).first_violation(1.0)[-24:]
        'then: slip at t = 3.7 s)'
        >>> Rehearsal(True, "ran 6 s", 1.2, 0.3, 6.0).first_violation(1.0) is None
        True
        """
        if self.rolled_back_at is not None or not self.min_phi_d > 0:
            when = "" if self.rolled_back_at is None else f" at t = {self.rolled_back_at:.2f} s"
            then = "" if self.completed else f"; then: {self.reason}"
            return (f"the ball rolled back{when} (slowest phi_d {self.min_phi_d:.2f} rad/s; phi_d > 0 is required "
                    f"throughout{then})")
        if not self.completed:
            return f"the run stopped: {self.reason}"
        if not self.error <= error_bound:
            return (f"the transverse error over the second half reached {self.error:.2f} "
                    f"(at most {error_bound:g} required)")
        return None


def rehearse(controller, params, offset=(0.02, 0.0, 0.0, 0.1), duration=6.0, seed=7, mean_speed=None):
    """Run ``controller`` on the twin of ``params`` from ``offset`` off the orbit at phi = 0.

    Parameters
    ----------
    controller : OrbitalStabilizer
        Anything with ``torque(theta, phi, theta_d, phi_d)`` and
        ``transverse_state(...)`` (the orbit is read from it); its integral
        state is reset first.
    params : RobotParameters
        The twin: the lab rig's preset, with the camera to rehearse with
        (:func:`cameras`).
    offset : sequence of 4 floats
        ``(theta, phi, theta_d, phi_d)`` added to the orbit's state at phi = 0.
    duration : float
        Simulated seconds (lock-step: the machine's speed cannot change the outcome).
    seed : int
        The twin's noise, latency and dropped frames.
    mean_speed : float, optional
        The estimator's fallback prior speed; default the orbit's speed at the start.

    Returns
    -------
    Rehearsal
    """
    from ..robot import ButterflyRobot
    from ..stabilization import design_ball_robot
    from .loop import orbit_speed_prior, orbit_start_state, run_loop
    from .sim import SimRig

    if hasattr(controller, "reset"):
        controller.reset()
    start = np.asarray(orbit_start_state(controller), dtype=float) + np.asarray(offset, dtype=float)
    rig = SimRig(ButterflyRobot(params), tuple(float(v) for v in start), seed=int(seed))
    torque_of, transverse = controller.torque, controller.transverse_state
    watched = {"low": math.inf, "error": -math.inf, "late": False, "squares": 0.0, "count": 0, "back": None}
    half = float(duration) / 2

    class Watched:
        """The controller, with the twin's true state watched at every cycle."""

        def torque(self, *x):
            if rig.ball_on:
                truth = rig.state
                watched["low"] = min(watched["low"], float(truth[3]))
                if watched["back"] is None and not truth[3] > 0:
                    watched["back"] = float(rig.time)
                if rig.time >= half:
                    watched["late"] = True
                    square = sum(v * v for v in transverse(*truth))
                    watched["error"] = max(watched["error"], math.sqrt(square))
                    watched["squares"] += square
                    watched["count"] += 1
            return torque_of(*x)

        def transverse_state(self, *x):
            return transverse(*x)

    # the fallback where the orbit gives no speed: the given mean speed, else the orbit's speed at the start
    prior = orbit_speed_prior(controller, float(mean_speed) if mean_speed else orbit_speed_prior(controller, 1.0)(0.0))
    # lock-step, with a generous wall-clock deadline: a busy machine cannot stop the run
    # The estimator has the lab's model (the preset with the controller's design ball), not the twin's.
    model = design_ball_robot(ButterflyRobot(params), getattr(controller, "design_ball_inertia_ratio", None))
    report = run_loop(rig, Watched(), float(duration), deadline=1.0, handle_signals=False, initial_phi_d=prior,
                      model=model)
    completed = bool(report.ok and rig.fall_reason is None)
    reason = rig.fall_reason if rig.fall_reason is not None else report.reason
    error = watched["error"] if (watched["late"] and completed) else math.inf
    rms = math.sqrt(watched["squares"] / watched["count"]) if (watched["count"] and completed) else math.inf
    return Rehearsal(completed, str(reason), watched["low"], error, float(report.duration), rms, watched["back"])
