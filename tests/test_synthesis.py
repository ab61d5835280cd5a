"""Synthesis: every iterate meets the spec on every data point, zeta never falls, the result
stabilizes the true plants that produced the data, and it reaches the paper formulation's zeta."""

from __future__ import annotations

import dataclasses
import re

import control
import numpy as np
import pytest

from fjrtune.solver.analysis import analyze
from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver.frf import FRFData
from fjrtune.solver._loop_data import MIN_POLE_DAMPING, LoopData
from fjrtune.solver.plants import FlexibleJoint, benchmark_family
from fjrtune.solver._reference import synthesize_reference
from fjrtune.solver.specs import Spec
from fjrtune.solver.synthesis import _violated_peaks, synthesize

# The paper's margins (docs/method.md): g_m = 2, phi_m = 28.955 deg -> sigma = 1, r_m = 0.5.
PAPER_SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3)


@pytest.fixture(scope="module")
def family():
    return benchmark_family(n_freq=150)


@pytest.fixture(scope="module")
def result(family):
    _, frf = family
    return synthesize(frf, PAPER_SPEC, Structure())


def _true_closed_loop_max_real(controller: Controller, plant: FlexibleJoint) -> float:
    """Largest real part of the closed-loop poles with the true plant; the delay as a 6th-order Pade
    approximant (exact to well above the 100 Hz band at 2 ms)."""
    num, den = control.pade(plant.delay_s, 6)
    loop = control.series(controller.to_tf(), plant.tf(), control.tf(num, den))
    return float(np.max(control.feedback(loop, 1).poles().real))


def _spec_activity(controller: Controller, frf: FRFData, spec: Spec) -> float:
    """Largest left/right ratio of the margin circle and |W_T T| <= 1 over all data points."""
    worst = 0.0
    for a in analyze(controller, frf, spec):
        w = 2 * np.pi * a.freq_hz
        worst = max(worst, float(np.max(spec.r_m / np.abs(a.L + spec.sigma))), float(np.max(np.abs(spec.w_t(w) * a.T))))
    return worst


def _random_case(kind: str, seed: int, order: int, integrator: bool, *, n_freq: int = 100, discrete: bool = False, **spec_kwargs):
    """A random plant family of fjrtune.solver.plants (1 ms drive), its random spec and the
    controller structure: (true plants, FRF, spec, structure)."""
    from fjrtune.solver.design import DesignOptions
    from fjrtune.solver.plants import random_family, random_spec

    rng = np.random.default_rng(seed)
    plants, frf = random_family(rng, kind, n_freq=n_freq, ts_s=0.001)
    spec = random_spec(rng, frf, **spec_kwargs)
    return plants, frf, spec, DesignOptions(spec=spec, order=order, integrator=integrator, discrete=discrete, ts_s=0.001).structure


def test_converges_with_paper_margins(result):
    assert result.feasible and result.status == "converged"
    assert result.zeta_rad_s > 2 * result.history[0].zeta_rad_s


def test_every_iterate_meets_spec_and_zeta_never_decreases(family, result):
    _, frf = family
    zetas = [h.zeta_rad_s for h in result.history]
    assert np.all(np.diff(zetas) >= 0)
    for h in result.history:
        # inner approximation: no tolerance beyond float rounding
        assert _spec_activity(h.controller, frf, PAPER_SPEC) <= 1 + 1e-9
        assert all(a.stable for a in analyze(h.controller, frf, PAPER_SPEC))


def test_zeta_is_min_of_w_abs_one_plus_l(family, result):
    # |zeta/(jw) S| <= 1 everywhere <=> zeta <= w |1 + L|; the reported zeta is the tight one.
    _, frf = family
    values = [np.min(2 * np.pi * a.freq_hz * np.abs(1 + a.L)) for a in analyze(result.controller, frf)]
    np.testing.assert_allclose(result.zeta_rad_s, min(values), rtol=1e-9)


def test_stabilizes_true_plants(family, result):
    plants, _ = family
    for p in plants:
        assert _true_closed_loop_max_real(result.controller, p) < 0


def test_binding_constraints_are_reported(result):
    assert result.binding, "an optimum has at least the S-constraint binding"
    assert any(b.constraint == "S" for b in result.binding)
    assert all(0.98 <= b.activity <= 1 + 1e-9 for b in result.binding)


