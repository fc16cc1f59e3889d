"""Files from students are untrusted input: the fault-injection catalogue of solution files and rig logs.

Every bad file goes through the command a lab TA runs (``butterfly-edu rig check``, ``rig plot``,
``rig fidelity``) as a subprocess: one line on stderr naming the culprit, exit code 1, no traceback,
no hang (each run has a timeout), and the command's peak memory (``os.wait4``) stays bounded.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.planning import PlanRequirements, nearly_level_constraint, periodic_orbit, plan_orbit
from butterfly_edu.solution import Solution, SolutionFileError, load_solution
from butterfly_edu.stabilization import OrbitalStabilizer

#: Peak resident memory a command may reach on any bad file (an import of the package and scipy is ~150 MB).
MEMORY_BOUND_MB = 400
#: No command may take longer than this on any file (a FIFO used to block forever).
TIMEOUT = 120
ROBOT = be.ButterflyRobot()
CHECK = ["rig", "check", "--rig-preset", "icra2015"]


#: Runs the command as its own child and reports that child's exit code and peak memory. Linux carries
#: a process's peak resident memory over exec, so a command forked straight from this (large) pytest
#: worker would report the worker's memory: it must be forked from a small process.
_MEASURE = """
import os, sys
report, args = sys.argv[1], sys.argv[2:]
pid = os.fork()
if pid == 0:
    os.execv(sys.executable, [sys.executable, "-m", "butterfly_edu.cli", *args])
_, status, usage = os.wait4(pid, 0)
with open(report, "w") as handle:
    handle.write(f"{os.waitstatus_to_exitcode(status)} {usage.ru_maxrss}")
"""


def run_command(args, timeout=TIMEOUT):
    """``python -m butterfly_edu.cli ARGS`` as a subprocess: (exit code, stdout, stderr, peak RSS in MB)."""
    out_path, err_path, report_path = (
        Path(os.environ.get("TMPDIR", "/tmp")) / f"untrusted-{os.getpid()}-{k}-{threading.get_ident()}"
        for k in ("out", "err", "report"))
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        process = subprocess.Popen([sys.executable, "-c", _MEASURE, str(report_path), *map(str, args)],
                                   stdout=out, stderr=err, stdin=subprocess.DEVNULL, start_new_session=True)
        timer = threading.Timer(timeout, lambda: os.killpg(process.pid, 9))
        timer.start()
        try:
            process.wait()
        finally:
            timer.cancel()
    stdout, stderr = out_path.read_text(errors="replace"), err_path.read_text(errors="replace")
    out_path.unlink()
    err_path.unlink()
    assert report_path.exists(), f"killed after {timeout} s (hung): {args}"
    code, peak_kb = map(int, report_path.read_text().split())
    report_path.unlink()
    return code, stdout, stderr, peak_kb / 1024


def assert_one_line_refusal(result, *culprits):
    code, stdout, stderr, peak = result
    assert code == 1, (code, stdout, stderr)
    assert "Traceback" not in stdout + stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for culprit in culprits:
        assert culprit in lines[0], lines[0]
    assert peak < MEMORY_BOUND_MB, f"peak memory {peak:.0f} MB"


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A valid icra2015 solution file and its JSON."""
    plan = plan_orbit(ROBOT, "nearly_level", PlanRequirements(mean_speed=1.8), scan=9)
    path = tmp_path_factory.mktemp("untrusted") / "plan.json"
    Solution.from_plan(ROBOT, plan, samples=120).save(path)
    return path, json.loads(path.read_text())


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def _edited(data, edit):
    copy = json.loads(json.dumps(data))
    edit(copy)
    return copy


# -- special and oversized files ---------------------------------------------------------------------
def test_dev_zero_symlink_is_refused_at_once(tmp_path):
    link = tmp_path / "plan.json"
    link.symlink_to("/dev/zero")
    assert_one_line_refusal(run_command([*CHECK, link]), str(link), "not a regular file (a character device)")


