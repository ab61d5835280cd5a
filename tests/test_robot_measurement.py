"""FRF measurement: multisine, periodic estimate, and the identity with the linearized model."""

import numpy as np
import pytest
import scipy.signal

from fjrtune.robot import configurations
from fjrtune.robot._bundled import load_frf
from fjrtune.robot.estimate import detect_period, periodic_frf, realizations_frf
from fjrtune.robot._linearize import closed_loop_poles, coulomb_equivalent_damping, locked_resonances_hz, measured_frf
from fjrtune.robot.measurement import MeasurementOptions, choose_configurations, measure_joint, measurement_drives
from fjrtune.robot.model import build_arm
from fjrtune.robot._multisine import random_phase_multisine, schroeder_multisine
from fjrtune.robot.params import load_params


def test_multisine_is_periodic_with_the_asked_lines_and_rms():
    ms = schroeder_multisine(0.001, 10.0, 0.1, 100.0, n_lines=200, rms=2.0)
    x = ms.signal(2)
    np.testing.assert_allclose(x[:10000], x[10000:], atol=1e-12)
    assert ms.lines.size == 200 and ms.freq_hz[0] == pytest.approx(0.1) and ms.freq_hz[-1] == pytest.approx(100.0)
    assert np.std(x) == pytest.approx(2.0, rel=1e-9)  # Parseval: 200 lines of amplitude A, rms = A sqrt(100)
    spec = np.abs(np.fft.rfft(ms.period()))
    excited = np.zeros(spec.size, dtype=bool)
    excited[ms.lines] = True
    assert spec[~excited].max() < 1e-9 * spec[excited].min()


def test_random_phase_multisine_boosts_low_lines_and_has_a_cyclic_lead_in():
    ms = random_phase_multisine(np.random.default_rng(0), 0.001, 10.0, 0.1, 100.0, n_lines=200, rms=2.0,
                                boost_below_hz=1.0)
    np.testing.assert_array_equal(ms.lines, schroeder_multisine(0.001, 10.0, 0.1, 100.0, 200).lines)
    flat = 2.0 * np.sqrt(2.0 / 200)
    np.testing.assert_allclose(ms.amplitudes[ms.freq_hz >= 1.0], flat)
    np.testing.assert_allclose(ms.amplitudes[ms.freq_hz < 1.0], flat / ms.freq_hz[ms.freq_hz < 1.0])
    x = ms.signal(2, lead_samples=3000)
    np.testing.assert_allclose(x[:3000], x[10000:13000], atol=1e-12)  # the lead-in is the period's end
    np.testing.assert_allclose(np.abs(np.fft.rfft(x[3000:13000]))[ms.lines], np.abs(ms.line_spectrum), rtol=1e-9)


def test_periodic_estimate_recovers_a_known_filter():
    """y = H(z) u for a known H: the estimate equals H(e^jwT) at the lines (noise-free, exact)."""
    ms = schroeder_multisine(0.001, 2.0, 0.5, 100.0, n_lines=80)
    u = ms.signal(4)
    b, a = scipy.signal.butter(2, 30.0, fs=1000.0)
    y = scipy.signal.lfilter(b, a, u)
    est = periodic_frf(u, y, ms.period_samples, 0.001, discard_periods=1)
    np.testing.assert_array_equal(est.freq_hz, ms.freq_hz)  # lines detected from u alone
    _, h = scipy.signal.freqz(b, a, worN=est.freq_hz, fs=1000.0)
    np.testing.assert_allclose(est.response, h, rtol=1e-6)
    assert detect_period(u) == ms.period_samples


def test_realizations_estimate_recovers_a_known_filter_and_the_bussgang_gain():
    """Linear H: exact at every line. Static y = tanh(u): the best linear approximation E[tanh'(u)]."""
    rng = np.random.default_rng(1)
    exc = [random_phase_multisine(rng, 0.001, 2.0, 0.5, 100.0, n_lines=80) for _ in range(12)]
    u = np.concatenate([e.signal(1, 500) for e in exc])
    b, a = scipy.signal.butter(2, 30.0, fs=1000.0)
    est = realizations_frf(u, scipy.signal.lfilter(b, a, u), exc, n_periods=1, lead_samples=500)
    _, h = scipy.signal.freqz(b, a, worN=est.freq_hz, fs=1000.0)
    np.testing.assert_allclose(est.response, h, rtol=1e-6)
    assert est.n_realizations == 12
    # a random-phase multisine is close to Gaussian (rms 1): Bussgang gain E[sech^2(u)] = 0.6057
    # (numerical integral against the standard normal density)
    bla = realizations_frf(u, np.tanh(u), exc, n_periods=1, lead_samples=500)
    assert np.mean(bla.response.real) == pytest.approx(0.6057, rel=0.01)
    assert np.max(np.abs(bla.response.imag)) < 0.1


