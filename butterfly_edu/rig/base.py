"""The rig interface: raw measurements in, torque commands out, safe on exit.

A :class:`Rig` is what the control loop talks to, whether it is the digital
twin (:class:`~butterfly_edu.rig.sim.SimRig`), the real rig computer over UDP
(:class:`~butterfly_edu.rig.udp.UdpRig`) or a recording
(:class:`~butterfly_edu.rig.replay.ReplayRig`). It hands out *raw*
measurements, exactly what the hardware gives: encoder counts, the camera's
ball position in world coordinates with a validity flag and a frame counter,
the motor torque if the drive reports it, and fault flags. Estimation is the
loop's job (:mod:`butterfly_edu.rig.estimation`), not the rig's.

A rig is a context manager: leaving the ``with`` block, normally or by an
exception, always commands zero torque first.

Examples
--------
>>> from butterfly_edu.rig.base import Fault, Measurement
>>> m = Measurement(seq=3, time=0.003, encoder=41, camera_seq=0, camera_valid=False,
...                 camera_x=float("nan"), camera_y=float("nan"), camera_time=float("nan"),
...                 torque=0.0, faults=int(Fault.BALL_LOST))
>>> Fault(m.faults).describe()
'BALL_LOST'
>>> Fault(0).describe()
'none'
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["Fault", "RigSpec", "Measurement", "Rig", "RigError"]


class RigError(RuntimeError):
    """The rig cannot do what was asked (closed, not lock-step, bad argument); the message says which."""


class Fault(enum.IntFlag):
    """Fault flags of a measurement (a bit mask; several can be set at once).

    ``SLIP`` and ``CONTACT_LOST`` mean the ball has left the rolling model and
    fallen; ``BALL_LOST`` that the camera has no ball; ``WATCHDOG`` that the
    drive zeroed the torque because no command came in time; ``LINK_LOST``
    that the rig stopped answering; ``OVERSPEED`` a speed limit; ``ESTOP`` an
    emergency stop; ``RIG_ERROR`` anything else the rig reports.
    """

    NONE = 0
    BALL_LOST = 1
    SLIP = 2
    CONTACT_LOST = 4
    WATCHDOG = 8
    LINK_LOST = 16
    OVERSPEED = 32
    ESTOP = 64
    RIG_ERROR = 128

    def describe(self):
        """The names of the set flags joined by ``|``, or ``'none'``."""
        names = [flag.name for flag in Fault if flag and flag in self]
        return "|".join(names) if names else "none"


@dataclass(frozen=True)
class RigSpec:
    """Rates and limits of a rig.

    Attributes
    ----------
    name : str
    control_period : float
        The rig's own control period (s).
    torque_limit : float
        Largest torque the drive accepts (N m); larger commands are clamped.
    encoder_counts : int
        Counts per revolution of the frame.
    camera_rate : float
        Camera frames per second (Hz).
    camera_latency : float
        Nominal delay of a camera frame behind the encoder (s): what the
        estimator compensates.
    realtime : bool
        True if the rig runs on the wall clock; False for a lock-step rig that
        only moves when :meth:`Rig.advance` is called.
    """

    name: str
    control_period: float
    torque_limit: float
    encoder_counts: int
    camera_rate: float
    camera_latency: float
    realtime: bool

    @property
    def encoder_resolution(self):
        """Frame angle per encoder count (rad)."""
        return 2 * math.pi / self.encoder_counts


@dataclass(frozen=True, slots=True)
class Measurement:
    """One raw sample of the rig.

    Attributes
    ----------
    seq : int
        Sequence number of this sample (increases by one per sample).
    time : float
        The rig's clock when the sample was taken (s).
    encoder : int
        Frame angle in encoder counts (``theta = encoder * 2 pi / counts``, any number of turns).
    camera_seq : int
        Number of the last camera frame received (0 before the first); a new
        number means a new frame.
    camera_valid : bool
        True if that frame found the ball.
    camera_x, camera_y : float
        Ball centre in world coordinates (m), NaN when invalid.
    camera_time : float
        Rig time at which the frame arrived (s); it shows the ball as it was
        about one camera latency earlier.
    torque : float
        Torque the motor applies (N m), NaN if the drive does not report it.
    faults : int
        :class:`Fault` bit mask.
    """

    seq: int
    time: float
    encoder: int
    camera_seq: int
    camera_valid: bool
    camera_x: float
    camera_y: float
    camera_time: float
    torque: float
    faults: int


class Rig:
    """Base class of every rig: a context manager that ends in zero torque.

    Subclasses implement :meth:`read`, :meth:`_send` (write a torque that is
    already clamped) and, if lock-step, :meth:`advance`; optionally
    :meth:`open` and :meth:`close`.

    Optional capabilities are declared here with the defaults of a rig that
    has none (a real rig over UDP, a recording); a back end that has one
    overrides the class attribute (or sets it per instance). The loop reads
    them as they are, it never guesses with ``getattr``/``hasattr``:

    - :attr:`robot`: the model the rig *is* (a twin simulates it); the loop's
      estimator takes its sensors and frame inertia from it, else from the solution's;
    - :attr:`has_true_state` and :attr:`state`: a twin knows the true
      ``(theta, phi, theta_d, phi_d)``; the loop logs it as ``true_state``;
    - :attr:`ball_on` and :attr:`fall_reason`: a twin knows whether the ball
      still rolls and, once it fell, why (kept in the run's report and log);
    - :attr:`applies_commands_at_next_cycle`: a real-time rig that applies a
      command at the start of its next cycle (a rig computer over UDP), not
      when it is written; the loop predicts its state that far ahead
      (:mod:`~butterfly_edu.rig.timing`).

    Attributes
    ----------
    spec : RigSpec
    robot : ButterflyRobot or None
        Default None: the rig does not say what it is.
    has_true_state : bool
        Default False; True means :attr:`state` is the true state while the rig is in use.
    state : tuple of 4 floats or None
        True ``(theta, phi, theta_d, phi_d)`` when :attr:`has_true_state`, else None.
    ball_on : bool or None
        True while the ball rolls, False after it fell; None (default) when the rig cannot tell.
    fall_reason : str or None
        What made the ball fall (``"slip at t = ..."``); None while it rolls or when the rig cannot tell.
    applies_commands_at_next_cycle : bool
        Default False: a command acts when written.

    Examples
    --------
    A rig without optional capabilities needs only the I/O methods:

    >>> class Still(Rig):
    ...     def read(self):
    ...         return Measurement(1, 0.0, 0, 0, False, math.nan, math.nan, math.nan, math.nan, 0)
    ...     def _send(self, torque):
    ...         pass
    >>> still = Still(RigSpec("still", 1e-3, 0.1, 8192, 100.0, 0.01, realtime=False))
    >>> still.robot, still.has_true_state, still.state, still.ball_on, still.fall_reason
    (None, False, None, None, None)
    """

    spec: RigSpec
    robot = None
    has_true_state = False
    state = None
    ball_on = None
    fall_reason = None
    applies_commands_at_next_cycle = False

    def __init__(self, spec):
        self.spec = spec
        self.last_command = 0.0
        self.is_open = False

    # -- lifecycle -------------------------------------------------------------
    def open(self):
        """Connect and arm; called by ``with``."""
        self.is_open = True

    def close(self):
        """Disconnect (after :meth:`stop`); called by ``with``."""
        self.is_open = False

    def stop(self):
        """Command zero torque (safe state). Never raises."""
        try:
            self._send(0.0)
            self.last_command = 0.0
        except Exception:  # noqa: BLE001 - a safe stop must not fail on the way out
            pass

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc_info):
        self.stop()
        self.close()
        return False

    # -- I/O -------------------------------------------------------------------
    def read(self):
        """The newest raw :class:`Measurement`."""
        raise NotImplementedError

    def write(self, torque):
        """Command a torque (N m); clamped to the rig's limit, NaN/inf give zero.

        Returns
        -------
        float
            The torque actually commanded.
        """
        torque = float(torque)
        if not math.isfinite(torque):
            torque = 0.0
        limit = self.spec.torque_limit
        torque = min(max(torque, -limit), limit)
        self._send(torque)
        self.last_command = torque
        return torque

    def _send(self, torque):
        raise NotImplementedError

    def advance(self, dt):
        """Lock-step rigs: let ``dt`` seconds pass. Real-time rigs refuse."""
        raise RigError(f"{type(self).__name__} runs in real time; advance() is for lock-step rigs")

    def now(self):
        """The rig's clock (s)."""
        raise NotImplementedError
