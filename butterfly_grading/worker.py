"""Long-lived nbgrader processes that autograde one student after the other (for parallel autograde).

Starting ``python -m nbgrader`` costs about 2 s of CPU (imports) per student, a third
to a half of grading one notebook of this course, while nbgrader's own serial
``autograde`` pays it once. :func:`butterfly_grading.autograde.autograde` therefore
keeps at most ``jobs`` :class:`Worker` processes and hands each the next student.
Isolation: student code runs only in the kernel that nbgrader starts for each
notebook, inside the bubblewrap sandbox (:mod:`.sandbox`: its own PID namespace, so
the kernel cannot reach this process or its pipes through ``/proc``), each student
is graded in a private course copy with that copy's configuration, and a student
who runs over the wall-clock limit has the worker and its kernel killed (the next
student gets a fresh worker).

Protocol (one JSON object a line on the worker's stdin and stdout): the parent sends
``{"job": ID, "cwd": DIR, "args": [...], "log": FILE}``; the worker changes to ``DIR``,
sends its stdout and stderr to ``FILE``, runs ``nbgrader ARGS`` in-process and answers
``{"job": ID, "returncode": N}``. ``ID`` is random and new for every student. A reply
that is not exactly that (malformed, or another job's) fails this one student by name
(:class:`ChannelError`) and the worker is killed, so no reply can ever be taken for
another student's.

A worker runs in a session of its own (a Ctrl-C in the terminal reaches only autograde, which
then kills its workers), so a killed autograde (SIGKILL, SIGTERM) would leave it and the kernel
it started running; each worker therefore watches its parent (:func:`watch_parent`) and kills
everything it started, and itself, once the parent is gone.

Examples
--------
>>> from butterfly_grading.worker import exit_code
>>> exit_code(SystemExit(None)), exit_code(SystemExit(1)), exit_code(SystemExit("failed"))
(0, 1, 1)
>>> parse_reply('{"job": "a1", "returncode": 0}\\n', "a1")
0
>>> parse_reply('{"job": "b2", "returncode": 0}\\n', "a1")
Traceback (most recent call last):
...
butterfly_grading.worker.ChannelError: the worker's reply is for job 'b2', not for this job
"""
from __future__ import annotations

import json
import os
import secrets
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

from .results import WorkerReply

__all__ = ['exit_code', 'run_nbgrader', 'unsynced_gradebooks', 'serve', 'watch_parent', 'kill_descendants', 'parse_reply', 'ChannelError',
           'Worker']


def exit_code(error):
    """The process exit code a :class:`SystemExit` stands for."""
    if error.code is None:
        return 0
    return error.code if isinstance(error.code, int) else 1


def run_nbgrader(args):
    """Run ``nbgrader ARGS`` in this process, as ``python -m nbgrader`` would; returns its exit code.

    The application is reset afterwards (as nbgrader's own test helper does), so the
    next call reads its configuration afresh from the current directory.
    """
    from jupyter_core.application import NoStart
    from nbgrader.apps import NbGraderApp

    app = NbGraderApp.instance()
    try:
        app.initialize(list(args))
        app.start()
        return 0
    except NoStart:  # raised by jupyter's base start() once the subcommand has run: success
        return 0
    except SystemExit as error:
        return exit_code(error)
    except Exception:  # noqa: BLE001 - reported in the student's log, the worker goes on
        traceback.print_exc()
        return 1
    finally:
        app.reset()


def kill_descendants(pid=None):
    """SIGKILL every process below ``pid`` (default: this one), the deepest first; returns how many."""
    import psutil

    try:
        victims = psutil.Process(pid or os.getpid()).children(recursive=True)
    except psutil.NoSuchProcess:
        return 0
    for victim in reversed(victims):
        try:
            victim.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    return len(victims)


def watch_parent(parent, interval=0.5):
    """Start a thread that ends this process and all it started once ``parent`` is no longer its parent.

    A reparented process (the parent died) sees another ``os.getppid()``; polling is used because
    ``PR_SET_PDEATHSIG`` fires when the *thread* that forked exits, and autograde starts its
    workers from pool threads.
    """
    def watch():
        while os.getppid() == parent:
            time.sleep(interval)
        kill_descendants()
        os._exit(1)

    thread = threading.Thread(target=watch, name="watch-parent", daemon=True)
    thread.start()
    return thread


def unsynced_gradebooks():
    """Make every SQLite database this process opens from now on skip ``fsync`` (``PRAGMA synchronous=OFF``).

    Only for a worker: it writes nothing but the gradebook of a private course copy that is
    thrown away after the student (the parent merges the scores into the course's gradebook,
    which keeps SQLite's default). nbgrader commits some 30 times per student; with ``fsync``
    each commit waited 5-30 ms for the disk here, up to a second per student. A crash loses
    nothing that matters: the copy is graded again. Returns the listener (for a test to remove).
    """
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    def no_fsync(connection, _record):
        if type(connection).__module__.split(".")[0] == "sqlite3":
            cursor = connection.cursor()
            cursor.execute("PRAGMA synchronous=OFF")
            cursor.close()

    event.listen(Engine, "connect", no_fsync)
    return no_fsync


