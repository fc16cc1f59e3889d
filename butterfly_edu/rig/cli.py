"""``butterfly-edu rig ...``: run, emulate, check and plot.

- ``rig run SOLUTION --rig sim|sim-realtime|udp://HOST:PORT|replay:LOG --duration 60 --log run.npz``:
  the loop with a live status line (time, phi, transverse error, torque, overruns); the rig is
  opened by :func:`~butterfly_edu.rig.backends.open_rig`, whose registry lists the schemes; on a
  real rig (``udp://``) a solution planned for parameters other than the lab rig's
  (``--rig-preset``/``--rig-params``, as for ``check``) is refused in one line, unless ``--any-preset``;
- ``rig emulate --port N [--preset P]``: the emulator in the foreground
  (prints ``listening on HOST:PORT``; Ctrl-C or SIGTERM end it);
- ``rig check SOLUTION [--rig-preset ntnu2021 | --rig-params lab.json]``:
  pre-flight that trusts nothing in the file (:func:`check_solution`): the
  file is read as untrusted input, its parameters must be the lab rig's (a
  course setting, not the file's), the orbit and every margin are recomputed
  on the rig's model from the file's constraint (the file's own ``margins``
  are ignored), the controller's tables must be that orbit's, and the
  rehearsal is a Monte Carlo over the rig's parameter uncertainty on the
  rig's own twin (:func:`~butterfly_edu.rig.preflight.preflight`): success
  rate per case with its 95 % interval, refused below ``--min-rate`` with the
  failing case and its first failure;
- ``rig plot run.npz --out fig.png``: phase plane with the planned orbit,
  transverse errors, torque against the limit, loop timing;
- ``rig identify LOG... [--contour shape.json] [--out preset.json]``: frame
  inertia, axle friction, rolling radius and ball inertia from 2021-format
  logs (:mod:`~butterfly_edu.rig.identify`), printed as tables and written as
  a preset file;
- ``rig fidelity LOG... [--preset P | --params preset.json] [--contour shape.json]``:
  short-horizon replay of the logged torque through the centre-arc and
  edge-arc rolling models against constant velocity, and the unactuated
  equation's residual (:mod:`~butterfly_edu.rig.fidelity`).

Errors print one line to stderr and give exit code 1; bad arguments give 2.

Examples
--------
>>> from butterfly_edu.rig.cli import main
>>> main(["check", "/no/such/plan.json"])
1
"""
from __future__ import annotations

import argparse
import math
import signal
import sys

__all__ = ["main", "check_solution", "rig_parameters", "parameter_mismatch", "recompute_plan", "status_line"]

#: Planned margins (recomputed on the rig's model) below which check refuses.
MIN_NORMAL_FORCE_RATIO = 0.0
MAX_FRICTION_USAGE = 1.0
#: The lab rig when nothing else is configured; the environment variable is the course's setting.
RIG_PRESET_VARIABLE = "BUTTERFLY_EDU_RIG_PRESET"
DEFAULT_RIG_PRESET = "ntnu2021"
#: Relative tolerance of "the file's parameter is the rig's" (the file stores 17 significant digits).
PARAMETER_TOLERANCE = 1e-9


