"""design(): the gains document of issue 2 section 6, its consistency with the Design, discrete
designs, infeasible specs, and closed-loop stability on the true plants behind the test FRFs.

References: the plants of ``benchmark_family`` (docs/method.md eq. 1, known parameters); python-control
for the sampled-data loop (``c2d(..., 'zoh')`` of the delay-free plant times z^-2 for the 2 ms
delay at ts = 1 ms, which is exact for a drive with zero-order hold).
"""

from __future__ import annotations

import hashlib
import json

import control
import numpy as np
import pytest

from fjrtune.solver.analysis import analyze
from fjrtune.solver.design import DesignError, DesignOptions, design
from fjrtune.solver.gains import Gains, read_gains, write_gains
from fjrtune.solver.plants import benchmark_family
from fjrtune.solver._spec_check import SPEC_TOL
from fjrtune.solver.specs import Spec

TS = 0.001


@pytest.fixture(scope="module")
def family80():
    return benchmark_family(n_freq=80)


@pytest.fixture(scope="module")
def continuous(family80):
    return design(family80[1], DesignOptions())


@pytest.fixture(scope="module")
def family40():
    return benchmark_family(n_freq=40)


@pytest.fixture(scope="module")
def direct(family40):
    return design(family40[1], DesignOptions(discrete=True))


def test_gains_document_has_every_key(continuous):
    doc = continuous.gains("bench.csv").to_dict()
    assert doc["format"] == "fjrtune.gains/1"
    assert doc["method"] == "fjrtune"
    assert {"variable", "num", "den"} <= set(doc["controller"])
    assert {"ts", "method", "num", "den"} <= set(doc["discrete"])
    assert {"gm", "pm_deg", "mt", "alpha", "n", "tau_s", "order", "integrator", "discrete"} <= set(doc["spec"])
    assert {"zeta_rad_s", "bandwidth_hz", "synthesis_s", "iterations", "configs"} <= set(doc["achieved"])
    for entry in doc["achieved"]["configs"]:
        assert {"name", "gain_margin", "phase_margin_deg", "modulus_margin", "peak_s", "peak_t", "peak_u", "bandwidth_hz"} <= set(entry)
    assert {"source", "sha256", "configs"} <= set(doc["frf"])
    # Plain JSON (no numpy types) that survives a dump/load unchanged.
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc


def test_gains_consistent_with_design(continuous, family80, tmp_path):
    frf = family80[1]
    d = continuous
    doc = d.gains("bench.csv").to_dict()
    assert doc["controller"]["variable"] == "s" and "ts" not in doc["controller"]
    np.testing.assert_array_equal(doc["controller"]["num"], d.controller.num)
    np.testing.assert_array_equal(doc["controller"]["den"], d.controller.den)
    # The discrete block is the Tustin discretization of the designed controller at ts = 1 ms.
    assert doc["discrete"]["ts"] == TS and doc["discrete"]["method"] == "tustin" == d.discrete_method
    tustin = d.controller.discretize(TS)
    # ... with its gain lowered (3 % steps) where Tustin's warping near Nyquist broke the spec
    factor = doc["achieved"]["discrete_gain_factor"]
    assert factor == d.discrete_gain_factor and 0.97**75 <= factor <= 1.0
    np.testing.assert_allclose(doc["discrete"]["num"], tustin.num * factor, rtol=1e-12)
    np.testing.assert_allclose(doc["discrete"]["den"], tustin.den, rtol=1e-12)
    assert doc["achieved"]["discrete_violations"] == [] or factor == 1.0
    assert doc["spec"] == {**Spec().to_dict(), "order": 2, "integrator": False, "discrete": False, "ts_s": TS}
    # Achieved figures agree with an independent analysis of the controller on the data.
    ach = doc["achieved"]
    assert ach["zeta_rad_s"] == d.zeta_rad_s
    assert ach["iterations"] == len(d.synthesis.history) - 1 >= 1
    assert ach["synthesis_s"] > 0
    fresh = analyze(d.controller, frf, d.options.spec)
    assert [c["name"] for c in ach["configs"]] == frf.names
    for entry, a in zip(ach["configs"], fresh):
        assert entry["modulus_margin"] == pytest.approx(a.modulus_margin, rel=1e-12)
        assert entry["peak_s"] == pytest.approx(a.peak_s, rel=1e-12)
        assert entry["peak_t"] == pytest.approx(a.peak_t, rel=1e-12)
        assert entry["peak_u"] == pytest.approx(a.peak_u, rel=1e-12)
        assert entry["phase_margin_deg"] == pytest.approx(a.phase_margin_deg if np.isfinite(a.phase_margin_deg) else None)
        assert entry["gain_margin"] == (a.gain_margin if np.isfinite(a.gain_margin) else None)
        assert entry["bandwidth_hz"] == a.bandwidth_hz
    assert ach["bandwidth_hz"] == min(a.bandwidth_hz for a in fresh)
    assert doc["frf"]["source"] == "bench.csv"
    assert doc["frf"]["configs"] == frf.names
    assert doc["frf"]["sha256"] == hashlib.sha256(frf.to_text().encode("utf-8")).hexdigest()
    # Through a file and back.
    write_gains(tmp_path / "g.json", d.gains("bench.csv"))
    assert read_gains(tmp_path / "g.json").to_dict() == Gains.from_dict(doc).to_dict()


