"""The rig adapter's seams: the back-end registry (open_rig), the Rig's declared capabilities, the status line,
and the fidelity study's rolling model on the shared terms."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.rig import ReplayRig, Rig, RigError, RigSpec, SimRig, UdpRig, load_log, run_loop
from butterfly_edu.rig.backends import BACKENDS, backend_usages, find_backend, open_rig, register_backend
from butterfly_edu.rig.base import Measurement
from butterfly_edu.rig.fidelity import RollingModel
from butterfly_edu.rig.loop import orbit_start_state

RELAXED = 0.5  # controller deadline: lock-step runs judge behaviour, not this machine's load


def butterfly_edu_command(*args, timeout=120):
    """``butterfly-edu ARGS`` as a user runs it (the venv's entry point), with its output."""
    exe = os.path.join(os.path.dirname(sys.executable), "butterfly-edu")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=timeout)


# -- the registry ---------------------------------------------------------------------------
def test_each_scheme_opens_its_back_end(solution, tmp_path):
    twin = open_rig("sim", solution, seed=3)
    assert type(twin) is SimRig and not twin.spec.realtime
    assert np.allclose(twin.state, orbit_start_state(solution), atol=1e-9)  # starts on the solution's orbit
    assert twin.robot.params == solution.robot.params
    realtime = open_rig("sim-realtime", solution)
    assert type(realtime) is SimRig and realtime.spec.realtime
    bare = open_rig("sim", robot="ntnu2021", initial_state=(0.0, 0.1, 0.0, 0.0))
    assert bare.robot.params.name == "ntnu2021" and math.isclose(bare.state[1], 0.1, abs_tol=1e-9)

    udp = open_rig("udp://127.0.0.1:9123", solution, key=b"")  # not opened: no socket yet
    assert type(udp) is UdpRig and udp.address == ("127.0.0.1", 9123) and not udp.is_open
    assert udp.spec.name == "udp://127.0.0.1:9123" and udp.spec.realtime
    assert np.allclose(udp.initial_state, orbit_start_state(solution))

    log = tmp_path / "run.npz"
    run_loop(open_rig("sim", solution), solution, 0.05, deadline=RELAXED, log_path=log)
    replay = open_rig(f"replay:{log}")
    assert type(replay) is ReplayRig and replay.samples == 50
    assert replay.read().encoder == load_log(log)[0]["encoder"][0]


@pytest.mark.parametrize("url, words", [
    ("tcp://10.0.0.2:9000", ["unknown rig 'tcp://10.0.0.2:9000'", "sim, sim-realtime, udp://HOST:PORT, replay:LOG"]),
    ("simulator", ["unknown rig 'simulator'", "known rigs are"]),
    ("", ["a rig must be named"]),
    ("udp:", ["needs an address", "udp://HOST:PORT"]),
    ("udp://localhost", ["must look like udp://HOST:PORT"]),
    ("udp://localhost:http", ["port 'http' is not a number"]),
    ("sim:fast", ["sim takes no address"]),
])
def test_a_bad_rig_name_is_one_line_naming_it(url, words):
    with pytest.raises(RigError) as caught:
        open_rig(url)
    message = str(caught.value)
    assert "\n" not in message and all(word in message for word in words), message


def test_a_registered_back_end_is_opened_by_name_and_listed():
    made = []

    def opener(address, solution, seed, **options):
        made.append((address, solution, seed, options))
        return SimRig(seed=seed)

    try:
        register_backend("bench", opener, "bench:NAME", "a test bench", takes_address=True)
        assert backend_usages()[-1] == "bench:NAME"
        rig = open_rig("bench:left", seed=7, gain=2)
        assert type(rig) is SimRig and made == [("left", None, 7, {"gain": 2})]
        assert find_backend("bench:x")[0].summary == "a test bench"
    finally:
        del BACKENDS["bench"]
    with pytest.raises(ValueError, match="without ':'"):
        register_backend("a:b", opener)