def test_reaches_paper_formulation_zeta():
    # The paper's gamma iteration on every frequency (fjrtune.solver._reference), same start.
    _, frf = benchmark_family(n_freq=80)
    ours = synthesize(frf, PAPER_SPEC)
    _, ref_zeta, _ = synthesize_reference(frf, PAPER_SPEC, initial=ours.initial, max_iterations=30)
    assert ours.zeta_rad_s >= ref_zeta * (1 - 1e-3)


def test_integrator_option(family):
    plants, frf = family
    spec = Spec(gm=2.0, pm_deg=28.955, mt=1.5)
    r = synthesize(frf, spec, Structure(integrator=True))
    assert r.feasible
    assert r.controller.boundary_poles() == 1
    assert abs(r.controller.den[-1]) == 0.0
    assert _spec_activity(r.controller, frf, spec) <= 1 + 1e-9
    for p in plants:
        assert _true_closed_loop_max_real(r.controller, p) < 0


def test_discrete_synthesis_on_sampled_plant():
    # A plant sampled with ZOH at 1 kHz (python-control c2d), one sample of computation delay: the
    # FRF is the discrete plant on the unit circle; the controller is tuned in z directly.
    ts = 0.001
    plant = FlexibleJoint(1.0, 0.05, ((2 * np.pi * 12, 0.03, 2 * np.pi * 20, 0.05),))
    gd = control.c2d(plant.tf(), ts, "zoh") * control.tf([1], [1, 0], ts)
    freq = np.geomspace(0.1, 200.0, 200)
    z = np.exp(2j * np.pi * freq * ts)
    frf = FRFData.from_arrays(freq, gd(z), names=["sampled"])
    spec = Spec(gm=2.0, pm_deg=30.0, mt=1.3)
    r = synthesize(frf, spec, Structure(ts_s=ts))
    assert r.feasible and r.controller.ts_s == ts
    assert _spec_activity(r.controller, frf, spec) <= 1 + 1e-9
    cl = control.feedback(r.controller.to_tf() * gd, 1)
    assert np.max(np.abs(cl.poles())) < 1.0


def test_impossible_spec_gives_diagnosis_not_exception(family):
    _, frf = family
    r = synthesize(frf, Spec(gm=2.0, pm_deg=28.955, mt=1.3, alpha=1e6))
    assert not r.feasible and r.controller is None
    assert "|W_U U| <= 1" in r.diagnosis


def test_inadmissible_initial_controller_is_refused(family):
    _, frf = family
    huge = Controller([1e9, 1e9], [1.0, 1.0])
    r = synthesize(frf, PAPER_SPEC, initial=huge)
    assert not r.feasible
    assert "initial controller is not admissible" in r.diagnosis


def test_user_initial_controller_is_improved(family, result):
    _, frf = family
    r = synthesize(frf, PAPER_SPEC, initial=result.history[1].controller)
    assert r.feasible and r.zeta_rad_s >= result.history[1].zeta_rad_s


def test_start_missing_a_tighter_spec_is_backed_off_in_gain(family, result):
    # A slider step from the last design: the optimum for M_t = 1.3 misses M_t = 1.25. Lowering its
    # gain in 3 % steps (solver.initial.BACKOFF_FACTORS) keeps most of its zeta; the start must be
    # the first such factor that is admissible, found here independently from the analysis.
    from fjrtune.solver._loop_data import TOP_LOOP_GAIN

    _, frf = family
    tight = Spec(gm=2.0, pm_deg=28.955, mt=1.25)
    prev = result.controller
    assert _spec_activity(prev, frf, tight) > 1.0

    def admissible(c: Controller) -> bool:
        an = analyze(c, frf, tight)
        top_ok = all(abs(a.L[-1]) <= TOP_LOOP_GAIN for a in an)
        return all(a.stable for a in an) and top_ok and _spec_activity(c, frf, tight) <= 1.0

    k = next(k for k in range(1, 31) if admissible(Controller(prev.num * 0.97**k, prev.den)))
    r = synthesize(frf, tight, initial=prev)
    assert r.feasible
    np.testing.assert_allclose(r.initial.num, prev.num * 0.97**k, rtol=1e-12)
    np.testing.assert_allclose(r.initial.den, prev.den, rtol=1e-12)
    assert r.history[0].zeta_rad_s > 0.8 * result.zeta_rad_s
    zetas = [h.zeta_rad_s for h in r.history]
    assert np.all(np.diff(zetas) >= 0)
    for h in r.history:
        assert _spec_activity(h.controller, frf, tight) <= 1 + 1e-9


