"""A tab's whole-arm check: its designs closed together on its matrix data, and the verdict shown.

After every design search ends (and on a joint change or a matrix upload) the tab's second worker
checks the tab's current set (:mod:`.coupled`); the verdict, rendered in that worker
(:func:`render_coupled`), goes under the status line and into the "Coupled" tab through the UI
layer. A set with the user's own joint data (:func:`.coupled.own_data`) is checked on the user's
matrix data only: the bundled matrix is the Panda's, and the line says so instead of a verdict.
A joint running a schedule is checked with its drive's schedule frozen at each configuration's
theta (:class:`.coupled.ScheduleUse`), and the line says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import plots
from .coupled import (CoupledRequest, CoupledVerdict, NoMatrixData, configs_table_html, defaults_ready, own_data, unchecked_html,
                      verdict_html)
from .gui_notify import follow_defaults, guarded, ui_poster
from .gui_render import whole_arm_markdown
from .markup import literal


@dataclass(frozen=True)
class CoupledView:
    """What the page shows of a whole-arm verdict: the line, the Coupled tab's HTML, figure, table."""

    line: str
    html: str
    figure: Any
    table: str


def render_coupled(verdict: CoupledVerdict) -> CoupledView:
    """The verdict line, the configurations' table, and the request's joint's effective loop
    over its SISO loop (the same discrete controller: a schedule's frozen at the configurations
    of the joint's own FRF) with that loop's margins."""
    req = verdict.request
    joint = req.joint
    line = verdict_html(verdict)
    loops = verdict.loops(joint)
    design = req.designs.get(joint)
    use = verdict.schedules.get(joint)
    frozen = use is not None and use.frozen
    siso = (list(req.schedules[joint].discrete_analysis) if frozen else
            list(design.discrete_analysis) if design is not None else [])
    spec = req.specs.get(joint)
    if spec is None:
        from fjrtune.robot.controllers import robot_spec

        spec = robot_spec(joint)
    on_effective = joint in req.effective
    label = plots.DESIGN_LOOP if on_effective else plots.SISO_LOOP
    if design is None:
        whose = f"{literal(req.method)} default (not designed in this tab)"
    elif on_effective:
        whose = "designed here on its effective plant, other joints closed"
    elif frozen:
        whose = (f"its schedule frozen at each configuration's theta, SISO on "
                 f"{literal(design.frf.source or 'its FRF')} at its own theta")
    elif use is not None:  # the matrix data have no theta: its fixed design was checked
        whose = f"its fixed design (no theta in the matrix data), SISO on {literal(design.frf.source or 'its FRF')}"
    else:
        whose = f"as designed here, SISO on {literal(design.frf.source or 'its FRF')}"
    title = f"joint {joint} ({whose}): effective loop on {literal(verdict.matrix.source)}, other loops closed"
    compared = ("the design's own loop is already an effective one (the other joints as they were when it was "
                "designed; the curves part where they have changed since)" if on_effective else
                "over the same controller on the joint's own FRF (their own poses, not the SISO file's)")
    note = ("<p style='margin:4px 0'>Effective loop L_eff = g_eff C: the joint's controller on its plant with the "
            f"six other loops closed, per configuration of the matrix data, {compared}. "
            f"Checked in {verdict.seconds:.2f} s.</p>")
    return CoupledView(
        line=line,
        html=(f"<div id='fjrtune-coupled' style='font-size:12px'><p style='margin:4px 0'>{line}</p>"
              f"{configs_table_html(verdict)}{note}</div>"),
        figure=plots.draw_coupled_nyquist(loops, siso, spec, title, label),
        table=plots.margins_table_html({plots.EFFECTIVE_LOOP: loops, **({label: siso} if siso else {})},
                                       element_id="fjrtune-coupled-margins"),
    )


