"""``grade verify`` and the trusted scores of autograde: the answer records re-scored in fresh interpreters.

The scoring itself runs in ``python -m butterfly_grading.verify`` (:mod:`.verify`), an
interpreter that never runs student code and reads the records with a strict parser; this
module starts those interpreters (:func:`verify_batch`), reads their verdicts strictly
(:class:`~butterfly_grading.results.TrustedCheck`: a malformed verdict fails only its notebook,
by name) and writes the trusted scores into the gradebook and the autograded notebooks
(:func:`verify`, and :func:`~butterfly_grading.autograde.merge` through :func:`trusted_points` and
:func:`write_trusted_messages`).

Examples
--------
>>> from butterfly_grading.results import ItemScore, TrustedCheck
>>> compare({"nb/M": ItemScore(auto_score=5.0)}, {"nb/M": TrustedCheck("M", 2.0, "")})
{'nb/M': ScoreChange(before=5.0, trusted=2.0)}
>>> trusted_points(TrustedCheck("M", 7.0, ""), 5.0), trusted_points(None, 5.0)
(5.0, 0.0)
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import nbformat

from .course import Course, GradingError, submission_scores
from .kernel import grading_environment
from .protocol import master_folder, records_path, state_folder
from .results import ResultFormatError, ScoreChange, SubmissionResult, TrustedCheck, VerifyResult
from .verify import NO_RECORD, expected_items

__all__ = ["graph_cache_folder", "verify_batch", "compare", "trusted_points", "write_trusted_messages", "verify"]


def graph_cache_folder(course_root):
    """Where the trusted re-check keeps the library's call graph: the course's grading state (``grading/cache``).

    The sandbox never sees the course folder, so no student code can write there.
    """
    return state_folder(course_root) / "cache"


def _run_verifier(course_root, manifest_file, timeout, memory_mb, cache_folder=None):
    """The verdicts of a batch (``verify --batch``) from a fresh interpreter, or raises GradingError.

    The interpreter runs the course's checks on the records: it never ran student code, its
    memory is limited and its input is data parsed strictly (:mod:`.records`). ``cache_folder``
    (default: :func:`graph_cache_folder` of ``course_root``) keeps its call graph of the library.
    """
    def limits():
        import resource

        if memory_mb:
            resource.setrlimit(resource.RLIMIT_AS, (memory_mb * 2 ** 20, memory_mb * 2 ** 20))

    env = grading_environment()
    env["PYTHONWARNINGS"] = "ignore"
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1])] + [p for p in [env.get("PYTHONPATH")] if p])
    try:
        cache_folder = graph_cache_folder(course_root) if cache_folder is None else cache_folder
        result = subprocess.run([sys.executable, "-m", "butterfly_grading.verify", str(course_root), "--batch",
                                 str(manifest_file), "--graph-cache", str(cache_folder)],
                                capture_output=True, text=True, env=env, timeout=timeout, preexec_fn=limits,
                                cwd=tempfile.gettempdir())
    except subprocess.TimeoutExpired as error:
        raise GradingError(f"the trusted scoring timed out after {timeout} s") from error
    if result.returncode != 0:
        raise GradingError(f"the trusted scoring failed: {result.stderr.strip().splitlines()[-1:] or result.returncode}")
    try:
        verdicts = json.loads(result.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        raise GradingError("the trusted scoring printed no JSON verdicts") from None
    if not isinstance(verdicts, dict):
        raise GradingError("the trusted scoring's verdicts are not a JSON object")
    return verdicts


def _checks_of(verdict):
    """``{grade_id: TrustedCheck}`` of one notebook's verdict; ResultFormatError (naming the field) if malformed."""
    if not isinstance(verdict, dict):
        raise ResultFormatError(f"the verdict is a {type(verdict).__name__}, not an object")
    if "error" in verdict and not isinstance(verdict["error"], dict):  # (a dict: the check of a cell named "error")
        raise ResultFormatError(str(verdict["error"])[:300])
    return {str(grade_id)[:100]: TrustedCheck._from_json(check, f"TrustedCheck of {str(grade_id)[:60]}")
            for grade_id, check in verdict.items()}


