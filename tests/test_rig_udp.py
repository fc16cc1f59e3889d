"""Rig adapter over UDP: protocol fields, the emulator, bad and hostile networks, a dead rig, and the CLI.

The network fault-injection catalogue (bad reset, flood, torque-first start, foreign source,
sequence lock-out, reconnect, wrong key, old protocol version) is
:data:`NETWORK_FAULTS`: each case attacks a live emulator over real UDP
sockets on 127.0.0.1 and returns a one-line report; the test checks that the
emulator still serves, that the case ended in its safe state, and that a
normal session works right after it. The 20-session soak runs ``rig
emulate`` as users do.
"""
from __future__ import annotations

import math
import os
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from butterfly_edu.rig import Emulator, Fault, Impairment, RigError, SimRig, UdpRig, load_log, orbit_start_state, run_loop
from butterfly_edu.rig import cli
from butterfly_edu.rig.protocol import (
    END_FLAG, HEADER, MAC_FLAG, MAGIC, MAX_SEQ_JUMP, PAYLOADS, STOP_FLAG, TAG_BYTES, VERSION, Command,
    MeasurementPacket, ProtocolError, Refusal, Reset, is_newer, load_key, pack, seq_add, unpack,
)
from test_rig_core import RELAXED

# Real time on loopback: run alone (./course test runs these after the parallel part).
pytestmark = pytest.mark.realtime

KEY = b"course lab key, 32 bytes long..."
# The command users run (the venv's console script), or the same entry point through python -m.
_SCRIPT = Path(sys.executable).with_name("butterfly-edu")
BUTTERFLY_EDU = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "butterfly_edu.cli"]


# -- packets ----------------------------------------------------------------------------------
def test_every_field_round_trips_with_and_without_a_mac():
    packets = [
        MeasurementPacket(session=0xDEADBEEF, seq=2**32 - 1, timestamp=12.25, encoder=-(2**40), camera_seq=77,
                          camera_valid=True, camera_x=-0.0123, camera_y=0.0851, camera_time=12.24, torque=-0.05,
                          faults=0b1010_0101, last_command=99),
        Command(session=1, seq=5, timestamp=1.0, torque=0.0999, answers=4, flags=STOP_FLAG | END_FLAG),
        Reset(session=7, seq=1, timestamp=0.0, theta=0.1, phi=-0.2, theta_d=0.3, phi_d=1.5),
        Refusal(session=7, seq=3, timestamp=2.0, refused=1, code=1, text="state (nan, 0, 0, 0) is not finite"),
    ]
    for packet in packets:
        for key in (None, KEY):
            data = pack(packet, key)
            got = unpack(data, key)
            if isinstance(packet, Refusal):  # the text field is 32 bytes
                assert got.text == packet.text.encode()[:32].decode()
                got = packet
            assert got == packet
            magic, version, kind, flags, session, seq, timestamp = HEADER.unpack_from(data)
            assert (magic, version, session, seq, timestamp) == (MAGIC, VERSION, packet.session, packet.seq,
                                                                 packet.timestamp)
            assert flags == (MAC_FLAG if key else 0)
            assert len(data) == HEADER.size + PAYLOADS[kind].size + (TAG_BYTES if key else 0) + 4
            assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])
    nan = unpack(pack(MeasurementPacket(1, 1, 0.0, 0, 0, False, math.nan, math.nan, math.nan, math.nan, 0, 0)))
    assert math.isnan(nan.camera_x) and not nan.camera_valid


def _with_crc(body):
    return body + struct.pack("<I", zlib.crc32(body))


def _version_1_command(seq=1, torque=0.05):
    """A command as a version-1 client (butterfly-edu before this protocol) sends it."""
    return _with_crc(struct.pack("<4sBBHId", MAGIC, 1, 2, 0, seq, 0.0) + struct.pack("<dII", torque, 0, 0))


