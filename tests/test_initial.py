"""The lead starts' screen: the prescreen on thinned points keeps every admissible candidate, with
the very figures the screen of every candidate on every point gives, so the starts are the same."""

from __future__ import annotations

import numpy as np
import pytest

from fjrtune.solver import initial
from fjrtune.solver.controller import Structure
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.plants import benchmark_family
from fjrtune.solver.specs import Spec

STRUCTURES = [Structure(qn=2, qd=2), Structure(qn=3, qd=3, integrator=True), Structure(qn=2, qd=2, ts_s=1e-3)]
SPECS = [Spec(gm=2.0, pm_deg=28.955, mt=1.3), Spec(gm=3.0, pm_deg=45.0, mt=1.1, alpha=0.05)]


@pytest.fixture(scope="module")
def frf():
    return benchmark_family(n_freq=120)[1]


def _candidates(loop: LoopData, spec: Spec) -> np.ndarray:
    return initial._lead_candidates(loop, initial._crossovers(loop, spec), None)[1]


@pytest.mark.parametrize("structure", STRUCTURES)
def test_thinned_loop_is_the_loop_at_its_points(frf, structure):
    # the thinned loop must carry every per-point field activities() reads: its activities are
    # the loop's at the kept points (each configuration's top point among them, for the roll-off)
    loop = LoopData.build(frf, structure, between=0.1)
    thin = initial._thinned(loop, 8)
    keep = np.zeros(loop.omega_rad_s.size, dtype=bool)
    keep[::8] = True
    keep[loop.top_index] = True
    np.testing.assert_array_equal(thin.omega_rad_s, loop.omega_rad_s[keep])
    np.testing.assert_array_equal(thin.omega_rad_s[thin.top_index], loop.omega_rad_s[loop.top_index])
    xs = _candidates(loop, SPECS[1])[:40]
    full, part = loop.activities(xs, SPECS[1]), thin.activities(xs, SPECS[1])
    assert full.keys() == part.keys()
    for name in full:
        np.testing.assert_allclose(part[name], full[name][:, keep], rtol=1e-12, atol=0, err_msg=name)


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("spec", SPECS)
def test_prescreen_keeps_every_admissible_candidate_exactly(frf, structure, spec):
    loop = LoopData.build(frf, structure)
    xs = _candidates(loop, spec)
    zetas, peak, worst = initial._screen(loop, spec, xs)
    kept, kept_zetas, kept_peak, kept_worst = initial._screen_admissible(loop, spec, xs)
    # (with none admissible, find_starts screens every candidate on every point for the closest)
    assert set(np.flatnonzero(peak <= 1.0)) <= set(kept)
    assert kept.size < xs.shape[0]  # the prescreen drops some (else it only costs)
    # bit for bit: the starts are chosen by these figures
    np.testing.assert_array_equal(kept_zetas, zetas[kept])
    np.testing.assert_array_equal(kept_peak, peak[kept])
    assert kept_worst == [worst[j] for j in kept]


def test_prescreen_of_a_single_survivor_is_exact(frf):
    # one row is multiplied by BLAS's matrix-vector product, whose last bits differ from the
    # matrix product's: the screen of a lone survivor must still give the whole screen's figures
    loop = LoopData.build(frf, STRUCTURES[0])
    xs = _candidates(loop, SPECS[0])
    zetas, peak, _ = initial._screen(loop, SPECS[0], xs)
    j = int(np.flatnonzero(peak <= 1.0)[0])
    kept, kept_zetas, kept_peak, _ = initial._screen_admissible(loop, SPECS[0], xs[[j, j]][:1])
    assert kept.tolist() == [0]
    assert kept_zetas[0] == zetas[j] and kept_peak[0] == peak[j]


@pytest.mark.parametrize("structure", STRUCTURES)
def test_find_starts_same_as_without_prescreen(frf, structure, monkeypatch):
    loop = LoopData.build(frf, structure)
    spec = SPECS[0]
    got = initial.find_starts(loop, spec)
    monkeypatch.setattr(initial, "PRESCREEN_STRIDE", 1)  # every point: the screen of all candidates
    want = initial.find_starts(LoopData.build(frf, structure), spec)
    assert [(s.name, s.activity, s.note) for s in got] == [(s.name, s.activity, s.note) for s in want]
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.controller.num, b.controller.num)
        np.testing.assert_array_equal(a.controller.den, b.controller.den)


def test_lead_candidates_made_once_per_loop(frf):
    loop = LoopData.build(frf, STRUCTURES[0])
    omega_cs = initial._crossovers(loop, SPECS[0])
    first = initial._lead_candidates(loop, omega_cs, None)
    assert initial._lead_candidates(loop, omega_cs, None) is first
    assert not first[1].flags.writeable
    other = initial._lead_candidates(loop, omega_cs, 1e3)  # another pole bound: made for it
    assert other is not first


def test_unstable_config_counts_configurations_together_as_alone():
    # configurations of equal length are counted in one call; the verdicts are those of one call
    # per configuration, on data with three configurations of one length and one of another (both paths)
    from fjrtune.solver.analysis import nyquist_unstable_poles
    from fjrtune.solver.frf import FRFData

    _, frf = benchmark_family(n_freq=120)
    short = benchmark_family(n_freq=90)[1]
    mixed = FRFData(frf.configs[:3] + tuple(type(c)(c.name + " short", c.freq_hz, c.response, c.theta) for c in short.configs[3:]))
    rng = np.random.default_rng(2)
    for structure in STRUCTURES[:2]:
        loop = LoopData.build(mixed, structure)
        xs = _candidates(loop, SPECS[0])
        integ = [m + int(structure.integrator) for m in loop.integrators]
        verdicts = set()
        for m in (1, 2, 9, 60):
            x = xs[rng.choice(xs.shape[0], m, replace=False)] * rng.uniform(0.3, 4.0)
            want = np.full(m, -1)
            for i, L in enumerate(loop.nyquist_loops(x)):
                z = np.atleast_1d(nyquist_unstable_poles(L, 0, integ[i]))
                want[(want < 0) & (z != 0)] = i
            got = initial.unstable_config(loop, x, integ, 0, 0)
            np.testing.assert_array_equal(got, want)
            verdicts |= set(got.tolist())
        assert -1 in verdicts and len(verdicts) > 1  # stable and unstable candidates both
