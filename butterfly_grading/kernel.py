"""The grading kernel: a kernelspec created at run time (never in the repository).

:func:`install_grading_kernel` writes ``<folder>/kernels/<name>/kernel.json``;
pointing ``JUPYTER_PATH`` at ``<folder>`` (:func:`grading_environment`) makes
jupyter_client find it. With ``sandbox`` (the default of ``grade autograde``) the
kernelspec's command is :func:`butterfly_grading.sandbox.launch`: ipykernel runs
inside bubblewrap and talks to nbgrader over ipc sockets in a per-student folder
(:func:`client_arguments`); its interrupts are messages (a signal could not cross
the sandbox's session). Without it, this interpreter's ``ipykernel`` runs under
:mod:`launcher`'s limits as the grader's user. Either way the kernel has
``BUTTERFLY_EDU_GRADING=1`` (notebooks may shorten simulations) and
``PYTHONWARNINGS=ignore`` (a warning on stderr must not zero a correct cell).

Examples
--------
>>> from butterfly_grading.kernel import grading_environment
>>> grading_environment()["BUTTERFLY_EDU_GRADING"]
'1'
"""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

__all__ = ['install_grading_kernel', 'client_arguments', 'grading_environment', 'KERNEL_NAME', 'KERNEL_ENV', 'SANDBOX_ENV']

KERNEL_NAME = "butterfly-edu-grading"
#: Every grading kernel records the student code's calls into butterfly_edu (:mod:`.library_calls`); the
#: sandbox's launch adds the same option.
RECORD_CALLS = "--IPKernelApp.extensions=butterfly_grading.library_calls"

#: Environment of the grading kernel (and of the verify interpreter).
KERNEL_ENV = {
    "BUTTERFLY_EDU_GRADING": "1",
    "PYTHONWARNINGS": "ignore",
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "MPLBACKEND": "Agg",
}


#: Course settings passed from the grader's environment into every grading kernel, when set: the lab rig of
#: assignment 6 (the rig's ``$BUTTERFLY_EDU_RIG_PRESET``, read by its checks and its notebook alike).
COURSE_SETTINGS = ("BUTTERFLY_EDU_RIG_PRESET",)


def course_settings():
    """``{name: value}`` of the :data:`COURSE_SETTINGS` set in this process's environment."""
    return {name: os.environ[name] for name in COURSE_SETTINGS if os.environ.get(name)}


#: Environment inside the sandbox besides :data:`KERNEL_ENV` (everything else is cleared).
SANDBOX_ENV = {
    "HOME": "/tmp",
    "USER": "student",
    "LANG": "C.UTF-8",
    "MPLCONFIGDIR": "/tmp/matplotlib",
    "IPYTHONDIR": "/tmp/ipython",
    "PYTHONDONTWRITEBYTECODE": "1",
}


def install_grading_kernel(folder, memory_mb=2000, cpu_seconds=120, name=KERNEL_NAME, python=None, sandbox=None,
                           processes=256, file_mb=64):
    """Write the kernelspec ``name`` under ``folder/kernels``; return its directory.

    Parameters
    ----------
    folder : str or Path
        Where the kernelspec goes (``JUPYTER_PATH``).
    memory_mb, cpu_seconds, processes, file_mb : int
        The kernel's limits (address space, CPU seconds per process, processes and threads of
        the sandbox uid, largest file written); 0 for none. ``processes`` applies in the sandbox only.
    sandbox : dict, optional
        ``{"root": FOLDER, "public": {name: file}}``: run the kernel in the bubblewrap sandbox,
        which refuses a working directory or connection file outside ``root`` and binds the
        ``public`` files read-only next to the notebook. ``None``: no sandbox.
    """
    python = python or sys.executable
    spec_dir = Path(folder) / "kernels" / name
    spec_dir.mkdir(parents=True, exist_ok=True)
    here = Path(__file__).resolve().parent
    spec = {"display_name": "Python 3 (butterfly-edu grading)", "language": "python",
            "env": {**KERNEL_ENV, **course_settings()}, "metadata": {"debugger": False}}
    if sandbox is None:
        launcher = spec_dir / "launcher.py"
        shutil.copyfile(here / "launcher.py", launcher)
        argv = [python, str(launcher)]
        if memory_mb:
            argv += ["--memory-mb", str(int(memory_mb))]
        if cpu_seconds:
            argv += ["--cpu-seconds", str(int(cpu_seconds))]
        spec["argv"] = argv + ["--", python, "-m", "ipykernel_launcher", "-f", "{connection_file}", RECORD_CALLS]
    else:
        from .sandbox import environment_paths

        settings = {"root": str(Path(sandbox["root"]).resolve()), "python": python, "launcher": str(here / "launcher.py"),
                    "readonly": environment_paths(), "public": {k: str(v) for k, v in sandbox.get("public", {}).items()},
                    "env": {**KERNEL_ENV, **SANDBOX_ENV, **course_settings(),
                            "PATH": f"{Path(python).parent}:/usr/bin:/bin"},
                    "limits": {"memory_mb": memory_mb, "cpu_seconds": cpu_seconds, "processes": processes,
                               "file_mb": file_mb}}
        config = spec_dir / "sandbox.json"
        config.write_text(json.dumps(settings, indent=1))
        spec["argv"] = [python, "-I", "-S", str(here / "sandbox.py"), "launch", str(config), "--", "{connection_file}"]
        spec["interrupt_mode"] = "message"
    (spec_dir / "kernel.json").write_text(json.dumps(spec, indent=1))
    return spec_dir


def client_arguments(runtime):
    """nbgrader options that make the kernel client use ipc sockets in the folder ``runtime``.

    The sandbox has no network of its own (``--unshare-net``), so tcp on localhost cannot
    reach it; unix sockets in a folder bound into the sandbox can.

    Examples
    --------
    >>> client_arguments("/tmp/g/rt")[0]
    '--KernelManager.transport=ipc'
    """
    return ["--KernelManager.transport=ipc", f"--KernelManager.connection_file={runtime}/kernel.json",
            f"--KernelManager.ip={runtime}/kernel-ipc"]


def grading_environment(jupyter_folder=None, base=None):
    """Environment for nbgrader subprocesses: venv ``bin`` first on PATH (nbgrader runs ``alembic``),
    ``JUPYTER_PATH`` at the folder holding the grading kernelspec, the grading flags."""
    env = dict(os.environ if base is None else base)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    if jupyter_folder is not None:
        env["JUPYTER_PATH"] = os.pathsep.join([str(jupyter_folder)] + [p for p in [env.get("JUPYTER_PATH")] if p])
    env.update(KERNEL_ENV)
    env.pop("PYTHONWARNINGS")  # nbgrader itself may warn; only the kernel ignores warnings
    return env