def test_corrupt_wrong_version_wrong_key_and_malformed_packets_are_rejected():
    data = pack(Command(3, 1, 0.0, 0.01, 0, 0))
    for index in (0, 5, 8, 24, len(data) - 1):
        bad = data[:index] + bytes([data[index] ^ 0xFF]) + data[index + 1:]
        with pytest.raises(ProtocolError, match="checksum"):
            unpack(bad)
    with pytest.raises(ProtocolError, match="protocol version 1, this side speaks version 2"):
        unpack(_version_1_command())
    with pytest.raises(ProtocolError, match="magic"):
        unpack(_with_crc(b"XXXX" + data[4:-4]))
    with pytest.raises(ProtocolError, match="unknown packet type 9"):
        unpack(_with_crc(data[:5] + bytes([9]) + data[6:-4]))
    with pytest.raises(ProtocolError, match="must be 44 bytes"):
        unpack(_with_crc(data[:-4] + b"\0"))
    with pytest.raises(ProtocolError, match="too short"):
        unpack(b"BFLY")
    tagged = pack(Command(3, 1, 0.0, 0.01, 0, 0), KEY)
    with pytest.raises(ProtocolError, match="MAC missing"):
        unpack(data, KEY)
    with pytest.raises(ProtocolError, match="MAC mismatch"):
        unpack(tagged, b"x" * 32)
    with pytest.raises(ProtocolError, match="no shared key"):
        unpack(tagged)
    # A forged tag with a correct CRC is still caught by the MAC.
    forged = bytearray(tagged[:-4])
    forged[24] ^= 1
    with pytest.raises(ProtocolError, match="MAC mismatch"):
        unpack(_with_crc(bytes(forged)), KEY)


def test_sequence_numbers_compare_modulo_2_32_within_a_window():
    assert is_newer(0, 2**32 - 1) and is_newer(5, 2**32 - 3) and not is_newer(2**32 - 3, 5)
    assert not is_newer(7, 7) and not is_newer(6, 7)
    assert is_newer(7 + MAX_SEQ_JUMP, 7) and not is_newer(7 + MAX_SEQ_JUMP + 1, 7)
    assert not is_newer(2**32 - 1, 100)  # the lock-out packet of issue 14 is simply old
    assert seq_add(2**32 - 1) == 0 and seq_add(5, 2**32) == 5


def test_shared_key_from_a_file_or_the_environment(tmp_path):
    path = tmp_path / "rig.key"
    path.write_bytes(KEY + b"\n")
    assert load_key(path, environ={}) == KEY
    assert load_key(environ={"BUTTERFLY_RIG_KEY_FILE": str(path)}) == KEY
    assert load_key(environ={"BUTTERFLY_RIG_KEY": KEY.decode()}) == KEY
    assert load_key(environ={}) is None
    with pytest.raises(ValueError, match="at least 16"):
        load_key(environ={"BUTTERFLY_RIG_KEY": "short"})
    with pytest.raises(ValueError, match="not a regular file"):
        load_key(tmp_path, environ={})
    with pytest.raises(ValueError, match="No such file"):
        load_key(tmp_path / "missing", environ={})
    big = tmp_path / "big.key"
    big.write_bytes(b"k" * 5000)
    with pytest.raises(ValueError, match="at most 4096"):
        load_key(big, environ={})


# -- the emulator and the client ------------------------------------------------------------
@pytest.fixture
def emulator_factory(solution):
    made = []

    def make(**kwargs):
        emulator = Emulator(solution.robot, seed=1, **kwargs)
        emulator.start()
        made.append(emulator)
        return emulator

    yield make
    for emulator in made:
        emulator.stop()


def _xi_rms(log):
    xi = log["transverse"][:, 0]
    return float(np.sqrt(np.nanmean(xi[500:] ** 2)))


def test_same_result_on_simrig_lockstep_and_through_the_emulator(solution, emulator_factory, tmp_path):
    start = orbit_start_state(solution)
    sim = run_loop(SimRig(solution.robot, start, seed=1), solution, 3.0, log_path=tmp_path / "a.npz", deadline=RELAXED)
    emulator = emulator_factory()
    udp = run_loop(UdpRig(*emulator.address, initial_state=start), solution, 3.0, log_path=tmp_path / "b.npz",
                   deadline=RELAXED)
    assert sim.ok and udp.ok, udp.summary()
    a, _ = load_log(tmp_path / "a.npz")
    b, _ = load_log(tmp_path / "b.npz")
    # Same orbit within noise: the ball's progress after 3 s, and small transverse errors on both.
    # The real-time path adds timer jitter and the rig's one period (or more) from a measurement
    # to the command acting, which run_loop predicts across (rig/timing.py). Without that
    # prediction the UDP run's xi RMS was 0.3-0.45 and the progress differed by up to 0.445 rad
    # (CI). With it, 20 runs on the loaded 2-core machine: progress difference -0.005 +- 0.050 rad,
    # worst 0.15 (a start 7.5 ms late); xi RMS 0.09-0.21 (lock-step 0.14). Bounds: 2x the worst.
    assert abs(a["phi_hat"][-1] - b["phi_hat"][-1]) < 0.3
    assert _xi_rms(a) < 0.3 and _xi_rms(b) < 0.4
    assert emulator.stats["commands"] > 2500 and not emulator.invalid
    assert emulator.sessions[0]["end"] == "ended by the client" and emulator.session is None