def _parser():
    from .backends import describe_backends

    parser = argparse.ArgumentParser(prog="butterfly-edu rig", description="Run solutions on the butterfly rig.")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run a solution on the twin or the rig")
    run.add_argument("solution")
    run.add_argument("--rig", default="sim", help=f"the rig: {describe_backends()}")
    run.add_argument("--duration", type=float, default=60.0)
    run.add_argument("--rate", type=float, default=1000.0)
    run.add_argument("--log", default=None)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--deadline", type=float, default=None, help="controller deadline (s), default one period")
    run.add_argument("--key-file", default=None, help="shared MAC key for udp:// (as for rig emulate)")
    run_rig = run.add_mutually_exclusive_group()
    run_rig.add_argument("--rig-preset", default=None,
                         help=f"udp://: the lab rig's preset (default ${RIG_PRESET_VARIABLE} or {DEFAULT_RIG_PRESET})")
    run_rig.add_argument("--rig-params", default=None, help="udp://: the lab rig's preset file (from 'rig identify --out')")
    run.add_argument("--any-preset", action="store_true",
                     help="udp://: run a solution planned for parameters other than the lab rig's")
    emulate = commands.add_parser("emulate", help="serve the digital twin over UDP")
    emulate.add_argument("--port", type=int, default=0)
    emulate.add_argument("--host", default="127.0.0.1")
    emulate.add_argument("--preset", default="icra2015")
    emulate.add_argument("--seed", type=int, default=0)
    emulate.add_argument("--loss", type=float, default=0.0, help="packet loss probability (tests)")
    emulate.add_argument("--key-file", default=None,
                         help="shared MAC key (default $BUTTERFLY_RIG_KEY_FILE or $BUTTERFLY_RIG_KEY, else no MAC)")
    check = commands.add_parser("check", help="pre-flight check of a solution file")
    check.add_argument("solution")
    rig_choice = check.add_mutually_exclusive_group()
    rig_choice.add_argument("--rig-preset", default=None,
                            help=f"the lab rig's preset (default ${RIG_PRESET_VARIABLE} or {DEFAULT_RIG_PRESET})")
    rig_choice.add_argument("--rig-params", default=None, help="the lab rig's preset file (from 'rig identify --out')")
    check.add_argument("--duration", type=float, default=20.0, help="seconds of each rehearsal run")
    check.add_argument("--seeds", type=int, default=4, help="Monte Carlo seeds per uncertainty case")
    check.add_argument("--min-rate", type=float, default=0.95, help="refuse below this success rate in any case")
    check.add_argument("--processes", type=int, default=2)
    check.add_argument("--max-saturation", type=float, default=0.05)
    check.add_argument("--seed", type=int, default=0)
    plot = commands.add_parser("plot", help="plot a run log")
    plot.add_argument("log")
    plot.add_argument("--out", required=True)
    plot.add_argument("--solution", default=None, help="solution file for the planned orbit")
    identify = commands.add_parser("identify", help="identify a preset from rig logs (2021 text format)")
    identify.add_argument("logs", nargs="+")
    identify.add_argument("--contour", default=None, help="digitised contour (shape.json), one more candidate shape")
    identify.add_argument("--coulomb", type=float, default=None, help="Coulomb axle friction to assume (N m)")
    identify.add_argument("--out", default=None, help="write the identified preset here (JSON)")
    identify.add_argument("--quick", action="store_true",
                          help="only the preset's shape and the centre-arc model (no sensitivity table)")
    fidelity = commands.add_parser("fidelity", help="how well the rolling model predicts logged runs")
    fidelity.add_argument("logs", nargs="+")
    fidelity.add_argument("--preset", default="ntnu2021")
    fidelity.add_argument("--params", default=None, help="a preset file from 'rig identify' instead of --preset")
    fidelity.add_argument("--contour", default=None, help="use this digitised contour (shape.json) as the shape")
    fidelity.add_argument("--rolling-radius", type=float, default=None, help="rolling radius R (m)")
    fidelity.add_argument("--delay", type=float, default=None, help="torque-to-motion delay (s), default 4 ms")
    fidelity.add_argument("--torque-path", choices=("identified", "nominal"), default=None,
                          help="identified: the 2021 rig's torque gain and twice-per-turn torque "
                               "(FIDELITY.md; the default for ntnu2021); nominal: gain 1, friction only")
    fidelity.add_argument("--latency", type=float, default=None,
                          help="camera latency (s), default the log's own phi compensation")
    return parser


def _identify(args):
    from .identify import identify, save_preset_file

    quick = dict(shapes=("waist fit (preset)",), variants=("centre",)) if args.quick else {}
    result = identify(args.logs, contour=args.contour, coulomb=args.coulomb, **quick)
    print(result.tables())
    if args.out:
        save_preset_file(result.params, args.out, identification=result.report())
        print(f"wrote {args.out}")
    return 0