def serve(requests=None, replies=None):
    """The worker's loop: one request line in, one reply line out, until ``requests`` ends."""
    # replies go to a private copy of stdout; fd 1 itself is pointed at each student's log while
    # nbgrader runs and at stderr (the parent drops it) in between, so no stray print breaks a reply
    if replies is None:
        replies = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)
    requests = requests or sys.stdin
    for line in requests:
        request = json.loads(line)
        os.chdir(request["cwd"])
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        with open(request["log"], "w") as log:
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            try:
                returncode = run_nbgrader(request["args"])
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                os.close(saved[0])
                os.close(saved[1])
        replies.write(json.dumps(WorkerReply(request["job"], returncode).to_json()) + "\n")
        replies.flush()


class ChannelError(RuntimeError):
    """A worker's reply that is not the answer to the job it was sent (malformed or foreign)."""


def parse_reply(line, job):
    """The return code in a worker's reply ``line`` to ``job``; :class:`ChannelError` unless it is exactly that.

    The line must be the JSON form of a :class:`~butterfly_grading.results.WorkerReply` (read
    strictly: a missing, extra or mistyped field is named) for this very job.
    """
    try:
        reply = WorkerReply.from_json(json.loads(line))
    except ValueError as error:  # not JSON, or ResultFormatError (a ValueError) naming the field
        what = "is not JSON" if isinstance(error, json.JSONDecodeError) else f"has the wrong form ({error})"
        raise ChannelError(f"the worker's reply {what}: {line[:80]!r}") from None
    if reply.job != job:
        raise ChannelError(f"the worker's reply is for job {reply.job[:40]!r}, not for this job")
    return reply.returncode


class Worker:
    """The parent's handle on one worker process (started on first use, restarted after a kill).

    A worker grows by well under 1 MB per student (nbgrader and SQLAlchemy caches); it is
    replaced after ``max_runs`` students so that a large class cannot make it grow without bound.
    """

    def __init__(self, env, max_runs=100):
        # env may carry a sandbox uid (sandbox.UID_VARIABLE): the kernels of this worker's jobs run as it
        self.env = env
        self.uid = None
        self.max_runs = max_runs
        self.process = None
        self.runs = 0

    def _start(self):
        # stderr of the worker itself (not of the students) is dropped: nothing there is needed
        self.process = subprocess.Popen([sys.executable, "-m", "butterfly_grading.worker", "--parent",
                                         str(os.getpid())], env=self.env,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                        text=True, bufsize=1, start_new_session=True, cwd=tempfile.gettempdir())

    def run(self, cwd, args, log, timeout):
        """``nbgrader ARGS`` in ``cwd`` with its output in ``log``: returns (returncode, log text, timed out).

        Raises :class:`ChannelError` (after killing the worker) when the reply is not this job's.
        """
        if self.process is not None and self.runs >= self.max_runs:
            self.close()
        if self.process is None or self.process.poll() is not None:
            self._start()
            self.runs = 0
        self.runs += 1
        job = secrets.token_hex(16)
        self.process.stdin.write(json.dumps({"job": job, "cwd": str(cwd), "args": list(args), "log": str(log)}) + "\n")
        self.process.stdin.flush()
        reply = self._reply(timeout)
        text = Path(log).read_text(errors="replace") if Path(log).exists() else ""
        if reply is None:  # timed out: the worker and the kernel it started go
            self.kill()
            return -9, text, True
        if reply == "":  # the worker itself died (not the kernel: nbgrader survives a dead kernel)
            self.process = None
            return -1, text + "\nthe grading worker process died", False
        try:
            return parse_reply(reply, job), text, False
        except ChannelError:
            self.kill()  # its channel can no longer be trusted: the next student gets a new worker
            raise

    def _reply(self, timeout):
        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as selector:
            selector.register(self.process.stdout, selectors.EVENT_READ)
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                if selector.select(left):
                    return self.process.stdout.readline()

    def kill(self):
        """Kill the worker and every process it started (the kernel included)."""
        if self.process is None:
            return
        import psutil

        try:
            parent = psutil.Process(self.process.pid)
            victims = parent.children(recursive=True) + [parent]
        except psutil.NoSuchProcess:
            victims = []
        for victim in victims:
            try:
                victim.send_signal(signal.SIGKILL)
            except psutil.NoSuchProcess:
                pass
        self.process.wait()
        self.process = None

    def close(self):
        """End the worker: its stdin closes and its loop returns (killed if it does not within 10 s)."""
        if self.process is None:
            return
        try:
            self.process.stdin.close()
            self.process.wait(timeout=10)
        except (subprocess.TimeoutExpired, OSError):
            self.kill()
        self.process = None


if __name__ == "__main__":
    if sys.argv[1:2] == ["--parent"]:
        watch_parent(int(sys.argv[2]))
    unsynced_gradebooks()
    serve()