def verify_batch(course_root, results, timeout, memory_mb, jobs=1, notebooks=None, cache_folder=None):
    """Score every result from its answer records in fresh interpreters; returns the results with ``trusted``.

    ``trusted`` becomes ``{"<notebook>/<grade_id>": TrustedCheck}`` for every hidden test of the
    masters; an item without a valid record scores 0 and is named in the notes ("no answer
    recorded"). The results are split into ``jobs`` chunks, each scored by ONE interpreter (one per
    student would pay its start-up each time), the chunks at the same time; ``timeout`` is per
    chunk. A chunk whose interpreter fails, or a notebook whose verdict is malformed, gives those
    students 0 on every hidden test of it, flagged "needs manual grading"; the others are unaffected.

    Parameters
    ----------
    course_root : Path
        The course (or its private grading copy) whose checks and masters score the records.
    results : list of SubmissionResult
        Each with ``records`` (``{notebook: path}``) in this process.
    timeout, memory_mb : int
        Per chunk: wall time in seconds, address space of the interpreter.
    jobs : int
        How many interpreters at a time.
    notebooks : dict, optional
        ``{assignment: [notebook, ...]}``; default: read from the masters.
    cache_folder : Path, optional
        The trusted folder of the call-graph cache; default: :func:`graph_cache_folder` of ``course_root``
        (autograde passes the real course's, since it scores in a private copy).

    Returns
    -------
    list of SubmissionResult
        In the order of ``results``.
    """
    jobs = max(1, jobs)
    chunks = [list(range(len(results)))[index::jobs] for index in range(jobs)]
    chunks = [chunk for chunk in chunks if chunk]
    scored = list(results)
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(chunks))) as pool:
        done = pool.map(lambda item: _verify_chunk(course_root, [results[i] for i in item[1]], item[0], timeout,
                                                   memory_mb, notebooks, cache_folder), enumerate(chunks))
        for chunk, chunk_results in zip(chunks, done):
            for position, result in zip(chunk, chunk_results):
                scored[position] = result
    return scored


def _verify_chunk(course_root, results, index, timeout, memory_mb, notebooks=None, cache_folder=None):
    course_root = Path(course_root)
    if notebooks is None:
        notebooks = {r.assignment: sorted(p.stem for p in master_folder(course_root, r.assignment).glob("*.ipynb"))
                     for r in results}
    manifest = {}
    for number, result in enumerate(results):
        for notebook in notebooks[result.assignment]:
            manifest[f"{number}/{notebook}"] = {"records": result.records.get(notebook),
                                                "assignment": result.assignment, "notebook": notebook}
    manifest_file = Path(tempfile.mkdtemp(prefix="butterfly-verify-")) / f"manifest-{index}.json"
    manifest_file.write_text(json.dumps(manifest))
    try:
        verified = _run_verifier(course_root, manifest_file, timeout, memory_mb, cache_folder)
    except GradingError as error:
        verified = {key: {"error": str(error)} for key in manifest}
    finally:
        shutil.rmtree(manifest_file.parent, ignore_errors=True)
    return [_with_verdicts(result, number, notebooks[result.assignment], verified)
            for number, result in enumerate(results)]


def _with_verdicts(result, number, notebooks, verified):
    """``result`` with the trusted checks of its notebooks, and the flags and notes they call for."""
    flags, notes, trusted, unscored = set(result.flags), list(result.notes), dict(result.trusted), list(result.unscored)
    for notebook in notebooks:
        try:
            checks = _checks_of(verified.get(f"{number}/{notebook}", {"error": "no answer from the trusted scoring"}))
        except ResultFormatError as error:
            flags.add("needs manual grading")
            notes.append(f"{notebook}: not scored ({error}): every hidden test counts 0 "
                         "until it is graded by hand or again")
            unscored.append(notebook)
            continue
        unrecorded = []
        for grade_id, check in checks.items():
            trusted[f"{notebook}/{grade_id}"] = check
            if "MemoryError" in check.message:
                notes.append(f"{grade_id}: memory limit reached (MemoryError)")
            if check.note:
                if check.note.startswith(NO_RECORD):
                    unrecorded.append(grade_id)
                else:
                    notes.append(f"{grade_id}: {check.note}")
        if unrecorded:
            notes.append(f"{NO_RECORD} (0 points): {', '.join(unrecorded)}")
            if not {"timed out", "kernel died", "missing notebook", "invalid notebook"} & flags:
                # the recorder cells ran in a live kernel and left nothing: the tests were blanked or patched
                flags.add("tampered")
    forged = [r for r in _record_errors(result) if "forged" in r]
    if forged:
        flags.add("tampered")
        notes.append(f"answer records that this run did not make were ignored: {forged[0]}")
    return dataclasses.replace(result, flags=tuple(sorted(flags)), notes=tuple(notes), trusted=trusted,
                               unscored=tuple(unscored))


