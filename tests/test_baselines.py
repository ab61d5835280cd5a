"""Baselines: the eq.-1 model fit, the heuristic lead design and the model-based design.

Reference plants are docs/method.md eq. 1 with known parameters; closed loops are checked against
python-control (margins of the loop's frequency response, the delay applied exactly as
e^{-j w Td}, no Pade approximation) and by an independent Nyquist count on a dense grid.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from fjrtune.solver.analysis import analyze
from fjrtune.solver._baselines import heuristic, model_based, nominal_config
from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver._model_fit import JointModel, detect_modes, fit_joint_model
from fjrtune.solver.specs import Spec

TWO_PI = 2 * np.pi
# The paper's experiment: g_m = 2, phi_m = 28.955 deg gives sigma = 1, r_m = 0.5 (docs/method.md).
PAPER_SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3)
# The same with a second-order roll-off of W_T from 40 Hz, so that |L| has to roll off inside the
# 0.1-100 Hz data band (without it a synthesized design may leave |L| > 1 at the band's top).
ROLLOFF_SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3, n=2, tau_s=1.0 / (2 * np.pi * 40.0))
DATA_TOP_HZ = 100.0

# A two-mode joint: anti-resonance/resonance pairs 18/25 Hz and 60/75 Hz, one 1 kHz sample of delay.
TWO_MODE = JointModel(
    J_kgm2=0.05,
    B_nms_per_rad=0.02,
    modes=((TWO_PI * 18, 0.05, TWO_PI * 25, 0.04), (TWO_PI * 60, 0.03, TWO_PI * 75, 0.05)),
    delay_s=1e-3,
)
FIT_FREQ_HZ = np.geomspace(0.5, 200.0, 300)


def family() -> tuple[list[JointModel], FRFData]:
    """Four configurations: J spans 10x (0.01 -> 0.1 kg m^2), the resonance moves 30 -> 10 Hz
    (anti-resonance at 0.65 of it), one sample of delay at 1 kHz; 300 log points 0.1-100 Hz."""
    inertia = np.geomspace(0.01, 0.1, 4)
    f_res = np.array([30.0, 20.0, 14.0, 10.0])
    plants = [JointModel(j, 0.01, ((TWO_PI * 0.65 * f, 0.05, TWO_PI * f, 0.05),), 1e-3) for j, f in zip(inertia, f_res)]
    freq = np.geomspace(0.1, 100.0, 300)
    frf = FRFData.from_arrays(
        freq, np.column_stack([p.evaluate(TWO_PI * freq) for p in plants]), thetas=list(inertia), metadata={"ts_s": "0.001"}
    )
    return plants, frf


def rational_tf(plant: JointModel) -> control.TransferFunction:
    """The delay-free part of eq. 1 as a python-control transfer function."""
    num, den = np.array([1.0]), np.array([plant.J_kgm2, plant.B_nms_per_rad, 0.0])
    for w_a, eta_a, w_n, eta_n in plant.modes:
        num = np.polymul(num, (w_n**2 / w_a**2) * np.array([1.0, 2 * eta_a * w_a, w_a**2]))
        den = np.polymul(den, [1.0, 2 * eta_n * w_n, w_n**2])
    return control.tf(num, den)


def true_loop(plant: JointModel, controller: Controller, omega: np.ndarray) -> np.ndarray:
    """L(j w) from python-control's frequency responses of the rational plant and the controller,
    times the exact delay e^{-j w Td}."""
    g = control.frequency_response(rational_tf(plant), omega).complex
    c = control.frequency_response(controller.to_tf(), omega).complex
    return g * c * np.exp(-1j * omega * plant.delay_s)


def true_unstable_poles(plant: JointModel, controller: Controller) -> int:
    """Closed-loop RHP poles by the argument principle on 1 + L along w in (0, inf), independent of
    fjrtune.analysis: with m open-loop poles at s = 0 (one in the plant, B > 0) and none in the
    RHP, Z = (m pi/2 - Delta arg(1 + L)) / pi over a grid that starts far below every corner."""
    omega = np.geomspace(1e-6, 1e5, 400_000)
    f = 1.0 + plant.evaluate(omega) * controller.evaluate(omega)
    phase = np.unwrap(np.angle(f))
    m = 1 + controller.boundary_poles()
    z = (m * np.pi / 2 - (phase[-1] - phase[0])) / np.pi
    assert abs(z - round(z)) < 0.05, f"winding not close to an integer: {z}"
    return int(round(z))


def check_on_true_plants(plants: list[JointModel], controller: Controller, spec: Spec, rel_tol: float = 0.02) -> None:
    """Margins, |T| and stability on the true plants: python-control's margins of the loop's
    frequency response (4000 points), margin circle and |T| on 40000 points, Nyquist count."""
    top = 1e4 if controller.ts_s is None else math.pi / controller.ts_s * 0.999
    for p in plants:
        omega = np.geomspace(1e-2, top, 4000)
        gms, pms, *_ = control.stability_margins(control.frd(true_loop(p, controller, omega), omega), returnall=True)
        # The margin circle (centre -sigma, radius r_m) implies g_m and phi_m (docs/method.md eqs. 8-10):
        # every negative-real-axis crossing lies left or right of the circle, every unit-circle
        # crossing is at least phi_m away from -1 (python-control reports 180 + phase unwrapped:
        # wrap it to (-180, 180]).
        far_side = 1.0 / (spec.sigma + spec.r_m)
        assert all(gm >= spec.gm * (1 - rel_tol) or gm <= far_side * (1 + rel_tol) for gm in gms), gms
        pms = np.abs(np.remainder(np.asarray(pms) + 180.0, 360.0) - 180.0)
        assert pms.size > 0 and np.min(pms) >= spec.pm_deg * (1 - rel_tol), pms
        omega = np.geomspace(1e-2, top, 40_000)
        L = true_loop(p, controller, omega)
        assert np.min(np.abs(L + spec.sigma)) - spec.r_m >= -rel_tol * spec.r_m
        T = np.abs(L / (1 + L))
        assert np.max(T) <= spec.mt * (1 + rel_tol)
        band = omega <= TWO_PI * DATA_TOP_HZ  # W_T is specified where there is data
        assert np.max(np.abs(spec.w_t(omega[band])) * T[band]) <= 1 + rel_tol
        if controller.ts_s is None:
            assert true_unstable_poles(p, controller) == 0


# ---------------------------------------------------------------- model fit (eq. 1)


def test_evaluate_matches_python_control() -> None:
    # reference: python-control's frequency response of the same rational function, times e^{-j w Td}
    omega = TWO_PI * FIT_FREQ_HZ
    expected = control.frequency_response(rational_tf(TWO_MODE), omega).complex * np.exp(-1j * omega * 1e-3)
    np.testing.assert_allclose(TWO_MODE.evaluate(omega), expected, rtol=1e-10)
    # each mode factor is 1 at DC: at w = 0.1 rad/s, |G (J s^2 + B s)| = prod |factor| = 1 - O((w/w_a)^2),
    # (0.1/113)^2 < 1e-6
    s = 1j * np.array([0.1])
    np.testing.assert_allclose(np.abs(TWO_MODE.evaluate(s.imag) * (0.05 * s**2 + 0.02 * s)), 1.0, rtol=1e-5)


def assert_parameters(fit: JointModel, true: JointModel, rtol_j: float, rtol_b: float, rtol_w: float, rtol_eta: float, atol_delay_s: float) -> None:
    np.testing.assert_allclose(fit.J_kgm2, true.J_kgm2, rtol=rtol_j)
    np.testing.assert_allclose(fit.B_nms_per_rad, true.B_nms_per_rad, rtol=rtol_b)
    assert len(fit.modes) == len(true.modes)
    got, ref = np.array(fit.modes), np.array(true.modes)
    np.testing.assert_allclose(got[:, [0, 2]], ref[:, [0, 2]], rtol=rtol_w)
    np.testing.assert_allclose(got[:, [1, 3]], ref[:, [1, 3]], rtol=rtol_eta)
    np.testing.assert_allclose(fit.delay_s, true.delay_s, atol=atol_delay_s)


def test_fit_recovers_noise_free_plant() -> None:
    # reference: the parameters of TWO_MODE; noise-free data must give them back to solver precision
    config = FRFConfig("two-mode", FIT_FREQ_HZ, TWO_MODE.evaluate(TWO_PI * FIT_FREQ_HZ))
    fit = fit_joint_model(config)
    assert_parameters(fit, TWO_MODE, 1e-6, 1e-5, 1e-6, 1e-5, 1e-9)
    assert fit.fit_error < 1e-8


def test_fit_with_one_percent_noise() -> None:
    # reference: TWO_MODE's parameters; 1% relative complex noise (seeded) leaves J and the mode
    # frequencies within 1%, damping within 10%, B (weakly seen: B/J is below the band) within 10%,
    # the delay within 2% of one sample; the residual is the noise level itself (~1% RMS).
    rng = np.random.default_rng(7)
    noise = 0.01 * (rng.standard_normal(FIT_FREQ_HZ.size) + 1j * rng.standard_normal(FIT_FREQ_HZ.size)) / np.sqrt(2)
    config = FRFConfig("noisy", FIT_FREQ_HZ, TWO_MODE.evaluate(TWO_PI * FIT_FREQ_HZ) * (1 + noise))
    fit = fit_joint_model(config)
    assert_parameters(fit, TWO_MODE, 1e-2, 0.1, 1e-2, 0.1, 2e-5)
    assert 0.005 < fit.fit_error < 0.015


def test_fit_with_given_mode_count() -> None:
    # n_modes=1 on a one-mode plant (the lightest family member, 19.5/30 Hz) gives it back;
    # n_modes=0 leaves only the rigid body and a large error; more than 3 modes is refused.
    plants, frf = family()
    fit = fit_joint_model(frf.configs[0], n_modes=1)
    assert_parameters(fit, plants[0], 1e-6, 1e-4, 1e-6, 1e-4, 1e-9)
    rigid = fit_joint_model(frf.configs[0], n_modes=0)
    assert rigid.modes == () and rigid.fit_error > 0.1
    with pytest.raises(ValueError, match="n_modes=4"):
        fit_joint_model(frf.configs[0], n_modes=4)


def test_detect_modes_on_family() -> None:
    # reference: the family's resonances 30, 20, 14, 10 Hz and anti-resonances at 0.65 of them;
    # the grid (300 log points over 3 decades) spaces points 2.3% apart, the estimate is a grid point
    plants, frf = family()
    for plant, config in zip(plants, frf.configs):
        modes = detect_modes(config)
        assert len(modes) == 1
        np.testing.assert_allclose(modes[0][2], plant.modes[0][2], rtol=0.025)
        np.testing.assert_allclose(modes[0][0], plant.modes[0][0], rtol=0.025)


def test_joint_model_refuses_bad_parameters() -> None:
    with pytest.raises(ValueError, match="inertia J=-1"):
        JointModel(-1.0, 0.0)
    with pytest.raises(ValueError, match="damping ratios"):
        JointModel(1.0, 0.0, ((10.0, 1.5, 20.0, 0.1),))


# ---------------------------------------------------------------- heuristic baseline


def test_heuristic_meets_margins_on_family() -> None:
    plants, frf = family()
    result = heuristic(frf, PAPER_SPEC)
    assert result.method == "heuristic" and result.model is None
    c = result.controller
    assert c.ts_s is None and c.num.size <= 3 and c.den.size <= 3
    for a in analyze(c, frf, PAPER_SPEC):
        assert a.stable
        assert a.circle_distance >= 0
        assert a.peak_t <= PAPER_SPEC.mt
    # crossover below the lowest resonance (10 Hz on the heaviest configuration)
    assert "lowest resonance 10.2 Hz" in result.notes
    assert analyze(c, frf, PAPER_SPEC)[3].crossover_hz < 10.0 / 3
    check_on_true_plants(plants, c, PAPER_SPEC)


def test_heuristic_discrete_structure() -> None:
    plants, frf = family()
    structure = Structure(ts_s=1e-3)
    result = heuristic(frf, PAPER_SPEC, structure)
    c = result.controller
    assert c.variable == "z" and c.ts_s == 1e-3
    assert "Tustin" in result.notes
    check_on_true_plants(plants, c, PAPER_SPEC)
    # and on the true plants' responses up to the Nyquist frequency, by analyze
    freq = np.geomspace(0.01, 499.0, 5000)
    dense = FRFData.from_arrays(freq, np.column_stack([p.evaluate(TWO_PI * freq) for p in plants]))
    for a in analyze(c, dense, PAPER_SPEC, plant_integrators=1):
        assert a.stable and a.circle_distance >= -0.01


def test_heuristic_with_integrator() -> None:
    # A PID with filter, its PI zero a decade below crossover (0.1 Hz, the band edge): the Nyquist
    # test on the data follows it below the band with the plant's asymptote, so the rules find one
    # for |T| <= 1.3 as well as for 1.8; both checked on the true plants.
    plants, frf = family()
    structure = Structure(integrator=True)
    for spec in (PAPER_SPEC, Spec(gm=2.0, pm_deg=28.955, mt=1.8)):
        c = heuristic(frf, spec, structure).controller
        assert c.boundary_poles() == 1
        check_on_true_plants(plants, c, spec)


def test_heuristic_impossible_cases_raise() -> None:
    _, frf = family()
    with pytest.raises(ValueError, match="qn=0"):
        heuristic(frf, PAPER_SPEC, Structure(qn=0, qd=2))
    # |alpha U| <= 1 with alpha = 1000 would need a controller gain far below anything stabilizing
    with pytest.raises(ValueError, match=r"\|alpha U\| peaks"):
        heuristic(frf, Spec(gm=2.0, pm_deg=28.955, mt=1.3, alpha=1e3), Structure(qn=1, qd=1))


def test_nominal_config_choice() -> None:
    _, frf = family()
    # thetas 0.01, 0.0215, 0.0464, 0.1: the lower of the two middle values
    assert nominal_config(frf).name == "c1"
    plain = FRFData(tuple(FRFConfig(n, c.freq_hz, c.response) for n, c in zip("abcde", frf.configs + frf.configs[:1])))
    assert nominal_config(plain).name == "c"


# ---------------------------------------------------------------- model baseline (needs synthesis.synthesize)


def test_model_baseline_meets_spec_on_nominal_only() -> None:
    plants, frf = family()
    spec = ROLLOFF_SPEC
    result = model_based(frf, spec)
    assert result.method == "model"
    assert result.model is not None and result.model.fit_error < 1e-6
    np.testing.assert_allclose(result.model.J_kgm2, plants[1].J_kgm2, rtol=1e-6)  # fitted to 'c1'
    analyses = {a.name: a for a in analyze(result.controller, frf, spec)}

    def wt_peak(a):
        return float(np.max(np.abs(spec.w_t(TWO_PI * a.freq_hz) * a.T)))

    nominal = analyses["c1"]
    assert nominal.stable
    assert nominal.circle_distance >= -1e-3
    assert wt_peak(nominal) <= 1 + 1e-3
    check_on_true_plants([plants[1]], result.controller, spec, rel_tol=0.01)
    # the paper's point: designed on one configuration, it misses the others (the lightest one here,
    # with 2.15x less inertia than the nominal, sees more loop gain: |W_T T| about 2.5 on 'c0')
    others = [a for name, a in analyses.items() if name != "c1"]
    assert any((not a.stable) or a.circle_distance < 0 or wt_peak(a) > 1.1 for a in others)


def test_model_baseline_discrete_structure() -> None:
    plants, frf = family()
    spec = ROLLOFF_SPEC
    result = model_based(frf, spec, Structure(ts_s=1e-3), nominal="c2")
    c = result.controller
    assert c.variable == "z" and c.ts_s == 1e-3
    np.testing.assert_allclose(result.model.J_kgm2, plants[2].J_kgm2, rtol=1e-6)
    a = analyze(c, frf, spec)[2]
    # designed in s, then Tustin: the warping near 100 Hz costs a few percent of the W_T bound
    assert a.stable and a.circle_distance >= 0
    assert np.max(np.abs(spec.w_t(TWO_PI * a.freq_hz) * a.T)) <= 1.05


def test_model_baseline_keeps_the_model_data_and_its_points(monkeypatch) -> None:
    # a second design on the same data (a multi-start's next search) reuses the model's FRF data and
    # the descent's points made of it, and gives the very same controller
    from fjrtune.solver import _baselines
    from fjrtune.solver._loop_data import LoopData

    _, frf = family()
    first = model_based(frf, PAPER_SPEC)
    kept = [v for k, v in nominal_config(frf).derived.items() if k[0] == "model data"]
    assert len(kept) == 1 and kept[0].source == "model fitted to 'c1'"
    built = []
    monkeypatch.setattr(LoopData, "build", classmethod(lambda cls, *a, **k: built.append(a) or pytest.fail("built again")))
    again = model_based(frf, PAPER_SPEC)
    assert built == []
    np.testing.assert_array_equal(again.controller.num, first.controller.num)
    np.testing.assert_array_equal(again.controller.den, first.controller.den)
    assert again.notes == first.notes
    # other metadata (what the model's data carries): other model data
    monkeypatch.undo()
    other = FRFData(frf.configs, {"ts_s": "0.002"})
    model_based(other, PAPER_SPEC)
    assert len([k for k in nominal_config(frf).derived if k[0] == "model data"]) == 2
    assert _baselines.MODEL_GRID_POINTS == kept[0].configs[0].freq_hz.size


@pytest.mark.parametrize("structure", [Structure(), Structure(integrator=True), Structure(qn=3, qd=3, ts_s=1e-3)])
def test_heuristic_passing_steps_are_those_of_the_scores(structure) -> None:
    # the heuristic returns the first step that passes the screen of every configuration and
    # analyze: the steps found configuration by configuration must be exactly those whose score
    # over all configurations passes, on every try
    from fjrtune.solver import _baselines, _spec_check

    _, frf = family()
    w_res, _, heavy = _baselines._resonance_and_heaviest(frf, structure)
    n_lead = structure.qn - int(structure.integrator)
    for spec in (PAPER_SPEC, Spec(gm=2.5, pm_deg=40.0, mt=1.1, alpha=0.02)):
        abs_w_t = [np.abs(spec.w_t(c.omega_rad_s)) for c in frf.configs]
        tries = passed = 0
        order = list(range(len(frf.configs)))
        for *_, unit, gains in _baselines._tries(structure, spec, w_res, heavy, n_lead):
            unit = _baselines._to_structure(unit, structure)
            want = np.flatnonzero(_baselines._gain_scores(frf, spec, unit, gains) >= -_spec_check.SPEC_TOL)
            got = _baselines._passing_steps(frf, spec, unit, gains, abs_w_t, order)
            np.testing.assert_array_equal(got, want)
            tries, passed = tries + 1, passed + (want.size > 0)
        assert tries > 10 and passed > 0
