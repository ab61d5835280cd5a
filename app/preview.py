"""Drumming preview: run the robot's drumming task with the tab's controllers, replay it.

The task runs in the tab's preview worker (the UI stays live): the tab's current set of designs,
and the same with a baseline method. The set is the one the whole-arm check judges
(:mod:`.coupled`): the joints the tab has designed at their settings, the other joints at the
method's coupled-aware defaults (:func:`fjrtune.robot.controllers.design_arm`); the baseline run
designs the same joints with the baseline at the same settings and takes the baseline's defaults
for the others. A joint the tab runs on a gain schedule runs its drive's schedule in the simulator
(theta from the pose at 1 kHz, :mod:`fjrtune.robot.drives`), and the run's label says
"scheduled". The simulator is always the bundled Panda: for a joint whose data is the user's
own (not :func:`~fjrtune.app.datasets.is_bundled`) the tab and the notes say plainly that the
Panda runs with that controller. The notes also say which joints are which and give the set's
whole-arm verdict on the bundled matrix data.

The Drumming tab says what the preview does and has its Run button at the top; Play, the time
slider and the download stay disabled until a run exists. A run's result drives a 3D timeline
(play, pause, scrub) with a time cursor on the tracking-error plots (one subplot per joint, the
strike windows shaded, the tab's own joints marked), an RMS table (outside and inside the strike
windows, the better value of each pair in bold), a line saying which run tracks better, and a
standalone HTML replay to download (the robot package's meshcat replay of every run, with these
plots).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import plotly.graph_objects as go
import viser
from plotly.subplots import make_subplots

from fjrtune.solver.cancel import Cancelled, raise_if_cancelled

from .datasets import is_bundled
from .design_service import DesignRequest, against_default, design_one, scheduled_one, zero_floor_hz
from .markup import literal
from .worker import LatestWorker

if TYPE_CHECKING:  # pragma: no cover
    from .dashboard import ClientSession

REPLAY_FPS = 25.0
BASELINES = ("heuristic", "model")  # methods the design run is compared with
# The page gets the tracking plot's cursor at most this often while the replay plays: each move
# resends the figure (~0.2 MB) and the page redraws all its traces (plotly compares arrays by
# identity), which in a software-rendered browser takes most of a frame budget; the 3D arm
# follows every frame. A scrub or a pause moves it at once.
CURSOR_INTERVAL_S = 2.0
# Samples per trace on the page (min and max of each bucket kept, so the peaks stay); the
# downloaded replay has every sample.
PAGE_POINTS_PER_TRACE = 600
# Height / width of the tracking plot: about 120 px per joint at the panel's width.
TRACKING_ASPECT = 1.3
# Runs whose arm RMS errors differ by less than this fraction are called about equal.
EQUAL_FRACTION = 0.02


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
    own_data : tuple of int
        The joints among ``requests`` whose data is the user's, not the bundled Panda's.
    """

    requests: dict[int, DesignRequest]
    baseline: str
    method: str | None = None
    own_data: tuple[int, ...] = ()

    @property
    def active_method(self) -> str:
        if self.method is not None:
            return self.method
        if not self.requests:
            raise ValueError("a preview needs the active method or at least one joint's request")
        return next(iter(self.requests.values())).settings.method


@dataclass
class PreviewResult:
    """The runs (active method first, then the baseline), wall time, notes on fallbacks, and the
    joints the tab designed (the plots mark them)."""

    runs: list[PreviewRun] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)
    tab_joints: tuple[int, ...] = ()
    page_figure: Any = None  # the tab's TrackingFigure, made by the worker (PreviewControls)


def own_data_note(joints: Sequence[int]) -> str:
    """What the preview runs for joints whose data is the user's own: the simulated Panda with the
    tab's controllers on those joints ("" when every joint is the bundled arm's)."""
    if not joints:
        return ""
    which = ", ".join(map(str, sorted(joints)))
    one = len(joints) == 1
    return (f"The data of joint{'' if one else 's'} {which} {'is' if one else 'are'} your own, not the bundled Panda's: "
            f"the preview runs the simulated Panda with {'this controller' if one else 'these controllers'} on "
            f"joint{'' if one else 's'} {which} (the Panda's other joints as in the notes), not your robot.")