def test_bad_network_is_survived(solution, emulator_factory):
    emulator = emulator_factory(impairment=Impairment(loss=0.1, duplicate=0.05, reorder=0.05, corrupt=0.02, seed=4))
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution))
    report = run_loop(rig, solution, 2.0, deadline=RELAXED)
    assert report.ok, report.summary()
    assert emulator.invalid["checksum mismatch"] > 0 and emulator.stats["stale packets"] > 0
    assert rig.invalid["checksum mismatch"] > 0 and rig.stats["stale measurements"] > 0


def test_first_read_is_clean_and_the_watchdog_zeroes_torque_when_commands_stop(solution, emulator_factory):
    emulator = emulator_factory()
    with UdpRig(*emulator.address, initial_state=orbit_start_state(solution)) as rig:
        time.sleep(0.1)  # a slow start: a reset leaves zero torque, so the watchdog is not armed yet
        assert rig.read().faults == 0
        rig.write(0.05)
        time.sleep(0.1)  # no commands: the watchdog trips
        m = rig.read()
        assert m.faults & Fault.WATCHDOG
        assert emulator.rig.commanded_torque == 0.0 and abs(m.torque) < 0.01
        rig.write(0.02)
        time.sleep(0.01)
        assert not rig.read().faults & Fault.WATCHDOG
    assert emulator.watchdog_delays and max(emulator.watchdog_delays) < 0.1


def test_the_emulators_own_freeze_is_not_the_clients_silence(solution):
    """Both ends of a loopback link freeze together when the machine stalls; a drive on its own
    computer would not have. The watchdog counts only time in which the emulator ran."""
    emulator = Emulator(solution.robot, seed=1)
    try:
        emulator.rig = SimRig(solution.robot, orbit_start_state(solution), realtime=True)
        emulator.rig.open()
        emulator._last_command_at, emulator._stalled_at_command = 100.0, 0.0
        emulator._stalled = 0.060  # the serving loop was frozen for 60 ms since that command
        emulator._watchdog(100.070)  # 70 ms of wall time, 10 ms of it awake: no trip
        assert not emulator.watchdog_active
        emulator._watchdog(100.081)  # 21 ms awake without a command: trip
        assert emulator.watchdog_active and emulator.rig.commanded_torque == 0.0
        assert emulator.watchdog_delays == [pytest.approx(0.021)]
    finally:
        emulator.socket.close()


def _emulate(*args, env=None):
    """``butterfly-edu rig emulate`` as a subprocess: ``(process, port)``."""
    process = subprocess.Popen([*BUTTERFLY_EDU, "rig", "emulate", "--port", "0", *args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = process.stdout.readline()
    assert line.startswith("listening on"), line + process.stderr.read()
    return process, int(line.strip().rsplit(":", 1)[1])


def _end(process):
    """Stop an emulator subprocess the way a user does (SIGTERM): ``(returncode, stderr)``."""
    if process.poll() is None:
        process.terminate()
    try:
        _, err = process.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        _, err = process.communicate()
    return process.returncode, err


def _session_events(err):
    """The session start and end lines of ``rig emulate``'s stderr."""
    return [line for line in err.splitlines() if line.startswith("rig emulate: session ")]


def test_killed_emulator_is_detected_and_the_loop_stops(solution, tmp_path):
    process, port = _emulate()
    try:
        def kill_mid_run(info):  # once the run is under way (robust against a slow start on a busy machine)
            if info["t"] > 0.5 and process.poll() is None:
                process.kill()

        rig = UdpRig("127.0.0.1", port, initial_state=orbit_start_state(solution), connect_timeout=10.0)
        start = time.perf_counter()
        report = run_loop(rig, solution, 10.0, log_path=tmp_path / "r.npz", deadline=RELAXED,
                          status_callback=kill_mid_run)
        assert time.perf_counter() - start < 6.0
        assert report.status == "stopped" and report.faults & Fault.LINK_LOST, report.summary()
        assert load_log(tmp_path / "r.npz")[1]["status"] == "stopped"
    finally:
        process.kill()
        process.wait(timeout=5)


def test_no_rig_at_the_address_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RigError, match="no answer from the rig"):
        UdpRig("127.0.0.1", port, connect_timeout=0.2).open()


# -- the network fault-injection catalogue --------------------------------------------------
def _still_serves(emulator, solution, attempts=3):
    """A normal 0.3 s session right after an attack: the emulator is healthy.

    A session that a measured freeze of the machine stopped (this process's wake-up, or the
    emulator's serving loop, late by :data:`FREEZE` or more: see the soak below) is
    run again, ``attempts`` in all; one that stopped without such a freeze fails at once.
    """
    for _ in range(attempts):
        emulator.worst_stall = 0.0  # the emulator's longest freeze during this session
        rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution), key=emulator.key or b"",
                     connect_timeout=5.0)
        report = run_loop(rig, solution, 0.3, deadline=RELAXED)
        if report.ok and rig.stats["measurements"] > 0:
            return True, report.reason
        freeze = max(report.extra["lateness_max"], emulator.worst_stall)
        if freeze <= FREEZE:
            return False, f"{report.reason} (no freeze of the machine: worst {freeze * 1e3:.1f} ms)"
    return False, f"{report.reason} ({attempts} sessions, each stopped by a freeze of the machine)"


