"""Model identities: Pinocchio CRBA, the drumstick, the parameter file."""

import json

import numpy as np
import pinocchio as pin
import pytest

from fjrtune.robot._simulator import SimResult
from fjrtune.robot.drumming import DrummingResult
from fjrtune.robot.model import build_arm, gravity_torque, mass_matrix, reflected_inertia, reflected_inertias, tip_position
from fjrtune.robot.params import load_params
from fjrtune.robot.measurement import choose_configurations


@pytest.fixture(scope="module")
def arm_params():
    p = load_params()
    return build_arm(p), p


def test_mass_matrix_is_crba_and_inverts(arm_params):
    arm, _ = arm_params
    data = arm.model.createData()
    q = np.array([0.3, -0.6, 0.2, -2.0, 0.4, 1.8, -0.5])
    m = mass_matrix(arm, data, q)
    np.testing.assert_allclose(m, m.T, atol=0)
    crba = pin.crba(arm.model, data, q)
    np.testing.assert_allclose(np.triu(m), np.triu(crba), rtol=1e-12)
    minv = pin.computeMinverse(arm.model, data, q)
    minv = np.triu(minv) + np.triu(minv, 1).T
    np.testing.assert_allclose(m @ minv, np.eye(7), atol=1e-9)
    assert reflected_inertia(arm, data, q, 3) == pytest.approx(m[2, 2])
    # g(q) is the RNEA at rest
    np.testing.assert_allclose(gravity_torque(arm, data, q), pin.rnea(arm.model, data, q, np.zeros(7), np.zeros(7)), atol=1e-12)


def test_drumstick_mass_and_tip(arm_params):
    arm, p = arm_params
    import example_robot_data

    full = example_robot_data.load("panda").model
    base = sum(full.inertias[i].mass for i in range(1, full.njoints))
    got = sum(arm.model.inertias[i].mass for i in range(1, arm.model.njoints))
    # the reduced model keeps every body (fingers merged into joint 7) and adds the stick
    assert got == pytest.approx(base + p.stick_mass_kg, rel=1e-12)
    data = arm.model.createData()
    q = np.zeros(7)
    pin.framesForwardKinematics(arm.model, data, q)
    grip = data.oMf[arm.model.getFrameId("panda_hand_tcp")]
    tip = tip_position(arm, data, q)
    np.testing.assert_allclose(tip - grip.translation, p.stick_length_m * grip.rotation[:, 2], atol=1e-12)


def test_inertia_ranges_like_the_paper(arm_params):
    """Joints 1 and 3 vary tens of times over the chosen poses; joint 7's M77 is constant."""
    arm, _ = arm_params
    data = arm.model.createData()
    ratios = {}
    for joint in (1, 3, 7):
        poses = choose_configurations(arm, joint, 8, seed=joint)
        th = [reflected_inertia(arm, data, q, joint) for q in poses]
        assert th == sorted(th)
        ratios[joint] = th[-1] / th[0]
    assert ratios[1] > 20 and ratios[3] > 10
    assert ratios[7] == pytest.approx(1.0, abs=1e-9)


def test_params_file_errors(tmp_path):
    good = json.loads((load_params.__globals__["default_params_path"]()).read_text())
    bad = json.loads(json.dumps(good))
    bad["joints"]["stiffness_nm_per_rad"] = [1.0] * 6
    path = tmp_path / "p.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="stiffness_nm_per_rad.*7 values"):
        load_params(path)
    bad = json.loads(json.dumps(good))
    del bad["encoders"]
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="missing key 'encoders'"):
        load_params(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="line 1: invalid JSON"):
        load_params(path)


def _stick(geometry):
    from fjrtune.robot.model import STICK_GEOMETRY

    names = [g.name for g in geometry.geometryObjects]
    assert names.count(STICK_GEOMETRY) == 1, names
    return geometry.getGeometryId(STICK_GEOMETRY)


@pytest.mark.parametrize("which", ["visual_model", "collision_model"])
def test_drumstick_geometry_spans_grip_to_tip(arm_params, which):
    """The drawn stick is the simulated one: a cylinder of the stick's radius whose two end
    faces sit at panda_hand_tcp and at the stick_tip frame, at any pose (forward kinematics)."""
    arm, p = arm_params
    geometry = getattr(arm, which)
    gid = _stick(geometry)
    cylinder = geometry.geometryObjects[gid].geometry
    assert cylinder.radius == pytest.approx(p.stick_radius_m, rel=1e-12)
    assert 2 * cylinder.halfLength == pytest.approx(p.stick_length_m, rel=1e-12)
    data, gdata = arm.model.createData(), pin.GeometryData(geometry)
    grip_id = arm.model.getFrameId("panda_hand_tcp")
    for q in (np.zeros(7), np.array([0.3, -0.6, 0.2, -2.0, 0.4, 1.8, -0.5])):
        pin.framesForwardKinematics(arm.model, data, q)
        pin.updateGeometryPlacements(arm.model, data, geometry, gdata)
        pose = gdata.oMg[gid]
        half = np.array([0.0, 0.0, p.stick_length_m / 2])  # coal's cylinder: centred, axis z
        np.testing.assert_allclose(pose.act(-half), data.oMf[grip_id].translation, atol=1e-12)
        np.testing.assert_allclose(pose.act(half), tip_position(arm, data, q), atol=1e-12)


