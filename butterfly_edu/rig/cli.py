"""``butterfly-edu rig ...``: run, emulate, check and plot.

- ``rig run SOLUTION --rig sim|udp://HOST:PORT --duration 60 --log run.npz``:
  the loop with a live status line (time, phi, transverse error, torque, overruns);
- ``rig emulate --port N [--preset P]``: the emulator in the foreground
  (prints ``listening on HOST:PORT``; Ctrl-C or SIGTERM end it);
- ``rig check SOLUTION``: pre-flight, validates the file and rehearses it on
  a noisy :class:`~butterfly_edu.rig.sim.SimRig` (30 s lock-step); refuses
  (exit code 1, with the reason) if the ball is lost, a margin is violated
  or the torque saturates too often;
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

__all__ = ["main", "check_solution"]

#: Planned margins below which check refuses.
MIN_NORMAL_FORCE_RATIO = 0.0
MAX_FRICTION_USAGE = 1.0


def _parser():
    parser = argparse.ArgumentParser(prog="butterfly-edu rig", description="Run solutions on the butterfly rig.")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run a solution on the twin or the rig")
    run.add_argument("solution")
    run.add_argument("--rig", default="sim", help="sim, sim-realtime or udp://HOST:PORT")
    run.add_argument("--duration", type=float, default=60.0)
    run.add_argument("--rate", type=float, default=1000.0)
    run.add_argument("--log", default=None)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--deadline", type=float, default=None, help="controller deadline (s), default one period")
    emulate = commands.add_parser("emulate", help="serve the digital twin over UDP")
    emulate.add_argument("--port", type=int, default=0)
    emulate.add_argument("--host", default="127.0.0.1")
    emulate.add_argument("--preset", default="icra2015")
    emulate.add_argument("--seed", type=int, default=0)
    emulate.add_argument("--loss", type=float, default=0.0, help="packet loss probability (tests)")
    check = commands.add_parser("check", help="pre-flight check of a solution file")
    check.add_argument("solution")
    check.add_argument("--duration", type=float, default=30.0)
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
    from .fidelity import (TORQUE_DELAY, compare_variants, format_fidelity_table, load_contour, load_recording,
                           replay_fidelity, unactuated_residual)
    from .identify import load_preset_file, with_rolling_radius

    params = load_preset_file(args.params) if args.params else preset(args.preset)
    if args.contour:
        params = params.replace(shape=load_contour(args.contour))
    if args.rolling_radius:
        params = with_rolling_radius(params, args.rolling_radius)
    delay = TORQUE_DELAY if args.delay is None else args.delay
    print(f"model: {params.name}, shape {type(params.shape).__name__}, R = {params.rolling_radius * 1e3:.3f} mm, "
          f"J_b/(m R^2) = {params.ball_inertia / (params.mass * params.rolling_radius**2):.3f}, "
          f"torque delay {delay * 1e3:g} ms")
    results, residuals = [], []
    for path in args.logs:
        recording = load_recording(path, latency=args.latency)
        if not recording.has_ball:
            print(f"{recording.name}: no ball in this log, skipped")
            continue
        pair = [replay_fidelity(recording, params, variant, delay=delay,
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


def check_solution(path, duration=30.0, max_saturation=0.05, seed=0):
    """Pre-flight check: ``(ok, lines)``.

    Validates the file, checks the planned margins and rehearses the solution
    on a noisy lock-step SimRig of its own parameters from its orbit.
    """
    from ..solution import SolutionFileError, load_solution
    from .loop import orbit_start_state, run_loop
    from .sim import SimRig

    try:
        solution = load_solution(path)
    except (OSError, SolutionFileError) as error:
        return False, [f"cannot use {path}: {error}"]
    lines, ok = [f"{path}: {solution.family} orbit, mean speed {solution.mean_speed:.3f} rad/s"], True
    margins = solution.margins
    if margins.get("min_normal_force_ratio", 1.0) <= MIN_NORMAL_FORCE_RATIO:
        ok = False
        lines.append(f"REFUSED: planned normal force ratio {margins['min_normal_force_ratio']:.3g} <= 0 (contact lost)")
    if margins.get("max_friction_usage", 0.0) >= MAX_FRICTION_USAGE:
        ok = False
        lines.append(f"REFUSED: planned friction usage {margins['max_friction_usage']:.3g} >= 1 (the ball slips)")
    rig = SimRig(solution.robot, orbit_start_state(solution), seed=seed, noise=True)
    # A lock-step rehearsal measures behaviour, not this machine's scheduling: a generous deadline.
    report = run_loop(rig, solution, duration, deadline=0.05)
    lines.append(f"rehearsal on SimRig ({duration:g} s, noisy sensors): {report.status}, {report.reason}")
    if not report.ok:
        ok = False
        lines.append(f"REFUSED: the rehearsal did not complete: {report.reason}"
                     + (f" ({rig.fall_reason})" if rig.fall_reason else ""))
    if report.saturation_share > max_saturation:
        ok = False
        lines.append(f"REFUSED: torque saturated {report.saturation_share * 100:.1f} % of the time "
                     f"(allowed {max_saturation * 100:.1f} %)")
    lines.append("OK: ready for the rig" if ok else "not ready for the rig")
    return ok, lines


def _run(args):
    from .loop import orbit_start_state, run_loop
    from .sim import SimRig
    from .udp import UdpRig, parse_rig_url
    from ..solution import load_solution

    solution = load_solution(args.solution)
    start = orbit_start_state(solution)
    if args.rig in ("sim", "sim-realtime"):
        rig = SimRig(solution.robot, start, seed=args.seed, realtime=args.rig == "sim-realtime")
    else:
        host, port = parse_rig_url(args.rig)
        rig = UdpRig(host, port, preset=solution.robot.params.name if solution.robot.params.name in ("icra2015", "ntnu2021") else "icra2015",
                     initial_state=start)

    def status(info):
        xi = info["transverse"][0] if info["transverse"] else math.nan
        sys.stdout.write(f"\rt {info['t']:7.2f} s  phi {info['phi']:8.3f}  xi {xi:+7.3f}  "
                         f"u {info['torque']:+.4f} N m  overruns {info['overruns']}   ")
        sys.stdout.flush()

    report = run_loop(rig, args.solution, args.duration, rate=args.rate, log_path=args.log, deadline=args.deadline,
                      status_callback=status)
    print()
    print(report.summary())
    return 0 if report.ok else 1


def _emulate(args):
    from .emulator import Emulator, Impairment

    emulator = Emulator(args.preset, port=args.port, host=args.host, seed=args.seed,
                        impairment=Impairment(loss=args.loss))
    print(f"listening on {emulator.address[0]}:{emulator.address[1]}", flush=True)
    signal.signal(signal.SIGTERM, lambda *a: emulator._stop.set())
    try:
        emulator.serve()
    except KeyboardInterrupt:
        pass
    finally:
        emulator.socket.close()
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
    phase.set(xlabel="phi mod 2 pi (rad)", ylabel="phi_d (rad/s)", title="phase plane")
    phase.legend(loc="best")
    for j, name in enumerate(("xi", "y", "y_d")):
        axes[0, 1].plot(a["t"], a["transverse"][:, j], label=name)
    axes[0, 1].set(xlabel="t (s)", title="transverse errors")
    axes[0, 1].legend()
    axes[1, 0].plot(a["t"], a["command"], label="command")
    axes[1, 0].plot(a["t"], a["demand"], lw=0.5, label="demand")
    for sign in (1, -1):
        axes[1, 0].axhline(sign * meta["torque_limit"], color="r", ls="--")
    axes[1, 0].set(xlabel="t (s)", ylabel="N m", title="torque vs limit")
    axes[1, 0].legend()
    axes[1, 1].plot(a["t"], a["lateness"] * 1e6, label="wake-up lateness")
    axes[1, 1].plot(a["t"], a["compute_time"] * 1e6, label="measurement to command")
    axes[1, 1].set(xlabel="t (s)", ylabel="us", title=f"loop timing ({meta['overruns']} overruns)")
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
            ok, lines = check_solution(args.solution, args.duration, args.max_saturation, args.seed)
            print("\n".join(lines), file=sys.stdout if ok else sys.stderr)
            return 0 if ok else 1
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
