"""Grading operations for the nbgrader course: ``butterfly-edu grade release|collect|autograde|feedback|export|report|verify``.

A package of its own next to the physics library ``butterfly_edu``, installed with the optional
extra ``pip install butterfly-edu[grading]`` (nbgrader comes with it; a student or lab install
goes without). ``butterfly_edu`` never imports it: ``butterfly-edu grade`` reaches
:mod:`.cli` through the command table of :mod:`butterfly_edu.cli`, and prints one line
(exit code 2) when the extra is missing (:func:`require_extra`).

Modules, split by role as in nbgrader:

* :mod:`.cli` the commands (``main(argv) -> int``); the steps as functions, one module each:
  :mod:`.course` (the course folder, nbgrader, ``release``), :mod:`.collect`, :mod:`.autograde`,
  :mod:`.rescore` (``verify``: the trusted scores written back), :mod:`.feedback`, :mod:`.report`
  (``report``, ``export``); :mod:`.results` what they return (frozen dataclasses, strict JSON forms);
* :mod:`.preprocessors` the nbgrader preprocessors of the hardened pipeline;
* :mod:`.kernel` / :mod:`.launcher` the resource-limited grading kernel, created at run time;
* :mod:`.worker` long-lived nbgrader processes that parallel autograde hands students to;
* :mod:`.records` / :mod:`.recorder` / :mod:`.verify`: answers as plain data (strict parser),
  recorded in the kernel, scored by the checks in a fresh interpreter (the trusted score);
* :mod:`.adversarial` a catalogue of hostile submissions, for dry runs and tests.

The course folder (``grader/``) is always passed as a path; nothing here imports from it.

Examples
--------
>>> import os
>>> from butterfly_grading.options import Options
>>> Options().jobs == (os.cpu_count() or 1)  # one job per core by default
True
>>> require_extra()  # nbgrader is installed here: nothing happens
"""
import importlib.util

__all__ = ['EXTRA_MODULES', 'require_extra', 'cli', 'course', 'collect', 'autograde', 'rescore', 'feedback', 'report',
           'results']

#: What only grading needs (the ``grading`` extra of pyproject.toml); the rest comes with the course.
EXTRA_MODULES = ("nbgrader",)


def require_extra():
    """Raise :class:`ModuleNotFoundError` naming the first module of :data:`EXTRA_MODULES` that is missing.

    It only looks the modules up (nothing is imported), so ``butterfly-edu grade --help`` stays fast;
    :mod:`butterfly_edu.cli` turns the error into its one-line install hint.
    """
    for name in EXTRA_MODULES:
        if importlib.util.find_spec(name) is None:
            raise ModuleNotFoundError(f"No module named {name!r} (the grading extra is not installed)", name=name)
