"""Drumming: strike detection on a scripted fall, the plan, the task run, gains input errors."""

import json

import numpy as np
import pytest

from fjrtune.app import robot_commands
from fjrtune.robot.controllers import load_controllers
from fjrtune.robot.drives import DriveBank, JointDrive, pd_controller, pd_gains
from fjrtune.robot.drumming import BEAT_S, DRUMMING_FORMAT, plan_drumming
from fjrtune.robot.drums import Drum, load_drums
from fjrtune.robot.model import build_arm, mass_matrix, tip_position
from fjrtune.robot.params import load_params
from fjrtune.robot.replay import replay_html
from fjrtune.robot._simulator import Simulator, equilibrium_state
from fjrtune.robot._trajectory import NOMINAL_POSE_RAD
from fjrtune.solver.gains import Gains, write_gains


@pytest.fixture(scope="module")
def setup():
    p = load_params()
    return build_arm(p), p


def test_strike_detection_on_scripted_fall(setup):
    """The arm, motors held by a soft loop, falls onto a drum placed 2 cm under the stick tip."""
    arm, p = setup
    quiet = p.with_values(torque_noise_nm=np.zeros(7))
    data = arm.model.createData()
    q0 = NOMINAL_POSE_RAD
    tip0 = tip_position(arm, data, q0)
    drum = Drum("T", tip0 - [0.0, 0.0, 0.02], [0.0, 0.0, 1.0], 0.1, 2e4, 15.0)
    m = mass_matrix(arm, data, q0).diagonal() + p.motor_inertia_kgm2
    bank = DriveBank.from_drives([JointDrive(pd_controller(*pd_gains(m[j], 2.0), 0.001), "motor") for j in range(7)])
    n = 600
    x0 = equilibrium_state(arm, quiet, q0)
    ref = np.zeros((n, 14))
    ref[:, 7:] = x0[7:14]
    # switch gravity compensation off: the arm sags onto the drum, held only by the soft PD loops
    res = Simulator(arm, quiet, drums=[drum], gravity_compensation=False).run(x0, bank, ref, np.zeros((n, 7)))
    assert len(res.contacts) >= 1
    c = res.contacts[0]
    height = res.tip_m[:, 2] - drum.centre_m[2]
    k_cross = int(np.argmax(height < 0))
    assert abs(c.start_s - k_cross * 0.001) <= 0.001                       # onset when the tip crosses the head
    v_fd = -(res.tip_m[k_cross - 1, 2] - res.tip_m[k_cross - 3, 2]) / 0.002
    assert c.impact_velocity_m_s == pytest.approx(v_fd, rel=0.15)          # speed just before the contact
    depth = -height.min()
    assert c.peak_force_n >= 0.95 * drum.stiffness_n_per_m * depth          # at max depth the damper force is ~0
    np.testing.assert_allclose(c.point_m, res.tip_m[k_cross], atol=2e-3)   # where the tip was then


def test_plan_strikes_at_120_bpm(setup):
    arm, p = setup
    drums = load_drums()
    slow = plan_drumming(arm, drums, 1.0)
    fast = plan_drumming(arm, drums, 0.4)
    assert slow.duration_s == pytest.approx(8.0) and fast.duration_s == pytest.approx(8.0 - 3 * 0.6)
    times = [s.time_s for s in slow.strikes]
    assert [s.drum for s in slow.strikes] == [0, 0, 1, 1, 2, 2, 3, 3]
    np.testing.assert_allclose(np.diff(times)[::2], BEAT_S)
    data = arm.model.createData()
    for s in slow.strikes:  # the reference tip is on the head at the planned time
        k = int(round(s.time_s / 0.001))
        d = drums[s.drum]
        assert abs(d.height(tip_position(arm, data, slow.q[k]))) < 2e-3


