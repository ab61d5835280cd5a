"""The fjrtune dashboard: tune a joint controller on measured FRFs in the browser.

``fjrtune serve`` calls :func:`serve`. Every browser tab gets its own :class:`ClientSession`:
its own controls, plots, 3D scene, data (uploads), designs and worker threads, so two tabs tune
independently. What the tabs share is read-only: the data the server was started with, the
Pinocchio model and a cache of finished designs (same data and settings give the same design).

A tab's parts, one module each: the controls and panels (:mod:`.gui_layout`), the design path
(:mod:`.gui_design`: controls -> request -> worker -> :mod:`.design_service` -> rendered outcome
-> page), the data and uploads (:mod:`.gui_data`), the whole-arm check (:mod:`.gui_arm`), the
downloads (:mod:`.gui_export`) and the controls' confirmation (:mod:`.gui_confirm`). Workers
compute; only the tab's UI layer (:mod:`.ui_layer`, on viser's event loop) and viser's own
callbacks write to the page. Callbacks never raise into viser: a failure becomes a notification
and the last good design stays on screen.
"""

from __future__ import annotations

import asyncio
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Sequence

import viser

from fjrtune.robot.params import N_JOINTS
from fjrtune.solver import multistart

from .coupled import CoupledRequest, CoupledVerdict, NoMatrixData, bundled_matrix, run_coupled, warm_up
from .datasets import is_bundled, load_datasets
from .design_service import DesignOutcome, DesignRequest
from .gui_arm import ArmCheckMixin
from .gui_confirm import ConfirmMixin
from .gui_data import DataMixin
from .gui_design import DesignMixin
from .gui_export import ExportMixin
from .gui_layout import LayoutMixin
from .gui_notify import guarded
from .origin import viser_server
from .scene import RobotScene, load_drums, load_panda
from .state import SessionState
from .ui_layer import UiLayer
from .worker import LatestWorker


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
        # a tab's first answer after a slider step is its server's descent from the last design:
        # the search's workers yield the CPU to it, and wait while the page draws it
        multistart.prefer_caller()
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



class ClientSession(LayoutMixin, DesignMixin, DataMixin, ArmCheckMixin, ExportMixin, ConfirmMixin):
    """One browser tab: controls, plots, 3D view and the tab's own state and workers."""

    def __init__(self, app: Dashboard, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.gui = client.gui
        self.matrix: Any = None  # an uploaded FRF matrix (the arm's); None: the bundled one
        try:
            names = bundled_matrix().names
        except NoMatrixData:
            names = None
        # the bundled joint FRFs are the arm's, whose matrix data is bundled too: design them with
        # the other joints closed (each SISO design closed with the others is often unstable);
        # data given with --frf or uploaded is designed as measured until the user ticks the box
        closed = {j for j, d in app.datasets.items() if j in range(1, N_JOINTS + 1) and is_bundled(d)}
        self.state = SessionState(app.datasets, app.joint, closed, names)
        self.scene: RobotScene | None = None
        self.draws = 0  # number of finished redraws (tests and the benchmark watch it)
        self.drawn: Any = None  # the outcome on the page (a search's preview too: DesignMixin._preview_done)
        self.last_draw_s = 0.0
        self._loading = False  # True while the code sets control values (their callbacks then do nothing)
        self._closed = False
        self.closing = threading.Event()  # set when the tab closes: cancels its designs and exports
        self._request_lock = threading.Lock()
        # the confirmation (confirm_controls) runs on viser's event loop, which applies the control
        # messages in the order they arrive; the pending quiet timer, None when the controls are quiet
        self._loop: asyncio.AbstractEventLoop = app.server.get_event_loop()
        self._confirm_timer: asyncio.TimerHandle | None = None
        self._last_control_uuid: str | None = None  # the control whose message came last
        self._settle_timer: asyncio.TimerHandle | None = None  # writes the last one back too, later
        self.ui = UiLayer(self._loop)  # the workers' only way to the page
        ui = self.ui
        self.worker: LatestWorker[DesignRequest, DesignOutcome] = LatestWorker(
            self._run_design, self._deliver_design, ui.deliver(self._design_failed), ui.deliver(self._design_busy),
            name=f"fjrtune-design-{client.client_id}",
        )
        self.preview = None
        self.coupled: CoupledVerdict | None = None  # the last whole-arm verdict shown
        self.coupled_note: str | None = None  # why nothing coupled is shown (no matrix data), if so
        self.coupled_worker: LatestWorker[CoupledRequest, CoupledVerdict] = LatestWorker(
            lambda request, cancel: run_coupled(request, cancel=cancel), self._deliver_coupled,
            ui.deliver(self._coupled_failed), ui.deliver(self._coupled_busy), name=f"fjrtune-coupled-{client.client_id}",
        )
        self._build_gui()

    def start(self) -> None:
        """After the GUI is up: the 3D scene and the first design."""
        self.request_design()
        if self.app.show_robot:
            self._build_scene()

    @guarded("3D view")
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
        self.ui.close()
        self.worker.stop(timeout=0.1)
        self.coupled_worker.stop(timeout=0.1)
        if self.preview is not None:
            self.preview.close()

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
        """Show a note that goes by itself."""
        if not self._closed:
            self.client.add_notification(title, text, color="blue", auto_close_seconds=6.0)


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
    threading.Thread(target=warm_up, args=("fjrtune",), name="fjrtune-coupled-warm-up", daemon=True).start()
    joints = ", ".join(f"{j} ({d.source})" for j, d in datasets.items())
    print(f"fjrtune dashboard on {app.url}  (joints: {joints}; Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