def test_start_outside_the_spec_is_restored_by_convex_steps(family, result, monkeypatch):
    # Without the gain back-off, a start at twice the optimum's gain (stabilizing, the T bound
    # missed by a factor ~3) must be brought inside the spec by the convex restore steps.
    from fjrtune.solver import initial

    _, frf = family
    start = Controller(result.controller.num * 2.0, result.controller.den)
    assert all(a.stable for a in analyze(start, frf, PAPER_SPEC))
    assert _spec_activity(start, frf, PAPER_SPEC) > 2.0
    monkeypatch.setattr(initial, "BACKOFF_FACTORS", np.array([]))
    r = synthesize(frf, PAPER_SPEC, initial=start)
    assert r.feasible
    assert _spec_activity(r.initial, frf, PAPER_SPEC) <= 1 + 1e-9
    ratio = r.initial.num / start.num * start.den[0] / r.initial.den[0]
    assert np.ptp(ratio) > 1e-3 * np.max(np.abs(ratio)), "the restore changes the shape, not only the gain"
    zetas = [h.zeta_rad_s for h in r.history]
    assert np.all(np.diff(zetas) >= 0)


# ---- stability by construction, constraint generation, multi-start (issue 8) ---------------------

# Landau's flexible transmission benchmark (Landau, Rey, Karimi, Voda, Franco, "A flexible
# transmission system as a benchmark for robust digital control", European Journal of Control 1,
# 1995): ts = 0.05 s, G(z) = z^-2 B(z^-1) / A(z^-1) at 0 %, 50 % and 100 % load. Type 0.
FT_TS_S = 0.05
FT_MODELS = {
    "0%": ([0.28261, 0.50666], [1.0, -1.41833, 1.58939, -1.31608, 0.88642]),
    "50%": ([0.10276, 0.18123], [1.0, -1.99185, 2.20265, -1.84083, 0.89413]),
    "100%": ([0.06408, 0.10407], [1.0, -2.09679, 2.31962, -1.93353, 0.87129]),
}
# The benchmark spec for it: g_m 2, phi_m 28.955 deg (sigma 1, r_m 0.5), M_t 1.5, alpha 0.316, n 1.
FT_SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.5, alpha=0.316, n=1)


def _ft_tf(name: str) -> control.TransferFunction:
    b, a = FT_MODELS[name]
    return control.tf(np.r_[0.0, b], np.r_[a, 0.0], FT_TS_S)  # z^-2 (b0 + b1 z^-1) / A(z^-1)


@pytest.fixture(scope="module")
def ft_frf():
    freq = np.linspace(0.02, 10.0, 150)  # up to the Nyquist frequency 10 Hz
    z = np.exp(2j * np.pi * freq * FT_TS_S)
    return FRFData.from_arrays(freq, np.column_stack([_ft_tf(n)(z) for n in FT_MODELS]), names=list(FT_MODELS))


def test_discrete_order_4_with_integrator_keeps_every_iterate_stable(ft_frf):
    # The case: the old iteration moved the controller's poles out of the unit circle from
    # the first iterate on (|z| = 3.4, 1.1, ...) and fell back to the start. Every iterate must now
    # have its free poles strictly inside the unit circle and pass the Nyquist test, and the result
    # must stabilize the true plants (python-control, exact in z).
    st = Structure(qn=5, qd=4, integrator=True, ts_s=FT_TS_S)
    r = synthesize(ft_frf, FT_SPEC, st)
    assert r.feasible and r.status == "converged" and not r.warnings
    assert r.zeta_rad_s > 2 * r.history[0].zeta_rad_s
    for h in r.history:
        assert h.controller.unstable_poles() == 0, f"iterate {h.iteration}: poles {np.abs(h.controller.poles())}"
        assert all(a.stable for a in analyze(h.controller, ft_frf, FT_SPEC))
    for name in FT_MODELS:
        cl = control.feedback(r.controller.to_tf() * _ft_tf(name), 1)
        assert np.max(np.abs(cl.poles())) < 1.0, name


def test_continuous_order_4_keeps_every_iterate_stable(family):
    # Positive coefficients no longer imply stable roots beyond order 2: the denominator condition
    # must hold them in the left half plane at every iterate.
    plants, frf = family
    r = synthesize(frf, PAPER_SPEC, Structure(qn=4, qd=4))
    assert r.feasible and r.status == "converged"
    for h in r.history:
        assert h.controller.unstable_poles() == 0
    for p in plants:
        assert _true_closed_loop_max_real(r.controller, p) < 0


