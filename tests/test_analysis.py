"""Analysis on FRF data against python-control on parametric plants.

Reference numbers: control.stability_margins (gain, phase and stability/modulus margins),
control.bandwidth, and the closed-loop poles of control.feedback for the Nyquist verdict; a few
closed forms are noted where they apply.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from fjrtune.solver.analysis import analyze, analyze_config, estimate_integrators, nyquist_unstable_poles
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.plants import FlexibleJoint
from fjrtune.solver.specs import Spec

TWO_PI = 2 * np.pi
OMEGA = np.geomspace(1e-3, 1e4, 40_000)  # dense grid, rad/s


def frf_of(plant: control.TransferFunction, omega: np.ndarray = OMEGA, name: str = "p") -> FRFConfig:
    """FRF data of a parametric plant (python-control frequency response)."""
    return FRFConfig(name, omega / TWO_PI, control.frequency_response(plant, omega).complex)


def ctrl(tf: control.TransferFunction) -> Controller:
    return Controller.from_tf(tf)


# The flexible joint of docs/method.md eq. 1: J = 1.5, B = 0.05, one anti-resonance/resonance pair at
# 20 Hz * sqrt(1/3) / 20 Hz; no delay (so python-control applies exactly).
_WN = TWO_PI * 20.0
JOINT = FlexibleJoint(1.5, 0.05, ((_WN * np.sqrt(0.5 / 1.5), 0.03, _WN, 0.05),))


def joint_lead(k: float) -> control.TransferFunction:
    """k (s/w_z + 1) / ((s/w_p + 1)(s/w_f + 1)): lead 1 -> 10 Hz, filter at 60 Hz."""
    return control.tf([k / (TWO_PI * 1.0), k], np.polymul([1 / (TWO_PI * 10.0), 1.0], [1 / (TWO_PI * 60.0), 1.0]))


G3 = control.tf([1.0], [1.0, 3.0, 2.0, 0.0])  # 1/(s (s + 1)(s + 2))

CASES = {
    # K/(s(s+1)(s+2)): phase crossover at w = sqrt(2) where |L| = K/6, so g_m = 6/K (closed form).
    "G3_K1": (G3, control.tf([1.0], [1.0])),
    "G3_K3": (G3, control.tf([3.0], [1.0])),
    # Flexible joint with a lead: crossover below the resonance (k = 50) and, for k = 200, several
    # gain crossings around the resonance at 132-139 rad/s.
    "joint_k50": (JOINT.tf(), joint_lead(50.0)),
    "joint_k200": (JOINT.tf(), joint_lead(200.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_margins_match_python_control(case):
    plant, c = CASES[case]
    a = analyze_config(ctrl(c), frf_of(plant))
    gm, pm, sm, _, _, _ = control.stability_margins(plant * c)
    assert a.gain_margin == pytest.approx(gm, rel=1e-3)
    assert a.phase_margin_deg == pytest.approx(pm, rel=1e-3)
    assert a.modulus_margin == pytest.approx(sm, rel=1e-3)
    assert a.peak_s == pytest.approx(1.0 / sm, rel=1e-3)
    assert a.stable


def test_margins_closed_form_type_3():
    # g_m = 6/K for K/(s(s+1)(s+2)); K = 1.5 -> 4 (closed form, see CASES).
    a = analyze_config(Controller([1.5], [1.0]), frf_of(G3))
    assert a.gain_margin == pytest.approx(4.0, rel=1e-4)


def test_infinite_gain_margin_when_phase_never_crosses():
    # 1/(s (s + 1)) with a gain: the phase stays above -180 deg, python-control gives gm = inf.
    plant = control.tf([1.0], [1.0, 1.0, 0.0])
    a = analyze_config(Controller([2.0], [1.0]), frf_of(plant))
    gm, pm, _, _, _, _ = control.stability_margins(2.0 * plant)
    assert np.isinf(gm) and np.isinf(a.gain_margin)
    assert a.phase_margin_deg == pytest.approx(pm, rel=1e-3)
    assert a.summary()["gain_margin"] is None


@pytest.mark.parametrize("case", ["G3_K1", "joint_k50", "joint_k200"])
def test_bandwidth_and_peaks_match_python_control(case):
    plant, c = CASES[case]
    a = analyze_config(ctrl(c), frf_of(plant))
    closed = control.feedback(plant * c, 1)
    # control.bandwidth: first frequency where |T| drops 3 dB below its DC value (1 for these type-1 loops).
    assert a.bandwidth_hz == pytest.approx(control.bandwidth(closed) / TWO_PI, rel=1e-3)
    t_ref = control.frequency_response(closed, OMEGA).magnitude
    u_ref = control.frequency_response(control.feedback(c, plant), OMEGA).magnitude
    assert a.peak_t == pytest.approx(np.max(t_ref), rel=1e-9)
    assert a.peak_u == pytest.approx(np.max(u_ref), rel=1e-9)
    np.testing.assert_allclose(a.S + a.T, 1.0, atol=1e-12)


def test_circle_distance():
    # Closed form: g_m = 4, phi_m = 60 deg gives sigma = 15/8, r_m = 13/8 (see test_specs); the
    # constant loop L = 0.5 is at distance |0.5 + 15/8| - 13/8 = 3/4 from the circle.
    spec = Spec(gm=4.0, pm_deg=60.0)
    config = FRFConfig("flat", np.geomspace(1.0, 10.0, 20), np.full(20, 0.5 + 0j))
    a = analyze_config(Controller([1.0], [1.0]), config, spec, plant_integrators=0)
    assert a.circle_distance == pytest.approx(0.75, rel=1e-12)
    assert analyze_config(Controller([1.0], [1.0]), config, plant_integrators=0).circle_distance is None


def true_unstable(loop: control.TransferFunction) -> int:
    """Closed-loop poles in the unstable region, from python-control (the reference)."""
    poles = control.feedback(loop, 1).poles()
    return int(np.sum(poles.real > 1e-9)) if loop.dt == 0 else int(np.sum(np.abs(poles) > 1 + 1e-9))


NYQUIST_CASES = {
    # name: (plant, controller, open-loop unstable plant poles, plant integrators)
    # K/(s(s+1)(s+2)) is stable for K < 6 (Routh); K = 8 and 30 leave two RHP poles.
    "G3_K3": (G3, control.tf([3.0], [1.0]), 0, 1),
    "G3_K8": (G3, control.tf([8.0], [1.0]), 0, 1),
    "G3_K30": (G3, control.tf([30.0], [1.0]), 0, 1),
    # PI controller (integrator in C) on 1/((s+1)(s+2)(s+3)).
    "PI_stable": (control.tf([1.0], [1.0, 6.0, 11.0, 6.0]), control.tf([5.0, 1.0], [1.0, 0.0]), 0, 0),
    "PI_unstable": (control.tf([1.0], [1.0, 6.0, 11.0, 6.0]), control.tf([60.0, 20.0], [1.0, 0.0]), 0, 0),
    # Flexible joint with the lead: stable at k = 50, unstable for a large gain.
    "joint_k50": (JOINT.tf(), joint_lead(50.0), 0, 1),
    "joint_k5000": (JOINT.tf(), joint_lead(5000.0), 0, 1),
    # Open-loop unstable plant 1/(s - 1): C = K stabilizes for K > 1 (closed loop s - 1 + K).
    "unstable_K2": (control.tf([1.0], [1.0, -1.0]), control.tf([2.0], [1.0]), 1, 0),
    "unstable_K05": (control.tf([1.0], [1.0, -1.0]), control.tf([0.5], [1.0]), 1, 0),
    # Unstable with an integrator: 1/(s (s - 1)) with a lead 20 (s + 0.5)/(s + 10).
    "int_unstable_lead": (control.tf([1.0], [1.0, -1.0, 0.0]), control.tf([20.0, 10.0], [1.0, 10.0]), 1, 1),
    "int_unstable_low": (control.tf([1.0], [1.0, -1.0, 0.0]), control.tf([0.5, 0.25], [1.0, 10.0]), 1, 1),
}


@pytest.mark.parametrize("case", sorted(NYQUIST_CASES))
def test_nyquist_verdict_matches_closed_loop_poles(case):
    plant, c, p_unstable, integrators = NYQUIST_CASES[case]
    expected = true_unstable(plant * c)
    a = analyze_config(ctrl(c), frf_of(plant), plant_unstable_poles=p_unstable, plant_integrators=integrators)
    assert a.closed_loop_unstable_poles == expected
    assert a.stable == (expected == 0)
    if p_unstable == 0:
        # The default reads the plant's integrators off the data's slope.
        assert analyze_config(ctrl(c), frf_of(plant)).closed_loop_unstable_poles == expected


def test_case_set_has_both_verdicts():
    # Guard: the cases above include stable and unstable loops of each kind.
    counts = [true_unstable(p * c) for p, c, _, _ in NYQUIST_CASES.values()]
    assert counts.count(0) >= 5 and sum(n > 0 for n in counts) >= 5


TS = 0.01
# Discrete plant: ZOH of 1/(s (s + 1)(s + 2)) at 100 Hz (an integrator at z = 1); its FRF on
# (0, pi/Ts], the top point at the Nyquist frequency.
G3_Z = control.c2d(G3, TS, "zoh")
OMEGA_Z = np.geomspace(1e-3, np.pi / TS, 4000)

DISCRETE_CASES = {
    "K3": control.tf([3.0], [1.0], TS),
    "K8": control.tf([8.0], [1.0], TS),
    # Discrete lead and a discrete PI (integrator 1/(z - 1) in the controller, two in the loop).
    "lead": control.tf([4.0, -3.8], [1.0, -0.6], TS),
    "PI_stable": control.tf([0.2, -0.199], [1.0, -1.0], TS),
    "PI_unstable": control.tf([3.0, -2.9], [1.0, -1.0], TS),
}


@pytest.mark.parametrize("case", sorted(DISCRETE_CASES))
def test_nyquist_verdict_discrete(case):
    c = DISCRETE_CASES[case]
    expected = true_unstable(G3_Z * c)
    config = FRFConfig("z", OMEGA_Z / TWO_PI, control.frequency_response(G3_Z, OMEGA_Z).complex)
    a = analyze_config(ctrl(c), config)
    assert a.closed_loop_unstable_poles == expected
    # Reference margins from python-control on the loop's FRD on the same grid (its 'poly' method
    # is inaccurate for these discrete loops: it gives 78.3 instead of 71.9 deg for "lead").
    if expected == 0:
        gm, pm, sm, _, _, _ = control.stability_margins(control.frd(G3_Z * c, OMEGA_Z))
        assert a.gain_margin == pytest.approx(gm, rel=1e-3)
        assert a.phase_margin_deg == pytest.approx(pm, rel=1e-3)
        assert a.modulus_margin == pytest.approx(sm, rel=1e-3)


def test_discrete_case_set_has_both_verdicts():
    counts = [true_unstable(G3_Z * c) for c in DISCRETE_CASES.values()]
    assert counts.count(0) >= 2 and sum(n > 0 for n in counts) >= 2


def test_discrete_controller_rejects_data_above_nyquist():
    config = frf_of(G3, np.geomspace(0.1, 1000.0, 50))
    with pytest.raises(ValueError, match="Nyquist"):
        analyze_config(Controller([1.0], [1.0, -0.5], TS), config)


def test_nyquist_unstable_poles_vectorized():
    # Columns of one (N, M) call agree with one call per column.
    loops = [(G3 * k, 1) for k in (1.0, 3.0, 8.0, 30.0)]
    L = np.column_stack([control.frequency_response(sys, OMEGA).complex for sys, _ in loops])
    z = nyquist_unstable_poles(L, 0, 1)
    assert list(z) == [nyquist_unstable_poles(L[:, i], 0, 1) for i in range(L.shape[1])] == [0, 0, 2, 2]



def _unwrapped_count(L: np.ndarray, open_loop_unstable: int, integrators: int) -> int:
    """nyquist_unstable_poles' count with the phase change along the data from np.unwrap (what its
    sum of steps, each taken modulo 2 pi where it is pi or more, stands for)."""
    p = np.unwrap(np.angle(1.0 + L))
    along = p[-1] - p[0]
    wrap = lambda a: np.pi - np.remainder(np.pi - a, 2 * np.pi)
    low_arc = -integrators * np.pi + wrap(2 * p[0] + integrators * np.pi)
    return open_loop_unstable - int(np.round((2 * along + low_arc + wrap(-2 * (p[0] + along))) / (2 * np.pi)))


def test_nyquist_unstable_poles_follows_the_unwrapped_phase():
    # curves that wind around -1 several times (steps of pi or more between samples, which only the
    # modulo takes right) and smooth ones: the count is that of the unwrapped phase
    rng = np.random.default_rng(7)
    omega = np.geomspace(0.1, 100.0, 400)
    for trial in range(60):
        k = 10 ** rng.uniform(-1, 2)
        delay = rng.uniform(0.0, 0.3)
        m = int(rng.integers(0, 3))
        L = k * np.exp(-1j * omega * delay) / (1j * omega) ** m / (1 + 1j * omega / rng.uniform(1, 50))
        coarse = L[:: int(rng.integers(1, 8))]
        for curve in (L, coarse, np.column_stack([L, 0.5 * L])):
            got = np.atleast_1d(nyquist_unstable_poles(curve, 0, m))
            want = [_unwrapped_count(c, 0, m) for c in np.atleast_2d(curve.T)]
            assert got.tolist() == want, (trial, k, delay, m)

@pytest.mark.parametrize(
    ("plant", "expected"),
    [
        (control.tf([1.0], [1.0, 0.0]), 1),  # 1/s
        (control.tf([1.0], [1.0, 0.0, 0.0]), 2),  # 1/s^2
        (control.tf([1.0], [1.0, 0.0, 0.0, 0.0]), 3),  # 1/s^3
        (control.tf([1.0], [1.0, 1.0]), 0),  # 1/(s + 1)
        (JOINT.tf(), 1),  # rigid body with viscous damping: 1/(J s^2 + B s), corner at B/J = 0.033 rad/s
    ],
)
def test_estimate_integrators(plant, expected):
    assert estimate_integrators(frf_of(plant, np.geomspace(1e-3, 1e2, 200))) == expected


def test_analyze_all_configurations():
    freq = np.geomspace(0.1, 100.0, 200)
    plants = [FlexibleJoint(j, 0.05, ((_WN * np.sqrt(0.5 / j), 0.03, _WN, 0.05),)) for j in (1.0, 1.5, 3.0)]
    frf = FRFData.from_arrays(freq, np.column_stack([p.evaluate(TWO_PI * freq) for p in plants]), names=["a", "b", "c"])
    c = ctrl(joint_lead(50.0))
    result = analyze(c, frf)
    assert [a.name for a in result] == ["a", "b", "c"]
    for a, p in zip(result, plants):
        np.testing.assert_allclose(a.L, p.evaluate(TWO_PI * freq) * c.evaluate(TWO_PI * freq), rtol=1e-12)
        np.testing.assert_allclose(a.U, c.evaluate(TWO_PI * freq) * a.S, rtol=1e-12)
        assert a.crossover_hz is not None and a.stable
