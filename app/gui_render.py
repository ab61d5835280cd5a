"""A design outcome rendered for the page: figures, margins table and status line, as values.

Rendering computes only (it runs in the worker that made the design); the tab's UI layer then
puts a :class:`DesignView` on the page in one atomic update.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import plots
from .design_service import DesignOutcome
from .markup import literal


@dataclass(frozen=True)
class DesignView:
    """What the page shows of one design: the five figures, the margins table, the status line,
    and the Schedule tab's table and figure (its "off" text and empty axes without a schedule)."""

    loop: Any
    closed: Any
    nyquist: Any
    zeta: Any
    table: str
    status: str
    controller: Any = None
    schedule_table: str | None = None
    schedule: Any = None


def render_design(outcome: DesignOutcome) -> DesignView:
    """The page's plots, table and status for ``outcome``."""
    req = outcome.request
    spec = req.settings.spec()
    curves = outcome.curves
    title = f"joint {req.joint}, {literal(outcome.data.source or 'data')}"
    return DesignView(
        loop=plots.draw_loop_bode(curves, f"Open loop L = G C · {title}"),
        closed=plots.draw_closed_loop(curves, spec, outcome.zetas.get(req.settings.method), f"S, T, U and bounds · {title}"),
        nyquist=plots.draw_nyquist(curves, spec, f"Nyquist of L · {title}"),
        zeta=plots.draw_zeta_history(outcome.history, f"ζ per iteration ({req.settings.method})"),
        table=plots.margins_table_html(curves, outcome.zetas, caption=margins_caption(outcome)),
        status=status_markdown(outcome),
        controller=plots.draw_controller_bode(outcome.design, f"Controller C of joint {req.joint} ({literal(req.settings.method)})"),
        schedule_table=plots.schedule_table_html(outcome.scheduled),
        schedule=plots.draw_schedule(outcome.scheduled, f"|C(jω; θ)| against θ · joint {req.joint} ({literal(req.settings.schedule)})"
                                     if outcome.schedule is not None else ""),
    )


def drive_controller_text(design: Any) -> str:
    """How the drive's controller C(z) is made from the design, in words (plain text)."""
    if getattr(design, "drive_pending", False):
        return "the drive's controller C(z) (being made from this design)"
    discrete = getattr(design, "discrete", None)
    ts_s = getattr(discrete, "ts_s", None)
    if not ts_s:
        return "the drive's controller C(z)"
    factor = getattr(design, "discrete_gain_factor", 1.0)
    gain = "" if factor == 1.0 else f", gain × {factor:.3g}"
    return f"the drive's controller C(z) ({design.discrete_method} at {1.0 / ts_s:.4g} Hz{gain})"


def margins_caption(outcome: DesignOutcome) -> str:
    """Which controller the Margins tab's rows are (plain text)."""
    if outcome.schedule is not None:
        return (f"Each configuration with its own frozen controller C(s; θ) of the {outcome.request.settings.schedule} "
                "schedule, on the data it was designed on; the Schedule tab has each one's ζ against the fixed design's.")
    drive = drive_controller_text(outcome.design)
    return (f"The continuous design C(s) on the data it was designed on. {drive[0].upper() + drive[1:]} "
            "differs a little: its margins are in the Coupled tab (design loop / SISO loop rows).")


def status_markdown(outcome: DesignOutcome) -> str:
    """The status of a drawn design: one short line (method, joint, zeta, and "searching… best so
    far" while the multi-start goes on), a line that counts the warnings, and the rest on demand
    in a collapsed "Details" (how long it took, the data, why a carried-over default was kept, the
    drive's controller, each warning; escaped: they name configurations from the data)."""
    req = outcome.request
    method = literal(req.settings.method)
    if outcome.schedule is not None:  # zeta is then the worst configuration's; the Schedule tab has each one
        method += f", {literal(req.settings.schedule)} schedule"
    z = outcome.zetas.get(req.settings.method)
    zeta = "" if z is None else f"ζ = {z:.4g} rad/s"
    if not outcome.final:
        head = f"**{method}** · joint {req.joint} · searching… best so far {zeta}".rstrip()
    else:
        head = f"**{method}** · joint {req.joint}" + (f" · {zeta}" if zeta else "")
        if outcome.choice:  # the default carried over, or a design loaded from a file: said short
            head += " · " + ("coupled-aware default kept" if outcome.choice.startswith("the coupled-aware default")
                             else literal(outcome.choice))
    lines = [head]
    warnings = outcome.warnings
    if warnings:
        lines.append(f"**{len(warnings)} warning{'s' if len(warnings) > 1 else ''}**: see Details")
    details = [outcome.timing() if outcome.final else f"best so far after {outcome.seconds:.2f} s; the search goes on"]
    data = outcome.data
    where = "its effective plant (other joints closed)" if outcome.design_frf is not None else "its own FRF"
    details.append(f"designed on {where}: {literal(data.source or 'data')}, {len(data.names)} configurations")
    if outcome.choice:
        redesign = ("" if outcome.redesign_zeta_rad_s is None
                    else f"; the redesign on this plant reached ζ = {outcome.redesign_zeta_rad_s:.4g} rad/s")
        details.append(f"{literal(outcome.choice)}{redesign}")
    details.append(literal(drive_controller_text(outcome.design)))
    details.extend(f"**warning:** {literal(w)}" for w in warnings)
    body = "\n".join(f"- {d}" for d in details)
    return "\n\n".join(lines) + f"\n\n<details><summary>Details</summary>\n\n{body}\n\n</details>"


def whole_arm_markdown(line: str) -> str:
    """The whole-arm verdict line (:func:`~fjrtune.app.coupled.verdict_html`: its parts joined by
    " · ") as the status shows it: the verdict alone on its line, the least damped mode and which
    joints are whose in a collapsed "Details" (the Coupled tab has them all)."""
    head, *rest = line.split(" · ")
    if not rest:
        return line
    items = "\n".join(f"- {part}" for part in rest)
    return f"{head}\n\n<details><summary>Details</summary>\n\n{items}\n\n</details>"