def test_constraint_generation_reaches_the_all_points_optimum(family):
    # With g_m 4 and phi_m 50 deg the circle's centre is sigma = 15 / (32 cos 50deg - 8) = 1.19 (docs/method.md
    # eq. 9), so a linearization that dropped sigma would not meet the circle at this zeta. A small
    # working set grown by the exact check must reach what every point in the subproblem reaches.
    _, frf = family
    spec = Spec(gm=4.0, pm_deg=50.0, mt=1.3)
    assert spec.sigma == pytest.approx(1.19, abs=0.01)
    small = synthesize(frf, spec, points_per_config=6)
    full = synthesize(frf, spec, initial=small.initial, points_per_config=150)
    assert small.status == full.status == "converged"
    assert small.zeta_rad_s == pytest.approx(full.zeta_rad_s, rel=2e-3)
    assert any(h.solves > 1 for h in small.history), "the exact check added points and solved again"
    ref = synthesize_reference(frf, spec, initial=small.initial, max_iterations=30)
    ref_zeta = ref[1] if isinstance(ref, tuple) else ref.zeta_rad_s
    assert small.zeta_rad_s >= 0.99 * ref_zeta
    circle = min(float(np.min(np.abs(a.L + spec.sigma))) for a in small.analysis)
    assert circle >= spec.r_m * (1 - 1e-6)


def test_rejected_iterates_are_reported_never_converged(family, monkeypatch, capsys, tmp_path):
    # Make the final Nyquist verification reject every iterate but the start: the result must be
    # the start, with status 'rejected', a diagnosis and a warning, and fjrtune synth must say so.
    from fjrtune.app.cli import main
    from fjrtune.solver import synthesis

    _, frf = family
    from fjrtune.solver.design import _max_pole_rad_s

    # the automatic start as fjrtune synth finds it (the drive's pole bound at its default ts)
    first = synthesize(frf, PAPER_SPEC, max_pole_rad_s=_max_pole_rad_s(0.001)).history[0].controller
    real = synthesis.analyze

    def reject_all_but_the_start(controller, *args, **kwargs):
        out = real(controller, *args, **kwargs)
        if controller.num.shape != first.num.shape or not np.allclose(controller.num, first.num, rtol=1e-9):
            out = [dataclasses.replace(a, stable=False, closed_loop_unstable_poles=2) for a in out]
        return out

    monkeypatch.setattr(synthesis, "analyze", reject_all_but_the_start)
    r = synthesize(frf, PAPER_SPEC, max_pole_rad_s=_max_pole_rad_s(0.001))
    assert r.feasible and r.status == "rejected"
    assert r.warnings and "rejected the last" in r.diagnosis
    assert r.zeta_rad_s == pytest.approx(r.history[0].zeta_rad_s)
    # the CLI's multi-start, run in this process so that the patch applies to every start
    from fjrtune.solver import multistart

    monkeypatch.setattr(multistart, "_get_pool", lambda: None)
    path = tmp_path / "f.csv"
    frf.to_csv(path)
    main(["synth", str(path), "--gm", "2", "--pm", "28.955", "-o", str(tmp_path / "g.json")])
    captured = capsys.readouterr()
    out = captured.out + captured.err
    assert "(rejected)" in out and "warning: the Nyquist test on the data rejected" in out, out
    assert "(converged)" not in out


def test_constraint_generation_adds_the_worst_point_of_each_violated_stretch():
    # By hand: configuration 0 has the violated stretches [1..4] (worst -4 at 4, a wiggle with a
    # local minimum -3 at 2 that must not count) and [6]; configuration 1 starts a new stretch at 7
    # although 6 and 7 are neighbours in the array, and 9 is another one.
    slack = np.array([1.0, -1.0, -3.0, -2.0, -4.0, 1.0, -1.0, -0.5, 2.0, -1.0])
    config = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(np.flatnonzero(_violated_peaks(slack, config)), [4, 6, 7, 9])
    assert not _violated_peaks(np.ones(5), np.zeros(5, dtype=int)).any()