def test_rig_run_help_lists_the_registry_and_a_bad_rig_exits_2(solution_path):
    help_text = butterfly_edu_command("rig", "run", "--help").stdout
    flat = " ".join(help_text.split())
    for entry in BACKENDS.values():
        assert entry.usage in flat.replace("- ", "-") and entry.summary.split()[0] in flat
    result = butterfly_edu_command("rig", "run", str(solution_path), "--rig", "serial:/dev/ttyS0")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        "butterfly-edu rig run: error: --rig: unknown rig 'serial:/dev/ttyS0' (scheme 'serial'): known rigs are "
        + ", ".join(backend_usages())]


def test_rig_run_refuses_a_solution_planned_for_another_rig(solution_path):
    """On a real rig (udp://) the file's parameters must be the lab rig's, as for rig check; one line, exit 2."""
    command = ("rig", "run", str(solution_path), "--rig", "udp://127.0.0.1:9", "--duration", "0.1")
    refused = butterfly_edu_command(*command, "--rig-preset", "ntnu2021")
    assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr
    [line] = refused.stderr.strip().splitlines()
    assert line.startswith(f"butterfly-edu rig run: error: {solution_path}: planned for other parameters than "
                           "the lab rig (ntnu2021): field 'parameters.") and line.endswith("(--any-preset runs it anyway)")
    # The rig's own preset, or the override, go on to the network (nothing listens on port 9).
    for extra in (("--rig-preset", "icra2015"), ("--rig-preset", "ntnu2021", "--any-preset")):
        went_on = butterfly_edu_command(*command, *extra)
        assert went_on.returncode == 1 and "no answer from the rig" in went_on.stdout, went_on.stdout + went_on.stderr
        assert "planned for other parameters" not in went_on.stderr and "Traceback" not in went_on.stderr


# -- capabilities -----------------------------------------------------------------------------
class MinimalRig(Rig):
    """A lock-step rig with only the required methods: the frame held still, the ball seen at phi = 0.3 always."""

    def __init__(self):
        super().__init__(RigSpec("minimal", 1e-3, 0.1, 8192, 100.0, 0.0, realtime=False))
        self.time, self.seq, self.commands = 0.0, 0, []

    def read(self):
        self.seq += 1
        frame = int(self.time * 100) + 1
        return Measurement(self.seq, self.time, 0, frame, True, 0.08 * math.sin(0.3), 0.08 * math.cos(0.3),
                           (frame - 1) / 100, 0.0, 0)

    def _send(self, torque):
        self.commands.append(torque)

    def advance(self, dt):
        self.time += dt

    def now(self):
        return self.time


def test_the_base_rig_declares_the_optional_capabilities():
    rig = MinimalRig()
    assert (rig.robot, rig.has_true_state, rig.state, rig.ball_on, rig.fall_reason) == (None, False, None, None, None)
    twin = SimRig("icra2015")
    assert twin.has_true_state and twin.ball_on is True and twin.fall_reason is None
    assert isinstance(twin.robot, be.ButterflyRobot) and len(twin.state) == 4
    assert not UdpRig("127.0.0.1", 9, key=b"").has_true_state


def test_a_rig_without_optional_capabilities_runs_the_loop(solution, tmp_path):
    rig = MinimalRig()
    seen = []
    log_path = tmp_path / "minimal.npz"
    report = run_loop(rig, lambda theta, phi, theta_d, phi_d: seen.append(phi) or 0.02, 0.2, deadline=RELAXED,
                      log_path=log_path)
    assert report.ok and report.cycles == 200, report.reason
    assert report.extra["fall_reason"] is None
    arrays, meta = load_log(log_path)
    assert np.all(np.isnan(arrays["true_state"]))  # no truth declared: none logged
    assert meta["fall_reason"] is None
    assert len(seen) > 150 and abs(np.median(seen) - 0.3) < 0.02  # the estimator worked without rig.robot
    assert rig.commands[-1] == 0.0 and 0.02 in rig.commands  # commanded, then stopped safe


