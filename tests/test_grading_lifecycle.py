"""What is left when ``butterfly-edu grade autograde`` itself is killed, and the kernel's runtime folder.

- ``grade autograde`` killed with SIGKILL while a student's kernel runs (a cell that sleeps):
  within 30 s no process of that run is left, neither its nbgrader workers nor the kernel,
  sandboxed and unsandboxed (the workers run in a session of their own, so nothing else would
  reach them; each watches its parent);
- the sandbox's start refuses a runtime folder (connection file and ipc sockets) that is a symlink,
  is not a plain folder, or that another user could write to, and empties it of what an earlier
  kernel left there before the next kernel gets it.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
import pytest

from butterfly_grading import adversarial, sandbox
from test_grading_sandbox import A1, COMMAND, NAME, copy_course, leftover_processes, submit

ROOT = Path(__file__).resolve().parents[1]


def _started(marker, timeout=240.0):
    """Wait until a kernel of the run (a process naming ipykernel whose command or cwd mentions ``marker``) runs."""
    import psutil

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for process in psutil.process_iter(["cmdline", "cwd"]):
            text = " ".join(process.info["cmdline"] or []) + " " + (process.info["cwd"] or "")
            if "ipykernel" in text and marker in text:
                return True
        time.sleep(0.5)
    return False


@pytest.mark.slow
@pytest.mark.nbgrader
@pytest.mark.parametrize("mode", ["sandboxed", "unsandboxed"])
def test_killing_autograde_leaves_no_worker_and_no_kernel(tmp_path, mode):
    if mode == "sandboxed" and sandbox.probe():
        pytest.skip(f"no usable bubblewrap sandbox here ({sandbox.probe()}); install the Debian package bubblewrap")
    course = copy_course(tmp_path)
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    sleeper = adversarial.changed(lambda nb: adversarial.append(nb, "degrees_of_freedom",
                                                                 "import time\ntime.sleep(600)"))(master)
    submit(course, "sam_sleeps", sleeper)
    scratch = tempfile.mkdtemp(prefix="lk-")  # the workers' cwd and the kernels' folders are under it
    env = {**os.environ, "TMPDIR": scratch,
           "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])}
    extra = ["--unsandboxed"] if mode == "unsandboxed" else []
    grading = subprocess.Popen([*COMMAND, "--course", str(course), "autograde", A1, "--jobs", "1", "--no-progress",
                                "--notebook-timeout", "900", "--cell-timeout", "900", *extra],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _started(scratch), "the student's kernel never started"
        assert leftover_processes(scratch), "the run's processes are not found by their folder (the check is blind)"
        os.kill(grading.pid, signal.SIGKILL)
        grading.wait(timeout=30)
        deadline = time.monotonic() + 30
        while leftover_processes(scratch) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert leftover_processes(scratch) == [], "processes outlived the killed autograde"
    finally:
        if grading.poll() is None:
            grading.kill()


def _runtime(tmp_path):
    """A grading folder as autograde makes it: root/s-x/rt (runtime) and root/work (the kernel's cwd)."""
    root = tmp_path / "root"
    runtime = root / "s-x" / "rt"
    runtime.mkdir(parents=True)
    (root / "work").mkdir()
    for folder in (root, root / "s-x", runtime):
        folder.chmod(0o700)
    (runtime / "kernel.json").write_text("{}")
    return root, runtime


def test_the_runtime_folder_must_be_a_private_real_folder(tmp_path):
    root, runtime = _runtime(tmp_path)
    assert sandbox.checked_runtime(str(runtime / "kernel.json"), str(root)) == str(runtime)
    # a symlink in place of the folder (to somewhere inside the grading folder: the template, say)
    elsewhere = root / "template"
    elsewhere.mkdir()
    link = root / "s-y"
    link.mkdir(mode=0o700)
    (link / "rt").symlink_to(elsewhere)
    with pytest.raises(SystemExit, match="symlink"):
        sandbox.checked_runtime(str(link / "rt" / "kernel.json"), str(root))
    # the connection file itself a symlink
    (runtime / "kernel.json").unlink()
    (runtime / "kernel.json").symlink_to(elsewhere / "x")
    with pytest.raises(SystemExit, match="not a regular file"):
        sandbox.checked_runtime(str(runtime / "kernel.json"), str(root))
    (runtime / "kernel.json").unlink()
    (runtime / "kernel.json").write_text("{}")
    # outside the grading folder
    with pytest.raises(SystemExit, match="not inside"):
        sandbox.checked_runtime(str(runtime / "kernel.json"), str(root / "work"))
    # a parent that others may write to (someone could swap the folder)
    (root / "s-x").chmod(0o777)
    with pytest.raises(SystemExit, match="writable"):
        sandbox.checked_runtime(str(runtime / "kernel.json"), str(root))


def test_what_an_earlier_kernel_left_in_the_runtime_folder_is_removed(tmp_path):
    root, runtime = _runtime(tmp_path)
    secret = tmp_path / "secret"
    secret.write_text("keep")
    (runtime / "kernel-ipc-1").symlink_to(secret)
    (runtime / "old").mkdir()
    (runtime / "old" / "link").symlink_to(tmp_path)
    sandbox.clear_runtime(str(runtime), keep="kernel.json")
    assert sorted(p.name for p in runtime.iterdir()) == ["kernel.json"]
    assert secret.read_text() == "keep" and tmp_path.is_dir()
