"""Property tests of the synthesis on random plant families (issue 8, point 4: "a claim that is tested").

Each case draws a family from a fixed numpy seed (fjrtune.solver.plants.random_family: two- and
three-mass joints with 0-3 samples of delay, 3-8 configurations, 5x-400x inertia spread, 1 % noise;
or a sampled type-0 flexible transmission for a discrete design with an integrator) and a spec with a
given margin-circle centre sigma in [1, 1.3], designs with fjrtune.solver.design.design, and asserts

- fjrtune's zeta >= 0.99 x the best zeta that the paper's formulation (fjrtune.solver._reference)
  reaches, as a valid result (stable and within the spec on the data), from the same starts
  (every start of a multi-start, ``result.starts``; the one start ``result.initial`` without them);
- the design is stable and meets every spec on the true model (fjrtune.solver._true_plant_check.true_check:
  python-control closed-loop poles, dense grid, tolerance for the 1 % noise and the grid).

sigma reaches 1.3 because a synthesis that drops sigma from its linearized margin constraint is the
same at sigma = 1 (issue 8: that mutation passed every earlier test, whose specs had sigma = 1 or
1.025, and cut zeta from 13.5 to 4.2 rad/s at sigma = 1.19). The larger sweep of the same kind is
benchmarks/bench_ratio.py.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from fjrtune.solver.controller import Controller
from fjrtune.solver.design import DesignError, DesignOptions, design
from fjrtune.solver.plants import FlexibleJoint, random_family, random_spec
from fjrtune.solver._reference import synthesize_reference
from fjrtune.solver.specs import Spec
from fjrtune.solver._true_plant_check import closed_loop_margin, nyquist_unstable_count, tolerant_activities, true_check

# Issue 8, point 4: fjrtune's zeta is at least this fraction of the best valid reference zeta.
RATIO = 0.99
# Small grids keep the module near its ~60 s budget (issue 8); benchmarks/bench_ratio.py runs 150+.
N_FREQ = 100
TS_S = 0.001  # the drive's sample time (1 kHz, DesignOptions' default)

# (kind, seed, controller order, integrator, sigma): orders 2-4, sigma from 1 to 1.3 (issue 8);
# type-0 plants get discrete designs with an integrator. Seeds whose families have 3 configurations
# (the cheapest; the benchmark takes any), chosen before their outcome was known.
CASES = [
    ("two_mass", 11, 2, True, 1.3),
    ("two_mass", 30, 3, False, 1.0),
    ("three_mass", 11, 2, False, 1.19),
    ("three_mass", 14, 4, True, 1.1),
    ("type0", 11, 2, True, 1.25),
    ("type0", 14, 3, True, 1.0),
]


def _problem(kind: str, seed: int, order: int, integrator: bool, sigma: float):
    rng = np.random.default_rng(seed)
    plants, frf = random_family(rng, kind, n_freq=N_FREQ, ts_s=TS_S)
    spec = random_spec(rng, frf, sigma=sigma)
    # budget_s: every start runs to convergence however loaded the machine, so the result does
    # not depend on timing (the default 10 s budget is for interactive use)
    options = DesignOptions(spec=spec, order=order, integrator=integrator, discrete=kind == "type0", ts_s=TS_S, budget_s=600.0)
    return plants, frf, spec, options


def _case_id(case) -> str:
    c = case.values if hasattr(case, "values") else case
    return f"{c[0]}-seed{c[1]}-order{c[2]}"


@pytest.mark.parametrize("kind, seed, order, integrator, sigma", CASES, ids=[_case_id(c) for c in CASES])
def test_reaches_reference_and_holds_on_true_model(kind, seed, order, integrator, sigma):
    plants, frf, spec, options = _problem(kind, seed, order, integrator, sigma)
    np.testing.assert_allclose(spec.sigma, sigma, rtol=1e-12)  # eq. 9 inverted in random_spec
    try:
        d = design(frf, options)
    except DesignError as exc:
        pytest.fail(f"fjrtune found no design for {kind} seed {seed} (order {order}): {exc}")
    result = d.synthesis
    starts = [s.initial for s in getattr(result, "starts", None) or [] if s.initial is not None] or [result.initial]
    # the same start descended with other step caps is one start for the reference
    starts = list({(tuple(c.num), tuple(c.den)): c for c in starts}.values())
    # design() bounds continuous poles below half the drive's Nyquist frequency (solver/design.py).
    refs = [synthesize_reference(frf, spec, options.structure, s, max_pole_rad_s=0.5 * np.pi / TS_S) for s in starts]
    valid = [r.zeta_rad_s for r in refs if r.valid]
    assert valid, f"no valid reference result from {len(starts)} start(s): {[r.violations[:2] for r in refs]}; the case tests no ratio"
    best = max(valid)
    check = true_check(d.controller, plants, spec, frf, noise=0.01)  # the families' 1 % noise
    failures = []
    if not d.zeta_rad_s >= RATIO * best:
        failures.append(f"fjrtune zeta {d.zeta_rad_s:.4g} rad/s is {d.zeta_rad_s / best:.4f} x the reference's {best:.4g}")
    if not check.ok:
        failures.append(f"on the true model: {check.violations}")
    assert not failures, f"{kind} seed {seed} order {order} sigma {sigma}: " + "; ".join(failures)


def test_spec_generator_covers_sigma_and_valid_circles():
    # sigma = (g_m^2 - 1) / (2 g_m (g_m cos phi_m - 1)) (eq. 9, solver/specs.py) hits the asked value
    # for any g_m in [2, 4]; Spec refuses invalid circles, so constructing it is the check.
    _, frf = random_family(np.random.default_rng(0), "two_mass", n_freq=20)
    for k, sigma in enumerate(np.linspace(1.0, 1.3, 7)):
        spec = random_spec(np.random.default_rng(k), frf, sigma=sigma)
        np.testing.assert_allclose(spec.sigma, sigma, rtol=1e-12)
        assert 2.0 <= spec.gm <= 4.0


def test_families_are_what_they_say():
    # 3-8 configurations, 5x-400x inertia spread (issue 8), modes moving down as the inertia grows,
    # type 0 with unit DC gain for the transmission (flexible_transmission's design).
    for seed in range(4):
        for kind in ("two_mass", "three_mass", "type0"):
            plants, frf = random_family(np.random.default_rng(seed), kind, n_freq=30)
            assert 3 <= len(plants) <= 8
            spread = float(frf.metadata["spread"])
            assert spread <= 400 * (1 + 1e-9)
            if kind == "type0":
                np.testing.assert_allclose(plants[0].evaluate(np.array([1e-6])), 1.0, rtol=1e-6)
                assert all(p.integrators == 0 for p in plants)
            else:
                assert 5 * (1 - 1e-9) <= spread
                first = [p.modes[0][2] for p in plants]
                assert np.all(np.diff(first) < 0)
                assert all(len(p.modes) == (1 if kind == "two_mass" else 2) for p in plants)
                assert all(0 <= p.delay_s <= 3 * TS_S + 1e-15 for p in plants)


def test_tolerant_activities_are_the_worst_case_over_the_disc():
    # tolerant_activities' closed forms against brute force: the minimum over |delta| = tol (the rim,
    # where the extremes of these moduli lie) of each check for L (1 + delta).
    rng = np.random.default_rng(1)
    spec = Spec(gm=3.0, pm_deg=45.0, mt=1.3, alpha=0.5)
    L = 1.5 * (rng.standard_normal(40) + 1j * rng.standard_normal(40))
    c = rng.standard_normal(40) + 1j * rng.standard_normal(40)
    w = np.geomspace(1.0, 100.0, 40)
    tol = rng.uniform(0.0, 0.9, 40)
    got = tolerant_activities(c, L, spec, w, tol)
    lp = L[:, None] * (1 + tol[:, None] * np.exp(1j * np.linspace(0, 2 * np.pi, 20001))[None, :])
    brute = {
        "margin": spec.r_m / np.abs(lp + spec.sigma),
        "T": np.abs(spec.w_t(w))[:, None] * np.abs(lp / (1 + lp)),
        "U": spec.alpha * np.abs(c[:, None] / (1 + lp)),
    }
    for name, values in brute.items():
        np.testing.assert_allclose(got[name][1], values.min(axis=1), rtol=1e-5)
        np.testing.assert_allclose(got[name][0], tolerant_activities(c, L, spec, w, 0.0)[name][1], rtol=1e-12)


def test_closed_loop_margin_flips_at_the_gain_margin():
    # A lead controller on a delayed rigid body: python-control's gain margin of the exact frequency
    # response (the delay as exp(-j w T), no Pade) is where the Pade closed loop turns unstable.
    plant = FlexibleJoint(0.5, 0.01, ((2 * np.pi * 8.0, 0.05, 2 * np.pi * 12.0, 0.05),), delay_s=0.003)
    lead = Controller(np.array([1 / 10.0, 1.0]) * 200.0, [1 / 100.0, 1.0])
    w = np.geomspace(1.0, 1e4, 2000)
    gm, _, _, _ = control.margin(control.frd(lead.evaluate(w) * plant.evaluate(w), w))
    assert np.isfinite(gm) and gm > 1
    for factor, stable in ((0.97, True), (1.03, False)):
        k = Controller(lead.num * gm * factor, lead.den)
        assert (closed_loop_margin(k, plant, 2 * np.pi * 3.0) < 0) == stable
        # the fallback for loops beyond every Pade approximant: Nyquist with the exact delay
        assert (nyquist_unstable_count(k, plant, 2 * np.pi * 3.0) == 0) == stable
    # Discrete: the sampled type-0 transmission, exact delay in z, against the same rule.
    plants, _ = random_family(np.random.default_rng(0), "type0", n_freq=20)
    p = plants[0]
    integral = Controller([0.05, 0.0], [1.0, -1.0], p.ts_s)
    wd = np.linspace(1e-3, np.pi / p.ts_s, 4000)
    gm_d, _, _, _ = control.margin(control.frd(integral.evaluate(wd) * p.evaluate(wd), wd))
    for factor, stable in ((0.97, True), (1.03, False)):
        k = Controller(integral.num * gm_d * factor, integral.den, p.ts_s)
        assert (closed_loop_margin(k, p) < 0) == stable
