"""The simulated drives with gain-scheduled joints (issue 21, item 4).

A scheduled joint runs its controller frozen at theta = M(q_meas)[j, j] every sample, in direct
form I (robot.drives.ScheduledDrives). The references here are independent of that code: the
fixed drive's direct-form-II-transposed bank, scipy.signal.lfilter of the frozen controller, and
a plain per-sample loop over ScheduledController.at.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from fjrtune.robot.drives import DriveBank, JointDrive, pd_controller, pd_gains
from fjrtune.robot.drumming import plan_drumming, run_drumming
from fjrtune.robot.drums import load_drums
from fjrtune.robot.model import build_arm, mass_matrix
from fjrtune.robot.params import N_JOINTS, load_params
from fjrtune.solver.controller import Controller
from fjrtune.solver.scheduled import ScheduledController

TS_S = 0.001


@pytest.fixture(scope="module")
def setup():
    p = load_params()
    arm = build_arm(p)
    plan = plan_drumming(arm, load_drums(), 0.4, p.ts_s)
    # the drumming benchmark's 1.5 Hz link PDs (benchmarks/bench_robot.py): cheap and stable on the arm
    inertia = np.array([1.5, 2.5, 1.3, 1.0, 0.05, 0.07, 0.007]) + p.motor_inertia_kgm2
    pds = {k + 1: pd_controller(*pd_gains(inertia[k], 1.5), TS_S, filter_hz=20.0) for k in range(N_JOINTS)}
    return p, arm, plan, pds


def schedule_of(c: Controller, theta_range: tuple[float, float], gain_slope: float = 0.3,
                pole_slope: float = 0.02) -> ScheduledController:
    """An affine schedule around the fixed ``c``: the gain x (1 + gain_slope x), the filter pole
    moved by pole_slope x (x in [-1, 1] over ``theta_range``: the pole stays inside the unit circle)."""
    lo, hi = theta_range
    den1 = np.zeros_like(c.den)
    den1[1:] = pole_slope
    return ScheduledController((c.num, gain_slope * c.num), (c.den, den1), 0.5 * (lo + hi), 0.5 * (hi - lo),
                               theta_range, TS_S)


def first(plan, n: int):
    """The plan's first ``n`` samples, with the strikes planned in them."""
    return dataclasses.replace(plan, t_s=plan.t_s[:n], q=plan.q[:n], qd=plan.qd[:n], qdd=plan.qdd[:n],
                               strikes=tuple(s for s in plan.strikes if s.time_s < n * TS_S - 0.1))


def test_constant_schedule_gives_the_fixed_drive_trajectory(setup):
    """Joints 1, 3 and 5 scheduled with zero terms above x^0: the fixed controllers in direct form I.
    DF-I and the fixed bank's DF-II transposed are the same recursion up to rounding; the arm
    amplifies any difference about tenfold a second (the strikes, and Coulomb friction's steep
    tanh at rest), so that an encoder reading first differs after about 5 s: the comparison is
    over the first 3 s (the first drum's two strikes and the move to the second)."""
    p, arm, plan, pds = setup
    short = first(plan, 3000)
    fixed = run_drumming(pds, plan=short, params=p)
    sched = dict(pds)
    for j in (1, 3, 5):
        c = pds[j]
        sched[j] = ScheduledController((c.num, np.zeros_like(c.num)), (c.den, np.zeros_like(c.den)), 1.0, 1.0,
                                       (0.0, 5.0), TS_S)
    run = run_drumming(sched, plan=short, params=p)
    assert len(fixed.sim.contacts) >= 2
    np.testing.assert_array_equal(run.sim.q_meas, fixed.sim.q_meas)
    np.testing.assert_allclose(run.sim.q, fixed.sim.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.sim.tau_cmd, fixed.sim.tau_cmd, rtol=0, atol=1e-10)
    assert [c.start_s for c in run.sim.contacts] == [c.start_s for c in fixed.sim.contacts]