def run_drumming(controllers: dict[int, Any], label: str, cancel: Any = None) -> PreviewRun:
    """Run the robot package's drumming task with discrete joint controllers (joint -> Controller,
    or ScheduledController: the drive's schedule, theta from the pose each sample); ``cancel`` (a
    ``threading.Event``) stops the simulation when the tab closes."""
    from fjrtune.robot import drumming

    result = drumming.run(controllers, method=label, cancel=cancel)
    t = np.asarray(result.t_s, dtype=float)
    q = np.asarray(result.q, dtype=float)
    q_ref = np.asarray(result.q_ref, dtype=float)
    windows = [(float(a), float(b)) for a, b in result.strike_windows]
    free = np.array([j.rms_no_impact_rad for j in result.joints])
    impact = np.array([j.rms_impact_rad for j in result.joints])
    return PreviewRun(label, t, q, q_ref, windows, free, impact)


def run_label(method: str, controllers: dict[int, Any]) -> str:
    """A run's name in the legend, the table and the replay: the method, "scheduled" after it when
    a joint runs a gain schedule."""
    from fjrtune.solver.scheduled import ScheduledController

    return f"{method} scheduled" if any(isinstance(c, ScheduledController) for c in controllers.values()) else method


def _tab_controller(joint: int, req: DesignRequest, m: str, cancel: Any) -> tuple[Any, str]:
    """Joint ``joint``'s drive controller with method ``m`` at the request's settings, and a note
    ("" when none): with a schedule on (``m`` its method), the drive's schedule, or the fixed
    design when none was found; else the design (on an effective FRF, the better of it and the
    coupled-aware default, as the tab's worker chose)."""
    from .effective import default_design

    floor = zero_floor_hz(req.frf, req.settings)
    if req.settings.schedule != "off" and m == req.settings.method:
        found = scheduled_one(req.frf, req.settings, cancel=cancel, min_zero_hz=floor)
        if found.discrete is None:
            return found.fixed.discrete, (f"joint {joint}: no {req.settings.schedule} schedule "
                                          f"({found.result.diagnosis}), its fixed design runs")
        return found.discrete, (f"joint {joint} runs its drive's {req.settings.schedule} schedule (theta from the pose "
                                "each sample, clamped to its verified range)")
    d = design_one(req.frf, req.settings, m, cancel=cancel, min_zero_hz=floor)
    if req.settings.closed:
        # as the tab's worker chose it: the redesign on the effective plant or the
        # method's coupled-aware default carried over to it, the higher zeta
        incumbent = default_design(joint, replace(req.settings, method=m), cancel)
        d = against_default(d, incumbent, req.frf)[0]
    return d.discrete, ""


