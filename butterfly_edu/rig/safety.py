"""The safety supervisor: nothing the student's controller does can defeat it.

Two parts:

* :class:`ControllerGuard` calls the controller under a deadline. On POSIX,
  in the main thread, a one-shot ``SIGALRM`` timer (``signal.setitimer``)
  interrupts a controller that runs or sleeps past its deadline, so the loop
  never blocks beyond it; elsewhere the call runs in a worker thread that is
  abandoned on timeout. Exceptions (any, even ``SystemExit``), NaN/inf and
  non-numbers are caught and reported; the torque is then zero in the same cycle.
* :class:`SafetySupervisor` checks every cycle: the torque is clamped to the
  limit (and saturation counted), the ball must be seen (no valid camera frame
  for ``ball_lost_frames`` frame periods stops the run), the estimated speeds
  must stay below their limits, and a rig fault stops the run.

A stop means: zero torque at once, then :meth:`Rig.stop` (safe torque off).

Examples
--------
>>> from butterfly_edu.rig.safety import ControllerGuard
>>> guard = ControllerGuard(deadline=0.01)
>>> guard.call(lambda a, b, c, d: 0.02, (0.0, 0.0, 0.0, 0.0))
(0.02, None)
>>> guard.call(lambda a, b, c, d: float("nan"), (0.0, 0.0, 0.0, 0.0))
(0.0, 'controller returned nan')
>>> guard.call(lambda a, b, c, d: 1 / 0, (0.0, 0.0, 0.0, 0.0))[1]
'controller raised ZeroDivisionError: division by zero'
>>> guard.close()
"""
from __future__ import annotations

import math
import numbers
import queue
import signal
import threading
import time
from dataclasses import dataclass

from .base import Fault

__all__ = ["ControllerGuard", "DeadlineExpired", "SafetyLimits", "SafetySupervisor"]


class DeadlineExpired(BaseException):
    """Raised inside a controller that overran its deadline (a BaseException, so ``except Exception`` cannot swallow it)."""


