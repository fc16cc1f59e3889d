"""The student workspace: one folder where the lectures and the exercises open together.

The course's tracked files (``lectures/``, ``exercises/``) are never opened by a student's
JupyterLab. ``butterfly-edu lab`` (``./course lab``) first *syncs* them into the workspace
(``workspace/`` in the checkout, ignored by git, or ``--workspace DIR``), then serves the
workspace. Autosave, outputs and edits land only there, so ``git pull`` of new course material
never conflicts with a student's work, and the next sync brings the new material in without
losing an edit. The merge rules are nbgitpuller's (the tool a JupyterHub uses for the same job):

1. a file the student has not changed is updated to the course's new version;
2. a file only the student changed is left as it is;
3. a file both changed is merged; where the two changes overlap, the student's side wins
   (``git merge -Xours``). Text sources (``.md``, ``.py``) are merged line by line with
   ``git merge-file --ours``; a notebook (``.ipynb``, JSON) is never merged as text: the student's
   file is kept and the course's new version is put beside it as ``NAME.course-<time>.ipynb``;
4. a course file the student deleted is restored;
5. a student's own file that has the name of a new course file is renamed to
   ``NAME_<time>.EXT`` (kept), and the course's file takes the name;
6. a course file deleted upstream is deleted in the workspace only if the student never changed it.

What "the course version the student started from" was is kept in ``.course-base/`` inside the
workspace (a copy of each course file as last synced): that is the merge base of rule 3.

Examples
--------
>>> import pathlib, tempfile
>>> course = pathlib.Path(tempfile.mkdtemp()); work = course / "workspace"
>>> (course / "lectures").mkdir(); _ = (course / "lectures" / "01_a.md").write_text("one\\n")
>>> [a.kind for a in sync(course, work).actions]
['added']
>>> _ = (work / "lectures" / "01_a.md").write_text("one\\nmy note\\n")     # the student's edit
>>> _ = (course / "lectures" / "01_a.md").write_text("zero\\none\\n")      # a course update
>>> [a.kind for a in sync(course, work).actions]
['merged']
>>> print((work / "lectures" / "01_a.md").read_text(), end="")
zero
one
my note
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

__all__ = ["COURSE_FOLDERS", "SyncAction", "SyncReport", "WorkspaceError", "course_files", "sync", "lab_config",
           "STUDENT_DISABLED_EXTENSIONS"]

#: The course folders copied into the workspace, under the same names.
COURSE_FOLDERS = ("lectures", "exercises")
#: Files merged line by line when both sides changed them.
TEXT_SUFFIXES = {".md", ".py", ".txt", ".toml", ".cfg", ".json5"}
#: Never copied: caches, editor droppings and notebooks generated from the .md sources.
_SKIP_NAMES = {"__pycache__", ".ipynb_checkpoints", ".pytest_cache", ".ruff_cache"}
#: Instructors' build tools and lint settings beside the lectures: not course material for a student.
INSTRUCTOR_FILES = {"lectures/build_site.py", "lectures/export_slides.py", "lectures/ruff.toml"}
_BASE = ".course-base"
_MAX_FILE = 50 * 2**20  # bytes: a course file larger than this is a mistake, not material

#: JupyterLab plugins a student never needs (instructor tools, and the exchange panels that only
#: greet a student with "Error fetching courses!" when there is no nbgrader exchange).
STUDENT_DISABLED_EXTENSIONS = (
    "@jupyter/nbgrader:formgrader",
    "@jupyter/nbgrader:create-assignment",
    "@jupyter/nbgrader:course-list",
    "@jupyter/nbgrader:assignment-list",
)
#: The matching server extensions; validation (the notebook's Validate button) stays.
_STUDENT_DISABLED_SERVER = (
    "nbgrader.server_extensions.formgrader",
    "nbgrader.server_extensions.assignment_list",
    "nbgrader.server_extensions.course_list",
)


class WorkspaceError(Exception):
    """A workspace that cannot be synced (the message names what and where)."""


@dataclass(frozen=True)
class SyncAction:
    """One thing a sync did to one file.

    ``kind`` is one of ``added``, ``updated``, ``merged``, ``kept`` (the student's edit, course
    unchanged), ``kept-conflict`` (both changed a notebook: the course's version put beside it),
    ``restored``, ``renamed`` (a student's file moved out of the way), ``removed``,
    ``kept-deleted-upstream``.
    """

    kind: str
    path: str
    detail: str = ""


@dataclass
class SyncReport:
    """What :func:`sync` did; ``unchanged`` counts the files it left alone."""

    workspace: Path
    actions: list = field(default_factory=list)
    unchanged: int = 0

    def summary(self):
        """One line per action, for the terminal."""
        lines = [f"{a.kind:>22}  {a.path}" + (f"  ({a.detail})" if a.detail else "") for a in self.actions]
        lines.append(f"workspace {self.workspace}: {len(self.actions)} changed, {self.unchanged} unchanged")
        return "\n".join(lines)


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def course_files(course_root):
    """The course files the workspace holds, as paths relative to ``course_root``.

    Regular files only (no symbolic links), under :data:`COURSE_FOLDERS`, without caches,
    without the ``.ipynb`` next to a lecture's ``.md`` source (a generated copy) and without
    the instructors' tools (:data:`INSTRUCTOR_FILES`).

    Parameters
    ----------
    course_root : path-like

    Returns
    -------
    list of str
        POSIX relative paths, sorted.
    """
    root = Path(course_root)
    found = []
    for folder in COURSE_FOLDERS:
        base = root / folder
        if not base.is_dir():
            continue
        for dirpath, dirnames, filenames in os.walk(base):
            dirnames[:] = sorted(d for d in dirnames if d not in _SKIP_NAMES and not d.startswith("."))
            for name in filenames:
                path = Path(dirpath) / name
                if name.startswith(".") or path.is_symlink() or not path.is_file():
                    continue
                if folder == "lectures" and path.suffix == ".ipynb" and path.with_suffix(".md").exists():
                    continue
                if path.relative_to(root).as_posix() in INSTRUCTOR_FILES:
                    continue
                if path.stat().st_size > _MAX_FILE:
                    raise WorkspaceError(f"{path}: {path.stat().st_size} bytes is too large for a course file")
                found.append(path.relative_to(root).as_posix())
    return sorted(found)


def _copy(source, target):
    """Copy atomically (a temporary file in the target folder, then rename)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".sync-")
    os.close(fd)
    try:
        shutil.copyfile(source, tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write(target, data):
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".sync-")
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
    os.replace(tmp, target)


def _stamp():
    return datetime.now(timezone.utc).strftime("%Y%m%d%H%M%S")


def _merge_text(ours, base, theirs):
    """Three-way merge, the student's side winning overlaps (``git merge-file --ours``)."""
    git = shutil.which("git")
    if git is None:
        return None
    result = subprocess.run([git, "merge-file", "-p", "--ours", str(ours), str(base), str(theirs)],
                            capture_output=True, timeout=60)
    if result.returncode < 0 or result.returncode > 127:
        return None
    return result.stdout


def _sync_one(rel, course, work, base, report):
    source, target, pristine = course / rel, work / rel, base / rel
    new = _digest(source)
    if not target.exists() and not target.is_symlink():
        kind = "restored" if pristine.exists() else "added"
        _copy(source, target)
        _copy(source, pristine)
        report.actions.append(SyncAction(kind, rel))
        return
    if target.is_symlink() or not target.is_file():
        raise WorkspaceError(f"{target}: not a regular file; move it away and sync again")
    current = _digest(target)
    if not pristine.exists():  # the student's own file under a course file's name (rule 5)
        if current == new:
            _copy(source, pristine)
            report.unchanged += 1
            return
        moved = target.with_name(f"{target.stem}_{_stamp()}{target.suffix}")
        os.replace(target, moved)
        _copy(source, target)
        _copy(source, pristine)
        report.actions.append(SyncAction("renamed", rel, f"yours is now {moved.name}"))
        return
    old = _digest(pristine)
    if current == old:  # rule 1
        if new != old:
            _copy(source, target)
            _copy(source, pristine)
            report.actions.append(SyncAction("updated", rel))
        else:
            report.unchanged += 1
        return
    if new == old:  # rule 2
        report.actions.append(SyncAction("kept", rel, "your edits; the course did not change it"))
        return
    if current == new:  # both made the same change
        _copy(source, pristine)
        report.unchanged += 1
        return
    merged = _merge_text(target, pristine, source) if source.suffix in TEXT_SUFFIXES else None  # rule 3
    if merged is not None:
        _write(target, merged)
        _copy(source, pristine)
        report.actions.append(SyncAction("merged", rel, "your edits kept, the course's changes added"))
        return
    beside = target.with_name(f"{target.stem}.course-{_stamp()}{target.suffix}")
    _copy(source, beside)
    _copy(source, pristine)
    report.actions.append(SyncAction("kept-conflict", rel, f"yours kept; the course's new version is {beside.name}"))


def sync(course_root, workspace):
    """Bring the course's files into the workspace without losing a student's edit.

    Parameters
    ----------
    course_root : path-like
        The folder holding ``lectures/`` and ``exercises/`` (the repository checkout).
    workspace : path-like
        The student's folder; made if missing. It must not be inside a course folder.

    Returns
    -------
    SyncReport

    Raises
    ------
    WorkspaceError
        If the workspace is a course folder or inside one, or a workspace path that a course file
        needs is not a regular file.
    """
    course = Path(course_root).resolve()
    work = Path(workspace).resolve()
    for folder in COURSE_FOLDERS:
        inside = course / folder
        if work == inside or inside in work.parents:
            raise WorkspaceError(f"workspace {work} is inside the course folder {inside}: choose another folder")
    if work == course:
        raise WorkspaceError(f"workspace {work} is the course checkout itself: choose another folder")
    if work.exists() and not work.is_dir():
        raise WorkspaceError(f"workspace {work} exists and is not a folder")
    work.mkdir(parents=True, exist_ok=True)
    base = work / _BASE
    report = SyncReport(work)
    wanted = course_files(course)
    for rel in wanted:
        _sync_one(rel, course, work, base, report)
    # rule 6: course files deleted upstream
    wanted_set = set(wanted)
    if base.is_dir():
        for pristine in sorted(p for p in base.rglob("*") if p.is_file()):
            rel = pristine.relative_to(base).as_posix()
            if rel in wanted_set:
                continue
            target = work / rel
            if target.is_file() and not target.is_symlink() and _digest(target) == _digest(pristine):
                target.unlink()
                report.actions.append(SyncAction("removed", rel, "deleted from the course"))
            elif target.exists():
                report.actions.append(SyncAction("kept-deleted-upstream", rel, "your edits; the course deleted it"))
            pristine.unlink()
    return report


def lab_config(workspace):
    """Write the student lab's Jupyter configuration into ``workspace/.jupyter`` and return its paths.

    - ``labconfig/page_config.json``: the instructor plugins and exchange panels disabled
      (:data:`STUDENT_DISABLED_EXTENSIONS`);
    - ``jupyter_server_config.json``: the matching nbgrader server extensions off;
    - user settings (made once, then the student's): ``.md`` files open as notebooks (jupytext).

    Parameters
    ----------
    workspace : path-like

    Returns
    -------
    dict
        ``config_dir`` (for ``JUPYTER_CONFIG_PATH``), ``settings_dir`` and ``workspaces_dir``.
    """
    config = Path(workspace) / ".jupyter"
    (config / "labconfig").mkdir(parents=True, exist_ok=True)
    page = {"disabledExtensions": {name: True for name in STUDENT_DISABLED_EXTENSIONS}}
    (config / "labconfig" / "page_config.json").write_text(json.dumps(page, indent=2) + "\n", encoding="utf-8")
    server = {"ServerApp": {"jpserver_extensions": {name: False for name in _STUDENT_DISABLED_SERVER}}}
    (config / "jupyter_server_config.json").write_text(json.dumps(server, indent=2) + "\n", encoding="utf-8")
    settings = config / "lab" / "user-settings"
    viewers = settings / "@jupyterlab" / "docmanager-extension" / "plugin.jupyterlab-settings"
    if not viewers.exists():
        viewers.parent.mkdir(parents=True, exist_ok=True)
        viewers.write_text(json.dumps({"defaultViewers": {"markdown": "Jupytext Notebook", "myst": "Jupytext Notebook"}},
                                      indent=2) + "\n", encoding="utf-8")
    return {"config_dir": config, "settings_dir": settings, "workspaces_dir": config / "lab" / "workspaces"}