def test_a_start_with_poles_at_the_damping_bound_can_move():
    # A start clamped to the damping bound (the model-based baseline's poles, damping exactly
    # MIN_POLE_DAMPING): the ray of the denominator condition must not pass through its poles, or
    # D_c = 0 there and the exact check rejects every step (two_mass seed 100 stayed at its start's
    # zeta). Known answer: half its damping, angle pi/2 + arcsin(0.05).
    _, frf = benchmark_family(n_freq=40)
    structure = Structure(integrator=True)
    loop = LoopData.build(frf, structure)
    wn = 2 * np.pi * 50.0
    start = Controller([1.0, 2.0, 1.0], np.polymul([1.0 / wn**2, 2 * MIN_POLE_DAMPING / wn, 1.0], [1.0, 0.0]))
    x = loop.coefficients(start)
    np.testing.assert_allclose(loop.pole_angle(x), 0.5 * np.pi + np.arcsin(0.5 * MIN_POLE_DAMPING), rtol=1e-9)
    # a little more damping than the bound keeps the bound
    start = Controller([1.0, 2.0, 1.0], np.polymul([1.0 / wn**2, 2.2 * MIN_POLE_DAMPING / wn, 1.0], [1.0, 0.0]))
    np.testing.assert_allclose(loop.pole_angle(loop.coefficients(start)), 0.5 * np.pi + np.arcsin(MIN_POLE_DAMPING), rtol=1e-12)


def test_gain_back_off_finds_the_first_admissible_factor_beyond_its_first_chunk(family, result):
    # back_off_gain screens the factors a few at a time (initial._BACKOFF_CHUNK): at 1.4 times the
    # optimum's gain the first admissible factor lies beyond the first chunk, and must be the one a
    # factor-by-factor assessment finds.
    from fjrtune.solver import initial
    from fjrtune.solver.initial import BACKOFF_FACTORS, assess, back_off_gain

    _, frf = family
    loop = LoopData.build(frf, Structure(), between=0.025)
    start = Controller(result.controller.num * 1.4, result.controller.den)
    found = back_off_gain(loop, PAPER_SPEC, start)
    assert found is not None
    k = next(k for k, f in enumerate(BACKOFF_FACTORS) if assess(loop, PAPER_SPEC, Controller(start.num * f, start.den)).admissible)
    assert k >= initial._BACKOFF_CHUNK
    assert found[1] == BACKOFF_FACTORS[k]


def test_stability_rows_left_out_of_the_subproblem_still_hold():
    # The low-frequency extension's rows Re(conj(P_c) P) > 0 enter the subproblem by constraint
    # generation (all but every LOW_STRIDE-th). From the heuristic baseline's discrete controller
    # on this type-0 family (the property tests' type0 seed 11) steps take ~100 of them below the
    # margin; every iterate must still hold every row and meet the spec, and the result stabilize.
    from fjrtune.solver._baselines import heuristic
    _, frf, spec, structure = _random_case("type0", 11, 2, True, discrete=True, sigma=1.25)
    loop = LoopData.build(frf, structure, between=0.025)
    _, base = loop.stability_rows(np.ones(loop.n_params))
    assert np.count_nonzero(~base) > 0
    r = synthesize(frf, spec, structure, heuristic(frf, spec, structure).controller, max_pole_rad_s=0.5 * np.pi / 0.001)
    assert r.feasible and len(r.history) > 2
    for prev, h in zip(r.history, r.history[1:]):
        x_c, x = loop.coefficients(prev.controller), loop.coefficients(h.controller)
        assert np.all(loop.stability_rows(x_c)[0][~base] @ x > 0)
        assert _spec_activity(h.controller, frf, spec) <= 1 + 1e-6
    assert all(a.stable for a in r.analysis)


def test_a_subproblem_clarabel_cannot_solve_is_reported(family, monkeypatch):
    # Clarabel failed on many discrete order-3 and order-4 subproblems with an integrator when they
    # were solved in powers of z (the type-0 family of fjrtune.solver.plants, seed 102); rarely
    # since LoopData.solver_basis, and whether it does depends on the data and the solver's
    # version. So the failure is made certain here: Clarabel gets two interior-point iterations,
    # which no subproblem solves in, and SCS, the last resort, stands in for every one. The result
    # has to say so. (Each subproblem goes to fjrtune.solver._ipm first, Clarabel only when that
    # does not solve it: it gets two iterations too.)
    from fjrtune.solver import _conic as conic, _ipm

    monkeypatch.setattr(conic, "_CLARABEL_ATTEMPTS", ({"max_iter": 2},))
    monkeypatch.setattr(_ipm, "MAX_ITER", 2)
    _, frf = family
    r = synthesize(frf, PAPER_SPEC, Structure(), max_iterations=4)
    said = [w for w in r.warnings if w.startswith("Clarabel could not solve")]
    assert len(said) == 1
    failed, total = (int(v) for v in re.search(r"could not solve (\d+) of (\d+) subproblems", said[0]).groups())
    by_scs = int(re.search(r"solved (\d+) of them", said[0]).group(1))
    # every subproblem failed in Clarabel; the iterations' records count their own
    assert failed == total >= sum(h.solves for h in r.history[1:]) >= 1
    assert all("SCS" in h.status for h in r.history[1:])
    assert sum(h.status.startswith("optimal") for h in r.history[1:]) <= by_scs <= failed


