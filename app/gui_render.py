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
    """What the page shows of one design: the four figures, the margins table, the status line."""

    loop: Any
    closed: Any
    nyquist: Any
    zeta: Any
    table: str
    status: str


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
        table=plots.margins_table_html(curves, outcome.zetas),
        status=status_markdown(outcome),
    )


def status_markdown(outcome: DesignOutcome) -> str:
    """The status line of a drawn design: method, joint, zeta, how long it took, why a carried-over
    default was kept, and each of the synthesis's warnings on a line of its own (escaped: they
    name configurations from the data)."""
    req = outcome.request
    z = outcome.zetas.get(req.settings.method)
    text = (f"**{req.settings.method}** on joint {req.joint}: ζ = {z:.4g} rad/s, {outcome.timing()}" if z is not None
            else f"**{req.settings.method}** on joint {req.joint}")
    text += f" · {outcome.choice}" if outcome.choice else ""
    return text + "".join(f"\n\n**warning:** {literal(w)}" for w in outcome.warnings)
