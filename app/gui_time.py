"""The Steps tab: each configuration's closed-loop step responses, estimated from the FRF data.

For every design drawn, the tab shows the reference step (y after a unit step of r: T / s) and
the load-disturbance step (y after a 1 Nm torque step at the joint's input: G S / s) of each
stable configuration, for the design and, with compare on, the baselines, in the colours of the
other plots. They come from :func:`fjrtune.solver.time_response.step_responses` on the data the
design was made on (the effective plant when the other joints are closed), with the designed
controller C (continuous, as in the Bode and margins plots): estimates from the data, not a
simulation of a model; the tab says what they are and their limits. The tab's own worker computes
them (a few milliseconds), the UI layer draws them.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from fjrtune.solver.frf import FRFData
from fjrtune.solver.time_response import StepResponse, default_duration_s, step_responses

from . import plots
from .design_service import DesignOutcome
from .markup import literal
from .worker import LatestWorker

if TYPE_CHECKING:  # pragma: no cover
    from .dashboard import ClientSession

STEPS_ASPECT = 0.85  # height / width of the two-row figure
NOTE_MARKDOWN = (
    "**Step responses from the FRF data**, per configuration: the reference step (joint angle y after a unit step "
    "of the reference r, from T = GC/(1+GC)) and the load-disturbance step (y after a 1 Nm torque step at the joint's "
    "input, from the process sensitivity GS = G/(1+GC)), with the designed controller C. Computed by an inverse FFT "
    "of T and GS on a uniform grid: G interpolated between the data's lines and continued below them by its "
    "low-frequency asymptote; dynamics faster than the data's top line are not resolved (tapered there), a "
    "resonance narrower than the line spacing is missed, and configurations whose closed loop is unstable are "
    "left out (they have no step response)."
)


@dataclass(frozen=True)
class StepsView:
    """What the tab shows of one design: the figure and a line on what was left out."""

    figure: Any
    caption: str


def design_steps(outcome: DesignOutcome) -> tuple[dict[str, list[StepResponse]], list[str]]:
    """The step responses of every stable configuration, per method (the active design first), on
    one duration (:func:`~fjrtune.solver.time_response.default_duration_s` of the active design's slowest
    crossover), and what was left out.

    Raises
    ------
    ValueError
        When the active design's loop crosses |L| = 1 on no configuration (no duration to take).
    """
    method = outcome.request.settings.method
    designs = {method: outcome.design, **outcome.baselines}
    crossovers = [a.crossover_hz for a in outcome.design.analysis]
    found = [f for f in crossovers if f is not None and f > 0]
    if not found:
        raise ValueError("the loop crosses |L| = 1 on no configuration, so there is no time scale for its steps")
    duration = default_duration_s(min(found))
    curves: dict[str, list[StepResponse]] = {}
    left_out: list[str] = []
    for m, design in designs.items():
        stable = [c for c, a in zip(outcome.data.configs, design.analysis) if a.stable]
        left_out += [f"{m}: {a.name}" for a in design.analysis if not a.stable]
        curves[m] = step_responses(design.controller, FRFData(tuple(stable)), duration) if stable else []
    return curves, left_out


def draw_steps(curves: Mapping[str, Sequence[StepResponse]], title: str = "") -> plots.Figure:
    """Reference step (top, rad/rad) and load-disturbance step (bottom, mrad per Nm) of every
    configuration and method, shaded by inertia as in the other plots (plots.METHOD_STYLE).

    Built as the other figures are (:class:`~fjrtune.app.plots.Figure`, plain dicts): plotly's own
    ``go.Figure`` with ``make_subplots`` took 0.10 s of the server's Python per design drawn, in a
    thread that holds the interpreter lock while the next answer is designed and sent
    (docs/speed.md)."""
    layout = json.loads(plots._subplot_layout_json(2, None, 0.08))
    traces = []
    for method, steps in curves.items():
        scale, dash = plots.METHOD_STYLE.get(method, ("Greys", "solid"))
        for s, color in zip(steps, plots.shades([s.theta for s in steps], scale)):
            theta = "" if s.theta is None else f" (θ = {s.theta:.3g} kg m²)"
            common = dict(mode="lines", line=dict(color=color, dash=dash, width=1.5), legendgroup=f"{method}/{s.name}",
                          name=f"{literal(method)}: {literal(s.name)}{theta}")
            traces.append(plots._on_row(dict(common, x=s.t_s, y=s.reference_rad_per_rad), 1))
            traces.append(plots._on_row(dict(common, x=s.t_s, y=1e3 * s.disturbance_rad_per_nm, showlegend=False), 2))
    # the reference's final value, as plotly's add_hline draws it
    layout["shapes"] = [dict(type="line", xref="x domain", x0=0, x1=1, yref="y", y0=1.0, y1=1.0,
                             line=dict(color="gray", width=1, dash="dot"))]
    layout["yaxis"]["title"] = dict(text="y / r [rad/rad]")
    layout["yaxis2"]["title"] = dict(text="y per torque step [mrad/Nm]")
    layout["xaxis2"]["title"] = dict(text="time after the step [s]")
    layout["title"] = dict(text=title or "Reference step (top) and load-disturbance step (bottom)", x=0.01, font=dict(size=13))
    layout["legend"] = dict(orientation="h", yanchor="top", y=-0.1, x=0, font=dict(size=10))
    return plots._figure(traces, layout)


def render_steps(outcome: DesignOutcome) -> StepsView:
    """The tab's figure and caption for ``outcome``."""
    curves, left_out = design_steps(outcome)
    req = outcome.request
    title = f"Steps from the data · joint {req.joint}, {literal(outcome.data.source or 'data')}"
    caption = ("" if not left_out else
               f"Left out (closed loop unstable, no step response): {literal(', '.join(left_out))}.")
    return StepsView(draw_steps(curves, title), caption)


