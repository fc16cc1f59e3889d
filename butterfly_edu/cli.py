"""The ``butterfly-edu`` command line.

Subcommands:

- ``butterfly-edu info``: the version and the parameter presets;
- ``butterfly-edu lab [--port N] [--no-browser] [--workspace DIR] [--sync-only]``: sync the
  student workspace with the course's ``lectures/`` and ``exercises/`` (see
  :mod:`butterfly_edu.workspace`), then JupyterLab on it with the ``butterfly-edu`` kernel
  (needs a source checkout, e.g. after ``./course lab``).

Groups of subcommands that live in other modules (``grade ...``, ``rig ...``)
are registered in :data:`COMMAND_MODULES` (name to module path), or with
:func:`register_command`. Such a module provides ``main(argv) -> int`` and
receives the arguments after its name; it is imported only when its command
runs, so a broken or heavy module does not slow down or break the others.

Errors made by the user print one line to stderr and give a non-zero exit code;
unknown commands print the help and give exit code 2.

Examples
--------
>>> from butterfly_edu.cli import main
>>> main(["info"])      # doctest: +ELLIPSIS
butterfly-edu ...
<BLANKLINE>
preset    R_b [mm]  r_f [mm]  R [mm]  m [g] ...
--------  --------  --------  ------  -----  ...
icra2015     16.55     12.50   10.85   3.00 ...
ntnu2021     16.60     13.50    9.66   3.00 ...
<BLANKLINE>
R = sqrt(R_b^2 - r_f^2) is the rolling radius ...
0
"""
from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
from pathlib import Path

__all__ = ["main", "CLIError", "COMMAND_MODULES", "register_command", "find_repo_root", "lab_command",
           "default_workspace", "KERNEL_NAME"]

PROG = "butterfly-edu"

#: Subcommand groups implemented in other modules: name -> importable module path.
#: The module must define ``main(argv) -> int``; for example
#: ``COMMAND_MODULES["rig"] = "butterfly_edu.rig.cli"``.
COMMAND_MODULES: dict[str, str] = {
    "plan": "butterfly_edu.plan_cli:plan_main",
    "simulate": "butterfly_edu.plan_cli:simulate_main",
    "rig": "butterfly_edu.rig.cli",
    "grade": "butterfly_grading.cli",
}

#: Commands that an optional extra provides: name -> (the modules whose absence means the extra is
#: not installed, the one line printed then; the exit code is 2).
OPTIONAL_COMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "grade": (("butterfly_grading", "nbgrader"),
              "the grading tools are not installed: pip install butterfly-edu[grading]"),
}

_COMMAND_HELP: dict[str, str] = {
    "plan": "plan a feasible rolling, design its controller, write the solution file",
    "simulate": "run a solution file's closed loop in simulation and plot it",
    "rig": "run solutions on the digital twin or the rig (run, emulate, check, plot, identify, fidelity)",
    "grade": "instructors: release, collect, autograde, verify, feedback, export, report",
}


class CLIError(Exception):
    """A user error: printed as one line on stderr, exit code 1, no traceback."""


def register_command(name, module, help=""):
    """Register a subcommand group implemented by ``module.main(argv)``.

    Parameters
    ----------
    name : str
        The subcommand, e.g. ``"grade"``.
    module : str
        Importable module path with a ``main(argv) -> int`` function.
    help : str, optional
        One line shown in ``butterfly-edu --help``.

    Examples
    --------
    >>> register_command("demo", "butterfly_edu.demo_cli", help="a demo")
    >>> COMMAND_MODULES.pop("demo")
    'butterfly_edu.demo_cli'
    """
    if name in ("info", "lab"):
        raise ValueError(f"{name!r} is a built-in subcommand")
    COMMAND_MODULES[name] = module
    _COMMAND_HELP[name] = help


