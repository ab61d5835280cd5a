"""Controller (evaluation, Tustin, python-control conversion, poles) and the synthesis Structure.

Reference numbers come from python-control (frequency_response, c2d) or from closed forms.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from fjrtune.solver.controller import Controller, Structure

# A second-order lead-lag with a slow pole, s in rad/s: 40 (s/6 + 1)(s/30 + 1) / ((s/300 + 1)(s/2 + 1)).
LEAD_NUM = 40.0 * np.polymul([1 / 6, 1.0], [1 / 30, 1.0])
LEAD_DEN = np.polymul([1 / 300, 1.0], [1 / 2, 1.0])
OMEGA = np.geomspace(0.1, 3000.0, 400)
TS = 0.001


def lead() -> Controller:
    return Controller(LEAD_NUM, LEAD_DEN)


def test_normalized_and_trimmed():
    c = Controller([0.0, 2.0, 4.0], [0.0, 2.0, 1.0, 0.5])
    np.testing.assert_array_equal(c.num, [1.0, 2.0])
    np.testing.assert_array_equal(c.den, [1.0, 0.5, 0.25])
    assert c.variable == "s" and Controller([1.0], [1.0, 0.5], 0.01).variable == "z"


def test_evaluate_continuous_matches_python_control():
    # Reference: python-control's frequency response of the same transfer function.
    ref = control.frequency_response(control.tf(LEAD_NUM, LEAD_DEN), OMEGA).complex
    np.testing.assert_allclose(lead().evaluate(OMEGA), ref, rtol=1e-12)


def test_evaluate_discrete_matches_python_control():
    num, den = [0.5, -0.3, 0.1], [1.0, -1.2, 0.4]
    w = np.linspace(1.0, np.pi / TS, 300)
    ref = control.frequency_response(control.tf(num, den, TS), w).complex
    np.testing.assert_allclose(Controller(num, den, TS).evaluate(w), ref, rtol=1e-12)


@pytest.mark.parametrize(
    ("num", "den"),
    [
        (LEAD_NUM, LEAD_DEN),
        ([3.0, 1.0], [1.0, 0.0]),  # PI: (3 s + 1)/s, an integrator
        ([2.0, 5.0, 1.0], [1.0, 40.0, 0.0]),  # lead with integrator
        ([7.0], [1.0, 2.0]),  # first-order lag, degree 0/1
    ],
)
def test_tustin_matches_python_control(num, den):
    # Reference: control.c2d(..., 'tustin'), coefficients normalized so that den[0] = 1.
    ref = control.c2d(control.tf(num, den), TS, "tustin")
    d = Controller(num, den).discretize(TS)
    ref_num, ref_den = np.asarray(ref.num[0][0]), np.asarray(ref.den[0][0])
    scale = ref_den[0]
    np.testing.assert_allclose(d.den, ref_den / scale, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(d.num, np.trim_zeros(ref_num / scale, "f"), rtol=1e-10, atol=1e-13)
    assert d.ts_s == TS


def test_prewarped_tustin_matches_python_control_and_is_exact_at_prewarp():
    f_hz = 120.0
    w = 2 * np.pi * f_hz
    d = lead().discretize(TS, prewarp_hz=f_hz)
    # Reference: python-control's Tustin with the same prewarp frequency (rad/s).
    ref = control.c2d(control.tf(LEAD_NUM, LEAD_DEN), TS, "tustin", prewarp_frequency=w)
    np.testing.assert_allclose(d.den, np.asarray(ref.den[0][0]) / ref.den[0][0][0], rtol=1e-10)
    np.testing.assert_allclose(d.num, np.asarray(ref.num[0][0]) / ref.den[0][0][0], rtol=1e-10)
    # Exact match at the prewarp frequency (the bilinear map sends j w to e^{j w Ts} there).
    np.testing.assert_allclose(d.evaluate(np.array([w])), lead().evaluate(np.array([w])), rtol=1e-10)
    # Without prewarping it is not exact there (so the check above can fail).
    plain = lead().discretize(TS).evaluate(np.array([w]))
    assert abs(plain[0] - lead().evaluate(np.array([w]))[0]) > 1e-3 * abs(plain[0])


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"ts_s": 0.0}, "positive"), ({"ts_s": TS, "method": "zoh"}, "tustin"), ({"ts_s": TS, "prewarp_hz": 600.0}, "prewarp"), ({"ts_s": TS, "prewarp_hz": 0.0}, "prewarp")],
)
def test_discretize_bad_arguments(kwargs, words):
    with pytest.raises(ValueError, match=words):
        lead().discretize(**kwargs)
    with pytest.raises(ValueError, match="already discrete"):
        Controller([1.0], [1.0, -0.5], TS).discretize(TS)


@pytest.mark.parametrize("ts", [None, TS])
def test_to_tf_from_tf_round_trip(ts):
    c = Controller([0.25, -1.0 / 3.0, 1e-7], [1.0, -1.5, 0.56], ts)
    tf = c.to_tf()
    assert (tf.dt == ts) if ts is not None else (tf.dt == 0)
    back = Controller.from_tf(tf)
    np.testing.assert_array_equal(back.num, c.num)
    np.testing.assert_array_equal(back.den, c.den)
    assert back.ts_s == c.ts_s


def test_from_tf_rejects_mimo_and_unspecified_dt():
    with pytest.raises(ValueError, match="SISO"):
        Controller.from_tf(control.tf([[[1.0], [1.0]]], [[[1.0, 1.0], [1.0, 2.0]]]))
    with pytest.raises(ValueError, match="sample time"):
        Controller.from_tf(control.tf([1.0], [1.0, 0.5], True))


@pytest.mark.parametrize(
    ("num", "den", "ts", "words"),
    [
        ([1.0, 0.0, 0.0], [1.0, 1.0], None, "improper"),
        ([1.0], [0.0, 0.0], None, "zero"),
        ([np.nan], [1.0, 1.0], None, "finite"),
        ([1.0], [1.0, np.inf], None, "finite"),
        ([1.0], [1.0, 1.0], 0.0, "positive"),
        ([1.0], [1.0, 1.0], -0.001, "positive"),
    ],
)
def test_invalid_controller_raises(num, den, ts, words):
    with pytest.raises(ValueError, match=words):
        Controller(num, den, ts)


@pytest.mark.parametrize(
    ("num", "den", "ts", "boundary", "unstable"),
    [
        ([1.0], [1.0, 3.0, 2.0], None, 0, 0),  # poles -1, -2
        ([1.0], [1.0, 1.0, 0.0], None, 1, 0),  # s (s + 1)
        ([1.0], [1.0, 0.0, 0.0], None, 2, 0),  # s^2
        ([1.0, 1.0], np.polymul([1.0, 0.0], [1.0, -3.0]), None, 1, 1),  # s (s - 3): the integrator not counted as unstable
        ([1.0], np.polymul([1.0, -1.0], [1.0, 2.0]), None, 0, 1),  # (s - 1)(s + 2)
        ([1.0], [1.0, -0.5], TS, 0, 0),  # z = 0.5
        ([1.0], np.polymul([1.0, -1.0], [1.0, -0.5]), TS, 1, 0),  # (z - 1)(z - 0.5)
        ([1.0], np.polymul(np.polymul([1.0, -1.0], [1.0, -1.0]), [1.0, -0.5]), TS, 2, 0),  # (z - 1)^2 (z - 0.5)
        ([1.0], np.polymul([1.0, -1.0], [1.0, -2.0]), TS, 1, 1),  # (z - 1)(z - 2)
        ([1.0], [1.0, 1.5], TS, 0, 1),  # z = -1.5
        ([1.0], [1.0, 0.0], TS, 0, 0),  # z = 0 is not an integrator in z
    ],
)
def test_boundary_and_unstable_poles(num, den, ts, boundary, unstable):
    c = Controller(num, den, ts)
    assert c.boundary_poles() == boundary
    assert c.unstable_poles() == unstable
    assert c.poles().size == len(den) - 1


STRUCTURES = [
    Structure(2, 2),
    Structure(2, 2, integrator=True),
    Structure(3, 2, integrator=True),
    Structure(2, 2, ts_s=TS),
    Structure(3, 2, integrator=True, ts_s=TS),
    Structure(0, 1),
]


@pytest.mark.parametrize("structure", STRUCTURES, ids=lambda s: f"{s.qn}/{s.qd}{'+I' if s.integrator else ''}{' z' if s.ts_s else ' s'}")
def test_structure_round_trip_and_bases(structure):
    rng = np.random.default_rng(3)
    h = rng.uniform(0.5, 2.0, structure.qn + 1)
    t = rng.uniform(0.5, 2.0, structure.qd + 1)
    omega_scale, gain_scale = 2 * np.pi * 15.0, 250.0
    c = structure.controller(h, t, omega_scale, gain_scale)
    assert c.ts_s == structure.ts_s
    assert c.boundary_poles() == int(structure.integrator)
    h2, t2 = structure.coefficients(c, omega_scale, gain_scale)
    # The controller normalizes den[0] = 1, so (h, t) come back up to one common factor.
    k = t[-1] / t2[-1]
    np.testing.assert_allclose(h2 * k, h, rtol=1e-10)
    np.testing.assert_allclose(t2 * k, t, rtol=1e-10)
    # The bases give N and D of the same controller: gain_scale * (bn @ h) / (bd @ t) = C.
    w = np.geomspace(1.0, 0.9 * np.pi / TS, 50)
    bn, bd = structure.bases(w, omega_scale)
    assert bn.shape == (w.size, structure.qn + 1) and bd.shape == (w.size, structure.qd + 1)
    np.testing.assert_allclose(gain_scale * (bn @ h) / (bd @ t), c.evaluate(w), rtol=1e-9)
    assert structure.n_params == structure.qn + structure.qd + 2


def test_structure_continuous_known_answer():
    # Closed form: b = s/10, N = 5 (1 + 2 b) = 5 + s, D = b (1 + b) = s/10 + s^2/100 -> normalized.
    c = Structure(1, 1, integrator=True).controller(np.array([1.0, 2.0]), np.array([1.0, 1.0]), 10.0, 5.0)
    np.testing.assert_allclose(c.num, [100.0, 500.0], rtol=1e-12)
    np.testing.assert_allclose(c.den, [1.0, 10.0, 0.0], rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"qn": 3, "qd": 2}, "improper"),
        ({"qn": 4, "qd": 2, "integrator": True}, "improper"),
        ({"qn": -1, "qd": 2}, "integer >= 0"),
        ({"qn": 1, "qd": 1.5}, "integer >= 0"),
        ({"qn": 1, "qd": 1, "ts_s": 0.0}, "positive"),
    ],
)
def test_invalid_structure_raises(kwargs, words):
    with pytest.raises(ValueError, match=words):
        Structure(**kwargs)


def test_coefficients_rejects_mismatched_controllers():
    with pytest.raises(ValueError, match="continuous"):
        Structure(2, 2, ts_s=TS).coefficients(lead(), 1.0, 1.0)
    with pytest.raises(ValueError, match="no integrator"):
        Structure(2, 2, integrator=True).coefficients(lead(), 1.0, 1.0)
    with pytest.raises(ValueError, match="does not fit"):
        Structure(1, 1).coefficients(lead(), 1.0, 1.0)
