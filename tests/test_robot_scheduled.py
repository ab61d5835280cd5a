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
    """The runner alone, two joints of different order at held theta values, one outside its
    range (the verified range's end is used)."""
    c2 = pd_controller(30.0, 2.0, TS_S)
    c3 = Controller(np.array([2.0, -3.1, 1.2]), np.array([1.0, -1.5, 0.56]), TS_S)  # poles 0.7, 0.8
    s2, s3 = schedule_of(c2, (1.0, 3.0)), schedule_of(c3, (0.2, 0.4))
    drives = [JointDrive(pd_controller(1.0, 0.1, TS_S))] * N_JOINTS
    drives[1], drives[4] = JointDrive(s2), JointDrive(s3, "motor")
    bank = DriveBank.from_drives(drives)
    assert bank.scheduled_joints == (1, 4)
    assert not np.any(bank.G[[1, 4]])  # their commands are the runner's
    runner = bank.scheduled_drives()
    np.testing.assert_array_equal(runner.columns, [1, N_JOINTS + 4])
    e = np.random.default_rng(0).standard_normal((400, 2))
    theta = np.array([2.5, 0.9])  # joint 5 far above its range: frozen at 0.4
    u = np.array([runner.step(theta, ek) for ek in e])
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