def test_held_theta_gives_lfilter_of_the_frozen_controller(setup):
    """Joint 7's M(q)[7, 7] is the same at every pose (the hand's inertia about its own axis: the
    bundled FRFs' theta column holds one value), so its scheduling value is held still while the
    arm drums; its command must be lfilter of the schedule frozen there, on the logged error."""
    p, arm, plan, pds = setup
    theta7 = float(mass_matrix(arm, arm.model.createData(), plan.q[0])[6, 6])
    sched = schedule_of(pds[7], (0.5 * theta7, 1.2 * theta7))  # x = 0.43: not the centre
    run = run_drumming(dict(pds) | {7: sched}, plan=plan, params=p, feedforward=False)
    data = arm.model.createData()
    thetas = [mass_matrix(arm, data, q)[6, 6] for q in run.sim.q_meas[::500]]
    assert np.ptp(thetas) < 1e-15 * theta7  # held still indeed
    frozen = sched.at(theta7)
    e = plan.q[:, 6] - run.sim.q_meas[:, 6]
    expected = scipy.signal.lfilter(frozen.num, frozen.den, e)
    np.testing.assert_allclose(run.sim.tau_cmd[:, 6], expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    # and the schedule does move the controller: frozen at the range's end the command differs
    other = sched.at(1.2 * theta7)
    assert np.abs(scipy.signal.lfilter(other.num, other.den, e) - expected).max() > 1e-3 * np.abs(expected).max()


def test_moving_theta_follows_the_measured_pose(setup):
    """Joint 1 scheduled over part of its inertia range while the arm drums: each sample's
    command is the direct form I with the coefficients of ScheduledController.at(theta_k),
    theta_k = M(q_meas,k)[1, 1] clamped to the range, computed here sample by sample."""
    p, arm, plan, pds = setup
    n = 3000  # the first drum's strikes and the move to the second
    data = arm.model.createData()
    theta_plan = np.array([mass_matrix(arm, data, q)[0, 0] for q in plan.q[:n:10]])
    lo, hi = np.quantile(theta_plan, [0.2, 0.8])  # clamped on part of the run, moving on the rest
    sched = schedule_of(pds[1], (float(lo), float(hi)))
    short = first(plan, n)
    run = run_drumming(dict(pds) | {1: sched}, plan=short, params=p, feedforward=False)
    theta = np.array([mass_matrix(arm, data, q)[0, 0] for q in run.sim.q_meas])
    assert (theta < lo).any() and (theta > hi).any() and ((theta > lo) & (theta < hi)).mean() > 0.3
    e = short.q[:, 0] - run.sim.q_meas[:, 0]
    u = np.zeros(n)
    for k in range(n):
        c = sched.at(min(max(theta[k], lo), hi))
        past_e = e[max(0, k - c.num.size + 1):k + 1][::-1]
        past_u = u[max(0, k - c.den.size + 1):k][::-1]
        b = np.concatenate([np.zeros(c.den.size - c.num.size), c.num])
        u[k] = b[:past_e.size] @ past_e - c.den[1:1 + past_u.size] @ past_u
    np.testing.assert_allclose(run.sim.tau_cmd[:, 0], u, rtol=0, atol=1e-9 * np.abs(u).max())
    # frozen at one theta instead, the command is another one: the test sees the schedule move
    frozen = sched.at(float(np.median(theta)))
    assert np.abs(scipy.signal.lfilter(frozen.num, frozen.den, e) - u).max() > 1e-3 * np.abs(u).max()


def test_scheduled_drives_step_against_lfilter_and_the_clamp():
    """The runner alone, two joints of different order and degree at held theta values, one
    outside its range (the verified range's end is used)."""
    c2 = pd_controller(30.0, 2.0, TS_S)
    c3 = Controller(np.array([2.0, -3.1, 1.2]), np.array([1.0, -1.5, 0.56]), TS_S)  # poles 0.7, 0.8
    affine = schedule_of(c2, (1.0, 3.0))
    # joint 2 quadratic, joint 5 affine: the runner pads the missing x^2 term with zeros
    s2 = dataclasses.replace(affine, num=affine.num + (0.1 * c2.num,), den=affine.den + (np.array([0.0, 0.01]),))
    s3 = schedule_of(c3, (0.2, 0.4))
    drives = [JointDrive(pd_controller(1.0, 0.1, TS_S))] * N_JOINTS
    drives[1], drives[4] = JointDrive(s2), JointDrive(s3, "motor")
    bank = DriveBank.from_drives(drives)
    assert bank.scheduled_joints == (1, 4)
    assert not np.any(bank.G[[1, 4]])  # their commands are the runner's
    runner = bank.scheduled_drives()
    np.testing.assert_array_equal(runner.columns, [1, N_JOINTS + 4])
    e = np.random.default_rng(0).standard_normal((400, 2))
    theta = np.array([2.5, 0.9])  # joint 5 far above its range: frozen at 0.4
    u = np.array([runner.step(theta, ek).copy() for ek in e])  # step returns its own buffer
    for i, (sc, th) in enumerate(((s2, 2.5), (s3, 0.4))):
        c = sc.at(th)
        np.testing.assert_allclose(u[:, i], scipy.signal.lfilter(c.num, c.den, e[:, i]), rtol=1e-12, atol=1e-12)
    frozen = bank.frozen(np.array([0, 2.5, 0, 0, 0.9, 0, 0]))
    assert frozen.scheduled_joints == ()
    np.testing.assert_allclose(frozen.drives[4].controller.den, s3.at(0.4).den, rtol=1e-15)


def test_a_bank_refuses_a_continuous_schedule():
    c = Controller(np.array([1.0, 2.0]), np.array([1.0, 5.0]))
    with pytest.raises(ValueError, match="discrete"):
        JointDrive(ScheduledController((c.num,), (c.den,), 1.0, 1.0, (0.5, 1.5)))


# --------------------------------------------------------------------------- frozen at each pose
@pytest.fixture(scope="module")
def coupled_arm():
    from fjrtune.robot.controllers import design_arm
    from fjrtune.robot.coupled_design import default_matrix

    return design_arm("fjrtune"), default_matrix()


def test_whole_arm_check_freezes_each_pose_at_its_own_theta(setup, coupled_arm):
    """check_frozen closes every configuration with the schedule at that pose's M(q)[1, 1],
    recomputed here from the pose with the arm's mass matrix."""
    from fjrtune.robot.coupled_design import check_frozen
    from fjrtune.solver.frf_matrix import FRFMatrixData
    from fjrtune.solver.multiloop import check_controllers

    p, arm, _, _ = setup
    fixed, matrix = coupled_arm
    data = arm.model.createData()
    theta = np.array([mass_matrix(arm, data, cfg.pose)[0, 0] for cfg in matrix.configs])
    sched = schedule_of(fixed.controllers[1], (float(theta.min()), float(theta.max())), gain_slope=0.2, pole_slope=0.0)
    controllers = dict(fixed.controllers) | {1: sched}
    check = check_frozen(matrix, controllers)
    wrong = check_controllers(matrix, dict(fixed.controllers) | {1: sched.at(sched.center)})
    for cfg, th, got, other in zip(matrix.configs, theta, check.configs, wrong.configs):
        one = FRFMatrixData((cfg,), matrix.labels, matrix.metadata, matrix.source)
        expected = check_controllers(one, dict(fixed.controllers) | {1: sched.at(th)}).configs[0]
        assert got.name == cfg.name and got.summary(check.labels) == expected.summary(check.labels)
        if abs(th - sched.center) > 0.3 * sched.scale:  # the pose's own controller, not one theta for all
            assert got.loops[0].summary() != other.loops[0].summary()
    # zero terms above x^0: the fixed check itself
    flat = ScheduledController((fixed.controllers[1].num, 0 * fixed.controllers[1].num),
                               (fixed.controllers[1].den, 0 * fixed.controllers[1].den), 1.0, 1.0, (0.0, 5.0), TS_S)
    same = check_frozen(matrix, dict(fixed.controllers) | {1: flat})
    reference = check_controllers(matrix, fixed.controllers)
    assert [c.summary(same.labels) for c in same.configs] == [c.summary(same.labels) for c in reference.configs]


def test_task_pole_radii_freeze_each_task_pose(setup, coupled_arm):
    """The linearized arm at each task pose with the schedule frozen at that pose's M(q)[1, 1],
    against closing a fixed bank built here per pose."""
    from fjrtune.robot._linearize import closed_loop_poles
    from fjrtune.robot.coupled_design import task_pole_radii, task_poses
    from fjrtune.robot.drumming import link_drives

    p, arm, _, _ = setup
    fixed, _ = coupled_arm
    data = arm.model.createData()
    _, q = task_poses(0.4, 0.5, p)
    theta = np.array([mass_matrix(arm, data, qk)[0, 0] for qk in q])
    sched = schedule_of(fixed.controllers[1], (float(theta.min()), float(theta.max())), gain_slope=0.5, pole_slope=0.0)
    t, radius = task_pole_radii(dict(fixed.controllers) | {1: sched}, step_s=0.5, params=p)
    expected = [np.abs(closed_loop_poles(arm, p, qk, link_drives(dict(fixed.controllers) | {1: sched.at(th)}))).max()
                for qk, th in zip(q, theta)]
    np.testing.assert_allclose(radius, expected, rtol=1e-12)
    at_centre = task_pole_radii(dict(fixed.controllers) | {1: sched.at(sched.center)}, step_s=0.5, params=p)[1]
    assert np.abs(radius - at_centre).max() > 1e-6


# ------------------------------------------------------------------------------ the commands
def test_simulate_schedule_refuses_gains_and_other_methods(tmp_path, capsys):
    from fjrtune.app import robot_commands

    assert robot_commands.run(["simulate", "--schedule", "1", "--gains", str(tmp_path)]) == 2
    assert "--schedule designs every joint" in capsys.readouterr().err
    assert robot_commands.run(["simulate", "--schedule", "1", "--method", "model"]) == 2
    assert "leave out --gains and --method" in capsys.readouterr().err
    assert robot_commands.run(["simulate", "--schedule", "3"]) == 2  # argparse: 1 or 2
    assert robot_commands.run(["compare", "--schedule", "3"]) == 2   # argparse: 0 (no column), 1 or 2
    assert "invalid choice: 3 (choose from 0, 1, 2)" in capsys.readouterr().err


def test_simulate_schedule_runs_the_scheduled_arm(tmp_path, capsys):
    """fjrtune simulate --schedule 1: joints 1 and 3 (the largest inertia spreads) scheduled, joint 7
    (one M77 at every pose) fixed and said so; the arm stable together frozen at every pose of
    the matrix data and every mode of the linearized arm along the task decaying at
    MIN_DECAY_1_S or faster; the saved gains hold the scheduled blocks the drives ran."""
    import json

    from fjrtune.app import robot_commands
    from fjrtune.robot.controllers import design_arm_scheduled, load_controllers
    from fjrtune.robot.coupled_design import MIN_DECAY_1_S
    from fjrtune.solver.gains import read_gains_any

    out, gains = tmp_path / "sim.json", tmp_path / "gains.json"
    assert robot_commands.run(["simulate", "--schedule", "1", "--json", str(out), "--save-gains", str(gains)]) == 0
    captured = capsys.readouterr()
    assert "joint 7: no schedule" in captured.out and "its fixed design runs" in captured.out
    # designed here, or reused from an earlier test of this process (the designs are cached per
    # process, and which file ran first in this xdist worker depends on the order it got them)
    assert ("joints scheduled on their effective plants: 7/7" in captured.err
            or "the arm's scheduled designs made earlier in this process reused" in captured.err), captured.err
    assert "simulate: fjrtune scheduled: drums played: 4/4" in captured.err and "largest pole radius" in captured.err
    doc = json.loads(out.read_text())
    design = doc["design"]
    assert {1, 3} <= set(design["scheduled_joints"]) and 7 not in design["scheduled_joints"]
    assert design["coupled_stable"] and design["max_task_pole_radius"] <= np.exp(-MIN_DECAY_1_S * TS_S)
    assert all(s["time_s"] is not None for s in doc["strikes"])
    told = []
    arm = design_arm_scheduled(1, progress=lambda *a: told.append(a))  # the process cache: the designs the command ran
    assert told[0] == ("the arm's scheduled designs made earlier in this process reused",)
    assert [t[0] for t in told[1:]] == arm.notes and any(n.startswith("joint 7: no schedule") for n in arm.notes)
    for j in design["scheduled_joints"]:
        # never below the fixed design on its effective plant, on any configuration
        assert min(np.subtract(design["zetas_rad_s"][str(j)], design["fixed_zetas_rad_s"][str(j)])) >= -1e-9
        assert isinstance(arm.controllers[j], ScheduledController)
    saved = read_gains_any(gains)
    for j in range(1, N_JOINTS + 1):
        pair = saved[j].scheduled_controllers()
        assert (pair is not None) == (j in design["scheduled_joints"])
        if pair is not None:
            np.testing.assert_allclose(np.concatenate(pair[1].num), np.concatenate(arm.controllers[j].num), rtol=1e-12)
    fixed_of_file = load_controllers(gains)  # the fixed parts, as a gains file without schedules runs
    assert set(fixed_of_file) == set(range(1, N_JOINTS + 1))
    # how fast theta moved along the task, per scheduled joint, printed and in the JSON: bounded, and
    # below each joint's slowest loop crossover (measured at 1.2-4.5 1/s against 14-21 rad/s)
    rates = design["theta_rates"]
    assert set(rates) == {str(j) for j in design["scheduled_joints"]}
    for j, r in rates.items():
        # M66 hardly moves along the task (its line says the schedule runs as one frozen controller)
        assert r["theta_min"] <= r["theta_max"] and 0 <= r["max_rate_per_s"] < r["min_zeta_rad_s"]
        if j in ("1", "3"):
            assert r["theta_min"] < r["theta_max"] and r["max_rate_per_s"] > 0
        assert r["min_zeta_rad_s"] == pytest.approx(min(design["zetas_rad_s"][j]), rel=1e-12)
        assert f"joint {j}: {r['theta_min']:.4g}-{r['theta_max']:.4g} kg m^2, at most {r['max_rate_per_s']:.3g} 1/s" in captured.out


def test_a_joint_without_schedule_names_the_poses_theta_describes_least():
    """The short line of a joint whose schedule fails between the poses: the theta neighbours whose
    FRFs differ most per step of theta. Known answer: b is 1 % above a in theta and its FRF 10 %
    off a's (10 per unit step); c is twice b's theta and 20 % off b (0.2 per unit step)."""
    from fjrtune.robot.controllers import _theta_mismatch, _theta_spread
    from fjrtune.solver.frf import FRFData

    f = np.logspace(0, 2, 50)
    g = 1.0 / (2j * np.pi * f) ** 2
    frf = FRFData.from_arrays([f] * 3, [1.2 * 1.1 * g, g, 1.1 * g], names=["c", "a", "b"], thetas=[2.02, 1.0, 1.01])
    assert _theta_mismatch(frf) == "a and b, 1.00% apart in theta, differ by 10%"
    assert _theta_spread(frf) == "theta 1-2.02 kg m^2, x2.02"


def test_a_schedule_that_leaves_the_task_a_slow_mode_is_dropped_for_its_fixed_design(monkeypatch):
    """design_arm_scheduled's last step (controllers._hold_task_radius) with the linearization and
    the matrix check replaced by known answers: the radius at a pose is 0.9990 while joint 2 runs
    its schedule, 0.9985 while joint 4 does (0.9970 with neither), at the task's poses 3 and 7
    only. Joint 2's fixed design lowers those poses' excess over the bound most and is dropped
    first, then joint 4's, each said in its line; joint 1's schedule stays. In the second case the
    matrix check refuses joint 2's fallback, the only one that lowers the excess: every joint then
    runs its fixed design, and each line says why."""
    from fjrtune.robot import controllers as rc
    from fjrtune.robot import coupled_design

    fixed_c = {j: Controller(np.array([float(j)]), np.array([1.0, 0.5]), TS_S) for j in range(1, N_JOINTS + 1)}
    sched = {j: schedule_of(fixed_c[j], (1.0, 2.0)) for j in (1, 2, 4)}
    q = np.zeros((10, N_JOINTS))
    q[:, 0] = np.arange(10)

    def radii(controllers, poses):
        slow = np.isin(np.atleast_2d(poses)[:, 0], [3, 7])
        r = 0.9970 + 0.0015 * (controllers[4] is sched[4]) * slow
        return np.maximum(r, np.where(slow & (controllers[2] is sched[2]), 0.9990, 0.0))

    class Design:  # what _hold_task_radius reads of a ScheduledDesign
        def __init__(self, c):
            self.discrete = c

    def run(refuse=()):
        monkeypatch.setattr(coupled_design, "pose_pole_radii", radii)
        monkeypatch.setattr(coupled_design, "stable_together",
                            lambda matrix, c: [not any(c[j] is fixed_c[j] for j in refuse)])
        designs = {j: Design(sched[j]) for j in (1, 2, 4)}
        status, notes = {j: "scheduled" for j in designs}, []
        fixed = type("Fixed", (), {"controllers": fixed_c})()
        controllers, radius = rc._hold_task_radius(None, fixed, fixed_c | sched, designs, status, notes, TS_S, q, None)
        return controllers, radius, designs, status, notes

    controllers, radius, designs, status, notes = run()
    assert radius == pytest.approx(0.9970) and set(designs) == {1}
    assert controllers[1] is sched[1] and controllers[2] is fixed_c[2] and controllers[4] is fixed_c[4]
    assert [n.split(":")[0] for n in notes] == ["joint 2", "joint 4"]
    assert "largest pole radius 0.99900 > 0.998; 0.99850 with its fixed design" in notes[0]
    assert status[2] == "fixed design: its schedule left the arm a slow mode along the task (pole radius 0.99900 > 0.998; 0.99850 without it)"
    assert status[1] == "scheduled"
    controllers, radius, designs, status, notes = run(refuse=(2,))
    assert not designs and radius == pytest.approx(0.9970) and all(controllers[j] is fixed_c[j] for j in (1, 2, 4))
    assert [n.split(":")[0] for n in notes] == ["joint 1", "joint 2", "joint 4"]
    assert all("which no one joint's fixed design removes" in n for n in notes)
    assert status[4] == "fixed design: the schedules together left the arm a slow mode along the task (pole radius 0.99900 > 0.998)"