def test_no_last_resort_warning_when_clarabel_solves_every_subproblem(result):
    assert all("SCS" not in h.status for h in result.history)
    assert not any(w.startswith("Clarabel could not solve") for w in result.warnings)


def test_a_pole_pair_on_the_damping_ray_does_not_stop_the_descent():
    # tests/test_synthesis_property.py's three_mass seed 14 (order 4, integrator, sigma 1.1),
    # from the model-based baseline's controller (its coefficients below, as an earlier version
    # designed it, so that the test does not move with the baseline's own synthesis): its descent put
    # a pole pair on its damping ray (0.05, half the start's) in the first iteration and then
    # stopped at zeta 22.97 rad/s, every step rejected (in an earlier version), while the
    # paper's formulation reached 25.56 from the same start. With the roots counted and the rows
    # taken against roots moved in from the boundary it reaches 25.99 (measured); 25 is asked.
    _, frf, spec, structure = _random_case("three_mass", 14, 4, True, sigma=1.1)
    start = Controller(np.array([907274207.1822963, 129195504873.98605, 983905434732.7855, 1172520984525.8394, 736716662666.4884]),
                       np.array([1.0, 716.8887338963586, 9869604.39775419, 887338855.2373375, 4913240633.366959, 0.0]))
    r = synthesize(frf, spec, structure, start, max_pole_rad_s=0.5 * np.pi / 0.001)
    assert r.feasible and r.zeta_rad_s >= 25.0, [h.zeta_rad_s for h in r.history]
    assert all(a.stable for a in r.analysis)


def test_a_start_on_a_root_rows_bound_does_not_stop_the_descent():
    # benchmarks/bench_ratio.py's three_mass seed 102 (order 4), from the model-based baseline's
    # controller (coefficients below, as an earlier version designed it): a pole of the start lies
    # beyond the pole bound, so its root row is held at the start's own level, and a step that
    # missed that row by a solver tolerance (~1e-9 of the row) was cut to nothing. At d0f3e5c the
    # descent stopped there at zeta 40.00 rad/s (three steps of length 0, measured); it reached
    # 67.57 then. (Its poles are not moved in to the bound, as the next tests' start's are: moved,
    # no lower gain brings it inside the spec, so it is taken as it is.) With a tolerance of zero
    # the descent now stops at 31.71 rad/s, three steps of length 0, and with it reaches 67.57
    # (both measured); the design holds on the true plants.
    from fjrtune.solver._true_plant_check import true_check

    plants, frf, spec, structure = _random_case("three_mass", 102, 4, False)
    start = Controller(np.array([1253520.145976614, 1503223485.9242558, 62061239445.44992, 2753730178526.0522, 3628244436525.366]),
                       np.array([1.0, 3141.59264805131, 5993835.882379585, 34218548.29018869, 4276742536.798787]))
    r = synthesize(frf, spec, structure, start, max_pole_rad_s=0.5 * np.pi / 0.001)
    assert r.feasible and r.zeta_rad_s >= 60.0, [h.zeta_rad_s for h in r.history]
    assert all(a.stable for a in r.analysis)
    assert true_check(r.controller, plants, spec, frf, noise=0.01).ok


# benchmarks/bench_ratio.py's two_mass seed 104 (order 3): the model-based baseline's controller as
# designed by an earlier version, a pole pair at 3129 rad/s, damping 0.1004, beyond design()'s pole bound
# (half the drive's Nyquist frequency, 1571 rad/s), on the edge of its damping region.
_SEED104_MODEL = Controller(np.array([82432.70069648964, 54161307.90438481, 21637358943.18569, 13595153584.7343]),
                            np.array([1.0, 749.6252195105534, 9869604.398044776, 1186948489.1906211]))


