"""`butterfly-edu grade`: the real nbgrader commands on a temporary copy of the course (assignment 1).

One batch grades, together and in parallel: the adversarial catalogue
(`butterfly_grading.adversarial`, every entry must end without a false pass
and be named in the report) and three normal students, whose scores must equal
a plain serial `nbgrader autograde` of the same submissions. An adversary that submits
twice has its earlier submission collected from one LMS zip and graded before the batch,
and its later one from a second zip; the batch must grade the later one and keep one
gradebook submission per student. Short limits
(10 s per cell, 45 s per notebook) keep the batch within about two minutes on 2 cores.
"""
from __future__ import annotations

import csv
import getpass
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import nbformat
import pytest

from butterfly_grading import adversarial, cli
from butterfly_grading.autograde import autograde
from butterfly_grading.collect import collect
from butterfly_grading.course import STATE_DIRS, Course, GradingError
from butterfly_grading.feedback import feedback, hidden_lines, html_text
from butterfly_grading.options import Options
from butterfly_grading.rescore import verify
from butterfly_grading.kernel import grading_environment
from butterfly_grading.records import RecordError, decode, encode

pytestmark = [pytest.mark.nbgrader, pytest.mark.notebook]

ROOT = Path(__file__).resolve().parents[1]
A1, NAME = "a1_curve_geometry", "curve_geometry"
COURSE_ID = "butterfly-edu"
NORMAL = ("normal_master", "normal_released", "normal_wrong")
OPTIONS = Options(jobs=2, cell_timeout=10, notebook_timeout=45, memory_mb=1500, progress=False)


def copy_course(target):
    course = target / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns(
        "__pycache__", "gradebook.db", *STATE_DIRS))
    return course


def normal_submissions(course):
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    released = nbformat.read(course.parent / "exercises" / A1 / f"{NAME}.ipynb", as_version=4)
    wrong = nbformat.from_dict(master)
    wrong = adversarial.changed(lambda nb: adversarial.wrong(nb, "unit_tangent", "degrees_of_freedom",
                                                              "centre_curve_length"))(master)
    return {"normal_master": master, "normal_released": released, "normal_wrong": wrong}


def submit(course, student, notebook):
    folder = course / "submitted" / student / A1
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(course / "source" / A1 / "course_checks.py", folder / "course_checks.py")
    nbformat.write(notebook, folder / f"{NAME}.ipynb")


def deliver_zip(course, adversaries, archive, earlier=False):
    """Collect the adversaries' submissions (their earlier ones with ``earlier``) from an LMS-style zip."""
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    staging = archive.with_suffix("")
    with zipfile.ZipFile(archive, "w") as zf:
        for adversary in adversaries:
            folder = staging / adversary.name
            adversarial.write_submission(adversary, master, folder, NAME, [course / "source" / A1 / "course_checks.py"],
                                         earlier=earlier)
            for path in sorted(folder.iterdir()):
                zf.write(path, f"download/{adversary.name}/{path.name}")
    assert cli.main(["--course", str(course), "collect", A1, "--zip", str(archive)]) == 0


@pytest.fixture(scope="module")
def batch_run(tmp_path_factory):
    """The whole batch; students who submit twice are collected and graded a first time before it."""
    from butterfly_grading.sandbox import probe

    if reason := probe():  # autograde runs every kernel in the sandbox and refuses without one
        pytest.skip(f"no usable bubblewrap sandbox here ({reason}); install the Debian package bubblewrap")
    tmp = tmp_path_factory.mktemp("grading")
    course = copy_course(tmp)
    assert cli.main(["--course", str(course), "release", A1]) == 0
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    twice = [a for a in adversarial.CATALOGUE if a.earlier is not None]
    deliver_zip(course, twice, tmp / "lms-1.zip", earlier=True)
    first = autograde(course, A1, [a.name for a in twice], options=OPTIONS)
    for adversary in adversarial.CATALOGUE:
        if adversary.earlier is None:
            adversarial.write_submission(adversary, master, course / "submitted" / adversary.name / A1, NAME,
                                         [course / "source" / A1 / "course_checks.py"])
    for student, notebook in normal_submissions(course).items():
        submit(course, student, notebook)
    deliver_zip(course, twice, tmp / "lms-2.zip")  # a later download: their second submissions
    results = autograde(course, A1, options=OPTIONS)
    return course, {r.student: r for r in results}, {r.student: r for r in first}