def test_continuous_design_meets_spec_on_data(continuous, family80):
    plants, frf = family80
    d = continuous
    assert d.violations == []
    spec = d.options.spec
    # zeta from the true plants' responses on the data grid (independent of analysis.py):
    # |zeta/(j w) S| <= 1 everywhere means zeta = min w |1 + G C|.
    w = frf.configs[0].omega_rad_s
    c = d.controller.evaluate(w)
    loops = [p.evaluate(w) * c for p in plants]
    assert d.zeta_rad_s == pytest.approx(min(np.min(w * np.abs(1 + L)) for L in loops), rel=1e-9)
    assert d.zeta_rad_s > d.synthesis.history[0].zeta_rad_s  # the synthesis improved on its start
    zetas = [r.zeta_rad_s for r in d.synthesis.history]
    assert all(b >= a * (1 - 1e-9) for a, b in zip(zetas, zetas[1:])), zetas  # monotone (docs/method.md)
    for L in loops:
        assert np.min(np.abs(L + spec.sigma)) >= spec.r_m * (1 - SPEC_TOL)
        assert np.max(np.abs(spec.w_t(w) * L / (1 + L))) <= 1 + SPEC_TOL


def argument_principle_unstable(plant, controller) -> int:
    """Closed-loop RHP poles of the continuous loop with the exact delay, by the argument
    principle along w in (1e-6, 1e6) rad/s (one plant integrator, B > 0; nothing in the RHP)."""
    w = np.geomspace(1e-6, 1e6, 400_000)
    phase = np.unwrap(np.angle(1.0 + plant.evaluate(w) * controller.evaluate(w)))
    m = 1 + controller.boundary_poles()
    z = (m * np.pi / 2 - (phase[-1] - phase[0])) / np.pi
    assert abs(z - round(z)) < 0.05, z
    return int(round(z))


def sampled_loop_poles(plant, controller) -> np.ndarray:
    """Closed-loop poles of the drive loop: ZOH plant at TS with the 2 ms delay as z^-2, discrete controller."""
    assert plant.delay_s == pytest.approx(2 * TS)
    gz = control.c2d(plant.tf(), TS, "zoh") * control.tf([1.0], [1.0, 0.0, 0.0], TS)
    return control.feedback(gz * controller.to_tf(), 1).poles()


def test_continuous_design_stabilizes_true_plants(continuous, family80):
    for plant in family80[0]:
        assert argument_principle_unstable(plant, continuous.controller) == 0


def test_discrete_block_stabilizes_true_plants(continuous, family80):
    # The controller the gains file tells a drive to run must stabilize the sampled loop.
    radii = [np.max(np.abs(sampled_loop_poles(p, continuous.discrete))) for p in family80[0]]
    assert max(radii) < 1.0, f"closed-loop pole radii {radii} (controller poles {continuous.discrete.poles()})"


def test_direct_discrete_design(direct, family40, tmp_path):
    d = direct
    assert d.controller.variable == "z" and d.controller.ts_s == TS
    assert d.discrete_method == "direct" and d.discrete is d.controller
    doc = d.gains().to_dict()
    assert doc["controller"]["variable"] == "z" and doc["controller"]["ts"] == TS
    assert doc["discrete"]["method"] == "direct"
    assert doc["controller"]["num"] == doc["discrete"]["num"] and doc["spec"]["discrete"] is True
    assert d.violations == [] and d.zeta_rad_s > 0
    write_gains(tmp_path / "z.json", d.gains())
    assert read_gains(tmp_path / "z.json").controller.variable == "z"


@pytest.mark.parametrize("n_freq", [40, 60])
def test_direct_discrete_design_stabilizes_true_plants(direct, n_freq):
    # Synthesis in z on the sampled FRF; checked on the exact sampled-data loop of every plant.
    plants, frf = benchmark_family(n_freq=n_freq)
    d = direct if n_freq == 40 else design(frf, DesignOptions(discrete=True))
    radii = [np.max(np.abs(sampled_loop_poles(p, d.controller))) for p in plants]
    assert max(radii) < 1.0, f"n_freq={n_freq}: closed-loop pole radii {radii}, controller poles {d.controller.poles()}, zeta {d.zeta_rad_s}"


def test_discrete_design_does_not_warn(family80):
    # pytest turns warnings into errors: a synthesis must handle its solver's "inaccurate" status
    # itself (issue 2: solver trouble is handled, never a crash).
    d = design(family80[1], DesignOptions(discrete=True))
    assert d.controller.variable == "z"


def test_impossible_spec_raises_design_error(family40):
    # |T| -> 1 at low frequency, so M_t = 0.9 < 1 cannot hold: the message names W_T and M_t.
    with pytest.raises(DesignError) as info:
        design(family40[1], DesignOptions(spec=Spec(mt=0.9)))
    assert "W_T" in str(info.value) and "M_t" in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"order": -1}, "order"), ({"order": 7}, "order"), ({"order": 1.5}, "order"), ({"ts_s": 0.0}, "sample time"), ({"ts_s": float("nan")}, "sample time"), ({"method": "magic"}, "unknown method")],
)
def test_invalid_options(kwargs, words):
    with pytest.raises(ValueError, match=words):
        DesignOptions(**kwargs)


def test_options_structure():
    assert DesignOptions().structure.ts_s is None
    s = DesignOptions(order=3, integrator=True, discrete=True).structure
    assert (s.qn, s.qd, s.integrator, s.ts_s) == (4, 3, True, TS)
