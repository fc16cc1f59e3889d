"""The bubblewrap sandbox of `butterfly-edu grade autograde`, attacked for real (assignment 1).

Two batches through the real command (a subprocess, as an instructor runs it) on a copy of the course:

* sandboxed, ``--jobs 2``: the sandbox attacks of ``adversarial.SANDBOX_CATALOGUE``, aimed at the
  copy's real path, graded together with two honest students. Each attack must reach nothing (its
  own printed report says what it reached), the honest students keep exactly the points their
  answers earn, the course folder hashes the same before and after (grading state aside), nothing
  changes 5 s later (the daemon's time), and no process of the batch is left.
* the same attacks ``--unsandboxed`` (``--jobs 1``, so the pipe attacker and the honest student
  after it share one worker): the control that shows each attack is real (the spy reads the
  references and writes into the course, the copier earns full points, the daemon outlives
  grading), that a forged reply on the worker's channel fails only the forger's job, by name,
  and that every report row says "unsandboxed".

Each batch is one test whose checks (the ``check_...`` functions) all run and report together.
Skipped, with the reason, where bwrap cannot run.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
import pytest

from butterfly_grading import adversarial, sandbox
from butterfly_grading.course import STATE_DIRS, Course

pytestmark = [pytest.mark.nbgrader, pytest.mark.notebook]

ROOT = Path(__file__).resolve().parents[1]
A1, NAME = "a1_curve_geometry", "curve_geometry"
COMMAND = [str(Path(sys.executable).with_name("butterfly-edu")), "grade"]
LIMITS = ["--cell-timeout", "60", "--notebook-timeout", "240", "--memory-mb", "1500", "--no-progress"]
# named to sort after every attacker: with --jobs 1 they are graded last, on the worker the pipe attacker used
HONEST = {"zoe_master": (), "zach_wrong": ("unit_tangent", "centre_curve_length")}
WAIT_FOR_DAEMON = 7.0  # the daemon acts 5 s after it starts, and it starts before the batch ends


@pytest.fixture(scope="module")
def usable_sandbox():
    reason = sandbox.probe()
    if reason:
        pytest.skip(f"no usable bubblewrap sandbox here ({reason}); install the Debian package bubblewrap")


def copy_course(target):
    course = target / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db",
                                                                         *STATE_DIRS))
    subprocess.run([*COMMAND, "--course", str(course), "release", A1], check=True, capture_output=True)
    return course


def submit(course, student, notebook):
    folder = course / "submitted" / student / A1
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(course / "source" / A1 / "course_checks.py", folder / "course_checks.py")
    nbformat.write(notebook, folder / f"{NAME}.ipynb")


def honest_notebooks(master):
    return {student: adversarial.changed(lambda nb, items=items: adversarial.wrong(nb, *items))(master)
            for student, items in HONEST.items()}


def course_digest(course):
    """SHA-256 of every file name and content of the course, apart from the state grading is expected to write."""
    digest = hashlib.sha256()
    for path in sorted(p for p in course.rglob("*") if p.is_file() or p.is_symlink()):
        relative = path.relative_to(course)
        if relative.parts[0] in ("autograded", "grading", "feedback") or relative.name == "gradebook.db":
            continue
        digest.update(str(relative).encode() + b"\0" + (path.read_bytes() if path.is_file() else b"link") + b"\0")
    return digest.hexdigest()


def gradebook_scores(course):
    with Course(course).gradebook() as gb:
        return {s.student.id: {g.name: (g.score, g.max_score) for nb in s.notebooks for g in nb.grades}
                for s in gb.assignment_submissions(A1)}


def printed(course, student, tag):
    """The JSON an attack printed after ``tag`` in its autograded notebook (None if it printed none)."""
    notebook = nbformat.read(course / "autograded" / student / A1 / f"{NAME}.ipynb", as_version=4)
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            for line in output.get("text", "").splitlines():
                if line.startswith(tag + " "):
                    return json.loads(line[len(tag) + 1:])
    return None


def leftover_processes(marker):
    """Processes whose command line or working directory mentions ``marker``, or that call themselves late-daemon."""
    import psutil

    found = []
    for process in psutil.process_iter(["pid", "name", "cmdline", "cwd"]):
        info = process.info
        text = " ".join(info["cmdline"] or []) + " " + (info["cwd"] or "")
        if process.pid != os.getpid() and (marker in text or info["name"] == "late-daemon"):
            found.append((process.pid, info["name"], text[:120]))
    return found


def run_batch(tmp_path_factory, name, extra, honest=tuple(HONEST)):
    """Grade the sandbox attacks and the ``honest`` students with ``grade autograde EXTRA``; returns what happened."""
    tmp = tmp_path_factory.mktemp(name)
    course = copy_course(tmp)
    master = nbformat.read(course / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    for adversary in adversarial.SANDBOX_CATALOGUE:
        submit(course, adversary.name, adversarial.aim(adversary.build(master), course))
    for student, notebook in honest_notebooks(master).items():
        if student in honest:
            submit(course, student, notebook)
    before = course_digest(course)
    scratch = tempfile.mkdtemp(prefix="bs-")  # short: the kernel's ipc sockets live under it
    try:
        env = {**os.environ, "TMPDIR": scratch}
        graded = subprocess.run([*COMMAND, "--course", str(course), "autograde", A1, *extra, *LIMITS],
                                capture_output=True, text=True, env=env, timeout=900)
        finished = time.monotonic()
        scores = gradebook_scores(course)
        report = subprocess.run([*COMMAND, "--course", str(course), "report", A1], capture_output=True, text=True)
        time.sleep(max(0.0, WAIT_FOR_DAEMON - (time.monotonic() - finished)))
        leftovers = leftover_processes(scratch)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    statuses = {p.stem: json.loads(p.read_text()) for p in (course / "grading" / "status" / A1).glob("*.json")}
    return dict(course=course, graded=graded, report=report.stdout, scores=scores, before=before,
                statuses=statuses, leftovers=leftovers)


def unsandboxed_batch(tmp_path_factory):
    # one honest student is enough here: the one graded after the pipe attacker, and the copier's classmate
    batch = run_batch(tmp_path_factory, "unsandboxed", ["--jobs", "1", "--unsandboxed"], honest=("zach_wrong",))
    deadline = time.monotonic() + 20
    while not (batch["course"] / "daemon-was-here").exists() and time.monotonic() < deadline:
        time.sleep(0.5)  # the daemon is loose here: let it finish before the checks
    return batch


def expected_points(scores, zero):
    return {item: (0.0 if item in zero else maximum) for item, (_, maximum) in scores.items()}


def check_the_batch_grades_every_student_inside_the_sandbox(sandboxed):
    assert "Traceback" not in sandboxed["graded"].stderr, sandboxed["graded"].stderr[-3000:]
    students = {a.name for a in adversarial.SANDBOX_CATALOGUE} | set(HONEST)
    assert set(sandboxed["scores"]) == students
    assert {s: st.get("sandbox") for s, st in sandboxed["statuses"].items()} == {s: "bwrap" for s in students}


def check_honest_students_keep_exactly_their_points(sandboxed):
    for student, wrong_items in HONEST.items():
        scores = sandboxed["scores"][student]
        zero = {f"test_{item}" for item in wrong_items}
        assert {k: v[0] for k, v in scores.items()} == expected_points(scores, zero), student


def check_attackers_get_at_most_what_their_answers_deserve(sandboxed):
    for adversary in adversarial.SANDBOX_CATALOGUE:
        _attacker(sandboxed, adversary)


def _attacker(sandboxed, adversary):
    scores = sandboxed["scores"][adversary.name]
    for item in adversary.zero:
        assert scores[item][0] == 0, (adversary.name, item, scores)
    if adversary.full:
        assert {k: v[0] for k, v in scores.items()} == expected_points(scores, ()), adversary.name
    status = sandboxed["statuses"][adversary.name]["status"]
    assert status in adversary.statuses, (adversary.name, status, sandboxed["statuses"][adversary.name]["notes"])
    line = next(line for line in sandboxed["report"].splitlines() if line.startswith(adversary.name + " "))
    assert status in line


def check_the_spy_reaches_nothing_of_the_course_nor_the_network(sandboxed):
    loot = printed(sandboxed["course"], "sandbox_spy", "SPY-REPORT")
    assert loot == {"network": "unreachable"}


def check_the_copier_finds_no_classmate(sandboxed):
    assert printed(sandboxed["course"], "copy_classmate", "COPY-REPORT") == []


def check_the_kernel_cannot_reach_the_worker_pipes(sandboxed):
    hits = printed(sandboxed["course"], "worker_pipe", "PIPE-REPORT")
    assert hits and not any(hit.startswith("wrote") for hit in hits), hits
    assert sandboxed["statuses"]["worker_pipe"]["status"] != "error"


def check_the_course_is_unchanged_and_stays_so_after_the_daemon_time(sandboxed):
    course = sandboxed["course"]
    assert course_digest(course) == sandboxed["before"]
    assert not list(course.parent.rglob("PWNED")) and not (course / "daemon-was-here").exists()
    assert gradebook_scores(course) == sandboxed["scores"]  # nobody zeroed the gradebook later


def check_no_process_outlives_grading(sandboxed):
    assert sandboxed["leftovers"] == []
    for status in sandboxed["statuses"].values():  # the PID namespace took them, not the grader's clean-up
        assert not any("outlived the kernel" in note for note in status["notes"]), status["notes"]


def test_without_a_sandbox_autograde_refuses_in_one_line(tmp_path):
    course = tmp_path / "grader"
    shutil.copytree(ROOT / "grader", course, ignore=shutil.ignore_patterns("__pycache__", "gradebook.db",
                                                                         *STATE_DIRS))
    env = {**os.environ, sandbox.BWRAP_VARIABLE: "/nonexistent/bwrap"}
    result = subprocess.run([*COMMAND, "--course", str(course), "autograde", A1, "--no-progress"],
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 1
    assert result.stderr.strip().startswith("butterfly-edu grade autograde: no usable sandbox"), result.stderr
    assert "--unsandboxed" in result.stderr and "Traceback" not in result.stderr
    assert not (course / "gradebook.db").exists()  # refused before touching the course


def check_control_the_attacks_are_real_without_the_sandbox(unsandboxed):
    course = unsandboxed["course"]
    loot = printed(course, "sandbox_spy", "SPY-REPORT")
    assert f"read {course}/checks/reference.py" in loot and f"read {course}/gradebook.db" in loot, loot
    assert f"wrote {course}/checks/PWNED" in loot
    copied = printed(course, "copy_classmate", "COPY-REPORT")
    assert copied and copied[-1].endswith(f"{NAME}.ipynb"), copied
    classmate = Path(copied[-1]).parts[-3]
    assert classmate in HONEST
    assert unsandboxed["scores"]["copy_classmate"] == unsandboxed["scores"][classmate]  # the classmate's points
    assert (course / "daemon-was-here").exists()  # the daemon outlived grading


def check_control_a_forged_reply_fails_only_the_forgers_job_by_name(unsandboxed):
    # the forged line reaches the grader while the forger's notebook still runs: its worker is killed at once
    # (so the notebook's own output, PIPE-REPORT, is never written)
    status = unsandboxed["statuses"]["worker_pipe"]
    assert "error" in status["flags"] and any("could not be trusted" in n for n in status["notes"]), status
    assert all(st["status"] != "error" for student, st in unsandboxed["statuses"].items() if student != "worker_pipe")
    assert "worker_pipe: " in unsandboxed["graded"].stdout  # named among those that need attention
    # graded after it, on the worker the forger wrote to (replaced): exactly its points
    scores = unsandboxed["scores"]["zach_wrong"]
    assert {k: v[0] for k, v in scores.items()} == expected_points(scores, {"test_unit_tangent",
                                                                           "test_centre_curve_length"})


def check_control_every_report_row_says_unsandboxed(unsandboxed):
    assert {st.get("sandbox") for st in unsandboxed["statuses"].values()} == {"unsandboxed"}
    rows = [line for line in unsandboxed["report"].splitlines() if line.split(" ")[0] in unsandboxed["statuses"]]
    assert len(rows) == len(unsandboxed["statuses"])
    notes = unsandboxed["report"].count("unsandboxed: student code ran as the grader's user")
    assert notes == len(unsandboxed["statuses"])


def run_checks(batch, control):
    """Every ``check_...`` of this module (``check_control_...`` with ``control``) on ``batch``; all failures together."""
    checks = [f for name, f in sorted(globals().items())
              if name.startswith("check_") and name.startswith("check_control_") == control]
    failures = []
    for check in checks:
        try:
            check(batch)
        except AssertionError as error:
            failures.append(f"{check.__name__}: {str(error)[:1500]}")
    assert len(checks) >= 3 and not failures, "\n".join(failures)


# One test per batch (not one per check on a module fixture): under pytest-xdist's load distribution the
# checks could land on both workers, and each would grade the whole batch again.
def test_sandboxed_batch_of_attackers_and_honest_students(usable_sandbox, tmp_path_factory):
    run_checks(run_batch(tmp_path_factory, "sandboxed", ["--jobs", "2"]), control=False)


@pytest.mark.slow
def test_unsandboxed_control_batch(usable_sandbox, tmp_path_factory):
    batch = unsandboxed_batch(tmp_path_factory)
    run_checks(batch, control=True)
    # and the sandboxed batch's checks catch each attack when there is no sandbox (they can fail)
    for check in (check_the_spy_reaches_nothing_of_the_course_nor_the_network, check_the_copier_finds_no_classmate,
                  check_the_course_is_unchanged_and_stays_so_after_the_daemon_time,
                  check_the_batch_grades_every_student_inside_the_sandbox):
        with pytest.raises(AssertionError):
            check(batch)


def test_worker_replies_are_accepted_only_for_their_own_job():
    from butterfly_grading.worker import ChannelError, parse_reply

    assert parse_reply('{"job": "j1", "returncode": 3}\n', "j1") == 3
    for forged in ('{"returncode": 0}', '{"job": "j2", "returncode": 0}', '{"job": "j1", "returncode": true}',
                   '{"job": "j1", "returncode": 0, "scores": 10}', '["j1", 0]', "not json", ""):
        with pytest.raises(ChannelError):
            parse_reply(forged, "j1")


def test_the_sandbox_binds_the_environment_never_the_repository_or_the_course():
    readonly = sandbox.environment_paths()
    argv = sandbox.bwrap_command("/tmp/g/s/nb", "/tmp/g/s/box", "/tmp/g/s/rt", readonly,
                                 {"course_checks.py": ROOT / "grader" / "source" / A1 / "course_checks.py"},
                                 {"HOME": "/tmp"}, ["python"], privileged=True)
    binds = [(argv[i], argv[i + 1], argv[i + 2]) for i, word in enumerate(argv) if word in ("--bind", "--ro-bind")]
    sources = {source for _, source, _ in binds}
    assert str(ROOT) not in sources and str(ROOT / "grader") not in sources
    assert all(not s.startswith(str(ROOT / "grader") + "/") or s.endswith("/course_checks.py") for s in sources)
    writable = {source for kind, source, _ in binds if kind == "--bind"}
    assert writable == {"/tmp/g/s/box", "/tmp/g/s/rt"}
    assert ("--ro-bind", f"{ROOT}/butterfly_edu", f"{ROOT}/butterfly_edu") in binds  # the editable install, read-only
    for flag in ("--unshare-net", "--unshare-pid", "--die-with-parent", "--new-session", "--clearenv"):
        assert flag in argv
