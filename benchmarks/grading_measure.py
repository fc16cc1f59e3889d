"""What the grading benchmarks measure besides wall time: the machine's load and the CPU seconds used.

The grading benchmarks run on shared machines, where other jobs stretch wall times. Two
measurements do not depend on that load: the load itself (printed with every result, as
``uptime`` shows it), and the CPU seconds that a grading used, every process it started
included. The latter needs care: the sandboxed kernels run under bubblewrap, whose monitor
exits before it reaps them, so their CPU time never reaches ``RUSAGE_CHILDREN``.
:class:`CpuMeter` therefore counts through a cgroup v1 ``cpuacct`` group of its own when it
may (root, a separate ``cpuacct`` hierarchy; every descendant is counted, sandboxed or not),
and falls back on ``RUSAGE_CHILDREN`` otherwise (then :attr:`CpuMeter.complete` is False
for a sandboxed run). A cgroup v2 (unified) hierarchy is never touched: moving this process
there would also move it out of the memory group the machine may hold it in.

Examples
--------
>>> from grading_measure import load_text
>>> load_text().startswith("load average ")
True
>>> meter = CpuMeter()
>>> start = meter.seconds()
>>> meter.seconds() >= start
True
>>> meter.close()
"""
from __future__ import annotations

import os
import resource

__all__ = ["load_text", "CpuMeter", "CPUACCT"]

#: The cgroup v1 cpuacct hierarchy (with or without the cpu controller in the same mount).
CPUACCT = "/sys/fs/cgroup/cpuacct"


def load_text():
    """The 1, 5 and 15 minute load averages, as ``uptime`` prints them."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} ({os.cpu_count()} cores)"


class CpuMeter:
    """CPU seconds used by this process and everything it starts, from its creation on.

    ``seconds()`` is monotonic; differences between two calls give the CPU time of what ran
    in between. :meth:`close` moves this process back to the group it came from.
    """

    def __init__(self):
        self.group = None
        self.origin = None
        if os.geteuid() == 0 and os.path.isfile(os.path.join(CPUACCT, "cpuacct.usage")):
            try:
                self.origin = self._current_group()
                group = os.path.join(CPUACCT, f"butterfly-bench-{os.getpid()}")
                os.makedirs(group, exist_ok=True)
                with open(os.path.join(group, "cgroup.procs"), "w") as procs:
                    procs.write(str(os.getpid()))
                self.group = group
            except OSError:
                self.group = None
        self.complete = self.group is not None
        self.source = "cgroup v1 cpuacct (every process started, sandboxed ones included)" if self.complete else \
            "RUSAGE_SELF + RUSAGE_CHILDREN (sandboxed kernels not counted)"

    @staticmethod
    def _current_group():
        with open("/proc/self/cgroup") as groups:
            for line in groups:
                _, controllers, path = line.rstrip("\n").split(":", 2)
                if "cpuacct" in controllers.split(","):
                    return os.path.join(CPUACCT, path.lstrip("/"))
        return CPUACCT

    def seconds(self):
        """CPU seconds used so far (user + system)."""
        if self.group is not None:
            with open(os.path.join(self.group, "cpuacct.usage")) as usage:
                return int(usage.read()) / 1e9
        total = 0.0
        for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
            usage = resource.getrusage(who)
            total += usage.ru_utime + usage.ru_stime
        return total

    def close(self):
        """Leave the group (back to where this process was) and remove it once it is empty."""
        if self.group is None:
            return
        try:
            with open(os.path.join(self.origin, "cgroup.procs"), "w") as procs:
                procs.write(str(os.getpid()))
            os.rmdir(self.group)  # fails while a child is still in it: then the kernel keeps an empty group
        except OSError:
            pass
        self.group = None
