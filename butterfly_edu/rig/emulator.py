"""The rig emulator: :class:`~butterfly_edu.rig.sim.SimRig` in real time behind the UDP protocol.

It behaves like the rig computer: every control period it sends the newest
measurement to the client (the sender of the last valid packet), and it
applies the newest valid command. Like a real drive it has a watchdog: when
no valid command arrives for ``watchdog`` seconds (20 ms) the torque goes to
zero and the measurements carry the ``WATCHDOG`` fault until commands come
again. Commands older than the newest one applied (reordered or duplicated
packets) are ignored. Invalid packets are counted by reason and dropped.

For tests, :class:`Impairment` makes the link lossy: packet loss,
duplication, reordering and corruption, in both directions, seeded.

Examples
--------
>>> from butterfly_edu.rig.emulator import Emulator
>>> emulator = Emulator("icra2015", port=0)
>>> emulator.start()
>>> host, port = emulator.address
>>> host, port > 0
('127.0.0.1', True)
>>> emulator.stop()
"""
from __future__ import annotations

import random
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass

from .base import Fault
from .protocol import STOP_FLAG, Command, MeasurementPacket, ProtocolError, Reset, pack, unpack
from .sim import SimRig, _as_robot

__all__ = ["Emulator", "Impairment"]


@dataclass(frozen=True)
class Impairment:
    """A bad network, applied to every packet in both directions.

    Attributes
    ----------
    loss, duplicate, reorder, corrupt : float
        Probabilities per packet: dropped, sent twice, held back behind the
        next one, one byte flipped.
    seed : int
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    seed: int = 0


class _Link:
    """Applies an :class:`Impairment` to a stream of packets."""

    def __init__(self, impairment):
        self.impairment = impairment
        self.rng = random.Random(impairment.seed)
        self.held = None

    def __call__(self, data):
        imp, rng = self.impairment, self.rng
        if imp.loss and rng.random() < imp.loss:
            return []
        if imp.corrupt and rng.random() < imp.corrupt:
            index = rng.randrange(len(data))
            data = data[:index] + bytes([data[index] ^ 0x5A]) + data[index + 1:]
        out = [data, data] if imp.duplicate and rng.random() < imp.duplicate else [data]
        if imp.reorder and self.held is None and rng.random() < imp.reorder:
            self.held = out
            return []
        if self.held is not None:
            out, self.held = out + self.held, None
        return out


class Emulator:
    """Serve a real-time :class:`SimRig` over UDP.

    Parameters
    ----------
    robot : ButterflyRobot, RobotParameters or str
    port : int
        UDP port (0: any free one; see :attr:`address`).
    host : str
    seed : int
        Seed of the twin (each reset uses it again, so runs repeat).
    watchdog : float
        Zero torque after this long without a valid command (s).
    impairment : Impairment, optional
    noise : bool
        Sensor noise of the twin.
    """

    def __init__(self, robot="icra2015", port=0, host="127.0.0.1", seed=0, watchdog=0.02, impairment=None,
                 noise=True):
        self.robot = _as_robot(robot)
        self.seed = seed
        self.noise = noise
        self.watchdog = float(watchdog)
        self.period = self.robot.params.actuator.control_period
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((host, port))
        self.socket.setblocking(False)
        self.address = self.socket.getsockname()
        self.impairment = impairment or Impairment()
        self._tx_link = _Link(self.impairment)
        self._rx_link = _Link(Impairment(**{**vars(self.impairment), "seed": self.impairment.seed + 1}))
        self.rig = None
        self.client = None
        self.stats = Counter()
        self.invalid = Counter()
        self.latencies = []
        self._sent_at = {}
        self._seq = 0
        self._last_command_seq = -1
        self._last_command_time = None
        self._thread = None
        self._stop = threading.Event()
        self.watchdog_active = False

    # -- lifecycle ------------------------------------------------------------
    def start(self):
        """Serve in a background thread."""
        self._thread = threading.Thread(target=self.serve, daemon=True, name="rig-emulator")
        self._thread.start()

    def stop(self):
        """Stop serving and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.socket.close()

    def serve(self, duration=None):
        """Serve until :meth:`stop` (or for ``duration`` seconds)."""
        start = time.perf_counter()
        tick = 0
        while not self._stop.is_set():
            now = time.perf_counter()
            if duration is not None and now - start > duration:
                break
            self._receive(now)
            if self.rig is not None:
                self._watchdog(now)
                self._send_measurement()
            tick += 1
            wait = start + tick * self.period - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.05:  # far behind (the machine stalled): resynchronise
                tick = int((time.perf_counter() - start) / self.period)

    # -- packets --------------------------------------------------------------
    def _receive(self, now):
        while True:
            try:
                data, sender = self.socket.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            for item in self._rx_link(data):
                self._handle(item, sender, now)

    def _handle(self, data, sender, now):
        try:
            packet = unpack(data)
        except ProtocolError as error:
            self.invalid[str(error).split(" (")[0].split(":")[0]] += 1
            return
        self.client = sender
        if isinstance(packet, Reset):
            self.rig = SimRig(self.robot, (packet.theta, packet.phi, packet.theta_d, packet.phi_d), seed=self.seed,
                              realtime=True, noise=self.noise)
            self.rig.open()
            self._last_command_seq = -1
            self._last_command_time = now
            self.stats["resets"] += 1
            return
        if not isinstance(packet, Command):
            self.invalid["unexpected packet type"] += 1
            return
        if packet.seq <= self._last_command_seq:
            self.stats["stale commands"] += 1  # reordered or duplicated
            return
        if self.rig is None:
            self.rig = SimRig(self.robot, seed=self.seed, realtime=True, noise=self.noise)
            self.rig.open()
        self._last_command_seq = packet.seq
        self._last_command_time = now
        self.watchdog_active = False
        torque = 0.0 if packet.flags & STOP_FLAG else packet.torque
        self.rig.write(torque)
        self.stats["commands"] += 1
        sent = self._sent_at.pop(packet.answers, None)
        if sent is not None and len(self.latencies) < 1_000_000:
            self.latencies.append(now - sent)

    def _watchdog(self, now):
        if self._last_command_time is not None and now - self._last_command_time > self.watchdog:
            if not self.watchdog_active:
                self.stats["watchdog trips"] += 1
            self.watchdog_active = True
            self.rig.write(0.0)

    def _send_measurement(self):
        m = self.rig.read()
        self._seq += 1
        faults = m.faults | (int(Fault.WATCHDOG) if self.watchdog_active else 0)
        packet = MeasurementPacket(self._seq, m.time, m.encoder, m.camera_seq, m.camera_valid, m.camera_x,
                                   m.camera_y, m.camera_time, m.torque, faults, max(self._last_command_seq, 0))
        self._sent_at[self._seq] = time.perf_counter()
        if len(self._sent_at) > 2000:  # answers that never came (lost packets)
            for key in sorted(self._sent_at)[:1000]:
                del self._sent_at[key]
        if self.client is None:
            return
        for data in self._tx_link(pack(packet)):
            try:
                self.socket.sendto(data, self.client)
                self.stats["sent"] += 1
            except OSError:
                self.stats["send errors"] += 1
