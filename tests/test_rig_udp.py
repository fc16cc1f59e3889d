"""Rig adapter over UDP: protocol fields, the emulator, bad networks, a dead rig, and the CLI."""
from __future__ import annotations

import math
import struct
import subprocess
import sys
import time
import zlib

import numpy as np
import pytest

from butterfly_edu.rig import Emulator, Fault, Impairment, SimRig, UdpRig, load_log, orbit_start_state, run_loop
from butterfly_edu.rig import cli
from butterfly_edu.rig.protocol import (
    HEADER, MAGIC, PAYLOADS, VERSION, Command, MeasurementPacket, ProtocolError, Reset, pack, unpack,
)
from test_rig_core import RELAXED

# Real time on loopback: run alone (./course test runs these after the parallel part).
pytestmark = pytest.mark.realtime


def test_every_field_round_trips():
    packets = [
        MeasurementPacket(seq=2**32 - 1, timestamp=12.25, encoder=-(2**40), camera_seq=77, camera_valid=True,
                          camera_x=-0.0123, camera_y=0.0851, camera_time=12.24, torque=-0.05, faults=0b1010_0101,
                          last_command=99),
        Command(seq=5, timestamp=1.0, torque=0.0999, answers=4, flags=1),
        Reset(seq=1, timestamp=0.0, theta=0.1, phi=-0.2, theta_d=0.3, phi_d=1.5),
    ]
    for packet in packets:
        data = pack(packet)
        assert unpack(data) == packet
        magic, version, kind, flags, seq, timestamp = HEADER.unpack_from(data)
        assert (magic, version, flags, seq, timestamp) == (MAGIC, VERSION, 0, packet.seq, packet.timestamp)
        assert len(data) == HEADER.size + PAYLOADS[kind].size + 4
        assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])
    nan = unpack(pack(MeasurementPacket(1, 0.0, 0, 0, False, math.nan, math.nan, math.nan, math.nan, 0, 0)))
    assert math.isnan(nan.camera_x) and not nan.camera_valid


def _with_crc(body):
    return body + struct.pack("<I", zlib.crc32(body))


def test_corrupt_wrong_version_and_malformed_packets_are_rejected():
    data = pack(Command(1, 0.0, 0.01, 0, 0))
    for index in (0, 5, 20, len(data) - 1):
        bad = data[:index] + bytes([data[index] ^ 0xFF]) + data[index + 1:]
        with pytest.raises(ProtocolError, match="checksum"):
            unpack(bad)
    with pytest.raises(ProtocolError, match="version 2"):
        unpack(_with_crc(data[:4] + bytes([2]) + data[5:-4]))
    with pytest.raises(ProtocolError, match="magic"):
        unpack(_with_crc(b"XXXX" + data[4:-4]))
    with pytest.raises(ProtocolError, match="unknown packet type 9"):
        unpack(_with_crc(data[:5] + bytes([9]) + data[6:-4]))
    with pytest.raises(ProtocolError, match="must be 40 bytes"):
        unpack(_with_crc(data[:-4] + b"\0"))
    with pytest.raises(ProtocolError, match="too short"):
        unpack(b"BFLY")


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


def _xi_rms(solution, log):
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
    # The real-time path adds the network's measurement-to-command delay and timer jitter, which
    # the lock-step twin does not have: its xi RMS was 0.5-0.85 in clean runs (lock-step 0.14),
    # against an orbit whose phi_d^2 itself swings by ~3 rad^2/s^2.
    assert abs(a["phi_hat"][-1] - b["phi_hat"][-1]) < 0.3
    assert _xi_rms(solution, a) < 0.4 and _xi_rms(solution, b) < 1.0
    assert emulator.stats["commands"] > 2500 and not emulator.invalid


def test_bad_network_is_survived(solution, emulator_factory):
    emulator = emulator_factory(impairment=Impairment(loss=0.1, duplicate=0.05, reorder=0.05, corrupt=0.02, seed=4))
    rig = UdpRig(*emulator.address, initial_state=orbit_start_state(solution))
    report = run_loop(rig, solution, 2.0, deadline=RELAXED)
    assert report.ok, report.summary()
    assert emulator.invalid["checksum mismatch"] > 0 and emulator.stats["stale commands"] > 0
    assert rig.invalid["checksum mismatch"] > 0 and rig.stats["stale measurements"] > 0


def test_watchdog_zeroes_torque_when_commands_stop(solution, emulator_factory):
    emulator = emulator_factory()
    with UdpRig(*emulator.address, initial_state=orbit_start_state(solution)) as rig:
        rig.write(0.05)
        time.sleep(0.1)  # no commands: the watchdog trips
        m = rig.read()
        assert m.faults & Fault.WATCHDOG
        assert emulator.rig._command == 0.0 and abs(m.torque) < 0.01
        rig.write(0.02)
        time.sleep(0.01)
        assert not rig.read().faults & Fault.WATCHDOG


def test_killed_emulator_is_detected_and_the_loop_stops(solution, tmp_path):
    process = subprocess.Popen([sys.executable, "-m", "butterfly_edu.rig.cli", "emulate", "--port", "0"],
                               stdout=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline()
        assert line.startswith("listening on"), line
        port = int(line.strip().rsplit(":", 1)[1])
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
    from butterfly_edu.rig import RigError

    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RigError, match="no answer from the rig"):
        UdpRig("127.0.0.1", port, connect_timeout=0.2).open()


# -- CLI --------------------------------------------------------------------------------------
def test_cli_check_accepts_a_good_solution(solution_path, capsys):
    assert cli.main(["check", str(solution_path), "--duration", "3", "--rig-preset", "icra2015"]) == 0
    assert "OK: ready for the rig" in capsys.readouterr().out


def test_cli_check_refuses_a_broken_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert cli.main(["check", str(bad)]) == 1
    assert "not valid JSON" in capsys.readouterr().err


def test_cli_check_refuses_when_saturating(solution_path, capsys):
    assert cli.main(["check", str(solution_path), "--duration", "1", "--max-saturation", "-1",
                     "--rig-preset", "icra2015"]) == 1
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