def test_fifo_does_not_block(tmp_path):
    fifo = tmp_path / "plan.json"
    os.mkfifo(fifo)
    assert_one_line_refusal(run_command([*CHECK, fifo], timeout=60), str(fifo), "not a regular file (a FIFO)")


def test_sparse_1gb_file_is_refused_before_reading(tmp_path):
    sparse = tmp_path / "plan.json"
    with open(sparse, "wb") as handle:
        handle.truncate(1 << 30)
    assert_one_line_refusal(run_command([*CHECK, sparse]), str(sparse), "larger than the limit")


def test_a_directory_is_refused(tmp_path):
    assert_one_line_refusal(run_command([*CHECK, tmp_path]), str(tmp_path), "not a regular file (a directory)")


def test_amplifying_file_of_30000_cosine_terms(good, tmp_path):
    """354 kB that used to take 3 GB and 10 s: refused on the length of the series, before any arithmetic."""
    _, data = good
    bad = _edited(data, lambda d: d["parameters"]["shape"].update(coefficients=[0.1] + [1e-9] * 29_999))
    path = _write(tmp_path, "amplifying.json", bad)
    assert 300_000 < path.stat().st_size < 400_000
    assert_one_line_refusal(run_command([*CHECK, path]), str(path), "parameters.shape.coefficients",
                            "at most 64")


# -- malformed content: every one a SolutionFileError naming the file and the field -----------------------
def _nan_mean_speed(d):
    d["orbit"]["mean_speed"] = float("nan")


BAD_CONTENT = [
    ("not UTF-8", lambda d: b"\xff\xfe{" + b"\x00" * 10, "not UTF-8"),
    ("deep JSON", lambda d: "[" * 200_000 + "]" * 200_000, "nested too deeply"),
    ("huge integer", lambda d: '{"schema": "butterfly-edu/solution", "version": ' + "9" * 5000 + "}", "not valid JSON"),
    ("NaN mean speed", _nan_mean_speed, "orbit.mean_speed"),
    ("wrong mean speed", lambda d: d["orbit"].update(mean_speed=3.0), "orbit.mean_speed"),
    ("infinite margin", lambda d: d["margins"].update(max_torque=float("inf")), "margins.max_torque"),
    ("phi_period 0", lambda d: d["orbit"].update(phi_period=0.0), "orbit.phi_period"),
    ("one-row table", lambda d: d["controller"].update({k: d["controller"][k][:1] for k in (
        "phi", "gains", "Theta", "Theta_1", "Theta_2", "Y")}), "controller.phi"),
    ("ball_radius 1e308", lambda d: d["parameters"].update(ball_radius=1e308), "parameters.ball_radius"),
    ("negative edge", lambda d: d["parameters"]["shape"].update(coefficients=[0.01, 0.05]), "parameters.shape"),
    ("huge encoder", lambda d: d["parameters"]["sensors"].update(encoder_counts=1e300), "sensors.encoder_counts"),
    ("spline degree", lambda d: d["parameters"].update(shape={"type": "periodic_spline", "knots": [0.0] * 20,
                                                             "coefficients": [0.1] * 20, "degree": 1e9}),
     "parameters.shape.degree"),
    ("ragged gains", lambda d: d["controller"]["gains"].__setitem__(2, [1.0]), "controller.gains"),
    ("controller grid", lambda d: d["controller"]["phi"].__setitem__(3, 0.5), "controller.phi"),
    ("too many rows", lambda d: d["orbit"].update(phi=[0.0] * 300_000), "orbit.phi"),
    ("margins not a dict", lambda d: d.update(margins=[1, 2]), "margins"),
    ("text family", lambda d: d["constraint"].update(family={"a": 1}), "constraint.family"),
    ("constraint parameters", lambda d: d["constraint"].update(family="fourier", parameters=[1e300] * 3),
     "constraint.parameters"),
]


def _bad_file(data, tmp_path, name, edit):
    made = edit(_edited(data, lambda d: None)) if name in ("not UTF-8", "deep JSON", "huge integer") else None
    if isinstance(made, bytes):
        path = tmp_path / "bad.json"
        path.write_bytes(made)
        return path
    if isinstance(made, str):
        return _write(tmp_path, "bad.json", made)
    return _write(tmp_path, "bad.json", _edited(data, edit))


