"""``grade autograde``: every submission graded in parallel in a private course copy, then merged.

Parallel autograde: nbgrader grades serially and its SQLite gradebook does not
take concurrent writers. So each student is autograded by its own
``nbgrader autograde --student`` run in its own temporary course copy (with its own
gradebook holding only the assignments, no student), at most ``jobs`` at a time
(:func:`grade_student`). The runs happen in ``jobs`` long-lived nbgrader processes (:mod:`.worker`;
starting nbgrader costs about 2 s of CPU, as much as half a notebook), or, with
``Options(reuse_processes=False)``, in one new process per student. The kernel only
records the answers as plain data; afterwards ``jobs`` fresh interpreters compute the
trusted scores from those records (:func:`~butterfly_grading.rescore.verify_batch`: nbgrader's
in-kernel result is a preview), and the results are merged into the course's gradebook by this
process alone, through nbgrader's :class:`~nbgrader.api.Gradebook` (:func:`merge`: the old
submission is removed first, so a re-run cannot duplicate a grade).

Each student's outcome is a :class:`~butterfly_grading.results.SubmissionResult`; :func:`autograde`
returns them in an :class:`~butterfly_grading.results.AutogradeResult`.

Examples
--------
>>> import tempfile
>>> folder = Path(tempfile.mkdtemp())
>>> _ = (folder / "nb.ipynb").write_text("{}")
>>> digest = submission_digest(folder)
>>> _ = (folder / "timestamp.txt").write_text("2026-01-05 10:00:00")  # collected again: no resubmission
>>> submission_digest(folder) == digest, len(digest)
(True, 64)
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import nbformat

from . import sandbox
from .collect import drop_extra_files, prescan
from .course import STATE_DIRS, Course, GradingError, release, submission_scores
from .kernel import KERNEL_NAME, client_arguments, grading_environment, install_grading_kernel
from .options import Options
from .protocol import records_path
from .rescore import graph_cache_folder, trusted_points, verify_batch, write_trusted_messages
from .results import AutogradeResult, EarlierSubmission, SubmissionResult
from .verify import expected_items
from .worker import ChannelError, Worker, kill_descendants

# nbgrader's Gradebook.add_submission builds the submission through relationship backrefs, which
# SQLAlchemy 2 reports on every new submission although nbgrader then adds it itself: noise, not a fault
_NOT_IN_SESSION = r"Object of type <\w+> not in session, add operation along"

__all__ = ["submission_digest", "grade_student", "autograde", "merge"]


def _kill_tree(process):
    """SIGKILL ``process`` and everything it started, and reap it."""
    kill_descendants(process.pid)
    try:
        process.kill()
    except ProcessLookupError:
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


def _analyse_outputs(path):
    """Flags and notes from an autograded notebook's outputs: ``(set, list)``."""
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
    """Autograde one student in a private course copy; return its :class:`~.results.SubmissionResult`.

    Nothing touches the main course: the result carries the preview scores of the copy's
    gradebook, the flags and notes, and the paths of the answer records (``records``, ``work``),
    for :func:`~butterfly_grading.rescore.verify_batch` and :func:`merge`.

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
    # the kernel is killed once its last cell is done (every output and record is in by then): a graceful
    # shutdown waited 0.4-0.9 s per student for ipykernel's exit, a kill takes 0.1 s
    args = ["autograde", assignment, "--student", student, "--force", f"--Execute.timeout={options.cell_timeout}",
            f"--Execute.kernel_name={KERNEL_NAME}", "--Execute.shutdown_kernel=immediate"]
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
    scores, timestamp = ({}, None) if timed_out or channel else submission_scores(
        f"sqlite:///{copy / 'gradebook.db'}", course.course_id, assignment, student)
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
    return SubmissionResult(student=student, assignment=assignment, flags=tuple(sorted(flags)), notes=tuple(notes),
                            work=str(work), digest=digest, sandbox=sandboxed, scores=scores, records=records,
                            timestamp=timestamp.isoformat() if timestamp else None,
                            seconds=round(time.monotonic() - start, 1), returncode=rc,
                            log=log[-1500:] if flags - {"graded"} else "")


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
    """Autograde ``students`` (default: all submitted) in parallel, score them from the records, merge serially.

    Returns
    -------
    AutogradeResult
        One :class:`~.results.SubmissionResult` per student, by student id, as merged into the course.
    """
    course = Course.of(course)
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
                    result = SubmissionResult(student=students[index], assignment=assignment, flags=("error",),
                                              notes=(f"grading crashed: {type(error).__name__}: {error}",),
                                              sandbox="bwrap" if options.sandboxed else "unsandboxed")
                results.append(result)
                _progress(len(results), len(students), f"{result.student}: {result.status}", options.progress)
        for worker in workers:
            worker.close()
        results.sort(key=lambda r: r.student)
        # the trusted scores, always: nbgrader's in-kernel result is only a preview (options.verify is ignored)
        jobs = max(1, options.jobs)
        results = verify_batch(template, results, max(300, 30 * -(-len(results) // jobs)), options.memory_mb, jobs,
                               cache_folder=graph_cache_folder(course.root))  # the real course's: it outlives the copy
        return AutogradeResult(assignment, tuple(merge(course, assignment, results, reset_manual=options.reset_manual)))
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
    comments that formgrader gave it are carried over to the new one (``manual_kept`` of the
    returned result counts them), unless ``reset_manual``.

    Returns
    -------
    list of SubmissionResult
        The merged results, in the order of ``results``, with the gradebook's ``score`` and
        ``max_score`` and the earlier submissions that a resubmission replaced.
    """
    from nbgrader.api import MissingEntry

    course = Course.of(course)
    hidden = {notebook: expected_items(course.root, assignment, notebook) for notebook in course.notebooks(assignment)}
    merged = []
    with course.gradebook() as gb, warnings.catch_warnings():  # (merge runs in one thread: catch_warnings is safe)
        warnings.filterwarnings("ignore", message=_NOT_IN_SESSION)
        for result in results:
            student = result.student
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
                    source = result.scores.get(key)
                    if source is None:
                        grade.auto_score, grade.needs_manual_grade = 0.0, False
                    else:
                        grade.auto_score = source.auto_score
                        grade.manual_score = source.manual_score
                        grade.extra_credit = source.extra_credit
                        grade.needs_manual_grade = source.needs_manual_grade
                    if grade.name in hidden.get(notebook.name, {}):
                        # a hidden test: the trusted score from the records; nbgrader's in-kernel result was a preview
                        grade.auto_score = trusted_points(result.trusted.get(key), grade.max_score)
                        if notebook.name in result.unscored or (
                                "tampered" in result.flags and grade.auto_score < (grade.max_score or 0)):
                            grade.needs_manual_grade = True  # a person looks before the 0 stands
            manual_kept = _restore_manual(submission, kept) if kept else 0
            gb.db.commit()
            merged.append(dataclasses.replace(result, manual_kept=manual_kept, score=submission.score,
                                              max_score=submission.max_score))
    for index, result in enumerate(merged):
        student = result.student
        if result.work:
            copy = Path(result.work) / "course"
            source = copy / "autograded" / student / assignment
            target = course.root / "autograded" / student / assignment
            if target.exists():
                shutil.rmtree(target)
            if source.exists():
                shutil.copytree(source, target)
                write_trusted_messages(target, result.trusted)
            records = copy / "grading" / "records" / assignment / student
            target = course.root / "grading" / "records" / assignment / student
            if target.exists():
                shutil.rmtree(target)
            if records.exists():
                shutil.copytree(records, target)
        try:
            previous = course.read_status(assignment, student)
        except GradingError as error:  # this merge rewrites it; what it remembered is lost, and the report says so
            previous = None
            result = dataclasses.replace(result, notes=result.notes + (f"the earlier status file was unreadable, "
                                                                       f"its history is lost: {error}",))
        result = merged[index] = _note_resubmission(result, previous)
        course.write_status(result)
    return merged


def _note_resubmission(result, previous):
    """``result`` with the earlier graded submissions of its student, and a note saying that it replaces them.

    The gradebook keeps one submission per student and assignment (the old one was removed in
    :func:`merge`), so the status file (``previous``, or None) is where a replaced submission is remembered.
    """
    earlier = list(previous.earlier) if previous is not None else []
    if previous is not None and previous.digest and result.digest and previous.digest != result.digest:
        earlier.append(EarlierSubmission(previous.digest, previous.timestamp))
    if not earlier:
        return result
    when = f" (submitted {result.timestamp})" if result.timestamp else ""
    before = [e.timestamp for e in earlier if e.timestamp]
    plural = "s" if len(earlier) > 1 else ""
    note = (f"resubmitted: this latest submission{when} is graded; it replaces {len(earlier)} "
            f"earlier graded submission{plural}{' (' + ', '.join(before) + ')' if before else ''}")
    return dataclasses.replace(result, earlier=tuple(earlier), notes=result.notes + (note,))