def _wait_for(condition, timeout=5.0):
    """Poll ``condition`` until it holds (the emulator thread handles packets within a cycle or so)."""
    end = time.perf_counter() + timeout
    while not condition() and time.perf_counter() < end:
        time.sleep(0.005)
    return condition()


def _raw_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def fault_bad_reset(emulator, solution):
    """Resets with NaN, inf, a huge speed or a far angle: refused with a reason, nothing restarts."""
    lines = []
    for state in [(math.nan, 0, 0, 0), (0, math.inf, 0, 0), (0, 0, 0, 1e6), (0, 0, -1e9, 0), (1e300, 0, 0, 0)]:
        with pytest.raises(RigError, match="refused: invalid reset") as error:
            UdpRig(*emulator.address, initial_state=state, connect_timeout=2.0).open()
        lines.append(str(error.value))
    assert emulator.stats["resets refused"] == 5 and emulator.stats["resets"] == 0 and emulator.rig is None
    assert emulator.session is None  # a refused reset binds nothing
    return lines[2]


def fault_flood(emulator, solution):
    """600k packets/s of garbage from another host: the 20 ms watchdog still acts on time."""
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution))
    rig.open()
    host, port = emulator.address
    flooder = subprocess.Popen([sys.executable, "-c", (
        "import os, socket, struct, sys, time, zlib\n"
        "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        f"a = ({host!r}, {port})\n"
        "body = struct.pack('<4sBBHIId', b'BFLY', 2, 2, 0, 99, 1, 0.0) + struct.pack('<dII', 0.1, 0, 0)\n"
        "junk = [os.urandom(n) for n in (20, 44, 80, 600)] + [body + struct.pack('<I', zlib.crc32(body))]\n"
        "print('go', flush=True)\n"
        "end = time.perf_counter() + 1.5\n"
        "while time.perf_counter() < end:\n"
        "    for j in junk: s.sendto(j, a)\n")], stdout=subprocess.PIPE, text=True)
    try:
        assert flooder.stdout.readline().strip() == "go"
        time.sleep(0.2)  # the flood is on
        before = emulator.stats["foreign packets"]
        commands_before = emulator.stats["commands"]
        for _ in range(300):  # hold the torque limit for 0.3 s, as a controller might
            rig.write(0.1)
            rig.read()
            time.sleep(0.001)
        commands_through = emulator.stats["commands"] - commands_before
        rig.abandon()  # the client dies in the middle of the flood
        time.sleep(0.3)
        flooded = emulator.stats["foreign packets"] - before
    finally:
        flooder.kill()
        flooder.wait(timeout=5)
    delays, wall = emulator.watchdog_delays, emulator.watchdog_wall_delays
    assert flooded > 20_000, f"the flood was too weak to test anything ({flooded} packets)"
    assert emulator.stats["receive budget used up"] + emulator.stats["packet limit per cycle reached"] > 0
    # The flood also drowns the client's own packets (one socket buffer, filled faster than any
    # receiver drains it): some of its commands arrive (here 3-7 gaps of > 20 ms in the 0.3 s),
    # or, on a faster flooder, none. Its session may time out before the check (0.5 s without
    # a valid packet; on CI it did). Safe in every case: zero torque, the watchdog on or the
    # session over, and no stranger took the rig (the flood's torque commands open no session).
    assert emulator.rig.commanded_torque == 0.0, emulator.rig.commanded_torque
    assert emulator.watchdog_active or emulator.session is None
    assert emulator.stats["sessions"] == 1, emulator.sessions
    if commands_through:  # the watchdog was armed: it acted on time
        assert delays, "the watchdog never tripped"
        # Before the fix the held torque lasted 0.1-0.5 s under a flood. On time means the 20 ms plus
        # one cycle; the rest is margin for a stalled emulator thread, 5x below the old failure.
        assert max(delays) < emulator.watchdog + 0.02, delays
        trips = (f"watchdog tripped {delays[-1] * 1e3:.1f} ms after the last command ({len(delays)} trips, "
                 f"worst {max(delays) * 1e3:.1f} ms, on the wall clock {max(wall) * 1e3:.1f} ms)")
    else:
        assert emulator.session is None and not delays  # never armed: the session's end zeroed the torque
        trips = "every command of the client drowned, its session timed out"
    ended = "session timed out" if emulator.session is None else "session held"
    return (f"flood of {flooded} packets in 0.5 s, {commands_through} of 300 commands through: {trips}, "
            f"torque zero, {ended}, {emulator.stats['starts refused']} torque starts refused")


