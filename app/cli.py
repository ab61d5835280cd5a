"""The ``fjrtune`` command line: ``synth`` here, the robot's commands and ``serve`` registered from their modules.

Exit status: 0 success, 2 bad input or an impossible spec, 3 a spec that cannot be met.
"""

from __future__ import annotations

import argparse
import importlib.resources
import sys
from pathlib import Path
from typing import Sequence

EXIT_OK, EXIT_BAD_INPUT, EXIT_INFEASIBLE = 0, 2, 3
SAMPLE_FRF = "sample_frf.csv"


class _Parser(argparse.ArgumentParser):
    """argparse that exits with status 2 and one line on stderr (its default, kept explicit)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"fjrtune: error: {message}\n")


def bundled_path(name: str) -> Path:
    """Path of a file in ``fjrtune.static_data``."""
    return Path(str(importlib.resources.files("fjrtune.static_data").joinpath(name)))


def _add_synth(sub) -> None:
    p = sub.add_parser("synth", help="tune one joint's controller on FRF data", description="Tune a fixed-order controller on every configuration of an FRF file at once.")
    p.add_argument("frf", nargs="?", help=f"FRF CSV file (default: the bundled {SAMPLE_FRF})")
    p.add_argument("--gm", type=float, default=2.0, help="gain margin g_m (> 1), default 2")
    p.add_argument("--pm", type=float, default=30.0, help="phase margin phi_m in degrees, in (0, 90), default 30")
    p.add_argument("--mt", type=float, default=1.3, help="bound M_t on |T|, default 1.3")
    p.add_argument("--alpha", type=float, default=0.0, help="bound |alpha U| <= 1 on the control effort, default 0 (off)")
    p.add_argument("--n", type=int, default=2, help="roll-off order of W_T, default 2")
    p.add_argument("--tau", type=float, default=0.0, help="roll-off time constant of W_T in s, default 0 (no roll-off)")
    p.add_argument("--order", type=int, default=2, help="controller order, default 2")
    p.add_argument("--integrator", action="store_true", help="fix an integrator in the controller")
    p.add_argument("--discrete", action="store_true", help="synthesize in z at --ts directly")
    p.add_argument("--ts", type=float, default=0.001, help="drive sample time in s, default 0.001")
    p.add_argument("--method", choices=("fjrtune", "model", "heuristic"), default="fjrtune")
    p.add_argument("-o", "--output", help="gains file to write (JSON, fjrtune.gains/1)")
    p.set_defaults(func=run_synth)


def _format_summary(d) -> str:
    lines = [
        f"method {d.options.method}: zeta = {d.zeta_rad_s:.4g} rad/s, "
        f"{d.iterations} iterations, {d.seconds:.2f} s"
        + (f" ({d.synthesis.status})" if d.synthesis is not None else ""),
        f"{'configuration':<16}{'theta':>9}{'GM':>8}{'PM deg':>8}{'MM':>7}{'|S|max':>8}{'|T|max':>8}{'|U|max':>10}{'BW Hz':>8}  stable",
    ]
    for a in d.analysis:
        theta = "" if a.theta is None else f"{a.theta:.4g}"
        gm = "inf" if a.gain_margin == float("inf") else f"{a.gain_margin:.3g}"
        pm = "inf" if a.phase_margin_deg == float("inf") else f"{a.phase_margin_deg:.1f}"
        bw = "-" if a.bandwidth_hz is None else f"{a.bandwidth_hz:.3g}"
        lines.append(
            f"{a.name[:15]:<16}{theta:>9}{gm:>8}{pm:>8}{a.modulus_margin:>7.3f}{a.peak_s:>8.3f}{a.peak_t:>8.3f}{a.peak_u:>10.4g}{bw:>8}  {'yes' if a.stable else 'NO'}"
        )
    if d.notes:
        lines.append(d.notes)
    for v in d.violations:
        lines.append(f"warning: {v}")
    for v in d.discrete_violations:
        lines.append(f"warning: discrete controller ({d.discrete_method}, ts={d.options.ts_s} s): {v}")
    return "\n".join(lines)


def run_synth(args: argparse.Namespace) -> int:
    """``fjrtune synth``."""
    from fjrtune.solver.design import DesignError, DesignOptions, design
    from fjrtune.solver.frf import FRFData
    from fjrtune.solver.gains import write_gains
    from fjrtune.solver.specs import Spec

    try:
        path = Path(args.frf) if args.frf else bundled_path(SAMPLE_FRF)
        frf = FRFData.from_csv(path)
        spec = Spec(gm=args.gm, pm_deg=args.pm, mt=args.mt, alpha=args.alpha, n=args.n, tau_s=args.tau)
        options = DesignOptions(spec=spec, order=args.order, integrator=args.integrator, discrete=args.discrete, ts_s=args.ts, method=args.method)
        result = design(frf, options)
    except DesignError as exc:
        print(f"fjrtune synth: the spec cannot be met: {exc}", file=sys.stderr)
        return EXIT_INFEASIBLE
    except ValueError as exc:
        print(f"fjrtune synth: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"FRF: {frf.source} ({len(frf.configs)} configurations{', joint ' + frf.joint if frf.joint else ''})")
    print(_format_summary(result))
    if args.output:
        try:
            write_gains(args.output, result.gains())
        except OSError as exc:
            print(f"fjrtune synth: cannot write gains file '{args.output}': {exc.strerror}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"gains written to {args.output}")
    return EXIT_OK


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="open the tuning dashboard in the browser")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--frf", nargs="*", default=None, help="FRF CSV files to load instead of the bundled 7-joint data")
    p.add_argument(
        "--no-robot", dest="robot", action="store_false",
        help="no 3D arm: for a browser without WebGL hardware acceleration, where drawing the Panda's meshes takes the CPU",
    )
    p.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    """``fjrtune serve``."""
    from fjrtune.app import dashboard

    try:
        dashboard.serve(args.host, args.port, args.frf, show_robot=args.robot)
    except ValueError as exc:
        print(f"fjrtune serve: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The full parser with every subcommand."""
    parser = _Parser(prog="fjrtune", description="Tune flexible-joint robot controllers directly from measured FRF data.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_synth(sub)
    _add_serve(sub)
    try:
        from fjrtune.app import robot_commands
    except ImportError:
        robot_commands = None
    if robot_commands is not None:
        robot_commands.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fjrtune`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
