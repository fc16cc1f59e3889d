"""The rig over UDP: :class:`UdpRig` talks the protocol of :mod:`butterfly_edu.rig.protocol` (version 2).

A run is one session: :meth:`UdpRig.open` picks a random session id and a
random first sequence number, sends a reset (or a zero command) and returns
only on a measurement of its own session that answers the newest of its
packets (the handshake is repeated until one does), so the first
:meth:`~UdpRig.read` shows the twin as this client's reset left it: no
stale ``WATCHDOG`` of an earlier session, and no earlier reset still in
flight to restart it. If the rig refuses
(a bad reset, a key required; or busy with another client for all of
``connect_timeout``: a crashed client's session times out on the rig after
0.5 s) ``open`` raises :class:`~butterfly_edu.rig.base.RigError` with the
rig's reason.

While open it keeps only the newest valid measurement of its session (newer
in sequence-number order modulo 2^32; duplicates, reordered, foreign and
invalid packets are dropped and counted), reads a bounded number of packets
per call, sends one command per :meth:`~UdpRig.write` answering that
measurement, and reports ``LINK_LOST`` when no valid measurement has arrived
for ``silence_timeout`` seconds, so the loop stops safely when the rig
computer dies (after a stall of this side itself, it first gives the rig two
periods to be heard). :meth:`~UdpRig.stop` sends zero torque with the ``STOP`` and
``END`` flags several times (packets may be lost), which ends the session.

Examples
--------
>>> from butterfly_edu.rig.emulator import Emulator
>>> from butterfly_edu.rig.udp import UdpRig
>>> emulator = Emulator("icra2015", port=0); emulator.start()
>>> with UdpRig(*emulator.address, initial_state=(0.0, 0.0, 0.0, 0.0)) as rig:
...     first = rig.read()
...     torque = rig.write(0.5)          # clamped to the limit
>>> torque, first.faults
(0.1, 0)
>>> emulator.stop()
"""
from __future__ import annotations

import gc
import os
import random
import select
import socket
import time
from collections import Counter

from ..parameters import preset as _preset
from .base import Fault, Measurement, Rig, RigError, RigSpec
from .protocol import (
    END_FLAG, REFUSAL_BUSY, STOP_FLAG, Command, MeasurementPacket, ProtocolError, Refusal, Reset, is_newer,
    load_key, pack, seq_add, unpack,
)

__all__ = ["UdpRig", "parse_rig_url", "request_realtime_priority", "MAX_PACKETS_PER_READ", "STALL_GAP"]

#: Most packets one read() takes from the socket. Measurements come one per rig period, only
#: from the rig's address (the socket is connected): 512 drains a 0.5 s stall of this side, so
#: the newest measurement is read, at a bounded cost (about 2 ms) if something floods that address.
MAX_PACKETS_PER_READ = 512
#: A gap between two reads longer than this (s) means this side was frozen, not the rig silent.
STALL_GAP = 0.005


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
        port = int(port)
    except ValueError:
        raise RigError(f"rig address {url!r}: port {port!r} is not a number") from None
    if not 0 < port < 65536:
        raise RigError(f"rig address {url!r}: port {port} is not in 1..65535")
    return host, port