def test_drumstick_inertia_sits_where_it_is_drawn(arm_params):
    """Joint 7's body = the reduced Panda's + a solid cylinder (Pinocchio's own FromCylinder, axis z)
    placed at the drawn stick's placement."""
    arm, p = arm_params
    import example_robot_data

    full = example_robot_data.load("panda").model
    lock = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    base = pin.buildReducedModel(full, lock, pin.neutral(full))
    stick = arm.visual_model.geometryObjects[_stick(arm.visual_model)]
    assert stick.parentJoint == 7 == arm.model.frames[arm.tip_frame_id].parentJoint
    rod = pin.Inertia.FromCylinder(p.stick_mass_kg, p.stick_radius_m, p.stick_length_m)
    expected = base.inertias[7] + stick.placement.act(rod)
    np.testing.assert_allclose(arm.model.inertias[7].matrix(), expected.matrix(), rtol=1e-12, atol=1e-15)


def test_build_arm_copies_the_geometry(arm_params):
    """Every Panda mesh plus one stick, and a second build does not add a second stick."""
    arm, p = arm_params
    import example_robot_data

    robot = example_robot_data.load("panda")
    for geometry, panda in ((arm.visual_model, robot.visual_model), (arm.collision_model, robot.collision_model)):
        names = [g.name for g in geometry.geometryObjects]
        assert names[:-1] == [g.name for g in panda.geometryObjects]
    short = build_arm(p.with_values(stick_length_m=0.2))
    again = build_arm(p)
    assert again.visual_model.ngeoms == arm.visual_model.ngeoms == short.visual_model.ngeoms
    assert again.model == arm.model
    gid = _stick(short.collision_model)
    assert 2 * short.collision_model.geometryObjects[gid].geometry.halfLength == pytest.approx(0.2)
    assert 2 * arm.collision_model.geometryObjects[gid].geometry.halfLength == pytest.approx(p.stick_length_m)


def test_reflected_inertias_along_a_trajectory_are_each_poses(arm_params):
    # identity: the vectorized trajectory form is M(q)[j, j] of each pose, every joint
    arm, _ = arm_params
    data = arm.model.createData()
    q = np.random.default_rng(3).uniform(-1.5, 1.5, (6, 7))
    theta = reflected_inertias(arm, q)
    assert theta.shape == (6, 7)
    want = [[reflected_inertia(arm, data, qk, j) for j in range(1, 8)] for qk in q]
    np.testing.assert_allclose(theta, want, rtol=1e-14)


def _run_with(arm, t_s, q):
    """A DrummingResult of a fabricated simulation whose link angles are ``q``."""
    z = np.zeros_like(q)
    sim = SimResult(t_s=t_s, q=q, v=z, theta=z, theta_dot=z, q_meas=q, theta_meas=z, tau_cmd=z, tau_applied=z,
                    tip_m=np.zeros((t_s.size, 3)), force_n=np.zeros(t_s.size))
    return DrummingResult(plan=None, sim=sim, drums=(), joints=[], strikes=[], sim_arm=arm)


def test_theta_rates_along_a_run(arm_params):
    arm, _ = arm_params
    data = arm.model.createData()
    t = np.arange(0.0, 0.5, 0.001)
    q0 = np.array([0.3, -0.6, 0.2, -2.0, 0.4, 1.8, -0.5])
    # M(q) does not depend on the first joint's angle (the whole arm turns about the base axis):
    # moving joint 1 alone leaves every theta where it is
    q = np.tile(q0, (t.size, 1))
    q[:, 0] += 2.0 * t
    for lo, hi, rate in _run_with(arm, t, q).theta_rates():
        assert hi - lo <= 1e-12 * hi and rate <= 1e-9
    # joint 4 at 1.5 rad/s: theta_j moves at dM_jj/dq4 * 1.5 (central difference of M(q) here)
    q = np.tile(q0, (t.size, 1))
    q[:, 3] += 1.5 * t
    rates = _run_with(arm, t, q).theta_rates()
    h = 1e-6
    for j in (1, 2, 3):
        k = 200  # a sample inside the run, where np.gradient takes the central difference too
        up, down = q[k].copy(), q[k].copy()
        up[3] += h
        down[3] -= h
        slope = (reflected_inertia(arm, data, up, j) - reflected_inertia(arm, data, down, j)) / (2 * h)
        here = reflected_inertia(arm, data, q[k], j)
        lo, hi, rate = rates[j - 1]
        assert lo <= here <= hi
        # the largest relative rate over the run bounds the one at sample k, and is near it (the
        # pose moves 0.75 rad in all)
        assert rate >= abs(1.5 * slope) / here * (1 - 1e-4)