def _fidelity(args):
    from ..parameters import preset
    from .fidelity import (DEFAULT_TORQUE_PATH, NTNU2021_TORQUE_PATH, TORQUE_DELAY, compare_variants,
                           format_fidelity_table, load_contour, load_recording, replay_fidelity, unactuated_residual)
    from .identify import load_preset_file, with_rolling_radius

    params = load_preset_file(args.params) if args.params else preset(args.preset)
    if args.contour:
        params = params.replace(shape=load_contour(args.contour))
    if args.rolling_radius:
        params = with_rolling_radius(params, args.rolling_radius)
    delay = TORQUE_DELAY if args.delay is None else args.delay
    identified = args.torque_path == "identified" or (args.torque_path is None and params.name == "ntnu2021")
    torque_path = NTNU2021_TORQUE_PATH if identified else DEFAULT_TORQUE_PATH
    print(f"model: {params.name}, shape {type(params.shape).__name__}, R = {params.rolling_radius * 1e3:.3f} mm, "
          f"J_b/(m R^2) = {params.ball_inertia / (params.mass * params.rolling_radius**2):.3f}, "
          f"torque delay {delay * 1e3:g} ms, torque path {'identified' if identified else 'nominal'} "
          f"(gain {torque_path.gain:g})")
    results, residuals = [], []
    for path in args.logs:
        recording = load_recording(path, latency=args.latency)
        if not recording.has_ball:
            print(f"{recording.name}: no ball in this log, skipped")
            continue
        pair = [replay_fidelity(recording, params, variant, delay=delay, torque_path=torque_path,
                                label=f"{recording.name} {variant}") for variant in ("centre", "edge")]
        results += pair
        wins = compare_variants(*pair)
        rows = [unactuated_residual(recording, params, variant) for variant in ("centre", "edge")]
        residuals.append(f"| {recording.name} | {recording.latency * 1e3:.1f} | {rows[0]['relative']:.3f} | "
                         f"{rows[1]['relative']:.3f} | {rows[0]['term_rms'] * 1e3:.3g} | {wins * 100:.0f} % |")
    if not results:
        raise ValueError("none of the logs has a ball to replay")
    print(format_fidelity_table(results))
    print()
    print("| log | camera latency (ms) | row-2 residual / terms, centre | edge-arc | term RMS (mN) | "
          "starts where centre beats edge (ball, 0.2 s) |")
    print("|---|---|---|---|---|---|")
    print("\n".join(residuals))
    return 0


def rig_parameters(rig_preset=None, rig_params=None):
    """The lab rig's parameters: a preset file, a preset name, ``$BUTTERFLY_EDU_RIG_PRESET`` or ntnu2021."""
    import os

    from ..parameters import preset

    if rig_params is not None:
        from .identify import load_preset_file

        return load_preset_file(rig_params)
    return preset(rig_preset or os.environ.get(RIG_PRESET_VARIABLE) or DEFAULT_RIG_PRESET)


def parameter_mismatch(file_params, rig_params, tolerance=PARAMETER_TOLERANCE):
    """The first field where the file's parameters differ from the rig's: ``(field, theirs, ours)`` as text, or None.

    Examples
    --------
    >>> from butterfly_edu.parameters import preset
    >>> rig = preset("ntnu2021")
    >>> parameter_mismatch(rig.replace(name="mine"), rig) is None
    True
    >>> parameter_mismatch(rig.replace(frame_inertia=9e-4), rig)
    ('parameters.frame_inertia', '0.0009', '0.000856')
    """
    import numpy as np

    def walk(a, b, where):
        if isinstance(b, dict):
            if not isinstance(a, dict):
                return where, a, b
            for key in b:
                if key == "name":
                    continue
                found = walk(a.get(key), b[key], f"{where}.{key}")
                if found:
                    return found
            return None
        if isinstance(b, list):
            if not isinstance(a, list) or len(a) != len(b):
                return where, f"{len(a)} values" if isinstance(a, list) else f"{a!r:.40}", f"{len(b)} values"
            x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            bad = np.flatnonzero(np.abs(x - y) > tolerance * np.maximum(np.abs(y), 1e-300))
            return (f"{where}[{bad[0]}]", f"{x[bad[0]]!r}", f"{y[bad[0]]!r}") if bad.size else None
        if isinstance(b, str):
            return None if a == b else (where, f"{a!r:.40}", f"{b!r:.40}")
        if isinstance(a, bool) or not isinstance(a, (int, float)) or abs(a - b) > tolerance * abs(b):
            return where, f"{a!r:.40}", f"{b!r}"
        return None

    return walk(file_params.to_dict(), rig_params.to_dict(), "parameters")


