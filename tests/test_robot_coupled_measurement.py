"""Coupled FRF measurement: the orthogonal-multisine estimator, the model matrix, and the physics
identities (measured G = linearized model; closing the holding loops on G and H = the
single-joint measurement)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from fjrtune.app import robot_commands
from fjrtune.robot import coupled_measurement as cm
from fjrtune.robot._bundled import load_frf
from fjrtune.robot.configurations import pose
from fjrtune.robot._coupled_poses import choose_coupled_configurations, drumming_workspace
from fjrtune.robot.drives import DriveBank, JointDrive, pd_controller, pd_gains
from fjrtune.robot._linearize import measured_frf
from fjrtune.robot._matrix_estimate import orthogonal_frf, orthogonal_multisines
from fjrtune.robot.matrix_model import closed_loop_plant, model_frf_matrix
from fjrtune.robot.measurement import MeasurementOptions, measure_joint, measurement_drives
from fjrtune.robot.model import build_arm, mass_matrix
from fjrtune.robot.model_errors import model_errors
from fjrtune.robot.params import load_params
from fjrtune.solver.frf_matrix import FRFMatrixData

# Short protocol for the tests: 2 s periods (lines from 0.5 Hz), 40 lines, 1.5 s lead-in (the
# lightly damped modes, zeta 0.04 at ~10 Hz, decay in 0.4 s: 0.5 s left 1-3 % leakage).
SHORT = dict(period_s=2.0, f_min_hz=0.5, n_lines=40, settle_s=1.5)
CLEAN = dict(coulomb_friction_nm=np.zeros(7), torque_noise_nm=np.zeros(7), motor_counts_per_rev=0,
             link_counts_per_rev=0)


def test_orthogonal_multisines_make_every_line_perfectly_conditioned():
    """R R^H = n diag(|R_i|^2) at every line: R = diag(A e^(j phi)) F with F the DFT matrix."""
    exps = orthogonal_multisines(np.random.default_rng(0), 2, 0.001, 1.0, 1.0, 100.0, 30, [1.0, 2.0, 0.5])
    assert len(exps) == 6 and all(len(e) == 3 for e in exps)
    for b in range(2):
        r = np.array([[s.line_spectrum for s in e] for e in exps[3 * b:3 * b + 3]]).transpose(2, 1, 0)  # (K, in, exp)
        gram = r @ np.conj(np.swapaxes(r, 1, 2))
        expected = 3 * np.abs(r[:, :, 0]) ** 2
        np.testing.assert_allclose(gram, expected[:, :, None] * np.eye(3), atol=1e-9 * expected.max())
    # the blocks' phases are independent; within a block input 0 repeats (phase shift 2 pi 0 m / n)
    assert not np.allclose(exps[0][1].phases_rad, exps[3][1].phases_rad)
    np.testing.assert_array_equal(exps[0][0].phases_rad, exps[1][0].phases_rad)


def test_orthogonal_estimate_recovers_a_known_mimo_filter():
    """y_i = sum_j g_ij H(z) u_j with a Butterworth H: the estimate is g_ij H(e^jwT) exactly
    (reference: scipy.signal.freqz), every column separated."""
    gains = np.array([[1.0, -0.3, 0.05], [0.2, 2.0, 0.0], [-0.7, 0.1, 0.5]])
    b, a = scipy.signal.butter(2, 40.0, fs=1000.0)
    exps = orthogonal_multisines(np.random.default_rng(1), 2, 0.001, 1.0, 1.0, 200.0, 40, [1.0, 1.0, 1.0])
    lead = 300
    u = np.concatenate([np.stack([s.signal(2, lead) for s in e], axis=1) for e in exps])
    y = scipy.signal.lfilter(b, a, u, axis=0) @ gains.T
    est = orthogonal_frf(u, y, exps, n_periods=2, lead_samples=lead)
    _, h = scipy.signal.freqz(b, a, worN=est.freq_hz, fs=1000.0)
    np.testing.assert_allclose(est.response, h[:, None, None] * gains, atol=1e-9)
    assert est.n_blocks == 2 and np.all(est.std < 1e-9)
    with pytest.raises(ValueError, match="whole blocks"):
        orthogonal_frf(u, y, exps[:4], n_periods=2, lead_samples=lead)


def test_closing_the_loops_on_the_model_matrix_gives_linearize_measured_frf():
    """Closed-form identity: g_jj - g_jo (I + C_o H_oo)^-1 C_o H_oj with the other joints' motor-side
    holding loops equals linearize.measured_frf (an independent 14 x 14 closed-loop solve), to
    rounding, for every joint."""
    p = load_params()
    arm = build_arm(p)
    q0 = choose_coupled_configurations(arm, 3, seed=2)[1]
    f = np.geomspace(0.1, 100.0, 60)
    model = model_frf_matrix(arm, p, q0, f)
    for joint in range(1, 8):
        bank = measurement_drives(arm, p, q0, joint)
        eff = closed_loop_plant(model[:, :7], model[:, 7:], bank, f, joint)
        np.testing.assert_allclose(eff, measured_frf(arm, p, q0, joint, bank, f), rtol=1e-9)
    with pytest.raises(ValueError, match="motor-angle matrix"):
        closed_loop_plant(model[:, :7], None, bank, f, 1)


def test_the_identity_holds_with_link_side_loops_too():
    """The same identity with the other joints' loops on the link angles, where the drive's gravity
    feedback and the controller act on the same measured angle (both must be kept: the controller
    adds to the gravity term)."""
    p = load_params()
    arm = build_arm(p)
    q0 = choose_coupled_configurations(arm, 3, seed=2)[1]
    f = np.geomspace(0.1, 100.0, 40)
    model = model_frf_matrix(arm, p, q0, f)
    motor_side = measurement_drives(arm, p, q0, 2)
    bank = DriveBank.from_drives([JointDrive(d.controller, "link") for d in motor_side.drives])
    eff = closed_loop_plant(model[:, :7], model[:, 7:], bank, f, 2)
    np.testing.assert_allclose(eff, measured_frf(arm, p, q0, 2, bank, f), rtol=1e-9)


def test_configurations_spread_the_inertias_of_joints_1_to_3_inside_the_drumming_workspace():
    p = load_params()
    arm = build_arm(p)
    lo, hi = drumming_workspace(arm)
    poses = choose_coupled_configurations(arm, 8, seed=0)
    assert poses.shape == (8, 7) and np.all((poses >= lo) & (poses <= hi))
    data = arm.model.createData()
    m = np.array([mass_matrix(arm, data, q).diagonal()[:3] for q in poses])
    assert np.all(np.diff(m[:, 0]) > 0)  # sorted by M11
    assert np.all(m.max(axis=0) / m.min(axis=0) > 2.5)  # each of M11, M22, M33 varies > 2.5x
    np.testing.assert_array_equal(poses, choose_coupled_configurations(arm, 8, seed=0))
    with pytest.raises(ValueError, match="1..64"):
        choose_coupled_configurations(arm, 0)


@pytest.fixture(scope="module")
def clean():
    """Two poses, no Coulomb friction, noise or quantization, two worker processes."""
    p = load_params().with_values(**CLEAN)
    arm = build_arm(p)
    poses = choose_coupled_configurations(arm, 8, seed=0)[[0, 7]]
    m = cm.measure_coupled(poses=poses, params=p, options=cm.CoupledOptions(n_blocks=2, **SHORT), workers=2)
    return p, arm, m


def test_measured_matrix_matches_the_linearized_model(clean):
    """Small motions, no friction: G is the linearized arm's matrix (ZOH, delay, gravity
    compensation included), diagonal and coupling, within a fraction of a percent."""
    p, arm, m = clean
    assert m.frf.labels == tuple("1234567") and m.frf.names == ["p1", "p2"]
    assert m.frf.configs[0].freq_hz[0] == pytest.approx(0.5) and m.frf.configs[0].freq_hz.size == 40
    for err, c in zip(model_errors(m, p), m.frf.configs):
        assert np.median(err.diagonal) < 0.003 and err.diagonal.max() < 0.03, err.diagonal.max(axis=0)
        assert np.median(err.coupling) < 0.002 and np.percentile(err.coupling, 99) < 0.03
        np.testing.assert_allclose(c.theta, mass_matrix(arm, arm.model.createData(), c.pose).diagonal())
    assert "motor-angle PD holding loop" in m.frf.metadata["loop.3"]


def test_closing_the_holding_loops_on_the_measured_matrix_reproduces_the_single_joint_measurement(clean):
    """The physics test: at the same pose, the effective plant of joint j computed from the
    measured G and H with the other joints' 5 Hz motor-side holding loops equals the FRF that
    robot.measurement measures with those loops closed (a different experiment: one joint
    excited, the others held)."""
    p, arm, m = clean
    q0 = m.poses[1]
    opts = MeasurementOptions(n_realizations=1, n_periods=2, **SHORT)
    g, h = m.frf.configs[1].response, m.motor.configs[1].response
    for joint in (1, 3, 6):
        single = measure_joint(joint, params=p, poses=q0[None], options=opts).estimates[0]
        np.testing.assert_array_equal(single.freq_hz, m.frf.configs[1].freq_hz)
        eff = closed_loop_plant(g, h, measurement_drives(arm, p, q0, joint), single.freq_hz, joint)
        rel = np.abs(eff / single.response - 1)
        # both are ~0.1 % from linearize.measured_frf in the median; the short single-joint
        # measurement (one realization) itself is up to 4 % off at 100 Hz (joint 6), the matrix 1 %
        assert np.median(rel) < 0.005 and rel.max() < 0.05, (joint, np.median(rel), rel.max())
        # ... and it is not the open-loop diagonal: the held joints change joint j's plant
        assert np.max(np.abs(g[:, joint - 1, joint - 1] / single.response - 1)) > 0.1


def test_the_plant_does_not_depend_on_the_loops_closed_while_measuring(clean):
    """G is the open-loop plant: measured with link-side PD loops on joints 1, 2 and 4 (1.5 Hz, as
    benchmarks/bench_robot.py drums with) instead of the motor-side holding loops, it is the same
    matrix, and the file records which loops were closed. Loops that do not hold the arm are
    refused before simulating (the same PD on joints 1-3 at 2 Hz: linearized pole outside |z| = 1)."""
    p, arm, m = clean
    q0 = m.poses[0]
    inertia = mass_matrix(arm, arm.model.createData(), q0).diagonal() + p.motor_inertia_kgm2
    link = {j: pd_controller(*pd_gains(inertia[j - 1], 1.5), p.ts_s, filter_hz=20.0) for j in (1, 2, 4)}
    other = cm.measure_coupled(poses=q0[None], params=p, controllers=link, options=cm.CoupledOptions(n_blocks=2, **SHORT))
    assert other.frf.metadata["loop.2"].startswith("link-angle controller from the given gains")
    assert other.frf.metadata["loop.3"].startswith("motor-angle PD holding loop")
    assert [d.feedback for d in other.drives[0].drives] == ["link", "link", "motor", "link"] + ["motor"] * 3
    # the softer link loops let joint 1 move 7x more (0.37 rad/s rms): 0.3 % / 0.2 % median here
    err = model_errors(other, p)[0]
    assert np.median(err.diagonal) < 0.01 and np.median(err.coupling) < 0.005
    a, b = other.frf.configs[0].response, m.frf.configs[0].response
    diag = np.abs(np.diagonal(a / b, axis1=1, axis2=2) - 1)
    assert np.median(diag) < 0.01, np.median(diag, axis=0)
    unstable = {j: pd_controller(*pd_gains(inertia[j - 1], 2.0), p.ts_s, filter_hz=20.0) for j in (1, 2, 3)}
    with pytest.raises(ValueError, match=r"pose 1: the loops closed during the measurement do not stabilize the arm"):
        cm.measure_coupled(poses=q0[None], params=p, controllers=unstable)


def test_realistic_measurement_is_within_its_noise_of_the_model():
    """With Coulomb friction, torque noise and quantization the estimate scatters by its standard
    deviation: the errors against the model (Coulomb friction as its best linear approximation
    at the measured motor velocities) are ~1 sigma in the median. Short protocol, one pose."""
    p = load_params()
    arm = build_arm(p)
    q0 = choose_coupled_configurations(arm, 8, seed=0)[3]
    m = cm.measure_coupled(poses=q0[None], params=p, options=cm.CoupledOptions(n_blocks=3, **SHORT), seed=4)
    err = model_errors(m, p)[0]
    assert 0.5 < np.median(err.z) < 1.5 and np.percentile(err.z, 95) < 5.0
    assert np.median(err.diagonal) < 0.03 and np.median(err.coupling) < 0.03


def test_measurement_refuses_bad_arguments():
    p = load_params()
    with pytest.raises(ValueError, match="integer >= 1"):
        cm.CoupledOptions(n_blocks=0)
    with pytest.raises(ValueError, match="7 values"):
        cm.CoupledOptions(excitation_rms_nm=(1.0, 2.0))
    with pytest.raises(ValueError, match="seed -1 must be an integer >= 0"):
        cm.measure_coupled(seed=-1)
    with pytest.raises(ValueError, match="shape"):
        cm.measure_coupled(poses=np.zeros((1, 6)), params=p)
    c = measurement_drives(build_arm(p), p, np.zeros(7), 1).drives[0].controller
    with pytest.raises(ValueError, match="joints are 1..7"):
        cm.holding_drives(build_arm(p), p, np.zeros(7), controllers={8: c})


def test_bundled_matrix_file():
    """static_data/frf/matrix.csv: 8 configurations of the 7 x 7 G over 0.1-100 Hz, poses and theta
    consistent with the model, and the diagonal close to the linearized model (tolerances from
    benchmarks/bench_coupled_measurement.py: the low lines carry the friction's distortion)."""
    from importlib import resources

    path = resources.files("fjrtune.static_data") / "frf" / "matrix.csv"
    data = FRFMatrixData.from_csv(path)
    assert data.names == [f"p{i}" for i in range(1, 9)] and data.labels == tuple("1234567")
    assert data.metadata["units"] == "rad/Nm" and "loop.1" in data.metadata
    p = load_params()
    arm = build_arm(p)
    mass = arm.model.createData()
    for c in data.configs:
        assert c.freq_hz.size == 200 and c.freq_hz[0] == pytest.approx(0.1) and c.freq_hz[-1] == pytest.approx(100.0)
        np.testing.assert_allclose(c.theta, mass_matrix(arm, mass, c.pose).diagonal(), rtol=1e-12)
        v = np.array(data.metadata[f"motor_velocity_rms.{c.name}"].split(), dtype=float)
        g = model_frf_matrix(arm, p, c.pose, c.freq_hz, motor_velocity_rms_rad_s=v)[:, :7]
        diag = np.abs(np.diagonal(c.response / g, axis1=1, axis2=2) - 1)
        mid = (c.freq_hz >= 1.0) & (c.freq_hz <= 50.0)
        assert np.median(diag[mid]) < 0.01 and np.median(diag) < 0.02, (c.name, np.median(diag, axis=0))
    # the SISO view of the diagonal reads like a single-joint file
    g3 = data.element("3", "3")
    assert g3.joint == "3" and pose(g3, "p1") is not None and g3.thetas[0] == data.configs[0].theta[2]
    assert load_frf(3).configs[0].freq_hz.size == 200


# --- the command ------------------------------------------------------------------------------


def test_command_measures_all_joints_and_writes_the_matrix(tmp_path, monkeypatch, capsys):
    """fjrtune measure --all-joints on a short protocol (the real one is the benchmark's job)."""
    real = cm.measure_coupled

    def short(*args, **kwargs):
        kwargs["options"] = cm.CoupledOptions(n_blocks=1, **SHORT)
        return real(*args, **kwargs)

    monkeypatch.setattr(cm, "measure_coupled", short)
    out = tmp_path / "m.csv"
    assert robot_commands.run(["measure", "--all-joints", "--configs", "1", "--seed", "3", "-o", str(out)]) == 0
    data = FRFMatrixData.from_csv(out)
    assert data.size == 7 and len(data.configs) == 1 and data.metadata["seed"] == "3"
    assert "all joints: 1 configuration" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, phrase",
    [
        (["--all-joints", "--configs", "0"], "number of configurations 0 must be an integer 1..64"),
        (["--all-joints", "--gains", "nope.json"], "gains path 'nope.json' does not exist"),
        (["--joint", "3", "--gains", "g.json"], "--gains applies to --all-joints"),
        (["--all-joints", "--seed", "-1"], "seed -1 must be an integer >= 0"),
    ],
)
def test_command_bad_input_is_one_line_and_exit_2(argv, phrase, tmp_path, capsys):
    code = robot_commands.run(["measure", *argv, "-o", str(tmp_path / "m.csv")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and phrase in err and len(err.splitlines()) == 1, err


def test_command_refuses_a_missing_output_folder_before_simulating(tmp_path, capsys):
    assert robot_commands.run(["measure", "--all-joints", "-o", str(tmp_path / "no" / "m.csv")]) == 2
    err = capsys.readouterr().err
    assert "folder" in err and "does not exist" in err and len(err.strip().splitlines()) == 1


def test_command_needs_joint_or_all_joints(capsys, tmp_path):
    assert robot_commands.run(["measure", "-o", str(tmp_path / "m.csv")]) == 2
    assert robot_commands.run(["measure", "--joint", "2", "--all-joints", "-o", str(tmp_path / "m.csv")]) == 2
    assert "not allowed with argument" in capsys.readouterr().err
