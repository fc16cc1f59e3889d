"""The rig adapter: run a solution on the digital twin, the rig over UDP, or a recording.

Modules, one concept each:

- :mod:`~butterfly_edu.rig.base`: the :class:`Rig` interface (with its optional capabilities), raw
  :class:`Measurement`, :class:`Fault` flags;
- :mod:`~butterfly_edu.rig.backends`: :func:`open_rig`, a rig by name (``sim``, ``sim-realtime``,
  ``udp://HOST:PORT``, ``replay:LOG``) from one registry of back ends;
- :mod:`~butterfly_edu.rig.sensors` and :mod:`~butterfly_edu.rig.sim`: the digital twin :class:`SimRig`;
- :mod:`~butterfly_edu.rig.estimation`: state estimation from encoder counts and camera frames;
- :mod:`~butterfly_edu.rig.safety`: the supervisor and the controller deadline guard;
- :mod:`~butterfly_edu.rig.loop`: :func:`run_loop`, the fixed-rate control loop and its log;
- :mod:`~butterfly_edu.rig.protocol`, :mod:`~butterfly_edu.rig.udp`, :mod:`~butterfly_edu.rig.emulator`:
  the UDP link (``PROTOCOL.md``), :class:`UdpRig` and the emulator;
- :mod:`~butterfly_edu.rig.replay`: :class:`ReplayRig` for recorded runs;
- :mod:`~butterfly_edu.rig.cli`: ``butterfly-edu rig run|emulate|check|plot``.

Examples
--------
>>> from butterfly_edu.rig import SimRig, run_loop
>>> report = run_loop(SimRig("icra2015"), lambda theta, phi, theta_d, phi_d: 0.0, duration=0.05, deadline=0.05)
>>> report.ok
True
>>> type(open_rig("udp://127.0.0.1:9000")).__name__
'UdpRig'
"""
from .backends import open_rig
from .base import Fault, Measurement, Rig, RigError, RigSpec
from .emulator import Emulator, Impairment
from .estimation import StateEstimator
from .loop import RunReport, load_log, orbit_start_state, run_loop
from .replay import ReplayRig
from .safety import SafetyLimits
from .sim import SimRig
from .udp import UdpRig

__all__ = [
    "Emulator", "Fault", "Impairment", "Measurement", "ReplayRig", "Rig", "RigError", "RigSpec", "RunReport",
    "SafetyLimits", "SimRig", "StateEstimator", "UdpRig", "load_log", "open_rig", "orbit_start_state", "run_loop",
]