def test_the_loop_logs_the_true_state_of_a_twin_and_its_fall_reason(solution, tmp_path):
    log_path = tmp_path / "twin.npz"
    twin = open_rig("sim", solution, seed=1)
    run_loop(twin, solution, 0.05, deadline=RELAXED, log_path=log_path)
    truth = load_log(log_path)[0]["true_state"]
    assert np.all(np.isfinite(truth)) and np.allclose(truth[0], orbit_start_state(solution), atol=1e-9)

    thrown = open_rig("sim", solution, seed=1)
    report = run_loop(thrown, lambda *state: 0.1, 1.0, deadline=RELAXED)  # full torque throws the ball off
    assert not report.ok and thrown.ball_on is False
    assert report.extra["fall_reason"] == thrown.fall_reason and thrown.fall_reason.split()[0] in ("slip", "contact")


# -- the status line -------------------------------------------------------------------------
def test_rig_run_first_status_line_has_no_nan(solution_path):
    result = butterfly_edu_command("rig", "run", str(solution_path), "--rig", "sim", "--duration", "1",
                                   "--deadline", str(RELAXED))
    assert result.returncode == 0, result.stdout + result.stderr
    lines = [line.strip() for line in result.stdout.replace("\r", "\n").splitlines() if line.strip()]
    status = [line for line in lines if line.startswith("t ")]
    assert len(status) >= 9, lines  # one per 0.1 s of the 1 s run
    assert all("nan" not in line.lower() and "--" not in line for line in status), status
    first = status[0].split()
    assert first[first.index("phi") + 1] != "--" and abs(float(first[first.index("phi") + 1])) < 0.5
    assert any(line.startswith("run completed") for line in lines)


# -- the fidelity study on the shared terms ------------------------------------------------------
def old_fidelity_terms(model, theta, p, theta_d, p_d):
    """RollingModel.terms as it was written before it used butterfly_edu.terms (the reference)."""
    pr = model.params
    m, J_b, g = pr.mass, model.ball_inertia, pr.gravity
    geo = model.geometry(p)
    rx, ry, tx, ty = geo["rho_x"], geo["rho_y"], geo["tau_x"], geo["tau_y"]
    s_p, s_pp, k, k_p = geo["s_p"], geo["s_pp"], geo["k"], geo["k_p"]
    rdt = rx * tx + ry * ty
    rct = rx * ty - ry * tx
    M11 = m * (rx * rx + ry * ry) + J_b + pr.frame_inertia
    M12 = m * rct * s_p - J_b * k
    M22 = m * s_p * s_p + J_b * k * k
    dM11 = 2 * m * rdt * s_p
    dM12 = -m * geo["kappa"] * rdt * s_p * s_p + m * rct * s_pp - J_b * k_p
    dM22 = 2 * m * s_p * s_pp + 2 * J_b * k * k_p
    c1 = dM11 * theta_d * p_d + dM12 * p_d * p_d
    c2 = -0.5 * dM11 * theta_d * theta_d + 0.5 * dM22 * p_d * p_d
    sin_t, cos_t = np.sin(theta), np.cos(theta)
    G1 = m * g * (cos_t * rx - sin_t * ry)
    G2 = m * g * s_p * (sin_t * tx + cos_t * ty)
    return M11, M12, M22, c1, c2, G1, G2


@pytest.mark.parametrize("variant", ["centre", "edge"])
@pytest.mark.parametrize("preset", ["icra2015", "ntnu2021"])
def test_fidelity_terms_equal_the_old_formula(variant, preset):
    rng = np.random.default_rng(5)
    n = 400
    theta, p = rng.uniform(-math.pi, math.pi, n), rng.uniform(-math.pi, math.pi, n)
    theta_d, p_d = rng.uniform(-5, 5, n), rng.uniform(-8, 8, n)
    model = RollingModel(be.preset(preset), variant)
    for ball_inertia in (model.params.ball_inertia, model.params.ball_inertia * rng.uniform(0.5, 2.0, n)):
        model.ball_inertia = ball_inertia  # a scalar, then an array broadcast with the states
        new = model.terms(theta, p, theta_d, p_d)[:7]
        old = old_fidelity_terms(model, theta, p, theta_d, p_d)
        for name, a, b in zip(("M11", "M12", "M22", "c1", "c2", "G1", "G2"), new, old):
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b))), (variant, name)