def request_realtime_priority(priority=10):
    """Put the calling thread under ``SCHED_FIFO`` if the OS allows it (root or CAP_SYS_NICE).

    A 1 kHz loop at normal priority is preempted for milliseconds by any
    busy process (a 0.5 ms sleep overslept by 1 ms at p99 and 9 ms at worst
    on the course's loaded 2-core machine; under ``SCHED_FIFO`` 0.1 ms and
    3 ms). Returns ``(description, restore)``: a short text for reports and
    a function that puts the thread back to its previous policy (a no-op if
    nothing changed).

    Examples
    --------
    >>> text, restore = request_realtime_priority()
    >>> text.startswith(("SCHED_FIFO", "normal"))
    True
    >>> restore()
    """
    if not hasattr(os, "sched_setscheduler"):
        return "normal (no sched_setscheduler here)", lambda: None
    try:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0))
        if previous[0] == os.SCHED_FIFO:
            return f"SCHED_FIFO {previous[1].sched_priority} (already)", lambda: None
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        return f"normal ({error.strerror or error})", lambda: None

    def restore():
        try:
            os.sched_setscheduler(0, previous[0], previous[1])
        except OSError:
            pass

    return f"SCHED_FIFO {priority}", restore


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
        :meth:`open` fails if no answer arrives within it (s).
    key : bytes, optional
        Shared MAC key; by default :func:`~butterfly_edu.rig.protocol.load_key`
        (``$BUTTERFLY_RIG_KEY_FILE`` or ``$BUTTERFLY_RIG_KEY``), None if unset.
        Pass ``b""`` for no key whatever the environment says.
    session, initial_seq : int, optional
        Session id (nonzero) and first sequence number; random by default.
    realtime_priority : bool
        Run the thread that opens the rig under ``SCHED_FIFO`` while open, when
        the OS allows (:func:`request_realtime_priority`); see :attr:`scheduling`.

    Notes
    -----
    :meth:`open` freezes the objects that exist (:func:`gc.freeze`) until
    :meth:`close`: a full collection of the cyclic garbage collector in a
    process with the scientific stack loaded took 0.2-0.6 s on the course's
    2-core machine, ten times the rig's watchdog or more, and it can fall in
    any cycle of a run.
    """

    #: The rig computer applies a command at the start of its next cycle (PROTOCOL.md).
    applies_commands_at_next_cycle = True

    def __init__(self, host, port, preset="icra2015", initial_state=None, silence_timeout=0.05,
                 connect_timeout=2.0, key=None, session=None, initial_seq=None, realtime_priority=True):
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
        self.key = load_key() if key is None else (key or None)
        self.session = int(session) & 0xFFFFFFFF if session else random.getrandbits(32) | 1
        self._seq = random.getrandbits(32) if initial_seq is None else (int(initial_seq) - 1) & 0xFFFFFFFF
        self.realtime_priority = realtime_priority
        self.scheduling = "not open"
        self.stats = Counter()
        self.invalid = Counter()
        self.refusal = None
        self._restore_priority = lambda: None
        self._frozen_gc = False
        self._socket = None
        self._latest = None
        self._latest_at = None
        self._last_read_at = None
        self._start = None

    def open(self):
        # A full collection of the cyclic GC in a process that has loaded numpy/scipy/sympy takes
        # 0.2-0.6 s, far beyond the rig's 20 ms watchdog: freeze what exists (no collection now,
        # that would cost the same), so collections inside the run only look at objects made during it.
        gc.freeze()
        self._frozen_gc = True
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.connect(self.address)  # the kernel drops datagrams from any other address
        except OSError as error:
            self._socket.close()
            self._socket = None
            raise RigError(f"cannot reach the rig at udp://{self.address[0]}:{self.address[1]}: {error}") from None
        self._socket.setblocking(False)
        self._start = time.perf_counter()
        deadline = self._start + self.connect_timeout
        retry = 0.01
        while True:
            if self.initial_state is not None:
                self._seq = seq_add(self._seq)
                self._socket_send(pack(Reset(self.session, self._seq, 0.0, *map(float, self.initial_state)), self.key))
            else:
                self._send_command(0.0, 0)
            pause = time.perf_counter() + retry
            while time.perf_counter() < pause:
                self._drain()
                if self.refusal is not None and self.refusal.code != REFUSAL_BUSY:
                    self._fail(f"the rig at udp://{self.address[0]}:{self.address[1]} refused: "
                               f"{self.refusal.describe()}")
                p = self._latest
                if p is not None and p.last_command == self._seq:
                    break  # answers this side's newest packet: no earlier reset can still restart the twin
                time.sleep(0.0005)
            else:
                if time.perf_counter() > deadline:
                    if self.refusal is not None:  # busy all along
                        self._fail(f"the rig at udp://{self.address[0]}:{self.address[1]} refused for "
                                   f"{self.connect_timeout:g} s: {self.refusal.describe()}")
                    self._fail(f"no answer from the rig at udp://{self.address[0]}:{self.address[1]} within "
                               f"{self.connect_timeout:g} s{self._rejected_summary()}")
                retry = min(2 * retry, 0.1)  # a busy rig refuses at most 20 times a second
                continue
            break
        self.refusal = None  # a 'busy' of the handshake is over
        if self.realtime_priority:
            self.scheduling, self._restore_priority = request_realtime_priority()
        else:
            self.scheduling = "normal"
        super().open()

    def _fail(self, message):
        self._socket.close()
        self._socket = None
        self._unfreeze_gc()
        raise RigError(message)

    def _unfreeze_gc(self):
        if self._frozen_gc:
            gc.unfreeze()
            self._frozen_gc = False

    def _rejected_summary(self):
        if not self.invalid:
            return ""
        reason, count = self.invalid.most_common(1)[0]
        return f"; {sum(self.invalid.values())} packets rejected, most for: {reason}"

    @property
    def seq(self):
        """The sequence number of the last packet sent (it wraps modulo 2^32)."""
        return self._seq

    def abandon(self):
        """Drop the link without stopping or ending the session, as a crashed client does.

        The rig's watchdog zeroes the torque and its session times out; nothing more is sent.
        """
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        self.close()

    def close(self):
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        self._restore_priority()
        self._restore_priority = lambda: None
        self._unfreeze_gc()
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
        recv = self._socket.recv
        for _ in range(MAX_PACKETS_PER_READ):
            try:
                data = recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats["receive errors"] += 1
                return
            try:
                packet = unpack(data, self.key)
            except ProtocolError as error:
                self.invalid[str(error).split(" (")[0].split(":")[0]] += 1
                continue
            if packet.session != self.session and not (isinstance(packet, Refusal) and packet.session == 0):
                self.stats["foreign session"] += 1
                continue
            if isinstance(packet, Refusal):
                self.refusal = packet
                self.stats["refusals"] += 1
                continue
            if not isinstance(packet, MeasurementPacket):
                self.invalid["unexpected packet type"] += 1
                continue
            if self._latest is not None and not is_newer(packet.seq, self._latest.seq):
                self.stats["stale measurements"] += 1
                continue
            self._latest = packet
            self._latest_at = time.perf_counter()
            self.stats["measurements"] += 1

    def read(self):
        if self._socket is None:
            raise RigError("UdpRig is not open")
        self._drain()
        now = time.perf_counter()
        silence = now - self._latest_at
        if silence > self.silence_timeout and self._last_read_at is not None and now - self._last_read_at > STALL_GAP:
            # This side was frozen itself (the machine stalled): give the rig two periods to be heard.
            select.select([self._socket], [], [], 2 * self.spec.control_period)
            self._drain()
            self.stats["own stalls"] += 1
            silence = time.perf_counter() - self._latest_at
        self._last_read_at = now
        p = self._latest
        faults = p.faults
        if silence > self.silence_timeout:
            self.stats["silence"] += 1
            faults |= int(Fault.LINK_LOST)
        if self.refusal is not None:
            faults |= int(Fault.RIG_ERROR)  # e.g. the session timed out on the rig
        return Measurement(p.seq, p.timestamp, p.encoder, p.camera_seq, p.camera_valid, p.camera_x, p.camera_y,
                           p.camera_time, p.torque, faults)

    def _send_command(self, torque, flags):
        self._seq = seq_add(self._seq)
        answers = self._latest.seq if self._latest is not None else 0
        self._socket_send(pack(Command(self.session, self._seq, time.perf_counter(), torque, answers, flags),
                               self.key))

    def _send(self, torque):
        if self._socket is None:
            raise RigError("UdpRig is not open")
        self._send_command(torque, 0)

    def stop(self):
        if self._socket is None:
            return
        for _ in range(3):  # redundancy against packet loss; the drive's watchdog is the last line
            self._send_command(0.0, STOP_FLAG | END_FLAG)
        self.last_command = 0.0
