"""The ``fjrtune`` command line: ``synth`` here, the robot's commands and ``serve`` registered from their modules.

Exit status: 0 success, 2 bad input or an impossible spec, 3 a spec that cannot be met; stopped
by a signal, 128 + its number (what a shell reports for a process the signal ended): 130 after
Ctrl-C (SIGINT), 143 after SIGTERM, 129 after SIGHUP. Each of the three stops a command the same
clean way (its searches cancelled, the worker processes shut down) with one line on stderr, no
traceback; see :func:`main`.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import contextlib
import errno
import importlib.resources
import ipaddress
import os
import re
import signal
import socket
import sys
from pathlib import Path
from typing import Iterator, NoReturn, Sequence

from fjrtune.solver.methods import DRIVE_TS_S, METHODS
from fjrtune.solver.scheduled import SCHEDULE_DEGREES

from .exit_codes import ExitCode

SAMPLE_FRF = "sample_frf.csv"
# Drive sample times synth accepts: 1 MHz to 10 Hz. Below ~1e-8 s the Tustin controller's
# coefficients lose the digits that hold its low-frequency poles (at 1e-9 s the sample's design is
# unstable), and 1e-300 s overflows the synthesis' pole bound.
MIN_TS_S, MAX_TS_S = 1e-6, 0.1


class _Parser(argparse.ArgumentParser):
    """argparse that exits with status 2 and one line on stderr: the problem and where to look
    (argparse's usage block would make it several lines)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(ExitCode.BAD_INPUT, f"{self.prog}: error: {message}; see '{self.prog} --help'\n")


def bundled_path(name: str) -> Path:
    """Path of a file in ``fjrtune.static_data``."""
    return Path(str(importlib.resources.files("fjrtune.static_data").joinpath(name)))


def _add_synth(sub) -> None:
    p = sub.add_parser("synth", help="tune one joint's controller on FRF data", description="Tune a fixed-order controller on every configuration of an FRF file at once.")
    p.add_argument("frf", nargs="?", help=f"FRF CSV file (default: the bundled {SAMPLE_FRF})")
    _add_spec_arguments(p)
    p.add_argument("--order", type=int, default=2, help="controller order, default 2")
    p.add_argument("--integrator", action="store_true", help="fix an integrator in the controller")
    p.add_argument("--discrete", action="store_true", help="synthesize in z at --ts directly")
    p.add_argument("--ts", type=float, default=DRIVE_TS_S, help=f"drive sample time in s, {MIN_TS_S:g} to {MAX_TS_S:g}, default {DRIVE_TS_S:g}")
    p.add_argument("--method", choices=METHODS, default="fjrtune")
    p.add_argument("--schedule", type=int, choices=SCHEDULE_DEGREES, metavar="D",
                   help="gain-schedule the controller on the FRF's theta column: coefficients polynomial in theta of degree D "
                        "(1 affine, 2 quadratic); needs a theta that varies between configurations")
    p.add_argument("-o", "--output", help="gains file to write (JSON, fjrtune.gains/1)")
    p.add_argument("--header", help="C header to write: the drive's controller as biquads, and with --schedule its schedule on theta")
    p.set_defaults(func=run_synth)


def _add_spec_arguments(p: argparse.ArgumentParser) -> None:
    """One flag per field of :class:`~fjrtune.solver.specs.Spec`, from the field's description."""
    from dataclasses import fields

    from fjrtune.solver.specs import Spec

    for f in fields(Spec):
        m = f.metadata
        default = f"default {f.default:g}" + (f" ({m['off']})" if "off" in m else "")
        p.add_argument(f"--{m['flag']}", dest=f.name, type=type(f.default), default=f.default, metavar=m.get("metavar", m["flag"].upper()),
                       help=f"{m['help']}{m.get('sep', ', ')}{default}")


def stiffness_text(a) -> str:
    """A configuration's reached dynamic stiffness min 1/|G S| and where, as the tables show it."""
    if a.stiffness_freq_hz is None or not a.min_stiffness < float("inf"):
        return f"{'-':>10}{'-':>8}"
    at = "DC" if a.stiffness_freq_hz == 0 else f"{a.stiffness_freq_hz:.3g}"
    return f"{a.min_stiffness:>10.4g}{at:>8}"



def _format_summary(d) -> str:
    lines = [
        f"method {d.options.method}: zeta = {d.zeta_rad_s:.4g} rad/s, "
        f"{d.iterations} iterations, {d.seconds:.2f} s"
        + (f" ({d.synthesis.status.value})" if d.synthesis is not None else ""),
        f"{'configuration':<16}{'theta':>9}{'GM':>8}{'PM deg':>8}{'MM':>7}{'|S|max':>8}{'|T|max':>8}{'|U|max':>10}{'BW Hz':>8}"
        f"{'K min':>10}{'at Hz':>8}  stable",
    ]
    for a in d.analysis:
        theta = "" if a.theta is None else f"{a.theta:.4g}"
        gm = "inf" if a.gain_margin == float("inf") else f"{a.gain_margin:.3g}"
        pm = "inf" if a.phase_margin_deg == float("inf") else f"{a.phase_margin_deg:.1f}"
        bw = "-" if a.bandwidth_hz is None else f"{a.bandwidth_hz:.3g}"
        lines.append(
            f"{a.name[:15]:<16}{theta:>9}{gm:>8}{pm:>8}{a.modulus_margin:>7.3f}{a.peak_s:>8.3f}{a.peak_t:>8.3f}{a.peak_u:>10.4g}{bw:>8}"
            f"{stiffness_text(a)}  {'yes' if a.stable else 'NO'}"
        )
    if d.synthesis is not None and len(d.synthesis.starts) > 1:
        lines.append("starts: " + ", ".join(f"{o.name} {o.zeta_rad_s:.4g} ({o.status.value})" for o in d.synthesis.starts))
    if d.notes:
        lines.append(d.notes)
    for v in ([] if d.synthesis is None else d.synthesis.warnings):
        lines.append(f"warning: {v}")
    for v in d.violations:
        lines.append(f"warning: {v}")
    for v in d.discrete_violations:
        lines.append(f"warning: discrete controller ({d.discrete_method}, ts={d.options.ts_s} s): {v}")
    return "\n".join(lines)


def _format_schedule(sd) -> str:
    """The scheduled design's table: each configuration's zeta fixed, alone and scheduled."""
    r = sd.result
    if r.controller is None:
        return "\n".join([f"schedule: none ({r.diagnosis})"] + [f"warning: schedule: {w}" for w in r.warnings])
    c = r.controller
    lines = [f"schedule of degree {c.degree} on theta (x = (theta - {c.center:.6g}) / {c.scale:.6g}): worst ratio to each "
             f"configuration designed alone {r.ratio:.3f}, geometric-mean gain over the fixed design {r.gain:.3f}, {r.seconds:.2f} s; "
             f"verified for theta in [{c.theta_range[0]:.6g}, {c.theta_range[1]:.6g}] ({r.verified_thetas.size} values between "
             "the configurations)",
             f"{'configuration':<16}{'theta':>10}{'zeta fixed':>12}{'alone':>10}{'scheduled':>11}  stable"]
    for cfg, a, z, f, al in zip(sd.fixed.frf.configs, r.analysis, r.zetas, r.fixed_zetas, r.alone_zetas):
        lines.append(f"{cfg.name[:15]:<16}{cfg.theta:>10.4g}{f:>12.4g}{al:>10.4g}{z:>11.4g}  {'yes' if a.stable else 'NO'}")
    lines.extend(f"warning: schedule: {w}" for w in r.warnings)
    lines.extend(f"warning: scheduled drive controller (ts={sd.fixed.options.ts_s} s): {v}" for v in sd.discrete_violations)
    return "\n".join(lines)


def _schedule_unmet(sd) -> str | None:
    """Why a scheduled design must not be written (None when it may)."""
    r = sd.result
    if r.controller is None:
        return f"no schedule: {r.diagnosis}; the fixed design above meets the spec (run without --schedule to write it)"
    bad = [a.name for a in r.analysis if not a.stable] + [a.name for a in sd.discrete_analysis if not a.stable]
    if bad:
        return f"the scheduled controller is unstable on configuration '{bad[0]}'"
    if sd.discrete_violations:
        return f"the scheduled drive controller misses the spec: {sd.discrete_violations[0]}"
    return None


def _unmet(d) -> str | None:
    """Why a finished design must not be written: its first problem on the data in words (the
    controller as designed, then the drive's discrete one), or None when both meet the spec."""
    for analysis, problems, what in (
        (d.analysis, d.violations, "the controller"),
        (d.discrete_analysis, d.discrete_violations, f"the discrete controller ({d.discrete_method}, ts={d.options.ts_s:g} s)"),
    ):
        if not problems:
            continue
        lost = [a for a in analysis if not a.nyquist_evaluated]
        first = f"configuration '{lost[0].name}': {lost[0].stability_text()}" if lost else problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return f"{what} fails on the data: {first}{more}"
    return None


def run_synth(args: argparse.Namespace) -> int:
    """``fjrtune synth``."""
    from fjrtune.solver.design import DesignError, DesignOptions, design
    from fjrtune.solver.frf import FRFData
    from dataclasses import fields

    from fjrtune.solver.gains import write_gains
    from fjrtune.solver.specs import Spec

    try:
        if not MIN_TS_S <= args.ts <= MAX_TS_S:  # also refuses nan
            raise ValueError(
                f"sample time --ts {args.ts:g} s is outside {MIN_TS_S:g} to {MAX_TS_S:g} s; give the drive's "
                "sample time (0.001 for a 1 kHz drive)"
            )
        if args.output:
            from .robot_commands import check_output

            check_output(args.output, "-o", "gains.json")  # before the design, not after it
        if args.header:
            from .robot_commands import check_output

            check_output(args.header, "--header", "fjrtune_gains.h")
        path = Path(args.frf) if args.frf else bundled_path(SAMPLE_FRF)
        frf = FRFData.from_csv(path)
        spec = Spec(**{f.name: getattr(args, f.name) for f in fields(Spec)})
        options = DesignOptions(spec=spec, order=args.order, integrator=args.integrator, discrete=args.discrete, ts_s=args.ts, method=args.method)
        if args.schedule is not None:
            from fjrtune.solver.scheduled_design import design_scheduled

            scheduled = design_scheduled(frf, options, args.schedule)
            result = scheduled.fixed
        else:
            scheduled, result = None, design(frf, options)
    except DesignError as exc:
        print(f"fjrtune synth: the spec cannot be met: {exc}", file=sys.stderr)
        return ExitCode.NOT_MET
    except ValueError as exc:
        print(f"fjrtune synth: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    print(f"FRF: {frf.source} ({len(frf.configs)} configurations{', joint ' + frf.joint if frf.joint else ''})")
    print(_format_summary(result))
    if scheduled is not None:
        print(_format_schedule(scheduled))
    problem = _unmet(result)
    if problem is None and scheduled is not None:
        problem = _schedule_unmet(scheduled)
    if problem is not None:
        # Not a success: no gains file, the diagnosis on stderr (issue 10: an unstable drive
        # controller used to be written with exit status 0).
        where = f"; '{args.output}' not written" if args.output else ""
        print(f"fjrtune synth: the spec cannot be met: {problem}{where}; relax the spec or change --ts", file=sys.stderr)
        return ExitCode.NOT_MET
    if args.output:
        try:
            write_gains(args.output, (scheduled or result).gains())
        except OSError as exc:
            print(f"fjrtune synth: cannot write gains file '{args.output}': {exc.strerror}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        print(f"gains written to {args.output}")
    if args.header:
        from .export import DriveJoint, c_header

        joint = int(frf.joint) if frf.joint and str(frf.joint).isdigit() else 1
        drive = DriveJoint.of(result, f"fjrtune synth on {frf.source}")
        if scheduled is not None:
            drive = dataclasses.replace(drive, scheduled=scheduled.discrete)
        try:
            Path(args.header).write_text(c_header({joint: drive}, ts_s=args.ts))
        except OSError as exc:
            print(f"fjrtune synth: cannot write C header '{args.header}': {exc.strerror}", file=sys.stderr)
            return ExitCode.BAD_INPUT
        print(f"C header written to {args.header}")
    return ExitCode.OK


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="open the tuning dashboard in the browser",
                       description="Serve the tuning dashboard (viser) on the bundled 7-joint FRFs or your own, and print its URL.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--frf", nargs="*", default=None, help="FRF CSV files to load instead of the bundled 7-joint data")
    p.add_argument(
        "--no-robot", dest="robot", action="store_false",
        help="no 3D arm: for a browser without WebGL hardware acceleration, where drawing the Panda's meshes takes the CPU",
    )
    p.set_defaults(func=run_serve)


# A busy --port moves on to the next free one, as viser would (it does so without a word).
PORT_TRIES = 100
_HOST_HINT = "use 127.0.0.1 (this machine only), 0.0.0.0 (all interfaces) or an address of this machine"


def _bind_all(addresses: list[tuple], port: int) -> None:
    """Bind (and release) every address at ``port`` the way asyncio's server will; OSError if one fails."""
    sockets = []
    try:
        for family, sockaddr in addresses:
            sock = socket.socket(family, socket.SOCK_STREAM)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio.create_server
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            sock.bind((sockaddr[0], port, *sockaddr[2:]))
    finally:
        for sock in sockets:
            sock.close()


def serve_port(host: str, port: int) -> int:
    """The port ``serve`` will listen on: ``port``, or the next free one when it is busy.

    viser's own start hangs without a message on an address it cannot bind (it tries the next
    1000 ports) and dies in its thread on a port out of range, so both are checked here first.

    Raises
    ------
    ValueError
        A port outside 1..65535, a host that is no valid address or cannot be resolved, an address
        that is not this machine's, a port that needs privileges, or no free port nearby.
    """
    if not 1 <= port <= 65535:
        raise ValueError(f"--port {port} is outside 1 to 65535; use a port such as 8080")
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"--host {host} is not a valid IPv4 address (four numbers 0 to 255); {_HOST_HINT}") from None
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        reason = exc.strerror if isinstance(exc, socket.gaierror) else "not a valid host name"
        raise ValueError(f"--host {host} cannot be resolved ({reason}); {_HOST_HINT}") from None
    addresses = list(dict.fromkeys((family, sockaddr) for family, _, _, _, sockaddr in infos))
    for candidate in range(port, min(port + PORT_TRIES, 65536)):
        try:
            _bind_all(addresses, candidate)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                continue
            if exc.errno == errno.EADDRNOTAVAIL:
                raise ValueError(f"--host {host} is not an address of this machine, so nothing can listen on it; {_HOST_HINT}") from None
            if exc.errno == errno.EACCES:
                raise ValueError(f"--port {port}: permission denied (ports below 1024 need administrator rights); use a port such as 8080") from None
            raise ValueError(f"cannot listen on {host} port {candidate} ({exc.strerror}); try another --host or --port") from None
        return candidate
    raise ValueError(f"ports {port} to {candidate} on {host} are all in use; pick another --port")


def run_serve(args: argparse.Namespace) -> int:
    """``fjrtune serve``."""
    try:
        port = serve_port(args.host, args.port)
        if args.frf:  # refuse data too large to design on before the server starts
            from fjrtune.solver.frf import FRFData
            from fjrtune.solver.limits import check_design_size

            for path in args.frf:
                check_design_size(FRFData.from_csv(path))
    except ValueError as exc:
        print(f"fjrtune serve: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if port != args.port:
        print(f"fjrtune serve: port {args.port} is in use, serving on port {port} instead", flush=True)
    from fjrtune.app import dashboard

    try:
        dashboard.serve(args.host, port, args.frf, show_robot=args.robot)
    except ValueError as exc:
        print(f"fjrtune serve: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        pass
    return ExitCode.OK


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
    from fjrtune.app import check_command

    check_command.register(sub)
    return parser


# Signals that stop a command as Ctrl-C does (a service manager's stop, a closed terminal).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def _stop_signals() -> Iterator[list[int]]:
    """Turn the first of :data:`STOP_SIGNALS` into KeyboardInterrupt in the main thread and
    record it in the list yielded.

    Every path that stops cleanly on Ctrl-C (the multi-start's cancel in ``synth``, the
    dashboard's serve loop) then does so on SIGTERM and SIGHUP too; without this SIGTERM would
    end the process on the spot and leave its workers waiting for work. After the first, the
    signals take their default action again: a second one ends the process at once (its workers
    end with it, :func:`fjrtune.solver.cancel.end_with_parent`). The previous handlers come back
    when no signal came (``main`` called in a test); outside the main thread nothing is changed.
    """
    received: list[int] = []
    owner = os.getpid()

    def stop(signum: int, _frame) -> None:
        if os.getpid() != owner:  # a forked worker before its initializer set its own handlers
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)  # the signal's default action: a quiet end
            return
        received.append(signum)
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_DFL)
        raise KeyboardInterrupt

    try:
        previous = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    except ValueError:  # not the main thread: signals are not ours to handle
        yield received
        return
    try:
        yield received
    finally:
        if not received:
            for s, handler in previous.items():
                signal.signal(s, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fjrtune`` console script.

    Ctrl-C, SIGTERM and SIGHUP stop the command cleanly: stderr has one line naming the signal
    and the process ends with status 128 + the signal's number (130, 143, 129) without
    returning (:func:`_exit_stopped`). Whatever the command raises while it stops (a worker pool
    torn down under a search, say) is part of the stop, not an error of its own.
    """
    status = ExitCode.OK
    with _stop_signals() as received:
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
            status = int(args.func(args) or 0)
        except BaseException:
            if not received:
                raise
    if received:
        print(f"fjrtune: stopped by {signal.Signals(received[0]).name}", file=sys.stderr)
        _exit_stopped(128 + received[0])
    return status


def _exit_stopped(status: int) -> NoReturn:
    """End the process after a stop signal: the exit handlers run (the multi-start pool's
    shutdown, multiprocessing's clean-up), the interpreter's finalization does not.

    Finalization ends the daemon threads still running (the dashboard's coupled-aware defaults,
    10-40 s of designs, or a design not yet back from its cancelled subproblem) with pthread_exit
    as they come back from native code, and the unwinding through a solver extension's frames
    then aborts the process ("FATAL: exception not rethrown", status -6, on most Ctrl-Cs to
    ``fjrtune serve`` during the defaults).
    """
    sys.stdout.flush()
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    sys.exit(main())