def _record_errors(result):
    errors = []
    for path in result.records.values():
        try:
            items = json.loads(Path(path).read_text()).get("items", {})
            errors += [e for record in items.values() if isinstance(record, dict)
                       for e in record.get("recorder_errors", []) if isinstance(e, str)]
        except (OSError, ValueError, AttributeError):
            continue
    return errors


def compare(scores, trusted):
    """Items whose ``scores`` (``{key: ItemScore}``, e.g. the gradebook's) differ from the trusted ones.

    Returns ``{key: ScoreChange(before, trusted)}``; an item without a score counts as different.
    """
    changed = {}
    for key, check in trusted.items():
        graded = scores[key].auto_score if key in scores else None
        if graded is None or abs(graded - check.score) > 1e-6:
            changed[key] = ScoreChange(graded, check.score)
    return changed


def trusted_points(trusted, max_score):
    """Points of a hidden test from its :class:`~.results.TrustedCheck` (0 without one), within ``[0, max_score]``."""
    if trusted is None:
        return 0.0
    return float(min(max(trusted.score, 0.0), max_score if max_score is not None else trusted.score))


def write_trusted_messages(folder, trusted):
    """Show each hidden test's trusted message (and score) under its test cell in the autograded notebooks.

    The feedback is generated from these notebooks, so students read what the trusted
    checks said, not what their own kernel printed. ``trusted``: ``{"<notebook>/<grade_id>": TrustedCheck}``.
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
            text = check.message.rstrip()
            text = f"{text}\n" if text else ""
            points = cell.metadata["nbgrader"].get("points")
            text += f"[hidden test: {check.score:g} of {points:g} points]\n" if points is not None else ""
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


def verify(course, assignment, students=None, memory_mb=2000, timeout=300):
    """Re-score the recorded answers in a fresh interpreter and write the trusted scores into the gradebook.

    Every hidden test gets its trusted score (0 without a valid record); each changed item is also
    noted in the student's status file, which gets the new trusted checks and gradebook total.

    Returns
    -------
    VerifyResult
        ``changes``: per student the items whose gradebook score was not the trusted one.
    """
    course = Course.of(course)
    students = list(students or course.students(assignment))
    statuses = {student: course.read_status(assignment, student) for student in students}  # a bad file: before any write
    pending = []
    for student in students:
        records = {nb: str(records_path(course.root, assignment, student, nb)) for nb in course.notebooks(assignment)
                   if records_path(course.root, assignment, student, nb).exists()}
        pending.append(SubmissionResult(student, assignment, records=records))
    scored = verify_batch(course.root, pending, timeout, memory_mb, jobs=1)
    hidden = {nb: expected_items(course.root, assignment, nb) for nb in course.notebooks(assignment)}
    changes = {}
    for result in scored:
        student = result.student
        scores, _ = submission_scores(course.db_url, course.course_id, assignment, student)
        found = {key: change for key, change in compare(scores, result.trusted).items() if key in scores}
        changes[student] = found
        total = {}
        if scores:
            with course.gradebook() as gb:
                for key, check in result.trusted.items():
                    notebook, grade_id = key.split("/", 1)
                    if key in scores and grade_id in hidden.get(notebook, {}):
                        grade = gb.find_grade(grade_id, notebook, assignment, student)
                        grade.auto_score = trusted_points(check, grade.max_score)
                        if notebook in result.unscored:
                            grade.needs_manual_grade = True
                gb.db.commit()
                submission = gb.find_submission(assignment, student)
                total = dict(score=submission.score, max_score=submission.max_score)
        autograded = course.root / "autograded" / student / assignment
        if autograded.is_dir():
            write_trusted_messages(autograded, result.trusted)
        status = statuses[student] or SubmissionResult(student, assignment)
        notes = list(status.notes)
        for note in list(result.notes) + [
                f"{key.split('/', 1)[1]}: the gradebook had {'none' if change.before is None else f'{change.before:g}'}, "
                f"the trusted re-score gives {change.trusted:g}: written to the gradebook"
                for key, change in found.items()]:
            if note not in notes:
                notes.append(note)
        flags = tuple(sorted(set(status.flags) | set(result.flags)))
        course.write_status(dataclasses.replace(status, trusted=result.trusted, flags=flags, notes=tuple(notes), **total))
    return VerifyResult(assignment, changes)
