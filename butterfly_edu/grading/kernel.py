"""The grading kernel: a kernelspec created at run time (never in the repository).

:func:`install_grading_kernel` writes ``<folder>/kernels/<name>/kernel.json``
and a copy of :mod:`launcher`; pointing ``JUPYTER_PATH`` at ``<folder>``
(:func:`grading_environment`) makes jupyter_client find it. The kernel runs
this interpreter's ``ipykernel`` under ``RLIMIT_AS`` / ``RLIMIT_CPU``, with
``BUTTERFLY_EDU_GRADING=1`` (notebooks may shorten simulations) and
``PYTHONWARNINGS=ignore`` (a warning on stderr must not zero a correct cell).

Examples
--------
>>> from butterfly_edu.grading.kernel import grading_environment
>>> grading_environment()["BUTTERFLY_EDU_GRADING"]
'1'
"""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

__all__ = ['install_grading_kernel', 'grading_environment', 'KERNEL_NAME', 'KERNEL_ENV']

KERNEL_NAME = "butterfly-edu-grading"

#: Environment of the grading kernel (and of the verify interpreter).
KERNEL_ENV = {
    "BUTTERFLY_EDU_GRADING": "1",
    "PYTHONWARNINGS": "ignore",
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "MPLBACKEND": "Agg",
}


def install_grading_kernel(folder, memory_mb=2000, cpu_seconds=120, name=KERNEL_NAME, python=None):
    """Write the kernelspec ``name`` under ``folder/kernels``; return its directory."""
    python = python or sys.executable
    spec_dir = Path(folder) / "kernels" / name
    spec_dir.mkdir(parents=True, exist_ok=True)
    launcher = spec_dir / "launcher.py"
    shutil.copyfile(Path(__file__).with_name("launcher.py"), launcher)
    argv = [python, str(launcher)]
    if memory_mb:
        argv += ["--memory-mb", str(int(memory_mb))]
    if cpu_seconds:
        argv += ["--cpu-seconds", str(int(cpu_seconds))]
    argv += ["--", python, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec = {"argv": argv, "display_name": "Python 3 (butterfly-edu grading)", "language": "python",
            "env": dict(KERNEL_ENV), "metadata": {"debugger": False}}
    (spec_dir / "kernel.json").write_text(json.dumps(spec, indent=1))
    return spec_dir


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