def preview_controllers(job: PreviewJob, method: str, progress=None, cancel=None) -> tuple[dict[int, Any], list[str]]:
    """The arm's discrete controllers with ``method``: the job's joints at their settings (cached
    designs; a scheduled joint's drive schedule), the other joints at ``method``'s coupled-aware
    defaults.

    A joint whose design fails at its settings gets the first of the other methods that succeeds
    (heuristic, model, fjrtune); the notes say so, which joints run defaults, and the set's
    whole-arm verdict on the bundled matrix data. ``cancel`` (a ``threading.Event``) stops the
    designs with :class:`~fjrtune.solver.cancel.Cancelled`.
    """
    from fjrtune.robot.params import N_JOINTS

    from .coupled import default_controllers

    controllers, notes = {}, []
    for joint, req in sorted(job.requests.items()):
        if progress is not None:
            progress(f"{method}: designing joint {joint}…")
        errors = []
        for m in [method] + [x for x in ("heuristic", "model", "fjrtune") if x != method]:
            try:
                controllers[joint], note = _tab_controller(joint, req, m, cancel)
            except Cancelled:
                raise
            except Exception as exc:  # noqa: BLE001 - a failed joint falls back, and the notes say why
                errors.append(f"{m}: {exc}")
                continue
            if m != method:
                notes.append(f"joint {joint}: {method} failed at its settings, {m} used")
            if note:
                notes.append(f"{method}: {note}")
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
    try:
        # a scheduled joint frozen at each configuration's theta, as the simulator runs it there
        check = check_controllers(matrix, controllers)
    except ValueError as exc:  # matrix data without theta cannot freeze a schedule
        return f"{method}: no whole-arm check ({exc})"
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
    runs, notes = [], ([own_data_note(job.own_data)] if job.own_data else [])
    for m in methods:
        controllers, why = preview_controllers(job, m, progress, cancel)
        notes += why
        raise_if_cancelled(cancel)
        if progress is not None:
            progress(f"{m}: simulating the drumming task…")
        runs.append(run_drumming(controllers, run_label(m, controllers), cancel))
    return PreviewResult(runs, time.perf_counter() - t0, notes, tuple(sorted(job.requests)))


# --- figures ------------------------------------------------------------------------------

_RUN_COLORS = ("#1f5fa8", "#e07b00", "#2e8b57")
_MARK_FILL = "rgba(255,190,0,0.13)"


def _decimated(t: np.ndarray, y: np.ndarray, points: int | None) -> tuple[np.ndarray, np.ndarray]:
    """``t``, ``y`` (T, n) cut to about ``points`` samples per column: each bucket's minimum and
    maximum (in time order), so the error peaks a strike leaves stay on the page."""
    if points is None or t.size <= points:
        return t, y
    size = int(np.ceil(2 * t.size / points))
    n = t.size // size * size
    tb, yb = t[:n].reshape(-1, size), y[:n].reshape(-1, size, y.shape[1])
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)  # (buckets, n)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    k = np.arange(tb.shape[0])[:, None]
    # one time axis for every column: the bucket's first and last instants, with each column's
    # extremes there (a shift within a bucket is below a pixel)
    t_out = np.column_stack([tb[:, 0], tb[:, -1]]).ravel()
    y_out = np.stack([yb[k, first, np.arange(y.shape[1])], yb[k, second, np.arange(y.shape[1])]], axis=1).reshape(-1, y.shape[1])
    return t_out, y_out


def draw_tracking(runs: Sequence[PreviewRun], marked: Sequence[int] = (), points: int | None = None) -> go.Figure:
    """Tracking error per joint (mrad) for every run, strike windows shaded.

    One subplot per joint, a few ticks each (they must not overlap at ~120 px per joint); the
    joints in ``marked`` (the ones the tab designed) get a tinted background and a label.
    ``points``: samples per trace at most (:func:`_decimated`; None: all).
    """
    n = runs[0].q.shape[1] if runs else 7
    fig = make_subplots(rows=n, cols=1, shared_xaxes=True, vertical_spacing=0.018)
    for i, run in enumerate(runs):
        t, err = _decimated(run.t_s, 1e3 * run.error, points)
        for j in range(n):
            fig.add_trace(
                go.Scatter(x=t, y=err[:, j], mode="lines", line=dict(color=_RUN_COLORS[i % 3], width=1.2),
                           name=literal(run.label), legendgroup=run.label, showlegend=j == 0),
                row=j + 1, col=1,
            )
    # one band per strike window through all rows (not one per row: the page redraws every shape
    # when the cursor moves)
    shapes = [dict(type="rect", xref="x", yref="paper", x0=a, x1=b, y0=0, y1=1, fillcolor="rgba(200,30,30,0.12)",
                   line_width=0, layer="below") for a, b in (runs[0].windows if runs else [])]
    for j in range(n):
        fig.update_yaxes(title_text=f"e{j + 1}", title_font=dict(size=10), tickfont=dict(size=9), nticks=4,
                         zeroline=True, row=j + 1, col=1)
    axis = lambda kind, j: kind + ("" if j == 1 else str(j))  # noqa: E731 - plotly's axis names
    for j in sorted(set(marked)):
        if 1 <= j <= n:
            shapes.append(dict(type="rect", xref=f"{axis('x', j)} domain", yref=f"{axis('y', j)} domain", x0=0, x1=1, y0=0,
                               y1=1, fillcolor=_MARK_FILL, line_width=0, layer="below"))
            fig.add_annotation(text=f"<b>joint {j}: designed in this tab</b>", xref=f"{axis('x', j)} domain",
                               yref=f"{axis('y', j)} domain", x=0.005, y=0.98, xanchor="left", yanchor="top",
                               showarrow=False, font=dict(size=10, color="#8a5a00"))
    fig.update_xaxes(tickfont=dict(size=9))
    fig.update_xaxes(title_text="time [s] (shaded red: strike windows)", row=n, col=1)
    fig.update_layout(template="plotly_white", margin=dict(l=55, r=15, t=40, b=45), uirevision="keep", shapes=shapes,
                      title=dict(text="Joint tracking error e = q - q_ref [mrad]", x=0.01, font=dict(size=13)),
                      legend=dict(orientation="h", y=1.0, yanchor="bottom", x=1.0, xanchor="right"))
    return fig


