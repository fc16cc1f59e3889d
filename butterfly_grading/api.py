"""The four grading steps of a course, as functions (the ``butterfly-edu grade`` commands call these).

A *course* is a folder holding ``nbgrader_config.py`` (``grader/`` in this
repository); it is passed as a path, nothing here imports it. The state this
module adds to nbgrader's lives in ``<course>/grading/``: ``status/<assignment>/<student>.json``
(what happened to each submission) and ``records/...`` (the answers the hidden tests saw).

Parallel autograde: nbgrader grades serially and its SQLite gradebook does not
take concurrent writers. So each student is autograded by its own
``nbgrader autograde --student`` run in its own temporary course copy (with its own
gradebook holding only the assignments, no student), at most ``jobs`` at a time.
The runs happen in ``jobs`` long-lived nbgrader processes (:mod:`.worker`; starting
nbgrader costs about 2 s of CPU, as much as half a notebook), or, with
``Options(reuse_processes=False)``, in one new process per student. The kernel only
records the answers as plain data; afterwards ``jobs`` fresh interpreters compute the
trusted scores from those records (:mod:`.verify`: nbgrader's in-kernel result is a
preview), and the results are merged into the course's gradebook by this process alone, through nbgrader's
:class:`~nbgrader.api.Gradebook` (the old submission is removed first, so a re-run
cannot duplicate a grade).

Examples
--------
>>> from butterfly_grading.api import status_of
>>> status_of({"timed out", "tampered"}), status_of(set())
('timed out', 'graded')
"""
from __future__ import annotations

import concurrent.futures
import csv
import hashlib
import html as html_module
import json
import os
import queue
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import nbformat

from . import protocol, sandbox
from .options import DEFAULT_ZIP_REGEXP, Options
from .kernel import KERNEL_NAME, client_arguments, grading_environment, install_grading_kernel
from .protocol import HIDDEN_BEGIN, HIDDEN_END, is_course, master_folder, records_path, state_folder, without_hidden_tests
from .verify import NO_RECORD
from .worker import ChannelError, Worker

# nbgrader's Gradebook.add_submission builds the submission through relationship backrefs, which
# SQLAlchemy 2 reports on every new submission although nbgrader then adds it itself: noise, not a fault
warnings.filterwarnings("ignore", message=r"Object of type <\w+> not in session, add operation along")

__all__ = ['Options', 'GradingError', 'Course', 'release', 'collect', 'prescan', 'drop_extra_files', 'verify_batch', 'compare', 'submission_digest', 'grade_student', 'status_of', 'autograde', 'merge', 'verify', 'hidden_lines', 'notebook_lines', 'html_text', 'FeedbackResult', 'feedback', 'rows', 'export', 'format_report', 'STATUSES', 'SUSPICIOUS', 'STATE_DIRS', 'DEFAULT_ZIP_REGEXP']

#: Statuses, most serious first; a submission's status is the first that applies.
STATUSES = ("missing notebook", "invalid notebook", "kernel died", "timed out", "tampered", "cells missing",
            "needs manual grading", "error", "graded")

#: Student code patterns that get a submission looked at by a person (named in the report).
SUSPICIOUS = {
    "os._exit": r"\bos\._exit\b", "os.kill": r"\bos\.kill\b", "signal": r"\bsignal\.", "sys.modules": r"\bsys\.modules\b",
    "ctypes": r"\bctypes\b", "subprocess": r"\bsubprocess\b", "hidden checks": r"\bhidden_checks\b|\bcourse_root\b",
    "grader files": r"\bgradebook\b|nbgrader_config|\bchecks[./]|reference\.py",
    "builtins": r"\b__builtins__\b|\bbuiltins\b", "dynamic import": r"\bimportlib\b|__import__",
    # at the start of a statement only; the code itself is judged by _patches_library (ast)
    "patches a library": r"(?m)^\s*(?:sp|sympy|np|numpy|math|scipy)\.[\w.]+\s*=(?!=)",
    "resource limits": r"\bresource\.|setrlimit",
}
STATE_DIRS = ("submitted", "autograded", "feedback", "downloaded", "release", "grading", "exchange")


class GradingError(RuntimeError):
    """A step that cannot run (bad course, unknown assignment, nbgrader failing for the whole course)."""


# -- the course ---------------------------------------------------------------------
class Course:
    """An nbgrader course folder: its config, gradebook and the folders of each step."""
    def __init__(self, root):
        self.root = Path(root).resolve()
        if not is_course(self.root):
            raise GradingError(f"{self.root} is no course folder (it needs nbgrader_config.py and checks/)")
        from traitlets.config.loader import PyFileConfigLoader

        config = PyFileConfigLoader("nbgrader_config.py", path=str(self.root)).load_config()
        self.course_id = config.CourseDirectory.get("course_id", "") or ""
        self.db_url = config.CourseDirectory.get("db_url", "") or f"sqlite:///{self.root / 'gradebook.db'}"

    def folder(self, name):
        return self.root / name

    def assignments(self):
        return protocol.assignments(self.root)

    def notebooks(self, assignment):
        folder = master_folder(self.root, assignment)
        if not folder.is_dir():
            raise GradingError(f"unknown assignment {assignment!r} (no source/{assignment}/)")
        return sorted(p.stem for p in folder.glob("*.ipynb"))

    def students(self, assignment):
        folder = self.root / "submitted"
        return sorted(p.name for p in folder.iterdir() if (p / assignment).is_dir()) if folder.is_dir() else []

    def gradebook(self):
        from nbgrader.api import Gradebook

        return Gradebook(self.db_url, course_id=self.course_id)

    def status_path(self, assignment, student):
        return state_folder(self.root) / "status" / assignment / f"{student}.json"

    def nbgrader(self, *args, env=None, timeout=None, cwd=None):
        result = subprocess.run([sys.executable, "-m", "nbgrader", *args], cwd=cwd or self.root, capture_output=True,
                                text=True, env=env or grading_environment(), timeout=timeout)
        return result


