"""Sensor models of the digital twin: encoder quantization and a delayed, lossy camera.

The camera model follows the presets' :class:`~butterfly_edu.parameters.SensorSpec`:
frames are captured every ``1 / camera_rate`` s, each with Gaussian position
noise ``camera_accuracy`` (per axis), arrives after a latency drawn uniformly
from ``camera_latency`` (frames never overtake each other, as on a single
camera link), and is lost with a probability drawn once per run from
``camera_drop_rate``. For the 2021 rig this gives 165 Hz, 4-7 % missing frames
and 8.7-18 ms latency, as its logs show.

Examples
--------
>>> import math, numpy as np
>>> from butterfly_edu.parameters import preset
>>> encoder = Encoder(8192)
>>> encoder.counts(2 * math.pi / 8192 * 10.5)
10
>>> camera = CameraModel(preset("icra2015").sensors, np.random.default_rng(0))
>>> camera.capture(0.0, 0.001, 0.09)
>>> camera.capture(0.004, 0.001, 0.09)   # only due every 5 ms
>>> [frame.number for frame in camera.arrived(0.001)]
[1]
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["Encoder", "CameraFrame", "CameraModel"]


class Encoder:
    """An incremental encoder: ``floor(theta / resolution)`` counts.

    Parameters
    ----------
    counts_per_revolution : int
    """

    def __init__(self, counts_per_revolution):
        self.counts_per_revolution = int(counts_per_revolution)
        self.resolution = 2 * math.pi / self.counts_per_revolution

    def counts(self, theta):
        """Counts for a frame angle (rad)."""
        return math.floor(theta / self.resolution)

    def angle(self, counts):
        """Best angle estimate for a count: the middle of its cell (rad)."""
        return (counts + 0.5) * self.resolution


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One camera frame: number, capture and arrival time (s), ball position (m), validity."""

    number: int
    capture_time: float
    arrival_time: float
    x: float
    y: float
    valid: bool


class CameraModel:
    """Frames at a fixed rate with noise, random latency and dropped frames.

    Parameters
    ----------
    sensors : SensorSpec
    rng : numpy.random.Generator
        The only source of randomness (seeded by the caller).
    noise : bool
        False switches off position noise, latency spread and drops (an ideal
        camera with the nominal latency), for tests.
    """

    def __init__(self, sensors, rng, noise=True):
        self.period = 1.0 / sensors.camera_rate
        self.accuracy = sensors.camera_accuracy if noise else 0.0
        low, high = sensors.camera_latency
        self.latency_range = (low, high) if noise else ((low + high) / 2, (low + high) / 2)
        low, high = sensors.camera_drop_rate
        self.drop_rate = float(rng.uniform(low, high)) if noise and high > 0 else 0.0
        self.rng = rng
        self.next_capture = 0.0
        self.frames_captured = 0
        self.frames_dropped = 0
        self._pending = deque()
        self._last_arrival = -math.inf

    @property
    def nominal_latency(self):
        """Mean latency (s)."""
        return 0.5 * (self.latency_range[0] + self.latency_range[1])

    def due(self, t):
        """True if a frame is to be captured at time t (s)."""
        return t >= self.next_capture

    def capture(self, t, x, y, valid=True):
        """Capture a frame of the ball at world position (x, y) if one is due at time t."""
        if t < self.next_capture:
            return
        self.next_capture += self.period
        if self.next_capture <= t:  # after a long gap: resynchronise instead of bursting
            self.next_capture = t + self.period
        self.frames_captured += 1
        if self.drop_rate and self.rng.random() < self.drop_rate:
            self.frames_dropped += 1
            return
        if self.accuracy:
            x += self.accuracy * self.rng.standard_normal()
            y += self.accuracy * self.rng.standard_normal()
        low, high = self.latency_range
        latency = low if high == low else float(self.rng.uniform(low, high))
        arrival = max(t + latency, self._last_arrival)  # one link: frames arrive in order
        self._last_arrival = arrival
        if not valid:
            x = y = math.nan
        self._pending.append(CameraFrame(self.frames_captured, t, arrival, x, y, valid))

    def arrived(self, t):
        """Frames that have arrived by time t (s), oldest first (removed from the queue)."""
        out = []
        while self._pending and self._pending[0].arrival_time <= t:
            out.append(self._pending.popleft())
        return out