def current_set(state: Any, matrix: Any) -> CoupledRequest:
    """The check of a tab's current set: its last good design of each joint's current data
    (a schedule, when the solver found one, as its drive runs it), on the tab's ``matrix``
    (None: the bundled one).

    Parameters
    ----------
    state : SessionState
    matrix : FRFMatrixData or None
    """
    outcomes = dict(state.outcomes)  # the design worker may add one meanwhile
    datasets = dict(state.datasets)
    # a design for data the joint no longer has is not the tab's design any more
    current = {j: o for j, o in outcomes.items() if datasets.get(j) is o.request.frf}
    return CoupledRequest(
        matrix, state.joint, state.settings[state.joint].method,
        {j: o.design for j, o in current.items()}, {j: o.request.settings.spec() for j, o in current.items()},
        own_data(datasets, dict(state.settings)), frozenset(j for j, o in current.items() if o.design_frf is not None),
        # a tab's schedule is what its drive runs: checked frozen at each configuration, not its fixed design
        {j: o.scheduled for j, o in current.items() if o.schedule is not None},
    )


class ArmCheckMixin:
    """The whole-arm check of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    _stop_coupled_wait: Any = None  # ends the whole-arm line's account of the defaults (follow_defaults)

    @guarded("Whole arm")
    def request_coupled(self) -> None:
        """Hand the tab's current set of designs to the coupled worker (newest wins)."""
        if self._closed:
            return
        self.coupled_worker.submit(current_set(self.state, self.matrix))

    def _deliver_coupled(self, _request: CoupledRequest, verdict: CoupledVerdict) -> None:
        """The coupled worker's verdict, rendered here and shown by the UI layer."""
        try:
            view = render_coupled(verdict)
        except Exception as exc:  # noqa: BLE001 - shown to the user, the verdict still counts
            view = None
            self.ui.call(self.notify_error, "Drawing", exc)
        self.ui.call(self._coupled_done, verdict, view)

    def _coupled_busy(self, busy: bool) -> None:
        self._end_coupled_wait()
        if busy and not self._closed:
            method = self.state.settings[self.state.joint].method
            if defaults_ready(method):
                self.coupled_md.content = "**Whole arm:** computing…"
            else:  # the line follows the defaults' design step by step until the verdict
                self._stop_coupled_wait = follow_defaults(method, self._coupled_wait_line, ui_poster(self._loop, self.ui))

    def _coupled_wait_line(self, text: str) -> None:
        if not self._closed:
            self.coupled_md.content = f"**Whole arm:** computing…; {literal(text)}"

    def _end_coupled_wait(self) -> None:
        if self._stop_coupled_wait is not None:
            self._stop_coupled_wait()
            self._stop_coupled_wait = None

    def _coupled_done(self, verdict: CoupledVerdict, view: CoupledView | None) -> None:
        self._end_coupled_wait()
        if self._closed:
            return
        if view is not None:
            self.show_coupled(view)
        self.coupled_note = None
        # published after the page has it queued: whoever sees the verdict finds it on the page
        self.coupled = verdict

    def _coupled_failed(self, _request: CoupledRequest, exc: BaseException) -> None:
        self._end_coupled_wait()
        if self._closed:
            return
        if isinstance(exc, NoMatrixData):  # no verdict: no matrix data, or none for the user's own joint data
            text = unchecked_html(exc)
            with self.client.atomic():
                self.coupled_md.content = text
                self.coupled_html.content = f"<div id='fjrtune-coupled' style='font-size:12px'><p>{text}</p></div>"
                self.fig_coupled.figure = plots.draw_coupled_nyquist([], [], self.state.settings[self.state.joint].spec())
                self.coupled_table.content = plots.margins_table_html({}, element_id="fjrtune-coupled-margins")
            self.coupled_note = str(exc)
            self.coupled = None
            return
        self.coupled_md.content = f"**Whole arm:** check failed ({literal(exc)}); see the notification"
        self.notify_error("Whole-arm check failed", exc)

    @guarded("Drawing")
    def show_coupled(self, view: CoupledView) -> None:
        """Put a rendered verdict on the page, in one update."""
        with self.client.atomic():
            self.coupled_md.content = whole_arm_markdown(view.line)  # the verdict short, the rest in Details
            self.coupled_html.content = view.html
            self.fig_coupled.figure = view.figure
            self.coupled_table.content = view.table
