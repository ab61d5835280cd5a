"""Gain-scheduled synthesis on theta (issue 21): the controller, the FRFs between configurations,
and the design on generated families whose true model at any theta is known."""

from __future__ import annotations

import numpy as np
import pytest

from fjrtune.solver import plants
from fjrtune.solver import _theta_interp as theta_interp
from fjrtune.solver._true_plant_check import true_check
from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.scheduled import ScheduledController
from fjrtune.solver import scheduled_synthesis
from fjrtune.solver.scheduled_synthesis import between_thetas, scheduling_values, synthesize_scheduled
from fjrtune.solver.specs import Spec

SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3)  # the paper's margins: sigma = 1, r_m = 0.5


def _family(seed: int, masses: int, n_configs: int, spread: float, noise: float = 0.01, n_freq: int = 150, output: str = "motor"):
    rng = np.random.default_rng(seed)
    family, thetas = plants.random_chain_family(rng, n_configs, spread, 0.001, masses, output)
    freq = np.geomspace(0.1, 100.0, n_freq)
    responses = [family.plant(t).evaluate(2 * np.pi * freq) for t in thetas]
    if noise:
        responses = plants.noisy(responses, rng, noise)
    frf = FRFData.from_arrays(freq, np.column_stack(responses), names=[f"J{t:.3g}" for t in thetas], thetas=thetas)
    return family, frf


# --- the controller ---------------------------------------------------------------------------


def test_a_scheduled_controller_frozen_at_theta_is_the_polynomial_sum():
    # C(s; x) = (1 + 2x + 3x^2) s + (4 - x) over s^2 + (5 + x) s, x = (theta - 2) / 1.5
    c = ScheduledController(num=([1.0, 4.0], [2.0, -1.0], [3.0, 0.0]), den=([1.0, 5.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]),
                            center=2.0, scale=1.5, theta_range=(0.5, 3.5))
    x = (3.0 - 2.0) / 1.5
    frozen = c.at(3.0)
    expected = Controller(np.array([1 + 2 * x + 3 * x**2, 4 - x]), np.array([1.0, 5 + x, 0.0]))
    np.testing.assert_allclose(frozen.num, expected.num, rtol=1e-14)
    np.testing.assert_allclose(frozen.den, expected.den, rtol=1e-14)
    assert c.degree == 2 and c.verified(3.5) and not c.verified(3.6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(num=([1.0],), den=([1.0, 0.0], [0.0, 1.0])), "as many numerator as denominator"),
    (dict(num=([1.0], [1.0, 2.0]), den=([1.0, 0.0], [0.0, 1.0])), "one length"),
    (dict(num=([1.0],), den=([1.0, 0.0],), scale=0.0), "scale must be positive"),
    (dict(num=([np.nan],), den=([1.0, 0.0],)), "finite"),
])
def test_a_bad_scheduled_controller_is_refused_with_the_reason(kwargs, match):
    args = dict(center=1.0, scale=1.0, theta_range=(0.0, 2.0)) | kwargs
    with pytest.raises(ValueError, match=match):
        ScheduledController(**args)


# --- the data ---------------------------------------------------------------------------------


def test_data_without_a_varying_theta_is_refused_with_what_to_do():
    _, frf = _family(0, 2, 3, 10.0)
    same = FRFData(tuple(FRFConfig(c.name, c.freq_hz, c.response, 1.0) for c in frf.configs), {}, None)
    with pytest.raises(ValueError, match="theta that varies"):
        scheduling_values(same)
    none = FRFData(tuple(FRFConfig(c.name, c.freq_hz, c.response, None) for c in frf.configs), {}, None)
    with pytest.raises(ValueError, match="theta column"):
        scheduling_values(none)
    with pytest.raises(ValueError, match="degree 3 is not supported"):
        synthesize_scheduled(frf, SPEC, Structure(), 3)


