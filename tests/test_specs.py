"""Spec: the margin circle (docs/method.md eqs. 8-10), the weights, and one test per invalid value class."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fjrtune.solver.specs import Spec


def test_paper_margin_circle():
    # The paper's experiment (docs/method.md, issue 2 section 8): g_m = 2, phi_m = 28.955 deg gives
    # sigma = 1, r_m = 0.5. 28.955 deg is a rounded value (the exact one is acos(7/8) = 28.955 deg),
    # hence the 1e-4 tolerance.
    spec = Spec(gm=2.0, pm_deg=28.955)
    assert spec.sigma == pytest.approx(1.0, abs=1e-4)
    assert spec.r_m == pytest.approx(0.5, abs=1e-4)


def test_paper_margin_circle_exact_angle():
    # Closed form: with cos(phi_m) = 7/8 and g_m = 2, g_m cos(phi_m) - 1 = 3/4, so
    # sigma = 3 / (2*2*3/4) = 1 and r_m = (1 + 4 * 1/8) / 3 = 0.5 exactly.
    spec = Spec(gm=2.0, pm_deg=math.degrees(math.acos(7.0 / 8.0)))
    assert spec.sigma == pytest.approx(1.0, rel=1e-12)
    assert spec.r_m == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize(
    ("gm", "sigma", "r_m"),
    [
        # Closed form with phi_m = 60 deg (cos = 1/2): denominator 2 g_m (g_m/2 - 1).
        # g_m = 4: sigma = 15/8, r_m = (9 + 8*(1/2))/8 = 13/8.
        (4.0, 15.0 / 8.0, 13.0 / 8.0),
        # g_m = 3: sigma = 8/3, r_m = (4 + 6*(1/2))/3 = 7/3.
        (3.0, 8.0 / 3.0, 7.0 / 3.0),
    ],
)
def test_margin_circle_closed_form(gm, sigma, r_m):
    spec = Spec(gm=gm, pm_deg=60.0)
    assert spec.sigma == pytest.approx(sigma, rel=1e-12)
    assert spec.r_m == pytest.approx(r_m, rel=1e-12)


@pytest.mark.parametrize(("gm", "pm_deg"), [(2.0, 28.955), (1.5, 20.0), (3.0, 45.0), (6.0, 70.0), (1.05, 5.0)])
def test_margin_circle_geometry(gm, pm_deg):
    # Geometric identity behind eqs. 9-10: the circle (centre -sigma, radius r_m) passes through
    # the gain-margin point -1/g_m and the phase-margin point e^{j(pi + phi_m)} on the unit circle,
    # contains -1 and excludes 0.
    spec = Spec(gm=gm, pm_deg=pm_deg)
    centre = -spec.sigma
    assert abs(-1.0 / gm - centre) == pytest.approx(spec.r_m, rel=1e-12)
    assert abs(np.exp(1j * (np.pi + math.radians(pm_deg))) - centre) == pytest.approx(spec.r_m, rel=1e-12)
    assert abs(-1.0 - centre) < spec.r_m < abs(centre)


def test_weights_known_values():
    # W_T = (tau j w + 1)^n / M_t: at tau w = 1, n = 2, (1 + j)^2 = 2j. W_S = zeta/(j w). W_U = alpha.
    spec = Spec(mt=1.25, alpha=0.3, n=2, tau_s=0.01)
    np.testing.assert_allclose(spec.w_t(np.array([100.0])), [2j / 1.25], rtol=1e-14)
    np.testing.assert_allclose(spec.w_s(20.0, np.array([10.0])), [-2j], rtol=1e-14)
    np.testing.assert_allclose(spec.w_u(np.array([1.0, 2.0])), [0.3, 0.3], rtol=0)
    # n = 0 or tau = 0: W_T = 1/M_t at every frequency.
    np.testing.assert_allclose(Spec(mt=2.0, n=0, tau_s=0.5).w_t(np.array([1.0, 1e3])), [0.5, 0.5], rtol=1e-14)


def test_defaults_and_to_dict():
    spec = Spec(n=3.0)
    assert isinstance(spec.n, int) and spec.n == 3
    assert spec.to_dict() == {"gm": 2.0, "pm_deg": 30.0, "mt": 1.3, "alpha": 0.0, "n": 3, "tau_s": 0.0, "stiffness": 0.0}


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"gm": 1.0}, "must be > 1"),
        ({"gm": 0.5}, "must be > 1"),
        ({"pm_deg": 0.0}, "(0, 90)"),
        ({"pm_deg": -10.0}, "(0, 90)"),
        ({"pm_deg": 90.0}, "(0, 90)"),
        ({"pm_deg": 95.0}, "(0, 90)"),
        # g_m cos(phi_m) <= 1: 1.2 cos(40 deg) = 0.92; the message gives the largest phi_m allowed.
        ({"gm": 1.2, "pm_deg": 40.0}, "g_m cos(phi_m) > 1"),
        ({"gm": 2.0, "pm_deg": 60.0}, "g_m cos(phi_m) > 1"),
        ({"mt": 0.0}, "must be > 0"),
        ({"mt": -1.0}, "must be > 0"),
        ({"alpha": -0.1}, "must be >= 0"),
        ({"n": -1}, "integer >= 0"),
        ({"n": 1.5}, "integer >= 0"),
        ({"tau_s": -0.01}, "must be >= 0"),
        ({"gm": float("nan")}, "finite number"),
        ({"pm_deg": float("nan")}, "finite number"),
        ({"mt": float("inf")}, "finite number"),
        ({"alpha": float("nan")}, "finite number"),
        ({"tau_s": float("nan")}, "finite number"),
        ({"gm": "2"}, "finite number"),
        # Issue 10: huge values overflowed (a traceback, or cvxpy's "Parameter value must be real").
        ({"gm": 1e308}, "use g_m <= 1000"),
        ({"alpha": 1e308}, "use alpha <= 1e+12"),
        ({"n": 100000, "tau_s": 1.0}, "use n <= 10"),
        ({"tau_s": 1e308}, "use tau <= 1000 s"),
        ({"mt": 1e-300}, "must be >= 0.01"),
        ({"pm_deg": 1e-300}, "raise them"),
        ({"gm": 10**400}, "finite number"),
        ({"n": True}, "finite number"),
    ],
)
def test_invalid_values_raise_with_range(kwargs, words):
    with pytest.raises(ValueError) as info:
        Spec(**kwargs)
    assert words in str(info.value)


def test_invalid_phase_for_gain_margin_names_limit():
    # For g_m = 2 the circle exists only for phi_m < acos(1/2) = 60 deg.
    with pytest.raises(ValueError, match=r"phi_m < 60\.00 deg"):
        Spec(gm=2.0, pm_deg=65.0)


def test_largest_accepted_values_give_finite_weights():
    # The bounds are there so that every weight stays finite on any accepted data (frequencies up
    # to fjrtune.solver.limits.MAX_FREQ_HZ = 1e9 Hz).
    from fjrtune.solver import specs
    from fjrtune.solver.limits import MAX_FREQ_HZ

    spec = Spec(gm=specs.MAX_GM, pm_deg=30.0, mt=specs.MIN_MT, alpha=specs.MAX_ALPHA, n=specs.MAX_N, tau_s=specs.MAX_TAU_S)
    w = 2 * np.pi * np.array([1e-6, 1.0, MAX_FREQ_HZ])
    assert np.all(np.isfinite(spec.w_t(w))) and np.all(np.isfinite(spec.w_u(w)))
    assert np.isfinite(spec.sigma) and np.isfinite(spec.r_m)


@pytest.mark.parametrize("spec", [Spec(), Spec(gm=2.5, pm_deg=35.0, mt=1.1, alpha=1e-4, n=1, tau_s=0.002, stiffness=40.0)])
def test_from_dict_inverts_to_dict(spec):
    assert Spec.from_dict(spec.to_dict()) == spec


def test_from_dict_without_stiffness_has_no_bound():
    # files written before the stiffness bound have no "stiffness" key
    block = {k: v for k, v in Spec(mt=1.2).to_dict().items() if k != "stiffness"}
    assert Spec.from_dict(block) == Spec(mt=1.2)


@pytest.mark.parametrize("block, message", [
    ({"gm": 2.0}, "the spec block has no pm_deg, mt, alpha, n, tau_s"),
    ({**Spec().to_dict(), "gm": "2"}, 'spec.gm is "2": gm=\'2\' must be a finite number'),
    ({**Spec().to_dict(), "mt": -1.0}, "spec.mt is -1.0: M_t=-1.0 must be > 0"),
    ([1, 2], "the spec block must be a JSON object, got [1, 2]"),
])
def test_from_dict_names_the_bad_key(block, message):
    with pytest.raises(ValueError) as info:
        Spec.from_dict(block)
    assert str(info.value).startswith(message), str(info.value)


def test_spec_check_on_data_is_the_closed_form():
    # spec_check.activities with D = 1, GN = L: r_m / |L + sigma|, |W_T| |L / (1 + L)|, alpha |C / (1 + L)|,
    # K |G / (1 + L)| (the definitions, docs/method.md eqs. 8-17), and zeta = min w |1 + L|
    from fjrtune.solver import _spec_check as spec_check

    rng = np.random.default_rng(0)
    w = np.geomspace(1.0, 100.0, 30)
    g = (rng.normal(size=30) + 1j * rng.normal(size=30)) / w**2
    c = 50.0 * (1 + 1j * w / 10.0)
    L = g * c
    spec = Spec(alpha=1e-3, n=2, tau_s=1e-3, stiffness=5.0)
    act = spec_check.activities(spec, w, 1.0, L, c, g)
    np.testing.assert_allclose(act["margin"], spec.r_m / np.abs(L + spec.sigma), rtol=1e-13)
    np.testing.assert_allclose(act["T"], np.abs(spec.w_t(w) * L / (1 + L)), rtol=1e-13)
    np.testing.assert_allclose(act["U"], spec.alpha * np.abs(c / (1 + L)), rtol=1e-13)
    np.testing.assert_allclose(act["GS"], spec.stiffness * np.abs(g / (1 + L)), rtol=1e-13)
    assert spec_check.zeta_rad_s(w, 1.0, L) == pytest.approx(np.min(w * np.abs(1 + L)), rel=1e-15)
    worst = int(np.argmax(act["margin"]))
    assert spec_check.violated({"margin": act["margin"]}) == ({"margin": worst} if act["margin"][worst] > 1 + spec_check.SPEC_TOL else {})
    assert spec_check.meets({"x": np.array([1.0 + 0.5 * spec_check.SPEC_TOL])})
    assert not spec_check.meets({"x": np.array([1.0 + 2 * spec_check.SPEC_TOL])})
