"""The data's low end and the dynamic stiffness bound (docs/method.md, "The low end of the data"
and "Dynamic stiffness").

Plants with the true model known: two-mass joints (motor inertia Jm, shaft stiffness k with
damping c, link inertia Jl), link angle per motor torque,
G(s) = (c s + k) / (s^2 (Jm Jl s^2 + (Jm + Jl)(c s + k))). A design is judged on the true plants
on a dense grid that reaches far below the data: zeta = min w |1 + L|, and 1/|G S| = |1/G + C|.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from fjrtune.app import cli
from fjrtune.solver.analysis import analyze
from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver.design import DesignOptions, design
from fjrtune.solver.frf import FRFData
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.specs import Spec
from fjrtune.solver.result import Status
from fjrtune.solver.synthesis import low_end_findings, synthesize

# A dense grid far below and above any data here (rad/s)
TRUE_W = np.logspace(-4, 3.5, 30000)


def two_mass(omega_rad_s, jl_kgm2: float, jm_kgm2: float = 0.1, k: float = 2000.0, c: float = 1.0):
    s = 1j * np.asarray(omega_rad_s)
    return (c * s + k) / (s**2 * (jm_kgm2 * jl_kgm2 * s**2 + (jm_kgm2 + jl_kgm2) * (c * s + k)))


def measured(f_lo_hz: float, links=(0.5, 2.0, 8.0), n: int = 200, **kw) -> FRFData:
    f = np.logspace(np.log10(f_lo_hz), 2, n)
    resp = np.stack([two_mass(2 * np.pi * f, jl, **kw) for jl in links], axis=1)
    return FRFData.from_arrays(f, resp, names=[f"L{jl:g}" for jl in links], thetas=list(links))


def true_zeta(controller: Controller, links=(0.5, 2.0, 8.0), **kw) -> float:
    c = controller.evaluate(TRUE_W)
    return float(min(np.min(TRUE_W * np.abs(1.0 + two_mass(TRUE_W, jl, **kw) * c)) for jl in links))


def true_stiffness(controller: Controller, links=(0.5, 2.0, 8.0), **kw) -> float:
    c = controller.evaluate(TRUE_W)
    return float(min(np.min(np.abs(1.0 / two_mass(TRUE_W, jl, **kw) + c)) for jl in links))


def flagged(synthesis) -> bool:
    """The result says that the data's low end limits it or that it relies on the asymptote below the
    data, and names the lowest measured frequency."""
    return synthesis.status == Status.DATA_LIMITED or any("measure down to" in w for w in synthesis.warnings)


@pytest.fixture(scope="module")
def from_half_hertz():
    # the data: 200 lines from 0.5 to 100 Hz, link inertias 0.5, 2 and 8 kg m^2
    return design(measured(0.5), DesignOptions())


@pytest.fixture(scope="module")
def from_a_hundredth():
    # the same plants measured from 0.01 Hz
    return design(measured(0.01), DesignOptions())


def test_data_starting_above_the_crossover_give_a_loop_that_crosses_over_in_the_band(from_half_hertz, from_a_hundredth):
    d = from_half_hertz
    # before: zeta = 3.141 rad/s (2 pi 0.5 Hz, the lowest line), "converged", |L| < 1 over the whole
    # band on the 2 and 8 kg m^2 configurations (no bandwidth), 0.11 rad/s on the true plants
    assert all(a.stable and a.crossover_hz is not None and a.crossover_hz > 0.5 and a.bandwidth_hz is not None for a in d.analysis)
    z_true = true_zeta(d.controller)
    # the figure it reports is the loop's on the true plants (the asymptote below 0.5 Hz is the rigid body)
    assert z_true == pytest.approx(d.zeta_rad_s, rel=0.02)
    # as good as the design on data two decades lower, or it says what limits it and what to measure
    assert z_true >= 0.9 * from_a_hundredth.zeta_rad_s or flagged(d.synthesis)
    assert z_true > 3.0  # far from the 0.11 rad/s of the loop that did nothing
    assert any("0.5 Hz" in w and "measure down to" in w for w in d.synthesis.warnings)


def test_data_reaching_below_the_crossover_are_not_flagged(from_a_hundredth):
    d = from_a_hundredth
    assert d.synthesis.status == Status.CONVERGED
    # nothing limits it at the low end (zeta's best loop still puts its lowest zero as low as it
    # may, a decade below the data, and that is said)
    assert not any("crossover" in w or "lowest frequency it is held at" in w for w in d.synthesis.warnings)
    assert true_zeta(d.controller) == pytest.approx(d.zeta_rad_s, rel=0.01)


def test_a_loop_that_does_nothing_is_named_as_such():
    # The controller fjrtune returned on the 0.5 Hz data before (issue 23): |L| < 1 over the whole
    # band on the 2 and 8 kg m^2 configurations
    frf = measured(0.5)
    c = Controller(np.array([739.0, 2322.0, 7294.0]), np.array([1.0, 20.2, 2460.0]))
    loop = LoopData.build(frf, Structure())
    x = loop.coefficients(c)
    limited, messages = low_end_findings(loop, Spec(), x, loop.zeta(x), analyze(c, frf, Spec()))
    assert limited
    text = " ".join(messages)
    assert "configuration 'L8'" in text and "configuration 'L2'" in text and "lowest measured frequency 0.5 Hz" in text
    assert "measure down to 0.05 Hz" in text
    # on the asymptote below the data its zeta is near what it is on the true plants (0.11 rad/s in the
    # issue; 0.131 on the extension's 20 points per decade, which do not resolve the sharp peak of |S|
    # of a loop crossing over there without margin, one the spec never lets through), not 3.14
    assert loop.zeta(x) == pytest.approx(true_zeta(c), rel=0.2) and loop.zeta(x) < 0.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_joints_measured_from_above_their_crossover(seed):
    # Random two-mass families whose data start above the heaviest configuration's crossover: a
    # single descent on them reaches at least 0.9 x its zeta on the same plants measured two decades
    # lower (true plants, dense grid), or the result is flagged.
    rng = np.random.default_rng(seed)
    jm = float(rng.uniform(0.05, 0.2))
    k = float(rng.uniform(1e3, 5e3))
    links = tuple(float(v) for v in np.sort(rng.uniform(0.3, 10.0, 3)))
    kw = dict(jm_kgm2=jm, k=k)
    hi = synthesize(measured(0.5, links, **kw), Spec(), max_pole_rad_s=0.5 * np.pi / 0.001)
    lo = synthesize(measured(0.005, links, **kw), Spec(), max_pole_rad_s=0.5 * np.pi / 0.001)
    assert hi.feasible and lo.feasible
    assert all(a.stable for a in hi.analysis)
    assert true_zeta(hi.controller, links, **kw) >= 0.9 * lo.zeta_rad_s or flagged(hi)
    # never the data's floor: the figure is the loop's
    assert true_zeta(hi.controller, links, **kw) == pytest.approx(hi.zeta_rad_s, rel=0.03)


@pytest.mark.parametrize("stiffness", [10.0, 20.0])
def test_the_stiffness_bound_holds_on_the_true_plants_below_the_data_too(stiffness):
    frf = measured(0.5)
    r = synthesize(frf, Spec(stiffness=stiffness), max_pole_rad_s=0.5 * np.pi / 0.001)
    assert r.feasible and all(a.stable for a in r.analysis)
    # |G S| <= 1/K on the true plants from 1e-4 rad/s (three decades below the data) up
    assert true_stiffness(r.controller) >= stiffness * (1 - 1e-4)
    # an integrating plant: G S -> 1 / C(0)
    assert abs(r.controller.evaluate(np.zeros(1))[0]) >= stiffness * (1 - 1e-4)
    # the analysis reports the reached stiffness and where (w -> 0 here: C(0) binds)
    for a in r.analysis:
        assert a.min_stiffness >= stiffness * (1 - 1e-4)
    # without the bound the design is less stiff (zeta's best loop has C(0) ~ 18 Nm/rad here)
    free = synthesize(frf, Spec(), max_pole_rad_s=0.5 * np.pi / 0.001)
    assert true_stiffness(free.controller) < stiffness


def test_min_stiffness_known_answer_for_a_pd_on_a_rigid_body():
    # G = 1 / (J s^2), C = Kp + Kd s: 1/|G S| = |Kp - J w^2 + j Kd w|, smallest at
    # w^2 = Kp / J - Kd^2 / (2 J^2) with the value sqrt(Kd^2 Kp / J - Kd^4 / (4 J^2)) (closed form;
    # J = 2, Kp = 100, Kd = 10: w = 6.124 rad/s, 66.14 Nm/rad)
    j, kp, kd = 2.0, 100.0, 10.0
    f = np.logspace(-1, 2, 3000)
    s = 2j * np.pi * f
    frf = FRFData.from_arrays(f, 1.0 / (j * s**2))
    # (a filter pole at 1e8 rad/s makes it proper and changes nothing here)
    (a,) = analyze(Controller(np.array([kd, kp]), np.array([1e-8, 1.0])), frf)
    assert a.min_stiffness == pytest.approx(np.sqrt(kd**2 * kp / j - kd**4 / (4 * j**2)), rel=1e-5)
    # where: the nearest line (the grid steps by 0.23 %)
    assert 2 * np.pi * a.stiffness_freq_hz == pytest.approx(np.sqrt(kp / j - kd**2 / (2 * j**2)), rel=3e-3)


def test_spec_refuses_a_bad_stiffness():
    for bad in (-1.0, float("nan"), 1e13):
        with pytest.raises(ValueError, match="stiffness"):
            Spec(stiffness=bad)


def test_synth_stiffness_in_the_table_and_the_gains_file(tmp_path, capsys):
    path = tmp_path / "joint.csv"
    measured(0.5).to_csv(path)
    out = tmp_path / "gains.json"
    assert cli.main(["synth", str(path), "--stiffness", "20", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "K min" in text
    doc = json.loads(out.read_text())
    assert doc["spec"]["stiffness"] == 20.0
    for c in doc["achieved"]["configs"]:
        assert c["min_stiffness"] >= 20.0 * (1 - 1e-4) and c["stiffness_freq_hz"] is not None
    # the drive's controller (Tustin at 1 ms) keeps it: C(1) of the discrete controller
    num, den = np.array(doc["discrete"]["num"]), np.array(doc["discrete"]["den"])
    assert np.polyval(num, 1.0) / np.polyval(den, 1.0) >= 20.0 * (1 - 1e-4)
    assert cli.main(["synth", str(path), "--stiffness", "-5"]) == 2
    assert "stiffness" in capsys.readouterr().err
