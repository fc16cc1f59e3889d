"""The settings of the grading steps, in a module of their own.

``butterfly-edu grade --help`` shows these defaults, so they must be importable without
nbgrader, nbformat or the step modules (:mod:`butterfly_grading.autograde` and the others).

Examples
--------
>>> from butterfly_grading.options import Options
>>> Options(jobs=2).sandboxed
True
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

__all__ = ["Options", "DEFAULT_ZIP_REGEXP"]

#: Where an LMS download keeps the student's id and the file's name: ``<anything>/<student_id>/<file>``.
DEFAULT_ZIP_REGEXP = r".*?(?P<student_id>[^/\\]+)[/\\](?P<file_id>[^/\\]+\.(?:ipynb|py))$"


@dataclass
class Options:
    """Limits of one autograde run (per-cell and whole-notebook wall time, kernel memory and CPU).

    ``notebook_timeout`` bounds one student's whole nbgrader run (the worker's start-up
    included, when a new one is needed); ``reuse_processes=False`` starts a new nbgrader
    process per student instead of reusing ``jobs`` workers (slower, for comparison).
    ``sandboxed=False`` runs student code without the bubblewrap sandbox (as the grader's
    user, with every file it can read: only for machines without one; each result says so).
    ``reset_manual=True`` drops the manual grades, extra credit and comments given in formgrader;
    by default a re-run keeps them (see :func:`merge`).
    """

    jobs: int = field(default_factory=lambda: os.cpu_count() or 1)
    cell_timeout: int = 120
    notebook_timeout: int = 600
    memory_mb: int = 2000
    cpu_seconds: int = 0  # 0: the notebook timeout
    verify: bool = True
    progress: bool = True
    reuse_processes: bool = True
    sandboxed: bool = True
    processes: int = 256  # processes and threads of one sandbox
    file_mb: int = 64  # largest file a kernel may write
    reset_manual: bool = False  # drop formgrader's manual grades and comments (kept by default)
