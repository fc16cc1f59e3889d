"""One place that knows the rig back ends: :func:`open_rig` and its scheme registry.

A rig is named by a URL-like string, the ``--rig`` of ``butterfly-edu rig run``:

=========================  ==========================================================
``sim``                    the digital twin, lock-step (:class:`~butterfly_edu.rig.sim.SimRig`)
``sim-realtime``           the digital twin on the wall clock
``udp://HOST:PORT``        the rig computer or the emulator (:class:`~butterfly_edu.rig.udp.UdpRig`)
``replay:LOG``             a recorded run played back (:class:`~butterfly_edu.rig.replay.ReplayRig`;
                           a ``.npz`` run log or a 2021 text log); commands have no effect
=========================  ==========================================================

The scheme is the text before the first ``:`` (the whole name when there is
none). Each entry of :data:`BACKENDS` carries its usage, a one-line summary
and an opener ``opener(address, solution, seed, **options) -> Rig``; the
openers import their back end only when called, so listing the schemes (the
CLI's ``--help``) loads no model. A new back end is one
:func:`register_backend` call.

Examples
--------
>>> from butterfly_edu.rig.backends import open_rig, backend_usages
>>> backend_usages()
['sim', 'sim-realtime', 'udp://HOST:PORT', 'replay:LOG']
>>> rig = open_rig("sim", robot="icra2015", seed=1)
>>> type(rig).__name__, rig.spec.realtime, rig.has_true_state
('SimRig', False, True)
>>> open_rig("tcp://10.0.0.2:9000")
Traceback (most recent call last):
...
butterfly_edu.rig.base.RigError: unknown rig 'tcp://10.0.0.2:9000' (scheme 'tcp'): known rigs are sim, sim-realtime, udp://HOST:PORT, replay:LOG
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .base import Rig, RigError

__all__ = ["Backend", "BACKENDS", "register_backend", "open_rig", "find_backend", "backend_usages",
           "describe_backends"]


@dataclass(frozen=True)
class Backend:
    """One entry of the registry.

    Attributes
    ----------
    scheme : str
        The name before ``:`` (``"udp"``), or the whole name (``"sim"``).
    usage : str
        How it is written (``"udp://HOST:PORT"``); shown in errors and ``--help``.
    summary : str
        One line for ``--help``.
    opener : callable
        ``opener(address, solution, seed, **options)`` returns an unopened :class:`Rig`;
        ``address`` is the text after ``scheme:`` (``""`` for none).
    takes_address : bool
        Whether the scheme needs the text after ``:``.
    """

    scheme: str
    usage: str
    summary: str
    opener: Callable[..., Rig]
    takes_address: bool = False


#: The registry, by scheme, in the order shown to users.
BACKENDS: dict[str, Backend] = {}


def register_backend(scheme, opener, usage=None, summary="", takes_address=False):
    """Add (or replace) the back end of ``scheme``; returns its :class:`Backend`.

    Examples
    --------
    >>> from butterfly_edu.rig.backends import BACKENDS, register_backend, open_rig
    >>> from butterfly_edu.rig.sim import SimRig
    >>> entry = register_backend("still", lambda address, solution, seed, **options: SimRig(seed=seed),
    ...                          summary="a twin at rest")
    >>> type(open_rig("still")).__name__
    'SimRig'
    >>> del BACKENDS["still"]
    """
    if not scheme or ":" in scheme or scheme != scheme.strip():
        raise ValueError(f"a rig scheme must be a non-empty name without ':', got {scheme!r}")
    entry = Backend(scheme, usage or scheme, summary, opener, takes_address)
    BACKENDS[scheme] = entry
    return entry


def backend_usages():
    """How each registered rig is written, in registry order."""
    return [entry.usage for entry in BACKENDS.values()]


def describe_backends():
    """One ``usage: summary`` line per back end (for ``--help``)."""
    return "; ".join(f"{entry.usage} ({entry.summary})" if entry.summary else entry.usage
                     for entry in BACKENDS.values())


def find_backend(url):
    """``(backend, address)`` for a rig name; :class:`RigError` (one line, the known rigs) if there is none.

    Examples
    --------
    >>> from butterfly_edu.rig.backends import find_backend
    >>> entry, address = find_backend("udp://127.0.0.1:9000")
    >>> entry.scheme, address
    ('udp', '//127.0.0.1:9000')
    """
    if not isinstance(url, str) or not url.strip():
        raise RigError(f"a rig must be named, one of {', '.join(backend_usages())}; got {url!r}")
    scheme, colon, address = url.partition(":")
    entry = BACKENDS.get(scheme)
    if entry is None:
        raise RigError(f"unknown rig {url!r} (scheme {scheme!r}): known rigs are {', '.join(backend_usages())}")
    if entry.takes_address and not address:
        raise RigError(f"rig {url!r} needs an address: write it as {entry.usage}")
    if not entry.takes_address and colon:
        raise RigError(f"rig {url!r}: {scheme} takes no address (write just {entry.usage})")
    return entry, address


def open_rig(url, solution=None, seed=0, **options):
    """The rig named ``url``, not yet opened (use it in a ``with`` block or give it to :func:`run_loop`).

    Parameters
    ----------
    url : str
        ``sim``, ``sim-realtime``, ``udp://HOST:PORT``, ``replay:LOG`` or any registered scheme.
    solution : Solution, optional
        The twin then simulates the solution's robot starting on its orbit, and
        the UDP rig resets the emulator there.
    seed : int
        Seed of the twin's noise.
    **options
        Passed to the back end: ``robot`` and ``initial_state`` (twins, without
        a solution), ``key`` (bytes, udp), ``preset`` (udp: the rig's rates and
        limits), ``noise`` (twins), ``connect_timeout`` (udp).

    Returns
    -------
    Rig

    Raises
    ------
    RigError
        Unknown scheme or a malformed address (one line naming it).
    """
    entry, address = find_backend(url)
    return entry.opener(address, solution, seed, **options)


# -- the back ends of this package --------------------------------------------------------
def _start_state(solution, options):
    if "initial_state" in options:
        return options.pop("initial_state")
    if solution is None:
        return None
    from .loop import orbit_start_state

    return orbit_start_state(solution)


def _twin(realtime):
    def open_twin(address, solution, seed, **options):
        from .sim import SimRig

        state = _start_state(solution, options)
        robot = options.pop("robot", None) or (solution.robot if solution is not None else "icra2015")
        return SimRig(robot, (0.0, 0.0, 0.0, 0.0) if state is None else state, seed=seed, realtime=realtime,
                      **options)

    return open_twin


#: Presets whose rates and limits a UDP rig can be given by name (the rig computers of the course).
UDP_PRESETS = ("icra2015", "ntnu2021")


def _udp(address, solution, seed, **options):
    from .udp import UdpRig, parse_rig_url

    host, port = parse_rig_url(f"udp:{address}")
    if "preset" not in options:
        name = solution.robot.params.name if solution is not None else None
        options["preset"] = name if name in UDP_PRESETS else "icra2015"
    return UdpRig(host, port, initial_state=_start_state(solution, options), **options)


def _replay(address, solution, seed, **options):
    from .replay import ReplayRig

    if address.endswith(".npz"):
        return ReplayRig.from_run_log(address)
    return ReplayRig.from_text_log(address, **options)


register_backend("sim", _twin(False), summary="the digital twin, lock-step")
register_backend("sim-realtime", _twin(True), summary="the digital twin on the wall clock")
register_backend("udp", _udp, "udp://HOST:PORT", "the rig computer or the emulator", takes_address=True)
register_backend("replay", _replay, "replay:LOG", "a recorded run, .npz or 2021 text log", takes_address=True)