class TrackingFigure:
    """The page's tracking plot with a time cursor: the traces written to JSON once per run, the
    cursor (a vertical line through every subplot) per replay time.

    viser sends what ``to_json()`` returns; writing the cached traces and a new layout is what a
    cursor move costs, not rebuilding the figure.
    """

    def __init__(self, runs: Sequence[PreviewRun], marked: Sequence[int] = (), t_s: float | None = None) -> None:
        full = json.loads(draw_tracking(runs, marked, PAGE_POINTS_PER_TRACE).to_json())
        self._data_json = json.dumps(full["data"], separators=(",", ":"))
        self._layout = full["layout"]
        self._shapes = list(self._layout.get("shapes", []))
        self.t_s = t_s

    def at(self, t_s: float | None) -> "TrackingFigure":
        """The same figure with the cursor at ``t_s`` (None: no cursor)."""
        other = object.__new__(TrackingFigure)
        other._data_json, other._layout, other._shapes, other.t_s = self._data_json, self._layout, self._shapes, t_s
        return other

    def to_json(self) -> str:
        shapes = self._shapes
        if self.t_s is not None:
            shapes = shapes + [dict(type="line", xref="x", yref="paper", x0=self.t_s, x1=self.t_s, y0=0, y1=1,
                                    line=dict(color="#222", width=1.5))]
        layout = {**self._layout, "shapes": shapes}
        return f'{{"data":{self._data_json},"layout":{json.dumps(layout, separators=(",", ":"))}}}'


def _arm_rms(per_joint_rad: np.ndarray) -> float:
    """The RMS over the arm of per-joint RMS errors (rad): all joints' samples together."""
    return float(np.sqrt(np.mean(np.square(per_joint_rad))))


