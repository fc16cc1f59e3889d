"""The UDP protocol between the control PC and the rig computer (version 1).

Every packet is little-endian with a fixed layout (:mod:`struct`) and ends
in a CRC32 (:func:`zlib.crc32`) of all bytes before it. A receiver drops
packets with a wrong length, magic, version, type or checksum, and counts
them. The full specification is in ``PROTOCOL.md`` next to this module.

Header (20 bytes), format ``<4sBBHId``: magic ``b"BFLY"``, version (1),
type (1 measurement, 2 command, 3 reset), flags (u16), sequence number
(u32, per sender, +1 per packet), sender timestamp (f64, s).

* measurement (rig to PC), payload ``<qI?3xdddd II``: encoder counts (i64),
  camera frame number (u32), camera valid (bool, 3 pad bytes), camera x, y
  (f64, m), camera arrival time (f64, s), measured torque (f64, N m, NaN if
  none), fault mask (u32), sequence number of the last command applied (u32);
* command (PC to rig), payload ``<dII``: torque (f64, N m), sequence number
  of the measurement it answers (u32), command flags (u32: bit 0 ``STOP``);
* reset (PC to emulator only; a real rig ignores it), payload ``<dddd``: the
  initial state ``(theta, phi, theta_d, phi_d)``.

Examples
--------
>>> from butterfly_edu.rig.protocol import Command, pack, unpack
>>> data = pack(Command(seq=7, timestamp=1.5, torque=0.02, answers=41, flags=0))
>>> len(data)
40
>>> unpack(data)
Command(seq=7, timestamp=1.5, torque=0.02, answers=41, flags=0)
>>> unpack(data[:-1] + bytes([data[-1] ^ 1]))
Traceback (most recent call last):
...
butterfly_edu.rig.protocol.ProtocolError: checksum mismatch ...
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

__all__ = [
    "MAGIC", "VERSION", "ProtocolError", "MeasurementPacket", "Command", "Reset", "pack", "unpack",
    "STOP_FLAG", "HEADER", "PAYLOADS",
]

MAGIC = b"BFLY"
VERSION = 1
STOP_FLAG = 1
HEADER = struct.Struct("<4sBBHId")
_CRC = struct.Struct("<I")
TYPE_MEASUREMENT, TYPE_COMMAND, TYPE_RESET = 1, 2, 3
#: Payload layout of each packet type.
PAYLOADS = {
    TYPE_MEASUREMENT: struct.Struct("<qI?3xddddII"),
    TYPE_COMMAND: struct.Struct("<dII"),
    TYPE_RESET: struct.Struct("<dddd"),
}


class ProtocolError(ValueError):
    """A packet that is not valid; the message names what is wrong."""


@dataclass(frozen=True)
class MeasurementPacket:
    """Rig to PC: one raw measurement (fields as in :class:`~butterfly_edu.rig.base.Measurement`)."""

    seq: int
    timestamp: float
    encoder: int
    camera_seq: int
    camera_valid: bool
    camera_x: float
    camera_y: float
    camera_time: float
    torque: float
    faults: int
    last_command: int


@dataclass(frozen=True)
class Command:
    """PC to rig: a torque, the measurement it answers, and flags (``STOP_FLAG``)."""

    seq: int
    timestamp: float
    torque: float
    answers: int
    flags: int


@dataclass(frozen=True)
class Reset:
    """PC to emulator: restart the twin at ``(theta, phi, theta_d, phi_d)``."""

    seq: int
    timestamp: float
    theta: float
    phi: float
    theta_d: float
    phi_d: float


_TYPES = {MeasurementPacket: TYPE_MEASUREMENT, Command: TYPE_COMMAND, Reset: TYPE_RESET}
_CLASSES = {v: k for k, v in _TYPES.items()}


def pack(packet, flags=0):
    """Bytes of a packet (header, payload, CRC32)."""
    kind = _TYPES[type(packet)]
    values = list(vars(packet).values())
    head = HEADER.pack(MAGIC, VERSION, kind, flags, values[0] & 0xFFFFFFFF, values[1])
    body = head + PAYLOADS[kind].pack(*values[2:])
    return body + _CRC.pack(zlib.crc32(body))


def unpack(data):
    """The packet in ``data``; raises :class:`ProtocolError` naming the problem."""
    if len(data) < HEADER.size + _CRC.size:
        raise ProtocolError(f"packet too short: {len(data)} bytes")
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if zlib.crc32(data[:-_CRC.size]) != crc:
        raise ProtocolError(f"checksum mismatch (CRC32 {crc:#010x} in a {len(data)}-byte packet)")
    magic, version, kind, _flags, seq, timestamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this side speaks version {VERSION}")
    if kind not in PAYLOADS:
        raise ProtocolError(f"unknown packet type {kind}")
    expected = HEADER.size + PAYLOADS[kind].size + _CRC.size
    if len(data) != expected:
        raise ProtocolError(f"packet of type {kind} must be {expected} bytes, got {len(data)}")
    values = PAYLOADS[kind].unpack_from(data, HEADER.size)
    return _CLASSES[kind](seq, timestamp, *values)