def test_the_frf_between_configurations_is_exact_for_a_physical_chain():
    # A chain whose link inertia is theta (springs, dashpots, motor friction fixed): every transfer
    # function is a Moebius function of theta (_theta_interp's docstring), so three configurations
    # give any theta between them, here to rounding (1e-13 measured).
    for masses in (2, 3):
        family, thetas = plants.random_chain_family(np.random.default_rng(7), 4, 49.0, 0.0, masses)
        freq = np.geomspace(0.1, 100.0, 200)
        frf = FRFData.from_arrays(freq, np.column_stack([family.plant(t).evaluate(2 * np.pi * freq) for t in thetas]),
                                  names=[str(t) for t in thetas], thetas=thetas)
        between = between_thetas(np.array(thetas), 3)
        true = np.column_stack([family.plant(t).evaluate(2 * np.pi * freq) for t in between])
        np.testing.assert_allclose(theta_interp.interpolate(frf, between), true, rtol=1e-9)
        # a linear interpolation of G is far off near the moving modes
        g = np.column_stack([c.response for c in frf.configs])
        lam = (between[1] - thetas[0]) / (thetas[1] - thetas[0])
        assert np.max(np.abs(((1 - lam) * g[:, 0] + lam * g[:, 1]) / true[:, 1] - 1)) > 0.5


@pytest.mark.parametrize("output, row", [("motor", 0), ("link", -1)])
def test_the_chain_family_is_the_chain(output, row):
    # the rigid-body-and-modes form of ChainFamily.plant against (M s^2 + C s + K)^-1 [out, 0] directly
    family, thetas = plants.random_chain_family(np.random.default_rng(2), 3, 20.0, 0.0, 3, output)
    w = 2 * np.pi * np.geomspace(0.1, 100.0, 50)
    for t in thetas:
        j = np.array([*family.inertias_kgm2, t])
        k_m, c_m = np.zeros((3, 3)), np.zeros((3, 3))
        for i, (k, c) in enumerate(zip(family.stiffnesses_nm_per_rad, family.dampings_nms_per_rad)):
            block = np.array([[1.0, -1.0], [-1.0, 1.0]])
            k_m[i:i + 2, i:i + 2] += k * block
            c_m[i:i + 2, i:i + 2] += c * block
        c_m[0, 0] += family.friction_nms_per_rad
        direct = np.array([np.linalg.inv(np.diag(j) * s**2 + c_m * s + k_m)[row, 0] for s in 1j * w])
        plant = family.plant(t)
        np.testing.assert_allclose(plant.evaluate(w), direct, rtol=1e-9)
        # and its transfer function (the true-plant check's closed-loop poles come from it)
        tf = plant.tf()
        np.testing.assert_allclose(np.polyval(tf.num[0][0], 1j * w) / np.polyval(tf.den[0][0], 1j * w), direct, rtol=1e-8)


def test_the_frf_between_configurations_is_close_on_noisy_data():
    # with 1 % measurement noise the interpolated FRF is off by about the noise (median)
    family, frf = _family(3, 2, 4, 49.0)
    between = between_thetas(np.array(frf.thetas), 3)
    freq = frf.configs[0].freq_hz
    true = np.column_stack([family.plant(t).evaluate(2 * np.pi * freq) for t in between])
    error = np.abs(theta_interp.interpolate(frf, between) / true - 1)
    assert np.median(error) < 0.02


def test_configurations_on_different_lines_are_refused():
    _, frf = _family(0, 2, 3, 10.0)
    c = frf.configs[1]
    moved = FRFData((frf.configs[0], FRFConfig(c.name, c.freq_hz * 1.01, c.response, c.theta), frf.configs[2]), {}, None)
    with pytest.raises(ValueError, match="same lines"):
        synthesize_scheduled(moved, SPEC, Structure(), 1)


# --- the design on generated families ---------------------------------------------------------


