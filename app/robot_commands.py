"""The robot subcommands of the ``fjrtune`` command line: measure, estimate, simulate, compare.

``register(subparsers)`` adds them to the main parser; each sets ``func(args) -> exit code``.
Bad input (files, arguments) is reported on stderr as one clear message with exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import stat
import sys
from pathlib import Path
from typing import Callable, Sequence

from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.methods import METHODS

from .exit_codes import ExitCode
from .progress import Progress


def _guard(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Turn ValueError (bad input) into a message on stderr and exit code 2."""

    def wrapped(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except ValueError as exc:
            print(f"fjrtune {args.command}: error: {exc}", file=sys.stderr)
            return ExitCode.BAD_INPUT

    wrapped.__name__ = func.__name__
    wrapped.__doc__ = func.__doc__
    return wrapped


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _count(text: str) -> int:
    """An argparse type: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be 0 or more")
    return value


def check_output(path: str, option: str, example: str = "out.csv") -> None:
    """Refuse an output path that cannot be written, before any design or simulation runs.

    ``option`` names the argument in the message (``-o``, ``--json``), ``example`` is a file name
    the message suggests for a folder. Raises ValueError for a folder, a missing or unwritable
    folder, a symlink loop, or a file that may not be written. Nothing is created: a run that
    fails later leaves no empty file behind.
    """
    target = Path(path)
    where = f"cannot write {option} '{path}'"
    try:
        info = target.stat()
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ValueError(f"{where}: it is a symlink loop (its links lead back to themselves); give a file name") from None
        info = None
    if info is not None and stat.S_ISDIR(info.st_mode):
        raise ValueError(f"{where}: it is a folder; give a file name in it, e.g. '{target / example}'")
    folder = target.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise ValueError(f"{where}: folder '{folder}' {what}; create the folder or give another path")
    if info is not None and not os.access(target, os.W_OK):
        raise ValueError(f"{where}: the file exists and may not be written (permission denied); give another path")
    if info is None and not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{where}: folder '{folder}' may not be written (permission denied); give another path")


def _write_json(path: str, doc: dict) -> None:
    try:
        Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot write '{path}' ({exc.strerror})") from None


# ------------------------------------------------------------------------------- measure
@_guard
def cmd_measure(args: argparse.Namespace) -> int:
    """Measure one joint's FRFs (or, with --all-joints, the 7 x 7 matrix) on the simulated arm and write the CSV."""
    if args.all_joints:
        return _measure_all_joints(args)
    if args.gains is not None:
        raise ValueError("--gains applies to --all-joints only; a single-joint measurement holds the other joints "
                         "with the 5 Hz holding loops")
    check_output(args.output, "-o")  # before minutes of simulation
    if args.seed < 0:  # as measure_coupled says it; numpy's own error would come after a configuration
        raise ValueError(f"seed {args.seed} must be an integer >= 0")
    from fjrtune.robot.measurement import measure_joint

    with Progress(f"measure: joint {args.joint}") as progress:
        m = measure_joint(args.joint, n_configs=args.configs, seed=args.seed, progress=progress)
    try:
        m.frf.to_csv(args.output)
    except OSError as exc:
        raise ValueError(f"cannot write '{args.output}' ({exc.strerror})") from None
    thetas = [t for t in m.frf.thetas if t is not None]
    print(f"joint {args.joint}: {len(m.frf.configs)} configurations, reflected link inertia "
          f"{min(thetas):.4g}-{max(thetas):.4g} kg m^2, {m.simulated_s:.0f} s simulated in {m.wall_s:.1f} s -> {args.output}")
    return ExitCode.OK


def _measure_all_joints(args: argparse.Namespace) -> int:
    """The coupled measurement: all joints excited at once, G written in the FRF matrix CSV format."""
    from fjrtune.robot import coupled_measurement
    from fjrtune.robot.controllers import load_controllers

    check_output(args.output, "-o")  # before minutes of simulation
    controllers = load_controllers(args.gains) if args.gains is not None else None
    with Progress("measure: all joints") as progress:
        m = coupled_measurement.measure_coupled(n_configs=args.configs, seed=args.seed, controllers=controllers,
                                                progress=progress)
    try:
        m.frf.to_csv(args.output)
    except OSError as exc:
        raise ValueError(f"cannot write '{args.output}' ({exc.strerror})") from None
    theta = [c.theta for c in m.frf.configs]
    spans = ", ".join(f"M{j}{j} {min(t[j - 1] for t in theta):.3g}-{max(t[j - 1] for t in theta):.3g}" for j in (1, 2, 3))
    closed = f"gains on joint(s) {', '.join(map(str, sorted(controllers)))}, " if controllers else ""
    count = len(m.frf.configs)
    print(f"all joints: {count} configuration{'s' if count != 1 else ''} ({spans} kg m^2), {closed}holding loops "
          f"elsewhere; {m.simulated_s:.0f} s simulated in {m.wall_s:.1f} s -> {args.output}")
    return ExitCode.OK


# ------------------------------------------------------------------------------ estimate
@_guard
def cmd_estimate(args: argparse.Namespace) -> int:
    """Estimate FRFs from a time-domain log (t, u, y[, config]) by periodic averaging."""
    from fjrtune.robot.estimate import estimate_log, read_log

    check_output(args.output, "-o")
    log = read_log(args.log)
    frf = estimate_log(log, period_s=args.period, discard_periods=args.discard, joint=args.joint,
                       source=Path(args.log).name)
    try:
        frf.to_csv(args.output)
    except OSError as exc:
        raise ValueError(f"cannot write '{args.output}' ({exc.strerror})") from None
    for c in frf.configs:
        print(f"{c.name}: {c.freq_hz.size} lines {c.freq_hz[0]:.3g}-{c.freq_hz[-1]:.3g} Hz")
    print(f"-> {args.output}")
    return ExitCode.OK


# ------------------------------------------------------------------------------ simulate
def _plan(transition_s: float):
    """The drumming task's reference for ``transition_s``: planned first, as it checks the
    transition (seconds of designs must not run for a transition the task refuses)."""
    from fjrtune.robot.drumming import plan_drumming
    from fjrtune.robot.drums import load_drums
    from fjrtune.robot.model import build_arm
    from fjrtune.robot.params import load_params

    params = load_params()
    return plan_drumming(build_arm(params), load_drums(), transition_s, params.ts_s)


def _design_missing(controllers: dict, gains: str | None, method: str,
                    progress: Progress | None = None) -> tuple[dict, object | None]:
    """The controllers of all joints: ``controllers`` (read from ``gains``), the others designed
    coupled-aware with ``method`` while the given ones stay closed; ``progress`` hears how far
    the designs are. Returns them and the CoupledDesign (None when ``controllers`` covers every joint)."""
    from fjrtune.robot.controllers import design_arm

    controllers = dict(controllers)
    missing = tuple(j for j in range(1, N_JOINTS + 1) if j not in controllers)
    arm = None
    if missing:
        if gains and progress is not None:
            progress(f"joints {', '.join(map(str, missing))} not in '{gains}': designing them with method {method} "
                     "on their effective plants with the given joints closed")
        arm = design_arm(method, fixed=controllers, progress=progress)
        controllers.update({j: arm.controllers[j] for j in missing})
    return controllers, arm


def _save_gains(path: str, arm) -> None:
    """The designed joints as a gains set, with the coupled check as its ``coupled`` block."""
    from fjrtune.solver.gains import gains_set_to_dict

    _write_json(path, gains_set_to_dict({j: d.gains() for j, d in arm.designs.items()}, arm.check.to_dict()))


SCHEDULED_LABEL = "fjrtune scheduled"


def _scheduled_arm(degree: int, progress: Progress):
    """fjrtune's coupled design with scheduled joints (:func:`fjrtune.robot.controllers.design_arm_scheduled`),
    its whole-arm check and the linearization along the task told on ``progress``. Returns the
    ScheduledArm and the task's largest pole radius."""
    from fjrtune.robot.controllers import design_arm_scheduled

    arm = design_arm_scheduled(degree, progress=progress)
    radius = arm.task_pole_radius()
    progress(f"linearized arm along the task, scheduled joints frozen at each pose: largest pole radius "
             f"{radius:.5f}")
    return arm, radius


def _scheduled_doc(arm, radius: float) -> dict:
    """The JSON ``design`` part of a scheduled run."""
    return {"source": arm.source, "degree": arm.degree, "scheduled_joints": list(arm.scheduled_joints),
            "coupled_stable": arm.check.stable, "max_task_pole_radius": radius, "notes": arm.notes,
            "status": {str(j): line for j, line in sorted(arm.status.items())},
            "zetas_rad_s": {str(j): d.result.zetas for j, d in arm.designs.items()},
            "fixed_zetas_rad_s": {str(j): d.result.fixed_zetas for j, d in arm.designs.items()},
            "theta_range": {str(j): list(d.discrete.theta_range) for j, d in arm.designs.items()},
            "fixed_design": {"sweeps": len(arm.fixed.sweep_changes), "converged": arm.fixed.converged,
                             "coupled_stable": arm.fixed.check.stable}}


@_guard
def cmd_simulate(args: argparse.Namespace) -> int:
    """Run the drumming task with the given or synthesized joint controllers."""
    from fjrtune.robot.controllers import load_controllers
    from fjrtune.robot.drumming import format_report, run_drumming

    # every argument before the designs and the simulation
    if args.save_gains and args.gains:
        raise ValueError("--save-gains writes the joints this run designs; leave out --gains")
    if args.schedule is not None and (args.gains or args.method != "fjrtune"):
        raise ValueError("--schedule designs every joint with fjrtune's scheduled synthesis; leave out --gains and --method")
    for option, path, example in (("--json", args.json, "out.json"), ("--html", args.html, "replay.html"),
                                  ("--save-gains", args.save_gains, "gains.json")):
        if path:
            check_output(path, option, example)
    given = load_controllers(args.gains) if args.gains else {}
    plan = _plan(args.transition)
    label = "gains" if args.gains else SCHEDULED_LABEL if args.schedule is not None else args.method
    with Progress(f"simulate: {label}") as progress:
        if args.schedule is not None:
            arm, radius = _scheduled_arm(args.schedule, progress)
            controllers = arm.controllers
        else:
            controllers, arm = _design_missing(given, args.gains, args.method, progress)
        result = run_drumming(controllers, transition_s=args.transition, feedforward=args.feedforward, method=label,
                              plan=plan, progress=progress)
    print(format_report(result))
    if args.schedule is not None:
        print(f"\nscheduled on M(q)[j,j] (degree {args.schedule}): joints {', '.join(map(str, arm.scheduled_joints)) or 'none'}; "
              f"{'stable' if arm.check.stable else 'UNSTABLE'} together on the matrix data frozen at each pose; "
              f"largest pole radius along the task {radius:.5f}")
        for note in arm.notes:
            print(note)
        rates = theta_rates(arm, result)
        for line in rate_lines(rates):
            print(line)
    if args.json:
        doc = result.to_dict()
        if args.schedule is not None:
            doc["design"] = {**_scheduled_doc(arm, radius), "theta_rates": {str(j): r for j, r in rates.items()}}
        _write_json(args.json, doc)
        print(f"-> {args.json}")
    if args.save_gains:
        if args.schedule is not None:
            from fjrtune.solver.gains import gains_set_to_dict

            _write_json(args.save_gains, gains_set_to_dict(arm.gains(), arm.check.to_dict()))
        else:
            _save_gains(args.save_gains, arm)
        print(f"-> {args.save_gains}")
    if args.html:
        from fjrtune.robot.replay import write_replay

        try:
            write_replay(args.html, result.sim_arm, result.drums, result.t_s, result.q, tip_m=result.sim.tip_m)
        except OSError as exc:
            raise ValueError(f"cannot write '{args.html}' ({exc.strerror})") from None
        print(f"-> {args.html}")
    return ExitCode.OK


# ------------------------------------------------------------------------------- compare
def compare_table(rows: Sequence[tuple[str, list]]) -> str:
    """RMS error per joint per method, without and with impact (like the paper's Fig. 11)."""
    # 14 as ever (a heading up to 2 longer overflows, as "heuristic impact" always did); a name
    # whose "free" heading does not fit gets columns as wide as its "impact" heading
    widths = [14 if len(m) + 5 <= 14 else len(m) + 7 for m, _ in rows]
    head = "joint  " + "  ".join(f"{m + ' free':>{w}}  {m + ' impact':>{w}}" for (m, _), w in zip(rows, widths))
    lines = ["RMS tracking error [mrad] outside (free) and inside (impact) the strike windows", head]
    for j in range(len(rows[0][1])):
        cells = "  ".join(f"{1e3 * joints[j].rms_no_impact_rad:{w}.3f}  {1e3 * joints[j].rms_impact_rad:{w}.3f}"
                          for (_, joints), w in zip(rows, widths))
        lines.append(f"{j + 1:5d}  {cells}")
    return "\n".join(lines)


def acoustic_table(rows: Sequence[tuple[str, list]]) -> str:
    """Per drum and method, the mismatch between its two strikes (like the paper's Fig. 13)."""
    widths = [16 if len(m) + 7 <= 16 else len(m) + 8 for m, _ in rows]  # as compare_table's
    head = "drum  " + "  ".join(f"{m + ' dF [N]':>{w}}  {m + ' dt [ms]':>{w}}" for (m, _), w in zip(rows, widths))
    lines = ["acoustic consistency: mismatch between the two strikes on each drum, peak force (dF) and timing (dt)", head]
    for k, first in enumerate(rows[0][1]):
        cells = []
        for (_, drums), w in zip(rows, widths):
            c = drums[k]
            cells.append("missed".rjust(2 * w + 2) if c.force_mismatch_n is None
                         else f"{c.force_mismatch_n:{w}.1f}  {1e3 * c.timing_mismatch_s:{w}.1f}")
        lines.append(f"{first.drum:>4}  " + "  ".join(cells))
    return "\n".join(lines)


def schedule_lines(arm, rates: dict[int, dict] | None = None) -> str:
    """Per joint of a ScheduledArm one short line: scheduled over which theta, or why it runs its
    fixed design; with the task's :func:`theta_rates` also how fast theta moved along it."""
    lines = [f"{SCHEDULED_LABEL} (degree {arm.degree} on theta = M(q)[j,j]; "
             f"{'stable' if arm.check.stable else 'UNSTABLE'} together on the matrix data, frozen at each pose):"]
    lines += [f"  joint {j}: {arm.status[j]}" for j in sorted(arm.status)]
    if rates is not None:
        lines += rate_lines(rates)
    return "\n".join(lines)


def theta_rates(arm, result) -> dict[int, dict]:
    """Per scheduled joint theta along the task (:meth:`DrummingResult.theta_rates`) against its
    slowest frozen loop's crossover: the frozen checks stand for the moving loop when the relative
    rate is well below it."""
    rates = result.theta_rates()
    out = {}
    for j in arm.scheduled_joints:
        lo, hi, rate = rates[j - 1]
        zeta = float(min(arm.designs[j].result.zetas))
        out[j] = {"theta_min": lo, "theta_max": hi, "max_rate_per_s": rate, "min_zeta_rad_s": zeta, "rate_over_zeta": rate / zeta}
    return out


def rate_lines(rates: dict[int, dict]) -> list[str]:
    """The lines of :func:`theta_rates`' figures."""
    if not rates:
        return []
    lines = ["theta along the task (the simulated link angles): its range, its largest |d theta/dt| / theta, and that "
             "against the joint's slowest loop crossover (zeta) among its configurations:"]
    lines += [f"  joint {j}: {r['theta_min']:.4g}-{r['theta_max']:.4g} kg m^2, at most {r['max_rate_per_s']:.3g} 1/s, "
              f"{r['rate_over_zeta']:.2f} of zeta {r['min_zeta_rad_s']:.3g} rad/s" for j, r in rates.items()]
    return lines


@_guard
def cmd_compare(args: argparse.Namespace) -> int:
    """Run the drumming task for every method and fjrtune's scheduled design (``--schedule D``, degree
    D; 0 leaves it out) and tabulate the RMS errors, the acoustic consistency and each joint's
    schedule."""
    from fjrtune.robot.drumming import run_drumming

    if args.json:
        check_output(args.json, "--json", "compare.json")
    plan = _plan(args.transition)  # checks the transition before the designs
    rows, sounds, docs = [], [], []
    scheduled = scheduled_rates = None
    for method in METHODS + ((SCHEDULED_LABEL,) if args.schedule else ()):
        with Progress(f"compare: {method}") as progress:
            if method == SCHEDULED_LABEL:
                arm, radius = _scheduled_arm(args.schedule, progress)
                controllers, design_doc, scheduled = arm.controllers, _scheduled_doc(arm, radius), arm
            else:
                controllers, arm = _design_missing({}, None, method, progress)
                design_doc = {"source": arm.source, "sweeps": len(arm.sweep_changes), "converged": arm.converged,
                              "coupled_stable": arm.check.stable, "notes": arm.notes}
            result = run_drumming(controllers, transition_s=args.transition, feedforward=args.feedforward,
                                  method=method, plan=plan, progress=progress)
        if method == SCHEDULED_LABEL:
            scheduled_rates = theta_rates(arm, result)  # one pass of Pinocchio over the run, for the JSON and the lines
            design_doc["theta_rates"] = {str(j): r for j, r in scheduled_rates.items()}
        rows.append((method, result.joints))
        sounds.append((method, result.consistency))
        docs.append({"method": method, "realtime_factor": result.realtime_factor,
                     "joints": [j.to_dict() for j in result.joints],
                     "strikes": [s.to_dict() for s in result.strikes],
                     "acoustic": [c.to_dict() for c in result.consistency],
                     "design": design_doc})
        missed = sum(s.time_s is None for s in result.strikes)
        print(f"{method}: {len(result.strikes) - missed}/{len(result.strikes)} strikes, "
              f"real-time factor {result.realtime_factor:.1f}x", file=sys.stderr)
    print(compare_table(rows))
    print()
    print(acoustic_table(sounds))
    if scheduled is not None:
        print()
        print(schedule_lines(scheduled, scheduled_rates))
    if args.json:
        _write_json(args.json, {"format": "fjrtune.drumming-compare/1", "transition_s": args.transition, "methods": docs})
        print(f"-> {args.json}")
    return ExitCode.OK


# ------------------------------------------------------------------------------ register
def register(subparsers) -> None:
    """Add measure, estimate, simulate and compare to an argparse subparsers object."""
    p = subparsers.add_parser("measure", help="measure FRFs (one joint, or the 7 x 7 matrix) on the simulated Panda",
                              description="Multisine FRF measurement (0.1-100 Hz) of one joint at configurations "
                                          "spanning its reflected link inertia (FRF CSV format), or with --all-joints "
                                          "of the 7 x 7 matrix G, torques -> link angles, at configurations spanning "
                                          "the inertias of joints 1-3 over the drumming workspace (FRF matrix CSV).")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--joint", type=int, choices=range(1, N_JOINTS + 1), metavar="J", help="joint 1..7")
    which.add_argument("--all-joints", action="store_true",
                       help="the 7 x 7 FRF matrix (torques -> link angles), all joints excited at once")
    p.add_argument("--configs", type=int, default=8, metavar="N", help="number of configurations (default 8)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of pose sampling and noise (default 0)")
    p.add_argument("--gains", default=None, metavar="FILE_OR_DIR",
                   help="with --all-joints: close these link-side controllers during the measurement (gains file, "
                        "set or folder); other joints keep the 5 Hz holding loops")
    p.add_argument("-o", "--output", required=True, metavar="FILE.csv")
    p.set_defaults(func=cmd_measure, command="measure")

    p = subparsers.add_parser("estimate", help="FRFs from your own time-domain log (t,u,y[,config])",
                              description="Periodic averaging of a multisine log: columns t (s), u (motor torque), "
                                          "y (link angle) and optionally config; writes the FRF CSV format.")
    p.add_argument("log", metavar="LOG.csv")
    p.add_argument("-o", "--output", required=True, metavar="FILE.csv")
    p.add_argument("--period", type=_positive_float, default=None, metavar="SECONDS",
                   help="excitation period (default: detected from u)")
    p.add_argument("--discard", type=_count, default=1, metavar="N", help="leading periods to discard (default 1)")
    p.add_argument("--joint", default=None, metavar="J", help="joint name to store in the file's metadata")
    p.set_defaults(func=cmd_estimate, command="estimate")

    p = subparsers.add_parser("simulate", help="run the drumming task on the simulated arm",
                              description="Strike D1 -> D4, two strikes per drum at 120 BPM, with each joint's "
                                          "discrete controller (from --gains, or synthesized from the bundled FRFs).")
    p.add_argument("--gains", default=None, metavar="FILE_OR_DIR", help="gains file, gains set, or folder of them")
    p.add_argument("--method", choices=METHODS, default="fjrtune", help="synthesis method without --gains")
    p.add_argument("--transition", type=_positive_float, default=0.4, metavar="S",
                   help="duration of the moves between drums (0.4 fast, 1.0 slow)")
    p.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                   help="feedback only: no inverse-dynamics feedforward of the reference")
    p.add_argument("--json", default=None, metavar="OUT.json")
    p.add_argument("--html", default=None, metavar="replay.html", help="standalone 3D replay (meshcat static HTML)")
    p.add_argument("--save-gains", default=None, metavar="OUT.json",
                   help="write the designed controllers as a gains set with their coupled check")
    p.add_argument("--schedule", type=int, choices=(1, 2), default=None, metavar="D",
                   help="fjrtune's coupled design with each joint whose theta M(q)[j,j] varies scheduled on it "
                        "(1 affine, 2 quadratic); the others keep their fixed design")
    p.set_defaults(func=cmd_simulate, command="simulate")

    p = subparsers.add_parser("compare", help="the drumming task for every method, RMS errors side by side",
                              description="Design the arm's seven joints with every method (fjrtune, model, heuristic; "
                                          "the coupled procedure on the bundled FRFs) and fjrtune's design scheduled "
                                          "on M(q)[j,j] (unless --schedule 0), run the drumming task on the "
                                          "simulated Panda with each set and print the RMS tracking errors per joint "
                                          "(free motion and impacts) and the strikes' acoustic consistency side by side.")
    p.add_argument("--transition", type=_positive_float, default=0.4, metavar="S",
                   help="duration of the moves between drums in s (0.4 fast, 1.0 slow; default 0.4)")
    p.add_argument("--no-feedforward", dest="feedforward", action="store_false",
                   help="feedback only: no inverse-dynamics feedforward of the reference")
    p.add_argument("--json", default=None, metavar="OUT.json")
    p.add_argument("--schedule", type=int, choices=(0, 1, 2), default=1, metavar="D",
                   help="the 'fjrtune scheduled' column: fjrtune's coupled design with each joint whose theta "
                        "M(q)[j,j] varies scheduled on it, as simulate --schedule D (1 affine, the default; "
                        "2 quadratic; 0 leaves the column out)")
    p.set_defaults(func=cmd_compare, command="compare")


def run(argv: Sequence[str]) -> int:
    """Parse ``argv`` with only these subcommands and run it (for tests and scripts)."""
    parser = argparse.ArgumentParser(prog="fjrtune")
    register(parser.add_subparsers(dest="command", required=True))
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exc:  # argparse already printed the usage error
        return int(exc.code or 0)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
