"""Start a Jupyter kernel under resource limits (copied next to the grading kernelspec).

    python launcher.py --memory-mb 1500 --cpu-seconds 60 -- python -m ipykernel_launcher -f CONN

This file is run as a plain script (it imports nothing from the package, so a
kernel starts without importing ``butterfly_edu``): it sets ``RLIMIT_AS``
(address space, so a memory bomb gets ``MemoryError`` or dies instead of
swapping the machine), ``RLIMIT_CPU`` (CPU seconds of the kernel process; the
kernel gets SIGXCPU and dies when it is exceeded) and ``RLIMIT_NPROC`` is left
alone (it counts every process of the user, which is too coarse on a shared
grader), then replaces itself with the kernel.

Examples
--------
>>> from butterfly_edu.grading import launcher
>>> callable(launcher.main)
True
"""
import os
import resource
import sys

__all__ = ['main']


def main(argv):
    """Set the memory and CPU limits, then replace this process with the kernel command in ``argv``."""
    memory_mb = cpu_seconds = None
    while argv and argv[0] != "--":
        flag, value, argv = argv[0], argv[1], argv[2:]
        if flag == "--memory-mb":
            memory_mb = int(value)
        elif flag == "--cpu-seconds":
            cpu_seconds = int(value)
        else:
            raise SystemExit(f"launcher: unknown option {flag}")
    command = argv[1:]
    if memory_mb:
        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    if cpu_seconds:
        # soft limit sends SIGXCPU (the kernel dies), the hard limit one second later SIGKILL
        resource.setrlimit(resource.RLIMIT_CPU, (cpu_seconds, cpu_seconds + 1))
    os.execv(command[0], command)


if __name__ == "__main__":
    main(sys.argv[1:])