def recompute_plan(solution, robot):
    """The orbit of the file's constraint on ``robot``, and where the controller's tables disagree with it.

    A controller that records a design ball (``design_ball_inertia_ratio``, inside
    :data:`~butterfly_edu.rig.preflight.BALL_INERTIA_RATIO_RANGE`) is compared with the orbit of
    that ball on ``robot`` (:func:`~butterfly_edu.stabilization.design_orbit`, recomputed here);
    any other ``Y`` table is refused.

    Returns
    -------
    (orbit, problem) : PeriodicOrbit, str or None
        ``orbit`` is the constraint's orbit on ``robot`` itself (its margins are the plan's);
        ``problem`` names the table and the phi of the largest disagreement.
    """
    import math

    import numpy as np

    from ..planning import FAMILIES, periodic_orbit
    from ..stabilization import design_orbit
    from .preflight import BALL_INERTIA_RATIO_RANGE

    vhc = FAMILIES[solution.family](robot, solution.constraint_parameters)
    try:
        orbit = periodic_orbit(robot, vhc, mean_speed=solution.mean_speed, phi_period=solution.phi_period)
    except ValueError as error:
        if "unique periodic orbit" not in str(error):
            raise
        orbit = periodic_orbit(robot, vhc, phi_period=solution.phi_period)
    if abs(orbit.mean_speed - solution.mean_speed) > 1e-6 * solution.mean_speed:
        return orbit, (f"orbit.mean_speed {solution.mean_speed:.6g} rad/s is not the constraint's orbit on the rig "
                       f"({orbit.mean_speed:.6g} rad/s)")
    c = solution.controller
    tracked, ratio = orbit, getattr(c, "design_ball_inertia_ratio", None)
    if ratio is not None:
        low, high = BALL_INERTIA_RATIO_RANGE
        if not (isinstance(ratio, (int, float)) and math.isfinite(ratio) and low <= ratio <= high):
            return orbit, (f"controller.design_ball_inertia_ratio {ratio!r} is outside the rig's documented range "
                           f"{low:g}-{high:g}")
        tracked = design_orbit(robot, orbit, ratio)[1]
    Theta = orbit.vhc.derivatives(c.phi)[0]
    Y = tracked.Y_spline()(np.mod(c.phi, tracked.phi_period))
    for name, table, reference, tolerance in (("Theta", c.Theta, Theta, 1e-6 + 0 * Theta),
                                              ("Y", c.Y, Y, 1e-6 + 1e-4 * np.abs(Y))):
        error = np.abs(table - reference)
        if np.any(error > tolerance):
            i = int(np.argmax(error - tolerance))
            return orbit, (f"controller.{name} is not the plan's: {table[i]:.6g} against {reference[i]:.6g} at "
                           f"phi = {c.phi[i]:.4f} rad")
    return orbit, None


