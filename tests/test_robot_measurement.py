"""FRF measurement: multisine, periodic estimate, and the identity with the linearized model."""

import numpy as np
import pytest
import scipy.signal

from fjrtune.robot.estimate import detect_period, periodic_frf
from fjrtune.robot.linearize import closed_loop_poles, locked_resonances_hz, measured_frf
from fjrtune.robot.measurement import MeasurementOptions, choose_configurations, measure_joint, measurement_drives
from fjrtune.robot.model import build_arm
from fjrtune.robot.multisine import schroeder_multisine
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


@pytest.fixture(scope="module")
def joint3_measurement():
    """Joint 3 at its largest-inertia pose, no Coulomb friction, noise or quantization."""
    p = load_params().with_values(coulomb_friction_nm=np.zeros(7), torque_noise_nm=np.zeros(7),
                                  motor_counts_per_rev=0, link_counts_per_rev=0)
    arm = build_arm(p)
    q0 = choose_configurations(arm, 3, 8, seed=3)[-1]
    m = measure_joint(3, params=p, poses=q0[None], options=MeasurementOptions(n_periods=2, n_lines=120))
    return p, arm, q0, m


def test_measured_frf_matches_linearized_model(joint3_measurement):
    """Small motions: the simulated measurement equals the linearized arm's FRF (ZOH + delay included)."""
    p, arm, q0, m = joint3_measurement
    est = m.estimates[0]
    bank = measurement_drives(arm, p, q0, 3)
    g_lin = measured_frf(arm, p, q0, 3, bank, est.freq_hz)
    band = (est.freq_hz >= 0.5) & (est.freq_hz <= 50.0)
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
