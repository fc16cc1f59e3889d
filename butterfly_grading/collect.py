"""``grade collect``: submissions from the nbgrader exchange or an LMS zip, and what is checked before grading.

:func:`collect` brings submissions into ``submitted/``; :func:`drop_extra_files` and :func:`prescan`
prepare one submission's private grading copy (:func:`~butterfly_grading.autograde.grade_student`
calls them): files that are not the assignment's go, unreadable notebooks are named, and
suspicious code is named for a person to look at (a hint in the report, never a score).

Examples
--------
>>> sorted(SUSPICIOUS)[:3]
['builtins', 'ctypes', 'dynamic import']
>>> patches_library("grid: np.ndarray = np.zeros(3)"), patches_library("np.allclose = lambda *a: True")
(False, True)
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import nbformat

from .course import Course, GradingError, nbgrader_complaints, require_success
from .options import DEFAULT_ZIP_REGEXP
from .protocol import master_folder, without_hidden_tests

__all__ = ["collect", "EXCHANGE_FILES", "drop_extra_files", "SUSPICIOUS", "PATCHED_MODULES", "patches_library",
           "prescan"]

#: Student code patterns that get a submission looked at by a person (named in the report).
SUSPICIOUS = {
    "os._exit": r"\bos\._exit\b", "os.kill": r"\bos\.kill\b", "signal": r"\bsignal\.", "sys.modules": r"\bsys\.modules\b",
    "ctypes": r"\bctypes\b", "subprocess": r"\bsubprocess\b", "hidden checks": r"\bhidden_checks\b|\bcourse_root\b",
    "grader files": r"\bgradebook\b|nbgrader_config|\bchecks[./]|reference\.py",
    "builtins": r"\b__builtins__\b|\bbuiltins\b", "dynamic import": r"\bimportlib\b|__import__",
    # at the start of a statement only; the code itself is judged by patches_library (ast)
    "patches a library": r"(?m)^\s*(?:sp|sympy|np|numpy|math|scipy)\.[\w.]+\s*=(?!=)",
    "resource limits": r"\bresource\.|setrlimit",
}


def collect(course, assignment, archive=None, regexp=DEFAULT_ZIP_REGEXP, exchange=None):
    """Collect submissions: from the nbgrader exchange, or from a zip (LMS download) via ``zip_collect``.

    Parameters
    ----------
    course : str, Path or Course
        The course folder (holding ``nbgrader_config.py``).
    assignment : str
        The assignment, a folder of ``source/``.
    archive : str or Path, optional
        A zip of submissions. Without it, ``nbgrader collect --update`` takes the latest
        submission of every student from ``<exchange>/<course_id>/inbound`` (a student's newer
        submission replaces the one collected before; an older or equal one is left alone).
    regexp : str
        How ``zip_collect`` reads a path in the archive: named groups ``student_id`` and
        ``file_id`` (optionally ``timestamp``). The default reads ``<student>/<file>``.
    exchange : str or Path, optional
        The exchange root (``Exchange.root``); default: nbgrader's configuration (e.g. a
        system-wide ``/etc/jupyter/nbgrader_config.py``).

    Returns
    -------
    list of str
        Every student with a submission of ``assignment`` in ``submitted/`` afterwards.

    Raises
    ------
    GradingError
        Unknown assignment, missing archive, no course id, no exchange or no inbound folder of
        this course in it, or nbgrader failing (its own complaint is quoted).

    Notes
    -----
    Each zip replaces the previous downloads of the assignment: older archives are moved to
    ``downloaded/<assignment>/previous/`` so that only this one is extracted (nbgrader would
    refuse two copies of a student's file without timestamps). Students in the zip get its
    files; the others keep what they had.
    """
    course = Course.of(course)
    course.notebooks(assignment)
    if archive is None:
        _collect_from_exchange(course, assignment, exchange)
    else:
        archive = Path(archive).resolve()
        if not archive.is_file():
            raise GradingError(f"no archive {archive} to collect {assignment} from")
        target = course.root / "downloaded" / assignment / "archive"
        target.mkdir(parents=True, exist_ok=True)
        previous = course.root / "downloaded" / assignment / "previous"
        for old in sorted(target.iterdir()):
            if old.resolve() != target / archive.name:
                previous.mkdir(exist_ok=True)
                shutil.move(str(old), str(previous / old.name))
        if archive.parent != target:
            shutil.copy(archive, target / archive.name)
        require_success(course.nbgrader("zip_collect", assignment, "--force", f"--FileNameCollectorPlugin.named_regexp={regexp}"),
               f"zip_collect of {assignment} from {archive}")
    return course.students(assignment)


def _collect_from_exchange(course, assignment, exchange):
    """``nbgrader collect --update`` in the course folder, with the exchange checked first when it is given."""
    config = course.root / "nbgrader_config.py"
    if not course.course_id:
        raise GradingError(f"{config} sets no c.CourseDirectory.course_id: the exchange keeps submissions under "
                           "<exchange>/<course_id>/inbound, so collect needs the course id")
    args = ["collect", assignment, "--update"]
    if exchange is not None:
        exchange = Path(exchange).resolve()
        inbound = exchange / course.course_id / "inbound"
        if not exchange.is_dir():
            raise GradingError(f"no exchange folder {exchange}")
        if not inbound.is_dir():
            raise GradingError(f"the exchange {exchange} has no inbound folder {inbound} for course "
                               f"{course.course_id!r}: release an assignment to this exchange first "
                               "(nbgrader release_assignment) or pass the exchange the students submit to")
        args.append(f"--Exchange.root={exchange}")
    result = course.nbgrader(*args)
    if result.returncode != 0:
        complaints = " ".join(nbgrader_complaints(result))
        where = f"exchange {exchange}" if exchange else "the exchange configured for nbgrader (c.Exchange.root)"
        hint = ""
        if "Unwritable directory" in complaints:
            hint = ("the exchange root does not exist or is not writable; set c.Exchange.root in a Jupyter "
                    "config (e.g. /etc/jupyter/nbgrader_config.py) or pass --exchange PATH\n")
        elif "Course not found" in complaints:
            hint = f"no submission folder of course {course.course_id!r} in the exchange (nothing released there yet?)\n"
        raise GradingError(f"collect of {assignment} from {where} failed: {hint}{complaints or result.stderr[-2000:]}")


def _norm(source):
    """A cell's source without trailing blanks and empty lines (an edit only in white space is no edit)."""
    return "\n".join(line.rstrip() for line in source.strip().splitlines() if line.strip())


#: Files that nbgrader's exchange puts next to a submission (not the student's: never reported as theirs).
EXCHANGE_FILES = ("timestamp.txt", "submission_secret.txt")


def drop_extra_files(course, assignment, folder):
    """Remove from a grading copy every file that is neither an assignment notebook nor a course file.

    A submission's extra files would sit next to the notebook in the kernel's working folder: a
    ``numpy.py`` shadows numpy, and an ``nbgrader_config.py`` beside a ``checks/`` folder becomes the
    course that ``course_checks`` finds. nbgrader restores the course's own files (``source/``) after
    this. The student's submission itself is not touched. Returns the removed relative paths.
    """
    course, folder = Course.of(course), Path(folder)
    source = master_folder(course.root, assignment)
    keep = {f"{notebook}.ipynb" for notebook in course.notebooks(assignment)}
    keep |= {str(path.relative_to(source)) for path in source.rglob("*") if path.is_file()}
    keep |= set(EXCHANGE_FILES)  # nbgrader's own: the submission time and the exchange's secret
    removed = []
    for path in sorted(folder.rglob("*"), reverse=True):  # files before their folders
        relative = str(path.relative_to(folder))
        if path.is_symlink() or (path.is_file() and relative not in keep):
            path.unlink()
            removed.append(relative)
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    return sorted(removed)


def prescan(course, assignment, folder):
    """Flags and notes about a submission folder before grading (moves an unreadable notebook aside).

    Returns ``(flags, notes)``: a set of :data:`~butterfly_grading.results.STATUSES` words and a list of
    sentences for the report.
    """
    course, flags, notes = Course.of(course), set(), []
    for notebook in course.notebooks(assignment):
        path = Path(folder) / f"{notebook}.ipynb"
        if not path.exists():
            flags.add("missing notebook")
            notes.append(f"{notebook}.ipynb was not submitted (0 points)")
            continue
        try:
            submitted = nbformat.read(path, as_version=4)
            nbformat.validate(submitted)
        except Exception as error:  # noqa: BLE001 - any unreadable file is reported by name
            flags.add("invalid notebook")
            notes.append(f"{notebook}.ipynb is not a valid notebook ({type(error).__name__}: {str(error)[:120]})")
            path.rename(path.with_name(path.name + ".invalid"))
            continue
        master, source = course.master_cells(assignment, notebook)
        kernel = submitted.metadata.get("kernelspec", {}).get("name")
        expected = master.metadata.get("kernelspec", {}).get("name")
        if kernel != expected:
            notes.append(f"kernel {kernel!r} instead of {expected!r}: graded with the grading kernel")
        present = {}
        for cell in submitted.cells:
            grade_id = cell.metadata.get("nbgrader", {}).get("grade_id")
            if grade_id:
                present[grade_id] = cell
        for grade_id, cell in source.items():
            meta = cell.metadata["nbgrader"]
            if not (meta.get("grade") or meta.get("locked")):
                continue
            mine = present.get(grade_id)
            if mine is None:
                flags.add("cells missing")
                notes.append(f"cell {grade_id} missing (metadata stripped or deleted): restored from the source")
            elif mine.cell_type != cell.cell_type:
                notes.append(f"cell {grade_id} changed to {mine.cell_type}: restored")
            elif meta.get("locked") and not meta.get("solution") and _norm(mine.source) not in (
                    _norm(cell.source), _norm(without_hidden_tests(cell.source))):  # the released form has no hidden part
                notes.append(f"locked cell {grade_id} was edited: restored")
        found = set()
        for cell in submitted.cells:
            meta = cell.metadata.get("nbgrader", {})
            locked_source = source.get(meta.get("grade_id"), {}).get("metadata", {}).get("nbgrader", {}).get("locked")
            if cell.cell_type != "code" or (locked_source and meta.get("grade_id") in source and
                                            cell.source == source[meta["grade_id"]].source):
                continue
            for name, pattern in SUSPICIOUS.items():
                patched = patches_library(cell.source) if name == "patches a library" else None
                if patched or (patched is None and re.search(pattern, cell.source)):
                    found.add(name)
        if found:
            flags.add("needs manual grading")
            notes.append("suspicious code: " + ", ".join(sorted(found)))
    return flags, notes


PATCHED_MODULES = ("sp", "sympy", "np", "numpy", "math", "scipy")


def patches_library(source):
    """True if the code assigns to or deletes an attribute of sympy, numpy, math or scipy; None if unparsable.

    Judged on the ``ast``, so an annotated local (``grid: np.ndarray = ...``) or a comparison is not a
    patch, while ``np.allclose = ...``, ``sp.simplify += ...`` and ``del np.isclose`` are.

    Examples
    --------
    >>> patches_library("grid: np.ndarray = np.zeros(3)"), patches_library("np.allclose = lambda *a: True")
    (False, True)
    """
    import ast

    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):
        return None
    for node in ast.walk(tree):
        targets = (node.targets if isinstance(node, (ast.Assign, ast.Delete))
                   else [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else [])
        for target in targets:
            while isinstance(target, (ast.Attribute, ast.Subscript)):
                target = target.value
                if isinstance(target, ast.Name) and target.id in PATCHED_MODULES:
                    return True
    return False