@pytest.mark.parametrize("name, edit, field", BAD_CONTENT, ids=[c[0] for c in BAD_CONTENT])
def test_load_solution_raises_only_solution_file_error(good, tmp_path, name, edit, field):
    path = _bad_file(good[1], tmp_path, name, edit)
    with pytest.raises(SolutionFileError) as caught:
        load_solution(path)
    message = str(caught.value)
    assert message.startswith(str(path)) and field in message and "\n" not in message, message


@pytest.mark.parametrize("name, edit, field", [c for c in BAD_CONTENT if c[0] in (
    "deep JSON", "NaN mean speed", "phi_period 0", "one-row table", "ball_radius 1e308", "negative edge")],
    ids=["deep JSON", "NaN mean speed", "phi_period 0", "one-row table", "ball_radius 1e308", "negative edge"])
def test_rig_check_reports_bad_content_in_one_line(good, tmp_path, name, edit, field):
    path = _bad_file(good[1], tmp_path, name, edit)
    assert_one_line_refusal(run_command([*CHECK, path]), str(path), field)


# -- the pre-flight recomputes: the file's margins and parameters count for nothing ----------------------
def test_parameters_of_another_rig_are_refused(good):
    path, _ = good
    # no --rig-preset: the lab's default rig (ntnu2021) is not the file's icra2015
    assert_one_line_refusal(run_command(["rig", "check", path]), str(path), "field 'parameters.",
                            "the lab rig (ntnu2021)")


def test_a_lab_preset_file_is_the_rig(good, tmp_path):
    """``--rig-params`` (the lab's identified preset) is the rig; a file for other parameters is refused by field."""
    from butterfly_edu.rig.identify import save_preset_file

    path, _ = good
    lab = tmp_path / "lab.json"
    save_preset_file(ROBOT.params.replace(frame_inertia=1.6e-3, name="lab"), lab)
    assert_one_line_refusal(run_command(["rig", "check", path, "--rig-params", lab]), "parameters.frame_inertia",
                            "0.0016")


def test_a_bad_lab_configuration_is_one_line(good, tmp_path):
    path, _ = good
    lab = tmp_path / "lab.json"
    lab.write_text('{"schema": "butterfly-edu/preset", "version": 1, "parameters": {"name": "x"}}')
    assert_one_line_refusal(run_command(["rig", "check", path, "--rig-params", lab]), "lab rig's configuration",
                            str(lab), "parameters.shape")
    assert_one_line_refusal(run_command(["rig", "check", path, "--rig-preset", "mars2030"]), "unknown preset")


def test_controller_tables_must_be_the_plans(good, tmp_path):
    path, data = good
    bad = _write(tmp_path, "shifted.json", _edited(data, lambda d: d["controller"].update(
        Y=[1.1 * y for y in d["controller"]["Y"]])))
    assert_one_line_refusal(run_command([*CHECK, bad]), str(bad), "controller.Y is not the plan's")


def _normalised(text, path):
    return text.replace(str(path), "FILE")


def test_empty_or_false_margins_change_nothing(good, tmp_path):
    """``"margins": {}`` or flattering margins: the same report, word for word, as the honest file."""
    path, data = good
    empty = _write(tmp_path, "empty.json", _edited(data, lambda d: d.update(margins={})))
    false = _write(tmp_path, "false.json", _edited(data, lambda d: d.update(margins={
        "min_normal_force_ratio": -3.0, "max_friction_usage": 7.0, "max_torque": 9.0})))
    arguments = ["--duration", "2", "--seeds", "1", "--processes", "1"]
    reports = []
    for candidate in (path, empty, false):
        code, stdout, stderr, peak = run_command([*CHECK, candidate, *arguments])
        assert "Traceback" not in stderr and peak < MEMORY_BOUND_MB
        reports.append((code, _normalised(stdout + stderr, candidate)))
    # the honest file gets the rig's verdict (recomputed margins, then the rehearsal), whatever it is ...
    assert "margins recomputed" in reports[0][1] and "rehearsal" in reports[0][1], reports[0][1]
    # ... and so do the others, word for word; the rehearsal's wall time is the only thing that may differ
    strip = lambda text: [line for line in text.splitlines() if not line.startswith("rehearsal")]  # noqa: E731
    assert strip(reports[1][1]) == strip(reports[0][1]) == strip(reports[2][1])
    assert reports[0][0] == reports[1][0] == reports[2][0]