def fault_torque_first(emulator, solution):
    """A stranger's torque command to an idle rig opens nothing; a zero command opens a session."""
    stranger = _raw_socket()
    stranger.sendto(pack(Command(0x5EC0_0002, 1, 0.0, 0.05, 0, 0)), emulator.address)
    refusal = unpack(stranger.recv(2048))
    stranger.close()
    assert isinstance(refusal, Refusal) and refusal.code == 5 and refusal.refused == 1, refusal
    assert emulator.session is None and emulator.rig is None and emulator.stats["starts refused"] == 1
    with UdpRig(*emulator.address) as rig:  # no reset: the handshake is a zero command
        first = rig.read()
        rig.stop()
    assert first.faults == 0 and emulator.stats["sessions"] == 1
    return f"torque-first packet refused ({refusal.describe()}), a zero-torque start is served"


def fault_foreign_source(emulator, solution):
    """Another host's valid commands and resets mid-run: no redirect, no restart, 'busy' refusals."""
    stranger = _raw_socket()
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution))
    sent = [0]

    def attack(info):
        # valid packets of its own session, and of the client's session id (a spoofed session)
        for session in (0x5EC0_0001, rig.session):
            for packet in (Command(session, sent[0] + 1, 0.0, 0.1, 0, 0),
                           Reset(session, sent[0] + 2, 0.0, 0.0, 0.0, 5.0, 0.0)):
                stranger.sendto(pack(packet), emulator.address)
                sent[0] += 1

    report = run_loop(rig, solution, 1.5, deadline=RELAXED, status_callback=attack)
    refusals, measurements = 0, 0
    stranger.setblocking(False)
    while True:
        try:
            packet = unpack(stranger.recv(2048))
        except BlockingIOError:
            break
        refusals += isinstance(packet, Refusal) and packet.code == 2
        measurements += isinstance(packet, MeasurementPacket)
    stranger.close()
    assert report.ok, report.summary()
    assert emulator.stats["resets"] == 1 and emulator.stats["sessions"] == 1  # only the client's own reset
    assert measurements == 0 and 1 <= refusals <= 1.5 / 0.05 + 2  # rate-limited, no amplification
    assert emulator.stats["foreign packets"] == sent[0]
    return f"{sent[0]} foreign packets: {refusals} 'busy' refusals, 0 measurements redirected, run {report.status}"


def fault_sequence_lock_out(emulator, solution):
    """The client's counter wraps through 2^32 - 1 -> 0, and a forged 2^32 - 1 from its address is old."""
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution), initial_seq=2**32 - 200)
    forged = [0]

    def forge(info):  # from the client's own socket, with its session: only the sequence number is hostile
        if forged[0] == 0 and info["t"] > 0.4:
            rig._socket.send(pack(Command(rig.session, 2**32 - 1, 0.0, 0.1, 0, 0)))
            forged[0] = 1

    report = run_loop(rig, solution, 1.0, deadline=RELAXED, status_callback=forge)
    assert forged[0] and report.ok, report.summary()
    assert rig.seq < 2**31 and emulator.stats["commands"] >= 900  # wrapped, and every command kept working
    assert emulator.stats["stale packets"] == 1
    assert emulator.stats["watchdog trips"] == 0
    return f"sequence wrapped to {rig.seq}, forged seq 2^32-1 ignored, run {report.status} ({report.cycles} cycles)"


