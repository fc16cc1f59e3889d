"""Play back a recorded run as a lock-step rig, for offline estimator testing.

:class:`ReplayRig` reads this package's own run logs (``.npz`` from
:func:`~butterfly_edu.rig.loop.run_loop`) and the 2021 rig's text logs
(terminal recordings with data lines like
``[inf] t=4.10549,torque=0.1,theta=-3.17668,...,x=0.00712873,y=0.0850145``;
everything else, build output and escape codes, is skipped line by line, and
the backlog before ``t = 5 s`` is discarded). Each :meth:`~ReplayRig.advance`
moves to the next recorded sample; :meth:`~ReplayRig.write` records the
command without effect; :attr:`~ReplayRig.recorded_torque` is the torque of
the recording at the current sample.

Text-log conventions (established from the data, see the rig-logs README):
``x, y`` are world coordinates of the ball centre; a camera frame is "new"
when ``x, y`` change; the encoder counts are ``floor(theta / resolution)``.

Examples
--------
>>> import tempfile, os
>>> from butterfly_edu.rig.replay import parse_text_log, ReplayRig
>>> path = os.path.join(tempfile.mkdtemp(), "log.txt")
>>> lines = ["\\x1b[32mbuilding...\\x1b[0m"] + [
...     f"[inf] t={5 + k * 0.001:.5f},torque=0.01,theta={k * 1e-3:.6f},phi=0,dtheta=1,dphi=0,"
...     f"x={0.001 * (k // 6):.6f},y=0.085" for k in range(-3, 30)]
>>> _ = open(path, "w").write("\\n".join(lines))
>>> data = parse_text_log(path)
>>> len(data["t"]), float(data["t"][0])
(30, 5.0)
>>> rig = ReplayRig.from_text_log(path)
>>> rig.read().camera_seq, rig.samples
(1, 30)
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..untrusted import MiB, UntrustedFileError, load_npz_bounded, read_bounded
from .base import Measurement, Rig, RigError, RigSpec

__all__ = ["ReplayRig", "parse_text_log", "read_run_log", "TEXT_LOG_FIELDS", "RUN_LOG_COLUMNS"]

TEXT_LOG_FIELDS = ("t", "torque", "theta", "phi", "dtheta", "dphi", "x", "y")
_LINE = re.compile(r"\[inf\]\s*(t=[^\s\x1b]*)")
_ESCAPE = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


#: Largest text log accepted (the 2021 logs are 0.3-2.5 MB) and most data lines kept.
MAX_TEXT_LOG_BYTES = 64 * MiB
MAX_TEXT_LOG_ROWS = 1_000_000
#: A backward time step of a multi-run log is a restart when it goes back to within this of the previous run's start.
RESTART_TOLERANCE = 0.5


def parse_text_log(path, discard_before=5.0, allow_restarts=False):
    """Data lines of a 2021 text log as a dict of float arrays (``TEXT_LOG_FIELDS``), ``t >= discard_before``.

    The log is untrusted: it is read with
    :func:`~butterfly_edu.untrusted.read_bounded` (a regular file of at most
    :data:`MAX_TEXT_LOG_BYTES`), at most :data:`MAX_TEXT_LOG_ROWS` data lines
    are kept, and a data line with a NaN or infinite value, or whose time goes
    back, is refused with the file and the line number. Repeated lines (the
    same time again) are kept; :class:`~butterfly_edu.rig.fidelity.Recording` drops them.

    Parameters
    ----------
    allow_restarts : bool
        For logs of several runs (torque steps): time may go back to the
        previous run's start (within :data:`RESTART_TOLERANCE`); anywhere else
        a backward step is still refused.

    Raises
    ------
    RigError
        One line naming the file (and the line).
    """
    try:
        raw = read_bounded(path, MAX_TEXT_LOG_BYTES, "rig log")
    except UntrustedFileError as error:
        raise RigError(str(error)) from None
    rows, run_start, previous = [], None, None
    for number, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), start=1):
        if "[inf]" not in line:
            continue
        match = _LINE.search(_ESCAPE.sub("", line))
        if not match:
            continue
        values = {}
        for item in match.group(1).split(","):
            key, _, value = item.partition("=")
            try:
                values[key.strip()] = float(value)
            except ValueError:
                break
        if not all(name in values for name in TEXT_LOG_FIELDS):
            continue
        row = [values[name] for name in TEXT_LOG_FIELDS]
        if not all(math.isfinite(v) for v in row):
            bad = next(name for name, v in zip(TEXT_LOG_FIELDS, row) if not math.isfinite(v))
            raise RigError(f"{path}: line {number}: {bad} = {values[bad]} is not a finite number")
        t = row[0]
        if previous is not None and t < previous:
            if not (allow_restarts and t <= run_start + RESTART_TOLERANCE):
                raise RigError(f"{path}: line {number}: time t = {t:g} s goes back from {previous:g} s "
                               "(lines out of order)")
            run_start = t
        if run_start is None:
            run_start = t
        previous = t
        if t >= discard_before:
            if len(rows) >= MAX_TEXT_LOG_ROWS:
                raise RigError(f"{path}: more than {MAX_TEXT_LOG_ROWS} data lines; at most that many are accepted")
            rows.append(row)
    if not rows:
        raise RigError(f"{path}: no data lines '[inf] t=...,torque=...,x=...,y=...' at t >= {discard_before} s")
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(TEXT_LOG_FIELDS)}


#: Largest run log accepted, on disk and unpacked (a 60 s run at 1 kHz is 0.5 MB on disk and 15 MB of
#: arrays; 192 MiB holds over 10 minutes). Reading a log never needs much more memory than this.
MAX_RUN_LOG_BYTES = 192 * MiB
MAX_RUN_LOG_UNPACKED_BYTES = 192 * MiB
#: Columns a run log must have; the first three must be finite everywhere (camera columns may be NaN
#: before the first frame, estimates before the ball is seen).
RUN_LOG_COLUMNS = ("t", "encoder", "command", "demand", "camera_seq", "camera_valid", "camera_x", "camera_y",
                   "camera_time", "phi_hat", "phi_d_hat", "transverse", "lateness", "compute_time")
_FINITE_COLUMNS = ("t", "encoder", "command")
#: Metadata fields of a run log and their types.
RUN_LOG_META = {"status": str, "reason": str, "rig": str, "rate": (int, float), "torque_limit": (int, float),
                "encoder_counts": int, "camera_latency": (int, float), "overruns": int}


def read_run_log(path):
    """A run log (``.npz`` of :func:`~butterfly_edu.rig.loop.run_loop`) as ``(arrays, meta)``, strictly checked.

    The log is untrusted: the archive is read with
    :func:`~butterfly_edu.untrusted.load_npz_bounded` (never unpickled, sizes
    bounded before inflating), every column must have one row per sample,
    ``t``, ``encoder`` and ``command`` must be finite, ``t`` strictly
    increasing, and the metadata a JSON object with the expected fields.

    Raises
    ------
    RigError
        One line naming the file (and the column or the sample).
    """
    import json

    try:
        arrays = load_npz_bounded(path, MAX_RUN_LOG_BYTES, MAX_RUN_LOG_UNPACKED_BYTES, "run log")
    except UntrustedFileError as error:
        raise RigError(str(error)) from None
    if "meta" not in arrays or arrays["meta"].shape != () or arrays["meta"].dtype.kind != "U":
        raise RigError(f"{path}: not a butterfly-edu run log (no 'meta' text)")
    text = str(arrays.pop("meta"))
    try:
        meta = json.loads(text) if len(text) <= 1 * MiB else None
    except (ValueError, RecursionError):
        meta = None
    if not isinstance(meta, dict):
        raise RigError(f"{path}: the run log's 'meta' is not a JSON object")
    for key, kind in RUN_LOG_META.items():
        value = meta.get(key)
        if not isinstance(value, kind) or isinstance(value, bool) or (
                isinstance(value, float) and not math.isfinite(value)):
            raise RigError(f"{path}: the run log's meta field '{key}' is missing or not {getattr(kind, '__name__', 'a number')}")
    if not (meta["rate"] > 0 and meta["torque_limit"] > 0 and meta["encoder_counts"] > 0):
        raise RigError(f"{path}: the run log's meta has a rate, torque limit or encoder count <= 0")
    missing = [name for name in RUN_LOG_COLUMNS if name not in arrays]
    if missing:
        raise RigError(f"{path}: the run log has no column '{missing[0]}'")
    samples = arrays["t"].shape[0] if arrays["t"].ndim == 1 else -1
    for name, column in arrays.items():
        if column.ndim == 0 or column.shape[0] != samples or column.dtype.kind not in "biuf":
            raise RigError(f"{path}: column '{name}' has shape {column.shape} and type {column.dtype}; "
                           f"expected {samples} numeric rows like 't'")
    if samples < 1:
        raise RigError(f"{path}: the run log has no samples")
    for name in _FINITE_COLUMNS:
        bad = np.flatnonzero(~np.isfinite(arrays[name]))
        if bad.size:
            raise RigError(f"{path}: column '{name}' is not finite at sample {bad[0]}")
    # Equal times are fine: a real-time loop over UDP reads the same measurement twice when the
    # rig's next one is late (helper D, issue 14).
    back = np.flatnonzero(np.diff(arrays["t"]) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RigError(f"{path}: sample {i}: time t = {arrays['t'][i]:g} s does not follow {arrays['t'][i - 1]:g} s "
                       "(out of order)")
    return arrays, meta


class ReplayRig(Rig):
    """A recording played back sample by sample (lock-step).

    Parameters
    ----------
    t, encoder, camera_seq, camera_valid, camera_x, camera_y, camera_time, torque : arrays
        The recorded raw measurements.
    spec : RigSpec
    """

    def __init__(self, t, encoder, camera_seq, camera_valid, camera_x, camera_y, camera_time, torque, spec):
        super().__init__(spec)
        self._columns = [np.asarray(c) for c in (t, encoder, camera_seq, camera_valid, camera_x, camera_y,
                                                 camera_time, torque)]
        self.samples = len(self._columns[0])
        self.index = 0
        self.commands = []

    @classmethod
    def from_text_log(cls, path, preset="ntnu2021", discard_before=5.0, clock="loop"):
        """From a 2021 text log, on the control loop's clock (``clock="loop"``) or the printed times (``"logged"``).

        The printed ``t`` stalls and bursts while the encoder advances one loop period per line
        (:func:`~butterfly_edu.rig.fidelity.loop_clock`): an estimator replayed on it sees 5 ms jumps.
        """
        from ..parameters import preset as get_preset
        from .fidelity import loop_clock

        if clock not in ("loop", "logged"):
            raise ValueError(f"clock must be 'loop' or 'logged', not {clock!r}")
        data = parse_text_log(path, discard_before)
        if clock == "loop" and data["t"].size > 1:
            data["t"] = loop_clock(data["t"])
        params = get_preset(preset)
        resolution = params.sensors.encoder_resolution
        x, y = data["x"], data["y"]
        changed = np.r_[True, (np.diff(x) != 0) | (np.diff(y) != 0)]
        camera_seq = np.cumsum(changed)
        s = params.sensors
        spec = RigSpec(f"replay:{Path(path).name}", params.actuator.control_period, params.actuator.torque_limit,
                       s.encoder_counts, s.camera_rate, 0.5 * sum(s.camera_latency), False)
        frame_time = data["t"][np.flatnonzero(changed)][camera_seq - 1]
        return cls(data["t"], np.floor(data["theta"] / resolution).astype(np.int64), camera_seq,
                   np.isfinite(x) & np.isfinite(y), x, y, frame_time, data["torque"], spec)

    @classmethod
    def from_run_log(cls, path):
        """From a log of :func:`~butterfly_edu.rig.loop.run_loop`."""
        a, meta = read_run_log(path)
        spec = RigSpec(f"replay:{Path(path).name}", 1.0 / meta["rate"], meta["torque_limit"], meta["encoder_counts"],
                       200.0, meta["camera_latency"], False)
        return cls(a["t"], a["encoder"], a["camera_seq"], a["camera_valid"], a["camera_x"], a["camera_y"],
                   a["camera_time"], a["command"], spec)

    @property
    def recorded_torque(self):
        """The recording's torque at the current sample (N m)."""
        return float(self._columns[7][min(self.index, self.samples - 1)])

    def now(self):
        return float(self._columns[0][min(self.index, self.samples - 1)])

    def read(self):
        i = min(self.index, self.samples - 1)
        t, enc, cseq, valid, x, y, ct, torque = (c[i] for c in self._columns)
        return Measurement(i + 1, float(t), int(enc), int(cseq), bool(valid), float(x), float(y), float(ct),
                           float(torque) if math.isfinite(torque) else math.nan, 0)

    def _send(self, torque):
        self.commands.append(torque)

    def advance(self, dt=None):
        """Move to the next recorded sample (``dt`` is ignored: the recording sets the time)."""
        self.index += 1