class TimeResponseTab:
    """The Steps tab of one client session; built inside the tab's ``with panel.add_tab(...)``.

    :meth:`submit` is called for every design the tab draws; the tab's worker renders it, the UI
    layer puts it on the page (a newer design replaces an older one not yet drawn).
    """

    def __init__(self, session: "ClientSession") -> None:
        self.session = session
        gui = session.gui
        self.note = gui.add_markdown(NOTE_MARKDOWN)
        self.caption = gui.add_markdown("Drawn after the first design.")
        self.fig = gui.add_plotly(draw_steps({}), aspect=STEPS_ASPECT)
        self.drawn: DesignOutcome | None = None  # the outcome on the page (tests watch it)
        ui = session.ui
        self.worker: LatestWorker[DesignOutcome, StepsView] = LatestWorker(
            lambda outcome, cancel: render_steps(outcome), ui.deliver(self._done), ui.deliver(self._failed),
            name=f"fjrtune-steps-{session.client.client_id}",
        )
        # the tab's worker ends with the tab (the session sets ``closing`` when it closes)
        threading.Thread(target=self._stop_on_close, daemon=True, name=f"fjrtune-steps-close-{session.client.client_id}").start()

    def submit(self, outcome: DesignOutcome) -> None:
        """Draw ``outcome``'s steps (and refresh the Drumming tab's note on whose data it runs: both
        follow the design shown)."""
        preview = getattr(self.session, "preview", None)
        if preview is not None and hasattr(preview, "data_note"):
            preview.show_data_note()
        if not self.session.closing.is_set():
            self.worker.submit(outcome)

    def _stop_on_close(self) -> None:
        self.session.closing.wait()
        self.worker.stop(timeout=0.1)

    def _done(self, outcome: DesignOutcome, view: StepsView) -> None:
        state = self.session.state
        if self.session.closing.is_set() or outcome.request.joint != state.joint or not state.matches(outcome):
            return  # the tab closed, or another joint or a newer design is on its way
        with self.session.client.atomic():
            self.fig.figure = view.figure
            self.caption.content = view.caption or "All configurations' closed loops are stable."
        self.drawn = outcome

    def _failed(self, outcome: DesignOutcome, exc: BaseException) -> None:
        if self.session.closing.is_set():
            return
        self.caption.content = f"**No step responses** for this design: {literal(exc)}"
        self.drawn = outcome
