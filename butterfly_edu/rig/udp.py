"""The rig over UDP: :class:`UdpRig` talks the protocol of :mod:`butterfly_edu.rig.protocol`.

It keeps only the newest valid measurement (a higher sequence number;
duplicates, reordered and invalid packets are dropped and counted), sends one
command per :meth:`~UdpRig.write` answering that measurement, and reports
``LINK_LOST`` when no valid measurement has arrived for ``silence_timeout``
seconds, so the loop stops safely when the rig computer dies. :meth:`stop`
sends zero torque with the ``STOP`` flag several times (packets may be lost).

Examples
--------
>>> from butterfly_edu.rig.emulator import Emulator
>>> from butterfly_edu.rig.udp import UdpRig
>>> emulator = Emulator("icra2015", port=0); emulator.start()
>>> with UdpRig(*emulator.address, initial_state=(0.0, 0.0, 0.0, 0.0)) as rig:
...     torque = rig.write(0.5)          # clamped to the limit
...     m = rig.read()
>>> torque, m.faults
(0.1, 0)
>>> emulator.stop()
"""
from __future__ import annotations

import socket
import time
from collections import Counter
from dataclasses import replace

from ..parameters import preset as _preset
from .base import Fault, Measurement, Rig, RigError, RigSpec
from .protocol import STOP_FLAG, Command, MeasurementPacket, ProtocolError, Reset, pack, unpack

__all__ = ["UdpRig", "parse_rig_url"]


def parse_rig_url(url):
    """``(host, port)`` from ``udp://HOST:PORT``.

    Examples
    --------
    >>> parse_rig_url("udp://127.0.0.1:9000")
    ('127.0.0.1', 9000)
    """
    if not url.startswith("udp://") or ":" not in url[6:]:
        raise RigError(f"rig address {url!r} must look like udp://HOST:PORT")
    host, _, port = url[6:].rpartition(":")
    try:
        return host, int(port)
    except ValueError:
        raise RigError(f"rig address {url!r}: port {port!r} is not a number") from None


class UdpRig(Rig):
    """A rig computer (or the emulator) over UDP.

    Parameters
    ----------
    host, port : str, int
    preset : str
        Parameter preset of the rig, for its rates and limits.
    initial_state : sequence of 4 floats, optional
        Sent as a reset at :meth:`open` (the emulator restarts its twin there; a real rig ignores it).
    silence_timeout : float
        No valid measurement for this long means ``LINK_LOST`` (s).
    connect_timeout : float
        :meth:`open` fails if no measurement arrives within it (s).
    """

    def __init__(self, host, port, preset="icra2015", initial_state=None, silence_timeout=0.05,
                 connect_timeout=2.0):
        params = _preset(preset)
        s = params.sensors
        super().__init__(RigSpec(
            name=f"udp://{host}:{port}", control_period=params.actuator.control_period,
            torque_limit=params.actuator.torque_limit, encoder_counts=s.encoder_counts, camera_rate=s.camera_rate,
            camera_latency=0.5 * (s.camera_latency[0] + s.camera_latency[1]), realtime=True,
        ))
        self.address = (host, int(port))
        self.initial_state = initial_state
        self.silence_timeout = float(silence_timeout)
        self.connect_timeout = float(connect_timeout)
        self.stats = Counter()
        self.invalid = Counter()
        self._socket = None
        self._seq = 0
        self._latest = None
        self._latest_at = None
        self._start = None

    def open(self):
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.connect(self.address)
        self._socket.setblocking(False)
        self._start = time.perf_counter()
        deadline = self._start + self.connect_timeout
        while self._latest is None:
            if self.initial_state is not None:
                self._seq += 1
                self._socket_send(pack(Reset(self._seq, 0.0, *map(float, self.initial_state))))
            else:
                self._send_command(0.0, 0)
            pause = time.perf_counter() + 0.01
            while self._latest is None and time.perf_counter() < pause:
                self._drain()
                time.sleep(0.0005)
            if time.perf_counter() > deadline:
                self._socket.close()
                raise RigError(f"no answer from the rig at udp://{self.address[0]}:{self.address[1]} "
                               f"within {self.connect_timeout} s")
        self._send_command(0.0, 0)  # start the watchdog with a valid command
        super().open()

    def close(self):
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        super().close()

    def now(self):
        return time.perf_counter() - self._start

    def _socket_send(self, data):
        try:
            self._socket.send(data)
            self.stats["sent"] += 1
        except OSError:
            self.stats["send errors"] += 1  # e.g. ICMP port unreachable: the rig is gone

    def _drain(self):
        while True:
            try:
                data = self._socket.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats["receive errors"] += 1
                return
            try:
                packet = unpack(data)
            except ProtocolError as error:
                self.invalid[str(error).split(" (")[0].split(":")[0]] += 1
                continue
            if not isinstance(packet, MeasurementPacket):
                self.invalid["unexpected packet type"] += 1
                continue
            if self._latest is not None and packet.seq <= self._latest.seq:
                self.stats["stale measurements"] += 1
                continue
            self._latest = packet
            self._latest_at = time.perf_counter()
            self.stats["measurements"] += 1

    def read(self):
        if self._socket is None:
            raise RigError("UdpRig is not open")
        self._drain()
        p = self._latest
        m = Measurement(p.seq, p.timestamp, p.encoder, p.camera_seq, p.camera_valid, p.camera_x, p.camera_y,
                        p.camera_time, p.torque, p.faults)
        silence = time.perf_counter() - self._latest_at
        if silence > self.silence_timeout:
            self.stats["silence"] += 1
            m = replace(m, faults=m.faults | int(Fault.LINK_LOST))
        return m

    def _send_command(self, torque, flags):
        self._seq += 1
        answers = self._latest.seq if self._latest is not None else 0
        self._socket_send(pack(Command(self._seq, time.perf_counter(), torque, answers, flags)))

    def _send(self, torque):
        if self._socket is None:
            raise RigError("UdpRig is not open")
        self._send_command(torque, 0)

    def stop(self):
        if self._socket is None:
            return
        for _ in range(3):  # redundancy against packet loss; the drive's watchdog is the last line
            self._send_command(0.0, STOP_FLAG)
        self.last_command = 0.0