FAMILIES = [  # (seed, masses, configurations, inertia spread, degree, output): two- and three-mass, 3-5
    # configurations, 5x-100x, neighbouring configurations at most 4x apart in theta (see the last
    # test of this part), the motor angle (collocated) or the link angle (as the arm's FRFs)
    (3, 2, 4, 49.0, 1, "motor"),
    (11, 2, 3, 5.0, 1, "motor"),
    (4, 3, 5, 100.0, 1, "motor"),
    (3, 2, 4, 49.0, 2, "motor"),
    (2, 3, 4, 12.0, 1, "link"),
    (6, 2, 4, 14.0, 1, "link"),
]


@pytest.mark.parametrize("seed, masses, n_configs, spread, degree, output", FAMILIES)
def test_every_frozen_loop_meets_the_spec_on_the_true_plant_at_and_between_the_configurations(seed, masses, n_configs, spread, degree, output):
    family, frf = _family(seed, masses, n_configs, spread, output=output)
    result = synthesize_scheduled(frf, SPEC, Structure(), degree, parallel=False)
    assert result.feasible, result.diagnosis
    sched = result.controller
    assert sched.degree == degree
    # no configuration below the fixed design (its floor), and the ratio is what the zetas say
    assert all(z >= f * (1 - 1e-6) for z, f in zip(result.zetas, result.fixed_zetas)), (result.zetas, result.fixed_zetas)
    assert result.ratio == pytest.approx(min(z / r for z, r in zip(result.zetas, result.alone_zetas)))
    thetas = np.array(frf.thetas)
    assert sched.theta_range == (thetas.min(), thetas.max())
    freq = frf.configs[0].freq_hz
    for theta in np.r_[thetas, between_thetas(thetas, 3)]:
        plant = family.plant(theta)
        config = FRFConfig(f"theta={theta:.4g}", freq, plant.evaluate(2 * np.pi * freq), float(theta))
        check = true_check(sched.at(theta), [plant], SPEC, FRFData((config,), {}, None))
        assert check.ok, (theta, check.violations)


def test_the_light_configurations_gain_bandwidth_over_the_fixed_design():
    # benchmark_family: link inertia 50x, first resonance 45 -> 10 Hz; the fixed design is held by
    # the heavy pose, the light ones designed alone reach more (numbers of this design: fixed
    # zeta_i 87, 68, 40, 16.4 rad/s; alone 109, 80, 42, 16.6)
    _, frf = plants.benchmark_family(n_freq=200)
    result = synthesize_scheduled(frf, SPEC, Structure(), 1, parallel=False)
    assert result.feasible, result.diagnosis
    assert result.zetas[0] > 1.15 * result.fixed_zetas[0]
    assert result.ratio > 0.95
    assert result.gain > 1.05


def test_a_step_in_theta_too_wide_to_interpolate_is_said_with_what_to_measure():
    # three configurations over 100x (10x apart) with 1 % noise: at theta = 0.042 the FRF
    # interpolated between the first two is off by 160 % at 22.7 Hz, where |L| = 3, and the fixed
    # design fails the Nyquist test on it while it is stable on the true plant there
    _, frf = _family(11, 2, 3, 100.0)
    result = synthesize_scheduled(frf, SPEC, Structure(), 1, parallel=False)
    assert not result.feasible and result.controller is None
    assert "measure a configuration between" in result.diagnosis and "10x apart" in result.diagnosis, result.diagnosis
    assert result.fixed.feasible  # the fixed design stays the answer


def test_a_failure_between_configurations_of_almost_the_same_theta_says_theta_does_not_describe_them():
    # the arm's joint 6: poses whose M66 differs by 0.4 % but whose FRFs differ by up to 23 % (the
    # other joints' angles): measuring between them cannot help, and the message must not ask for it
    names, thetas = ["p1", "p2", "p3"], np.array([1.0, 1.004, 2.0, 1.002])  # the last: interpolated
    near = scheduled_synthesis._unreliable(names, thetas, 3, 3)
    assert "1.004x apart" in near and "theta does not describe" in near and "measure a configuration between" not in near
    wide = scheduled_synthesis._unreliable(names, np.array([1.0, 3.0, 9.0, 2.0]), 3, 3)
    assert "3x apart" in wide and "measure a configuration between" in wide


