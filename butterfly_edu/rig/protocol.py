"""The UDP protocol between the control PC and the rig computer (version 2).

Every packet is little-endian with a fixed layout (:mod:`struct`): a header,
a payload, an optional 16-byte MAC tag (HMAC-SHA256, truncated, when a
shared key is configured) and a CRC32 (:func:`zlib.crc32`) of all bytes
before it. A receiver drops packets with a wrong length, magic, version,
type, checksum or tag, and counts them. The full specification, including
sessions and sequence-number rules, is in ``PROTOCOL.md`` next to this module.

Header (24 bytes), format ``<4sBBHIId``: magic ``b"BFLY"``, version (2),
type (1 measurement, 2 command, 3 reset, 4 refusal), flags (u16: bit 0 the
packet carries a MAC tag), session id (u32, chosen by the client, echoed by
the rig), sequence number (u32, per sender, +1 per packet, wraps), sender
timestamp (f64, s).

* measurement (rig to PC), payload ``<qI?3xdddd II``: encoder counts (i64),
  camera frame number (u32), camera valid (bool, 3 pad bytes), camera x, y
  (f64, m), camera arrival time (f64, s), measured torque (f64, N m, NaN if
  none), fault mask (u32), sequence number of the session's last command or
  reset applied (u32);
* command (PC to rig), payload ``<dII``: torque (f64, N m), sequence number
  of the measurement it answers (u32), command flags (u32: bit 0 ``STOP``,
  bit 1 ``END`` of the session);
* reset (PC to emulator only; a real rig ignores it), payload ``<dddd``: the
  initial state ``(theta, phi, theta_d, phi_d)``;
* refusal (rig to PC), payload ``<II32s``: sequence number of the refused
  packet, reason code (:data:`REFUSALS`), a short UTF-8 text.

Examples
--------
>>> from butterfly_edu.rig.protocol import Command, pack, unpack
>>> data = pack(Command(session=9, seq=7, timestamp=1.5, torque=0.02, answers=41, flags=0))
>>> len(data)
44
>>> unpack(data)
Command(session=9, seq=7, timestamp=1.5, torque=0.02, answers=41, flags=0)
>>> unpack(data[:-1] + bytes([data[-1] ^ 1]))
Traceback (most recent call last):
...
butterfly_edu.rig.protocol.ProtocolError: checksum mismatch ...
>>> key = b"a lab key of 16+ bytes"
>>> tagged = pack(Command(9, 8, 1.5, 0.02, 41, 0), key=key)
>>> len(tagged), unpack(tagged, key=key).seq
(60, 8)
>>> unpack(tagged, key=b"some other key, 16+ bytes")
Traceback (most recent call last):
...
butterfly_edu.rig.protocol.ProtocolError: MAC mismatch (wrong shared key or a forged packet)
>>> is_newer(2, 2**32 - 1), is_newer(2**32 - 1, 2)
(True, False)
"""
from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "MAGIC", "VERSION", "ProtocolError", "MeasurementPacket", "Command", "Reset", "Refusal", "pack", "unpack",
    "STOP_FLAG", "END_FLAG", "MAC_FLAG", "HEADER", "PAYLOADS", "REFUSALS", "MAX_SEQ_JUMP", "is_newer",
    "seq_add", "load_key", "REFUSAL_INVALID_RESET", "REFUSAL_BUSY", "REFUSAL_RUNNING", "REFUSAL_KEY", "REFUSAL_START", "KEY_ENV", "KEY_FILE_ENV", "MIN_KEY_BYTES", "TAG_BYTES",
]

MAGIC = b"BFLY"
VERSION = 2
#: Command flags.
STOP_FLAG, END_FLAG = 1, 2
#: Header flag: a MAC tag precedes the CRC.
MAC_FLAG = 1
TAG_BYTES = 16
MIN_KEY_BYTES = 16
#: Environment variables for the shared key: the key itself, or a file that holds it.
KEY_ENV, KEY_FILE_ENV = "BUTTERFLY_RIG_KEY", "BUTTERFLY_RIG_KEY_FILE"
#: A sequence number counts as newer only if it is ahead by 1 .. MAX_SEQ_JUMP (mod 2^32): a wrap
#: is fine, one packet far ahead cannot lock the sender out (at 1 kHz, 2^16 is 65 s of loss).
MAX_SEQ_JUMP = 1 << 16
HEADER = struct.Struct("<4sBBHIId")
_CRC = struct.Struct("<I")
TYPE_MEASUREMENT, TYPE_COMMAND, TYPE_RESET, TYPE_REFUSAL = 1, 2, 3, 4
#: Payload layout of each packet type.
PAYLOADS = {
    TYPE_MEASUREMENT: struct.Struct("<qI?3xddddII"),
    TYPE_COMMAND: struct.Struct("<dII"),
    TYPE_RESET: struct.Struct("<dddd"),
    TYPE_REFUSAL: struct.Struct("<II32s"),
}
#: Reason codes of a refusal.
REFUSAL_INVALID_RESET, REFUSAL_BUSY, REFUSAL_RUNNING, REFUSAL_KEY, REFUSAL_START = 1, 2, 3, 4, 5
REFUSALS = {
    1: "invalid reset",
    2: "rig busy with another session",
    3: "reset refused during a running session",
    4: "this rig requires a shared key (MAC)",
    5: "a session starts with a reset or zero torque",
}
_SIZES = {kind: HEADER.size + layout.size + _CRC.size for kind, layout in PAYLOADS.items()}


class ProtocolError(ValueError):
    """A packet that is not valid; the message names what is wrong."""


