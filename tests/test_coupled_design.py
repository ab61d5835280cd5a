"""The arm's default designs, every method, with all seven loops closed together.

Outcomes, not code paths: the worst closed-loop pole radius of the linearized arm
(robot._linearize.closed_loop_poles, drive delay included) over the poses of the fast drumming task
must stay <= 0.998 at 1 kHz (every mode decays at >= 2 1/s); the data-based check (generalized
Nyquist on the bundled FRF matrix) must agree with the linearization on a stable and on a
destabilized set. The designs are made once per test process (robot.controllers caches them).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from fjrtune.app import cli
from fjrtune.robot.controllers import METHODS, design_arm
from fjrtune.robot.coupled_design import MIN_DECAY_1_S, task_pole_radii
from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.controller import Controller
from fjrtune.solver.gains import gains_set_to_dict

MAX_RADIUS = 0.998  # exp(-MIN_DECAY_1_S * 1 ms) = 0.998002: modes decay at >= 2 1/s


@pytest.fixture(scope="module", params=METHODS)
def arm(request):
    return design_arm(request.param)


def test_default_designs_keep_every_task_pose_stable_and_damped(arm):
    t, radius = task_pole_radii(arm.controllers, transition_s=0.4, step_s=0.05)
    assert MAX_RADIUS <= np.exp(-MIN_DECAY_1_S * 0.001)
    assert radius.max() <= MAX_RADIUS, (
        f"{arm.method}: pole radius {radius.max():.5f} at t = {t[np.argmax(radius)]:.2f} s of the task")


def test_default_designs_pass_the_data_check(arm):
    assert arm.converged, arm.notes
    assert arm.check.stable
    for c in arm.check.configs:
        assert c.stability.unstable_poles == 0 and c.stability.resolved
        assert all(a.stable for a in c.loops)
        if c.mode is not None:  # what the data show agrees with the task's linearization: >= 2 1/s
            assert c.mode.decay_1_s >= MIN_DECAY_1_S


def _gains_set(path, arm, scale_joint: int | None = None, factor: float = 1.0):
    joints = {}
    for j, d in arm.designs.items():
        g = d.gains()
        if j == scale_joint:
            c = g.discrete
            g = type(g)(**{**g.__dict__, "discrete": Controller(c.num * factor, c.den, c.ts_s)})
        joints[j] = g
    path.write_text(json.dumps(gains_set_to_dict(joints)), encoding="utf-8")
    return {j: g.discrete for j, g in joints.items()}


def test_check_command_agrees_with_the_linearization(tmp_path, capsys):
    arm = design_arm("heuristic")
    good = tmp_path / "set.json"
    _gains_set(good, arm)
    out = tmp_path / "checked.json"
    assert cli.main(["check", str(good), "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "fjrtune.gains-set/1" and doc["coupled"]["stable"] is True
    assert len(doc["coupled"]["configs"]) == 8 and set(doc["coupled"]["configs"][0]["loops"]) == {str(j) for j in range(1, N_JOINTS + 1)}
    assert "stable on every configuration" in capsys.readouterr().out
    # joint 3's gain x4: the data and the linearization both see the arm go unstable
    bad = tmp_path / "bad.json"
    controllers = _gains_set(bad, arm, scale_joint=3, factor=4.0)
    assert cli.main(["check", str(bad)]) == 3
    assert "NOT stable" in capsys.readouterr().out
    assert task_pole_radii(controllers, step_s=0.5)[1].max() > 1.0