class ControllerGuard:
    """Runs ``controller(theta, phi, theta_d, phi_d)`` with a deadline and catches every failure.

    Parameters
    ----------
    deadline : float
        Longest allowed call (s).
    use_signal : bool, optional
        Use the ``SIGALRM`` timer (default: when possible, i.e. POSIX and main thread).

    Attributes
    ----------
    last_call_time : float
        Wall time of the last call (s).
    """

    def __init__(self, deadline, use_signal=None):
        self.deadline = float(deadline)
        possible = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
        self.use_signal = possible if use_signal is None else (use_signal and possible)
        self.last_call_time = 0.0
        self._armed = False
        self._previous_handler = None
        self._worker = None
        if self.use_signal:
            self._previous_handler = signal.signal(signal.SIGALRM, self._on_alarm)

    def _on_alarm(self, signum, frame):
        if self._armed:
            self._armed = False
            raise DeadlineExpired()

    def call(self, controller, state):
        """Call the controller; returns ``(torque, problem)``, problem None when all is well (torque 0 otherwise)."""
        start = time.perf_counter()
        if self.use_signal:
            value, problem = self._call_with_alarm(controller, state)
        else:
            value, problem = self._call_in_worker(controller, state)
        self.last_call_time = time.perf_counter() - start
        if problem is None and self.last_call_time > self.deadline:
            problem = f"controller missed its deadline ({self.last_call_time * 1e3:.3f} ms > {self.deadline * 1e3:.3f} ms)"
        if problem is not None:
            return 0.0, problem
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return 0.0, f"controller returned {type(value).__name__} {value!r}, not a number"
        torque = float(value)
        if not math.isfinite(torque):
            return 0.0, f"controller returned {torque}"
        return torque, None

    def _call_with_alarm(self, controller, state):
        try:
            self._armed = True
            signal.setitimer(signal.ITIMER_REAL, self.deadline)
            try:
                value = controller(*state)
            finally:
                self._armed = False
                signal.setitimer(signal.ITIMER_REAL, 0)
            return value, None
        except DeadlineExpired:
            return None, f"controller missed its deadline ({self.deadline * 1e3:.3f} ms): interrupted"
        except BaseException as error:  # noqa: BLE001 - student code may raise anything
            if isinstance(error, KeyboardInterrupt):
                raise
            return None, f"controller raised {type(error).__name__}: {error}"

    def _call_in_worker(self, controller, state):
        if self._worker is None:
            self._requests = queue.SimpleQueue()
            self._results = queue.SimpleQueue()
            self._worker = threading.Thread(target=self._serve, args=(self._requests, self._results), daemon=True,
                                            name="controller-worker")
            self._worker.start()
        self._requests.put((controller, state))
        try:
            ok, value = self._results.get(timeout=self.deadline)
        except queue.Empty:
            self._worker = None  # abandoned: it may still be stuck in the controller
            return None, f"controller missed its deadline ({self.deadline * 1e3:.3f} ms): abandoned"
        if ok:
            return value, None
        return None, f"controller raised {type(value).__name__}: {value}"

    @staticmethod
    def _serve(requests, results):
        while True:
            item = requests.get()
            if item is None:
                return
            controller, state = item
            try:
                results.put((True, controller(*state)))
            except BaseException as error:  # noqa: BLE001
                results.put((False, error))

    def close(self):
        """Restore the previous SIGALRM handler and stop the worker."""
        if self.use_signal:
            signal.setitimer(signal.ITIMER_REAL, 0)
            if self._previous_handler is not None:
                signal.signal(signal.SIGALRM, self._previous_handler)
            self._previous_handler = None
        if self._worker is not None:
            self._requests.put(None)
            self._worker = None


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the supervisor enforces.

    Attributes
    ----------
    torque_limit : float
        Commands are clamped to it (N m).
    max_frame_speed, max_ball_speed : float
        Estimated ``|theta_d|`` and ``|phi_d|`` that stop the run (rad/s).
    ball_lost_frames : int
        Camera frame periods without a valid frame that stop the run.
    """

    torque_limit: float
    max_frame_speed: float = 30.0
    max_ball_speed: float = 20.0
    ball_lost_frames: int = 10


class SafetySupervisor:
    """Per-cycle checks; :meth:`check` says whether to stop and why.

    Parameters
    ----------
    limits : SafetyLimits
    camera_period : float
        Nominal time between camera frames (s).
    """

    def __init__(self, limits, camera_period):
        self.limits = limits
        self.ball_lost_after = limits.ball_lost_frames * camera_period
        self.saturated_cycles = 0
        self._last_ball_time = None
        self._start = None

    def clamp(self, torque):
        """The torque clamped to the limit; counts saturations."""
        limit = self.limits.torque_limit
        if torque > limit or torque < -limit:
            self.saturated_cycles += 1
            return limit if torque > 0 else -limit
        return torque

    def check(self, measurement, estimate):
        """``(fault, reason)`` if the run must stop now, else ``(0, None)``."""
        t = measurement.time
        if self._start is None:
            self._start = t
        if measurement.faults:
            return measurement.faults, f"rig reports fault {Fault(measurement.faults).describe()}"
        if estimate.new_frame:
            self._last_ball_time = t
        since = t - (self._last_ball_time if self._last_ball_time is not None else self._start)
        if since > self.ball_lost_after:
            return int(Fault.BALL_LOST), (f"ball lost: no valid camera frame for {since * 1e3:.1f} ms "
                                          f"({self.limits.ball_lost_frames} frame periods)")
        if abs(estimate.theta_d) > self.limits.max_frame_speed:
            return int(Fault.OVERSPEED), (f"frame speed {estimate.theta_d:.2f} rad/s exceeds the limit "
                                          f"{self.limits.max_frame_speed} rad/s")
        if math.isfinite(estimate.phi_d) and abs(estimate.phi_d) > self.limits.max_ball_speed:
            return int(Fault.OVERSPEED), (f"ball speed {estimate.phi_d:.2f} rad/s exceeds the limit "
                                          f"{self.limits.max_ball_speed} rad/s")
        return 0, None