def test_centre_variant_accelerations_are_the_robot_models():
    """The centre variant in (theta, p) against ButterflyRobot.forward_dynamics in (theta, phi), a different
    coordinate and geometry path: theta_dd does not depend on the coordinate, and phi_dd = (s_p p_dd + s_pp p_d^2
    - s_phiphi phi_d^2) / s_phi by the chain rule of s(p) = s(phi)."""
    params = be.preset("ntnu2021")
    robot = be.ButterflyRobot(params)
    model = RollingModel(params, "centre")
    for theta, phi, theta_d, phi_d, u in [(0.1, 0.3, 0.5, 1.0, 0.01), (-2.0, 2.5, -1.0, 4.0, -0.05),
                                          (3.0, -1.2, 0.0, 0.0, 0.0)]:
        point = robot.curve.at_phi(phi)
        p, s_phi = float(point.p), float(point.s_phi)
        geo = model.geometry(np.array([p]))
        s_p, s_pp = float(geo["s_p"][0]), float(geo["s_pp"][0])
        p_d = phi_d * s_phi / s_p
        theta_dd, p_dd = (float(a[0]) for a in model.accelerations(theta, np.array([p]), theta_d, np.array([p_d]), u))
        reference = robot.forward_dynamics([theta, phi], [theta_d, phi_d], u)
        assert math.isclose(theta_dd, float(reference[0]), rel_tol=1e-7, abs_tol=1e-9)
        s_dd = s_p * p_dd + s_pp * p_d * p_d
        phi_dd = (s_dd - float(point.s_phiphi) * phi_d * phi_d) / s_phi
        assert math.isclose(phi_dd, float(reference[1]), rel_tol=1e-6, abs_tol=1e-8)


def test_orbit_start_state_is_on_the_planned_orbit(solution):
    """Against the solution's own constraint and orbit table, not the controller's tables."""
    for phi in (0.0, 0.37, 2.0, 7.5):
        theta, phi_out, theta_d, phi_d = orbit_start_state(solution, phi)
        Theta, Theta_1 = (float(np.ravel(v)[0]) for v in solution.vhc.derivatives(np.array([phi]))[:2])
        Y = np.interp(np.mod(phi, solution.phi_period), solution.orbit_phi, solution.orbit_Y)
        assert phi_out == phi and math.isclose(phi_d, math.sqrt(Y), rel_tol=1e-3)
        # the controller's table is linear between its 200 rows: h^2/8 |Theta''| ~ 1e-4 rad
        assert math.isclose(theta, Theta, abs_tol=5e-4) and math.isclose(theta_d, Theta_1 * phi_d, abs_tol=5e-3)
        assert np.allclose(solution.controller.transverse_state(theta, phi, theta_d, phi_d), 0.0, atol=1e-12)


@pytest.mark.parametrize("parameters", [None, [], "icra2015"])
def test_a_preset_file_without_a_parameters_object_is_one_line(tmp_path, parameters):
    path = tmp_path / "lab.json"
    body = {"schema": "butterfly-edu/preset", "version": 1}
    if parameters is not None:
        body["parameters"] = parameters
    path.write_text(__import__("json").dumps(body))
    result = butterfly_edu_command("rig", "fidelity", str(tmp_path / "no-log.txt"), "--params", str(path))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip() == (f"butterfly-edu rig fidelity: error: {path}: field 'parameters' is missing or "
                                     "not an object")


def test_the_rig_package_imports_no_private_names_across_modules():
    """``from X import _name`` between modules hides a seam; the rig package uses public names only."""
    import ast
    from pathlib import Path

    import butterfly_edu.rig

    found = []
    for path in sorted(Path(butterfly_edu.rig.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                found += [f"{path.name}: {alias.name}" for alias in node.names
                          if alias.name.startswith("_") and not alias.name.startswith("__")]
    assert found == [], found