def test_a_plan_that_loses_contact_is_refused_whatever_its_margins_say(good, tmp_path):
    orbit = periodic_orbit(ROBOT, nearly_level_constraint(ROBOT, 0.03), mean_speed=4.0)
    assert orbit.margins["min_normal_force_ratio"] < 0  # the premise: this orbit lifts the ball off
    controller = OrbitalStabilizer.design(ROBOT, orbit, samples=60)
    solution = Solution.from_orbit(ROBOT, "nearly_level", (0.03,), orbit, controller)
    solution.margins = dict(good[1]["margins"])  # the honest file's (good) margins
    path = tmp_path / "liftoff.json"
    solution.save(path)
    code, stdout, stderr, peak = run_command([*CHECK, path])
    assert code == 1 and "Traceback" not in stderr, stdout + stderr
    assert "REFUSED: the plan's normal force ratio" in stderr and "contact lost" in stderr
    assert stderr.strip().splitlines()[-1] == "not ready for the rig"


# -- rig logs ------------------------------------------------------------------------------------------------
def _text_log(rows):
    return "\n".join(["\x1b[32mScript started\x1b[0m"] + [
        f"[inf] t={t},torque=0.01,theta={theta},phi=0,dtheta=0,dphi=0,x=0.001,y=0.085" for t, theta in rows])


@pytest.mark.parametrize("name, rows, culprit", [
    ("nan.txt", [(5 + k * 1e-3, k * 1e-3) for k in range(40)] + [(5.05, "nan")], "line 42: theta = nan"),
    ("order.txt", [(5 + k * 1e-3, k * 1e-3) for k in range(40)] + [(5.01, 0.05)], "line 42: time t = 5.01 s goes back"),
])
def test_text_logs_with_nan_or_time_out_of_order_are_refused(tmp_path, name, rows, culprit):
    path = _write(tmp_path, name, _text_log(rows))
    assert_one_line_refusal(run_command(["rig", "fidelity", path]), str(path), culprit)


def test_text_log_from_dev_zero_is_refused(tmp_path):
    link = tmp_path / "log.txt"
    link.symlink_to("/dev/zero")
    assert_one_line_refusal(run_command(["rig", "identify", link]), str(link), "not a regular file")


def test_run_logs_truncated_pickled_or_inflating(tmp_path):
    import zipfile

    truncated = tmp_path / "cut.npz"
    np.savez(truncated, t=np.arange(10.0))
    truncated.write_bytes(truncated.read_bytes()[:200])
    pickled = tmp_path / "pickle.npz"
    np.savez(pickled, meta=np.array(json.dumps({})), t=np.array([{"a": 1}], dtype=object))
    inflating = tmp_path / "bomb.npz"  # 200 MB of zeros in a ~0.2 MB archive, streamed: never in memory here
    with zipfile.ZipFile(inflating, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        with archive.open("t.npy", "w", force_zip64=True) as member:
            for _ in range(200):
                member.write(bytes(1 << 20))
    assert inflating.stat().st_size < 2 << 20
    no_meta = tmp_path / "nometa.npz"
    np.savez(no_meta, t=np.arange(5.0))
    for path, culprit in ((truncated, "not a readable .npz archive"), (pickled, "cannot be read"),
                          (inflating, "unpacks to"), (no_meta, "meta")):
        assert_one_line_refusal(run_command(["rig", "plot", path, "--out", tmp_path / "x.png"]), str(path), culprit)
