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