def test_coulomb_equivalent_damping_limits():
    """Slope at rest fc / v_eps for no motion; fc sqrt(2 / pi) / rms for rms >> v_eps (a relay under Gaussian motion)."""
    p = load_params()
    np.testing.assert_allclose(coulomb_equivalent_damping(p, 0.0), p.coulomb_friction_nm / p.coulomb_velocity_rad_s)
    rms = 50 * p.coulomb_velocity_rad_s
    np.testing.assert_allclose(coulomb_equivalent_damping(p, rms), p.coulomb_friction_nm * np.sqrt(2 / np.pi) / rms,
                               rtol=2e-3)


@pytest.fixture(scope="module")
def joint3_measurement():
    """Joint 3 at its largest-inertia pose, no Coulomb friction, noise or quantization."""
    p = load_params().with_values(coulomb_friction_nm=np.zeros(7), torque_noise_nm=np.zeros(7),
                                  motor_counts_per_rev=0, link_counts_per_rev=0)
    arm = build_arm(p)
    q0 = choose_configurations(arm, 3, 8, seed=3)[-1]
    m = measure_joint(3, params=p, poses=q0[None], options=MeasurementOptions(n_realizations=1, n_periods=2, n_lines=120))
    return p, arm, q0, m


def test_measured_frf_matches_linearized_model(joint3_measurement):
    """Small motions: the simulated measurement equals the linearized arm's FRF (ZOH + delay included)."""
    p, arm, q0, m = joint3_measurement
    est = m.estimates[0]
    bank = measurement_drives(arm, p, q0, 3)
    g_lin = measured_frf(arm, p, q0, 3, bank, est.freq_hz)
    band = est.freq_hz <= 50.0  # from the lowest line, 0.1 Hz
    rel = np.abs(est.response[band] / g_lin[band] - 1)
    assert np.median(rel) < 0.01 and rel.max() < 0.05
    assert m.frf.joint == "3" and m.frf.metadata["units"] == "rad/Nm" and float(m.frf.metadata["ts_s"]) == 0.001


def test_locked_pose_resonance_is_the_frf_peak(joint3_measurement):
    """The largest peak of |G| w^2 lies at a natural frequency of the arm with the other motors locked."""
    p, arm, q0, m = joint3_measurement
    est = m.estimates[0]
    f = est.freq_hz
    shaped = np.abs(est.response) * (2 * np.pi * f) ** 2
    sel = (f > 2.0) & (f < 60.0)
    f_peak = f[sel][np.argmax(shaped[sel])]
    modes = locked_resonances_hz(arm, p, q0, 3)
    nearest = modes[np.argmin(np.abs(modes - f_peak))]
    spacing = np.max(np.diff(f[(f > f_peak / 1.2) & (f < f_peak * 1.2)]))
    # within 7 %: the held motors sit in 5 Hz PD loops, not rigidly locked, and damping moves the peak
    assert abs(nearest - f_peak) <= max(0.07 * f_peak, spacing)


def test_measurement_loops_are_stable():
    p = load_params()
    arm = build_arm(p)
    for joint in (1, 5):
        q0 = choose_configurations(arm, joint, 2, seed=joint)[0]
        poles = closed_loop_poles(arm, p, q0, measurement_drives(arm, p, q0, joint))
        assert np.abs(poles).max() < 1.0


def _low_band_errors(response, model):
    rel = np.abs(response / model - 1)
    dphase = np.degrees(np.abs(np.angle(response / model)))
    return rel, dphase