def fault_reconnect(emulator, solution):
    """A client that dies without ending its session: the next one gets 'busy', then the rig, clean."""
    crashed = UdpRig(*emulator.address, initial_state=orbit_start_state(solution))
    crashed.open()
    for _ in range(50):
        crashed.write(0.05)
        time.sleep(0.001)
    crashed.abandon()  # killed: no STOP, no END
    start = time.perf_counter()
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution), connect_timeout=5.0)
    rig.open()
    waited = time.perf_counter() - start
    first = rig.read()
    rig.stop()
    rig.close()
    _wait_for(lambda: emulator.session is None)
    assert first.faults == 0, Fault(first.faults).describe()
    assert rig.stats["refusals"] >= 1 and waited < emulator.session_timeout + 1.0
    assert emulator.sessions[0]["end"].startswith("timed out") and emulator.sessions[1]["end"] == "ended by the client"
    assert emulator.stats["watchdog trips"] == 1  # the crashed client's torque was zeroed
    return f"reconnected after {waited:.2f} s (old session {emulator.sessions[0]['end']}), first read clean"


def fault_wrong_key(emulator, solution):
    """A lab rig with a shared key: no key and a wrong key are both clear errors; the right key works."""
    with pytest.raises(RigError, match="requires a shared key"):
        UdpRig(*emulator.address, initial_state=orbit_start_state(solution), key=b"", connect_timeout=2.0).open()
    with pytest.raises(RigError, match="no answer.*rejected.*MAC") as error:
        UdpRig(*emulator.address, initial_state=orbit_start_state(solution), key=b"w" * 32,
               connect_timeout=0.5).open()
    assert emulator.invalid["MAC mismatch"] > 0 and emulator.stats["sessions"] == 0
    return str(error.value)


def fault_old_protocol_version(emulator, solution):
    """A version-1 client: its packets are refused by version, and the emulator says so once."""
    old = _raw_socket()
    for seq in range(1, 21):
        old.sendto(_version_1_command(seq), emulator.address)
    time.sleep(0.1)
    old.close()
    assert emulator.invalid["protocol version 1, this side speaks version 2"] == 20
    assert emulator.session is None and emulator.rig is None
    lines = [line for line in emulator.log_lines if "protocol version 1" in line]
    assert len(lines) == 1, emulator.log_lines
    # And the other way round: this client against a rig that still speaks version 1.
    old_rig = _raw_socket()
    stop = threading.Event()

    def serve_version_1():
        measurement = struct.pack("<4sBBHId", MAGIC, 1, 1, 0, 1, 0.0) + PAYLOADS[1].pack(0, 0, False, *[0.0] * 4, 0, 0)
        while not stop.is_set():
            try:
                _, client = old_rig.recvfrom(2048)
            except OSError:
                continue
            old_rig.sendto(_with_crc(measurement), client)

    server = threading.Thread(target=serve_version_1, daemon=True)
    server.start()
    try:
        with pytest.raises(RigError, match="rejected, most for: protocol version 1") as error:
            UdpRig(*old_rig.getsockname(), initial_state=(0.0, 0.0, 0.0, 0.0), connect_timeout=0.3).open()
    finally:
        stop.set()
        server.join(timeout=2)
        old_rig.close()
    return f"{lines[0]}; and a client's view: {error.value}"


NETWORK_FAULTS = {
    "bad_reset": (fault_bad_reset, {}),
    "flood": (fault_flood, {}),
    "torque_first": (fault_torque_first, {}),
    "foreign_source": (fault_foreign_source, {}),
    "sequence_lock_out": (fault_sequence_lock_out, {}),
    "reconnect": (fault_reconnect, {}),
    "wrong_key": (fault_wrong_key, {"key": KEY}),
    "old_protocol_version": (fault_old_protocol_version, {}),
}


@pytest.mark.parametrize("name", list(NETWORK_FAULTS))
def test_network_fault_catalogue(name, solution, emulator_factory):
    attack, options = NETWORK_FAULTS[name]
    log_lines = []
    emulator = emulator_factory(log=log_lines.append, **options)
    emulator.log_lines = log_lines
    report = attack(emulator, solution)
    assert isinstance(report, str) and report and "\n" not in report and "Traceback" not in report, report
    assert emulator.serving, "the emulator died"
    ok, reason = _still_serves(emulator, solution)
    assert ok, f"{name}: the emulator does not serve a normal session afterwards: {reason}"
    assert all("\n" not in line for line in log_lines)
    print(f"{name}: {report}")


