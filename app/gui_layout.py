"""A tab's controls and panels: built once, read into settings, written from settings.

The Specification sliders come from :data:`~fjrtune.app.settings.SPEC_CONTROLS` (one per field of
the spec); the session keeps each handle under the control's ``attr`` (``session.gm``, ...).
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from typing import Any

import viser
from viser._messages import GuiUpdateMessage  # the page's control messages, as the websocket delivers them
from viser._messages import SetCameraFovMessage  # to ask the page for its camera (its 3D view's width)

from fjrtune.solver.methods import METHODS

from . import plots
from .gui_time import TimeResponseTab
from .gui_notify import guarded
from .settings import ORDER_MAX, ORDER_MIN, SCHEDULE_DEGREES, SPEC_CONTROLS, TuneSettings, default_settings

PLOT_PANEL_WIDTH_PX = 780
# --no-robot: the strip of the empty 3D view left between the plots and the docked controls (viser
# keeps at least 120 px of it, and squeezes both panels below that)
CANVAS_LEFT_PX = 140
# a 3D view narrower than this is at viser's minimum: the panels are squeezed, by an unknown amount
CANVAS_SQUEEZED_PX = 130
WIDTH_SETTLE_S = 0.7
WIDTH_STEPS = 6
WIDTH_QUIET_S = 3.0  # no camera message this long after a width change or a question: the page is asked (again)


class LayoutMixin:
    """The GUI of a :class:`~fjrtune.app.dashboard.ClientSession`."""

    def _build_gui(self) -> None:
        gui = self.gui
        gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(30, 90, 160))
        gui.set_panel_label("fjrtune")
        if not self.app.show_robot:
            # the 3D view's width before this tab's panels (the page's first camera message, which
            # made viser start this session): a view as wide is a page that has not laid them out yet
            self._bare_width_px = float(self.client.camera.image_width) or None
            # nothing to see in the 3D view: the controls docked on the right (placed before they
            # are built, so that the page does not build them elsewhere first)
            gui.main_panel.dock_right()
        s = self.state.settings[self.state.joint]
        with gui.add_folder("Data"):
            self._build_data_folder(s)
        with gui.add_folder("Specification"):
            for c in SPEC_CONTROLS:
                setattr(self, c.attr, gui.add_slider(c.label, min=c.min, max=c.max, step=c.step,
                                                     initial_value=c.to_control(getattr(s, c.field)), marks=c.marks, hint=c.hint))
            self.reset_spec = gui.add_button("Reset spec", icon=viser.Icon.REFRESH, hint="the joint's default g_m, φ_m, M_t, α, K, n, τ (the robot's spec for the bundled arm)")
        with gui.add_folder("Controller"):
            self._build_controller_folder(s)
        with gui.add_folder("Export"):
            self.dl_gains = gui.add_button("Download gains", icon=viser.Icon.DOWNLOAD, hint="fjrtune.gains/1 JSON of this joint")
            self.dl_all = gui.add_button("Download all joints", icon=viser.Icon.DOWNLOAD, hint="every joint in one gains-set file")
            self.dl_header = gui.add_button("Download C header", icon=viser.Icon.DOWNLOAD, hint="biquad coefficients for a 1 kHz drive")
            self._build_tuning_buttons()  # Save tuning (gui_export); saved files load through Upload
        from .preview import PreviewControls

        self.preview = PreviewControls(self)
        self._build_plot_tabs(s.spec())
        self._bind_callbacks()
        self._draw_data()

    def _build_data_folder(self, s: TuneSettings) -> None:
        gui = self.gui
        self.data_md = gui.add_markdown("")
        self.joint_dd = gui.add_dropdown("Joint", [str(j) for j in self.state.joints], initial_value=str(self.state.joint))
        self.config_dd = gui.add_dropdown("Configuration", self.state.names, initial_value=self.state.config)
        self.closed_cb = gui.add_checkbox(
            "other joints closed", initial_value=s.closed, disabled=self.state.matrix_names is None,
            hint="design on the effective plant: the matrix data with the other joints' current controllers closed "
                 "(this tab's designs, else the method's coupled-aware defaults). On for the bundled data; "
                 "uploaded single-joint data is designed as measured until ticked",
        )
        self.upload_btn = gui.add_upload_button(
            "Upload FRF CSV", icon=viser.Icon.UPLOAD,
            hint="one joint's FRF CSV, or the arm's FRF matrix CSV (config,freq_hz,output,input,re,im); formats: docs/formats.md, at most 20 MB. "
                 "Also a saved tuning file (Save tuning) or a gains file (JSON): its design is shown again",
        )

    def _build_controller_folder(self, s: TuneSettings) -> None:
        gui = self.gui
        self.order = gui.add_slider("order", min=ORDER_MIN, max=ORDER_MAX, step=1, initial_value=s.order, hint="numerator and denominator order")
        self.integrator = gui.add_checkbox("integrator", initial_value=s.integrator)
        self.method = gui.add_dropdown("method", list(METHODS), initial_value=s.method)
        self.compare = gui.add_checkbox("compare baselines", initial_value=s.compare, hint="overlay the model and heuristic designs")
        self.schedule_dd = gui.add_dropdown(
            "schedule", list(SCHEDULE_DEGREES), initial_value=s.schedule,
            hint="gain scheduling on theta (the FRF's theta column): the controller's coefficients affine or quadratic "
                 "in theta, verified between the configurations; designed on the joint's own FRF (fjrtune, 3-20 s)")
        # still, not striped: the moving stripes made the page paint a frame every 30 ms for the
        # whole search, about 0.17 s of the page's main thread a slider step on the cores the
        # search and plotly need (docs/speed.md); the status line says the search goes on
        self.progress = gui.add_progress_bar(100.0, animated=False, visible=False)
        self.status_md = gui.add_markdown("Designing…")
        self.coupled_md = gui.add_markdown("**Whole arm:** checked after the first design")

    def _build_plot_tabs(self, spec: Any) -> None:
        gui = self.gui
        self.panel = gui.add_panel()
        # placed before its figures are added: a plot the page draws and then moves into a docked
        # column is purged while plotly.js's redraw is still due (its "_redrawFromAutoMarginCount"
        # page error)
        self.panel.dock_left()
        self.panel.set_width(PLOT_PANEL_WIDTH_PX)
        with self.panel.add_tab("Bode L", viser.Icon.CHART_LINE):
            self.fig_loop = gui.add_plotly(plots.draw_loop_bode({}), aspect=0.9)
        with self.panel.add_tab("Bode C", viser.Icon.CHART_LINE):
            self.fig_controller = gui.add_plotly(plots.draw_controller_bode(None), aspect=0.9)
        with self.panel.add_tab("S T U", viser.Icon.CHART_LINE):
            self.fig_closed = gui.add_plotly(plots.draw_closed_loop({}, spec, None), aspect=0.85)
        with self.panel.add_tab("Steps", viser.Icon.CHART_LINE):  # time responses from the data (gui_time)
            self.time_tab = TimeResponseTab(self)
        with self.panel.add_tab("Nyquist", viser.Icon.CHART_DOTS):
            self.fig_nyquist = gui.add_plotly(plots.draw_nyquist({}, spec), aspect=1.1)
        with self.panel.add_tab("Coupled", viser.Icon.CHART_DOTS):
            self.coupled_html = gui.add_html("<div id='fjrtune-coupled'>Checked after the first design.</div>")
            self.fig_coupled = gui.add_plotly(plots.draw_coupled_nyquist([], [], spec), aspect=1.1)
            self.coupled_table = gui.add_html(plots.margins_table_html({}, element_id="fjrtune-coupled-margins"))
        with self.panel.add_tab("Margins", viser.Icon.TABLE):
            self.table = gui.add_html(plots.margins_table_html({}))
            # viser's aspect is height / width: a low strip under the table
            self.fig_zeta = gui.add_plotly(plots.draw_zeta_history([]), aspect=0.45)
        with self.panel.add_tab("Schedule", viser.Icon.CHART_LINE):
            self.schedule_html = gui.add_html(plots.schedule_table_html(None))
            self.fig_schedule = gui.add_plotly(plots.draw_schedule(None), aspect=0.7)
        with self.panel.add_tab("Drumming", viser.Icon.PLAYER_PLAY):
            self.preview.build_tab()
        # set once the plots panel has its final width (at once with the 3D arm); the browser tests wait for it
        self.layout_settled = threading.Event()
        if self.app.show_robot:
            self.layout_settled.set()
        else:  # the plots up to the controls, docked on the right
            self._width_px, self._width_steps, self._width_timer = float(PLOT_PANEL_WIDTH_PX), 0, None
            self._width_seen: float | None = None  # no camera message yet
            self._width_confirmed: float | None = None
            self._width_answered = False  # a camera message came after the last question
            self.client.camera.on_update(self._fill_width)
            # the page lays the panels out (and sends its camera messages) while the tabs after them
            # are still being built here, seconds under load: its last message can come before this
            # callback, and it sends no other unasked. So it is asked now, however long the build took
            self._loop.call_soon_threadsafe(self._start_width)

    async def _fill_width(self, camera: Any) -> None:
        """Without the 3D arm, widen the plots over the empty 3D view (``--no-robot``), up to the
        control panel, docked on the right then.

        The camera messages give the 3D view's width (``image_width``, device pixels, taken as CSS
        pixels). They come while the page lays itself out (the first may be of the page without its
        panels), during the panel's width animation (each frame a width), late, and with the width
        the canvas had before a change (the page reads it before it resizes the canvas). The page is
        asked for its width once this callback is there (:meth:`_start_width`: the messages of its
        layout may all have come before it). A width is used only once the view has kept it for
        :data:`WIDTH_SETTLE_S` and a fresh message, asked for then (:meth:`_ask_width`), gives it
        again; without an answer the page is asked again, and the width of the page before its
        panels is never used. The plots are then set to leave
        :data:`CANVAS_LEFT_PX` of the view, and checked again the same way after each change, at
        most :data:`WIDTH_STEPS` times. A view at viser's minimum (:data:`CANVAS_SQUEEZED_PX`) means
        that a step overshot (a measurement of the page before its layout, or at a browser zoom
        above 100 %) and viser squeezed the controls: the plots go back to their first width and
        are measured again. The figures' aspect (height / width) follows, so that their height
        stays. A resize by the user afterwards stays theirs."""
        self._width_seen = float(camera.image_width)
        self._width_answered = True
        if self._width_timer is not None:
            self._width_timer.cancel()
            self._width_timer = None
        if not self.layout_settled.is_set():
            self._width_timer = asyncio.get_running_loop().call_later(WIDTH_SETTLE_S, self._settle_width)

    def _start_width(self) -> None:
        """Once the camera callback is there (event loop): ask the page for its view's width,
        unless a message has already started the measurement."""
        if self._closed or self.layout_settled.is_set() or self._width_timer is not None:
            return
        self._ask_width()
        self._width_timer = asyncio.get_running_loop().call_later(WIDTH_QUIET_S, self._settle_width)

    def _ask_width(self) -> None:
        """Make the page send a camera message now, with the 3D view's width as it is now: the
        field of view the page has, sent again (viser's page answers each one with its camera;
        the camera handle's setter sends nothing for an unchanged value)."""
        self.client._websock_connection.queue_message(SetCameraFovMessage(self.client.camera.fov))
        self.client.flush()

    def _settle_width(self) -> None:
        self._width_timer = None
        if self._closed or self.layout_settled.is_set():
            return
        seen = self._width_seen
        loop = asyncio.get_running_loop()
        if seen is None or seen == self._bare_width_px or seen != self._width_confirmed or not self._width_answered:
            # no width yet, the page before its panels (under load it still answered so 3 s after
            # the panels were sent), or a width not yet given again by a message that came after a
            # question: ask (again). Silence is no answer: a loaded page took more than
            # WIDTH_QUIET_S to answer, and its old width then widened the plots past the window
            if seen is not None and seen != self._bare_width_px:
                self._width_confirmed = seen
            self._width_answered = False
            self._ask_width()
            self._width_timer = loop.call_later(WIDTH_QUIET_S, self._settle_width)
            return
        if seen < CANVAS_SQUEEZED_PX:  # a view of width 0 too: squeezed out
            width_px = float(PLOT_PANEL_WIDTH_PX)
        elif abs(seen - CANVAS_LEFT_PX) <= 40:
            width_px = self._width_px
        else:
            width_px = max(float(PLOT_PANEL_WIDTH_PX), self._width_px + seen - CANVAS_LEFT_PX)
        if width_px == self._width_px or self._width_steps >= WIDTH_STEPS:
            # nothing to change (at the first width too: a small window), or no more steps: a
            # squeezed view still goes back to the first width
            if seen < CANVAS_SQUEEZED_PX and self._width_px != PLOT_PANEL_WIDTH_PX:
                self._set_plot_width(float(PLOT_PANEL_WIDTH_PX))
            self.layout_settled.set()
            return
        self._width_steps += 1
        self._set_plot_width(width_px)
        # a change the page did not make (its own limit) brings no camera message: ask then
        self._width_timer = loop.call_later(WIDTH_QUIET_S, self._settle_width)

    def _set_plot_width(self, width_px: float) -> None:
        """The plots panel ``width_px`` wide, the figures' aspect (height / width) following so that
        their height stays (event loop)."""
        self.panel.set_width(width_px)
        self._width_confirmed = None  # the view's next width must be given twice again
        for handle in (self.fig_loop, self.fig_controller, self.fig_closed, self.fig_nyquist, self.fig_coupled, self.fig_zeta,
                       self.fig_schedule):
            handle.aspect = handle.aspect * self._width_px / width_px
        self._width_px = width_px

    def _bind_callbacks(self) -> None:
        for handle in (*self.spec_sliders, self.order, self.integrator, self.method, self.compare):
            handle.on_update(self._on_control)
        # every control message the page sends, changed value or not (viser calls no update callback
        # for an unchanged one, yet it is part of the user's burst): on the event loop, in order
        self._control_uuids = frozenset(handle._impl.uuid for handle in self.controls)
        self.client._websock_connection.register_handler(GuiUpdateMessage, self._control_message)
        self.reset_spec.on_click(lambda _event: self.load_settings(self._default_spec()))
        self.joint_dd.on_update(self._on_joint)
        self.closed_cb.on_update(self._on_closed)
        self.schedule_dd.on_update(self._on_schedule)
        self.config_dd.on_update(self._on_config)
        self.upload_btn.on_upload(self._on_upload)
        self._watch_upload_notices()  # a refused upload takes viser's "uploaded successfully" notice down (gui_data)
        self.dl_gains.on_click(self._on_download_gains)
        self.dl_all.on_click(self._on_download_all)
        self.dl_header.on_click(self._on_download_header)

    @property
    def spec_sliders(self) -> tuple:
        """The Specification sliders, in :data:`~fjrtune.app.settings.SPEC_CONTROLS` order."""
        return tuple(getattr(self, c.attr) for c in SPEC_CONTROLS)

    @property
    def controls(self) -> tuple:
        """The inputs a design depends on, and the data selectors."""
        return (self.joint_dd, self.config_dd, self.closed_cb, *self.spec_sliders, self.order, self.integrator, self.method,
                self.compare, self.schedule_dd)

    def settings_from_controls(self) -> TuneSettings:
        """The settings the controls show (ValueError, with the reason, for an impossible spec)."""
        spec = {c.field: c.from_control(getattr(self, c.attr).value) for c in SPEC_CONTROLS}
        return TuneSettings(**spec, order=int(round(self.order.value)), integrator=bool(self.integrator.value),
                            method=self.method.value, compare=bool(self.compare.value), closed=bool(self.closed_cb.value),
                            schedule=self.schedule_dd.value)

    def _load_controls(self, s: TuneSettings) -> None:
        self._loading = True
        try:
            for c in SPEC_CONTROLS:
                getattr(self, c.attr).value = c.to_control(getattr(s, c.field))
            self.order.value = s.order
            self.integrator.value, self.method.value, self.compare.value = s.integrator, s.method, s.compare
            self.closed_cb.value = s.closed
            self.schedule_dd.value = s.schedule
        finally:
            self._loading = False

    def _default_spec(self) -> TuneSettings:
        """The current controller structure and method with the joint's default spec
        (:func:`.settings.default_settings`: the robot's for the bundled arm)."""
        current = dataclasses.replace(
            self.state.settings[self.state.joint], order=int(round(self.order.value)), integrator=bool(self.integrator.value),
            method=self.method.value, compare=bool(self.compare.value), closed=bool(self.closed_cb.value),
            schedule=self.schedule_dd.value)
        return current.with_spec(default_settings(self.state.joint, self.state.frf).spec())

    @guarded("Schedule")
    def _on_schedule(self, _event: Any) -> None:
        """The schedule control: refused (the control back to what it was, a notification saying
        why) for data without a theta that varies; a schedule designs on the joint's own FRF with
        fjrtune, so it turns "other joints closed" off and the method to fjrtune, and says so."""
        if self._loading:
            return
        from fjrtune.solver.scheduled_synthesis import scheduling_values

        value = self.schedule_dd.value
        kept = self.state.settings[self.state.joint]
        if value != "off":
            try:
                scheduling_values(self.state.frf)
            except ValueError as exc:
                self._loading = True
                try:
                    self.schedule_dd.value = kept.schedule
                finally:
                    self._loading = False
                self.notify_error("Schedule refused", ValueError(f"joint {self.state.joint}'s data {self.state.frf.source!r}: {exc}"))
                return
            changed = []
            self._loading = True
            try:
                if self.closed_cb.value:
                    self.closed_cb.value = False
                    changed.append("'other joints closed' off (the schedule's theta is the joint's own configurations')")
                if self.method.value != "fjrtune":
                    self.method.value = "fjrtune"
                    changed.append("method fjrtune (the schedule is its synthesis)")
            finally:
                self._loading = False
            if changed:
                self.notify("Schedule", "; ".join(changed))
        self.request_design()
        self._show_as_held()

    def load_settings(self, settings: TuneSettings) -> None:
        """Set every control to ``settings`` and design with them (one request, not one per control)."""
        self._load_controls(settings)
        self.request_design()
