"""A tab's design path: controls -> request -> the tab's worker -> design service -> page.

Each control change stores the settings (:meth:`~fjrtune.app.state.SessionState.update_settings`)
and hands the request to the tab's :class:`~fjrtune.app.worker.LatestWorker` (newest wins). The
worker runs :func:`fjrtune.app.design_service.run_design` and renders what it returns
(:func:`~fjrtune.app.gui_render.render_design`); the tab's UI layer
(:class:`~fjrtune.app.ui_layer.UiLayer`) alone puts it on the page. The multi-start's early
designs come the same way, each drawn while its request is still the newest.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from viser._messages import RunJavascriptMessage  # how viser itself sends plotly.js to the page

from . import design_service, plots
from .coupled import own_data
from .design_service import DesignOutcome, DesignRequest, Waiting
from .gui_notify import follow_defaults, guarded, ui_poster
from .gui_render import DesignView, render_design
from .markup import literal


# Run once in the page (before its first design is drawn): a plot of a tab the user opened before
# but is not looking at stays mounted, hidden, and viser's element calls Plotly.react for it on
# every update, the visible plot waiting behind up to five such redraws (docs/speed.md). This
# keeps a hidden plot's newest figure instead and draws it when the plot is shown again: viser's
# own redraw on the width's change, or a ResizeObserver when the width did not change.
DEFER_HIDDEN_PLOTS_JS = """(() => {
    const P = window.Plotly;
    if (!P || P.__fjrtuneDeferHidden) return;
    P.__fjrtuneDeferHidden = true;
    const react = P.react, pending = new WeakMap();
    const shown = new ResizeObserver(entries => {
        for (const entry of entries) {
            const gd = entry.target, args = pending.get(gd);
            if (!args || gd.offsetParent === null) continue;
            pending.delete(gd);
            shown.unobserve(gd);
            const layout = args[2] || {};
            if (layout.width) react.apply(P, args);  // else viser redraws it at its new width
        }
    });
    P.react = function (gd, ...rest) {
        if (gd && gd.offsetParent === null && gd._fullLayout) {  // drawn before, hidden now
            pending.set(gd, [gd, ...rest]);
            shown.observe(gd);
            return Promise.resolve(gd);
        }
        pending.delete(gd);
        return react.call(P, gd, ...rest);
    };
})();"""


AFTER_TAKEN_POLL_S = 0.001  # how often _after_taken looks whether viser's sender took the update
# How long a preview's drive's part waits at most for viser's sender to take the preview's frame.
PREVIEW_SEND_WAIT_S = 0.05


class DesignMixin:
    """The design requests and their drawing of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    _hidden_plots_deferred = False  # DEFER_HIDDEN_PLOTS_JS sent to the page

    _stop_waiting_line: Any = None  # ends the status line's account of the defaults (follow_defaults)

    # --- controls -> request (viser's callback threads) --------------------------------------

    def _on_control(self, _event: Any) -> None:
        if not self._loading:
            self.request_design()

    @guarded("Specification")
    def request_design(self) -> None:
        """Hand the current controls to the worker (ValueError for an impossible spec)."""
        # viser runs the callbacks of several control changes concurrently: without the lock an
        # older callback could read the controls first and submit last, so the stale values
        # would be designed while the controls hold newer ones.
        with self._request_lock:
            try:
                request = self.state.update_settings(self.settings_from_controls())
            except ValueError as exc:
                self.status_md.content = f"**Spec not possible:** {literal(exc)}. Showing the last good design."
                self.confirm_controls()
                raise
            self.worker.submit(self._closed_request(request))
            # The whole-arm check of the designs so far is stale now and, in this process, would
            # take the CPU the new design's first answer needs; the design's end asks for a new one.
            self.coupled_worker.withdraw()

    def _closed_request(self, request: DesignRequest) -> DesignRequest:
        """``request`` with the tab's loops closing the other joints (:func:`.design_service.with_closed`);
        with the bundled matrix, not those tuned on the user's own joint data (:func:`.coupled.own_data`)."""
        datasets = dict(self.state.datasets)
        foreign = own_data(datasets, dict(self.state.settings)) if self.matrix is None else {}
        return design_service.with_closed(request, self.matrix, dict(self.state.outcomes), datasets, foreign)

    # --- the worker (computes only) ------------------------------------------------------------

    def _run_design(self, request: DesignRequest, cancel: threading.Event) -> DesignOutcome:
        """The worker's job: the service's design; its early designs and waits are handed to the
        UI layer while the request is still the newest (``cancel`` not set)."""

        def progress(value: DesignOutcome | Waiting) -> None:
            if cancel.is_set():
                return
            if isinstance(value, Waiting):
                self.ui.call(self._show_waiting, value)
            elif value.preview:
                taken = threading.Event()
                self.ui.call(self._preview_done, value, self._view(value), taken)
                # the drive's part (next, in this thread) waits until viser's sender has the
                # preview's frame: it would hold the interpreter lock while the frame is sent
                taken.wait(PREVIEW_SEND_WAIT_S)
            else:
                self.ui.call(self._design_done, value, self._view(value), False)

        return design_service.run_design(request, cancel=cancel, progress=progress)

    def _view(self, outcome: DesignOutcome) -> DesignView | None:
        """The outcome rendered, if it is still the tab's (else nobody will see it); None also
        when rendering fails (the UI layer then renders it again and reports the error)."""
        if not self.state.matches(outcome):
            return None
        try:
            return render_design(outcome)
        except Exception:  # noqa: BLE001 - reported by draw_outcome on the UI side
            return None

    def _deliver_design(self, _request: DesignRequest, outcome: DesignOutcome) -> None:
        """The worker's result, rendered here and drawn by the UI layer."""
        self.ui.call(self._design_done, outcome, self._view(outcome), True)

    # --- the UI layer (viser's event loop) -----------------------------------------------------

    def _show_waiting(self, waiting: Waiting) -> None:
        if not self._closed:
            # the status line follows the defaults' design step by step until the design is back
            self._end_waiting_line()
            self._stop_waiting_line = follow_defaults(waiting.method, self._waiting_line, ui_poster(self._loop, self.ui))

    def _waiting_line(self, text: str) -> None:
        if not self._closed:
            self.status_md.content = f"Waiting for the other joints' designs: {literal(text)}…"

    def _end_waiting_line(self) -> None:
        if self._stop_waiting_line is not None:
            self._stop_waiting_line()
            self._stop_waiting_line = None

    def _design_busy(self, busy: bool) -> None:
        self._end_waiting_line()
        if self._closed:
            return
        self.progress.visible = busy
        if busy:
            self.status_md.content = "Designing…"

    def _preview_done(self, outcome: DesignOutcome, view: DesignView | None, taken: threading.Event) -> None:
        """A search's design drawn before its drive's controller is made (the plots of the loop
        need nothing more; the finished design follows in 10-20 ms and is the one kept). Not kept:
        exports, the whole-arm check and the other tabs' closed loops see finished designs only.
        ``taken`` is set once viser's sender has taken the update (at once when none is made)."""
        if self._closed or view is None or not self.state.matches(outcome):
            taken.set()
            return
        self._end_waiting_line()
        self.drawn = outcome
        self.show(view)
        self._after_taken(taken.set)

    def _design_done(self, outcome: DesignOutcome, view: DesignView | None, final: bool) -> None:
        self._end_waiting_line()
        accepted = self.state.accept(outcome)
        if accepted:
            if view is not None:
                self.drawn = outcome
                self.show(view)
            else:
                self.draw_outcome(outcome)
            # the Steps tab follows the design drawn (gui_time), once the design's update has gone:
            # its figure (built in milliseconds) would otherwise join the frame the user waits for
            self._after_taken(lambda: self.time_tab.submit(outcome))
            self.confirm_controls()
            for note in outcome.notes:
                self.notify_error("Baseline", note)
        if final:
            # The whole-arm check runs on the search's final design, not on each early answer: in
            # this process it competes with the next slider move's first descent and drawing.
            self.request_coupled()
        elif accepted and not self._closed:
            self.coupled_md.content = "**Whole arm:** checked when the search ends…"

    def _design_failed(self, request: DesignRequest, exc: BaseException) -> None:
        self._end_waiting_line()
        kept = self.state.outcomes.get(request.joint)
        self.status_md.content = (
            f"**Design failed** for joint {request.joint}; " + ("showing the last good design." if kept else "no design yet.")
        )
        self.notify_error(f"Design failed (joint {request.joint})", exc)
        self.confirm_controls()
        if kept is None and request.joint == self.state.joint:
            self.draw_data_only()
        elif kept is not None and request.joint == self.state.joint and self.drawn is not kept:
            # a preview of a search that did not finish is on the page, not the design kept
            self.draw_outcome(kept)
        self.request_coupled()

    @guarded("Drawing")
    def draw_data_only(self) -> None:
        """Before any design: the data's own Bode plot, empty margins."""
        frf = self.state.frf
        self.drawn = None
        self.fig_loop.figure = plots.draw_frf_bode(frf, f"FRF data G · joint {self.state.joint}, {literal(frf.source)} (no design yet)")
        self.fig_controller.figure = plots.draw_controller_bode(None, f"Controller C · joint {self.state.joint} (no design yet)")
        self.table.content = "<div id='fjrtune-margins'><p>No design yet for joint " + str(self.state.joint) + ": relax the spec.</p></div>"

    def draw(self) -> None:
        """Redraw plots, table and status from the active joint's last good design."""
        outcome = self.state.outcome
        if outcome is not None:
            self.draw_outcome(outcome)

    @guarded("Drawing")
    def draw_outcome(self, outcome: DesignOutcome) -> None:
        """Render ``outcome`` and put it on the page."""
        view = render_design(outcome)
        self.drawn = outcome
        self.show(view)

    @guarded("Drawing")
    def show(self, view: DesignView) -> None:
        """Put a rendered design on the page, in one update."""
        if not self._hidden_plots_deferred:
            # after plotly.js, which viser sent with the first plot (messages arrive in order)
            self.client.gui._websock_interface.queue_message(RunJavascriptMessage(source=DEFER_HIDDEN_PLOTS_JS))
            self._hidden_plots_deferred = True
        with self.client.atomic():
            self.fig_loop.figure = view.loop
            self.fig_closed.figure = view.closed
            self.fig_nyquist.figure = view.nyquist
            self.fig_zeta.figure = view.zeta
            if view.controller is not None:
                self.fig_controller.figure = view.controller
            self.table.content = view.table
            if view.schedule_table is not None:
                self.schedule_html.content = view.schedule_table
                self.fig_schedule.figure = view.schedule
            self.status_md.content = view.status
        # sent now, not at the end of viser's 1/60 s window: the user waits for this one
        self.client.flush()
        self.draws += 1
        self.last_draw_s = time.perf_counter()

    def _after_taken(self, fn: Callable[[], None]) -> None:
        """``fn()`` on the event loop once viser's sender has taken every message queued so far
        into a websocket frame; what ``fn`` queues then goes in a frame of its own.

        viser's per-client buffer keeps the id of the last message each connection's sender has
        taken (``generator_cursors``); without it (no sender: the page has gone) ``fn`` runs at once.
        """
        buffer = self.client._websock_connection.get_message_buffer()
        last_id = buffer.message_counter - 1
        client_id = self.client.client_id

        def check() -> None:
            if self._closed or buffer.done or buffer.generator_cursors.get(client_id, last_id) >= last_id:
                fn()
            else:  # the sender runs on this loop: a millisecond later it has had its turn
                self._loop.call_later(AFTER_TAKEN_POLL_S, check)

        check()