def test_every_stability_row_holds_at_the_point_it_is_taken_at():
    # A pole pair exactly on the damping ray (where descents put them whenever the damping limits
    # zeta): the rows at the boundary points nearest its roots are zero at x_c up to rounding,
    # half of them slightly negative (seen at -1e-4 against a row norm of 1e6 in a descent from
    # that start, in an earlier version). Their bound was half their value at x_c, which for a negative
    # value lies above it: x_c was outside its own subproblem, no point of a step but its end held
    # the rows, and that descent stopped at 8.362 rad/s after three steps of length 0. Every
    # row's bound is now at most its value at x_c, and the exact check accepts x_c.
    from fjrtune.solver import synthesis as syn

    _, frf, spec, structure = _random_case("two_mass", 104, 3, False)
    loop = LoopData.build(frf, structure)
    x0 = loop.coefficients(_SEED104_MODEL)
    disc, angle = loop.pole_disc(x0), loop.pole_angle(x0 / np.linalg.norm(x0))  # the descent's region
    rng = np.random.default_rng(1)
    at_zero = 0
    for _ in range(30):
        pole = rng.uniform(300.0, 3000.0) * np.exp(1j * angle)  # on the ray
        den = np.real(np.poly([pole, np.conj(pole), -rng.uniform(20.0, 300.0)]))
        x = loop.coefficients(Controller(_SEED104_MODEL.num, den))
        x = x / np.linalg.norm(x)
        lin = syn._linear_rows(loop, spec, x, disc, angle)
        values = lin["stab"] @ x
        at_zero += int(np.any(values <= 0))
        assert np.all(values >= lin["stab_lower"])
        assert syn._global_ok(loop, lin, loop.root_rows(x), x)
    assert at_zero > 0, "no row at zero: the case tests nothing"


def test_a_start_with_poles_beyond_the_bound_has_them_moved_in():
    # From that start the descent held the pair at its own level (the root rows) and ended with it
    # at 2542 rad/s, damping 0.1: the multi-start's winner, zeta 32.64 rad/s, was unstable on the
    # true plants (fjrtune.solver._true_plant_check.true_check; bench_ratio.py at 150 lines, measured). The start's
    # poles beyond the bound are now moved in to it (their damping and the low-frequency gain
    # kept); the root rows then hold the coefficients at that start's level, which keeps every
    # iterate's poles within 1 % of the bound (Fujiwara's bound on the coefficients is not tight;
    # 0.43 % measured).
    plants, frf, spec, structure = _random_case("two_mass", 104, 3, False)
    bound = 0.5 * np.pi / 0.001
    moved = structure.poles_within(_SEED104_MODEL, bound)
    np.testing.assert_allclose(np.abs(np.roots(moved.den)).max(), bound, rtol=1e-9)
    w = np.array([1e-3, 1e-2])  # far below every pole: the gain is kept
    np.testing.assert_allclose(np.abs(moved.evaluate(w)), np.abs(_SEED104_MODEL.evaluate(w)), rtol=1e-6)
    r = synthesize(frf, spec, structure, _SEED104_MODEL, max_pole_rad_s=bound)
    assert r.feasible
    for h in r.history:
        assert np.abs(np.roots(h.controller.den)).max() <= bound * 1.01, h


def test_a_denominator_that_leaves_its_region_between_grid_points_gets_rows_there():
    # The same start (its pair moved in to the bound): from the second iteration on, the steps'
    # free denominators leave the damping ray's region between two points of the boundary grid.
    # Cut by the exact check instead, the steps were 0.915, 0.005, 0.005, 0.005 of their length
    # and the descent ended at 7.86 rad/s (measured, the escape rows switched off). With the
    # denominator's rows at the boundary points nearest the escaped roots added and the
    # subproblem solved again, every step is whole: 9.20 rad/s in 5 iterations (measured).
    plants, frf, spec, structure = _random_case("two_mass", 104, 3, False)
    r = synthesize(frf, spec, structure, _SEED104_MODEL, max_pole_rad_s=0.5 * np.pi / 0.001)
    steps = [(h.zeta_rad_s, h.step) for h in r.history[1:]]
    assert r.feasible and r.zeta_rad_s >= 9.0 and len(steps) <= 8, steps
    assert all(step == 1.0 for _, step in steps), steps
    assert all(a.stable for a in r.analysis)


def test_clarabel_in_scaled_coordinates_stands_in_before_scs():
    # A type0 family of fjrtune.solver.plants (seed 112), discrete order 4 with the integrator:
    # on 32 of the 42 subproblems of this descent Clarabel stopped in both of its attempts and
    # its retry in coordinates whose columns have unit norm solved them (fjrtune.solver._conic.solve;
    # 14 iterations end on such a solve), so SCS, slow and less accurate, is not needed and no
    # warning is given (measured after the spec extension below the data; before it seed 100 showed
    # this, SCS standing in on 4 subproblems).
    _, frf, spec, structure = _random_case("type0", 112, 4, True, n_freq=60, discrete=True)
    r = synthesize(frf, spec, structure, max_pole_rad_s=0.5 * np.pi / 0.001)
    statuses = [h.status for h in r.history]
    assert any(s.endswith("(scaled)") for s in statuses), statuses
    assert not any("SCS" in s for s in statuses) and not any(w.startswith("Clarabel could not solve") for w in r.warnings)
    assert r.feasible and all(a.stable for a in r.analysis)


