"""The fjrtune dashboard: tune a joint controller on measured FRFs in the browser.

``fjrtune serve`` calls :func:`serve`. Every browser tab gets its own :class:`ClientSession`:
its own controls, plots, 3D scene, data (uploads), designs and worker threads, so two tabs tune
independently. What the tabs share is read-only: the data the server was started with, the
Pinocchio model and a cache of finished designs (same data and settings give the same design).

Each control change builds a :class:`~fjrtune.app.state.TuneSettings` and hands a design request
to the tab's :class:`~fjrtune.app.worker.LatestWorker` (one thread; the newest request wins).
Callbacks never raise into viser: a failure becomes a notification and the last good design
stays on screen.

With "other joints closed" (Data folder; on for the bundled data whenever the tab's matrix data
applies to the arm) the worker designs the joint on its effective FRF (:mod:`.effective`): the
matrix data with the other joints closed by the set the whole-arm check uses. The first time per
server it waits, cancellably, for the method's coupled-aware defaults.

After every design search ends (and on a joint change or a matrix upload) a second worker of the tab
checks the whole arm (:mod:`.coupled`): the tab's designs with the other joints at the active
method's coupled-aware defaults, all closed together on the tab's matrix data. Its verdict goes
under the status line and into the "Coupled" tab (the current joint's effective loop over its
SISO loop).
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import viser
from viser._messages import GuiUpdateMessage  # the page's control messages, as the websocket delivers them

from fjrtune.solver.cancel import raise_if_cancelled

from . import coupled, effective, export, plots
from .markup import literal
from .origin import viser_server
from .scene import RobotScene, load_drums, load_panda
from .state import (ALPHA_LOG10_STEP, ALPHA_OFF_LOG10, METHODS, STIFFNESS_LOG10_STEP, STIFFNESS_MAX_LOG10, STIFFNESS_OFF_LOG10,
                    TAU_STEP_S, DesignOutcome, DesignRequest, SessionState, TuneSettings, alpha_from_control, alpha_to_control,
                    default_settings, is_bundled, load_datasets, run_design, stiffness_from_control, stiffness_to_control)
from .worker import LatestWorker

PLOT_PANEL_WIDTH_PX = 780
# The server sends every control's value back to the page (ClientSession.confirm_controls) only
# once this long has passed without a control message (several of the client's 50 ms send
# windows): a move the client dropped is then undone on the page even when no design follows it,
# and a value read while the user is still moving a control is never written back over a newer one.
CONFIRM_QUIET_S = 0.3


class Dashboard:
    """The viser server with one :class:`ClientSession` per connected tab.

    Parameters
    ----------
    datasets : dict of joint number to FRFData
        The data every new tab starts with.
    host, port : str, int
        Where to listen (loopback by default).
    show_robot : bool
        Draw the Panda in 3D (loading its meshes takes a few seconds once).
    verbose : bool
        Let viser print its banner.
    joint : int, optional
        The joint a new tab shows first (default joint 3, the paper's example).
    """

    def __init__(
        self, datasets: dict, host: str = "127.0.0.1", port: int = 8080, show_robot: bool = True,
        verbose: bool = False, joint: int | None = None,
    ) -> None:
        self.datasets = dict(datasets)
        self.joint = joint
        self.show_robot = show_robot
        self.server = viser_server(host, port, label="fjrtune", verbose=verbose)  # same-origin websockets only
        self.sessions: dict[int, ClientSession] = {}
        self._lock = threading.Lock()
        self._robot = None
        self._drums: tuple = ()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'localhost' if host in ('0.0.0.0', '::') else host}:{self.server.get_port()}"

    def robot(self):
        """The Panda model and drums, loaded on first use (shared, read-only)."""
        with self._lock:
            if self._robot is None:
                self._robot = load_panda()
                self._drums = load_drums()
            return self._robot, self._drums

    def _connect(self, client: viser.ClientHandle) -> None:
        try:
            session = ClientSession(self, client)
            with self._lock:
                self.sessions[client.client_id] = session
            session.start()
        except Exception as exc:  # noqa: BLE001 - the server must keep serving other tabs
            traceback.print_exc()
            client.add_notification("Could not set up this tab", f"{type(exc).__name__}: {exc}", color="red")

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def stop(self) -> None:
        """Stop all sessions' workers and the server."""
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.server.stop()


def _tab_gone(exc: BaseException) -> bool:
    """Whether ``exc`` is viser's warning (raised where warnings are errors, as in the tests) that a
    write went to a tab that has disconnected: a late result drawn as the tab closed, nothing wrong."""
    return isinstance(exc, UserWarning) and "on a closed connection" in str(exc)


def _guarded(title: str) -> Callable:
    """Decorate a session callback: an exception becomes a notification, never a crash."""

    def wrap(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def inner(self: "ClientSession", *args, **kwargs):
            try:
                return fn(self, *args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - shown to the user
                if not _tab_gone(exc):
                    self.notify_error(title, exc)
                return None

        return inner

    return wrap


class ClientSession:
    """One browser tab: controls, plots, 3D view and the tab's own state and workers."""

    def __init__(self, app: Dashboard, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.gui = client.gui
        self.matrix: coupled.ArmMatrix | None = None  # an uploaded FRF matrix; None: the bundled one
        try:
            names = coupled.bundled_matrix().names
        except coupled.NoMatrixData:
            names = None
        # the bundled joint FRFs are the arm's, whose matrix data is bundled too: design them with
        # the other joints closed (each SISO design closed with the others is often unstable);
        # data given with --frf or uploaded is designed as measured until the user ticks the box
        closed = {j for j, d in app.datasets.items() if j in coupled.ARM_JOINTS and is_bundled(d)}
        self.state = SessionState(app.datasets, app.joint, closed, names)
        self.scene: RobotScene | None = None
        self.draws = 0  # number of finished redraws (tests and the benchmark watch it)
        self.last_draw_s = 0.0
        self._loading = False  # True while the code sets control values (their callbacks then do nothing)
        self._closed = False
        self.closing = threading.Event()  # set when the tab closes: cancels its designs and exports
        self._request_lock = threading.Lock()
        # the confirmation (confirm_controls) runs on viser's event loop, which applies the control
        # messages in the order they arrive; the pending quiet timer, None when the controls are quiet
        self._loop: asyncio.AbstractEventLoop = app.server.get_event_loop()
        self._confirm_timer: asyncio.TimerHandle | None = None
        self.worker: LatestWorker[DesignRequest, DesignOutcome] = LatestWorker(
            self._run_design, self._design_done, self._design_failed, self._design_busy, name=f"fjrtune-design-{client.client_id}"
        )
        self.preview = None
        self.coupled: coupled.CoupledVerdict | None = None  # the last whole-arm verdict shown
        self.coupled_note: str | None = None  # why nothing coupled is shown (no matrix data), if so
        self.coupled_worker: LatestWorker[coupled.CoupledRequest, coupled.CoupledVerdict] = LatestWorker(
            coupled.run_coupled, self._coupled_done, self._coupled_failed, self._coupled_busy,
            name=f"fjrtune-coupled-{client.client_id}",
        )
        self._build_gui()

    # --- layout ---------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.gui
        gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(30, 90, 160))
        gui.set_panel_label("fjrtune")
        s = self.state.settings[self.state.joint]

        with gui.add_folder("Data"):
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
                hint="one joint's FRF CSV, or the arm's FRF matrix CSV (config,freq_hz,output,input,re,im); README formats, at most 20 MB",
            )
        with gui.add_folder("Specification"):
            self.gm = gui.add_slider("g_m", min=1.1, max=4.0, step=0.05, initial_value=s.gm, hint="gain margin (linear)")
            self.pm = gui.add_slider("φ_m", min=5.0, max=60.0, step=0.5, initial_value=s.pm_deg, hint="phase margin (deg)")
            self.mt = gui.add_slider("M_t", min=1.05, max=3.0, step=0.05, initial_value=s.mt, hint="bound on |T|")
            self.alpha = gui.add_slider(
                "log₁₀ α", min=ALPHA_OFF_LOG10, max=0.0, step=ALPHA_LOG10_STEP, initial_value=alpha_to_control(s.alpha),
                marks=((ALPHA_OFF_LOG10, "off"), (-4.0, "1e-4"), (-2.0, "0.01"), (0.0, "1")),
                hint="bound |α U| <= 1 on the control effort (rad/Nm); leftmost: off. The bundled arm starts at "
                     "10 mrad / the drive's torque limit")
            self.stiffness = gui.add_slider(
                "log₁₀ K [Nm/rad]", min=STIFFNESS_OFF_LOG10, max=STIFFNESS_MAX_LOG10, step=STIFFNESS_LOG10_STEP,
                initial_value=stiffness_to_control(s.stiffness),
                marks=((STIFFNESS_OFF_LOG10, "off"), (0.0, "1"), (2.0, "100"), (4.0, "1e4"), (STIFFNESS_MAX_LOG10, "1e5")),
                hint="dynamic stiffness: bound |G S| <= 1/K, the joint deflects at most 1/K rad per Nm of load torque "
                     "at any frequency; leftmost: off")
            self.n = gui.add_slider("n", min=0, max=4, step=1, initial_value=s.n, hint="roll-off order of W_T")
            self.tau = gui.add_slider("τ", min=0.0, max=0.02, step=TAU_STEP_S, initial_value=s.tau_s, hint="W_T time constant (s)")
            self.reset_spec = gui.add_button("Reset spec", icon=viser.Icon.REFRESH, hint="the joint's default g_m, φ_m, M_t, α, K, n, τ (the robot's spec for the bundled arm)")
        with gui.add_folder("Controller"):
            self.order = gui.add_slider("order", min=1, max=4, step=1, initial_value=s.order, hint="numerator and denominator order")
            self.integrator = gui.add_checkbox("integrator", initial_value=s.integrator)
            self.method = gui.add_dropdown("method", list(METHODS), initial_value=s.method)
            self.compare = gui.add_checkbox("compare baselines", initial_value=s.compare, hint="overlay the model and heuristic designs")
            self.progress = gui.add_progress_bar(100.0, animated=True, visible=False)
            self.status_md = gui.add_markdown("Designing…")
            self.coupled_md = gui.add_markdown("**Whole arm:** checked after the first design")
        with gui.add_folder("Export"):
            self.dl_gains = gui.add_button("Download gains", icon=viser.Icon.DOWNLOAD, hint="fjrtune.gains/1 JSON of this joint")
            self.dl_all = gui.add_button("Download all joints", icon=viser.Icon.DOWNLOAD, hint="every joint in one gains-set file")
            self.dl_header = gui.add_button("Download C header", icon=viser.Icon.DOWNLOAD, hint="biquad coefficients for a 1 kHz drive")
        self._build_preview_controls()

        self.panel = gui.add_panel()
        with self.panel.add_tab("Bode L", viser.Icon.CHART_LINE):
            self.fig_loop = gui.add_plotly(plots.draw_loop_bode({}), aspect=1.15)
        with self.panel.add_tab("S T U", viser.Icon.CHART_LINE):
            self.fig_closed = gui.add_plotly(plots.draw_closed_loop({}, self.state.settings[self.state.joint].spec(), None), aspect=0.85)
        with self.panel.add_tab("Nyquist", viser.Icon.CHART_DOTS):
            self.fig_nyquist = gui.add_plotly(plots.draw_nyquist({}, self.state.settings[self.state.joint].spec()), aspect=1.1)
        with self.panel.add_tab("Coupled", viser.Icon.CHART_DOTS):
            self.coupled_html = gui.add_html("<div id='fjrtune-coupled'>Checked after the first design.</div>")
            self.fig_coupled = gui.add_plotly(plots.draw_coupled_nyquist([], [], self.state.settings[self.state.joint].spec()), aspect=1.1)
            self.coupled_table = gui.add_html(plots.margins_table_html({}, element_id="fjrtune-coupled-margins"))
        with self.panel.add_tab("Margins", viser.Icon.TABLE):
            self.table = gui.add_html(plots.margins_table_html({}))
            self.fig_zeta = gui.add_plotly(plots.draw_zeta_history([]), aspect=2.2)
        self._build_preview_tab()
        self.panel.dock_left()
        self.panel.set_width(PLOT_PANEL_WIDTH_PX)

        for handle in (self.gm, self.pm, self.mt, self.alpha, self.stiffness, self.n, self.tau, self.order, self.integrator,
                       self.method, self.compare):
            handle.on_update(self._on_control)
        # every control message the page sends, changed value or not (viser calls no update callback
        # for an unchanged one, yet it is part of the user's burst): on the event loop, in order
        self._control_uuids = frozenset(handle._impl.uuid for handle in self.controls)
        self.client._websock_connection.register_handler(GuiUpdateMessage, self._control_message)
        self.reset_spec.on_click(lambda _event: self.load_settings(self._default_spec()))
        self.joint_dd.on_update(self._on_joint)
        self.closed_cb.on_update(self._on_closed)
        self.config_dd.on_update(self._on_config)
        self.upload_btn.on_upload(self._on_upload)
        self.dl_gains.on_click(self._on_download_gains)
        self.dl_all.on_click(self._on_download_all)
        self.dl_header.on_click(self._on_download_header)
        self._draw_data()

    def _build_preview_controls(self) -> None:
        from .preview import PreviewControls

        self.preview = PreviewControls(self)

    def _build_preview_tab(self) -> None:
        assert self.preview is not None
        with self.panel.add_tab("Drumming", viser.Icon.PLAYER_PLAY):
            self.preview.build_tab()

    def start(self) -> None:
        """After the GUI is up: the 3D scene and the first design."""
        self.request_design()
        if self.app.show_robot:
            self._build_scene()

    @_guarded("3D view")
    def _build_scene(self) -> None:
        robot, drums = self.app.robot()
        self.scene = RobotScene(self.client.scene, robot, drums)
        self.client.camera.position = (2.5, -0.5, 1.6)
        self.client.camera.look_at = (0.2, 0.15, 0.35)
        self._show_pose()

    def close(self) -> None:
        """The tab is gone: cancel its running designs (they stop at the next subproblem) and end
        its threads."""
        self._closed = True  # a quiet timer still pending then sends nothing
        self.closing.set()
        self.worker.stop(timeout=0.1)
        self.coupled_worker.stop(timeout=0.1)
        if self.preview is not None:
            self.preview.close()

    # --- notifications ----------------------------------------------------------------------

    def notify_error(self, title: str, exc: BaseException | str) -> None:
        """Show a failure; the server and the last good state carry on."""
        text = str(exc) if isinstance(exc, str) else (str(exc) or type(exc).__name__)
        if not isinstance(exc, (str, ValueError, KeyError)):
            traceback.print_exception(exc)
            text = f"{type(exc).__name__}: {text}"
        if self._closed:
            return
        try:
            self.client.add_notification(title, text, color="red", with_close_button=True, auto_close_seconds=20.0)
        except Exception:  # noqa: BLE001 - the tab may be gone
            traceback.print_exc()

    def notify(self, title: str, text: str) -> None:
        if not self._closed:
            self.client.add_notification(title, text, color="blue", auto_close_seconds=6.0)

    # --- controls -> design ---------------------------------------------------------------

    def settings_from_controls(self) -> TuneSettings:
        return TuneSettings(
            gm=float(self.gm.value), pm_deg=float(self.pm.value), mt=float(self.mt.value), alpha=alpha_from_control(self.alpha.value),
            n=int(round(self.n.value)), tau_s=float(self.tau.value), stiffness=stiffness_from_control(self.stiffness.value),
            order=int(round(self.order.value)),
            integrator=bool(self.integrator.value), method=self.method.value, compare=bool(self.compare.value),
            closed=bool(self.closed_cb.value),
        )

    def _load_controls(self, s: TuneSettings) -> None:
        self._loading = True
        try:
            self.gm.value, self.pm.value, self.mt.value, self.alpha.value = s.gm, s.pm_deg, s.mt, alpha_to_control(s.alpha)
            self.stiffness.value = stiffness_to_control(s.stiffness)
            self.n.value, self.tau.value, self.order.value = s.n, s.tau_s, s.order
            self.integrator.value, self.method.value, self.compare.value = s.integrator, s.method, s.compare
            self.closed_cb.value = s.closed
        finally:
            self._loading = False

    def _default_spec(self) -> TuneSettings:
        """The current controller structure and method with the joint's default spec
        (:func:`.state.default_settings`: the robot's for the bundled arm)."""
        s, d = self.settings_from_controls(), default_settings(self.state.joint, self.state.frf)
        return dataclasses.replace(s, gm=d.gm, pm_deg=d.pm_deg, mt=d.mt, alpha=d.alpha, n=d.n, tau_s=d.tau_s, stiffness=d.stiffness)

    def load_settings(self, settings: TuneSettings) -> None:
        """Set every control to ``settings`` and design with them (one request, not one per control)."""
        self._load_controls(settings)
        self.request_design()

    def _on_control(self, _event: Any) -> None:
        if not self._loading:
            self.request_design()

    @_guarded("Specification")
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
            self.worker.submit(self._with_closed(request))
            # The whole-arm check of the designs so far is stale now and, in this process, would
            # take the CPU the new design's first answer needs; the design's end asks for a new one.
            self.coupled_worker.withdraw()

    def _with_closed(self, request: DesignRequest) -> DesignRequest:
        """``request`` with the loops that close the other joints, when it designs with them closed:
        the tab's current designs of the other joints (for their current data) and the active
        method, whose defaults close the rest (the set the whole-arm check uses)."""
        if not request.settings.closed:
            return request
        outcomes, datasets = dict(self.state.outcomes), dict(self.state.datasets)
        designs = {j: o.design.discrete for j, o in outcomes.items()
                   if j != request.joint and j in coupled.ARM_JOINTS and datasets.get(j) is o.request.frf}
        return dataclasses.replace(request, closed=effective.ClosedLoops(self.matrix, request.settings.method, designs))

    def design_data(self, request: DesignRequest, cancel: Any = None) -> Any:
        """The FRF ``request`` is designed on: its joint's effective FRF when it designs with the
        other joints closed (waiting, cancellable, for the method's defaults the first time), else
        None (its own data)."""
        if request.closed is None or not request.settings.closed:
            return None
        loops = request.closed
        needs_defaults = any(j not in loops.designs for j in coupled.ARM_JOINTS if j != request.joint)
        if needs_defaults and not coupled.defaults_ready(loops.method) and not self._closed:
            self.status_md.content = (f"Waiting for the other joints' designs (first time only: the {literal(loops.method)} "
                                      "coupled-aware defaults, 10-40 s)…")
        frf = effective.effective_request_frf(request.joint, loops, cancel)
        raise_if_cancelled(cancel)
        return frf

    def _design(self, request: DesignRequest, cancel: Any, progress: Any = None) -> DesignOutcome:
        """:func:`run_design` on the request's design data (:meth:`design_data`); a design on the
        effective plant has to beat the method's coupled-aware default carried over to it
        (:func:`.effective.default_design`)."""
        frf = self.design_data(request, cancel)
        incumbent = None if frf is None else effective.default_design(request.joint, request.settings, cancel)
        return run_design(request, cancel=cancel, progress=progress, frf=frf, incumbent=incumbent)

    @property
    def controls(self) -> tuple:
        """The inputs a design depends on, and the data selectors."""
        return (
            self.joint_dd, self.config_dd, self.closed_cb, self.gm, self.pm, self.mt, self.alpha, self.stiffness, self.n, self.tau,
            self.order, self.integrator, self.method, self.compare,
        )

    def confirm_controls(self) -> None:
        """Send the server's value of every control back to the page, once the controls are quiet.

        viser's client sends all inputs of a panel through one sender throttled to 50 ms that
        keeps only the newest message (``GuiComponentContextProvider`` with
        ``makeThrottledMessageSender`` in viser's client): a control changed less than 50 ms
        before another one is never sent, and the page goes on showing a value the server did
        not receive. Called after each design, this puts the page back to the values that were
        designed (and are exported).

        The values are read and queued on viser's event loop, the thread that applies the
        control messages, so what is sent is the newest value the server has; and not while
        messages are still coming (a quiet timer is pending): a value read then may already be
        older than a move on its way, and written back it would undo the user's last move on the
        page. The quiet timer confirms instead, ``CONFIRM_QUIET_S`` after the newest message.
        Safe to call from any thread.
        """
        if self._closed:
            return
        try:
            self._loop.call_soon_threadsafe(self._confirm_unless_busy)
        except RuntimeError:  # the server's loop has stopped: the tab is going
            pass

    def _control_message(self, _client_id: int, message: GuiUpdateMessage) -> None:
        """A GUI message from the page, after viser applied it (event loop): confirm the controls
        ``CONFIRM_QUIET_S`` after the newest control message."""
        if message.uuid not in self._control_uuids:
            return
        if self._confirm_timer is not None:
            self._confirm_timer.cancel()
        self._confirm_timer = self._loop.call_later(CONFIRM_QUIET_S, self._confirm_when_quiet)

    def _confirm_unless_busy(self) -> None:
        if self._confirm_timer is None:  # else the pending quiet timer confirms the newer values
            self._send_control_values()

    def _confirm_when_quiet(self) -> None:
        self._confirm_timer = None
        self._send_control_values()

    def _send_control_values(self) -> None:
        """Queue every control's value for the page (event loop only: no message is applied
        between reading the values and queueing them)."""
        if self._closed:
            return
        try:
            with self.client.atomic():
                for handle in self.controls:
                    # `handle.value = v` sends nothing when the server's value is already v
                    handle._queue_update("value", handle.value)
        except Exception:  # noqa: BLE001 - the tab may have gone meanwhile
            if not self._closed:
                traceback.print_exc()

    def _design_busy(self, busy: bool) -> None:
        if self._closed:
            return
        self.progress.visible = busy
        if busy:
            self.status_md.content = "Designing…"

    def _run_design(self, request: DesignRequest, cancel: threading.Event) -> DesignOutcome:
        """The worker's job: :func:`run_design`, drawing the multi-start's first answer and every
        better one as they come, while the request is still the newest (``cancel`` not set)."""

        def progress(outcome: DesignOutcome) -> None:
            if not cancel.is_set():
                self._design_done(request, outcome, final=False)

        return self._design(request, cancel, progress)

    def _design_done(self, request: DesignRequest, outcome: DesignOutcome, final: bool = True) -> None:
        accepted = self.state.accept(outcome)
        if accepted:
            self.draw()
            self.confirm_controls()
            for note in outcome.notes:
                self.notify_error("Baseline", note)
        if final:
            # The whole-arm check runs on the search's final design, not on each early answer: in
            # this process it competes with the next slider move's first descent and drawing
            # (0.33 -> 0.44 s median click -> plot in benchmarks/bench_app.py when it ran on each).
            self.request_coupled()
        elif accepted and not self._closed:
            self.coupled_md.content = "**Whole arm:** checked when the search ends…"

    def _design_failed(self, request: DesignRequest, exc: BaseException) -> None:
        kept = self.state.outcomes.get(request.joint)
        self.status_md.content = (
            f"**Design failed** for joint {request.joint}; " + ("showing the last good design." if kept else "no design yet.")
        )
        self.notify_error(f"Design failed (joint {request.joint})", exc)
        self.confirm_controls()
        if kept is None and request.joint == self.state.joint:
            self.draw_data_only()
        self.request_coupled()

    @_guarded("Drawing")
    def draw_data_only(self) -> None:
        """Before any design: the data's own Bode plot, empty margins."""
        frf = self.state.frf
        self.fig_loop.figure = plots.draw_frf_bode(frf, f"FRF data G · joint {self.state.joint}, {literal(frf.source)} (no design yet)")
        self.table.content = "<div id='fjrtune-margins'><p>No design yet for joint " + str(self.state.joint) + ": relax the spec.</p></div>"

    # --- drawing ----------------------------------------------------------------------------

    @_guarded("Drawing")
    def draw(self) -> None:
        """Redraw plots, table and status from the active joint's last good design."""
        outcome = self.state.outcome
        if outcome is None:
            return
        req = outcome.request
        spec = req.settings.spec()
        curves = outcome.curves
        title = f"joint {req.joint}, {literal(outcome.data.source or 'data')}"
        loop = plots.draw_loop_bode(curves, f"Open loop L = G C · {title}")
        closed = plots.draw_closed_loop(curves, spec, outcome.zetas.get(req.settings.method), f"S, T, U and bounds · {title}")
        nyq = plots.draw_nyquist(curves, spec, f"Nyquist of L · {title}")
        zeta = plots.draw_zeta_history(outcome.history, f"ζ per iteration ({req.settings.method})")
        table = plots.margins_table_html(curves, outcome.zetas)
        with self.client.atomic():
            self.fig_loop.figure = loop
            self.fig_closed.figure = closed
            self.fig_nyquist.figure = nyq
            self.fig_zeta.figure = zeta
            self.table.content = table
            self.status_md.content = status_markdown(outcome)
        self.draws += 1
        self.last_draw_s = time.perf_counter()

    def _draw_data(self) -> None:
        frf, state = self.state.frf, self.state
        # <code>, not backticks: inside a code span the escaped name would show its references
        names = ", ".join(f"<code>{literal(n)}</code>" for n in state.names)
        if state.settings[state.joint].closed:
            source = self.matrix.source if self.matrix is not None else coupled.bundled_matrix().source
            self.data_md.content = (
                f"**Effective plant** of joint {state.joint} on {literal(source)}, other joints closed · "
                f"{len(state.names)} configurations: {names} · its own FRF {literal(frf.source or 'data')} not used"
            )
            return
        measured = " · designed as measured" if state.matrix_names else ""
        self.data_md.content = (
            f"**{literal(frf.source or 'FRF data')}** · joint {state.joint} · {len(state.names)} configurations: {names}{measured}"
        )

    # --- data -------------------------------------------------------------------------------

    @_guarded("Joint")
    def _on_joint(self, _event: Any) -> None:
        if self._loading:
            return
        self.state.select_joint(int(self.joint_dd.value))
        self._after_data_change()

    def _after_data_change(self) -> None:
        self._loading = True
        try:
            self.joint_dd.options = [str(j) for j in self.state.joints]
            self.joint_dd.value = str(self.state.joint)
            self.config_dd.options = self.state.names
            self.config_dd.value = self.state.config
            self.closed_cb.disabled = self.state.matrix_names is None or self.state.joint not in coupled.ARM_JOINTS
        finally:
            self._loading = False
        self._load_controls(self.state.settings[self.state.joint])
        self._draw_data()
        self._show_pose()
        if self.state.outcome is not None and self.state.outcome.request.frf is self.state.frf:
            self.draw()
        else:
            self.draw_data_only()
        self.request_design()
        self.request_coupled()

    @_guarded("other joints closed")
    def _on_closed(self, _event: Any) -> None:
        """Design on the effective plant or on the joint's own FRF: the configurations change with it."""
        if self._loading:
            return
        self.request_design()
        self._loading = True
        try:
            self.closed_cb.value = self.state.settings[self.state.joint].closed  # refused: back to what it was
            self.config_dd.options = self.state.names
            self.config_dd.value = self.state.config
        finally:
            self._loading = False
        self._draw_data()
        self._show_pose()

    @_guarded("Configuration")
    def _on_config(self, _event: Any) -> None:
        if self._loading:
            return
        self.state.select_config(self.config_dd.value)
        self._show_pose()

    def _show_pose(self) -> None:
        if self.scene is None:
            return
        if self.state.settings[self.state.joint].closed:
            # the effective plant's configurations are the matrix data's, at its poses
            arm = self.matrix if self.matrix is not None else coupled.bundled_matrix()
            q = effective.matrix_pose(arm, self.state.config)
        else:
            q = config_pose(self.state.frf, self.state.config)
        if q is not None:
            self.scene.show(q)

    @_guarded("Upload FRF CSV")
    def _on_upload(self, _event: Any) -> None:
        file = self.upload_btn.value
        if coupled.is_matrix_csv(file.content):
            self._on_matrix_upload(file.name, file.content)
            return
        try:
            frf = export.read_frf_upload(file.name, file.content)
            joint = export.upload_joint(frf, list(range(1, 8)), fallback=self.state.joint)
        except ValueError as exc:
            self.notify_error(f"Upload refused: {file.name}", f"{exc}. The previous data stays active.")
            return
        self.state.replace_data(joint, frf)
        self.notify("FRF data loaded", f"'{file.name}': {len(frf.names)} configurations for joint {joint}")
        self._after_data_change()

    def _on_matrix_upload(self, name: str, content: bytes) -> None:
        """An FRF matrix CSV becomes the tab's matrix data for the whole-arm check."""
        try:
            matrix = coupled.read_matrix_upload(name, content)
        except ValueError as exc:
            self.notify_error(f"Upload refused: {name}", f"{exc}. The previous matrix data stays active.")
            return
        self.matrix = matrix
        self.state.set_matrix_names(matrix.names)
        self.notify("FRF matrix data loaded", f"'{name}': {len(matrix.configs)} configurations of the 7 x 7 matrix; "
                    "the whole-arm check and the designs with the other joints closed use it")
        # a joint designed with the other joints closed is redesigned on the new matrix data
        # (_after_data_change asks for both the design and the check)
        self._after_data_change()

    # --- the whole arm ----------------------------------------------------------------------

    @_guarded("Whole arm")
    def request_coupled(self) -> None:
        """Hand the tab's current set of designs to the coupled worker (newest wins)."""
        if self._closed:
            return
        state = self.state
        outcomes = dict(state.outcomes)  # the design worker may add one meanwhile
        datasets = dict(state.datasets)
        # a design for data the joint no longer has is not the tab's design any more
        current = {j: o for j, o in outcomes.items() if datasets.get(j) is o.request.frf}
        sources = {j: o.request.frf.source or "uploaded data" for j, o in current.items()
                   if self.app.datasets.get(j) is not o.request.frf}
        self.coupled_worker.submit(coupled.CoupledRequest(
            self.matrix, state.joint, state.settings[state.joint].method,
            {j: o.design for j, o in current.items()}, {j: o.request.settings.spec() for j, o in current.items()},
            sources, frozenset(j for j, o in current.items() if o.design_frf is not None),
        ))

    def _coupled_busy(self, busy: bool) -> None:
        if busy and not self._closed:
            method = self.state.settings[self.state.joint].method
            wait = "" if coupled.defaults_ready(method) else (
                f" (designing the {literal(method)} coupled-aware defaults of the other joints, once per server: 10-40 s)")
            self.coupled_md.content = f"**Whole arm:** computing…{wait}"

    def _coupled_done(self, request: coupled.CoupledRequest, verdict: coupled.CoupledVerdict) -> None:
        if self._closed:
            return
        self.draw_coupled(verdict)
        self.coupled_note = None
        # published after the page has it queued: whoever sees the verdict finds it on the page
        self.coupled = verdict

    def _coupled_failed(self, request: coupled.CoupledRequest, exc: BaseException) -> None:
        if self._closed:
            return
        if isinstance(exc, coupled.NoMatrixData):
            text = coupled.no_matrix_html(str(exc))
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

    @_guarded("Drawing")
    def draw_coupled(self, verdict: coupled.CoupledVerdict) -> None:
        """The verdict line, the configurations' table, and the request's joint's effective loop
        over its SISO loop (the same discrete controller) with that loop's margins."""
        req = verdict.request
        joint = req.joint
        line = coupled.verdict_html(verdict)
        loops = verdict.loops(joint)
        design = req.designs.get(joint)
        siso = list(design.discrete_analysis) if design is not None else []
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
        else:
            whose = f"as designed here, SISO on {literal(design.frf.source or 'its FRF')}"
        title = f"joint {joint} ({whose}): effective loop on {literal(verdict.matrix.source)}, other loops closed"
        compared = ("the design's own loop is already an effective one (the other joints as they were when it was "
                    "designed; the curves part where they have changed since)" if on_effective else
                    "over the same controller on the joint's own FRF (their own poses, not the SISO file's)")
        note = ("<p style='margin:4px 0'>Effective loop L_eff = g_eff C: the joint's controller on its plant with the "
                f"six other loops closed, per configuration of the matrix data, {compared}. "
                f"Checked in {verdict.seconds:.2f} s.</p>")
        with self.client.atomic():
            self.coupled_md.content = line
            self.coupled_html.content = (f"<div id='fjrtune-coupled' style='font-size:12px'><p style='margin:4px 0'>{line}</p>"
                                         f"{coupled.configs_table_html(verdict)}{note}</div>")
            self.fig_coupled.figure = plots.draw_coupled_nyquist(loops, siso, spec, title, label)
            self.coupled_table.content = plots.margins_table_html(
                {plots.EFFECTIVE_LOOP: loops, **({label: siso} if siso else {})},
                element_id="fjrtune-coupled-margins")

    # --- export -----------------------------------------------------------------------------

    def _current_outcome(self) -> DesignOutcome:
        outcome = self.state.outcome
        if outcome is None:
            raise ValueError(f"joint {self.state.joint} has no design yet; wait for the first design to finish")
        return outcome

    @_guarded("Download gains")
    def _on_download_gains(self, _event: Any) -> None:
        self.worker.wait_idle(timeout=120.0)  # the design of the values on the page, not the one before
        outcome = self._current_outcome()
        name = f"gains_joint{outcome.request.joint}.json"
        self.client.send_file_download(name, export.gains_json(outcome.gains()), save_immediately=True)

    def all_outcomes(self, progress: Callable[[str], None] | None = None) -> dict[int, DesignOutcome]:
        """A design for every joint with its current settings (designs the missing ones here)."""
        out = {}
        for joint in self.state.joints:
            current = self.state.outcomes.get(joint)
            req = self.state.request(joint)
            if current is not None and current.request.frf is req.frf and current.request.settings == req.settings:
                out[joint] = current
                continue
            if progress is not None:
                progress(f"designing joint {joint}…")
            base = dataclasses.replace(req.settings, compare=False)
            # with the other joints closed as the tab has them (its designs, else the defaults)
            one = self._with_closed(DesignRequest(joint, req.frf, base))
            out[joint] = self._design(one, self.closing)
        return out

    @_guarded("Download all joints")
    def _on_download_all(self, _event: Any) -> None:
        self._export_all("gains_all_joints.json", lambda outs: export.gains_set_json({j: o.gains() for j, o in outs.items()}))

    @_guarded("Download C header")
    def _on_download_header(self, _event: Any) -> None:
        def header(outs: dict[int, DesignOutcome]) -> bytes:
            ctrls = {j: o.design.discrete for j, o in outs.items()}
            sources = ", ".join(f"joint {j}: {o.request.frf.source} ({o.request.settings.method})" for j, o in outs.items())
            return export.c_header(ctrls, source=sources).encode("utf-8")

        self._export_all("fjrtune_gains.h", header)

    def _export_all(self, filename: str, render: Callable[[dict[int, DesignOutcome]], bytes]) -> None:
        """Design what is missing off the callback thread, then send the file."""

        def job() -> None:
            note = self.client.add_notification("Export", f"preparing {filename}…", loading=True, with_close_button=False)
            try:
                outs = self.all_outcomes(lambda text: setattr(note, "body", f"{filename}: {text}"))
                self.client.send_file_download(filename, render(outs), save_immediately=True)
            except Exception as exc:  # noqa: BLE001 - shown to the user
                self.notify_error(f"Export of {filename} failed", exc)
            finally:
                note.remove()

        threading.Thread(target=job, name=f"fjrtune-export-{self.client.client_id}", daemon=True).start()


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


def config_pose(frf: Any, name: str) -> np.ndarray | None:
    """The 7 joint angles (rad) a configuration was measured in, when the data says so.

    Looks for ``fjrtune.robot``'s configuration poses first, then a ``pose.<name>`` metadata
    entry with seven numbers.
    """
    try:
        from fjrtune.robot import configurations  # type: ignore[attr-defined]

        q = configurations.pose(frf, name)
        if q is not None:
            return np.asarray(q, dtype=float)
    except (ImportError, AttributeError, KeyError, ValueError):
        pass
    text = frf.metadata.get(f"pose.{name}") or frf.metadata.get(f"pose_{name}")
    if text:
        values = [float(v) for v in text.replace(",", " ").split()]
        if len(values) == 7:
            return np.asarray(values)
    return None


def serve(host: str = "127.0.0.1", port: int = 8080, frf_paths: Sequence[str | Path] = (), show_robot: bool = True) -> None:
    """Run the dashboard until interrupted (``fjrtune serve``).

    Parameters
    ----------
    host : str
        Interface to bind; loopback unless told otherwise.
    port : int
    frf_paths : sequence of path
        FRF CSV files replacing the bundled data of their joints.
    show_robot : bool
        Draw the Panda in 3D (``--no-robot`` turns it off).
    """
    datasets = load_datasets(list(frf_paths or ()))
    app = Dashboard(datasets, host=host, port=port, show_robot=show_robot)
    # the whole-arm check needs the default method's coupled-aware designs (~10 s, once per
    # process): make them while the user opens the page
    threading.Thread(target=coupled.warm_up, args=("fjrtune",), name="fjrtune-coupled-warm-up", daemon=True).start()
    joints = ", ".join(f"{j} ({d.source})" for j, d in datasets.items())
    print(f"fjrtune dashboard on {app.url}  (joints: {joints}; Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