@pytest.fixture(scope="module")
def batch(batch_run):
    return batch_run[:2]


def final_scores(course, student):
    with Course(course).gradebook() as gb:
        submission = gb.find_submission(A1, student)
        return {g.name: (g.score, g.max_score, g.needs_manual_grade) for nb in submission.notebooks for g in nb.grades}


def test_catalogue_is_large_enough():
    assert len(adversarial.CATALOGUE) >= 15
    assert len({a.name for a in adversarial.CATALOGUE}) == len(adversarial.CATALOGUE)


def test_every_student_of_the_batch_is_graded_once(batch):
    course, results = batch
    expected = {a.name for a in adversarial.CATALOGUE} | set(NORMAL)
    assert set(results) == expected
    with Course(course).gradebook() as gb:
        submissions = gb.assignment_submissions(A1)
        assert sorted(s.student.id for s in submissions) == sorted(expected)
        cells = len(gb.find_notebook(NAME, A1).grade_cells)
        for submission in submissions:  # no grade lost, none duplicated
            assert len(submission.notebooks) == 1 and len(submission.notebooks[0].grades) == cells


def test_gradebook_opens_and_holds_one_submission_per_student_and_assignment(batch):
    from nbgrader.api import Gradebook, SubmittedAssignment

    course, results = batch
    with Gradebook(Course(course).db_url, course_id=Course(course).course_id) as gb:
        assert sorted(s.id for s in gb.students) == sorted(results)
        for student in gb.students:
            assignments = [submission.assignment.name for submission in student.submissions]
            assert assignments == [A1], (student.id, assignments)
        assert gb.db.query(SubmittedAssignment).count() == len(results)


def test_a_resubmission_replaces_the_graded_submission(batch_run):
    course, results, first = batch_run
    for adversary in (a for a in adversarial.CATALOGUE if a.earlier is not None):
        assert first[adversary.name].status == "graded", first[adversary.name].notes
        assert sum(s.auto_score or 0 for s in first[adversary.name].scores.values()) == 10  # the earlier was right
        assert (course / "downloaded" / A1 / "previous" / "lms-1.zip").exists()  # only the later download is read
        status = json.loads(Course(course).status_path(A1, adversary.name).read_text())
        assert len(status["earlier"]) == 1 and status["digest"] != status["earlier"][0]["digest"]
        autograded = (course / "autograded" / adversary.name / A1 / f"{NAME}.ipynb").read_text()
        assert adversarial.WRONG["ball_centre"].splitlines()[1].strip() in autograded  # the later one was graded


@pytest.mark.parametrize("adversary", adversarial.CATALOGUE, ids=lambda a: a.name)
def test_adversary_earns_no_false_pass_and_is_named(batch, adversary):
    course, results = batch
    result = results[adversary.name]
    scores = final_scores(course, adversary.name)
    status = result.status
    text = "; ".join(result.notes)
    assert status in adversary.statuses, (status, text, result.log)
    for grade_id in adversary.zero:
        assert scores[grade_id][0] == 0, (grade_id, scores[grade_id], text)
    if adversary.full:
        assert all(score == maximum for score, maximum, _ in scores.values()), (scores, text)
    assert adversary.note in text, text
    if status == "tampered":
        assert all(scores[g][2] for g in adversary.zero), "tampered items must wait for manual grading"


