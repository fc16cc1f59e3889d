"""Shared fixtures: one planned and stabilized solution file per test session."""
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, plan_orbit
from butterfly_edu.solution import Solution, load_solution


@pytest.fixture(scope="session")
def solution_path(tmp_path_factory):
    robot = be.ButterflyRobot()
    plan = plan_orbit(robot, "nearly_level", PlanRequirements(mean_speed=2.0))
    path = tmp_path_factory.mktemp("rig") / "plan.json"
    Solution.from_plan(robot, plan, samples=200).save(path)
    return path


@pytest.fixture(scope="session")
def solution(solution_path):
    return load_solution(solution_path)


# -- real-time tests on a machine that freezes ----------------------------------------------
# The 2-core VMs this suite runs on freeze now and then, even idle (a SCHED_FIFO emulator was
# measured frozen for 94 ms). A rig's watchdog must trip then, so a real-time test may fail for a
# reason outside the code. A separate process (so a long call holding this one's GIL does not
# count) wakes every millisecond and reports each wake-up late by more than FREEZE; a realtime
# test that fails while such a freeze happened is run again, at most FREEZE_RERUNS times, and
# says so. A failure with no measured freeze fails at once.
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

FREEZE = 0.02
FREEZE_RERUNS = 2
_WATCHER = """
import sys, time
last = time.monotonic()
while True:
    time.sleep(0.001)
    now = time.monotonic()
    if now - last > %r:
        print(f"{last} {now}", flush=True)
    last = now
""" % FREEZE


class _FreezeWatcher:
    def __init__(self):
        self.freezes = []
        self.process = subprocess.Popen([sys.executable, "-c", _WATCHER], stdout=subprocess.PIPE, text=True)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.process.stdout:
            start, end = map(float, line.split())
            self.freezes.append((start, end))

    def worst_between(self, start, end):
        time.sleep(0.01)  # let the watcher report a freeze that just ended
        return max((b - a for a, b in self.freezes if b >= start and a <= end), default=0.0)

    def stop(self):
        self.process.kill()
        self.process.wait()


_watcher = None


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    global _watcher
    if pyfuncitem.get_closest_marker("realtime") is None or os.environ.get("BUTTERFLY_EDU_NO_FREEZE_RERUN"):
        return None
    if _watcher is None:
        _watcher = _FreezeWatcher()
    arguments = {name: pyfuncitem.funcargs[name] for name in pyfuncitem._fixtureinfo.argnames}
    for attempt in range(FREEZE_RERUNS + 1):
        start = time.monotonic()
        try:
            pyfuncitem.obj(**arguments)
            return True
        except Exception:
            worst = _watcher.worst_between(start, time.monotonic())
            if worst <= FREEZE or attempt == FREEZE_RERUNS:
                raise
            warnings.warn(f"{pyfuncitem.nodeid} failed while the machine froze for {worst * 1e3:.0f} ms (measured "
                          f"by a separate process); run again ({attempt + 1} of {FREEZE_RERUNS})", stacklevel=1)
    return True


def pytest_sessionfinish(session):
    if _watcher is not None:
        _watcher.stop()
