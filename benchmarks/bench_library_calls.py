"""Cost of recording the library calls of student code, against no recording, same run.

Run: ``.venv/bin/python benchmarks/bench_library_calls.py [--rounds 5] [--quick]``.

One IPython shell (the same compiler and cell file names as a kernel) runs a library-heavy cell,
as a5/a6 students write them: a periodic orbit of the nearly-level constraint (thousands of
library-internal calls) and 10^4 calls of a small library method from the cell
(``reduced.coefficients(phi)`` at a scalar phi, itself three library calls deep). Three ways,
alternating in each round so that a drift in the machine's load falls on all of them:

* ``none``: no recording (the baseline);
* ``wrap``: :class:`~butterfly_grading.library_calls.CallRecorder` wrapping the library's callables;
* ``profile``: the same recorder through ``sys.setprofile`` (every call and return of the
  interpreter, numpy's C functions included, goes through a Python function).

Measured: CPU seconds of the cell (``time.process_time``), best of ``--rounds``, and the ratio to
``none``. Both recorders must record the same student calls. ``--quick``: 2 rounds, 10^3 calls
(a smoke run; its numbers are not the benchmark's).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SETUP = """\
import numpy as np
import butterfly_edu as be
from butterfly_edu.planning import nearly_level_constraint, periodic_orbit
robot = be.ButterflyRobot()
vhc = nearly_level_constraint(robot, 0.03)
reduced = robot.reduced_dynamics(vhc)
"""

CELL = """\
orbit = periodic_orbit(robot, vhc, mean_speed=1.5)
total = 0.0
for phi in np.linspace(0.0, 3.0, {calls}):
    total += reduced.coefficients(float(phi))[0]
"""


def run(rounds=5, calls=10_000):
    from IPython.core.interactiveshell import InteractiveShell

    from butterfly_grading.library_calls import CallRecorder

    shell = InteractiveShell.instance()
    shell.run_cell(SETUP, store_history=True).raise_error()
    cell = CELL.format(calls=calls)
    filenames = shell.compile._filename_map
    best = {"none": float("inf"), "wrap": float("inf"), "profile": float("inf")}
    recorded = {}
    for i in range(rounds):
        order = ["none", "wrap", "profile"] if i % 2 == 0 else ["profile", "wrap", "none"]
        for method in order:
            recorder = None
            if method != "none":
                recorder = CallRecorder(shell.user_ns, cell_of=filenames.get,
                                        current_cell=lambda: shell.execution_count, method=method).install()
            try:
                start = time.process_time()
                shell.run_cell(cell, store_history=True).raise_error()
                seconds = time.process_time() - start
            finally:
                if recorder is not None:
                    recorder.uninstall()
            best[method] = min(best[method], seconds)
            if recorder is not None:
                # the cell's number changes each run; the names and lines must not
                recorded[method] = sorted((name, line) for name, _cell, line in recorder.calls())
    if recorded["wrap"] != recorded["profile"]:
        raise RuntimeError(f"the two recorders disagree: {recorded}")
    return best, recorded["wrap"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="2 rounds, 10^3 small calls")
    args = parser.parse_args(argv)
    calls = 1_000 if args.quick else 10_000
    best, recorded = run(2 if args.quick else args.rounds, calls)
    print(f"library-heavy cell: one periodic orbit + {calls} calls of reduced.coefficients(phi), "
          f"CPU seconds, best of {2 if args.quick else args.rounds}")
    print(f"{'recording':10s} {'CPU':>8s} {'x none':>8s}")
    for method in ("none", "wrap", "profile"):
        print(f"{method:10s} {best[method]:7.3f}s {best[method] / best['none']:7.2f}x")
    print(f"student calls recorded (both ways): {', '.join(f'{n} (line {line})' for n, line in recorded)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
