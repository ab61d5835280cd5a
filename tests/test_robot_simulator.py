"""Simulator physics by identities: energy, static deflection, delay, quantization, saturation."""

import numpy as np
import pinocchio as pin
import pytest

from fjrtune.robot.drives import DriveBank, JointDrive, pd_controller, state_space
from fjrtune.robot.measurement import measurement_drives
from fjrtune.robot.model import build_arm
from fjrtune.robot.params import load_params
from fjrtune.robot._simulator import SimulationDiverged, Simulator, energy, equilibrium_state
from fjrtune.solver.controller import Controller

Q0 = np.array([0.2, -0.4, 0.1, -2.1, 0.3, 1.7, 0.5])


@pytest.fixture(scope="module")
def setup():
    p = load_params()
    return build_arm(p), p


def zero_bank(ts=0.001):
    return DriveBank.from_drives([JointDrive(Controller([0.0], [1.0], ts), "link")] * 7)


def test_energy_conserved_without_damping_friction_control(setup):
    """Free motion of the ideal arm (no D, friction, noise, control): E constant to RK4 accuracy."""
    arm, p = setup
    ideal = p.ideal()
    x0 = np.zeros(28)
    x0[:7] = Q0
    x0[7:14] = Q0 + 0.02  # motor ahead of link: the springs are loaded, the arm also falls
    n = 500
    sim = Simulator(arm, ideal, substeps=1, gravity_compensation=False)
    res = sim.run(x0, zero_bank(), np.zeros((n, 14)), np.zeros((n, 7)))
    data = arm.model.createData()
    e = np.array([energy(arm, ideal, x, data) for x in np.c_[res.q, res.theta, res.v, res.theta_dot][::10]])
    kin_scale = 0.5 * np.sum(ideal.stiffness_nm_per_rad * 0.02**2)  # initial spring energy
    assert np.ptp(res.q, axis=0).max() > 0.01  # it did move
    drift1 = np.max(np.abs(e - e[0]))
    # RK4 damps a mode by ~(w h)^6 / 72 of its energy per step: ~1e-3 of the spring energy over
    # 0.5 s for the fastest (~40 Hz) modes at h = 1 ms
    assert drift1 < 2e-3 * kin_scale
    res2 = Simulator(arm, ideal, substeps=2, gravity_compensation=False).run(x0, zero_bank(), np.zeros((n, 14)), np.zeros((n, 7)))
    e2 = np.array([energy(arm, ideal, x, data) for x in np.c_[res2.q, res2.theta, res2.v, res2.theta_dot][::10]])
    # the drift rate scales as h^5 for RK4: halving h divides it by ~32
    assert np.max(np.abs(e2 - e2[0])) < drift1 / 20


def test_static_link_deflection_is_gravity_over_stiffness(setup):
    """Motors held at theta0 by stiff loops: at rest K (theta - q) = g(q), i.e. q = theta - g/K."""
    arm, p = setup
    quiet = p.with_values(torque_noise_nm=np.zeros(7), motor_counts_per_rev=0, link_counts_per_rev=0)
    data = arm.model.createData()
    theta0 = Q0.copy()
    x0 = np.zeros(28)
    x0[:7] = Q0
    x0[7:14] = theta0  # start undeflected: gravity must bend the joints
    bank = measurement_drives(arm, quiet, Q0, joint=1)  # motor-side PD loops on every joint
    n = 3000
    ref = np.zeros((n, 14))
    ref[:, 7:] = theta0
    # the drive compensates gravity, the motor loops hold theta; the link settles where K(theta - q) = g(q)
    res = Simulator(arm, quiet).run(x0, bank, ref, np.zeros((n, 7)))
    q, th = res.q[-1], res.theta[-1]
    assert np.max(np.abs(res.v[-1])) < 1e-4
    g = pin.computeGeneralizedGravity(arm.model, data, q)
    np.testing.assert_allclose(p.stiffness_nm_per_rad * (th - q), g, atol=1e-3 * np.max(np.abs(g)))
    # and the deflection is visible: on joint 2 gravity bends by g/K
    assert abs(th[1] - q[1]) > 1e-3


def test_one_sample_delay_zero_order_hold(setup):
    """The torque computed at sample k is applied during sample k + 1."""
    arm, p = setup
    quiet = p.with_values(torque_noise_nm=np.zeros(7))
    n = 20
    ff = np.zeros((n, 7))
    ff[5:, 4] = 1.0
    res = Simulator(arm, quiet, gravity_compensation=False).run(
        equilibrium_state(arm, quiet, Q0), zero_bank(), np.zeros((n, 14)), ff, initial_torque=np.zeros(7))
    assert res.tau_cmd[5, 4] == 1.0 and res.tau_applied[5, 4] == 0.0 and res.tau_applied[6, 4] == 1.0


def test_encoder_quantization_and_saturation(setup):
    arm, p = setup
    n = 50
    ff = np.zeros((n, 7))
    ff[:, 0] = 500.0  # far above the 87 Nm limit (with the drive's gravity compensation too)
    res = Simulator(arm, p).run(equilibrium_state(arm, p, Q0), zero_bank(), np.zeros((n, 14)), ff)
    steps = res.q_meas / p.link_resolution_rad
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(np.abs(res.q_meas - res.q) <= 0.5 * p.link_resolution_rad + 1e-12)
    assert np.all(np.abs(res.theta_meas - res.theta) <= 0.5 * p.motor_resolution_rad + 1e-12)
    noise_bound = 6 * p.torque_noise_nm[0]
    assert np.all(res.tau_applied[1:, 0] <= p.torque_limit_nm[0] + noise_bound)
    assert np.all(res.tau_applied[1:, 0] >= p.torque_limit_nm[0] - noise_bound)


def test_drive_state_space_matches_transfer_function():
    """The stacked DF-II-T state-space reproduces C(z) (known answer: its own num/den)."""
    c = pd_controller(100.0, 5.0, 0.001, filter_hz=50.0)
    a, b, cc, d = state_space(c)
    for w in (1.0, 30.0, 300.0):
        z = np.exp(1j * w * 0.001)
        tf = cc @ np.linalg.solve(z * np.eye(a.shape[0]) - a, b) + d
        np.testing.assert_allclose(tf, c.evaluate(np.array([w]))[0], rtol=1e-10)


def test_divergence_is_a_clear_error(setup):
    arm, p = setup
    # positive feedback on link angle: unstable
    bank = DriveBank.from_drives([JointDrive(Controller([-5e4], [1.0], 0.001), "link")] * 7)
    n = 3000
    ref = np.zeros((n, 14))
    ref[:, :7] = Q0 + 0.01
    with pytest.raises(SimulationDiverged, match="do not stabilize"):
        Simulator(arm, p).run(equilibrium_state(arm, p, Q0), bank, ref, np.zeros((n, 7)))