def test_measured_frf_with_friction_matches_the_linearized_model_at_the_lowest_lines():
    """With the residual Coulomb friction and noise, 0.1-1 Hz matches the model with the friction's
    best linear approximation at the measured motor velocities (linearize.coulomb_equivalent_damping).

    Joint 1 at its smallest inertia is the hardest case: friction dominates its low-frequency
    response. Tolerances: the realizations' spread puts the estimate's standard deviation at
    2-7 % on these lines (est.rel_std), so 12 % (about 2 sigma) per line, 5 % in the median.
    The Schroeder-phase measurement this replaces was 55 % and 85 degrees off at 0.1 Hz here.
    """
    p = load_params()
    arm = build_arm(p)
    q0 = choose_configurations(arm, 1, 8, seed=1)[0]
    m = measure_joint(1, params=p, poses=q0[None], seed=1)
    est, v = m.estimates[0], m.motor_velocity_rms_rad_s[0]
    low = est.freq_hz <= 1.0 + 1e-9
    assert est.freq_hz[0] == pytest.approx(0.1) and low.sum() == 10
    assert v[0] > 2 * p.coulomb_velocity_rad_s  # the friction is far from linear at this motion
    g = measured_frf(arm, p, q0, 1, measurement_drives(arm, p, q0, 1), est.freq_hz[low], motor_velocity_rms_rad_s=v)
    rel, dphase = _low_band_errors(est.response[low], g)
    assert np.median(rel) < 0.05 and rel.max() < 0.12 and dphase.max() < 5.0
    phase = np.degrees(np.angle(est.response[low]))
    assert np.all((phase < -90.0) & (phase > -180.0))


# (median, per-line max) relative error and max phase error (deg) over 0.1-1 Hz. Joints 1-4 are
# excited with 20-30x their residual Coulomb friction: the realizations' spread is 1-7 % there,
# and the joint-1 test above shows 12 % / 5 deg covers it (8 deg: joint 2's stiffest pose). The
# wrist (0.15-0.4 Nm rms against 0.04-0.05 Nm of friction, more would move it by > 0.2 rad) is
# friction-dominated below 1 Hz and keeps 10-15 % (one sigma) of distortion per line (joint 7:
# 3.75x its friction, the most).
LOW_BAND_TOLERANCE = {1: (0.05, 0.12, 8.0), 2: (0.05, 0.12, 8.0), 3: (0.05, 0.15, 8.0), 4: (0.05, 0.12, 8.0),
                      5: (0.15, 0.30, 15.0), 6: (0.15, 0.30, 15.0), 7: (0.20, 0.40, 20.0)}


def test_bundled_frfs_match_the_linearized_model_at_the_lowest_lines():
    """Every bundled configuration, 0.1-1 Hz, against the linearized arm at its recorded pose and
    motor velocity rms (metadata): the lowest lines are as trustworthy as the band above.

    Tolerances: LOW_BAND_TOLERANCE. The phase must lie between -180 and -90 deg (a mass with
    viscous friction; the wrist, friction-dominated near -95 deg, within its 20 deg), and
    |G(0.1 Hz)| must not grow with the inertia (within 5 %) where it varies over 5x (joints 1-3).
    The Schroeder-phase data this replaces had -41 deg and the same |G(0.1 Hz)| at every inertia.
    """
    p = load_params()
    arm = build_arm(p)
    for joint in range(1, 8):
        frf = load_frf(joint)
        median_tol, max_tol, phase_tol = LOW_BAND_TOLERANCE[joint]
        low_mag = []
        for c in frf.configs:
            q0 = configurations.pose(frf, c.name)
            v = np.array(frf.metadata[f"motor_velocity_rms.{c.name}"].split(), dtype=float)
            low = c.freq_hz <= 1.0 + 1e-9
            g = measured_frf(arm, p, q0, joint, measurement_drives(arm, p, q0, joint), c.freq_hz[low],
                             motor_velocity_rms_rad_s=v)
            rel, dphase = _low_band_errors(c.response[low], g)
            where = f"joint {joint} {c.name}"
            assert np.median(rel) < median_tol, (where, rel.round(3))
            assert rel.max() < max_tol, (where, rel.round(3))
            assert dphase.max() < phase_tol, (where, dphase.round(1))
            phase = np.degrees(np.angle(c.response[low]))
            model_phase = np.degrees(np.angle(g))
            assert np.all((model_phase < -90.0) & (model_phase > -180.0)), (where, model_phase.round(1))
            if joint <= 4:
                assert np.all((phase < -90.0) & (phase > -180.0)), (where, phase.round(1))
            low_mag.append(abs(c.response[0]))
        if max(frf.thetas) > 5 * min(frf.thetas):  # joints 1-3; the others' inertia varies < 2x
            mags = np.array(low_mag)[np.argsort(frf.thetas)]
            assert np.all(np.diff(mags) < 0.05 * mags[:-1]), (joint, mags.round(4))