def comparison_text(runs: Sequence[PreviewRun], marked: Sequence[int] = ()) -> str:
    """Which run tracks better, in words (HTML, escaped): the arm's RMS error outside and inside the
    strike windows of the first run against the second's, and the same on the ``marked`` joints."""
    if len(runs) < 2:
        return ""
    a, b = runs[0], runs[1]
    la, lb = literal(a.label), literal(b.label)

    def versus(x: float, y: float) -> str:
        return f"{1e3 * x:.3g} vs {1e3 * y:.3g} mrad"

    parts = {"outside the strike windows": (_arm_rms(a.rms_free), _arm_rms(b.rms_free)),
             "inside them": (_arm_rms(a.rms_impact), _arm_rms(b.rms_impact))}
    better = {k: (0 if x < y * (1 - EQUAL_FRACTION) else 1 if y < x * (1 - EQUAL_FRACTION) else None)
              for k, (x, y) in parts.items()}
    winners = set(better.values())
    if winners == {None}:
        head = f"<b>{la} and {lb} track about equally well</b>"
    elif len(winners - {None}) == 1:
        w = (winners - {None}).pop()
        head = f"<b>{la if w == 0 else lb} tracks better</b>"
    else:
        head = "<b>Mixed</b>: " + ", ".join(f"{la if w == 0 else lb} is better {k}" for k, w in better.items() if w is not None)
    detail = "; ".join(f"{k}: {versus(x, y)}" for k, (x, y) in parts.items())
    text = f"{head}. Arm RMS error ({la} vs {lb}), {detail}."
    for j in sorted(set(marked)):
        if 1 <= j <= a.rms_free.size:
            text += (f" Joint {j} (designed in this tab): {versus(a.rms_free[j - 1], b.rms_free[j - 1])} outside, "
                     f"{versus(a.rms_impact[j - 1], b.rms_impact[j - 1])} inside.")
    return f"<p id='fjrtune-drum-verdict' style='margin:4px 0;font-size:13px'>{text}</p>"


EMPTY_RMS_HTML = (
    "<div id='fjrtune-rms' style='font-size:12px'><p style='margin:4px 0;color:#555'>No run yet. "
    "After a run: the RMS tracking error of every joint for both runs, which run tracks better, and the "
    "error over time with a cursor that follows the replay.</p></div>"
)


def rms_table_html(runs: Sequence[PreviewRun], marked: Sequence[int] = ()) -> str:
    """RMS tracking error per joint, outside and inside the strike windows, runs side by side; the
    lower value of each column pair in bold, the ``marked`` joints named (before a run: the empty
    state's words)."""
    if not runs:
        return EMPTY_RMS_HTML
    cell = "padding:2px 6px"
    head = f"<th style='{cell}'>joint</th>" + "".join(
        f"<th style='{cell}'>{literal(r.label)} free</th><th style='{cell}'>{literal(r.label)} impact</th>" for r in runs
    )
    free = np.array([r.rms_free for r in runs])  # (runs, joints)
    impact = np.array([r.rms_impact for r in runs])
    rows = []
    for j in range(runs[0].q.shape[1]):
        cells = []
        for i in range(len(runs)):
            for values in (free, impact):
                best = len(runs) > 1 and values[i, j] == values[:, j].min() and values[:, j].max() > values[:, j].min()
                text = f"{1e3 * values[i, j]:.3f}"
                cells.append(f"<td style='{cell};text-align:right'>{f'<b>{text}</b>' if best else text}</td>")
        label = f"{j + 1} (this tab)" if j + 1 in marked else str(j + 1)
        tint = f" style='background:{_MARK_FILL}'" if j + 1 in marked else ""
        rows.append(f"<tr{tint}><td style='{cell}'>{label}</td>{''.join(cells)}</tr>")
    return (
        f"<div id='fjrtune-rms' style='font-size:12px'>{comparison_text(runs, marked)}"
        "<p style='margin:4px 0'>RMS tracking error [mrad] outside (free) and inside (impact) the strike windows "
        "(bold: the lower of the runs)</p><table style='border-collapse:collapse'>"
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
    )


def replay_html(runs: Sequence[PreviewRun], robot: Any, drums: Sequence[Any], title: str = "fjrtune drumming replay",
                marked: Sequence[int] = ()) -> str:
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
    marked : sequence of int
        The joints the tab designed (marked in the plots and the table).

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
    errors = draw_tracking(runs, marked)
    errors.update_layout(height=900)
    footer = (
        f"<div style='padding:0 12px'>{rms_table_html(runs, marked)}"
        f"{errors.to_html(include_plotlyjs=True, full_html=False)}</div>"
    )
    return replay_page(scene_js, legend_html(replay_runs), footer, title)