# -- sessions, back to back, as users run them -----------------------------------------------
def test_rig_emulate_and_rig_run_as_commands_run_stop_run_again(solution_path, tmp_path):
    process, port = _emulate("--seed", "3")
    try:
        for i in range(2):  # the second run on one emulator was the one that failed at cycle 1
            log = tmp_path / f"run{i}.npz"
            done = subprocess.run([*BUTTERFLY_EDU, "rig", "run", str(solution_path),
                                   "--rig", f"udp://127.0.0.1:{port}", "--rig-preset", "icra2015",
                                   "--duration", "2", "--deadline", "0.05",
                                   "--log", str(log)], capture_output=True, text=True, timeout=120)
            assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
            assert "run completed" in done.stdout and "Traceback" not in done.stderr
            arrays, meta = load_log(log)
            assert meta["status"] == "completed" and not arrays["rig_faults"].any()
        # A bad reset from a raw socket does not kill the command-line emulator either.
        with _raw_socket() as s:
            s.sendto(pack(Reset(77, 1, 0.0, math.nan, 0.0, 0.0, 0.0)), ("127.0.0.1", port))
            refusal = unpack(s.recv(2048))
        assert isinstance(refusal, Refusal) and refusal.text == "state not finite"
        assert process.poll() is None
    finally:
        code, err = _end(process)
    assert code == 0 and "Traceback" not in err, err
    events = _session_events(err)
    assert sum(line.endswith("ended by the client") for line in events) == 2, err
    assert "refused a reset" in err and "2 sessions (2 ended by the client, 0 timed out)" in err.splitlines()[-1]


def test_rig_run_against_a_keyed_emulator(solution_path, tmp_path):
    key_file = tmp_path / "rig.key"
    key_file.write_bytes(KEY)
    env = {k: v for k, v in os.environ.items() if not k.startswith("BUTTERFLY_RIG_KEY")}
    process, port = _emulate("--key-file", str(key_file), env=env)
    try:
        command = [*BUTTERFLY_EDU, "rig", "run", str(solution_path),
                   "--rig", f"udp://127.0.0.1:{port}", "--rig-preset", "icra2015", "--duration", "0.5",
                   "--deadline", "0.05"]
        refused = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
        assert refused.returncode == 1 and "requires a shared key" in refused.stdout + refused.stderr
        assert "Traceback" not in refused.stderr
        done = subprocess.run(command + ["--key-file", str(key_file)], capture_output=True, text=True, timeout=120,
                              env=env)
        assert done.returncode == 0 and "run completed" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    finally:
        code, err = _end(process)
    assert code == 0 and "MAC" in err and "Traceback" not in err, err


SOAK_SESSIONS, SOAK_SECONDS = 20, 5.0
#: Sessions a measured freeze of the machine may end early; each is run again at once (as a TA would)
#: and the run must then complete. Measured on the 2-core VMs: an idle machine froze a SCHED_FIFO
#: emulator for 94 ms and the client for 27 ms within one 100 s soak; the rig's drive trips after
#: 20 ms without a command, as it must, so such a session cannot complete on any protocol.
SOAK_FREEZES_ALLOWED = 3
#: The rig's drive trips after this long without a command (s), and the client's period (s).
WATCHDOG, PERIOD = 0.02, 0.001
#: A freeze on either side that leaves less than two periods of the watchdog explains a stopped
#: session: a wake-up late by ``lateness`` leaves ``PERIOD + lateness`` between two commands, and
#: delivery and the emulator's own sub-5 ms stalls (not subtracted from the silence) add up to one
#: more period. Measured in CI: a client late by 18.9 ms tripped the 20 ms watchdog.
FREEZE = WATCHDOG - 2 * PERIOD


def _emulator_freezes(err):
    """For each session attempt (in order), the longest freeze the emulator reported during it (s)."""
    freezes, current = [], None
    for line in err.splitlines():
        if line.startswith("rig emulate: session ") and line.endswith(" started"):
            freezes.append(0.0)
            current = len(freezes) - 1
        elif line.startswith("rig emulate: session "):
            current = None
        elif "serving loop frozen for " in line and current is not None:
            ms = float(line.split("serving loop frozen for ", 1)[1].split(" ms", 1)[0])
            freezes[current] = max(freezes[current], ms / 1e3)
    return freezes