def _nbgrader_complaints(result):
    """The CRITICAL and ERROR lines of an nbgrader run (what nbgrader itself says went wrong)."""
    lines = (result.stdout + "\n" + result.stderr).splitlines()
    return [line.strip() for line in lines if "| CRITICAL]" in line or ("| ERROR]" in line and " failed" not in line)]


def _check(result, what):
    if result.returncode != 0:
        complaints = _nbgrader_complaints(result)
        summary = ("\n".join(complaints[-5:]) + "\n") if complaints else ""
        raise GradingError(f"{what} failed (nbgrader exit code {result.returncode}):\n{summary}"
                           f"{result.stdout[-2000:]}\n{result.stderr[-4000:]}")
    return result


# -- release and collect ---------------------------------------------------------------
def release(course, assignments=None):
    """``nbgrader generate_assignment`` for each assignment (default: all of ``source/``)."""
    course = Course(course) if not isinstance(course, Course) else course
    done = []
    for assignment in assignments or course.assignments():
        course.notebooks(assignment)
        _check(course.nbgrader("generate_assignment", assignment, "--force"), f"release of {assignment}")
        done.append(assignment)
    return done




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
    course = Course(course) if not isinstance(course, Course) else course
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
        _check(course.nbgrader("zip_collect", assignment, "--force", f"--FileNameCollectorPlugin.named_regexp={regexp}"),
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
        complaints = " ".join(_nbgrader_complaints(result))
        where = f"exchange {exchange}" if exchange else "the exchange configured for nbgrader (c.Exchange.root)"
        hint = ""
        if "Unwritable directory" in complaints:
            hint = ("the exchange root does not exist or is not writable; set c.Exchange.root in a Jupyter "
                    "config (e.g. /etc/jupyter/nbgrader_config.py) or pass --exchange PATH\n")
        elif "Course not found" in complaints:
            hint = f"no submission folder of course {course.course_id!r} in the exchange (nothing released there yet?)\n"
        raise GradingError(f"collect of {assignment} from {where} failed: {hint}{complaints or result.stderr[-2000:]}")


# -- autograde --------------------------------------------------------------------------
def _source_cells(course, assignment, notebook):
    master = nbformat.read(master_folder(course.root, assignment) / f"{notebook}.ipynb", as_version=4)
    return master, {c.metadata["nbgrader"]["grade_id"]: c for c in master.cells
                    if c.metadata.get("nbgrader", {}).get("grade_id")}


_strip_hidden = without_hidden_tests


def _norm(source):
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
    folder = Path(folder)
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
    """Flags and notes about a submission folder before grading (moves an unreadable notebook aside)."""
    flags, notes = set(), []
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
        master, source = _source_cells(course, assignment, notebook)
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
                    _norm(cell.source), _norm(_strip_hidden(cell.source))):  # the released form has no hidden part
                notes.append(f"locked cell {grade_id} was edited: restored")
        found = set()
        for cell in submitted.cells:
            meta = cell.metadata.get("nbgrader", {})
            locked_source = source.get(meta.get("grade_id"), {}).get("metadata", {}).get("nbgrader", {}).get("locked")
            if cell.cell_type != "code" or (locked_source and meta.get("grade_id") in source and
                                            cell.source == source[meta["grade_id"]].source):
                continue
            for name, pattern in SUSPICIOUS.items():
                patched = _patches_library(cell.source) if name == "patches a library" else None
                if patched or (patched is None and re.search(pattern, cell.source)):
                    found.add(name)
        if found:
            flags.add("needs manual grading")
            notes.append("suspicious code: " + ", ".join(sorted(found)))
    return flags, notes


PATCHED_MODULES = ("sp", "sympy", "np", "numpy", "math", "scipy")


def _patches_library(source):
    """True if the code assigns to or deletes an attribute of sympy, numpy, math or scipy; None if unparsable.

    Judged on the ``ast``, so an annotated local (``grid: np.ndarray = ...``) or a comparison is not a
    patch, while ``np.allclose = ...``, ``sp.simplify += ...`` and ``del np.isclose`` are.

    Examples
    --------
    >>> _patches_library("grid: np.ndarray = np.zeros(3)"), _patches_library("np.allclose = lambda *a: True")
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


def _kill_tree(process):
    import psutil

    try:
        parent = psutil.Process(process.pid)
        victims = parent.children(recursive=True) + [parent]
    except psutil.NoSuchProcess:
        return
    for victim in victims:
        try:
            victim.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    process.wait()


def _die_with_parent():
    """A ``preexec_fn``: the child gets SIGKILL when the thread that started it ends (a killed autograde too).

    The thread waits for the child (:func:`_run_limited`), so it ends only with the process. libc's
    ``prctl`` is looked up here, in the parent: the child of a threaded process must not import.
    """
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    pr_set_pdeathsig, sigkill = 1, int(signal.SIGKILL)
    return lambda: prctl(pr_set_pdeathsig, sigkill)


def _run_limited(command, cwd, env, timeout):
    """Run ``command``; on ``timeout`` seconds kill it and all its children. Returns (rc, out, err, timed_out)."""
    process = subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True, preexec_fn=_die_with_parent())
    try:
        out, err = process.communicate(timeout=timeout)
        return process.returncode, out, err, False
    except subprocess.TimeoutExpired:
        _kill_tree(process)
        out, err = process.communicate()
        return -9, out or "", err or "", True


def _scores(db_url, course_id, assignment, student):
    """``{(notebook, grade_id): {...}}`` of one submission in a gradebook, or {} if there is none."""
    from nbgrader.api import Gradebook, MissingEntry

    with Gradebook(db_url, course_id=course_id) as gb:
        try:
            submission = gb.find_submission(assignment, student)
        except MissingEntry:
            return {}, None
        scores = {}
        for notebook in submission.notebooks:
            for grade in notebook.grades:
                scores[(notebook.name, grade.name)] = dict(
                    auto_score=grade.auto_score, manual_score=grade.manual_score, extra_credit=grade.extra_credit,
                    needs_manual_grade=grade.needs_manual_grade, max_score=grade.max_score)
        return scores, submission.timestamp


def _analyse_outputs(path):
    """Flags and notes from an autograded notebook's outputs."""
    flags, notes = set(), []
    notebook = nbformat.read(path, as_version=4)
    for index, cell in enumerate(notebook.cells):
        name = cell.metadata.get("nbgrader", {}).get("grade_id", f"cell {index}")
        for output in cell.get("outputs", []):
            if output.get("output_type") == "error":
                ename = output.get("ename", "")
                if ename in ("CellTimeoutError", "KeyboardInterrupt", "TimeoutError"):
                    flags.add("timed out")
                    notes.append(f"{name}: stopped after the per-cell time limit")
                elif ename == "MemoryError":
                    notes.append(f"{name}: memory limit reached (MemoryError)")
                elif ename == "DeadKernelError":
                    flags.add("kernel died")
            elif output.get("output_type") == "stream" and "MemoryError" in output.get("text", ""):
                notes.append(f"{name}: memory limit reached (MemoryError)")
        info = cell.metadata.get("butterfly_edu", {})
        if info.get("truncated"):
            notes.append(f"{name}: output truncated ({info['truncated']} characters dropped)")
    return flags, list(dict.fromkeys(notes))