def find_repo_root():
    """The folder that holds the ``butterfly_edu`` package (the repository root for a checkout).

    Returns
    -------
    pathlib.Path
    """
    return Path(__file__).resolve().parent.parent


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser that raises instead of exiting, so that :func:`main` returns codes."""

    def error(self, message):
        raise _UsageError(self, message)


class _UsageError(Exception):
    def __init__(self, parser, message):
        super().__init__(message)
        self.parser = parser


def _build_parser():
    from . import __version__

    parser = _Parser(
        prog=PROG,
        description="Course tools for the butterfly robot (motion control of a ball rolling on a turning frame).",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    info = commands.add_parser("info", help="print the version and the parameter presets")
    info.set_defaults(handler=_info)

    lab = commands.add_parser("lab", help="sync the student workspace (lectures and exercises), open JupyterLab on it")
    lab.add_argument("--port", type=int, metavar="N", help="port for the Jupyter server")
    lab.add_argument("--no-browser", action="store_true", help="do not open a web browser")
    lab.add_argument("--workspace", metavar="DIR",
                     help="the student workspace (default $BUTTERFLY_EDU_WORKSPACE, else workspace/ in the checkout)")
    lab.add_argument("--course", metavar="DIR",
                     help="the course checkout whose lectures/ and exercises/ are synced (default: this one)")
    lab.add_argument("--sync-only", action="store_true", help="sync the workspace with the course, do not start JupyterLab")
    lab.add_argument("--dry-run", action="store_true", help="print the command instead of running it")
    lab.set_defaults(handler=_lab)

    for name in sorted(COMMAND_MODULES):
        # Shown in the help only; the arguments go to the module's main() untouched.
        commands.add_parser(name, help=_COMMAND_HELP.get(name) or f"(see {PROG} {name} --help)", add_help=False)
    return parser


# -- info --------------------------------------------------------------------
def _presets_table():
    from .parameters import PRESETS

    header = ("preset", "R_b [mm]", "r_f [mm]", "R [mm]", "m [g]", "J_b [kg m^2]", "J_f [kg m^2]", "mu_eff", "u_max [N m]")
    rows = []
    for name, factory in PRESETS.items():
        p = factory()
        rows.append((
            name,
            f"{p.ball_radius * 1e3:.2f}",
            f"{p.rail_half_gap * 1e3:.2f}",
            f"{p.rolling_radius * 1e3:.2f}",
            f"{p.mass * 1e3:.2f}",
            f"{p.ball_inertia:.3e}",
            f"{p.frame_inertia:.3e}",
            f"{p.effective_friction:.3f}",
            f"{p.actuator.torque_limit:.3g}",
        ))
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def _info(args):
    from . import __version__

    print(f"{PROG} {__version__}")
    print()
    print(_presets_table())
    print()
    print("R = sqrt(R_b^2 - r_f^2) is the rolling radius (two-edge contact); mu_eff = mu R_b / R.")
    return 0


# -- lab ---------------------------------------------------------------------
#: The course's Jupyter kernel (``./course`` registers it in ``.venv``).
KERNEL_NAME = "butterfly-edu"


def default_workspace(root=None):
    """The student workspace: ``$BUTTERFLY_EDU_WORKSPACE``, else ``workspace/`` in the checkout.

    Parameters
    ----------
    root : pathlib.Path, optional
        The repository root (default :func:`find_repo_root`).

    Returns
    -------
    pathlib.Path
    """
    chosen = os.environ.get("BUTTERFLY_EDU_WORKSPACE")
    return Path(chosen).expanduser() if chosen else (root or find_repo_root()) / "workspace"


def lab_command(port=None, no_browser=False, workspace=None):
    """The command line, working directory and environment of ``butterfly-edu lab``.

    JupyterLab serves the student workspace (see :mod:`butterfly_edu.workspace`), where the
    lectures and the exercises open together, on the course kernel ``butterfly-edu``, without
    the instructor tools. Nothing is synced here: :func:`main` syncs before it starts the lab.

    Parameters
    ----------
    port : int, optional
    no_browser : bool
    workspace : path-like, optional
        Default :func:`default_workspace`.

    Returns
    -------
    argv : list of str
        ``jupyter lab ...``, with the ``jupyter`` of this Python environment
        (and ``--allow-root`` when run as root).
    cwd : pathlib.Path
        The workspace.
    env : dict
        The environment: ``JUPYTER_CONFIG_PATH`` starts with the workspace's ``.jupyter``.

    Raises
    ------
    CLIError
        If there is no ``lectures/`` folder next to the package (an install
        without a source checkout) or no ``jupyter`` executable.

    Examples
    --------
    >>> argv, cwd, env = lab_command(no_browser=True)
    >>> cwd.name, "--no-browser" in argv
    ('workspace', True)
    >>> f"--MappingKernelManager.default_kernel_name={KERNEL_NAME}" in argv
    True
    """
    root = find_repo_root()
    lectures = root / "lectures"
    if not lectures.is_dir():
        raise CLIError(
            f"no lectures/ folder in {root}: 'butterfly-edu lab' needs a source checkout of the course "
            f"(clone the repository and run ./course lab, or pip install -e it)"
        )
    if port is not None and not 0 < port < 65536:
        raise CLIError(f"--port must be between 1 and 65535, got {port}")
    here = Path(sys.executable).parent / "jupyter"
    jupyter = str(here) if here.exists() else shutil.which("jupyter")
    if jupyter is None:
        raise CLIError("jupyter is not installed in this environment (pip install jupyterlab, or run ./course lab)")
    work = Path(workspace).expanduser().resolve() if workspace else default_workspace(root).resolve()
    config = work / ".jupyter"
    argv = [jupyter, "lab", f"--ServerApp.root_dir={work}",
            f"--MappingKernelManager.default_kernel_name={KERNEL_NAME}",
            f"--LabApp.user_settings_dir={config / 'lab' / 'user-settings'}",
            f"--LabApp.workspaces_dir={config / 'lab' / 'workspaces'}"]
    if port is not None:
        argv.append(f"--port={port}")
    if no_browser:
        argv.append("--no-browser")
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        argv.append("--allow-root")  # Jupyter refuses root otherwise (containers, CI, the rig PC)
    paths = [str(config), *filter(None, os.environ.get("JUPYTER_CONFIG_PATH", "").split(os.pathsep))]
    env = {**os.environ, "JUPYTER_CONFIG_PATH": os.pathsep.join(paths)}
    return argv, work, env


def _lab(args):
    from . import workspace

    argv, cwd, env = lab_command(port=args.port, no_browser=args.no_browser, workspace=args.workspace)
    if args.dry_run:
        print(f"cd {cwd} && JUPYTER_CONFIG_PATH={env['JUPYTER_CONFIG_PATH']} " + " ".join(argv))
        return 0
    if args.course and not (Path(args.course) / "lectures").is_dir():
        raise CLIError(f"--course {args.course}: no lectures/ folder there")
    try:
        report = workspace.sync(Path(args.course) if args.course else find_repo_root(), cwd)
    except (workspace.WorkspaceError, OSError) as exc:
        raise CLIError(f"cannot sync the workspace {cwd}: {exc}") from None
    workspace.lab_config(cwd)
    print(report.summary(), file=sys.stderr)
    if args.sync_only:
        return 0
    os.chdir(cwd)
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(argv[0], argv, env)
    except OSError as exc:
        raise CLIError(f"cannot run {argv[0]}: {exc.strerror}") from None
    return 0  # pragma: no cover (execve does not return)


# -- dispatch ----------------------------------------------------------------
def _run_module(name, argv):
    # "package.module" calls its main(argv); "package.module:function" calls that function.
    module_name, _, function = COMMAND_MODULES[name].partition(":")
    function = function or "main"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        providers, hint = OPTIONAL_COMMANDS.get(name, ((), ""))
        if (exc.name or "").partition(".")[0] in providers:
            print(hint, file=sys.stderr)
            return 2
        raise CLIError(f"'{PROG} {name}' is not available: cannot import {module_name} ({exc})") from None
    except ImportError as exc:
        raise CLIError(f"'{PROG} {name}' is not available: cannot import {module_name} ({exc})") from None
    entry = getattr(module, function, None)
    if not callable(entry):
        raise CLIError(f"'{PROG} {name}': {module_name} has no {function}(argv) function")
    code = entry(list(argv))
    return 0 if code is None else int(code)


def main(argv=None):
    """Run the ``butterfly-edu`` command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code: 0 on success, 1 for a user error (one line on
        stderr), 2 for an unknown command or bad arguments (with the help).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in COMMAND_MODULES:
            return _run_module(argv[0], argv[1:])
        parser = _build_parser()
        try:
            args = parser.parse_args(argv)
        except _UsageError as exc:
            if exc.parser is parser:
                parser.print_help(sys.stderr)
            else:
                exc.parser.print_usage(sys.stderr)
            print(f"{exc.parser.prog}: error: {exc}", file=sys.stderr)
            return 2
        except SystemExit as exc:  # --help and --version
            return exc.code if isinstance(exc.code, int) else 0
        if getattr(args, "handler", None) is None:
            parser.print_help(sys.stderr)
            return 2
        return args.handler(args)
    except CLIError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
