"""Drumming preview: run the robot's drumming task with the tab's controllers, replay it.

The task runs in the tab's preview worker (the UI stays live): the tab's current set of designs,
and the same with a baseline method. The set is the one the whole-arm check judges
(:mod:`.coupled`): the joints the tab has designed at their settings, the other joints at the
method's coupled-aware defaults (:func:`fjrtune.robot.controllers.design_arm`); the baseline run
designs the same joints with the baseline at the same settings and takes the baseline's defaults
for the others. The notes say which joints are which and give the set's whole-arm verdict on the
bundled matrix data (the simulator is the bundled Panda). The result drives a 3D timeline (play,
pause, scrub), tracking-error plots with the strike windows marked, an RMS table (outside and
inside the strike windows) side by side, and a standalone HTML replay to download (the robot
package's meshcat replay of every run, with these plots).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import plotly.graph_objects as go
import viser
from plotly.subplots import make_subplots

from fjrtune.solver.cancel import Cancelled, raise_if_cancelled

from .markup import literal
from .design_service import DesignRequest, against_default, design_one, zero_floor_hz
from .worker import LatestWorker

if TYPE_CHECKING:  # pragma: no cover
    from .dashboard import ClientSession

REPLAY_FPS = 25.0
BASELINES = ("heuristic", "model")  # methods the design run is compared with


@dataclass(frozen=True)
class PreviewRun:
    """One drumming run, as the dashboard shows it.

    Attributes
    ----------
    label : str
        Which controllers (method name).
    t_s : ndarray (T,)
    q, q_ref : ndarray (T, 7)
        Link angles and their references, rad.
    windows : list of (start_s, end_s)
        Strike windows.
    rms_free, rms_impact : ndarray (7,)
        RMS tracking error per joint outside / inside the strike windows, rad.
    """

    label: str
    t_s: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    windows: list[tuple[float, float]]
    rms_free: np.ndarray
    rms_impact: np.ndarray

    @property
    def error(self) -> np.ndarray:
        return self.q - self.q_ref

    def pose_at(self, t: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(self.t_s, t), 0, self.t_s.size - 1))
        return self.q[k]


@dataclass(frozen=True)
class PreviewJob:
    """What the preview worker needs.

    Attributes
    ----------
    requests : dict joint -> DesignRequest
        The joints the tab has designed (at their current settings); the others run defaults.
    baseline : str
        The method the run is compared with.
    method : str or None
        The active method (its defaults close the other joints); default: the first request's.
    """

    requests: dict[int, DesignRequest]
    baseline: str
    method: str | None = None

    @property
    def active_method(self) -> str:
        if self.method is not None:
            return self.method
        if not self.requests:
            raise ValueError("a preview needs the active method or at least one joint's request")
        return next(iter(self.requests.values())).settings.method


@dataclass
class PreviewResult:
    """The runs (active method first, then the baseline), wall time, and notes on fallbacks."""

    runs: list[PreviewRun] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def run_drumming(controllers: dict[int, Any], label: str, cancel: Any = None) -> PreviewRun:
    """Run the robot package's drumming task with discrete joint controllers (joint -> Controller);
    ``cancel`` (a ``threading.Event``) stops the simulation when the tab closes."""
    from fjrtune.robot import drumming

    result = drumming.run(controllers, method=label, cancel=cancel)
    t = np.asarray(result.t_s, dtype=float)
    q = np.asarray(result.q, dtype=float)
    q_ref = np.asarray(result.q_ref, dtype=float)
    windows = [(float(a), float(b)) for a, b in result.strike_windows]
    free = np.array([j.rms_no_impact_rad for j in result.joints])
    impact = np.array([j.rms_impact_rad for j in result.joints])
    return PreviewRun(label, t, q, q_ref, windows, free, impact)


def preview_controllers(job: PreviewJob, method: str, progress=None, cancel=None) -> tuple[dict[int, Any], list[str]]:
    """The arm's discrete controllers with ``method``: the job's joints at their settings (cached
    designs), the other joints at ``method``'s coupled-aware defaults.

    A joint whose design fails at its settings gets the first of the other methods that succeeds
    (heuristic, model, fjrtune); the notes say so, which joints run defaults, and the set's
    whole-arm verdict on the bundled matrix data. ``cancel`` (a ``threading.Event``) stops the
    designs with :class:`~fjrtune.solver.cancel.Cancelled`.
    """
    from fjrtune.robot.params import N_JOINTS

    from .coupled import default_controllers
    from .effective import default_design

    controllers, notes = {}, []
    for joint, req in sorted(job.requests.items()):
        if progress is not None:
            progress(f"{method}: designing joint {joint}…")
        errors = []
        for m in [method] + [x for x in ("heuristic", "model", "fjrtune") if x != method]:
            try:
                d = design_one(req.frf, req.settings, m, cancel=cancel, min_zero_hz=zero_floor_hz(req.frf, req.settings))
                if req.settings.closed:
                    # as the tab's worker chose it: the redesign on the effective plant or the
                    # method's coupled-aware default carried over to it, the higher zeta
                    incumbent = default_design(joint, replace(req.settings, method=m), cancel)
                    d = against_default(d, incumbent, req.frf)[0]
                controllers[joint] = d.discrete
            except Cancelled:
                raise
            except Exception as exc:  # noqa: BLE001 - a failed joint falls back, and the notes say why
                errors.append(f"{m}: {exc}")
                continue
            if m != method:
                notes.append(f"joint {joint}: {method} failed at its settings, {m} used")
            break
        else:
            raise ValueError(f"joint {joint}: no method gives a controller at its settings ({'; '.join(errors)})")
    others = [j for j in range(1, N_JOINTS + 1) if j not in controllers]
    if others:
        if progress is not None:
            progress(f"{method}: coupled-aware defaults of joints {', '.join(map(str, others))}…")
        defaults = default_controllers(method, cancel)
        controllers.update({j: defaults[j] for j in others})
        tab = ", ".join(map(str, sorted(job.requests))) or "none"
        notes.append(f"{method}: joints {', '.join(map(str, others))} at the coupled-aware defaults, "
                     f"joint(s) {tab} as designed in this tab")
    notes.append(_set_verdict(controllers, method))
    return controllers, notes


def _set_verdict(controllers: dict[int, Any], method: str) -> str:
    """The whole-arm verdict of a set of controllers on the bundled matrix data, as plain text."""
    from fjrtune.solver.multiloop import check_controllers

    from .coupled import NoMatrixData, bundled_matrix

    try:
        matrix = bundled_matrix()
    except NoMatrixData as exc:
        return f"{method}: no whole-arm check ({exc})"
    check = check_controllers(matrix, controllers)
    worst = check.least_damped
    mode = ("no lightly damped mode resolved" if worst is None else
            f"least damped mode {worst[0]} {worst[1].freq_hz:.2f} Hz, decay {worst[1].decay_1_s:.2f} 1/s")
    return f"{method}: whole arm on {matrix.source} {'stable' if check.stable else 'UNSTABLE'}, {mode}"


def run_preview(job: PreviewJob, progress=None, cancel=None) -> PreviewResult:
    """The drumming task with the active method's controllers and with the baseline's.

    ``cancel`` (a ``threading.Event``) stops it with :class:`~fjrtune.solver.cancel.Cancelled`
    at the next design subproblem or before the next simulation (a simulation that has started
    runs to its end).
    """
    t0 = time.perf_counter()
    method = job.active_method
    methods = [method] + ([job.baseline] if job.baseline and job.baseline != method else [])
    runs, notes = [], []
    for m in methods:
        controllers, why = preview_controllers(job, m, progress, cancel)
        notes += why
        raise_if_cancelled(cancel)
        if progress is not None:
            progress(f"{m}: simulating the drumming task…")
        runs.append(run_drumming(controllers, m, cancel))
    return PreviewResult(runs, time.perf_counter() - t0, notes)


# --- figures ------------------------------------------------------------------------------

_RUN_COLORS = ("#1f5fa8", "#e07b00", "#2e8b57")


def draw_tracking(runs: Sequence[PreviewRun]) -> go.Figure:
    """Tracking error per joint (mrad) for every run, strike windows shaded."""
    n = runs[0].q.shape[1] if runs else 7
    fig = make_subplots(rows=n, cols=1, shared_xaxes=True, vertical_spacing=0.012)
    for i, run in enumerate(runs):
        err = 1e3 * run.error
        for j in range(n):
            fig.add_trace(
                go.Scatter(x=run.t_s, y=err[:, j], mode="lines", line=dict(color=_RUN_COLORS[i % 3], width=1.2),
                           name=run.label, legendgroup=run.label, showlegend=j == 0),
                row=j + 1, col=1,
            )
    if runs:
        for a, b in runs[0].windows:
            fig.add_vrect(x0=a, x1=b, fillcolor="rgba(200,30,30,0.12)", line_width=0, row="all", col=1)
    for j in range(n):
        fig.update_yaxes(title_text=f"e{j + 1}", title_font=dict(size=10), row=j + 1, col=1)
    fig.update_xaxes(title_text="time [s] (shaded: strike windows)", row=n, col=1)
    fig.update_layout(template="plotly_white", margin=dict(l=55, r=15, t=40, b=45), uirevision="keep",
                      title=dict(text="Joint tracking error [mrad]", x=0.01, font=dict(size=13)),
                      legend=dict(orientation="h", y=1.02, yanchor="bottom", x=0.5))
    return fig


def rms_table_html(runs: Sequence[PreviewRun]) -> str:
    """RMS tracking error per joint, outside and inside the strike windows, runs side by side."""
    head = "<th style='padding:2px 6px'>joint</th>" + "".join(
        f"<th style='padding:2px 6px'>{literal(r.label)} free</th><th style='padding:2px 6px'>{literal(r.label)} impact</th>"
        for r in runs
    )
    rows = []
    n = runs[0].q.shape[1] if runs else 0
    for j in range(n):
        cells = "".join(
            f"<td style='padding:2px 6px;text-align:right'>{1e3 * r.rms_free[j]:.3f}</td>"
            f"<td style='padding:2px 6px;text-align:right'>{1e3 * r.rms_impact[j]:.3f}</td>"
            for r in runs
        )
        rows.append(f"<tr><td style='padding:2px 6px'>{j + 1}</td>{cells}</tr>")
    return (
        "<div id='fjrtune-rms' style='font-size:12px'><p style='margin:4px 0'>RMS tracking error [mrad] "
        "outside (free) and inside (impact) the strike windows</p><table style='border-collapse:collapse'>"
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
    )


def replay_html(runs: Sequence[PreviewRun], robot: Any, drums: Sequence[Any], title: str = "fjrtune drumming replay") -> str:
    """A standalone HTML page: the runs animated in 3D, and their tracking errors.

    The 3D part is the robot package's meshcat replay (:mod:`fjrtune.robot.replay`) of the
    simulator's own arm (meshes and drumstick) with the drums: one arm per run side by side,
    the design run on the left, each in its colour from the plots, all on one timeline. Below
    it, the RMS table and the tracking-error figure (plotly.js inlined), so the page works
    offline.

    Parameters
    ----------
    runs : sequence of PreviewRun
        Sharing their sample times (the same drumming plan).
    robot : PandaModels
        From :func:`fjrtune.app.scene.load_panda` (its ``arm`` is drawn).
    drums : sequence of fjrtune.robot.drums.Drum
    title : str

    Raises
    ------
    ValueError
        If there is no run or the runs' sample times differ.
    """
    from fjrtune.robot.replay import ReplayRun, legend_html, replay_page, replay_scene

    if not runs:
        raise ValueError("no drumming run to replay")
    t = runs[0].t_s
    for r in runs[1:]:
        if r.t_s.shape != t.shape or not np.allclose(r.t_s, t):
            raise ValueError(f"drumming runs '{runs[0].label}' and '{r.label}' have different sample times")
    replay_runs = [ReplayRun(r.label, r.q, int(_RUN_COLORS[i % 3][1:], 16)) for i, r in enumerate(runs)]
    scene_js = replay_scene(robot.arm, drums, t, replay_runs, fps=REPLAY_FPS)
    errors = draw_tracking(runs)
    errors.update_layout(height=900)
    footer = (
        f"<div style='padding:0 12px'>{rms_table_html(runs)}"
        f"{errors.to_html(include_plotlyjs=True, full_html=False)}</div>"
    )
    return replay_page(scene_js, legend_html(replay_runs), footer, title)


class PreviewControls:
    """The drumming-preview controls and tab of one client session."""

    def __init__(self, session: "ClientSession") -> None:
        self.session = session
        self.result: PreviewResult | None = None
        self._playing = threading.Event()
        self.paused = threading.Event()  # set while the player steps no frame (Play off)
        self._stop = threading.Event()
        self._loading = False
        gui = session.gui
        with gui.add_folder("Drumming preview", expand_by_default=False):
            self.run_btn = gui.add_button("Run drumming preview", icon=viser.Icon.PLAYER_PLAY)
            self.baseline = gui.add_dropdown("baseline", list(BASELINES), initial_value=BASELINES[0])
            self.show = gui.add_dropdown("replay", ["design"], initial_value="design")
            with gui.add_folder("Timeline"):
                self.play_btn = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
                self.pause_btn = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
                self.time = gui.add_slider("t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.status = gui.add_markdown("Not run yet.")
            self.dl_btn = gui.add_button("Download HTML replay", icon=viser.Icon.DOWNLOAD)
        ui = session.ui  # the worker computes; what it delivers is drawn on viser's side
        self.worker: LatestWorker[PreviewJob, PreviewResult] = LatestWorker(
            self._compute, ui.deliver(self._done), ui.deliver(self._failed), ui.deliver(self._busy),
            name=f"fjrtune-preview-{session.client.client_id}",
        )
        self.run_btn.on_click(self._on_run)
        self.play_btn.on_click(lambda _: self._playing.set())
        self.pause_btn.on_click(lambda _: self._playing.clear())
        self.time.on_update(self._on_time)
        self.show.on_update(self._on_time)
        self.dl_btn.on_click(self._on_download)
        self._player = threading.Thread(target=self._play_loop, daemon=True, name=f"fjrtune-player-{session.client.client_id}")
        self._player.start()

    def build_tab(self) -> None:
        gui = self.session.gui
        self.rms = gui.add_html(rms_table_html([]))
        self.fig = gui.add_plotly(draw_tracking([]), aspect=0.6)

    def close(self) -> None:
        self._stop.set()
        self.worker.stop(timeout=0.1)

    def _on_run(self, _event: Any) -> None:
        try:
            s = self.session
            # the joints this tab has designed (for their current data) and the one on screen;
            # the others run the method's coupled-aware defaults, as in the whole-arm check
            outcomes = dict(s.state.outcomes)
            designed = {j for j, o in outcomes.items() if s.state.datasets.get(j) is o.request.frf}
            requests = {j: s.state.request(j) for j in sorted(designed | {s.state.joint})}
            # a joint designed with the other joints closed runs its design on its effective FRF
            # (the data it was designed on; the same object, so the design cache answers); one
            # that has no such design yet runs its coupled-aware default, never its SISO design
            requests = {j: DesignRequest(j, outcomes[j].data if r.settings.closed else r.frf, replace(r.settings, compare=False))
                        for j, r in requests.items()
                        if not r.settings.closed or (j in designed and outcomes[j].request.settings == r.settings)}
            baseline = self.baseline.value
            if baseline not in BASELINES:  # the value comes from the page
                raise ValueError(f"baseline {baseline!r} must be one of {', '.join(BASELINES)}")
            self.worker.submit(PreviewJob(requests, baseline, s.state.settings[s.state.joint].method))
        except Exception as exc:  # noqa: BLE001
            self.session.notify_error("Drumming preview", exc)

    def _compute(self, job: PreviewJob, cancel: threading.Event) -> PreviewResult:
        return run_preview(job, progress=lambda text: self.session.ui.call(setattr, self.status, "content", literal(text)),
                           cancel=cancel)

    def _busy(self, busy: bool) -> None:
        if self._stop.is_set():  # the tab closed: nothing to show it on
            return
        self.run_btn.disabled = busy
        if busy:
            self.status.content = "Running…"

    def _done(self, job: PreviewJob, result: PreviewResult) -> None:
        runs = result.runs
        with self.session.client.atomic():
            self.rms.content = rms_table_html(runs)
            self.fig.figure = draw_tracking(runs)
            self._loading = True
            try:
                self.show.options = [r.label for r in runs]
                self.show.value = runs[0].label
                self.time.max = float(runs[0].t_s[-1])
                self.time.value = 0.0
            finally:
                self._loading = False
            notes = "".join(f"\n- {literal(n)}" for n in result.notes)
            labels = literal(", ".join(r.label for r in runs))
            self.status.content = f"Done in {result.seconds:.1f} s: {labels}. Press Play or drag t.{notes}"
        # Published only after the page has it queued: whoever sees the result (tests, the
        # timeline) finds the table and plots on the page.
        self.result = result
        self._show_current()

    def _failed(self, job: PreviewJob, exc: BaseException) -> None:
        self.status.content = "**Failed**; see the notification."
        self.session.notify_error("Drumming preview failed", exc)

    def _run(self) -> PreviewRun | None:
        if self.result is None:
            return None
        for r in self.result.runs:
            if r.label == self.show.value:
                return r
        return self.result.runs[0] if self.result.runs else None

    def _on_time(self, _event: Any) -> None:
        if not self._loading:
            self._show_current()

    def _show_current(self) -> None:
        run = self._run()
        scene = self.session.scene
        if run is not None and scene is not None:
            scene.show(run.pose_at(float(self.time.value)))

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self._playing.is_set():
                self.paused.set()  # from here on t stays put until Play
                self._playing.wait(0.2)
                continue
            self.paused.clear()
            run = self._run()
            if run is None:
                self._playing.clear()
                continue
            t = float(self.time.value) + 1.0 / REPLAY_FPS
            if t > run.t_s[-1]:
                t = 0.0
            try:
                self.time.value = round(t, 2)
            except Exception:  # noqa: BLE001 - the tab closed
                return
            time.sleep(1.0 / REPLAY_FPS)

    def _on_download(self, _event: Any) -> None:
        try:
            if self.result is None:
                raise ValueError("run the drumming preview first")
            robot, drums = self.session.app.robot()
            page = replay_html(self.result.runs, robot, drums)
            self.session.client.send_file_download("fjrtune_drumming_replay.html", page.encode("utf-8"), save_immediately=True)
        except Exception as exc:  # noqa: BLE001
            self.session.notify_error("HTML replay", exc)