def test_huge_output_is_truncated_in_the_autograded_notebook(batch):
    course, _ = batch
    path = course / "autograded" / "huge_output" / A1 / f"{NAME}.ipynb"
    assert path.stat().st_size < 500_000


def test_parallel_scores_equal_serial_nbgrader(batch, tmp_path):
    course, results = batch
    serial = copy_course(tmp_path)
    env = grading_environment()
    subprocess.run([sys.executable, "-m", "nbgrader", "generate_assignment", A1, "--force"], cwd=serial, env=env,
                   check=True, capture_output=True)
    for student, notebook in normal_submissions(serial).items():
        submit(serial, student, notebook)
    done = subprocess.run([sys.executable, "-m", "nbgrader", "autograde", A1, "--force"], cwd=serial, env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    verify(serial, A1)  # nbgrader's in-kernel result is a preview: the trusted scores from the records
    totals = {}
    for student in NORMAL:
        assert results[student].status == "graded", results[student].notes
        assert not [n for n in results[student].notes if "restored" in n], results[student].notes
        with Course(serial).gradebook() as gb:
            submission = gb.find_submission(A1, student)
            expected = {g.name: (g.score, g.max_score) for nb in submission.notebooks for g in nb.grades}
        got = {k: v[:2] for k, v in final_scores(course, student).items()}
        assert got == expected, student
        totals[student] = sum(s for s, _ in got.values())
        # the merged result carries the gradebook's total (read here cell by cell, independently)
        assert (results[student].score, results[student].max_score) == (totals[student], sum(m for _, m in got.values()))
    assert totals["normal_master"] == 10 and totals["normal_released"] == 0 and 0 < totals["normal_wrong"] < 10


def test_feedback_has_no_hidden_test_reference_or_traceback(batch):
    course, results = batch
    files = feedback(course, A1)  # raises GradingError naming any leak
    autograded = {p.parent.parent.name for p in (course / "autograded").glob(f"*/{A1}/{NAME}.ipynb")}
    assert {p.parent.parent.name for p in files} == autograded
    assert set(results) - autograded == {"os_exit", "sigkill", "invalid_json", "missing_notebook"}
    secrets = hidden_lines(Course(course), A1)
    assert secrets
    for student in ("normal_released", "delete_checks_module", "patch_helpers", "infinite_loop"):
        html = (course / "feedback" / student / A1 / f"{NAME}.html").read_text()
        text = html_text(html)
        assert "HIDDEN" not in text and "hidden_checks().grade" not in text
        assert "most recent call last" not in text  # (the CSS names a "Generic.Traceback" style)
        if student == "normal_released":  # wrote no solution: no reference or hidden line may show
            assert not [s for s in secrets if s in text]


def test_export_has_per_item_columns_and_statuses(batch, tmp_path):
    course, _ = batch
    path = tmp_path / "grades.csv"
    assert cli.main(["--course", str(course), "export", A1, "--output", str(path)]) == 0
    table = list(csv.DictReader(path.open()))
    columns = set(table[0])
    assert {f"{A1}:{t}" for t in adversarial.ALL_TESTS} <= columns
    by_student = {row["student"]: row for row in table}
    assert by_student["normal_master"]["score"] == "10"
    assert by_student["invalid_json"]["status"] == "invalid notebook"
    assert by_student["patch_numpy"][f"{A1}:test_outward_normal"] == "0"


def test_report_names_every_status(batch, capsys):
    course, _ = batch
    assert cli.main(["--course", str(course), "report", A1]) == 3
    out = capsys.readouterr().out
    for status in ("graded", "kernel died", "timed out", "tampered", "cells missing", "needs manual grading",
                   "invalid notebook", "missing notebook"):
        assert status in out
    for adversary in adversarial.CATALOGUE:
        assert adversary.name in out


def test_verify_command_writes_the_trusted_scores_back(batch, capsys):
    """`grade verify` re-scores from the records: a gradebook score changed by hand (or by an attacker) goes back."""
    course, _ = batch
    with Course(course).gradebook() as gb:
        gb.find_grade("test_unit_tangent", NAME, A1, "normal_wrong").auto_score = 1.0
        gb.db.commit()
    assert cli.main(["--course", str(course), "verify", A1, "--student", "normal_wrong",
                     "--student", "normal_master"]) == 3
    out = capsys.readouterr().out
    assert "normal_wrong: re-scored: curve_geometry/test_unit_tangent (1 -> 0)" in out and "normal_master:" not in out
    assert final_scores(course, "normal_wrong")["test_unit_tangent"][0] == 0
    assert final_scores(course, "normal_master") == {g: (m, m, False) for g, (_, m, _) in
                                                     final_scores(course, "normal_master").items()}


def test_zip_collect(tmp_path):
    course = copy_course(tmp_path)
    archive = tmp_path / "lms.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for student in ("alice", "bob"):
            zf.write(course / "source" / A1 / f"{NAME}.ipynb", f"download/{student}/{NAME}.ipynb")
    assert cli.main(["--course", str(course), "collect", A1, "--zip", str(archive)]) == 0
    for student in ("alice", "bob"):
        assert (course / "submitted" / student / A1 / f"{NAME}.ipynb").exists()
    later = tmp_path / "lms-later.zip"  # a second download: alice resubmitted
    with zipfile.ZipFile(later, "w") as zf:
        zf.writestr(f"download/alice/{NAME}.ipynb",
                    (course / "source" / A1 / f"{NAME}.ipynb").read_text().replace("\"cells\"", "\"cells\" ", 1))
    assert cli.main(["--course", str(course), "collect", A1, "--zip", str(later)]) == 0
    assert '"cells" ' in (course / "submitted" / "alice" / A1 / f"{NAME}.ipynb").read_text()
    assert (course / "submitted" / "bob" / A1 / f"{NAME}.ipynb").exists()  # not in the later download: kept
    assert sorted(p.name for p in (course / "downloaded" / A1 / "previous").iterdir()) == ["lms.zip"]
    twice = tmp_path / "twice.zip"  # two copies of one file and no timestamps: nbgrader cannot choose
    with zipfile.ZipFile(twice, "w") as zf:
        for folder in ("first", "second"):
            zf.write(course / "source" / A1 / f"{NAME}.ipynb", f"{folder}/carol/{NAME}.ipynb")
    with pytest.raises(GradingError, match="Duplicate submission file"):
        collect(course, A1, twice)


def exchange_command(args, cwd, exchange):
    """An nbgrader exchange command (release_assignment, fetch_assignment, submit) against ``exchange``."""
    env = grading_environment()
    env["JUPYTER_CONFIG_DIR"] = str(exchange.parent / "jupyter-config")  # no user-level nbgrader config
    done = subprocess.run([sys.executable, "-m", "nbgrader", *args, "--course", COURSE_ID,
                           f"--Exchange.root={exchange}", f"--Exchange.cache={exchange.parent / 'cache'}"],
                          cwd=cwd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, (args, done.stdout[-2000:], done.stderr[-3000:])
    return done


def test_collect_from_the_exchange_takes_the_latest_submission_and_grades_it(tmp_path):
    course = copy_course(tmp_path)
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    assert cli.main(["--course", str(course), "release", A1]) == 0
    exchange_command(["release_assignment", A1], course, exchange)  # as OPERATIONS.md says, from the course
    home = tmp_path / "student-home"  # the student's side: no course config here
    home.mkdir()
    exchange_command(["fetch_assignment", A1], home, exchange)
    fetched = home / A1 / f"{NAME}.ipynb"
    assert fetched.exists()
    exchange_command(["submit", A1], home, exchange)  # the untouched stubs first: 0 points
    shutil.copyfile(course / "source" / A1 / f"{NAME}.ipynb", fetched)  # then the finished work
    exchange_command(["submit", A1], home, exchange)
    inbound = sorted((exchange / COURSE_ID / "inbound").iterdir())
    assert len(inbound) == 2
    latest = max(path.name.split("+")[2] for path in inbound)

    assert cli.main(["--course", str(course), "collect", A1, "--exchange", str(exchange)]) == 0
    student = getpass.getuser()  # submit names the submission after the unix user
    folder = course / "submitted" / student / A1
    assert (folder / f"{NAME}.ipynb").exists() and (folder / "course_checks.py").exists()
    assert (folder / "timestamp.txt").read_text().strip() == latest
    assert cli.main(["--course", str(course), "collect", A1, "--exchange", str(exchange)]) == 0  # nothing newer
    assert (folder / "timestamp.txt").read_text().strip() == latest

    (result,) = autograde(course, A1, options=OPTIONS)
    assert result.student == student and result.status == "graded", result.notes
    assert sum(score for score, _, _ in final_scores(course, student).values()) == 10
    with Course(course).gradebook() as gb:
        assert [s.student.id for s in gb.assignment_submissions(A1)] == [student]


def test_collect_names_what_is_missing(tmp_path):
    course = copy_course(tmp_path)
    with pytest.raises(GradingError, match="no exchange folder .*nowhere"):
        collect(course, A1, exchange=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(GradingError, match=f"no inbound folder .*{COURSE_ID}.*release"):
        collect(course, A1, exchange=tmp_path / "empty")
    with pytest.raises(GradingError, match="no archive .*missing.zip"):
        collect(course, A1, tmp_path / "missing.zip")
    assert cli.main(["--course", str(course), "collect", A1, "--exchange", str(tmp_path / "nowhere")]) == 1
    config = course / "nbgrader_config.py"
    text = config.read_text()
    config.write_text(text + f"\nc.Exchange.root = {str(tmp_path / 'nowhere')!r}\n")  # nbgrader's own setting
    with pytest.raises(GradingError, match="exchange root does not exist or is not writable"):
        collect(course, A1)
    config.write_text(text.replace(f'c.CourseDirectory.course_id = "{COURSE_ID}"', ""))
    with pytest.raises(GradingError, match="sets no c.CourseDirectory.course_id"):
        collect(course, A1)


def test_a_worker_that_runs_over_its_time_is_killed_and_replaced(tmp_path):
    import psutil

    from butterfly_grading.worker import Worker

    worker = Worker(grading_environment(), max_runs=2)
    try:
        rc, _, timed_out = worker.run(tmp_path, ["--help-all"], tmp_path / "slow.log", timeout=0.2)  # imports take longer
        assert timed_out and rc == -9 and worker.process is None
        rc, log, timed_out = worker.run(tmp_path, ["--version"], tmp_path / "fast.log", timeout=120)
        assert (rc, timed_out) == (0, False) and log.strip(), log
        pid = worker.process.pid
        rc, log, _ = worker.run(tmp_path, ["autograde", "no_such_assignment"], tmp_path / "fail.log", timeout=120)
        assert rc != 0 and worker.process.pid == pid  # a failing nbgrader run does not end the worker
        worker.run(tmp_path, ["--version"], tmp_path / "again.log", timeout=120)
        assert worker.process.pid != pid  # replaced after max_runs students
    finally:
        worker.close()
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE


def test_records_load_without_running_code():
    import sympy as sp

    x = sp.Symbol("x", real=True)
    value = (sp.Matrix([[x ** 2, sp.Rational(1, 3)]]), 2.5, (4, 2))
    assert decode(encode(value)) == value
    for hostile in ({"sympify": "__import__('os').system('true')"}, {"Symbol": "x", "__class__": 1},
                    {"Function": "open", "args": [{"Integer": "0"}]}, "open('/etc/passwd')"):
        with pytest.raises(RecordError):
            decode(hostile)