def check_solution(path, duration=20.0, max_saturation=0.05, seed=0, rig_preset=None, rig_params=None, seeds=4,
                   min_rate=0.95, processes=2):
    """Pre-flight check that trusts nothing in the file: ``(ok, lines)``.

    1. The file is loaded as untrusted input
       (:func:`~butterfly_edu.solution.load_solution`); a bad file is one line.
    2. Its parameters must equal the lab rig's (:func:`rig_parameters`: a
       course setting the file cannot change); the first differing field is named.
    3. The orbit is recomputed on the rig's model from the file's constraint
       and speed; the controller's tables must be that orbit's, and the
       margins (normal force, friction usage, torque) are the recomputed
       ones. The file's ``margins`` are never read.
    4. The rehearsal runs on the rig's own twin: the Monte Carlo of
       :func:`~butterfly_edu.rig.preflight.preflight` over the rig's
       parameter uncertainty (success rate and 95 % interval per case; refused
       below ``min_rate`` with the failing case and its first failure).
    """
    from ..robot import ButterflyRobot
    from ..solution import SolutionFileError, load_solution

    try:
        solution = load_solution(path)
    except SolutionFileError as error:
        return False, [f"REFUSED: {error}"]
    try:
        rig = rig_parameters(rig_preset, rig_params)
    except ValueError as error:  # an unknown preset name, a bad lab preset file
        return False, [f"REFUSED: the lab rig's configuration: {' '.join(str(error).split())[:200]}"]
    mismatch = parameter_mismatch(solution.robot.params, rig)
    if mismatch:
        where, theirs, ours = mismatch
        return False, [f"REFUSED: {path}: field '{where}' is {theirs}, but the lab rig ({rig.name}) has {ours}: "
                       "plan and design for the rig's parameters"]
    robot = ButterflyRobot(rig)
    lines, ok = [f"{path}: {solution.family} orbit, mean speed {solution.mean_speed:.3f} rad/s, "
                 f"lab rig {rig.name}"], True
    try:
        orbit, problem = recompute_plan(solution, robot)
    except ValueError as error:  # NoPeriodicOrbitError, a constraint the family refuses
        return False, [f"REFUSED: {path}: the file's constraint has no usable orbit on the rig: "
                       f"{' '.join(str(error).split())[:200]}"]
    if problem:
        return False, [f"REFUSED: {path}: {problem}"]
    m = orbit.margins
    lines.append(f"margins recomputed on {rig.name} (the file's own are ignored): min F_n/(m g) "
                 f"{m['min_normal_force_ratio']:.3f}, max friction usage {m['max_friction_usage']:.3f}, "
                 f"max |u| {m['max_torque']:.4f} of {m['torque_limit']:.3g} N m")
    if m["min_normal_force_ratio"] <= MIN_NORMAL_FORCE_RATIO:
        ok = False
        lines.append(f"REFUSED: the plan's normal force ratio {m['min_normal_force_ratio']:.3g} <= 0 at phi = "
                     f"{m['min_normal_force_at']:.3f} rad (contact lost)")
    if m["max_friction_usage"] >= MAX_FRICTION_USAGE:
        ok = False
        lines.append(f"REFUSED: the plan's friction usage {m['max_friction_usage']:.3g} >= 1 at phi = "
                     f"{m['max_friction_usage_at']:.3f} rad (the ball slips)")
    if m["max_torque"] > m["torque_limit"]:
        ok = False
        lines.append(f"REFUSED: the plan needs {m['max_torque']:.4g} N m at phi = {m['max_torque_at']:.3f} rad, "
                     f"above the rig's limit {m['torque_limit']:.3g} N m")
    if not ok:
        lines.append("not ready for the rig")
        return False, lines
    try:
        from .preflight import preflight
    except ImportError:
        preflight = None
    if preflight is not None:
        result = preflight(solution, rig_preset=rig, seeds=seeds, duration=duration, processes=processes,
                           base_seed=seed, max_saturation=max_saturation)
        lines.append(f"rehearsal: Monte Carlo on the {rig.name} twin, {seeds} seeds x {duration:g} s per case "
                     f"({result.wall_time:.0f} s):")
        lines += [f"  {line}" for line in result.lines()]
        for case in result.cases:
            if case.rate < min_rate:
                ok = False
                lines.append(f"REFUSED: case {case.name}: success rate {case.rate * 100:.0f} % "
                             f"(95 %: {case.low * 100:.0f}-{case.high * 100:.0f} %) below {min_rate * 100:.0f} %; "
                             f"first failure: {case.first_failure}")
    else:
        ok = _single_rehearsal(solution, robot, duration, max_saturation, seed, lines) and ok
    lines.append("OK: ready for the rig" if ok else "not ready for the rig")
    return ok, lines


