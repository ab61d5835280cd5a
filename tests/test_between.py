"""The spec between data lines: the plant's estimate there (fjrtune.solver._between), the points it
adds to LoopData, and a synthesis that holds the spec between the lines, not only at them."""

from __future__ import annotations

import numpy as np
import pytest

import fjrtune.solver.synthesis as synthesis
from fjrtune.solver import _spec_check as spec_check
from fjrtune.solver._between import BETWEEN_LOG_SPACING, between_lines
from fjrtune.solver.controller import Structure
from fjrtune.solver.initial import find_initial
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.plants import benchmark_family, random_family, random_spec
from fjrtune.solver.specs import Spec
from fjrtune.solver._true_plant_check import true_check


def test_between_lines_is_exact_where_log_magnitude_and_phase_are_linear_in_log_frequency():
    # Closed form: G(jw) = 3 w^-2 exp(j (0.4 ln w - pi)) has log|G| = ln 3 - 2 ln w and phase
    # 0.4 ln w - pi, both linear in ln w, so the interpolant must reproduce it exactly.
    def g(w):
        return 3.0 * w**-2.0 * np.exp(1j * (0.4 * np.log(w) - np.pi))

    w_lines = np.geomspace(1.0, 1000.0, 25)  # ln(1000) / 24 = 0.288 between lines
    w, est = between_lines(w_lines, g(w_lines), 0.08)  # ceil(0.288 / 0.08) - 1 = 3 points each
    assert w.size == 3 * (w_lines.size - 1)
    np.testing.assert_allclose(est, g(w), rtol=1e-12)
    # three points strictly inside each interval, equally spaced in log frequency
    k = np.arange(w_lines.size - 1)
    np.testing.assert_allclose(np.log(w[1::3]), 0.5 * (np.log(w_lines[k]) + np.log(w_lines[k + 1])), rtol=1e-12)
    assert np.all(np.diff(w) > 0) and w[0] > w_lines[0] and w[-1] < w_lines[-1]


def test_between_lines_takes_the_short_way_round_the_phase():
    # Two lines with phases 170 and -170 deg: between them the phase passes 180 deg (the shorter
    # way, 20 deg), not 0 deg, and the magnitude goes geometrically from 1 to 4. One point: ln 4 =
    # 1.39 is less than twice the spacing asked.
    w, est = between_lines(np.array([1.0, 4.0]), np.array([np.exp(1j * np.radians(170.0)), 4 * np.exp(-1j * np.radians(170.0))]), 0.8)
    np.testing.assert_allclose(w, [2.0], rtol=1e-12)
    np.testing.assert_allclose(est, [-2.0], rtol=1e-12)


def test_points_between_lines_leave_the_data_lines_figures_alone():
    # zeta, the Nyquist test and the roll-off are the data lines' figures: the same with and
    # without the points between the lines; the spec activities at the lines are the same too.
    _, frf = benchmark_family(n_freq=60)
    structure = Structure()
    lines, dense = LoopData.build(frf, structure), LoopData.build(frf, structure, between=BETWEEN_LOG_SPACING)
    spec = Spec(gm=2.0, pm_deg=28.955, mt=1.3)
    rng = np.random.default_rng(0)
    x = lines.coefficients(find_initial(lines, spec).controller)
    xs = x[None, :] * (1 + 0.05 * rng.standard_normal((5, x.size)))
    # 60 lines over 3 decades: ln(1000) / 59 = 0.117, ceil(0.117 / 0.025) - 1 = 4 points per interval
    assert dense.omega_rad_s.size == lines.omega_rad_s.size + 4 * (60 - 1) * len(frf.configs)
    np.testing.assert_array_equal(dense.omega_rad_s[dense.line], lines.omega_rad_s)
    np.testing.assert_array_equal(dense.omega_rad_s[dense.top_index], lines.omega_rad_s[lines.top_index])
    assert dense.gain_scale == lines.gain_scale and dense.omega_scale == lines.omega_scale
    for xi in xs:
        assert dense.zeta(xi) == pytest.approx(lines.zeta(xi), rel=1e-12)
    a_lines, a_dense = lines.activities(xs, spec), dense.activities(xs, spec)
    for name in a_lines:
        np.testing.assert_allclose(a_dense[name][:, dense.line], a_lines[name], rtol=1e-12)
    assert np.all(a_dense["S"][:, ~dense.line] == 0.0)
    for got, want in zip(dense.nyquist_loops(xs), lines.nyquist_loops(xs)):
        np.testing.assert_allclose(got, want, rtol=1e-12)


def test_synthesis_holds_the_margin_between_lines():
    # A family on a coarse grid (13 lines over 0.1-100 Hz, 4 a decade) whose design on the lines
    # alone meets the margin circle at every line but slips through it between the lines at 31.6
    # and 56.2 Hz, near 42-44 Hz, on the true plants of 4 of its 7 configurations (116 % of the
    # bound, 107.9 % with the tolerance of true_plant_check.true_check); holding the spec between the lines
    # passes the true check (96 % of the margin bound) at zeta 42.77 against 42.51 rad/s (measured
    # after the spec extension below the data). Chosen for showing that: the mutation below (no
    # points between the lines) must make this test fail. Since that extension no case on 20-40
    # lines (seeds 0-300, two_mass and three_mass) went past 105 %; coarser grids still do.
    rng = np.random.default_rng(175)
    plants, frf = random_family(rng, "two_mass", n_freq=13)
    spec = random_spec(rng, frf)
    kwargs = dict(max_pole_rad_s=0.5 * np.pi / 0.001)
    result = synthesis.synthesize(frf, spec, Structure(), **kwargs)
    check = true_check(result.controller, plants, spec, frf, noise=0.01)
    assert result.feasible and check.ok, check.violations
    # the spec on the data's own trend between the lines, 4 times denser than held
    for config in frf.configs:
        w, g = between_lines(config.omega_rad_s, config.response, BETWEEN_LOG_SPACING / 4)
        loop = result.controller.evaluate(w) * g
        assert np.max(spec.r_m / np.abs(loop + spec.sigma)) <= 1.01
    # the same synthesis on the lines alone: the true-model check sees the margin violated
    lines_only = synthesis.synthesize(frf, spec, Structure(), between=0.0, **kwargs)
    missed = true_check(lines_only.controller, plants, spec, frf, noise=0.01)
    assert not missed.ok and missed.activity["margin"] > 1.05
    # holding the spec between the lines cost this case no bandwidth
    assert result.zeta_rad_s >= 0.99 * lines_only.zeta_rad_s


def test_the_final_check_of_the_spec_between_lines_says_when_it_fails(monkeypatch):
    # The spec holds on every point by construction, so the final check can only be seen to speak
    # with a tolerance below the result's own activity (-50 %: anything above half the bound).
    _, frf = benchmark_family(n_freq=60)
    spec = Spec(gm=2.0, pm_deg=28.955, mt=1.3)
    assert not any("misses the spec" in w for w in synthesis.synthesize(frf, spec, Structure()).warnings)
    monkeypatch.setattr(spec_check, "SPEC_TOL", -0.5)
    result = synthesis.synthesize(frf, spec, Structure())
    assert any(w.startswith("the result misses the spec by") and " Hz on configuration " in w for w in result.warnings), result.warnings
