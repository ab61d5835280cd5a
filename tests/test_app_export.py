"""Dashboard export and upload: gains documents, the C header's biquads, FRF upload validation."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from scipy import signal

from fjrtune.app.export import (DriveJoint, biquads, c_header, gains_json, gains_set_json, read_frf_upload, sos_response,
                                upload_joint)
from fjrtune.solver.controller import Controller
from fjrtune.solver.gains import Gains, read_gains_any
from fjrtune.solver.plants import benchmark_family


def joint_controller(k: float) -> Controller:
    """A 3rd-order lead-lag with integrator (PID with roll-off), Tustin at 1 kHz."""
    cont = Controller(np.array([k * 0.02, k, k * 5.0]), np.polymul([1 / 300.0, 1.0], [1 / 600.0, 1.0, 0.0]))
    return cont.discretize(0.001)


def parse_sos(header: str, joint: int) -> np.ndarray:
    block = re.search(rf"fjrtune_joint{joint}_sos\[\d+\]\[5\] = \{{(.*?)\n\}};", header, re.S).group(1)
    rows = [[float(v) for v in row.split(",")] for row in re.findall(r"\{([^{}]*)\}", block)]
    return np.array([[b0, b1, b2, 1.0, a1, a2] for b0, b1, b2, a1, a2 in rows])


def test_biquads_reproduce_the_controller_frequency_response():
    c = joint_controller(3.0)
    sos = biquads(c)
    assert sos.shape == (2, 6)  # third order: two sections
    w = 2 * np.pi * np.geomspace(0.01, 499.0, 400)
    np.testing.assert_allclose(sos_response(sos, w, 0.001), c.evaluate(w), rtol=1e-9)


def test_c_header_coefficients_reproduce_every_joint():
    controllers = {j: joint_controller(1.0 + j) for j in range(1, 8)}
    header = c_header({j: DriveJoint(c, "unit test") for j, c in controllers.items()})
    assert "#define FJRTUNE_TS_S 0.001" in header
    w = 2 * np.pi * np.geomspace(0.05, 450.0, 300)
    for j, c in controllers.items():
        sos = parse_sos(header, j)
        assert f"#define FJRTUNE_JOINT{j}_SECTIONS {len(sos)}" in header
        # printed with 17 significant digits: the file is as exact as the doubles
        np.testing.assert_allclose(sos_response(sos, w, 0.001), c.evaluate(w), rtol=1e-10)


def test_c_header_refuses_a_controller_at_another_sample_time():
    c = Controller(np.array([1.0, 2.0]), np.array([1.0, 3.0])).discretize(0.002)
    with pytest.raises(ValueError, match="joint 2: controller sample time 0.002"):
        c_header({2: DriveJoint(c)})


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_c_header_compiles_and_its_impulse_response_matches_the_transfer_function(tmp_path):
    c = joint_controller(2.0)
    (tmp_path / "fjrtune_gains.h").write_text(c_header({3: DriveJoint(c, "a */ comment\nend", {"gm": 2.0})}))
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "fjrtune_gains.h"\n'
        "int main(void) { fjrtune_biquad_state s[FJRTUNE_JOINT3_SECTIONS] = {{0}};\n"
        "  for (int k = 0; k < 50; ++k) printf(\"%.17g\\n\", fjrtune_cascade_step(fjrtune_joint3_sos, FJRTUNE_JOINT3_SECTIONS, s, k == 0 ? 1.0 : 0.0));\n"
        "  return 0; }\n"
    )
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-o", str(tmp_path / "run"), str(tmp_path / "main.c")], check=True)
    out = subprocess.run([str(tmp_path / "run")], check=True, capture_output=True, text=True).stdout
    got = np.array([float(v) for v in out.split()])
    impulse = np.zeros(50)
    impulse[0] = 1.0
    num = np.concatenate([np.zeros(c.den.size - c.num.size), c.num])
    np.testing.assert_allclose(got, signal.lfilter(num, c.den, impulse), rtol=1e-9, atol=1e-12)


def test_gains_documents_round_trip(tmp_path):
    c = joint_controller(1.5)
    g = Gains(controller=c, discrete=c, discrete_method="direct", method="fjrtune", frf={"source": "j3.csv", "joint": 3})
    single = tmp_path / "j3.json"
    single.write_bytes(gains_json(g))
    assert json.loads(single.read_text())["frf"]["source"] == "j3.csv"
    [(joint, back)] = read_gains_any(single).items()
    assert joint == 3
    np.testing.assert_array_equal(back.discrete.num, c.num)
    many = tmp_path / "all.json"
    many.write_bytes(gains_set_json({j: g for j in range(1, 8)}))
    joints = read_gains_any(many)
    assert sorted(joints) == list(range(1, 8))
    np.testing.assert_array_equal(joints[7].discrete.den, c.den)


def test_upload_good_file_names_its_source():
    _, frf = benchmark_family(n_freq=40)
    frf = frf.with_source("x")
    data = read_frf_upload("measured_j3.csv", frf.to_text().encode())
    assert data.source == "measured_j3.csv"
    assert data.names == frf.names
    np.testing.assert_array_equal(data.configs[2].response, frf.configs[2].response)


def test_upload_bad_file_names_file_line_and_problem():
    _, frf = benchmark_family(n_freq=40)
    lines = frf.to_text().splitlines()
    k = next(i for i, line in enumerate(lines) if not line.startswith("#")) + 3  # a data row
    parts = lines[k].split(",")
    parts[1] = "-1.0"
    lines[k] = ",".join(parts)
    with pytest.raises(ValueError) as info:
        read_frf_upload("broken.csv", ("\n".join(lines) + "\n").encode())
    message = str(info.value)
    assert "broken.csv" in message and f"line {k + 1}" in message


def test_upload_too_large_is_refused_before_parsing():
    # Not CSV at all: a parse would fail differently, so the message shows the size check ran first.
    with pytest.raises(ValueError, match=r"'big.csv' is 2097152 bytes, over the 1 MiB limit \(1048576 bytes\)"):
        read_frf_upload("big.csv", b"\xff" * 2 * 2**20, max_bytes=2**20)
    with pytest.raises(ValueError, match="'empty.csv': the file is empty"):
        read_frf_upload("empty.csv", b"")


def test_upload_limit_is_the_readme_s_20_mib():
    # One constant and one wording for the file limit (issue 10, item 6: the dashboard said 21 MB).
    from fjrtune.solver.frf import MAX_FRF_BYTES

    assert MAX_FRF_BYTES == 20 * 1024 * 1024
    with pytest.raises(ValueError, match="over the 20 MiB limit") as info:
        read_frf_upload("huge.csv", b"x" * (MAX_FRF_BYTES + 1))
    assert "MB " not in str(info.value)


def test_upload_too_costly_to_design_is_refused_at_upload():
    # Within the byte limit but over the design limits (issue 10, item 4): refused with the fix.
    from fjrtune.solver.limits import MAX_CONFIGS, MAX_POINTS_PER_CONFIG

    rows = "".join(f"c{k},{f},1.0,0.5\n" for k in range(MAX_CONFIGS + 1) for f in range(1, 6))
    with pytest.raises(ValueError, match=rf"'many.csv': {MAX_CONFIGS + 1} configurations, at most {MAX_CONFIGS}"):
        read_frf_upload("many.csv", ("config,freq_hz,re,im\n" + rows).encode())
    rows = "".join(f"a,{f},1.0,0.5\n" for f in range(1, MAX_POINTS_PER_CONFIG + 2))
    with pytest.raises(ValueError, match=rf"'long.csv'.*resample to <= {MAX_POINTS_PER_CONFIG} points"):
        read_frf_upload("long.csv", ("config,freq_hz,re,im\n" + rows).encode())


def test_upload_joint_from_header_or_fallback():
    _, frf = benchmark_family(n_freq=20)
    assert upload_joint(frf, [1, 2, 3], fallback=2) == 2
    tagged = type(frf)(frf.configs, {"joint": "3"}, "a.csv")
    assert upload_joint(tagged, [1, 2, 3], fallback=1) == 3
    with pytest.raises(ValueError, match="'a.csv': '# joint: 9' names no joint"):
        upload_joint(type(frf)(frf.configs, {"joint": "9"}, "a.csv"), [1, 2, 3], fallback=1)


# --- exports a drive can use (issue 20, item 5) -------------------------------------------------


@pytest.fixture(scope="module")
def outcomes():
    """Two joints designed as the dashboard does (the heuristic: fast); joint 2's design is on an
    effective plant of 'matrix.csv', as a design with the other joints closed is."""
    import dataclasses

    from fjrtune.app.design_service import DesignRequest, run_design
    from fjrtune.app.settings import TuneSettings

    _, frf = benchmark_family(n_freq=60)
    own = frf.with_source("joint2.csv")
    effective = frf.with_source("joint 2 effective plant (matrix.csv)")
    settings = TuneSettings(gm=2.2, pm_deg=35.0, method="heuristic")
    one = run_design(DesignRequest(1, frf.with_source("measured_j1.csv"), settings))
    two = run_design(DesignRequest(2, own, dataclasses.replace(settings, closed=True)), frf=effective)
    return {1: one, 2: two}


def test_the_header_states_units_signs_provenance_spec_zeta_margins_and_gain_factor(outcomes):
    from fjrtune.app.export import _drive_of

    header = c_header({j: _drive_of(o) for j, o in outcomes.items()}, "whole arm stable on matrix.csv")
    assert "Signs: e = r - y (reference minus measured output), u = C e" in header
    assert "Joint 1: u [Nm] = C(z) e [rad]." in header
    assert "Design: heuristic design in the dashboard on measured_j1.csv as measured." in header
    # a design on the effective plant says so; not "joint 2: joint2.csv" as before
    assert ("Design: heuristic design in the dashboard on joint 2 effective plant (matrix.csv), other joints closed "
            "(its own FRF joint2.csv not used).") in header
    assert "Spec: g_m 2.2, phi_m 35.0 deg, M_t 1.3, alpha off, K off, roll-off off, order 2." in header
    d = outcomes[1].design
    gm = min(a.gain_margin for a in d.discrete_analysis if np.isfinite(a.gain_margin))
    pm = min(a.phase_margin_deg for a in d.discrete_analysis)
    assert (f"Reached: zeta {d.zeta_rad_s:.4g} rad/s; this C(z) on the design data: smallest gain margin {gm:.4g}, "
            f"smallest phase margin {pm:.4g} deg; discrete gain factor {d.discrete_gain_factor:.6g}") in header
    assert "Checked: whole arm stable on matrix.csv." in header


def test_the_gains_file_states_units_signs_and_provenance(outcomes):
    from fjrtune.app.export import outcome_gains

    doc = json.loads(gains_json(outcome_gains(outcomes[2])))
    assert (doc["signals"]["e"], doc["signals"]["u"]) == ("rad", "Nm")
    assert doc["frf"]["source"] == "joint 2 effective plant (matrix.csv)" and doc["frf"]["joint"] == 2
    assert "other joints closed" in doc["frf"]["provenance"]
    assert doc["achieved"]["discrete_gain_factor"] == outcomes[2].design.discrete_gain_factor


def fake_verdict(outcomes, default_controller):
    """A whole-arm verdict of joints 1 and 2 as designed and joint 3 at its default."""
    from types import SimpleNamespace

    from fjrtune.solver.coupled import CoupledCheck

    controllers = {1: outcomes[1].design.discrete, 2: outcomes[2].design.discrete, 3: default_controller}
    request = SimpleNamespace(designs={j: o.design for j, o in outcomes.items()}, method="heuristic", schedules={})
    check = CoupledCheck(["1", "2", "3"], [], 0.001, "matrix.csv")
    return SimpleNamespace(request=request, controllers=controllers, check=check,
                           matrix=SimpleNamespace(source="matrix.csv"), schedules={})


def test_all_joints_are_the_designs_on_screen_and_the_verdict_shown_not_redesigned(outcomes):
    from fjrtune.app.export import checked_set

    default = outcomes[1].design  # stands for joint 3's coupled-aware default design
    verdict = fake_verdict(outcomes, default.discrete)
    checked = checked_set(outcomes, verdict, {3: default})
    doc = json.loads(gains_set_json(checked.gains, checked.coupled))
    assert sorted(doc["joints"]) == ["1", "2", "3"]
    # the very designs on screen: their coefficients and zeta, not a new design's
    for j in (1, 2):
        assert doc["joints"][str(j)]["discrete"]["num"] == [float(v) for v in outcomes[j].design.discrete.num]
        assert doc["joints"][str(j)]["achieved"]["zeta_rad_s"] == outcomes[j].design.zeta_rad_s
    assert "heuristic coupled-aware default, designed on measured_j1.csv (not in this tab)" == doc["joints"]["3"]["frf"]["provenance"]
    assert doc["coupled"]["source"] == "matrix.csv" and doc["coupled"]["joints"] == ["1", "2", "3"]
    assert checked.coupled_line.startswith("whole arm stable on matrix.csv")
    # a default without its design: its controller alone
    bare = checked_set(outcomes, verdict, {})
    assert bare.gains[3].discrete is default.discrete and bare.drive[3].zeta_rad_s is None


def test_a_verdict_of_another_set_is_not_exported(outcomes):
    from fjrtune.app.export import checked_set

    verdict = fake_verdict(outcomes, outcomes[1].design.discrete)
    with pytest.raises(ValueError, match="the whole-arm check of the designs on screen has not finished"):
        checked_set({1: outcomes[1]}, verdict, {})
    # without matrix data: the tab's designs alone, no coupled block
    alone = checked_set(outcomes, None, {})
    assert sorted(alone.gains) == [1, 2] and alone.coupled is None
    with pytest.raises(ValueError, match="no joint has a design yet"):
        checked_set({}, None, {})


# --- issue 21, item 4: the arm's export with a scheduled tab --------------------------------------


@pytest.fixture(scope="module")
def scheduled_tab():
    """A tab with the bundled joint 1 on an affine schedule (fjrtune, its own FRF) and joint 3 on
    the heuristic design, the current joint (the heuristic's defaults close the others: ~2 s)."""
    import dataclasses

    from fjrtune.app.datasets import load_datasets
    from fjrtune.app.design_service import DesignCache, run_design
    from fjrtune.app.settings import TuneSettings
    from fjrtune.app.state import SessionState

    data = load_datasets()
    state = SessionState({1: data[1], 3: data[3]}, joint=1)
    cache = DesignCache()
    assert state.accept(run_design(state.update_settings(dataclasses.replace(state.settings[1], closed=False, schedule="affine")),
                                   cache=cache))
    state.select_joint(3)
    assert state.accept(run_design(state.update_settings(TuneSettings(method="heuristic")), cache=cache))
    assert state.outcomes[1].schedule is not None, state.outcomes[1].scheduled.result.diagnosis
    return state


def test_all_joints_with_a_scheduled_tab_write_its_schedule_and_the_check_of_it(scheduled_tab):
    import dataclasses

    from fjrtune.app.coupled import bundled_matrix, run_coupled
    from fjrtune.app.export import checked_set, outcome_gains
    from fjrtune.app.gui_arm import current_set
    from fjrtune.robot.controllers import design_arm
    from fjrtune.solver.gains import read_gains_bytes

    state = scheduled_tab
    outcomes = dict(state.outcomes)
    scheduled = outcomes[1]
    request = current_set(state, None)
    verdict = run_coupled(request)
    checked = checked_set(outcomes, verdict, design_arm("heuristic").designs)
    content = gains_set_json(checked.gains, checked.coupled)
    doc = json.loads(content)
    assert sorted(doc["joints"], key=int) == [str(j) for j in range(1, 8)]
    # joint 1: its scheduled block, as the single-joint export writes it
    single = json.loads(gains_json(outcome_gains(scheduled)))
    assert doc["joints"]["1"]["scheduled"] == single["scheduled"] and single["scheduled"]["degree"] == 1
    assert doc["joints"]["1"]["scheduled"]["discrete"]["num"] == [list(map(float, t)) for t in scheduled.scheduled.discrete.num]
    assert "scheduled" not in doc["joints"]["3"]
    back = read_gains_bytes(content, "all.json")
    assert back[1].scheduled is not None and back[3].scheduled is None
    # the coupled block: the verdict of what was checked, joint 1 frozen at each configuration's M11
    matrix = bundled_matrix()
    block = doc["coupled"]
    assert block["stable"] == verdict.stable and block["configs"] == json.loads(json.dumps(verdict.check.to_dict()["configs"]))
    assert block["scheduled"] == {"1": {
        "checked": "schedule frozen at each configuration's theta",
        "theta_range": list(scheduled.scheduled.discrete.theta_range),
        "theta": {cfg.name: float(cfg.theta[0]) for cfg in matrix.configs},  # inside the verified range: not clamped
        "clamped": []}}
    # the header: joint 1's drive schedule beside its fixed biquads, and the check of the schedule
    assert checked.drive[1].scheduled is scheduled.scheduled.discrete and checked.drive[3].scheduled is None
    header = c_header(checked.drive, checked.coupled_line)
    assert header.count("gain-scheduled on theta") == 1 and "Joint 1, gain-scheduled on theta" in header
    assert (f" * Checked: whole arm {'stable' if verdict.stable else 'UNSTABLE'} on matrix.csv (8 configurations, all "
            "loops closed together; joint 1: schedule frozen at each configuration's theta)") in header
    # a verdict of another set is refused: joint 1's fixed design checked while it runs a schedule ...
    as_fixed = run_coupled(dataclasses.replace(request, schedules={}))
    with pytest.raises(ValueError, match="the whole-arm check of the designs on screen has not finished"):
        checked_set(outcomes, as_fixed, {})
    # ... and the schedule checked while the tab shows its fixed design
    with pytest.raises(ValueError, match="the whole-arm check of the designs on screen has not finished"):
        checked_set({**outcomes, 1: dataclasses.replace(scheduled, scheduled=None)}, verdict, {})


def test_all_joints_on_matrix_data_without_theta_say_the_fixed_design_was_checked(scheduled_tab):
    from fjrtune.app.coupled import bundled_matrix, run_coupled
    from fjrtune.app.export import checked_set
    from fjrtune.app.gui_arm import current_set
    from fjrtune.robot.coupled_design import arm_matrix
    from fjrtune.solver.frf_matrix import FRFMatrixData

    state = scheduled_tab
    cfgs = bundled_matrix().configs[:2]
    matrix = arm_matrix(FRFMatrixData.from_arrays([c.freq_hz for c in cfgs], [c.response for c in cfgs],
                                                  names=["p1", "p2"], source="no_theta.csv"))
    verdict = run_coupled(current_set(state, matrix))
    checked = checked_set(dict(state.outcomes), verdict, {})
    doc = json.loads(gains_set_json(checked.gains, checked.coupled))
    assert "scheduled" in doc["joints"]["1"]  # what the tab designed, as on screen
    assert doc["coupled"]["source"] == "no_theta.csv"
    assert doc["coupled"]["scheduled"] == {"1": {
        "checked": "fixed design",
        "reason": "the matrix data carry no theta for joint 1: the whole-arm check uses the fixed design",
        "fix": ("to check joint 1's schedule, give each configuration of the matrix data its theta (none on p1, p2): "
                "a '# theta.<config>:' line of the 7 joints' values (docs/formats.md)")}}
    assert checked.coupled_line.startswith("whole arm ") and (
        "together; the matrix data carry no theta for joint 1: the whole-arm check uses the fixed design)") in checked.coupled_line
