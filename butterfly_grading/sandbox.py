"""The bubblewrap sandbox that student code runs in during ``butterfly-edu grade autograde``.

One place builds the ``bwrap`` command line (:func:`bwrap_command`). The sandbox sees only

* a throw-away copy of the notebook's folder, read-write, at the folder's own path (the
  kernel's working directory; what the kernel writes never reaches the host's folder);
* the assignment's public files (``recorder.public_files``), read-only, next to the notebook;
* the folder of the kernel's ipc sockets and connection file (nothing else is in it);
* the Python environment, read-only: ``/usr``, the interpreter prefix, the venv and the
  folders of editable packages (``butterfly_edu``, and ``butterfly_grading`` whose recorder
  the kernel imports), never the repository itself;
* a private ``/tmp`` (``HOME``), a fresh ``/proc`` of its own PID namespace, a minimal ``/dev``.

It has no network (``--unshare-net``), no view of the grader's processes or their file
descriptors (``--unshare-pid``), a new session, and it dies with the nbgrader process that
started it (``--die-with-parent``). When the kernel ends, the PID namespace ends with it:
the kernel sends every process left in it (a double-forked daemon included) SIGKILL.
Inside, :mod:`.launcher` sets the resource limits and drops to the sandbox uid before it
starts the kernel. Run as root, the sandbox gets a real unprivileged uid of its own, one per
parallel job and grading run (:class:`UidLease`: the process limit of one student cannot
starve another, and the grader may kill every process of that uid afterwards without
touching anyone else's); run as another user, a user namespace maps that user to uid 65534.

This file is also run as a script (``python -I -S sandbox.py launch CONFIG -- CONNECTION_FILE``,
the grading kernelspec's command): it then imports nothing but the standard library.

Examples
--------
>>> from butterfly_grading.sandbox import bwrap_command
>>> argv = bwrap_command("/tmp/w/s/nb", "/tmp/w/s/box", "/tmp/w/s/rt", readonly=["/usr"],
...                      public={}, env={"HOME": "/tmp"}, command=["python", "-c", "pass"], privileged=True)
>>> argv[0].endswith("bwrap"), "--unshare-net" in argv, "--unshare-pid" in argv, argv[-3:]
(True, True, True, ['python', '-c', 'pass'])
>>> argv[argv.index("--chdir") + 1]
'/tmp/w/s/nb'
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile

__all__ = ['SANDBOX_UID_BASE', 'UNPRIVILEGED_UID', 'UidLease', 'environment_paths', 'sandbox_uid', 'bwrap_command',
           'copy_folder', 'hand_over', 'probe', 'checked_runtime', 'clear_runtime', 'launch', 'main']

#: Root runs kernels as uids from ``SANDBOX_UID_BASE`` on (no passwd entry, own nothing outside a sandbox).
SANDBOX_UID_BASE, SANDBOX_UID_SPAN = 1_900_000_000, 1_000_000
#: Where a grading run locks the uids it uses (one file per uid, held with flock).
LOCK_DIR = "/run/lock/butterfly-edu-sandbox"
#: Without root, a user namespace maps the grader's user to this uid ("nobody").
UNPRIVILEGED_UID = 65534
#: Size of the private /tmp (a tmpfs, so it is memory; RLIMIT_FSIZE bounds each file).
TMP_BYTES = 256 * 2 ** 20
#: Files of the host's /etc that the dynamic loader and Python may read (nothing about users).
ETC_FILES = ("ld.so.cache", "ld.so.conf", "localtime", "nsswitch.conf")
#: How much of the notebook's folder is copied into the sandbox.
COPY_MAX_FILES, COPY_MAX_BYTES = 200, 200 * 2 ** 20
#: The uid of a parallel job's sandbox, read by the kernelspec's launch command (set per worker).
UID_VARIABLE = "BUTTERFLY_EDU_SANDBOX_UID"
#: Another bwrap executable than the one on PATH.
BWRAP_VARIABLE = "BUTTERFLY_EDU_BWRAP"


#: The packages a grading kernel imports: the course's library and this package's recorder.
KERNEL_PACKAGES = ("butterfly_edu", "butterfly_grading")


def environment_paths(packages=KERNEL_PACKAGES):
    """The read-only paths a kernel of this interpreter needs: the interpreter prefix, the venv, and
    the folders of ``packages`` when they are not inside those (an editable install).

    ``/usr`` is always bound; paths inside another are dropped.

    Examples
    --------
    >>> import sys
    >>> paths = environment_paths()
    >>> "/usr" in paths and os.path.realpath(sys.prefix) in paths
    True
    """
    import importlib.util

    paths = ["/usr", os.path.realpath(sys.base_prefix), os.path.realpath(sys.prefix),
             os.path.dirname(os.path.realpath(sys.executable))]
    for name in packages:
        spec = importlib.util.find_spec(name)  # finds without running the package
        if spec is not None and spec.submodule_search_locations:
            paths.extend(os.path.realpath(p) for p in spec.submodule_search_locations)
    return _outermost(paths)


def _outermost(paths):
    unique = sorted(set(os.path.normpath(p) for p in paths))
    return [p for p in unique if not any(p != q and p.startswith(q.rstrip("/") + "/") for q in unique)]


class UidLease:
    """``count`` sandbox uids that no other grading run on this machine holds, until :meth:`release`.

    Each uid is held by an exclusive ``flock`` on ``LOCK_DIR/<uid>.lock`` (the kernel drops the lock
    when this process ends, however it ends) and is taken only if no process runs as it.
    Without root the sandbox always maps to :data:`UNPRIVILEGED_UID` and nothing is locked.
    """

    def __init__(self, count, privileged=None):
        import fcntl
        import random

        self.uids, self._handles = [], []
        if not (os.geteuid() == 0 if privileged is None else privileged):
            self.uids = [UNPRIVILEGED_UID] * count
            return
        os.makedirs(LOCK_DIR, mode=0o700, exist_ok=True)
        busy = _uids_in_use()
        candidates = random.SystemRandom().sample(range(SANDBOX_UID_BASE, SANDBOX_UID_BASE + SANDBOX_UID_SPAN),
                                                  count + 64)
        for uid in candidates:
            if len(self.uids) == count:
                break
            if uid in busy:
                continue
            handle = open(os.path.join(LOCK_DIR, f"{uid}.lock"), "a")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            self.uids.append(uid)
            self._handles.append(handle)
        if len(self.uids) < count:
            self.release()
            raise RuntimeError(f"could not lease {count} free sandbox uids")

    def release(self):
        for handle in self._handles:
            handle.close()
        self._handles = []


def _uids_in_use():
    uids = set()
    for pid in os.listdir("/proc"):
        try:
            uids.add(os.stat(f"/proc/{pid}").st_uid)
        except (FileNotFoundError, ProcessLookupError, NotADirectoryError, ValueError):
            pass
    return uids


def sandbox_uid(privileged=None):
    """The uid the kernel runs as: :data:`UID_VARIABLE` (leased by the grading run) as root, else 65534."""
    privileged = os.geteuid() == 0 if privileged is None else privileged
    if not privileged:
        return UNPRIVILEGED_UID
    value = os.environ.get(UID_VARIABLE, "")
    if not value.isdigit() or not SANDBOX_UID_BASE <= int(value) < SANDBOX_UID_BASE + SANDBOX_UID_SPAN:
        raise SystemExit(f"sandbox: no leased sandbox uid in ${UID_VARIABLE} (got {value!r})")
    return int(value)


def _bwrap():
    """The bwrap executable: ``$BUTTERFLY_EDU_BWRAP`` if set, else ``bwrap`` on PATH or /usr/bin/bwrap."""
    chosen = os.environ.get(BWRAP_VARIABLE)
    found = chosen or shutil.which("bwrap") or ("/usr/bin/bwrap" if os.path.exists("/usr/bin/bwrap") else None)
    if found is None or not os.access(found, os.X_OK):
        raise FileNotFoundError(f"bwrap (Debian package bubblewrap) is not installed{f' at {found}' if chosen else ''}")
    return found


def _system_ops():
    """``/usr`` read-only, and ``/bin``, ``/lib*``, ``/sbin`` as the host has them (usually symlinks into /usr)."""
    ops = ["--ro-bind", "/usr", "/usr"]
    for name in ("bin", "sbin", "lib", "lib32", "lib64", "libx32"):
        path = f"/{name}"
        if os.path.islink(path):
            ops += ["--symlink", os.readlink(path), path]
        elif os.path.isdir(path):
            ops += ["--ro-bind", path, path]
    ops += ["--dir", "/etc"]
    for name in ETC_FILES:
        path = f"/etc/{name}"
        if os.path.isfile(path):
            ops += ["--ro-bind", path, path]
    return ops


def _parents(paths, readonly, present):
    """``--dir`` operations (mode 0755) for every missing parent folder of ``paths``, outermost first.

    Nothing is made inside a ``readonly`` mount; ``present`` folders exist already.
    """
    ops, made = [], set(readonly) | set(present)
    existing = list(readonly)
    for path in paths:
        parts = os.path.normpath(path).split("/")[1:-1]
        for index in range(1, len(parts) + 1):
            folder = "/" + "/".join(parts[:index])
            if folder in made or any(folder.startswith(m.rstrip("/") + "/") for m in existing):
                continue
            made.add(folder)
            ops += ["--perms", "0755", "--dir", folder]
    return ops


def bwrap_command(cwd, scratch, runtime, readonly, public, env, command, privileged=None):
    """The ``bwrap`` argv that runs ``command`` in the sandbox.

    Parameters
    ----------
    cwd : str
        The notebook's folder on the host: the working directory inside, at the same path.
    scratch : str
        The host folder behind ``cwd`` inside the sandbox (a copy: see :func:`copy_folder`).
    runtime : str
        The folder of the kernel's connection file and ipc sockets, bound read-write at its path.
    readonly : list of str
        Folders of the Python environment (:func:`environment_paths`).
    public : dict
        ``{name: host file}``: bound read-only at ``cwd/name``.
    env : dict
        The whole environment of the sandbox (everything else is cleared).
    command : list of str
    privileged : bool, optional
        Run as root (default: whether this process is root): no user namespace, the launcher
        inside drops to the sandbox uid (it keeps CAP_SETUID/CAP_SETGID until then). Otherwise
        a user namespace maps this user to :data:`UNPRIVILEGED_UID`.
    """
    privileged = os.geteuid() == 0 if privileged is None else privileged
    argv = [_bwrap(), "--unshare-pid", "--unshare-net", "--unshare-ipc", "--unshare-uts", "--unshare-cgroup-try",
            "--die-with-parent", "--new-session", "--hostname", "sandbox", "--clearenv"]
    if privileged:
        argv += ["--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID"]
    else:
        argv += ["--unshare-user", "--disable-userns", "--uid", str(UNPRIVILEGED_UID), "--gid", str(UNPRIVILEGED_UID)]
    for name, value in sorted(env.items()):
        argv += ["--setenv", name, str(value)]
    argv += _system_ops()
    argv += ["--proc", "/proc", "--dev", "/dev", "--size", str(TMP_BYTES), "--perms", "1777", "--tmpfs", "/tmp"]
    readonly = [p for p in _outermost(readonly) if p != "/usr"]
    argv += _parents(readonly + [cwd, runtime], ["/usr", "/proc", "/dev"] + readonly, ["/etc", "/tmp"])
    for path in readonly:
        argv += ["--ro-bind", path, path]
    argv += ["--bind", scratch, cwd, "--bind", runtime, runtime]
    for name, source in sorted(public.items()):
        if "/" in name or name in ("", ".", ".."):
            raise ValueError(f"public file name {name!r} is not a plain file name")
        argv += ["--ro-bind", str(source), os.path.join(cwd, name)]
    argv += ["--chdir", cwd, "--", *command]
    return argv


def copy_folder(source, target, max_files=COPY_MAX_FILES, max_bytes=COPY_MAX_BYTES):
    """Copy the regular files and folders of ``source`` into ``target`` (no symlinks, devices or fifos; bounded).

    Returns the relative paths left out.
    """
    skipped, count, total = [], 0, 0
    for folder, dirs, files in os.walk(source, followlinks=False):
        relative = os.path.relpath(folder, source)
        os.makedirs(os.path.join(target, relative), exist_ok=True)
        for name in files + [d for d in dirs if os.path.islink(os.path.join(folder, d))]:
            path = os.path.join(folder, name)
            info = os.lstat(path)
            if not stat.S_ISREG(info.st_mode) or count >= max_files or total + info.st_size > max_bytes:
                skipped.append(os.path.normpath(os.path.join(relative, name)))
                continue
            shutil.copyfile(path, os.path.join(target, relative, name), follow_symlinks=False)
            count, total = count + 1, total + info.st_size
        dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(folder, d))]
    return skipped


def hand_over(folder, uid):
    """Give ``folder`` and everything in it to ``uid`` (never following a symlink)."""
    os.lchown(folder, uid, uid)
    for parent, dirs, files in os.walk(folder, followlinks=False):
        for name in dirs + files:
            os.lchown(os.path.join(parent, name), uid, uid)


def _inner_command(python, launcher, limits, uid, kernel):
    command = [python, "-I", "-S", launcher]
    for flag in ("memory-mb", "cpu-seconds", "processes", "file-mb"):
        value = limits.get(flag.replace("-", "_"))
        if value:
            command += [f"--{flag}", str(int(value))]
    if uid is not None:
        command += ["--uid", str(uid)]
    return command + ["--", *kernel]


def probe(python=None, timeout=60):
    """Whether a sandbox can run here: a trivial command through the same kind of bwrap line.

    Returns ``None`` when it can, else a one-line reason.
    """
    python = python or sys.executable
    privileged = os.geteuid() == 0
    work = tempfile.mkdtemp(prefix="butterfly-sandbox-probe-")
    try:
        cwd, scratch, runtime = (os.path.join(work, name) for name in ("nb", "box", "rt"))
        for folder in (cwd, scratch, runtime):
            os.mkdir(folder)
        lease = UidLease(1, privileged)
        uid = lease.uids[0]
        if privileged:
            hand_over(scratch, uid)
            hand_over(runtime, uid)
        launcher = os.path.join(os.path.dirname(os.path.abspath(__file__)), "launcher.py")
        check = ("import os, socket\nopen('ok', 'w').write(str(os.getuid()))\n"
                 "assert not os.path.exists(%r)\n" % os.path.join(work, "nb", "..", "probe-secret"))
        open(os.path.join(work, "probe-secret"), "w").close()
        command = _inner_command(python, launcher, {"memory_mb": 1000, "cpu_seconds": 10, "processes": 64},
                                 uid if privileged else None, [python, "-I", "-S", "-c", check])
        argv = bwrap_command(cwd, scratch, runtime, environment_paths(), {}, {"PATH": "/usr/bin:/bin", "HOME": "/tmp"},
                             command, privileged)
        try:
            result = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.TimeoutExpired) as error:
            return f"bwrap could not run: {error}"
        if result.returncode != 0:
            last = (result.stderr.strip().splitlines() or [f"exit code {result.returncode}"])[-1]
            return f"bwrap failed: {last[:200]}"
        written = os.path.join(scratch, "ok")
        if not os.path.isfile(written) or open(written).read() != str(uid):
            return "bwrap ran, but the sandbox did not write its scratch folder as the sandbox uid"
        return None
    except (FileNotFoundError, RuntimeError) as error:
        return str(error)
    finally:
        if "lease" in locals():
            lease.release()
        shutil.rmtree(work, ignore_errors=True)


def checked_runtime(connection_file, root):
    """The kernel's runtime folder (its connection file's folder), refused unless the grader alone controls it.

    The folder and its parent must be real folders (not symlinks, no symlink on the way: ``realpath``
    is the path itself) inside ``root``; the parent belongs to this user and nobody else may write
    to either (a kernel of an earlier notebook owns the folder as the sandbox uid, never its parent);
    the connection file is a regular file of this user. Otherwise the start ends with a one-line
    reason: root would chown and bind whatever such a path points at.
    """
    path = os.path.abspath(connection_file)
    runtime, root = os.path.dirname(path), os.path.realpath(root)
    euid = os.geteuid()
    if os.path.realpath(runtime) != runtime:
        raise SystemExit(f"sandbox: the runtime folder {runtime} is reached through a symlink")
    if not runtime.startswith(root + "/"):
        raise SystemExit(f"sandbox: the runtime folder {runtime} is not inside the grading folder {root}")
    for folder, owners in ((os.path.dirname(runtime), (euid,)), (runtime, None)):
        info = os.lstat(folder)
        if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
            raise SystemExit(f"sandbox: {folder} is not a plain folder (a symlink?)")
        if owners is not None and info.st_uid not in owners:
            raise SystemExit(f"sandbox: {folder} belongs to uid {info.st_uid}, not to the grader")
        if info.st_mode & 0o022:
            raise SystemExit(f"sandbox: {folder} is writable by others (mode {stat.S_IMODE(info.st_mode):o})")
    info = os.lstat(path)
    if not stat.S_ISREG(info.st_mode) or info.st_uid != euid:
        raise SystemExit(f"sandbox: the connection file {path} is not a regular file of the grader")
    return runtime


def clear_runtime(runtime, keep):
    """Remove everything but the file ``keep`` from ``runtime`` (what an earlier kernel left), never following links."""
    with os.scandir(runtime) as entries:
        for entry in entries:
            if entry.name == keep and entry.is_file(follow_symlinks=False):
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)  # rmtree does not follow symlinks inside
            else:
                os.unlink(entry.path)


def launch(config, connection_file):
    """The grading kernel's start (outside the sandbox): prepare the folders, then become ``bwrap``.

    Run by jupyter_client in nbgrader's process with the kernel's working directory as cwd.
    ``config`` (JSON, written by :func:`butterfly_grading.kernel.install_grading_kernel`) holds
    ``root`` (the grading work folder: cwd and the connection file must lie inside it),
    ``readonly``, ``public``, ``env``, ``limits``, ``python`` and ``launcher``.
    """
    with open(config) as handle:
        settings = json.load(handle)
    root = os.path.realpath(settings["root"])
    cwd = os.path.realpath(os.getcwd())
    runtime = checked_runtime(connection_file, root)
    connection_file = os.path.join(runtime, os.path.basename(connection_file))
    for what, path in (("working directory", cwd), ("connection file", connection_file)):
        if not path.startswith(root + "/"):
            raise SystemExit(f"sandbox: the kernel's {what} {path} is not inside the grading folder {root}")
    if cwd.startswith(runtime + "/") or runtime.startswith(cwd + "/") or cwd == runtime:
        raise SystemExit("sandbox: the runtime folder and the working directory must be apart")
    privileged = os.geteuid() == 0
    uid = sandbox_uid(privileged=privileged)
    clear_runtime(runtime, keep=os.path.basename(connection_file))
    scratch = tempfile.mkdtemp(prefix="box-", dir=os.path.dirname(runtime))
    skipped = copy_folder(cwd, scratch)
    if skipped:
        print(f"sandbox: not copied into the sandbox: {', '.join(skipped[:8])}", file=sys.stderr)
    if privileged:
        hand_over(scratch, uid)
        os.chmod(runtime, 0o700)
        hand_over(runtime, uid)  # the connection file (0600) and the kernel's ipc sockets
    # the kernel records the student code's calls into butterfly_edu (the anti-copy rule, judged on the trusted side)
    kernel = [settings["python"], "-m", "ipykernel_launcher", "-f", connection_file,
              "--IPKernelApp.extensions=butterfly_grading.library_calls"]
    command = _inner_command(settings["python"], settings["launcher"], settings.get("limits", {}),
                             uid if privileged else None, kernel)
    argv = bwrap_command(cwd, scratch, runtime, settings["readonly"], settings.get("public", {}),
                         settings.get("env", {}), command, privileged)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(argv[0], argv)


def main(argv=None):
    """``sandbox.py launch CONFIG -- CONNECTION_FILE`` (the kernelspec command) or ``sandbox.py probe``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["probe"]:
        reason = probe()
        print(reason or "the sandbox works")
        return 1 if reason else 0
    if len(argv) == 4 and argv[0] == "launch" and argv[2] == "--":
        launch(argv[1], argv[3])
    raise SystemExit("usage: sandbox.py launch CONFIG -- CONNECTION_FILE | sandbox.py probe")


if __name__ == "__main__":
    sys.exit(main())
