"""The drumming preview's downloadable page: the robot package's meshcat replay of both runs."""

import base64
import re
import threading

import numpy as np
import pytest
import umsgpack

from fjrtune.app.preview import PreviewJob, PreviewRun, replay_html, run_preview
from fjrtune.app.datasets import load_datasets
from fjrtune.app.state import SessionState
from fjrtune.solver.cancel import Cancelled
from fjrtune.app.scene import load_drums, load_panda
from fjrtune.robot.model import STICK_GEOMETRY
from fjrtune.robot._trajectory import NOMINAL_POSE_RAD


# meshcat's static page replays each command as msgpack, base64 in a fetch() data URL
COMMAND = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"')


def page_commands(text: str) -> list[dict]:
    """The meshcat commands a static page replays."""
    return [umsgpack.unpackb(base64.b64decode(m)) for m in COMMAND.findall(text)]


def make_run(label: str, t: np.ndarray, amplitude: float) -> PreviewRun:
    q_ref = np.tile(NOMINAL_POSE_RAD, (t.size, 1))
    q = q_ref + amplitude * np.sin(2 * np.pi * 3 * t)[:, None]
    rms = np.full(7, amplitude / np.sqrt(2))
    return PreviewRun(label, t, q, q_ref, [(0.2, 0.3)], rms, 2 * rms)


@pytest.fixture(scope="module")
def runs():
    t = np.arange(1000) * 0.001  # 1 s at the drive rate, 25 replay frames
    return [make_run("fjrtune", t, 0.002), make_run("heuristic", t, 0.02)]