def test_the_reference_keeps_its_poles_in_the_region_between_boundary_samples():
    # benchmarks/bench_ratio.py's two_mass seed 100 (order 2, integrator), from the model start
    # (coefficients below, as an earlier version designed it): the reference holds the damping ray's
    # rows on samples of the ray, and its step put the pole pair between two samples at damping
    # 1e-4 (at 500 Hz), reaching 22.17 rad/s against fjrtune's 21.80. Its
    # steps are now checked on the roots, as fjrtune's are.
    _, frf, spec, structure = _random_case("two_mass", 100, 2, True)
    start = Controller(np.array([410276993.84171045, 526366730.21114933, 330725970.55996495]),
                       np.array([1.0, 628.350116527601, 9869604.400857685, 0.0]))
    ref = synthesize_reference(frf, spec, structure, start, max_pole_rad_s=0.5 * np.pi / 0.001)
    assert ref.valid
    loop = LoopData.build(frf, structure)
    x0 = loop.coefficients(start) / np.linalg.norm(loop.coefficients(start))
    x = loop.coefficients(ref.controller) / np.linalg.norm(loop.coefficients(ref.controller))
    assert loop.denominator_stays_stable(x0, x, loop.pole_disc(x0), loop.pole_angle(x0))
    free = np.roots(ref.controller.den[:-1])  # the integrator's root left out
    ray_damping = np.sin(loop.pole_angle(x0) - 0.5 * np.pi)  # 0.05 here: half the start's 0.1
    assert np.min(-free.real / np.abs(free)) >= ray_damping * (1 - 1e-9)


def _working_set_by_sorting(act, work, forced):
    """The working set as its definition reads: per configuration, the points sorted by priority
    (generated 3, line peaks 1 + min(a, 1), other lines min(a, 1), between the lines -1), ties in
    index order, the first per_config of them, returned in index order."""
    lines = np.flatnonzero(work.loop.line)
    ci = work.loop.config_index
    out = {}
    for name, a in act.items():
        pri = np.full(a.size, -1.0)
        al = a[lines]
        same = ci[lines[1:]] == ci[lines[:-1]]
        peak = np.ones(al.size, dtype=bool)
        peak[1:] &= ~same | (al[1:] >= al[:-1])
        peak[:-1] &= ~same | (al[:-1] >= al[1:])
        pri[lines] = np.minimum(al, 1.0) + peak
        pri[forced[name]] = 3.0
        kept = []
        for c in range(ci.max() + 1):
            idx = np.flatnonzero(ci == c)
            order = sorted(idx, key=lambda k: (-pri[k], k))
            kept += order[:work.per_config[name]]
        out[name] = np.array(sorted(kept), dtype=int)
    return out


def test_working_set_keeps_each_configurations_points_nearest_binding(family):
    """_working_set selects by each configuration's cap-th key (np.partition) instead of sorting
    every point: the same points as sorting them, on generated activities with many ties
    (activities rounded to 0.1, many at or above 1) and generated points, for per-configuration
    caps from 0 to the whole configuration."""
    from fjrtune.solver.synthesis import _Working, _working_set

    _, frf = family
    loop = LoopData.build(frf, Structure(), between=0.02)
    rng = np.random.default_rng(5)
    for trial in range(40):
        work = _Working(loop, PAPER_SPEC, 16, np.zeros((0, loop.n_params)), 0.5, (0.0, 1.0), 0.5 * np.pi)
        for name in work.per_config:
            work.per_config[name] = int(rng.choice([0, 1, 7, 16, 40, int(work.sizes.max())]))
        act = {name: rng.random(loop.omega_rad_s.size) * 1.6 for name in work.names}
        if trial % 2:
            act = {name: np.round(a, 1) for name, a in act.items()}
        forced = {name: rng.random(loop.omega_rad_s.size) < 0.05 for name in work.names}
        got = _working_set(act, work, forced)
        want = _working_set_by_sorting(act, work, forced)
        for name in work.names:
            np.testing.assert_array_equal(got[name], want[name])
