"""The curated top level (`import fjrtune`) and its bridge to python-control."""

from __future__ import annotations

import control
import numpy as np
import pytest

import fjrtune

# A flexible joint, motor torque -> link angle (docs/method.md, eq. 1): motor and link inertia
# J_m, J_l (kg m^2) coupled by a spring k (Nm/rad) with damping d (Nm s/rad).
J_M, J_L, K, D = 0.05, 0.5, 2000.0, 0.5


def two_mass(j_l: float = J_L) -> control.TransferFunction:
    return control.tf([D, K], np.polymul([1.0, 0.0, 0.0], [J_M * j_l, (J_M + j_l) * D, (J_M + j_l) * K]))


def test_the_top_level_names_what_a_script_needs():
    assert isinstance(fjrtune.__version__, str) and fjrtune.__version__
    assert sorted(set(fjrtune.__all__)) == sorted(fjrtune.__all__)  # no name twice
    missing = [name for name in fjrtune.__all__ if not hasattr(fjrtune, name)]
    assert not missing
    for name in ("FRFData", "FRFMatrixData", "Spec", "DesignOptions", "design", "Design", "analyze",
                 "read_gains", "write_gains", "check_decentralized", "to_control", "frf_from_control"):
        assert name in fjrtune.__all__, name
    # every public callable says what it does
    undocumented = [n for n in fjrtune.__all__ if n != "__version__" and not (getattr(fjrtune, n).__doc__ or "").strip()]
    assert not undocumented


def test_frf_data_round_trips_through_python_control():
    freq_hz = np.geomspace(1.0, 200.0, 60)
    frds = {f"pose{i}": control.frd(two_mass(j_l), 2 * np.pi * freq_hz) for i, j_l in enumerate((0.2, 0.5, 1.1))}
    frf = fjrtune.frf_from_control(frds, thetas=[0.2, 0.5, 1.1], metadata={"units": "rad/Nm"})
    assert isinstance(frf, fjrtune.FRFData) and frf.names == ["pose0", "pose1", "pose2"]
    assert frf.thetas == [0.2, 0.5, 1.1] and frf.metadata["units"] == "rad/Nm"
    # the values are python-control's own evaluation of the transfer function
    for cfg, j_l in zip(frf.configs, (0.2, 0.5, 1.1)):
        np.testing.assert_allclose(cfg.freq_hz, freq_hz, rtol=1e-15)
        np.testing.assert_allclose(cfg.response, two_mass(j_l)(2j * np.pi * freq_hz), rtol=1e-12)
    back = fjrtune.frf_to_control(frf)
    assert list(back) == frf.names
    for name, frd in back.items():
        assert (frd.noutputs, frd.ninputs) == (1, 1) and frd.name == name
        np.testing.assert_allclose(frd.omega, frds[name].omega, rtol=1e-15)
        np.testing.assert_allclose(frd.frdata, frds[name].frdata, rtol=1e-15)


def test_matrix_data_round_trips_through_python_control():
    freq_hz = np.geomspace(1.0, 100.0, 30)
    plant = control.tf([[[1.0], [0.1]], [[0.1], [2.0]]], [[[1.0, 1.0, 0.0], [1.0, 3.0, 0.0]], [[1.0, 3.0, 0.0], [1.0, 2.0, 0.0]]])
    frd = control.frd(plant, 2 * np.pi * freq_hz)
    frd.name = "p1"  # one configuration, named as python-control names the system
    matrix = fjrtune.frf_from_control(frd, labels=["1", "2"])
    assert isinstance(matrix, fjrtune.FRFMatrixData) and matrix.names == ["p1"] and list(matrix.labels) == ["1", "2"]
    # fjrtune's layout: response[k, out, in]
    np.testing.assert_allclose(matrix.configs[0].response[:, 0, 1], plant[0, 1](2j * np.pi * freq_hz).ravel(), rtol=1e-12)
    again = fjrtune.frf_to_control(matrix)["p1"]
    np.testing.assert_allclose(again.frdata, frd.frdata, rtol=1e-15)


def test_mixed_or_empty_responses_are_refused_clearly():
    w = 2 * np.pi * np.geomspace(1.0, 10.0, 8)
    siso = control.frd(control.tf([1.0], [1.0, 1.0]), w)
    mimo = control.frd(control.tf([[[1.0], [1.0]], [[1.0], [1.0]]], [[[1.0, 1.0]] * 2] * 2), w)
    with pytest.raises(ValueError, match="all SISO or all square"):
        fjrtune.frf_from_control([siso, mimo])
    with pytest.raises(ValueError, match="no frequency responses"):
        fjrtune.frf_from_control([])


def test_a_design_on_python_control_data_matches_python_controls_margins():
    # The design's phase margin and crossover on the data against python-control's
    # stability_margins of the parametric loop G C (an independent computation).
    freq_hz = np.geomspace(0.5, 300.0, 1500)
    frf = fjrtune.frf_from_control({"light": control.frd(two_mass(0.3), 2 * np.pi * freq_hz),
                                    "heavy": control.frd(two_mass(1.0), 2 * np.pi * freq_hz)})
    result = fjrtune.design(frf, fjrtune.DesignOptions(spec=fjrtune.Spec(gm=2.0, pm_deg=30.0, mt=1.3), multistart=False))
    assert not result.violations and result.zeta_rad_s > 0
    c = fjrtune.to_control(result.controller)
    assert isinstance(c, control.TransferFunction) and c.dt == 0  # continuous
    np.testing.assert_allclose(c(2j * np.pi * freq_hz), result.controller.evaluate(2 * np.pi * freq_hz), rtol=1e-12)
    for a, j_l in zip(result.analysis, (0.3, 1.0)):
        _, pm_deg, _, _, wgc_rad_s, _ = control.stability_margins(two_mass(j_l) * c)
        assert a.phase_margin_deg == pytest.approx(pm_deg, abs=0.5)
        assert a.crossover_hz == pytest.approx(wgc_rad_s / (2 * np.pi), rel=0.01)
        assert a.stable
    back = fjrtune.from_control(c)
    np.testing.assert_allclose(back.num, result.controller.num, rtol=1e-12)
    np.testing.assert_allclose(back.den, result.controller.den, rtol=1e-12)
    assert back.ts_s is None
    # the drive's discrete controller keeps its sample time
    assert fjrtune.to_control(result.discrete).dt == pytest.approx(result.discrete.ts_s)