@dataclass(frozen=True)
class MeasurementPacket:
    """Rig to PC: one raw measurement (fields as in :class:`~butterfly_edu.rig.base.Measurement`)."""

    session: int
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
    """PC to rig: a torque, the measurement it answers, and flags (``STOP_FLAG``, ``END_FLAG``)."""

    session: int
    seq: int
    timestamp: float
    torque: float
    answers: int
    flags: int


@dataclass(frozen=True)
class Reset:
    """PC to emulator: restart the twin at ``(theta, phi, theta_d, phi_d)``."""

    session: int
    seq: int
    timestamp: float
    theta: float
    phi: float
    theta_d: float
    phi_d: float


@dataclass(frozen=True)
class Refusal:
    """Rig to PC: the packet ``refused`` (a sequence number) was not accepted, and why."""

    session: int
    seq: int
    timestamp: float
    refused: int
    code: int
    text: str

    def describe(self):
        """One line: the reason and the rig's text."""
        return f"{REFUSALS.get(self.code, f'refusal code {self.code}')}: {self.text}"


_TYPES = {MeasurementPacket: TYPE_MEASUREMENT, Command: TYPE_COMMAND, Reset: TYPE_RESET, Refusal: TYPE_REFUSAL}
_CLASSES = {v: k for k, v in _TYPES.items()}


def seq_add(seq, n=1):
    """``seq + n`` modulo 2^32."""
    return (seq + n) & 0xFFFFFFFF


def is_newer(seq, last):
    """True if ``seq`` is 1 .. :data:`MAX_SEQ_JUMP` ahead of ``last`` modulo 2^32 (serial-number order)."""
    return 1 <= ((seq - last) & 0xFFFFFFFF) <= MAX_SEQ_JUMP


def _tag(key, body):
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


def pack(packet, key=None):
    """Bytes of a packet: header, payload, MAC tag if ``key``, CRC32."""
    kind = _TYPES[type(packet)]
    values = list(vars(packet).values())
    if kind == TYPE_REFUSAL:
        values[-1] = values[-1].encode("utf-8")[:32]
    flags = MAC_FLAG if key else 0
    head = HEADER.pack(MAGIC, VERSION, kind, flags, values[0] & 0xFFFFFFFF, values[1] & 0xFFFFFFFF, values[2])
    body = head + PAYLOADS[kind].pack(*values[3:])
    if key:
        body += _tag(key, body)
    return body + _CRC.pack(zlib.crc32(body))


def unpack(data, key=None):
    """The packet in ``data``; raises :class:`ProtocolError` naming the problem.

    With a ``key``, only packets with a valid MAC tag are accepted; without
    one, packets that carry a tag are refused too (the two ends disagree).
    """
    if len(data) < HEADER.size + _CRC.size:
        raise ProtocolError(f"packet too short: {len(data)} bytes")
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if zlib.crc32(data[:-_CRC.size]) != crc:
        raise ProtocolError(f"checksum mismatch (CRC32 {crc:#010x} in a {len(data)}-byte packet)")
    magic, version, kind, flags, session, seq, timestamp = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this side speaks version {VERSION} "
                            f"(update butterfly-edu on both ends)")
    if kind not in PAYLOADS:
        raise ProtocolError(f"unknown packet type {kind}")
    tagged = bool(flags & MAC_FLAG)
    expected = _SIZES[kind] + (TAG_BYTES if tagged else 0)
    if len(data) != expected:
        raise ProtocolError(f"packet of type {kind} must be {expected} bytes, got {len(data)}")
    if key:
        if not tagged:
            raise ProtocolError("MAC missing (this side requires a shared key)")
        end = len(data) - _CRC.size
        if not hmac.compare_digest(data[end - TAG_BYTES:end], _tag(key, data[:end - TAG_BYTES])):
            raise ProtocolError("MAC mismatch (wrong shared key or a forged packet)")
    elif tagged:
        raise ProtocolError("packet carries a MAC but this side has no shared key")
    values = list(PAYLOADS[kind].unpack_from(data, HEADER.size))
    if kind == TYPE_REFUSAL:
        values[-1] = values[-1].rstrip(b"\0").decode("utf-8", "replace")
    return _CLASSES[kind](session, seq, timestamp, *values)


def load_key(key_file=None, environ=None):
    """The shared MAC key: from ``key_file``, else ``$BUTTERFLY_RIG_KEY_FILE``, else ``$BUTTERFLY_RIG_KEY``.

    A key file must be a regular file of at most 4 kB; its content, without
    surrounding whitespace, is the key. Keys shorter than 16 bytes are refused.

    Returns
    -------
    bytes or None
        None when no key is configured (no MAC).

    Examples
    --------
    >>> load_key(environ={})
    >>> load_key(environ={"BUTTERFLY_RIG_KEY": "0123456789abcdef"})
    b'0123456789abcdef'
    >>> load_key(environ={"BUTTERFLY_RIG_KEY": "short"})
    Traceback (most recent call last):
    ...
    ValueError: shared key from $BUTTERFLY_RIG_KEY is 5 bytes; use at least 16
    """
    environ = os.environ if environ is None else environ
    if key_file is None and environ.get(KEY_FILE_ENV):
        key_file = environ[KEY_FILE_ENV]
    if key_file is not None:
        path = Path(key_file)
        try:
            info = path.stat()
        except OSError as error:
            raise ValueError(f"key file {path}: {error.strerror}") from None
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"key file {path} is not a regular file")
        if info.st_size > 4096:
            raise ValueError(f"key file {path} is {info.st_size} bytes; a key file holds at most 4096")
        key, source = path.read_bytes()[:4096].strip(), f"key file {path}"
    elif environ.get(KEY_ENV):
        key, source = environ[KEY_ENV].strip().encode("utf-8"), f"${KEY_ENV}"
    else:
        return None
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"shared key from {source} is {len(key)} bytes; use at least {MIN_KEY_BYTES}")
    return key