# --- configurations close in theta -------------------------------------------------------------


def _close_family(seed: int, ratio: float, masses: int = 2, output: str = "motor", noise: float = 0.01):
    """A random chain family's three configurations over 20x and a fourth ``ratio`` above the
    middle one (two configurations close in theta), on 150 lines with ``noise``."""
    rng = np.random.default_rng(seed)
    family, thetas = plants.random_chain_family(rng, 3, 20.0, 0.001, masses, output)
    thetas = np.sort(thetas)
    thetas = np.r_[thetas[0], thetas[1], thetas[1] * ratio, thetas[2]]
    freq = np.geomspace(0.1, 100.0, 150)
    responses = plants.noisy([family.plant(t).evaluate(2 * np.pi * freq) for t in thetas], rng, noise)
    frf = FRFData.from_arrays(freq, np.column_stack(responses), names=[f"J{t:.4g}" for t in thetas], thetas=thetas)
    return family, thetas, frf


def test_no_interpolation_fits_through_two_configurations_close_in_theta():
    # 1 % noise, a configuration 0.5 % above the middle one. The Moebius fit through that close
    # pair (the rule before: the nearest neighbour as the third point, resolution 1.0 here) turns
    # the noise into errors of 12-29 % (median over the lines, measured on seeds 0-3) between the
    # first two configurations; through configurations at least 5 % apart it stays at the noise
    # (0.8-0.9 %)
    for seed in range(4):
        family, thetas, frf = _close_family(seed, 1.005)
        freq = frf.configs[0].freq_hz
        wide = np.r_[between_thetas(thetas[:2], 3), between_thetas(thetas[2:], 3)]
        true = np.column_stack([family.plant(t).evaluate(2 * np.pi * freq) for t in wide])
        assert np.median(np.abs(theta_interp.interpolate(frf, wide) / true - 1)) < 0.012
        assert np.median(np.abs(theta_interp.interpolate(frf, wide, resolution=1.0) / true - 1)) > 0.1
    # inside the close interval theta does not tell the two apart: nothing is interpolated there
    with pytest.raises(ValueError, match="less than 5 %"):
        theta_interp.interpolate(frf, [thetas[1] * 1.002])
    np.testing.assert_array_equal(theta_interp.interval_kinds(thetas), [True, False, True])


def test_the_frozen_loops_between_configurations_close_in_theta_are_closed_on_both_ends_data():
    thetas = np.array([1.0, 2.0, 2.01, 4.0])
    design = scheduled_synthesis.between_points(thetas, 2, ends=True)
    # wide intervals: two interpolated values each; the close one: each end's controller on the other's data
    assert np.count_nonzero(design.sources < 0) == 4
    close = design.sources >= 0
    np.testing.assert_array_equal(design.thetas[close], [2.0, 2.01])
    np.testing.assert_array_equal(design.sources[close], [2, 1])
    verify = scheduled_synthesis.between_points(thetas, 3)
    inside = verify.thetas[verify.sources >= 0]
    assert inside.size == 6 and np.all((inside > 2.0) & (inside < 2.01))
    np.testing.assert_array_equal(np.sort(verify.sources[verify.sources >= 0]), [1, 1, 1, 2, 2, 2])


