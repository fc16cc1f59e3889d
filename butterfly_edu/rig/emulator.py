"""The rig emulator: :class:`~butterfly_edu.rig.sim.SimRig` in real time behind the UDP protocol.

It behaves like the rig computer (``PROTOCOL.md``, version 2):

- **Sessions.** The first valid reset or command from an idle emulator binds
  a session to its client: the source address and the session id the client
  put in the packet. Packets from any other address or session are dropped
  (and answered, at most 20 times a second, with a "busy" refusal) until the
  client ends the session (``END`` flag) or is silent for ``session_timeout``.
  Measurements go only to the bound client, with its session id. Between
  sessions the twin is paused (and the emulator idles): a session that
  starts without a reset finds it as the last one left it. A session
  starts only with a reset or a zero-torque command: an idle rig never
  takes torque from a packet that did not first open a session (as a drive
  needs an enable after a fault), so when a client dies and its session
  times out, a stranger's stream of torque commands (a flood) cannot take
  over the torque (refused, rate-limited, with code 5).
- **Sequence numbers** are compared modulo 2^32 within a window
  (:func:`~butterfly_edu.rig.protocol.is_newer`): duplicates and reordered
  packets are ignored, the counter may wrap, one packet far ahead cannot
  lock the client out.
- **Resets** restart the twin only as the first packets of a session, and
  only with a finite state within the speed limits; anything else is
  refused with a refusal packet, and the emulator keeps serving.
- **Watchdog.** Like a real drive: when no valid command has arrived for
  ``watchdog`` seconds (20 ms) the torque goes to zero and the measurements
  carry ``WATCHDOG`` until commands come again. It is armed by the session's
  first command (a reset leaves zero torque, nothing to guard), and it is
  checked every cycle on the monotonic clock against each command's arrival
  time, after a receive step whose work is bounded (packets and time per
  cycle), so a flood of packets cannot postpone it. Time in which the
  emulator itself did not run (the part beyond :data:`STALL_GAP` of a gap
  between two of its cycles, as when the machine stalls both ends of a
  loopback link) does not count as the client's silence: a drive on its own
  computer would not have been frozen with the PC. At least STALL_GAP of
  every gap counts, so a loop that is merely slow (many gaps just over
  STALL_GAP) still trips within a few of its cycles.
- **Shared key.** With a ``key``, only packets with a valid HMAC-SHA256 tag
  are accepted, and every packet sent carries one.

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

import gc
import math
import random
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

from .base import Fault
from .protocol import (
    END_FLAG, REFUSAL_BUSY, REFUSAL_INVALID_RESET, REFUSAL_KEY, REFUSAL_RUNNING, REFUSAL_START, STOP_FLAG, Command,
    MeasurementPacket, ProtocolError, Refusal, Reset, is_newer, pack, seq_add, unpack,
)
from .safety import SafetyLimits
from .sim import SimRig, robot_of
from .udp import request_realtime_priority

__all__ = ["Emulator", "Impairment", "MAX_PACKETS_PER_CYCLE", "RECEIVE_BUDGET", "MAX_RESET_ANGLE", "STALL_GAP"]

#: Most packets read per control cycle, and the share of the cycle the receive step may use:
#: the rest of the cycle (watchdog, twin, measurement) runs whatever arrives.
MAX_PACKETS_PER_CYCLE = 256
RECEIVE_BUDGET = 0.4
#: Largest |theta|, |phi| a reset may ask for (rad); speeds are bounded by SafetyLimits' defaults.
MAX_RESET_ANGLE = 1000.0
_DEFAULT_LIMITS = SafetyLimits(torque_limit=1.0)
#: A serving loop that did not run for longer than this (s) was frozen by the machine (both ends of
#: a loopback link freeze together): the frozen time does not count as the client's silence.
STALL_GAP = 0.005
#: Refusals to strangers (busy, no key) at most this often (s): no amplification of a flood.
_REFUSAL_INTERVAL = 0.05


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
        self.clean = not (impairment.loss or impairment.corrupt or impairment.duplicate or impairment.reorder)

    def __call__(self, data):
        if self.clean:
            return (data,)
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


@dataclass
class _Session:
    address: tuple
    id: int
    last_seq: int
    last_valid_at: float
    last_applied: int = 0
    commands: int = 0


def _reset_problem(packet):
    """Why a reset is unacceptable, or None."""
    # Short texts: a refusal carries 32 bytes of it.
    state = (packet.theta, packet.phi, packet.theta_d, packet.phi_d)
    if not all(math.isfinite(v) for v in state):
        return "state not finite"
    if max(abs(packet.theta), abs(packet.phi)) > MAX_RESET_ANGLE:
        return f"angle > {MAX_RESET_ANGLE:g} rad"
    if abs(packet.theta_d) > _DEFAULT_LIMITS.max_frame_speed:
        return f"theta_d {packet.theta_d:.3g} > {_DEFAULT_LIMITS.max_frame_speed:g} rad/s"
    if abs(packet.phi_d) > _DEFAULT_LIMITS.max_ball_speed:
        return f"phi_d {packet.phi_d:.3g} > {_DEFAULT_LIMITS.max_ball_speed:g} rad/s"
    return None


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
    key : bytes, optional
        Shared MAC key (:func:`~butterfly_edu.rig.protocol.load_key`); None: no MAC.
    session_timeout : float
        A session whose client sent nothing valid for this long ends (s).
    log : callable(str), optional
        Receives one line per event (session start and end, refusals, a
        client of another protocol version).
    realtime_priority : bool
        Serve under ``SCHED_FIFO`` when the OS allows (see :func:`~butterfly_edu.rig.udp.request_realtime_priority`).
    initial_seq : int, optional
        First measurement sequence number (default random).

    Attributes
    ----------
    stats, invalid : Counter
        Events, and dropped packets by reason.
    latencies : deque of float
        Measurement-to-command round trips seen by the emulator (s), the newest 100,000.
    watchdog_delays : list of float
        For each watchdog trip, the client's silence at the trip: the time from the last
        command's arrival, without the emulator's own frozen time (s).
    watchdog_wall_delays : list of float
        The same on the wall clock (frozen time included), the torque's real hold time (s).
    cycle_lateness_max : float
        Worst wake-up lateness of the serving loop (s).
    sessions : list of dict
        Each session's client, id, start and end reason.
    """

    def __init__(self, robot="icra2015", port=0, host="127.0.0.1", seed=0, watchdog=0.02, impairment=None,
                 noise=True, key=None, session_timeout=0.5, log=None, realtime_priority=True, initial_seq=None):
        self.robot = robot_of(robot)
        self.seed = seed
        self.noise = noise
        self.key = key or None
        self.watchdog = float(watchdog)
        self.session_timeout = float(session_timeout)
        self.period = self.robot.params.actuator.control_period
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((host, port))
        self.socket.setblocking(False)
        self.address = self.socket.getsockname()
        self.impairment = impairment or Impairment()
        self._tx_link = _Link(self.impairment)
        self._rx_link = _Link(Impairment(**{**vars(self.impairment), "seed": self.impairment.seed + 1}))
        self._log = log
        self.realtime_priority = realtime_priority
        self.scheduling = "not serving"
        self.rig = None
        self.session = None
        self.sessions = []
        self.stats = Counter()
        self.invalid = Counter()
        self.latencies = deque(maxlen=100_000)  # bounded: the emulator serves for hours
        self.watchdog_delays = []
        self.watchdog_wall_delays = []
        self.cycle_lateness_max = 0.0
        self.worst_stall = 0.0
        self._sent_at = {}
        self._seq = random.getrandbits(32) if initial_seq is None else int(initial_seq) & 0xFFFFFFFF
        self._ended = deque(maxlen=64)
        self._last_command_at = None  # arrival time of the newest applied command; None: watchdog disarmed
        self._stalled = self._stalled_at_command = 0.0  # time this loop was frozen, in all and at that command
        self._next_refusal = 0.0
        self._told = set()
        self._thread = None
        self._stop = threading.Event()
        self.watchdog_active = False

    @property
    def client(self):
        """Address of the bound client, or None."""
        return self.session.address if self.session is not None else None

    # -- lifecycle ------------------------------------------------------------
    def start(self):
        """Serve in a background thread."""
        self._thread = threading.Thread(target=self.serve, daemon=True, name="rig-emulator")
        self._thread.start()

    @property
    def serving(self):
        """True while the background thread of :meth:`start` serves."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self):
        """Stop serving and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.socket.close()

    def serve(self, duration=None):
        """Serve until :meth:`stop` (or for ``duration`` seconds)."""
        restore = lambda: None  # noqa: E731
        if self.realtime_priority:
            self.scheduling, restore = request_realtime_priority()
        else:
            self.scheduling = "normal"
        gc.collect()
        gc.freeze()  # later collections look only at new objects: no 0.1 s full collection mid-session
        try:
            self._serve(duration)
        finally:
            gc.unfreeze()
            restore()

    def _serve(self, duration):
        period = self.period
        start = time.perf_counter()
        tick = 0
        previous = None
        while not self._stop.is_set():
            cycle_start = time.perf_counter()
            if duration is not None and cycle_start - start > duration:
                break
            lateness = cycle_start - (start + tick * period)
            if lateness > self.cycle_lateness_max:
                self.cycle_lateness_max = lateness
            self._receive(cycle_start + RECEIVE_BUDGET * period)
            now = time.perf_counter()  # the deadline is judged now, not at the start of the cycle
            if previous is not None and now - previous > STALL_GAP:
                # This loop did not run (the machine froze it): that time is not the client's silence.
                self._stalled += now - previous - STALL_GAP
                self.stats["emulator stalls"] += 1
                self.worst_stall = max(self.worst_stall, now - previous)
                if now - previous > 0.02 and self.stats["stalls told"] < 100:
                    self.stats["stalls told"] += 1
                    self._event(f"serving loop frozen for {(now - previous) * 1e3:.1f} ms (not counted against "
                                f"the client)")
            previous = now
            self._expire(now)
            if self.rig is not None and self.session is not None:  # between sessions the twin is paused
                self._watchdog(now)
                self._send_measurement()
            tick += 1
            wait = start + tick * period - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.05:  # far behind (the machine stalled): resynchronise
                tick = int((time.perf_counter() - start) / period)
                self.stats["resynchronised"] += 1

    def summary(self):
        """One line: sessions, watchdog trips, stalls, refusals and dropped packets so far."""
        ended = Counter(str(item["end"]).split(" (")[0] for item in self.sessions)
        return (f"{len(self.sessions)} sessions ({ended['ended by the client']} ended by the client, "
                f"{ended['timed out']} timed out), {self.stats['watchdog trips']} watchdog trips, "
                f"{self.stats['emulator stalls']} stalls of the serving loop (worst {self.worst_stall * 1e3:.1f} ms), "
                f"{self.stats['resets refused']} resets refused, {self.stats['starts refused']} torque starts refused, "
                f"{self.stats['foreign packets']} foreign and "
                f"{sum(self.invalid.values())} invalid packets dropped; {self.scheduling}")

    def _event(self, text):
        self.stats["events"] += 1
        if self._log is not None:
            self._log(text)

    # -- packets --------------------------------------------------------------
    def _receive(self, budget_end):
        """Read and handle at most MAX_PACKETS_PER_CYCLE packets, and stop at ``budget_end``."""
        recvfrom, clock = self.socket.recvfrom, time.perf_counter
        for _ in range(MAX_PACKETS_PER_CYCLE):
            try:
                data, sender = recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # an ICMP error for an earlier send: consumed, go on
                continue
            except OSError:
                return
            arrival = clock()
            for item in self._rx_link(data):
                self._handle(item, sender, arrival)
            if arrival > budget_end:
                self.stats["receive budget used up"] += 1
                return
        self.stats["packet limit per cycle reached"] += 1

    def _handle(self, data, sender, arrival):
        session = self.session
        if session is not None and sender != session.address:
            # A stranger while a session runs: dropped without parsing, unless a refusal is due.
            self.stats["foreign packets"] += 1
            if arrival >= self._next_refusal:
                try:
                    packet = unpack(data, self.key)
                except ProtocolError:
                    return
                self._refuse_stranger(sender, packet, arrival)
            return
        try:
            packet = unpack(data, self.key)
        except ProtocolError as error:
            reason = str(error).split(" (")[0].split(":")[0]
            self.invalid[reason] += 1
            self._tell_once(sender, reason, error)
            if self.key and reason.startswith("MAC") and arrival >= self._next_refusal:
                # Session 0: the sender's session id is not trusted. Without a key the client can only
                # read an untagged refusal; with a wrong key it sees a tagged one fail its check.
                self._next_refusal = arrival + _REFUSAL_INTERVAL
                missing = reason.startswith("MAC missing")
                self._send_refusal(sender, 0, 0, REFUSAL_KEY, "set BUTTERFLY_RIG_KEY(_FILE)" if missing
                                   else "wrong key", key=None if missing else self.key)
            return
        if not isinstance(packet, (Command, Reset)):
            self.invalid["unexpected packet type"] += 1
            return
        if session is not None and packet.session != session.id:
            self.stats["foreign packets"] += 1
            if arrival >= self._next_refusal:
                self._refuse_stranger(sender, packet, arrival)
            return
        if session is None:
            if (sender, packet.session) in self._ended:
                self.stats["packets of ended sessions"] += 1  # e.g. the redundant STOP|END copies
                return
            if isinstance(packet, Command) and packet.flags & END_FLAG:
                self.stats["packets of ended sessions"] += 1
                return
            if isinstance(packet, Reset):
                problem = _reset_problem(packet)
                if problem is not None:
                    self._refuse_reset(sender, packet, problem)
                    return
            elif not packet.flags & STOP_FLAG and packet.torque != 0.0:
                # Torque only inside a session that opened with a reset or zero torque: after a
                # client's session times out, a stranger's torque stream cannot take the rig.
                self.stats["starts refused"] += 1
                if arrival >= self._next_refusal:
                    self._next_refusal = arrival + _REFUSAL_INTERVAL
                    self._tell_once(sender, "start", f"a session opened with torque {packet.torque:.4g} N m refused: "
                                                     f"a session starts with a reset or zero torque")
                    self._send_refusal(sender, packet.session, packet.seq, REFUSAL_START, "start: reset or 0 torque")
                return
            session = self._bind(sender, packet, arrival)
        elif not is_newer(packet.seq, session.last_seq):
            self.stats["stale packets"] += 1  # reordered, duplicated, or out of the window
            return
        session.last_seq = packet.seq
        session.last_valid_at = arrival
        if isinstance(packet, Reset):
            self._reset(sender, session, packet)
        else:
            self._command(session, packet, arrival)

    def _bind(self, sender, packet, arrival):
        session = _Session(sender, packet.session, packet.seq, arrival)
        self.session = session
        if self.rig is not None:
            self.rig.open()  # the twin was paused since the last session: its clock restarts from now
        self.sessions.append({"client": sender, "session": packet.session, "start": arrival, "end": None})
        self.stats["sessions"] += 1
        self._event(f"session {packet.session:#010x} from {sender[0]}:{sender[1]} started")
        return session

    def _end_session(self, why):
        session = self.session
        self.session = None
        self._ended.append((session.address, session.id))
        self._last_command_at = None
        self.watchdog_active = False
        if self.rig is not None:
            self.rig.write(0.0)
        self.sessions[-1]["end"] = why
        self._event(f"session {session.id:#010x} from {session.address[0]}:{session.address[1]} {why}")

    def _expire(self, now):
        if self.session is not None and now - self.session.last_valid_at > self.session_timeout:
            self.stats["sessions timed out"] += 1
            self._end_session(f"timed out ({self.session_timeout:g} s without a valid packet)")

    def _reset(self, sender, session, packet):
        if session.commands:
            self._refuse_reset(sender, packet, "the session is running; end it first", code=REFUSAL_RUNNING)
            return
        problem = _reset_problem(packet)
        rig = None
        if problem is None:
            try:
                rig = SimRig(self.robot, (packet.theta, packet.phi, packet.theta_d, packet.phi_d), seed=self.seed,
                             realtime=True, noise=self.noise)
                rig.open()
            except Exception as error:  # noqa: BLE001 - a bad state must not kill the emulator
                problem = f"{type(error).__name__}: {error}"
        if problem is not None:
            self._refuse_reset(sender, packet, problem)
            return
        self.rig = rig
        session.last_applied = packet.seq
        self._last_command_at = None  # zero torque after a reset: the first command arms the watchdog
        self.watchdog_active = False
        self.stats["resets"] += 1

    def _command(self, session, packet, arrival):
        if self.rig is None:
            self.rig = SimRig(self.robot, seed=self.seed, realtime=True, noise=self.noise)
            self.rig.open()
        session.last_applied = packet.seq
        session.commands += 1
        self._last_command_at = arrival
        self._stalled_at_command = self._stalled
        self.watchdog_active = False
        stop = packet.flags & (STOP_FLAG | END_FLAG)
        self.rig.write(0.0 if stop else packet.torque)
        self.stats["commands"] += 1
        sent = self._sent_at.pop(packet.answers, None)
        if sent is not None:
            self.latencies.append(arrival - sent)
        if packet.flags & END_FLAG:
            self._send_measurement()  # the client's last word gets its answer
            self._end_session("ended by the client")

    # -- refusals ---------------------------------------------------------------
    def _send_refusal(self, address, session_id, refused, code, text, key=True):
        self._seq = seq_add(self._seq)
        key = self.key if key is True else key
        data = pack(Refusal(session_id, self._seq, time.perf_counter(), refused, code, text), key)
        try:
            self.socket.sendto(data, address)
            self.stats["refusals sent"] += 1
        except OSError:
            self.stats["send errors"] += 1

    def _refuse_reset(self, sender, packet, problem, code=REFUSAL_INVALID_RESET):
        self.stats["resets refused"] += 1
        state = ", ".join(f"{v:.4g}" for v in (packet.theta, packet.phi, packet.theta_d, packet.phi_d))
        self._event(f"refused a reset to ({state}) from {sender[0]}:{sender[1]}: {problem}")
        self._send_refusal(sender, packet.session, packet.seq, code, problem)

    def _refuse_stranger(self, sender, packet, arrival):
        self._next_refusal = arrival + _REFUSAL_INTERVAL
        bound = self.session.address
        self._tell_once(sender, "foreign", f"packets from {sender[0]}:{sender[1]} (session {packet.session:#010x}) "
                                           f"refused: bound to {bound[0]}:{bound[1]}")
        self._send_refusal(sender, packet.session, packet.seq, REFUSAL_BUSY, f"bound to {bound[0]}:{bound[1]}")

    def _tell_once(self, sender, reason, text):
        if reason.startswith("protocol version") or reason in ("foreign", "start") or reason.startswith("MAC"):
            key = (sender[0], reason)
            if key not in self._told and len(self._told) < 1024:
                self._told.add(key)
                self._event(f"{sender[0]}:{sender[1]}: {text}")

    # -- the drive --------------------------------------------------------------
    def _watchdog(self, now):
        if self._last_command_at is None:
            return
        silent = now - self._last_command_at - (self._stalled - self._stalled_at_command)
        if silent > self.watchdog:
            if not self.watchdog_active:
                self.stats["watchdog trips"] += 1
                if len(self.watchdog_delays) < 100_000:
                    self.watchdog_delays.append(silent)
                    self.watchdog_wall_delays.append(now - self._last_command_at)
            self.watchdog_active = True
            self.rig.write(0.0)

    def _send_measurement(self):
        m = self.rig.read()
        session = self.session
        if session is None:
            return
        self._seq = seq_add(self._seq)
        faults = m.faults | (int(Fault.WATCHDOG) if self.watchdog_active else 0)
        packet = MeasurementPacket(session.id, self._seq, m.time, m.encoder, m.camera_seq, m.camera_valid,
                                   m.camera_x, m.camera_y, m.camera_time, m.torque, faults, session.last_applied)
        self._sent_at[self._seq] = time.perf_counter()
        if len(self._sent_at) > 2000:  # answers that never came (lost packets)
            for key in list(self._sent_at)[:1000]:
                del self._sent_at[key]
        for data in self._tx_link(pack(packet, self.key)):
            try:
                self.socket.sendto(data, session.address)
                self.stats["sent"] += 1
            except OSError:
                self.stats["send errors"] += 1