def _single_rehearsal(solution, robot, duration, max_saturation, seed, lines):
    """One noisy lock-step run on the rig's twin (when the Monte Carlo engine is not installed)."""
    from .loop import orbit_start_state, run_loop
    from .sim import SimRig

    rig = SimRig(robot, orbit_start_state(solution), seed=seed, noise=True)
    # A lock-step rehearsal judges behaviour, not this machine's load: the deadline only catches a hung controller.
    report = run_loop(rig, solution, duration, deadline=5.0)
    lines.append(f"rehearsal on the {robot.params.name} twin ({duration:g} s, noisy sensors): {report.status}, "
                 f"{report.reason}")
    ok = True
    if not report.ok:
        ok = False
        lines.append(f"REFUSED: the rehearsal did not complete: {report.reason}"
                     + (f" ({rig.fall_reason})" if rig.fall_reason else ""))
    if report.saturation_share > max_saturation:
        ok = False
        lines.append(f"REFUSED: torque saturated {report.saturation_share * 100:.1f} % of the time "
                     f"(allowed {max_saturation * 100:.1f} %)")
    return ok


def _check(args):
    for name in ("duration", "seeds", "processes"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name} must be > 0, got {getattr(args, name)}")
    if not 0 <= args.min_rate <= 1:
        raise ValueError(f"--min-rate must be between 0 and 1, got {args.min_rate}")
    try:
        ok, lines = check_solution(args.solution, args.duration, args.max_saturation, args.seed, args.rig_preset,
                                   args.rig_params, args.seeds, args.min_rate, args.processes)
    except (OSError, ValueError, RuntimeError, ArithmeticError, IndexError, TypeError) as error:
        # whatever a hostile file still provokes: one line naming it, never a traceback
        print(f"butterfly-edu rig check: {args.solution}: error: {type(error).__name__}: "
              f"{' '.join(str(error).split())[:200]}", file=sys.stderr)
        return 1
    print("\n".join(lines), file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def status_line(info):
    """The live line of ``rig run`` from the loop's status dict; ``--`` where nothing is known yet.

    Examples
    --------
    >>> status_line({"t": 0.1, "phi": 0.25, "transverse": (0.012, 0.0, 0.0), "torque": 0.01, "overruns": 0})
    't    0.10 s  phi    0.250  xi  +0.012  u +0.0100 N m  overruns 0'
    >>> status_line({"t": 0.1, "phi": float("nan"), "transverse": None, "torque": 0.0, "overruns": 0})
    't    0.10 s  phi       --  xi      --  u +0.0000 N m  overruns 0'
    """
    phi = info["phi"]
    xi = info["transverse"][0] if info["transverse"] is not None else math.nan
    phi_text = f"{phi:8.3f}" if math.isfinite(phi) else f"{'--':>8}"
    xi_text = f"{xi:+7.3f}" if math.isfinite(xi) else f"{'--':>7}"
    return (f"t {info['t']:7.2f} s  phi {phi_text}  xi {xi_text}  u {info['torque']:+.4f} N m  "
            f"overruns {info['overruns']}")


def _run(args):
    from .backends import find_backend, open_rig
    from .loop import run_loop
    from ..solution import load_solution

    from .base import RigError

    try:
        entry, _ = find_backend(args.rig)  # a bad --rig is named before the solution is read
    except RigError as error:
        print(f"butterfly-edu rig run: error: --rig: {error}", file=sys.stderr)
        return 2
    solution = load_solution(args.solution)
    options = {}
    if entry.scheme == "udp" and not args.any_preset:
        # A real rig: the solution must be planned and designed for the lab rig's parameters.
        lab = rig_parameters(args.rig_preset, args.rig_params)
        mismatch = parameter_mismatch(solution.robot.params, lab)
        if mismatch:
            where, theirs, ours = mismatch
            print(f"butterfly-edu rig run: error: {args.solution}: planned for other parameters than the lab rig "
                  f"({lab.name}): field '{where}' is {theirs}, the rig has {ours} (--any-preset runs it anyway)",
                  file=sys.stderr)
            return 2
    if entry.scheme == "udp":
        from .protocol import load_key

        options["key"] = load_key(args.key_file) or b""
    rig = open_rig(args.rig, solution, seed=args.seed, **options)

    def status(info):
        sys.stdout.write(f"\r{status_line(info)}   ")
        sys.stdout.flush()

    # The estimator's model is the lab's (the file's preset, checked above for a real rig, with its design ball).
    report = run_loop(rig, args.solution, args.duration, rate=args.rate, log_path=args.log, deadline=args.deadline,
                      status_callback=status, model=solution.lab_model())
    print()
    print(report.summary())
    return 0 if report.ok else 1


def _emulate(args):
    from .emulator import Emulator, Impairment
    from .protocol import load_key

    key = load_key(args.key_file)
    emulator = Emulator(args.preset, port=args.port, host=args.host, seed=args.seed,
                        impairment=Impairment(loss=args.loss), key=key,
                        log=lambda line: print(f"rig emulate: {line}", file=sys.stderr, flush=True))
    print(f"listening on {emulator.address[0]}:{emulator.address[1]}", flush=True)
    if key:
        print("rig emulate: every packet must carry a MAC of the shared key", file=sys.stderr, flush=True)
    signal.signal(signal.SIGTERM, lambda *a: emulator._stop.set())
    try:
        emulator.serve()
    except KeyboardInterrupt:
        pass
    finally:
        emulator.socket.close()
        print(f"rig emulate: {emulator.summary()}", file=sys.stderr, flush=True)
    return 0


def _plot(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .loop import load_log

    a, meta = load_log(args.log)
    figure, axes = plt.subplots(2, 2, figsize=(11, 7))
    phase = axes[0, 0]
    phase.plot(np.mod(a["phi_hat"], 2 * np.pi), a["phi_d_hat"], ".", ms=1, label="run (estimated)")
    if args.solution:
        from ..solution import load_solution

        solution = load_solution(args.solution)
        for shift in range(0, int(round(2 * np.pi / solution.phi_period))):
            phase.plot(solution.orbit_phi + shift * solution.phi_period, np.sqrt(np.maximum(solution.orbit_Y, 0)),
                       "k-", lw=1, label="planned orbit" if shift == 0 else None)
    phase.set(xlabel="phi mod 2 pi [rad]", ylabel="phi_d [rad/s]", title="phase plane")
    phase.legend(loc="best")
    for j, name in enumerate(("xi", "y", "y_d")):
        axes[0, 1].plot(a["t"], a["transverse"][:, j], label=name)
    axes[0, 1].set(xlabel="t [s]", title="transverse errors")
    axes[0, 1].legend()
    axes[1, 0].plot(a["t"], a["command"], label="command")
    axes[1, 0].plot(a["t"], a["demand"], lw=0.5, label="demand")
    for sign in (1, -1):
        axes[1, 0].axhline(sign * meta["torque_limit"], color="r", ls="--")
    axes[1, 0].set(xlabel="t [s]", ylabel="torque [N m]", title="torque vs limit")
    axes[1, 0].legend()
    axes[1, 1].plot(a["t"], a["lateness"] * 1e6, label="wake-up lateness")
    axes[1, 1].plot(a["t"], a["compute_time"] * 1e6, label="measurement to command")
    axes[1, 1].set(xlabel="t [s]", ylabel="time [us]", title=f"loop timing ({meta['overruns']} overruns)")
    axes[1, 1].legend()
    figure.suptitle(f"{meta['rig']}: {meta['status']} ({meta['reason']})")
    figure.tight_layout()
    figure.savefig(args.out, dpi=90)
    plt.close(figure)
    print(f"wrote {args.out}")
    return 0


def main(argv=None):
    """Entry point of ``butterfly-edu rig``; returns the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 2
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "emulate":
            return _emulate(args)
        if args.command == "check":
            return _check(args)
        if args.command == "identify":
            return _identify(args)
        if args.command == "fidelity":
            return _fidelity(args)
        return _plot(args)
    except (OSError, ValueError, RuntimeError) as error:
        print(f"butterfly-edu rig {args.command}: error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