@pytest.mark.parametrize("seed, ratio, masses, output", [(0, 1.005, 2, "motor"), (1, 1.005, 2, "link"), (2, 1.02, 3, "motor")])
def test_a_schedule_over_configurations_close_in_theta_meets_the_spec_on_the_true_plant_between_them(seed, ratio, masses, output):
    # With the close pair in one Moebius fit these families got no schedule at all (the fixed
    # design failed the Nyquist test on the FRF interpolated 4.4x away), or one that missed |W_T T|
    # by 10 % on the true plant (seed 0, link, 1.02); 18 of 18 such families (seeds 0-2, ratios
    # 1.005 and 1.02, two-mass motor and link, three-mass motor) pass now
    family, thetas, frf = _close_family(seed, ratio, masses, output)
    result = synthesize_scheduled(frf, SPEC, Structure(), 1, parallel=False)
    assert result.feasible, result.diagnosis
    assert all(z >= f * (1 - 1e-6) for z, f in zip(result.zetas, result.fixed_zetas))
    freq = frf.configs[0].freq_hz
    for theta in np.r_[thetas, between_thetas(thetas, 3)]:  # three values inside the close interval too
        plant = family.plant(theta)
        config = FRFConfig(f"theta={theta:.4g}", freq, plant.evaluate(2 * np.pi * freq), float(theta))
        check = true_check(result.controller.at(theta), [plant], SPEC, FRFData((config,), {}, None))
        assert check.ok, (theta, check.violations)


# --- the gains file and the command line ------------------------------------------------------


@pytest.fixture(scope="module")
def scheduled_file(tmp_path_factory):
    """A generated four-configuration family as an FRF CSV (theta column), and its true family."""
    family, frf = _family(3, 2, 4, 49.0, n_freq=120)
    path = tmp_path_factory.mktemp("scheduled") / "joint.csv"
    path.write_text(frf.to_text())
    return path, family


def test_synth_schedule_writes_a_scheduled_block_that_reads_back(scheduled_file, tmp_path, capsys):
    from fjrtune.app.cli import main
    from fjrtune.solver.gains import read_gains

    path, family = scheduled_file
    out = tmp_path / "gains.json"
    assert main(["synth", str(path), "--schedule", "1", "-o", str(out)]) == 0
    text, err = capsys.readouterr()
    assert "schedule of degree 1 on theta" in text and f"gains written to {out}" in text
    gains = read_gains(out)
    sched, drive = gains.scheduled_controllers()
    frf = FRFData.from_csv(path)
    assert sched.degree == 1 and drive.ts_s == 0.001
    assert gains.scheduled["theta_range"] == [min(frf.thetas), max(frf.thetas)]
    configs = gains.achieved["configs"]
    assert [c["name"] for c in configs] == frf.names
    assert all(c["zeta_rad_s"] >= c["fixed_zeta_rad_s"] * (1 - 1e-6) for c in configs)
    # the fixed design stays in the controller block: a reader without schedules runs it
    assert gains.controller.num.size > 0 and gains.discrete.ts_s == 0.001
    # the drive's frozen controller at a configuration is the Tustin of the frozen continuous one
    # (up to the gain factor the drive's check may have applied to every numerator term alike)
    theta = frf.thetas[1]
    a, b = drive.at(theta), sched.at(theta).discretize(0.001)
    np.testing.assert_allclose(a.den, b.den, rtol=1e-12, atol=1e-14)
    ratio = a.num / b.num
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-10)
    # and it stabilizes the true plant between the configurations (discrete drive, continuous plant: its FRF)
    for theta in between_thetas(np.array(frf.thetas), 2):
        config = FRFConfig("t", frf.configs[0].freq_hz, family.plant(theta).evaluate(2 * np.pi * frf.configs[0].freq_hz), theta)
        from fjrtune.solver.analysis import analyze_config

        assert analyze_config(drive.at(theta), config, SPEC).stable


