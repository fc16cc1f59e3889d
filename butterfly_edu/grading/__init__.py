"""Grading operations for the nbgrader course: ``butterfly-edu grade release|collect|autograde|feedback|export|report|verify``.

Modules, split by role as in nbgrader:

* :mod:`.cli` the commands (``main(argv) -> int``); :mod:`.api` the steps as functions;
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
>>> from butterfly_edu.grading import api
>>> api.Options().jobs == (os.cpu_count() or 1)  # one job per core by default
True
"""

__all__ = ['api', 'cli']
