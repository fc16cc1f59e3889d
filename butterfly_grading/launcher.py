"""Start a Jupyter kernel under resource limits, as an unprivileged user (the last step inside the sandbox).

    python -I -S launcher.py --memory-mb 1500 --cpu-seconds 60 --processes 256 --file-mb 64 \\
        [--uid 1900000123] -- python -m ipykernel_launcher -f CONN

This file is run as a plain script (it imports nothing but the standard library, so
a kernel starts without importing ``butterfly_edu``). It sets

* ``RLIMIT_AS`` (address space: a memory bomb gets ``MemoryError`` or dies instead of
  swapping the machine),
* ``RLIMIT_CPU`` (CPU seconds of each process: SIGXCPU, then SIGKILL one second later),
* ``RLIMIT_NPROC`` (processes and threads of the sandbox uid: a fork bomb stops there;
  only with ``--uid``, where the uid belongs to this one sandbox),
* ``RLIMIT_FSIZE`` (largest file a process may write), ``RLIMIT_CORE`` = 0;

then, with ``--uid`` (the sandbox was started as root and kept only CAP_SETUID and
CAP_SETGID), drops every group and sets real, effective and saved uid and gid, which
clears all capabilities; it refuses to go on if any capability is left. Finally it
replaces itself with the kernel.

Examples
--------
>>> from butterfly_grading import launcher
>>> launcher.parse(["--memory-mb", "100", "--uid", "1900000123", "--", "python", "-c", "pass"])
({'memory-mb': 100, 'uid': 1900000123}, ['python', '-c', 'pass'])
"""
import os
import resource
import sys

__all__ = ['parse', 'set_limits', 'drop_privileges', 'main']

FLAGS = ("memory-mb", "cpu-seconds", "processes", "file-mb", "uid")


def parse(argv):
    """``(options, command)`` of a launcher command line."""
    options = {}
    while argv and argv[0] != "--":
        if argv[0][2:] not in FLAGS or len(argv) < 2:
            raise SystemExit(f"launcher: unknown option {argv[0]}")
        options[argv[0][2:]] = int(argv[1])
        argv = argv[2:]
    if not argv[1:]:
        raise SystemExit("launcher: no command after --")
    return options, argv[1:]


def set_limits(options):
    """Set the resource limits of ``options`` on this process (inherited by the kernel and its children)."""
    if options.get("memory-mb"):
        limit = options["memory-mb"] * 2 ** 20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    if options.get("cpu-seconds"):
        # soft limit sends SIGXCPU (the kernel dies), the hard limit one second later SIGKILL
        resource.setrlimit(resource.RLIMIT_CPU, (options["cpu-seconds"], options["cpu-seconds"] + 1))
    if options.get("processes") and options.get("uid") is not None:
        # counted per real uid: only meaningful when the uid is this sandbox's own
        resource.setrlimit(resource.RLIMIT_NPROC, (options["processes"], options["processes"]))
    if options.get("file-mb"):
        limit = options["file-mb"] * 2 ** 20
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def drop_privileges(uid):
    """Become ``uid``/``uid`` with no supplementary groups; fail unless no capability is left."""
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)
    if os.getuid() != uid or os.geteuid() != uid or os.getgid() != uid:
        raise SystemExit("launcher: the uid did not change")
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(("CapPrm:", "CapEff:", "CapAmb:")) and int(line.split()[1], 16) != 0:
                raise SystemExit("launcher: capabilities left after dropping privileges")


def main(argv):
    """Set the limits, drop to ``--uid`` if given, then replace this process with the command."""
    options, command = parse(list(argv))
    set_limits(options)
    if options.get("uid") is not None:
        drop_privileges(options["uid"])
    os.execv(command[0], command)


if __name__ == "__main__":
    main(sys.argv[1:])