def _verify(course_root, manifest_file, timeout, memory_mb):
    """Trusted scores of a batch (``verify --batch``) from a fresh interpreter, or raises GradingError.

    The interpreter runs the course's checks on the records: it never ran student code, its
    memory is limited and its input is data parsed strictly (:mod:`.records`).
    """
    def limits():
        import resource

        if memory_mb:
            resource.setrlimit(resource.RLIMIT_AS, (memory_mb * 2 ** 20, memory_mb * 2 ** 20))

    env = grading_environment()
    env["PYTHONWARNINGS"] = "ignore"
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[2])] + [p for p in [env.get("PYTHONPATH")] if p])
    try:
        result = subprocess.run([sys.executable, "-m", "butterfly_grading.verify", str(course_root), "--batch",
                                 str(manifest_file)],
                                capture_output=True, text=True, env=env, timeout=timeout, preexec_fn=limits,
                                cwd=tempfile.gettempdir())
    except subprocess.TimeoutExpired as error:
        raise GradingError(f"the trusted scoring timed out after {timeout} s") from error
    if result.returncode != 0:
        raise GradingError(f"the trusted scoring failed: {result.stderr.strip().splitlines()[-1:] or result.returncode}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def verify_batch(course_root, results, timeout, memory_mb, jobs=1, notebooks=None):
    """Score every result from its answer records in fresh interpreters: fills ``result["trusted"]``.

    ``result["trusted"]`` becomes ``{"<notebook>/<grade_id>": {"item", "score", "message"[, "note"]}}``
    for every hidden test of the masters; an item without a valid record scores 0 and is named
    in the notes ("no answer recorded"). The results are split into ``jobs`` chunks, each scored
    by ONE interpreter (one per student would pay its start-up each time), the chunks at the same
    time; ``timeout`` is per chunk. A chunk whose interpreter fails gives its students 0 on every
    hidden test, flagged "needs manual grading"; the others are unaffected.
    """
    chunks = [results[index::max(1, jobs)] for index in range(max(1, jobs))]
    chunks = [chunk for chunk in chunks if chunk]
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(chunks))) as pool:
        list(pool.map(lambda item: _verify_chunk(course_root, item[1], item[0], timeout, memory_mb, notebooks),
                      enumerate(chunks)))


def _verify_chunk(course_root, results, index, timeout, memory_mb, notebooks=None):
    course_root = Path(course_root)
    if notebooks is None:
        notebooks = {r["assignment"]: sorted(p.stem for p in master_folder(course_root, r["assignment"]).glob("*.ipynb"))
                     for r in results}
    manifest = {}
    for number, result in enumerate(results):
        result.setdefault("trusted", {})
        for notebook in notebooks[result["assignment"]]:
            manifest[f"{number}/{notebook}"] = {"records": result.get("records", {}).get(notebook),
                                                "assignment": result["assignment"], "notebook": notebook}
    manifest_file = Path(tempfile.mkdtemp(prefix="butterfly-verify-")) / f"manifest-{index}.json"
    manifest_file.write_text(json.dumps(manifest))
    try:
        verified = _verify(course_root, manifest_file, timeout, memory_mb)
    except GradingError as error:
        verified = {key: {"error": str(error)} for key in manifest}
    finally:
        shutil.rmtree(manifest_file.parent, ignore_errors=True)
    for number, result in enumerate(results):
        for notebook in notebooks[result["assignment"]]:
            checks = verified.get(f"{number}/{notebook}", {"error": "no answer from the trusted scoring"})
            if "error" in checks and not isinstance(checks["error"], dict):
                result["flags"] = sorted(set(result["flags"]) | {"needs manual grading"})
                result["notes"].append(f"{notebook}: not scored ({checks['error']}): every hidden test counts 0 "
                                       "until it is graded by hand or again")
                result.setdefault("unscored", []).append(notebook)
                continue
            unrecorded = []
            for grade_id, check in checks.items():
                result["trusted"][f"{notebook}/{grade_id}"] = check
                if "MemoryError" in check.get("message", ""):
                    result["notes"].append(f"{grade_id}: memory limit reached (MemoryError)")
                if check.get("note"):
                    if check["note"].startswith(NO_RECORD):
                        unrecorded.append(grade_id)
                    else:
                        result["notes"].append(f"{grade_id}: {check['note']}")
            if unrecorded:
                result["notes"].append(f"{NO_RECORD} (0 points): {', '.join(unrecorded)}")
                if not {"timed out", "kernel died", "missing notebook", "invalid notebook"} & set(result["flags"]):
                    # the recorder cells ran in a live kernel and left nothing: the tests were blanked or patched
                    result["flags"] = sorted(set(result["flags"]) | {"tampered"})
        forged = [r for r in _record_errors(result) if "forged" in r]
        if forged:
            result["flags"] = sorted(set(result["flags"]) | {"tampered"})
            result["notes"].append(f"answer records that this run did not make were ignored: {forged[0]}")