def pd_set(p):
    """A gentle link-angle PD per joint (1.5 Hz on a nominal inertia): stable on this arm."""
    j = np.array([1.5, 2.5, 1.3, 1.0, 0.05, 0.07, 0.007]) + p.motor_inertia_kgm2
    return {k + 1: pd_controller(*pd_gains(j[k], 1.5), 0.001, filter_hz=20.0) for k in range(7)}


def test_drumming_run_and_json(setup, tmp_path, capsys):
    arm, p = setup
    for joint, c in pd_set(p).items():
        write_gains(tmp_path / f"joint{joint}.json", Gains(controller=c, discrete=c, discrete_method="direct",
                                                            method="heuristic", frf={"joint": str(joint)}))
    out = tmp_path / "run.json"
    html = tmp_path / "replay.html"
    assert robot_commands.run(["simulate", "--gains", str(tmp_path), "--transition", "0.4",
                               "--json", str(out), "--html", str(html)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == DRUMMING_FORMAT and doc["realtime_factor"] > 0
    assert [j["joint"] for j in doc["joints"]] == list(range(1, 8))
    assert set(doc["joints"][0]) == {"joint", "rms_no_impact_rad", "rms_impact_rad", "max_abs_error_rad"}
    assert len(doc["strikes"]) == 8
    assert set(doc["strikes"][0]) == {"drum", "time_s", "planned_time_s", "impact_velocity_m_s", "peak_force_n", "position_error_m"}
    hits = [s for s in doc["strikes"] if s["time_s"] is not None]
    # a slow PD strikes late on the far moves, but most strikes land within 20 ms of the plan
    assert len(hits) >= 6 and sum(abs(s["time_s"] - s["planned_time_s"]) < 0.02 for s in hits) >= 6
    text = html.read_text()
    assert "MeshCat.Viewer" in text and "data:application/octet-binary;base64" in text and len(text) < 5_000_000
    assert "real-time factor" in capsys.readouterr().out


def test_bad_gains_give_clear_errors(tmp_path, capsys):
    (tmp_path / "joint1.json").write_text("{\"format\": \"fjrtune.gains/1\"")
    assert robot_commands.run(["simulate", "--gains", str(tmp_path / "joint1.json")]) == 2
    err = capsys.readouterr().err
    assert "joint1.json', line 1: invalid JSON" in err and "Traceback" not in err
    p = load_params()
    c = pd_set(p)[1]
    g = Gains(controller=c, discrete=c, discrete_method="direct", frf={})
    write_gains(tmp_path / "joint1.json", g)
    write_gains(tmp_path / "other.json", Gains(controller=c, discrete=c, frf={"joint": "1"}))
    with pytest.raises(ValueError, match="joint 1 given twice"):
        load_controllers(tmp_path)
    write_gains(tmp_path / "other.json", Gains(controller=c, discrete=c, frf={}))
    with pytest.raises(ValueError, match="frf.joint is missing"):
        load_controllers(tmp_path)
    slow = c.__class__(c.num, c.den, 0.002)
    write_gains(tmp_path / "other.json", Gains(controller=slow, discrete=slow, frf={"joint": "2"}))
    with pytest.raises(ValueError, match="ts=0.002 s, the drives at 0.001 s"):
        load_controllers(tmp_path)
    assert robot_commands.run(["simulate", "--gains", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_replay_without_server(setup):
    arm, _ = setup
    drums = load_drums()
    t = np.arange(100) * 0.001
    q = np.tile(NOMINAL_POSE_RAD, (100, 1))
    html = replay_html(arm, drums, t, q)
    assert html.startswith("<!DOCTYPE html>") and html.count("fetch(") > 5


def test_a_set_cancel_token_stops_the_drumming_simulation():
    # The dashboard's preview passes the tab's cancel token down to the simulator: a closed tab
    # must not leave an 8 s simulation running. A token already set stops it at its first check.
    import threading

    from fjrtune.robot import drumming
    from fjrtune.solver.cancel import Cancelled

    params = load_params()
    hold = {j: pd_controller(*pd_gains(1.0, 5.0), params.ts_s) for j in range(1, 8)}
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        drumming.run(hold, cancel=cancel)