def test_emulator_freezes_are_attributed_to_their_session():
    err = "\n".join(["rig emulate: session 0x1 from 127.0.0.1:5 started",
                     "rig emulate: serving loop frozen for 93.6 ms (not counted against the client)",
                     "rig emulate: session 0x1 from 127.0.0.1:5 ended by the client",
                     "rig emulate: serving loop frozen for 50.0 ms (not counted against the client)",  # between
                     "rig emulate: session 0x2 from 127.0.0.1:5 started",
                     "rig emulate: session 0x2 from 127.0.0.1:5 ended by the client"])
    assert _emulator_freezes(err) == pytest.approx([0.0936, 0.0])


def test_twenty_back_to_back_sessions_on_one_emulator(solution):
    """Run, stop and run again for minutes: every session on one ``rig emulate`` completes.

    A session that a measured freeze of this machine stopped (the client's own wake-up was late by
    more than :data:`FREEZE`, within two periods of the rig's 20 ms watchdog, or the emulator
    reported its loop frozen that long during the session) is run again at once; at most :data:`SOAK_FREEZES_ALLOWED` of them, and any
    session that stopped without such a freeze fails the test.
    """
    process, port = _emulate()
    reports, rigs, completed = [], [], 0
    try:
        start = orbit_start_state(solution)
        while completed < SOAK_SESSIONS and len(reports) < SOAK_SESSIONS + SOAK_FREEZES_ALLOWED:
            rig = UdpRig("127.0.0.1", port, initial_state=start, connect_timeout=10.0)
            # The controller deadline is not what this test is about (see benchmarks/bench_udp_soak.py).
            reports.append(run_loop(rig, solution, SOAK_SECONDS, deadline=RELAXED))
            rigs.append(rig)
            completed += reports[-1].ok
    finally:
        code, err = _end(process)
    emulator_freezes = _emulator_freezes(err)
    assert len(emulator_freezes) == len(reports), err
    stopped = [(i, r, max(r.extra["lateness_max"], emulator_freezes[i])) for i, r in enumerate(reports) if not r.ok]
    described = [f"session {i}: {r.summary()}; worst lateness {r.extra['lateness_max'] * 1e3:.1f} ms here, "
                 f"emulator frozen {emulator_freezes[i] * 1e3:.1f} ms" for i, r, _ in stopped]
    summary = err.splitlines()[-1] if err else "no emulator summary"
    unexplained = [text for text, (_, _, freeze) in zip(described, stopped) if freeze <= FREEZE]
    assert not unexplained, "\n".join(unexplained + [summary])
    assert completed == SOAK_SESSIONS, "\n".join(described + [summary])
    assert all(r.cycles == SOAK_SECONDS * 1000 for r in reports if r.ok)
    events = _session_events(err)
    assert code == 0 and sum(line.endswith("ended by the client") for line in events) == len(reports), err
    assert len(events) == 2 * len(reports), err
    assert "refused" not in err.replace("0 resets refused", "").replace("0 torque starts refused", ""), err
    print(summary)
    print("\n".join(described) or "no session stopped")
    print(f"{SOAK_SESSIONS} sessions of {SOAK_SECONDS:g} s completed ({len(stopped)} stopped by a freeze of the "
          f"machine and run again); scheduling {rigs[0].scheduling}; "
          f"worst jitter p99 {max(r.lateness_p99 for r in reports) * 1e3:.2f} ms, "
          f"overruns {sum(r.overruns for r in reports)}")


# -- CLI --------------------------------------------------------------------------------------
def test_cli_check_accepts_a_good_solution(solution_path, capsys):
    assert cli.main(["check", str(solution_path), "--duration", "3", "--rig-preset", "icra2015", "--seeds", "1"]) == 0
    assert "OK: ready for the rig" in capsys.readouterr().out


def test_cli_check_refuses_a_broken_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert cli.main(["check", str(bad)]) == 1
    assert "not valid JSON" in capsys.readouterr().err


def test_cli_check_refuses_when_saturating(solution_path, capsys):
    assert cli.main(["check", str(solution_path), "--duration", "1", "--max-saturation", "-1",
                     "--rig-preset", "icra2015", "--seeds", "1"]) == 1
    err = capsys.readouterr().err
    assert "REFUSED" in err and "saturat" in err


def test_cli_run_and_plot(solution_path, tmp_path, capsys):
    log = tmp_path / "run.npz"
    assert cli.main(["run", str(solution_path), "--rig", "sim", "--duration", "1", "--log", str(log),
                     "--deadline", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "run completed" in out and "xi" in out
    figure = tmp_path / "fig.png"
    assert cli.main(["plot", str(log), "--out", str(figure), "--solution", str(solution_path)]) == 0
    assert figure.stat().st_size > 10_000