def test_synth_schedule_without_theta_is_a_clear_error(tmp_path, capsys):
    from fjrtune.app.cli import main
    from fjrtune.app.exit_codes import ExitCode

    _, frf = _family(0, 2, 3, 10.0, n_freq=60)
    plain = FRFData(tuple(FRFConfig(c.name, c.freq_hz, c.response, None) for c in frf.configs), {}, None)
    path = tmp_path / "no_theta.csv"
    path.write_text(plain.to_text())
    assert main(["synth", str(path), "--schedule", "1"]) == ExitCode.BAD_INPUT
    _, err = capsys.readouterr()
    assert "have no theta" in err and "theta column" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:  # argparse: choose 1 or 2
        main(["synth", str(path), "--schedule", "3"])
    assert exc.value.code == ExitCode.BAD_INPUT and "choose from 1, 2" in capsys.readouterr().err


@pytest.mark.parametrize("block, match", [
    ({"center": 1.0, "scale": 1.0, "theta_range": [0, 2], "num": [[1.0]]}, "'den' is missing"),
    ({"center": 1.0, "scale": 1.0, "theta_range": [0, 2], "num": [[1.0]], "den": [["a", 1.0]]}, "not a number"),
    ({"center": 1.0, "scale": -1.0, "theta_range": [0, 2], "num": [[1.0]], "den": [[1.0, 0.0]]}, "scale must be positive"),
    ({"center": 1.0, "scale": 1.0, "theta_range": [0, 2], "num": [[1.0]], "den": [[1.0, 0.0]], "degree": 2}, "degree 2 but 1 terms"),
])
def test_a_bad_scheduled_block_names_the_key(block, match):
    from fjrtune.solver.gains import Gains

    doc = Gains(Controller(np.array([1.0]), np.array([1.0, 0.0])), Controller(np.array([1.0]), np.array([1.0, -1.0]), 0.001)).to_dict()
    doc["scheduled"] = block | {"discrete": block}
    with pytest.raises(ValueError, match=match):
        Gains.from_dict(doc, "g.json")


def test_synth_schedule_header_compiles_and_runs_the_frozen_controller_at_a_theta(scheduled_file, tmp_path, capsys):
    # the C header's fjrtune_joint1_coefficients(theta) and fjrtune_dfi_step against the gains
    # file's drive schedule frozen at that theta (scipy.signal.lfilter of its b, a); gcc is
    # installed by scripts/install-system-deps.sh
    import subprocess

    from scipy import signal

    from fjrtune.app.cli import main
    from fjrtune.solver.gains import read_gains

    path, _ = scheduled_file
    header, gains_path = tmp_path / "fjrtune_gains.h", tmp_path / "g.json"
    assert main(["synth", str(path), "--schedule", "1", "-o", str(gains_path), "--header", str(header)]) == 0
    assert f"C header written to {header}" in capsys.readouterr().out
    _, drive = read_gains(gains_path).scheduled_controllers()
    theta = 0.5 * (drive.theta_range[0] + drive.theta_range[1])
    order = drive.den[0].size - 1
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "fjrtune_gains.h"\n'
        f"int main(void) {{ double b[{order + 1}], a[{order + 1}], eh[{order}] = {{0}}, uh[{order}] = {{0}};\n"
        f"  fjrtune_joint1_coefficients({theta!r}, b, a);\n"
        f"  for (int k = 0; k < 60; ++k) printf(\"%.17g\\n\", fjrtune_dfi_step(b, a, {order}, eh, uh, k == 0 ? 1.0 : 0.0));\n"
        "  return 0; }\n"
    )
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-o", str(tmp_path / "run"), str(tmp_path / "main.c")], check=True)
    got = np.array([float(v) for v in subprocess.run([str(tmp_path / "run")], check=True, capture_output=True, text=True).stdout.split()])
    frozen = drive.at(theta)
    impulse = np.r_[1.0, np.zeros(59)]
    num = np.concatenate([np.zeros(frozen.den.size - frozen.num.size), frozen.num])
    np.testing.assert_allclose(got, signal.lfilter(num, frozen.den, impulse), rtol=1e-9, atol=1e-9 * np.max(np.abs(got)))