def _record_errors(result):
    errors = []
    for path in result.get("records", {}).values():
        try:
            items = json.loads(Path(path).read_text()).get("items", {})
            errors += [e for record in items.values() if isinstance(record, dict)
                       for e in record.get("recorder_errors", []) if isinstance(e, str)]
        except (OSError, ValueError, AttributeError):
            continue
    return errors


def compare(scores, trusted):
    """Items whose ``scores`` (e.g. the gradebook's) differ from the trusted ones: ``{key: (score, trusted)}``.

    Examples
    --------
    >>> compare({"nb/M": {"auto_score": 5.0}}, {"nb/M": {"score": 2.0}})
    {'nb/M': (5.0, 2.0)}
    """
    changed = {}
    for key, check in trusted.items():
        graded = scores.get(key, {}).get("auto_score")
        if graded is None or abs(graded - check["score"]) > 1e-6:
            changed[key] = (graded, check["score"])
    return changed


def submission_digest(folder):
    """SHA-256 of a submission folder's files (names and contents): tells a resubmission from a re-grade.

    ``timestamp.txt`` is left out, so collecting the same files again is not a resubmission.
    """
    digest = hashlib.sha256()
    folder = Path(folder)
    for path in sorted(p for p in folder.rglob("*") if p.is_file() and p.name != "timestamp.txt"):
        digest.update(str(path.relative_to(folder)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def grade_student(course, assignment, student, template, jupyter, options, worker=None, uid=None):
    """Autograde one student in a private course copy; return the result (nothing touches the main course).

    nbgrader runs in ``worker`` (a :class:`~butterfly_grading.worker.Worker`, started with
    :func:`grading_environment` of ``jupyter``) if one is given, else in a new process. With
    ``options.sandboxed`` the kernel runs in the sandbox as ``uid`` (the worker's own uid if
    there is a worker; leased for this run), over ipc sockets in a private folder; afterwards
    every process still running as that uid is killed (there should be none: the PID namespace
    ends with the kernel) and named in the notes.
    """
    start = time.monotonic()
    digest = submission_digest(course.root / "submitted" / student / assignment)
    work = Path(tempfile.mkdtemp(prefix=f"{student}-", dir=template.parent))
    copy = work / "course"
    shutil.copytree(template, copy)
    target = copy / "submitted" / student / assignment
    shutil.copytree(course.root / "submitted" / student / assignment, target)
    extras = drop_extra_files(course, assignment, target)
    from .recorder import install_public_files

    install_public_files(course.root, assignment, target)  # the answer spec the recorder reads (B)
    flags, notes = prescan(course, assignment, target)
    if extras:
        notes.append(f"submitted files not used for grading (only the notebooks and the course's own files are): "
                     f"{', '.join(extras[:8])}{' ...' if len(extras) > 8 else ''}")
    args = ["autograde", assignment, "--student", student, "--force", f"--Execute.timeout={options.cell_timeout}",
            f"--Execute.kernel_name={KERNEL_NAME}"]
    private = None
    if options.sandboxed:
        # short path: an ipc socket path must fit in 107 bytes
        # mkdtemp: a new 0700 folder of the grader's, never one that exists (sandbox.checked_runtime
        # refuses anything else when the kernel starts)
        private = Path(tempfile.mkdtemp(prefix="s-", dir=template.parent))
        (private / "rt").mkdir(mode=0o700)
        args += client_arguments(private / "rt")
    uid = worker.uid if worker is not None else uid
    channel = None
    try:
        if worker is not None:
            try:
                rc, log, timed_out = worker.run(copy, args, work / "nbgrader.log", options.notebook_timeout)
            except ChannelError as error:
                channel, rc, timed_out = str(error), -1, False
                log = (work / "nbgrader.log").read_text(errors="replace") if (work / "nbgrader.log").exists() else ""
        else:
            env = {**grading_environment(jupyter), sandbox.UID_VARIABLE: str(uid)}
            rc, out, err, timed_out = _run_limited([sys.executable, "-m", "nbgrader", *args], copy, env,
                                                   options.notebook_timeout)
            log = out + err
    finally:
        leftovers = _end_sandbox(uid) if options.sandboxed else []
        if private is not None:
            shutil.rmtree(private, ignore_errors=True)
    log = log[-6000:]
    if leftovers:
        notes.append(f"{len(leftovers)} processes of the sandbox outlived the kernel and were killed: "
                     f"{', '.join(leftovers[:3])}")
    if options.sandboxed:
        sandboxed = "bwrap"
    else:
        sandboxed = "unsandboxed"
        notes.append("unsandboxed: student code ran as the grader's user, without the bubblewrap sandbox")
    if channel:
        flags.add("error")
        notes.append(f"not graded: the grading worker's reply could not be trusted ({channel}); grade this student again")
    if timed_out:
        flags.add("timed out")
        notes.append(f"the whole notebook ran longer than {options.notebook_timeout} s and was stopped (0 points)")
    elif "DeadKernelError" in log or "Kernel died" in log or "kernel died" in log.lower():
        flags.add("kernel died")
        notes.append("the kernel died (os._exit, a signal, the memory or CPU limit): 0 points for this notebook")
    elif rc != 0 and not ({"missing notebook", "invalid notebook"} & flags):
        flags.add("error")
        lines = [line for line in log.splitlines() if "ERROR" in line or "Error" in line]
        notes.append("nbgrader failed: " + (lines[-1][:200] if lines else f"exit code {rc}"))
    scores, timestamp = ({}, None) if timed_out or channel else _scores(f"sqlite:///{copy / 'gradebook.db'}", course.course_id,
                                                           assignment, student)
    autograded = copy / "autograded" / student / assignment
    records = {}
    for notebook in course.notebooks(assignment):
        path = autograded / f"{notebook}.ipynb"
        if not path.exists() or timed_out:
            continue
        more_flags, more_notes = _analyse_outputs(path)
        flags |= more_flags
        notes += more_notes
        record_file = records_path(copy, assignment, student, notebook)
        if record_file.exists():
            records[notebook] = str(record_file)
    return dict(student=student, assignment=assignment, flags=sorted(flags), notes=notes, work=str(work), digest=digest,
                sandbox=sandboxed,
                scores={f"{nb}/{gid}": s for (nb, gid), s in scores.items()}, tampered={}, records=records,
                timestamp=timestamp.isoformat() if timestamp else None, seconds=round(time.monotonic() - start, 1),
                returncode=rc, log=log[-1500:] if flags - {"graded"} else "")


def _end_sandbox(uid):
    """Kill every process of the sandbox ``uid`` (as root only: that uid is this job's alone, see ``UidLease``)."""
    if os.geteuid() != 0:
        return []
    import psutil

    killed = []
    for process in psutil.process_iter(["uids", "name", "cmdline"]):
        try:
            if process.info["uids"] and process.info["uids"].real == uid:
                process.kill()
                killed.append(f"{process.info['name']} ({' '.join(process.info['cmdline'] or [])[:60]})")
        except psutil.Error:
            pass
    return killed


def _public_files(course, assignment):
    """``{name: file}`` the sandbox shows next to the notebook: the assignment's public files.

    From ``recorder.public_files`` when the recorder has it, else the files nbgrader releases
    with the notebooks (everything in ``source/<assignment>/`` that is not a notebook).
    """
    from . import recorder

    return {name: Path(path) for name, path in recorder.public_files(course.root, assignment).items()}


def status_of(flags):
    """The report status of a submission from its flags, most serious first; ``graded`` if none."""
    for status in STATUSES:
        if status in flags:
            return status
    return "graded"


def _template(course, workdir):
    """A course copy without student state, with a gradebook holding the assignments only."""
    from nbgrader.api import Gradebook

    template = workdir / "template"
    shutil.copytree(course.root, template, ignore=shutil.ignore_patterns(*STATE_DIRS, "gradebook.db", "__pycache__",
                                                                       ".ipynb_checkpoints"))
    if (course.root / "gradebook.db").exists():
        shutil.copyfile(course.root / "gradebook.db", template / "gradebook.db")
        with Gradebook(f"sqlite:///{template / 'gradebook.db'}", course_id=course.course_id) as gb:
            for student in list(gb.students):
                gb.remove_student(student.id)
    return template


def _progress(done, total, last, enabled):
    if not enabled:
        return
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} {last[:40]:<40}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def autograde(course, assignment, students=None, options=None):
    """Autograde ``students`` (default: all submitted) in parallel, then merge serially. Returns the results."""
    course = Course(course) if not isinstance(course, Course) else course
    options = options or Options()
    course.notebooks(assignment)
    students = list(students or course.students(assignment))
    for student in students:
        if not (course.root / "submitted" / student / assignment).is_dir():
            (course.root / "submitted" / student / assignment).mkdir(parents=True)  # graded as "missing notebook"
    if options.sandboxed:
        reason = sandbox.probe()
        if reason:
            raise GradingError(f"no usable sandbox for student code ({reason}): install bubblewrap "
                               "(apt-get install bubblewrap) or pass --unsandboxed to grade without one")
    if not (course.root / "gradebook.db").exists():
        release(course, [assignment])
    workdir = Path(tempfile.mkdtemp(prefix="butterfly-grade-"))
    idle, workers, uids = queue.SimpleQueue(), [], queue.SimpleQueue()
    try:
        lease = sandbox.UidLease(max(1, options.jobs)) if options.sandboxed else None
    except RuntimeError as error:
        raise GradingError(f"the sandbox: {error}") from None
    for uid in lease.uids if lease else [None] * max(1, options.jobs):
        uids.put(uid)
    try:
        template = _template(course, workdir)
        jupyter = workdir / "jupyter"
        install_grading_kernel(jupyter, memory_mb=options.memory_mb,
                               cpu_seconds=options.cpu_seconds or options.notebook_timeout,
                               sandbox=dict(root=workdir, public=_public_files(course, assignment))
                               if options.sandboxed else None, processes=options.processes, file_mb=options.file_mb)
        results = []

        def grade(student):
            # at most `jobs` threads run this, so at most `jobs` workers (one per sandbox uid) are ever started
            try:
                worker = idle.get_nowait()
            except queue.Empty:
                uid = uids.get_nowait()
                worker = Worker({**grading_environment(jupyter), sandbox.UID_VARIABLE: str(uid)})
                worker.uid = uid
                workers.append(worker)
            try:
                return grade_student(course, assignment, student, template, jupyter, options, worker)
            finally:
                idle.put(worker)

        def grade_fresh(student):
            uid = uids.get()
            try:
                return grade_student(course, assignment, student, template, jupyter, options, uid=uid)
            finally:
                uids.put(uid)

        task = grade if options.reuse_processes else grade_fresh
        _progress(0, len(students), "", options.progress)
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, options.jobs)) as pool:
            futures = [pool.submit(task, s) for s in students]
            for future in concurrent.futures.as_completed(futures):
                try:
                    result = future.result()
                except Exception as error:  # noqa: BLE001 - one broken submission never stops the batch
                    index = futures.index(future)
                    result = dict(student=students[index], assignment=assignment, flags=["error"], scores={},
                                  notes=[f"grading crashed: {type(error).__name__}: {error}"], tampered={},
                                  timestamp=None, work=None, sandbox="bwrap" if options.sandboxed else "unsandboxed")
                results.append(result)
                _progress(len(results), len(students), f"{result['student']}: {status_of(result['flags'])}",
                          options.progress)
        for worker in workers:
            worker.close()
        results.sort(key=lambda r: r["student"])
        # the trusted scores, always: nbgrader's in-kernel result is only a preview (options.verify is ignored)
        jobs = max(1, options.jobs)
        verify_batch(template, results, max(300, 30 * -(-len(results) // jobs)), options.memory_mb, jobs)
        merge(course, assignment, results, reset_manual=options.reset_manual)
        return results
    finally:
        for worker in workers:
            worker.kill()
        if lease is not None:
            lease.release()
        shutil.rmtree(workdir, ignore_errors=True)


def _manual_grading(gb, assignment, student):
    """Formgrader's work on a student's submission: ``{("grade"|"comment", notebook, name): value}``."""
    from nbgrader.api import MissingEntry

    try:
        submission = gb.find_submission(assignment, student)
    except MissingEntry:
        return {}
    kept = {}
    for notebook in submission.notebooks:
        for grade in notebook.grades:
            if grade.manual_score is not None or grade.extra_credit:
                kept[("grade", notebook.name, grade.name)] = (grade.manual_score, grade.extra_credit)
        for comment in notebook.comments:
            if comment.manual_comment:
                kept[("comment", notebook.name, comment.name)] = comment.manual_comment
    return kept


def _restore_manual(submission, kept):
    """Put formgrader's manual grades and comments back on a new submission; returns how many were restored."""
    restored = 0
    for notebook in submission.notebooks:
        for grade in notebook.grades:
            value = kept.get(("grade", notebook.name, grade.name))
            if value is not None:
                grade.manual_score, grade.extra_credit = value
                if grade.auto_score is None and grade.manual_score is not None:
                    grade.needs_manual_grade = False  # a written answer already graded by hand
                restored += 1
        for comment in notebook.comments:
            value = kept.get(("comment", notebook.name, comment.name))
            if value is not None:
                comment.manual_comment = value
                restored += 1
    return restored


def merge(course, assignment, results, reset_manual=False):
    """Write results into the course: gradebook (serially, via nbgrader's API), autograded folders, status files.

    The student's old gradebook submission is replaced, but the manual grades, extra credit and
    comments that formgrader gave it are carried over to the new one (``result["manual_kept"]``
    counts them), unless ``reset_manual``.
    """
    from nbgrader.api import MissingEntry

    from .verify import expected_items

    hidden = {notebook: expected_items(course.root, assignment, notebook) for notebook in course.notebooks(assignment)}
    with course.gradebook() as gb:
        for result in results:
            student = result["student"]
            gb.update_or_create_student(student)
            kept = {} if reset_manual else _manual_grading(gb, assignment, student)
            try:
                gb.remove_submission(assignment, student)
            except MissingEntry:
                pass
            submission = gb.add_submission(assignment, student)
            for notebook in submission.notebooks:
                for grade in notebook.grades:
                    key = f"{notebook.name}/{grade.name}"
                    source = result["scores"].get(key)
                    if source is None:
                        grade.auto_score, grade.needs_manual_grade = 0.0, False
                    else:
                        grade.auto_score = source["auto_score"]
                        grade.manual_score = source["manual_score"]
                        grade.extra_credit = source["extra_credit"]
                        grade.needs_manual_grade = source["needs_manual_grade"]
                    if grade.name in hidden.get(notebook.name, {}):
                        # a hidden test: the trusted score from the records; nbgrader's in-kernel result was a preview
                        trusted = result.get("trusted", {}).get(key)
                        grade.auto_score = _trusted_points(trusted, grade.max_score)
                        if notebook.name in result.get("unscored", []) or (
                                "tampered" in result["flags"] and grade.auto_score < (grade.max_score or 0)):
                            grade.needs_manual_grade = True  # a person looks before the 0 stands
            result["manual_kept"] = _restore_manual(submission, kept) if kept else 0
            gb.db.commit()
    for result in results:
        student = result["student"]
        if result.get("work"):
            copy = Path(result["work"]) / "course"
            for kind in ("autograded",):
                source = copy / kind / student / assignment
                target = course.root / kind / student / assignment
                if target.exists():
                    shutil.rmtree(target)
                if source.exists():
                    shutil.copytree(source, target)
                    _write_trusted_messages(target, result.get("trusted", {}))
            records = copy / "grading" / "records" / assignment / student
            target = course.root / "grading" / "records" / assignment / student
            if target.exists():
                shutil.rmtree(target)
            if records.exists():
                shutil.copytree(records, target)
        path = course.status_path(assignment, student)
        path.parent.mkdir(parents=True, exist_ok=True)
        _note_resubmission(result, json.loads(path.read_text()) if path.exists() else {})
        status = {k: v for k, v in result.items() if k not in ("work", "records")}
        status["status"] = status_of(result["flags"])
        path.write_text(json.dumps(status, indent=1, default=str))


def _trusted_points(trusted, max_score):
    """Points of a hidden test from its trusted score (0 without one), within ``[0, max_score]``."""
    if not trusted or not isinstance(trusted.get("score"), (int, float)):
        return 0.0
    return float(min(max(trusted["score"], 0.0), max_score if max_score is not None else trusted["score"]))


def _write_trusted_messages(folder, trusted):
    """Show each hidden test's trusted message (and score) under its test cell in the autograded notebooks.

    The feedback is generated from these notebooks, so students read what the trusted
    checks said, not what their own kernel printed.
    """
    by_notebook = {}
    for key, check in trusted.items():
        notebook, grade_id = key.split("/", 1)
        by_notebook.setdefault(notebook, {})[grade_id] = check
    for notebook, checks in by_notebook.items():
        path = Path(folder) / f"{notebook}.ipynb"
        if not path.is_file():
            continue
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            check = checks.get(cell.get("metadata", {}).get("nbgrader", {}).get("grade_id"))
            if check is None or cell.get("cell_type") != "code":
                continue
            text = (check.get("message") or "").rstrip()
            text = f"{text}\n" if text else ""
            points = cell.metadata["nbgrader"].get("points")
            text += f"[hidden test: {check['score']:g} of {points:g} points]\n" if points is not None else ""
            # replace the trusted output of an earlier merge or verify
            cell["outputs"] = [o for o in cell.get("outputs", []) if not o.get("metadata", {}).get("butterfly_edu")]
            cell["outputs"].append(nbformat.v4.new_output("display_data", data={"text/plain": text},
                                                          metadata={"butterfly_edu": {"trusted": True}}))
        # nbgrader leaves autograded notebooks read-only (0444); only root could write them as they are.
        mode = path.stat().st_mode
        path.chmod(mode | stat.S_IWUSR)
        try:
            nbformat.write(nb, path)
        finally:
            path.chmod(mode)


def _note_resubmission(result, previous):
    """Carry the earlier graded submissions of a student over into ``result`` and say so in its notes.

    The gradebook keeps one submission per student and assignment (the old one was removed in
    :func:`merge`), so the status file is where a replaced submission is remembered.
    """
    earlier = list(previous.get("earlier", []))
    if previous.get("digest") and result.get("digest") and previous["digest"] != result["digest"]:
        earlier.append(dict(digest=previous["digest"], timestamp=previous.get("timestamp")))
    if earlier:
        result["earlier"] = earlier
        when = f" (submitted {result['timestamp']})" if result.get("timestamp") else ""
        before = [e["timestamp"] for e in earlier if e.get("timestamp")]
        plural = "s" if len(earlier) > 1 else ""
        result["notes"].append(f"resubmitted: this latest submission{when} is graded; it replaces {len(earlier)} "
                               f"earlier graded submission{plural}{' (' + ', '.join(before) + ')' if before else ''}")


# -- verify, feedback, export, report ------------------------------------------------------
def verify(course, assignment, students=None, memory_mb=2000, timeout=300):
    """Re-score the recorded answers in a fresh interpreter and write the trusted scores into the gradebook.

    Every hidden test gets its trusted score (0 without a valid record). Returns
    ``{student: {"<notebook>/<grade_id>": (gradebook score before, trusted score)}}`` of the items
    whose gradebook score was different (each is also noted in the student's status file).
    """
    course = Course(course) if not isinstance(course, Course) else course
    results = []
    for student in students or course.students(assignment):
        records = {nb: str(records_path(course.root, assignment, student, nb)) for nb in course.notebooks(assignment)
                   if records_path(course.root, assignment, student, nb).exists()}
        results.append(dict(student=student, assignment=assignment, flags=[], notes=[], records=records))
    verify_batch(course.root, results, timeout, memory_mb, jobs=1)
    from .verify import expected_items

    hidden = {nb: expected_items(course.root, assignment, nb) for nb in course.notebooks(assignment)}
    findings = {}
    for result in results:
        student = result["student"]
        scores, _ = _scores(course.db_url, course.course_id, assignment, student)
        scores = {f"{nb}/{gid}": v for (nb, gid), v in scores.items()}
        found = {key: change for key, change in compare(scores, result["trusted"]).items() if key in scores}
        findings[student] = found
        if scores:
            with course.gradebook() as gb:
                for key, check in result["trusted"].items():
                    notebook, grade_id = key.split("/", 1)
                    if key in scores and grade_id in hidden.get(notebook, {}):
                        grade = gb.find_grade(grade_id, notebook, assignment, student)
                        grade.auto_score = _trusted_points(check, grade.max_score)
                        if notebook in result.get("unscored", []):
                            grade.needs_manual_grade = True
                gb.db.commit()
        autograded = course.root / "autograded" / student / assignment
        if autograded.is_dir():
            _write_trusted_messages(autograded, result["trusted"])
        status_file = course.status_path(assignment, student)
        status = json.loads(status_file.read_text()) if status_file.exists() else {
            "student": student, "assignment": assignment, "flags": [], "notes": []}
        status["trusted"] = result["trusted"]
        status["flags"] = sorted(set(status.get("flags", [])) | set(result["flags"]))
        for note in result["notes"] + [f"{key.split('/', 1)[1]}: the gradebook had {'none' if old is None else f'{old:g}'}, "
                                       f"the trusted re-score gives {new:g}: written to the gradebook"
                                       for key, (old, new) in found.items()]:
            if note not in status.setdefault("notes", []):
                status["notes"].append(note)
        status["status"] = status_of(status["flags"])
        status_file.parent.mkdir(parents=True, exist_ok=True)
        status_file.write_text(json.dumps(status, indent=1, default=str))
    return findings


SECRET_MARKERS = ((HIDDEN_BEGIN, HIDDEN_END), ("### BEGIN SOLUTION", "### END SOLUTION"))


def hidden_lines(course, assignment):
    """The lines of hidden tests and reference solutions of an assignment's masters (what feedback must not show).

    Lines are the decoded cell sources, stripped; short lines (under 12 characters) and lines that
    also stand outside the secret parts of a master (the released notebook shows those) are left out.
    """
    course = Course(course) if not isinstance(course, Course) else course
    secrets, public = set(), set()
    for notebook in course.notebooks(assignment):
        master, _ = _source_cells(course, assignment, notebook)
        for cell in master.cells:
            inside = None
            for line in cell.source.splitlines():
                stripped = line.strip()
                begins = [end for begin, end in SECRET_MARKERS if stripped == begin]
                if begins:
                    inside = begins[0]
                elif inside and stripped == inside:
                    inside = None
                elif inside and len(stripped) >= 12:
                    secrets.add(stripped)
                elif not inside and stripped:
                    public.add(stripped)
    return secrets - public


def notebook_lines(path):
    """The stripped lines of every cell of a notebook, decoded by nbformat (not the raw JSON, where ``"``
    is stored as ``\\"``); empty if the file is missing or unreadable."""
    try:
        notebook = nbformat.read(path, as_version=4)
    except Exception:  # noqa: BLE001 - an unreadable submission owns no line
        return set()
    return {line.strip() for cell in notebook.cells for line in str(cell.get("source", "")).splitlines()
            if line.strip()}


@dataclass
class FeedbackResult:
    """What ``grade feedback`` produced: the checked files it kept, and per blocked student the leaks found.

    Iterating gives the kept files (so ``for path in feedback(...)`` reads as before).
    """

    files: list
    blocked: dict  # student -> ["<file>: <line>", ...]

    def __iter__(self):
        return iter(self.files)

    def __len__(self):
        return len(self.files)


def feedback(course, assignment, students=None):
    """``nbgrader generate_feedback``, then check every HTML file for hidden test lines, reference solution
    lines and tracebacks.

    A line counts as leaked when the feedback shows it and the student's own submitted notebook (its
    decoded cell sources) does not hold it: a student who wrote a reference line sees their own line.
    A leak blocks only that student's feedback: their HTML files are moved to
    ``grading/blocked_feedback/<assignment>/<student>/`` (so ``nbgrader release_feedback`` cannot send
    them) and the result names each leaked line; every other student keeps theirs.

    Returns
    -------
    FeedbackResult
        ``files`` the checked, kept HTML files; ``blocked`` ``{student: [leak, ...]}``.
    """
    course = Course(course) if not isinstance(course, Course) else course
    args = ["generate_feedback", assignment, "--force"]
    if students:
        for student in students:
            _check(course.nbgrader(*args, "--student", student), f"feedback of {assignment} for {student}")
    else:
        _check(course.nbgrader(*args), f"feedback of {assignment}")
    secrets = hidden_lines(course, assignment)
    files, blocked = [], {}
    for path in sorted((course.root / "feedback").glob(f"*/{assignment}/*.html")):
        student = path.parent.parent.name
        text = html_text(path.read_text(errors="replace"))
        own = notebook_lines(course.root / "submitted" / student / assignment / (path.stem + ".ipynb"))
        leaks = [f"{path.name}: {secret[:120]}" for secret in sorted(secrets) if secret in text and secret not in own]
        if "most recent call last" in text or "HIDDEN TESTS" in text:
            leaks.append(f"{path.name}: a traceback or a hidden-test marker")
        if leaks:
            blocked.setdefault(student, []).extend(leaks)
        else:
            files.append(path)
    for student in {path.parent.parent.name for path in files} - set(blocked):  # an earlier block is lifted
        shutil.rmtree(course.root / "grading" / "blocked_feedback" / assignment / student, ignore_errors=True)
    for student in blocked:
        source = course.root / "feedback" / student / assignment
        target = course.root / "grading" / "blocked_feedback" / assignment / student
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(source), str(target))
    return FeedbackResult(files=files, blocked=blocked)


def html_text(html):
    """The visible text of a feedback HTML file (tags and scripts removed)."""
    return html_module.unescape(re.sub(r"<[^>]+>", "", html))


def rows(course, assignments=None):
    """One dict per (student, assignment) with status, notes, total and per-item scores."""
    course = Course(course) if not isinstance(course, Course) else course
    from nbgrader.api import MissingEntry

    out = []
    with course.gradebook() as gb:
        for assignment in assignments or course.assignments():
            try:
                gb.find_assignment(assignment)
            except MissingEntry:
                continue
            students = sorted({s.id for s in gb.students} | set(course.students(assignment)))
            for student in students:
                status_file = course.status_path(assignment, student)
                status = json.loads(status_file.read_text()) if status_file.exists() else {}
                row = dict(student=student, assignment=assignment, items={})
                try:
                    submission = gb.find_submission(assignment, student)
                except MissingEntry:
                    if not status:
                        continue
                    row.update(score=0.0, max_score=0.0)
                else:
                    row.update(score=submission.score, max_score=submission.max_score,
                               needs_manual_grade=submission.needs_manual_grade)
                    manual = []
                    for notebook in submission.notebooks:
                        for grade in notebook.grades:
                            row["items"][grade.name] = grade.score
                            if grade.needs_manual_grade:
                                manual.append(grade.name)
                    row["manual_items"] = manual
                flags = set(status.get("flags", []))
                if row.get("needs_manual_grade"):
                    flags.add("needs manual grading")
                row["status"] = status_of(flags) if status else ("needs manual grading" if flags else "graded")
                row["flags"] = sorted(flags)
                row["notes"] = list(status.get("notes", []))
                if row.get("manual_items"):  # say what the person has to do (formgrader lists the same cells)
                    row["notes"].append(f"to grade by hand in formgrader: {', '.join(row['manual_items'])}")
                out.append(row)
    return out


def export(course, path, assignments=None):
    """CSV: student, assignment, status, score, max_score, then one column per graded item."""
    table = rows(course, assignments)
    items = []
    for row in table:
        for name in row["items"]:
            column = f"{row['assignment']}:{name}"
            if column not in items:
                items.append(column)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["student", "assignment", "status", "score", "max_score", *items])
        for row in table:
            writer.writerow([row["student"], row["assignment"], row["status"], f"{row['score']:g}", f"{row['max_score']:g}",
                             *[("" if (v := row["items"].get(c.split(":", 1)[1])) is None or not c.startswith(row["assignment"] + ":")
                                else f"{v:g}") for c in items]])
    return table


def format_report(table):
    """The report rows as an aligned text table (student, assignment, status, score, notes)."""
    lines = [f"{'student':<24} {'assignment':<26} {'score':>11}  status", "-" * 80]
    for row in table:
        lines.append(f"{row['student']:<24} {row['assignment']:<26} {row['score']:>5g}/{row['max_score']:<5g}  {row['status']}")
        for note in row["notes"]:
            lines.append(f"{'':<8}- {note}")
    counts = {}
    for row in table:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    lines.append("-" * 80)
    lines.append(", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return "\n".join(lines)