INTRO_MARKDOWN = (
    "**Drumming preview**: the simulated Panda plays its drumming task twice, with this tab's controllers "
    "(the joints designed here; the others at the method's coupled-aware defaults) and with a baseline's. "
    "It shows each joint's tracking error, an RMS table and which run tracks better, and replays the runs on the "
    "3D arm (Play, or drag t; the HTML download has both runs in 3D). A run takes a minute or more; the tab stays "
    "usable meanwhile."
)


class PreviewControls:
    """The drumming preview of one client session: its worker now, its tab (:meth:`build_tab`)
    when the plot panel is built."""

    def __init__(self, session: "ClientSession") -> None:
        self.session = session
        self.result: PreviewResult | None = None
        self._playing = threading.Event()
        self.paused = threading.Event()  # set while the player steps no frame (Play off)
        self._stop = threading.Event()
        self._loading = False
        self._figure: TrackingFigure | None = None
        self._cursor_sent_s = 0.0  # wall time of the last cursor sent to the page
        self._cursor_lock = threading.Lock()
        ui = session.ui  # the worker computes; what it delivers is drawn on viser's side
        self.worker: LatestWorker[PreviewJob, PreviewResult] = LatestWorker(
            self._compute, ui.deliver(self._done), ui.deliver(self._failed), ui.deliver(self._busy),
            name=f"fjrtune-preview-{session.client.client_id}",
        )
        self._player = threading.Thread(target=self._play_loop, daemon=True, name=f"fjrtune-player-{session.client.client_id}")

    def build_tab(self) -> None:
        """The Drumming tab: what it does and the Run button first, the replay controls disabled
        until a run exists, then the results (an empty state before a run)."""
        gui = self.session.gui
        self.intro = gui.add_markdown(INTRO_MARKDOWN)
        self.data_note = gui.add_markdown("", visible=False)
        self.run_btn = gui.add_button("Run drumming preview", icon=viser.Icon.PLAYER_PLAY)
        self.baseline = gui.add_dropdown("baseline", list(BASELINES), initial_value=BASELINES[0])
        self.status = gui.add_markdown("Not run yet.")
        with gui.add_folder("Replay"):
            self.show = gui.add_dropdown("replay", ["design"], initial_value="design", disabled=True)
            self.play_btn = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.pause_btn = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True)
            self.time = gui.add_slider("t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True)
            self.dl_btn = gui.add_button("Download HTML replay", icon=viser.Icon.DOWNLOAD, disabled=True,
                                         hint="a standalone page: both runs in 3D and these plots")
        self.rms = gui.add_html(rms_table_html([]))
        self.fig = gui.add_plotly(go.Figure(), aspect=TRACKING_ASPECT, visible=False)  # no empty axes before a run
        self.run_btn.on_click(self._on_run)
        self.play_btn.on_click(lambda _: self._playing.set())
        self.pause_btn.on_click(lambda _: self._playing.clear())
        self.time.on_update(self._on_time)
        self.show.on_update(self._on_time)
        self.dl_btn.on_click(self._on_download)
        self.show_data_note()
        self._player.start()

    @property
    def replay_controls(self) -> tuple:
        """The controls that need a run: disabled until one exists."""
        return (self.show, self.play_btn, self.pause_btn, self.time, self.dl_btn)

    def close(self) -> None:
        self._stop.set()
        self.worker.stop(timeout=0.1)

    def show_data_note(self) -> None:
        """Say plainly, above the Run button, when the tab's joint runs on the user's own data: the
        simulator is the bundled Panda with that controller (called for every design drawn)."""
        state = self.session.state
        note = own_data_note([] if is_bundled(state.frf) else [state.joint])
        self.data_note.content = f"**Your data:** {literal(note)}" if note else ""
        self.data_note.visible = bool(note)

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
            own = tuple(j for j in requests if not is_bundled(s.state.datasets[j]))
            self.worker.submit(PreviewJob(requests, baseline, s.state.settings[s.state.joint].method, own))
        except Exception as exc:  # noqa: BLE001
            self.session.notify_error("Drumming preview", exc)

    def _compute(self, job: PreviewJob, cancel: threading.Event) -> PreviewResult:
        result = run_preview(job, progress=lambda text: self.session.ui.call(setattr, self.status, "content", literal(text)),
                             cancel=cancel)
        result.page_figure = TrackingFigure(result.runs, result.tab_joints, 0.0)  # rendered here, not on the UI loop
        return result

    def _busy(self, busy: bool) -> None:
        if self._stop.is_set():  # the tab closed: nothing to show it on
            return
        self.run_btn.disabled = busy
        if busy:
            self.status.content = "Running…"

    def _done(self, job: PreviewJob, result: PreviewResult) -> None:
        runs = result.runs
        self._playing.clear()
        with self.session.client.atomic():
            self.rms.content = rms_table_html(runs, result.tab_joints)
            self._figure = result.page_figure or TrackingFigure(runs, result.tab_joints, 0.0)
            self.fig.figure = self._figure
            # its own height: ~120 px per joint at the panel's width or more (a panel widened
            # over the empty 3D view scales the other figures' aspect to keep their height, which
            # left the seven rows ~60 px each)
            self.fig.aspect = TRACKING_ASPECT
            self.fig.visible = True
            self._loading = True
            try:
                self.show.options = [r.label for r in runs]
                self.show.value = runs[0].label
                self.time.max = float(runs[0].t_s[-1])
                self.time.value = 0.0
            finally:
                self._loading = False
            for handle in self.replay_controls:
                handle.disabled = False
            notes = "".join(f"\n- {literal(n)}" for n in result.notes)
            labels = literal(", ".join(r.label for r in runs))
            self.status.content = f"Done in {result.seconds:.1f} s: {labels}. Press Play or drag t.{notes}"
        # Published only after the page has it queued: whoever sees the result (tests, the
        # timeline) finds the table and plots on the page.
        self.result = result
        self._show_current()

    def _failed(self, job: PreviewJob, exc: BaseException) -> None:
        self.status.content = "**Failed**; see the notification." + (" The last run stays below." if self.result else "")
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
            self._show_current(force=not self._playing.is_set())

    def _show_current(self, force: bool = True) -> None:
        """The arm at the replay time, and the plot's cursor (at most every CURSOR_INTERVAL_S
        while playing; at once when ``force``)."""
        run = self._run()
        if run is None:
            return
        t = float(self.time.value)
        scene = self.session.scene
        if scene is not None:
            scene.show(run.pose_at(t))
        self._draw_cursor(t, force)

    def _draw_cursor(self, t_s: float, force: bool) -> None:
        with self._cursor_lock:
            now = time.monotonic()
            if self._figure is None or (not force and now - self._cursor_sent_s < CURSOR_INTERVAL_S):
                return
            self._figure = self._figure.at(t_s)
            self._cursor_sent_s = now
            self.fig.figure = self._figure

    def _play_loop(self) -> None:
        was_playing = False
        while not self._stop.is_set():
            if not self._playing.is_set():
                if was_playing:  # the cursor where the replay stopped, before "paused" says so
                    was_playing = False
                    try:
                        self._show_current(force=True)
                    except Exception:  # noqa: BLE001 - the tab closed
                        return
                self.paused.set()  # from here on t stays put until Play
                self._playing.wait(0.2)
                continue
            self.paused.clear()
            if not was_playing:  # the first cursor move one interval after Play, not with the first frame
                with self._cursor_lock:
                    self._cursor_sent_s = time.monotonic()
            was_playing = True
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
            page = replay_html(self.result.runs, robot, drums, marked=self.result.tab_joints)
            self.session.client.send_file_download("fjrtune_drumming_replay.html", page.encode("utf-8"), save_immediately=True)
        except Exception as exc:  # noqa: BLE001
            self.session.notify_error("HTML replay", exc)