def test_page_replays_both_runs_with_meshes(runs):
    robot = load_panda()
    text = replay_html(runs, robot, load_drums())
    assert text.startswith("<!DOCTYPE html>") and "<title>fjrtune drumming replay</title>" in text
    # legend, RMS table and the tracking figure name the runs in plain text
    assert "fjrtune (left)" in text and "heuristic (1.6 m to the right)" in text
    assert "id='fjrtune-rms'" in text and "heuristic impact" in text and "Joint tracking error" in text
    cmds = page_commands(text)
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    (anim,) = [c for c in cmds if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    for run in runs:
        for g in robot.arm.collision_model.geometryObjects:
            path = f"/meshcat/{run.label}/panda/{g.name}"
            assert path in objects and path in clips
            assert clips[path]["fps"] == 25
            assert len(clips[path]["tracks"][0]["keys"]) == 25
    # the runs move differently: their drumsticks part at mid-swing
    a, b = (clips[f"/meshcat/{r.label}/panda/{STICK_GEOMETRY}"]["tracks"][0]["keys"][2]["value"] for r in runs)
    assert np.linalg.norm(np.subtract(a, b)) > 1e-3


def test_page_needs_runs_on_one_time_base(runs):
    robot, drums = load_panda(), load_drums()
    with pytest.raises(ValueError, match="no drumming run"):
        replay_html([], robot, drums)
    other = make_run("model", runs[0].t_s + 0.5, 0.01)
    with pytest.raises(ValueError, match="'fjrtune' and 'model' have different sample times"):
        replay_html([runs[0], other], robot, drums)


def test_a_withdrawn_preview_stops_before_it_simulates():
    state = SessionState(load_datasets())
    job = PreviewJob({j: state.request(j) for j in state.joints}, "heuristic")
    cancel = threading.Event()
    cancel.set()  # the tab closed, or a newer Run replaced this one
    steps: list[str] = []
    with pytest.raises(Cancelled):
        run_preview(job, progress=steps.append, cancel=cancel)
    assert not any("simulating" in s for s in steps)


# --- the Drumming tab's figures and words (issue 20, item 6) -----------------------------------

from fjrtune.app.preview import (  # noqa: E402
    EMPTY_RMS_HTML, PAGE_POINTS_PER_TRACE, TrackingFigure, comparison_text, draw_tracking, own_data_note, rms_table_html,
)
import json  # noqa: E402


def long_runs(samples: int = 6000):
    """Two runs of the drumming task's length at the drive rate; the first tracks ten times better."""
    t = np.arange(samples) * 0.001
    return [make_run("fjrtune", t, 0.002), make_run("heuristic", t, 0.02)]


def test_before_a_run_the_table_says_what_comes_instead_of_an_empty_table():
    html_text = rms_table_html([])
    assert html_text == EMPTY_RMS_HTML and "No run yet" in html_text and "<table" not in html_text


def test_the_better_run_is_said_and_its_values_are_bold(runs):
    text = comparison_text(runs, marked=(3,))
    assert "<b>fjrtune tracks better</b>" in text
    # arm RMS 0.002 / sqrt(2) rad = 1.41 mrad against 14.1 mrad (make_run's amplitudes)
    assert "outside the strike windows: 1.41 vs 14.1 mrad" in text and "inside them: 2.83 vs 28.3 mrad" in text
    assert "Joint 3 (designed in this tab): 1.41 vs 14.1 mrad outside" in text
    table = rms_table_html(runs, marked=(3,))
    assert table.count("<b>1.414</b>") == 7 and "<b>14.142</b>" not in table  # the lower of each pair
    assert "<td style='padding:2px 6px'>3 (this tab)</td>" in table


def test_a_mixed_result_says_which_run_is_better_where(runs):
    a, b = runs
    mixed = PreviewRun(b.label, b.t_s, b.q, b.q_ref, b.windows, b.rms_free, a.rms_impact / 10)
    text = comparison_text([a, mixed])
    assert "<b>Mixed</b>: fjrtune is better outside the strike windows, heuristic is better inside them" in text
    same = comparison_text([a, PreviewRun("model", a.t_s, a.q, a.q_ref, a.windows, a.rms_free * 1.01, a.rms_impact)])
    assert "track about equally well" in same
    assert comparison_text([a]) == ""  # one run: nothing to compare


def test_tracking_plot_gives_each_joint_its_own_readable_row_and_marks_the_tab_s_joint():
    fig = draw_tracking(long_runs(), marked=(3,))
    domains = [fig.layout[f"yaxis{'' if j == 1 else j}"].domain for j in range(1, 8)]
    heights = [hi - lo for lo, hi in domains]
    assert min(heights) == pytest.approx(max(heights)) and min(heights) > 0.12  # 7 equal rows
    assert all(fig.layout[f"yaxis{'' if j == 1 else j}"].nticks == 4 for j in range(1, 8))  # a few ticks, no overlap
    (label,) = [a for a in fig.layout.annotations if "designed in this tab" in a.text]
    assert label.text == "<b>joint 3: designed in this tab</b>" and label.yref == "y3 domain"
    tinted = [s for s in fig.layout.shapes if s.fillcolor == "rgba(255,190,0,0.13)"]
    assert [s.yref for s in tinted] == ["y3 domain"]


def test_page_figure_keeps_the_peaks_in_fewer_points_and_moves_only_its_cursor():
    runs = long_runs()
    figure = TrackingFigure(runs, marked=(2,), t_s=0.0)
    data = json.loads(figure.to_json())
    assert len(data["data"]) == 14
    full = draw_tracking(runs)
    for shown, every in zip(data["data"], full.data):
        y = np.asarray(every.y)
        page_y = _decoded(shown["y"])
        assert page_y.size <= PAGE_POINTS_PER_TRACE + 2
        # min/max decimation: the peaks are the full run's (to the last bucket's remainder)
        np.testing.assert_allclose([page_y.max(), page_y.min()], [y.max(), y.min()], rtol=1e-3)
    moved = json.loads(figure.at(1.25).to_json())
    assert moved["data"] == data["data"]
    (cursor,) = [s for s in moved["layout"]["shapes"] if s["type"] == "line"]
    assert cursor["x0"] == cursor["x1"] == 1.25 and cursor["yref"] == "paper"
    assert not [s for s in json.loads(figure.at(None).to_json())["layout"]["shapes"] if s["type"] == "line"]


def _decoded(values) -> np.ndarray:
    """A plotly JSON array: a plain list or a base64 typed array."""
    if isinstance(values, dict):
        return np.frombuffer(base64.b64decode(values["bdata"]), dtype=values["dtype"])
    return np.asarray(values, dtype=float)


def test_own_data_is_said_to_run_on_the_simulated_panda():
    assert own_data_note([]) == ""
    assert own_data_note([3]) == ("The data of joint 3 is your own, not the bundled Panda's: the preview runs the "
                                  "simulated Panda with this controller on joint 3 (the Panda's other joints as in "
                                  "the notes), not your robot.")
    assert "joints 2, 5 are your own" in own_data_note([5, 2])


# --- issue 21: a scheduled tab's joint runs its drive's schedule in the preview -------------------

from dataclasses import replace  # noqa: E402

from fjrtune.app.design_service import DesignRequest, design_one, run_design, zero_floor_hz  # noqa: E402
from fjrtune.app.preview import preview_controllers, run_drumming, run_label  # noqa: E402

SCHEDULED = 1  # the bundled joint 1: the quickest to schedule (3-4 s), its theta M11 spans 35x


@pytest.fixture(scope="module")
def tabs():
    """Two tabs holding joint 1 designed by fjrtune on its own FRF: one fixed, one on an affine schedule."""
    data = load_datasets()
    out = []
    for schedule in ("off", "affine"):
        state = SessionState({SCHEDULED: data[SCHEDULED]}, joint=SCHEDULED)
        settings = replace(state.settings[SCHEDULED], method="fjrtune", closed=False, schedule=schedule)
        assert state.accept(run_design(state.update_settings(settings)))
        out.append(state)
    assert out[1].outcomes[SCHEDULED].schedule is not None, out[1].outcomes[SCHEDULED].scheduled.result.diagnosis
    return out


def job_of(state) -> PreviewJob:
    """The job the Run button makes of the tab (PreviewControls._on_run: as measured, compare off)."""
    r = state.request(SCHEDULED)
    return PreviewJob({SCHEDULED: DesignRequest(SCHEDULED, r.frf, replace(r.settings, compare=False))}, "heuristic", "fjrtune")


def test_a_scheduled_tab_s_joint_runs_its_drive_schedule_and_the_run_says_scheduled(tabs):
    from fjrtune.app.coupled import default_controllers
    from fjrtune.robot import drumming
    from fjrtune.solver.controller import Controller

    state = tabs[1]
    outcome = state.outcomes[SCHEDULED]
    job = job_of(state)
    controllers, notes = preview_controllers(job, "fjrtune")
    # the drive's schedule (in z at 1 kHz), the very one the tab shows and exports, not its fixed design
    assert controllers[SCHEDULED] is outcome.scheduled.discrete and controllers[SCHEDULED].ts_s == 0.001
    defaults = default_controllers("fjrtune")
    assert all(controllers[j] is defaults[j] for j in range(2, 8))
    assert ("fjrtune: joint 1 runs its drive's affine schedule (theta from the pose each sample, clamped to its verified "
            "range)") in notes
    assert notes[-1].startswith("fjrtune: whole arm on matrix.csv ")  # checked with the schedule frozen per configuration
    assert run_label("fjrtune", controllers) == "fjrtune scheduled"
    # the baseline designs joint 1 fixed with its own method: no schedule there
    baseline, _ = preview_controllers(job, "heuristic")
    assert type(baseline[SCHEDULED]) is Controller and run_label("heuristic", baseline) == "heuristic"
    result = run_preview(job)
    assert [r.label for r in result.runs] == ["fjrtune scheduled", "heuristic"]
    # the simulator's scheduled drive (theta from the pose at 1 kHz), bit for bit
    ref = drumming.run(controllers, method="fjrtune scheduled")
    np.testing.assert_array_equal(result.runs[0].q, np.asarray(ref.q, dtype=float))
    legend = [t.name for t in draw_tracking(result.runs).data if t.showlegend]
    assert legend == ["fjrtune scheduled", "heuristic"]
    assert "fjrtune scheduled free" in rms_table_html(result.runs)
    # the schedule moves the run: joint 1 tracks otherwise than with the fixed design
    fixed = run_drumming({**controllers, SCHEDULED: outcome.design.discrete}, "fjrtune")
    assert not np.array_equal(fixed.q[:, 0], result.runs[0].q[:, 0])


def test_a_fixed_tab_s_preview_and_its_figures_are_as_before(tabs):
    from fjrtune.app.coupled import default_controllers

    state = tabs[0]
    job = job_of(state)
    result = run_preview(job)
    # what preview_controllers gave before the schedule was run: design_one's drive controller on
    # joint 1 (the tab's own design, from the cache), each method's defaults on the others
    req = job.requests[SCHEDULED]
    refs = []
    for m in ("fjrtune", "heuristic"):
        d = design_one(req.frf, req.settings, m, min_zero_hz=zero_floor_hz(req.frf, req.settings))
        refs.append(run_drumming({**default_controllers(m), SCHEDULED: d.discrete}, m))
    assert state.outcomes[SCHEDULED].design.discrete is design_one(req.frf, req.settings, "fjrtune",
                                                                   min_zero_hz=zero_floor_hz(req.frf, req.settings)).discrete
    assert [r.label for r in result.runs] == ["fjrtune", "heuristic"]
    for got, ref in zip(result.runs, refs):
        np.testing.assert_array_equal(got.q, ref.q)
    assert draw_tracking(result.runs, (SCHEDULED,)).to_json() == draw_tracking(refs, (SCHEDULED,)).to_json()
    assert rms_table_html(result.runs, (SCHEDULED,)) == rms_table_html(refs, (SCHEDULED,))
