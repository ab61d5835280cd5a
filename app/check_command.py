"""``fjrtune check``: a set of joint controllers closed together on matrix FRF data.

Prints, per configuration of the matrix data, the generalized Nyquist test of all loops together
(det(I + G C), with the open-loop unstable poles counted) and the least-damped closed-loop mode
the data show, and per joint its margins on its effective plant with the other loops closed.
Exit status 0 when everything is stable, 3 when not, 2 for bad input. ``-o`` writes the gains set
with the result as its ``coupled`` block.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .exit_codes import ExitCode

def _warn(message: str) -> None:
    print(f"fjrtune check: warning: {message}", file=sys.stderr)


def _spec_of(gains, where: str) -> object | None:
    """The Spec a gains file's ``spec`` block describes, or None when it gives none (no block), or
    one the check cannot use (keys missing, a bad value): then a warning names the key and value,
    and the joint is checked without a spec."""
    try:
        return gains.stored_spec()
    except ValueError as exc:
        _warn(f"{where}: {exc}; its loops are checked without a spec")
    return None


def _inf(x: float | None, fmt: str) -> str:
    return "inf" if x is None or x == float("inf") else format(x, fmt)


def format_check(check, ts_s: float | None) -> str:
    """The check as text: one table of the configurations, one of the joints (worst over configurations)."""
    from fjrtune.solver.coupled import MAX_PHASE_STEP_DEG

    lines = [f"coupled check on {check.source or 'matrix data'}: {len(check.configs)} configurations, joints "
             f"{', '.join(check.labels)}",
             "", "config        all loops (gen. Nyquist)   least-damped mode [Hz, 1/s, |z|]"]
    for c in check.configs:
        st = ("stable" if c.stability.stable else f"UNSTABLE ({c.stability.unstable_poles} poles)"
              if c.stability.unstable_poles else
              f"UNRESOLVED at {c.stability.max_phase_step_hz:.3g} Hz")
        mode = "-" if c.mode is None else (f"{c.mode.freq_hz:6.2f} Hz  {c.mode.decay_1_s:7.2f} 1/s"
                                           + (f"  {c.mode.pole_radius(ts_s):.5f}" if ts_s else ""))
        lines.append(f"{c.name[:12]:<12}  {st:<25}  {mode}")
    lines += ["", "joint  on its effective plant, worst over the configurations:",
              "joint     GM   PM deg     MM   |S|max   |T|max     K min   at Hz   stable"]
    for j, label in enumerate(check.labels):
        loops = [c.loops[j] for c in check.configs]
        gm = min(a.gain_margin for a in loops)
        pm = min(a.phase_margin_deg for a in loops)
        stable = all(a.stable for a in loops)
        stiff = min(loops, key=lambda a: a.min_stiffness)  # the least stiff configuration, and where
        at = "-" if stiff.stiffness_freq_hz is None else ("DC" if stiff.stiffness_freq_hz == 0 else f"{stiff.stiffness_freq_hz:.3g}")
        lines.append(f"{label:>5}  {_inf(gm, '5.2f'):>5}  {_inf(pm, '7.1f'):>7}  {min(a.modulus_margin for a in loops):5.3f}"
                     f"  {max(a.peak_s for a in loops):7.3f}  {max(a.peak_t for a in loops):7.3f}  {_inf(stiff.min_stiffness, '8.4g'):>8}"
                     f"  {at:>6}   {'yes' if stable else 'NO'}")
    worst = check.least_damped
    lines.append("")
    if worst is not None:
        lines.append(f"least-damped mode: {worst[1].freq_hz:.2f} Hz, decaying at {worst[1].decay_1_s:.2f} 1/s "
                     f"(configuration '{worst[0]}')")
    for c in check.configs:
        if not c.stability.resolved:
            lines.append(f"configuration '{c.name}': det(I + G C) turns by {c.stability.max_phase_step_deg:.0f} deg between "
                         f"two lines near {c.stability.max_phase_step_hz:.3g} Hz (more than "
                         f"{MAX_PHASE_STEP_DEG:.0f}): a closed-loop pole may sit near the axis there, unseen by the "
                         "winding; measure finer lines there")
    lines.append("all loops together: " + ("stable on every configuration" if check.stable else "NOT stable"))
    return "\n".join(lines)


def run_check(args: argparse.Namespace) -> int:
    """``fjrtune check``."""
    from fjrtune.robot.controllers import load_controllers
    from fjrtune.solver.coupled import check_decentralized
    from fjrtune.solver.gains import GAINS_SET_FORMAT, gains_set_to_dict, read_gains_any

    try:
        if args.output:  # before the check runs
            from fjrtune.app.robot_commands import check_output

            check_output(args.output, "-o", "checked.json")
        controllers = load_controllers(args.gains, warn=_warn)
        gains = {}
        path = Path(args.gains)
        if path.is_file():
            gains = {j: g for j, g in read_gains_any(path).items() if j is not None}
        if args.frf:
            from fjrtune.solver.frf_matrix import FRFMatrixData

            matrix = FRFMatrixData.from_csv(args.frf)
            configs, labels, source = list(matrix.configs), list(matrix.labels), Path(args.frf).name
        else:
            from fjrtune.robot.coupled_design import default_matrix

            matrix = default_matrix()
            configs, labels, source = list(matrix.configs), list(matrix.labels), matrix.source
        missing = [lab for lab in labels if not lab.isdigit() or int(lab) not in controllers]
        if missing:
            raise ValueError(f"'{args.gains}' has no controller for joint(s) {', '.join(missing)} of the matrix data "
                             f"(joints {', '.join(labels)}); give one per joint")
        if args.output and set(gains) != {int(lab) for lab in labels}:
            raise ValueError(f"-o needs a {GAINS_SET_FORMAT} file with every joint, '{args.gains}' is not one")
        order = [controllers[int(lab)] for lab in labels]
        specs = [_spec_of(gains[int(lab)], f"gains file '{args.gains}', joint {lab}") if int(lab) in gains else None
                 for lab in labels]
        check = check_decentralized(configs, order, specs, labels=labels, source=source)
    except ValueError as exc:
        print(f"fjrtune check: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    print(format_check(check, order[0].ts_s))
    if args.output:
        try:
            Path(args.output).write_text(json.dumps(gains_set_to_dict(gains, check.to_dict()), indent=2) + "\n",
                                         encoding="utf-8")
        except OSError as exc:
            print(f"fjrtune check: cannot write '{args.output}' ({exc.strerror})", file=sys.stderr)
            return ExitCode.BAD_INPUT
        print(f"-> {args.output}")
    return ExitCode.OK if check.stable else ExitCode.NOT_MET


def register(sub) -> None:
    """Add ``check`` to the main parser's subparsers."""
    p = sub.add_parser("check", help="check a gains set with all joint loops closed together on matrix FRF data",
                       description="Generalized Nyquist test of det(I + G C) on every configuration of the FRF "
                                   "matrix, the least-damped mode, and each joint's margins on its effective "
                                   "plant with the other loops closed. Exit 0 stable, 3 not stable, 2 bad input.")
    p.add_argument("gains", metavar="GAINS_SET", help="a fjrtune.gains-set/1 file (or a folder of joint<J>.json)")
    p.add_argument("--frf", default=None, metavar="MATRIX.csv",
                   help="FRF matrix CSV (default: the bundled static_data/frf/matrix.csv)")
    p.add_argument("-o", "--output", default=None, metavar="OUT.json",
                   help="write the gains set with the result as its 'coupled' block")
    p.set_defaults(func=run_check, command="check")
