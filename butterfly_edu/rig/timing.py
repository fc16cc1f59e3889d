"""When a command takes effect on a real-time rig: the loop's delay compensation.

On a lock-step twin the torque computed from the measurement at ``t`` acts
from ``t``. On a real-time rig it acts later: a rig computer (or ``rig
emulate``) samples at the start of its cycle, and applies a command at the
start of the cycle after it arrived, one period or more after the
measurement the command answers. A transverse feedback this stiff does not
forgive that delay: on the icra2015 twin one period of extra delay raised
the speed error ``xi`` (RMS over 4.5 s, 4 seeds) from 0.14 to 0.33, two
periods to 0.56, three to 0.83; the same errors the UDP runs showed (0.3-0.45
under ``SCHED_FIFO``, 0.34-0.94 at normal priority under load). Predicting
the estimate forward to the moment the command takes effect, with the
torque that acts until then, brought the delayed runs back to 0.13-0.14.

:class:`CommandTiming` supplies that moment. It learns the rig's clock from
the measurements (the offset ``wall - rig time``, its running minimum,
which is the least-delayed sample; allowed to rise slowly for a rig clock
that drifts against this computer's), and keeps the commands sent with the
rig time they take effect, so the estimator is told the torque that really
acted between two measurements.

Examples
--------
>>> from butterfly_edu.rig.timing import CommandTiming
>>> timing = CommandTiming(period=0.001, at_next_cycle=True)
>>> timing.observe(rig_time=0.010, wall=5.0102)      # this sample arrived 0.2 ms after it was taken
>>> round(timing.horizon(rig_time=0.010, wall=5.0104), 6)   # the rig's next cycle after 0.4 ms
0.001
>>> timing.record(0.011, 0.05)
>>> timing.torque_at(0.0105), timing.torque_at(0.0115)
(0.0, 0.05)
"""
from __future__ import annotations

import math
from collections import deque

__all__ = ["CommandTiming", "MAX_HORIZON", "CLOCK_DRIFT"]

#: Longest prediction (s): beyond it the loop is stalled and prediction would only add error.
MAX_HORIZON = 0.010
#: How fast the learned clock offset may rise (s per s): 100 ppm, above a PC crystal's drift.
CLOCK_DRIFT = 1e-4


class CommandTiming:
    """The rig's clock as seen from this computer, and when each command acts.

    Parameters
    ----------
    period : float
        The rig's control period (s).
    at_next_cycle : bool
        True for a rig that applies commands at the start of its next cycle
        (a rig computer, ``rig emulate``); False for one that applies them
        when written (the real-time twin in this process).
    """

    def __init__(self, period, at_next_cycle):
        self.period = float(period)
        self.at_next_cycle = bool(at_next_cycle)
        self.offset = None
        self._offset_wall = None
        self._commands = deque(maxlen=64)

    def observe(self, rig_time, wall):
        """Learn the clock offset from a measurement taken at ``rig_time`` and read at ``wall``."""
        sample = wall - rig_time
        if self.offset is None:
            self.offset = sample
        else:
            # The minimum is the least-delayed sample; it may rise only as fast as clocks drift.
            allowed = self.offset + CLOCK_DRIFT * max(wall - self._offset_wall, 0.0)
            self.offset = min(sample, allowed)
        self._offset_wall = wall

    def rig_now(self, wall):
        """The rig's time at this computer's ``wall`` (s)."""
        return wall - self.offset

    def horizon(self, rig_time, wall):
        """Time from the measurement at ``rig_time`` to when a command sent at ``wall`` acts (s).

        At most :data:`MAX_HORIZON`; 0 before the clock is known.
        """
        if self.offset is None:
            return 0.0
        lag = self.rig_now(wall) - rig_time
        if self.at_next_cycle:
            lag = self.period * max(math.ceil(lag / self.period - 1e-9), 1)
        return min(max(lag, 0.0), MAX_HORIZON)

    def record(self, acts_at, torque):
        """A command of ``torque`` sent, acting from rig time ``acts_at``."""
        self._commands.append((acts_at, torque))

    def torque_at(self, rig_time):
        """The torque acting at ``rig_time``: the newest command that acts by then (0 before any)."""
        for acts_at, torque in reversed(self._commands):
            if acts_at <= rig_time:
                return torque
        return 0.0
